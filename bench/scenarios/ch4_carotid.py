"""Thesis §4.7.3, the catheter pushed into a carotid artery, and a slow insertion by both solvers compared."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from catheter_sim_ros.free_free_cases import CAROTID, compare_slow_insertion, run_carotid_push

from .ch4_helical_friction import step_times

#: Per time step in the thesis: 1.49 min at m = 300 (Xeon W-2245 at 3.9 GHz).
THESIS_PER_STEP_S = 1.49 * 60.0
#: ... at this many collocation points (full mode reruns the whole push there, with the thesis' centreline contact
#: and with ours at the surface, for the speed at the same m and dt and the shape at the thesis' resolution).
THESIS_POINTS = 300
#: The push's own resolution, from its convergence in m with the thesis' contact (2026-12-22): at m = 96 the tip's
#: end point is 20 um from m = 300's and the deepest centreline penetration 6 um from it; at m = 48 they are
#: 0.30 mm and 52 um off, and at m = 24 the centreline punctures the carina's apex by 1.6 mm (the design's tubes)
#: and the push stops at step 498 of 500. Full mode reruns those two for the table.
POINTS = 96
CONVERGENCE_POINTS = (24, 48)
#: The slow insertion goes this far (m): the catheter first touches the wall at 72.4 mm inserted, and short of that
#: both solvers only reproduce the stress-free J (they agreed to below a micrometre at 20 and 30 mm).
SLOW_TARGET = 0.08


def _deepest(run) -> dict:
    """The deepest centreline penetration (m) of a push by each measure (NaN for an empty run): the thesis'
    distance (4.32)-(4.34), Taubin's estimate (5.14) and the design's tubes."""
    def top(a):
        return float(np.max(a)) if len(a) else float("nan")
    return {"distance": top(run.penetration), "taubin": top(run.penetration_taubin),
            "tube": top(run.penetration_tube)}


def _inside(deep: dict) -> bool:
    """The centreline within a catheter radius of the wall by the thesis' distance and, where the scene has
    centrelines, by the design's tubes (Taubin's estimate is reported, not judged: it overstates the depth)."""
    tube = deep["tube"]
    return bool(deep["distance"] < CAROTID["radius"] and (np.isnan(tube) or tube < CAROTID["radius"]))


def _advance(run) -> float:
    return float(run.tip[-1, 0] - run.tip[0, 0]) if len(run.t) else 0.0


def _outcome(run) -> str:
    return "completed" if run.failed is None else f"failed at step {run.failed}: {run.message}"


def _depths(deep: dict) -> str:
    return (f"deepest centreline penetration {deep['distance'] * 1e3:.3f} mm by (4.32)-(4.34), "
            f"{deep['tube'] * 1e3:.3f} mm against the design's tubes, {deep['taubin'] * 1e3:.3f} mm by Taubin's "
            f"estimate (catheter radius {CAROTID['radius'] * 1e3:g} mm)")


def run(quick: bool = False) -> dict:
    """(1) The thesis' catheter, contact and numerical settings (0.01 N follower push, Delta t = 5e-5 s, 0.025 s)
    in the carotid scene's vessel, free-free with the implicit centreline contact at m = :data:`POINTS` (quick:
    m = 16, 0.01 s): the catheter advances and its centreline stays within a catheter radius of the wall; the same
    with the contact at the catheter's surface, for comparison. (2) A slow insertion of the carotid scene's
    catheter to :data:`SLOW_TARGET` at 10 mm/s, held 1 s, by the quasi-static solver and by ``dynamic``: the final
    shapes must agree within 2 % of the inserted length (quick: 20 mm, in free space, where only the stress-free
    shape is compared). (3) Full mode: the whole push at the thesis' m = 300 with both contacts, for the time per
    step at the same m and dt, in contact and out, and whether it stays inside there too; and at
    :data:`CONVERGENCE_POINTS`, for the convergence in m."""
    points = 16 if quick else POINTS
    duration = 0.01 if quick else CAROTID["duration"]
    radius = CAROTID["radius"]
    start = time.perf_counter()
    push = run_carotid_push(points, duration=duration)
    deep = _deepest(push)
    inside = _inside(deep)
    # the same push with the contact at the catheter's surface (the quasi-static path's lumen gap), for comparison
    lumen = run_carotid_push(points, duration=duration, surface=True)
    lumen_deep = _deepest(lumen)
    # the speed goal is per step at the thesis' own m and dt (issue 11): the same push there, with both contacts
    same_m = None if quick else run_carotid_push(THESIS_POINTS)
    whole = None if quick else run_carotid_push(THESIS_POINTS, surface=True)
    coarse = {} if quick else {m: run_carotid_push(m) for m in CONVERGENCE_POINTS}
    target, speed = (0.02, 0.01) if quick else (SLOW_TARGET, 0.01)
    cmp_ = compare_slow_insertion("carotid", target, speed)
    wall = time.perf_counter() - start
    print(f"carotid push (thesis 4.7.3 settings), m = {points}, dt = {CAROTID['time_step']:g} s, {duration:g} s, the "
          f"thesis' centreline contact: {_outcome(push)}; the tip advanced {_advance(push) * 1e3:.1f} mm to "
          f"{np.round(push.tip[-1], 4).tolist() if len(push.t) else '-'}; {_depths(deep)}: "
          f"{'inside' if inside else 'NOT inside'}; {push.per_step_s * 1e3:.2f} ms/step median, "
          f"{push.iterations:.2f} iterations/step")
    print(f"the same push, contact at the catheter's surface: {_outcome(lumen)}; the tip advanced "
          f"{_advance(lumen) * 1e3:.1f} mm; deepest surface penetration {(lumen_deep['distance'] + radius) * 1e3:.3f} "
          f"mm (design's tubes {(lumen_deep['tube'] + radius) * 1e3:.3f} mm) against "
          f"{(deep['distance'] + radius) * 1e3:.3f} mm with the thesis' centreline contact; "
          f"{lumen.per_step_s * 1e3:.2f} ms/step median")
    metrics = {f"per_step_s_m{points}_dt{CAROTID['time_step']:g}": push.per_step_s,
               "push_completed": push.failed is None, "push_tip_advance_m": _advance(push),
               "push_max_penetration_m": deep["distance"], "push_max_penetration_tube_m": deep["tube"],
               "push_max_penetration_taubin_m": deep["taubin"], "push_inside": inside,
               "thesis_per_step_s": THESIS_PER_STEP_S, "push_max_surface_penetration_m": deep["distance"] + radius,
               "surface_push_completed": lumen.failed is None, "surface_push_tip_advance_m": _advance(lumen),
               "surface_push_max_surface_penetration_m": lumen_deep["distance"] + radius,
               "surface_push_max_surface_penetration_tube_m": lumen_deep["tube"] + radius,
               "surface_push_per_step_s": lumen.per_step_s}
    tag = f"m{THESIS_POINTS}_dt{CAROTID['time_step']:g}"
    same_inside = True
    if same_m is not None:
        tm, same_deep = step_times(same_m), _deepest(same_m)
        same_inside = _inside(same_deep)
        print(f"the same push at the thesis' m = {THESIS_POINTS}: {_outcome(same_m)}; the tip advanced "
              f"{_advance(same_m) * 1e3:.1f} mm; {_depths(same_deep)}: {'inside' if same_inside else 'NOT inside'}; "
              f"{same_m.iterations:.2f} iterations/step; s per step: median {tm['median']:.3f} (thesis/ours "
              f"{THESIS_PER_STEP_S / max(tm['median'], 1e-12):.0f}), in contact {tm['contact_median']:.3f} over "
              f"{tm['contact_steps']} steps ({THESIS_PER_STEP_S / max(tm['contact_median'], 1e-12):.0f}), mean "
              f"{tm['mean']:.3f} ({THESIS_PER_STEP_S / max(tm['mean'], 1e-12):.0f})")
        metrics.update({f"per_step_s_{tag}": tm["median"], f"per_step_s_in_contact_{tag}": tm["contact_median"],
                        f"mean_step_s_{tag}": tm["mean"], f"push_completed_m{THESIS_POINTS}": same_m.failed is None,
                        f"push_tip_advance_m{THESIS_POINTS}_m": _advance(same_m),
                        f"push_max_penetration_m{THESIS_POINTS}_m": same_deep["distance"],
                        f"push_max_penetration_tube_m{THESIS_POINTS}_m": same_deep["tube"],
                        f"push_max_penetration_taubin_m{THESIS_POINTS}_m": same_deep["taubin"],
                        f"push_inside_m{THESIS_POINTS}": same_inside})
    if whole is not None:
        # in contact where the contact's own gap is positive: the surface's, by the Taubin estimate the implicit
        # contact uses (the thesis' distance reads the near-wall side of the lumen deeper, so it would count fewer)
        whole_times = dict(step_times(replace(whole, penetration=whole.penetration_taubin + radius)),
                           max=float(np.max(whole.step_s[:len(whole.t)])))
        whole_deep = _deepest(whole)
        print(f"the whole push at m = {THESIS_POINTS}, contact at the catheter's surface: {_outcome(whole)}; the tip "
              f"advanced {_advance(whole) * 1e3:.1f} mm, deepest surface penetration "
              f"{(whole_deep['distance'] + radius) * 1e3:.3f} mm; s per step: median "
              f"{whole_times['median']:.3f} ({THESIS_PER_STEP_S / whole_times['median']:.0f}x the thesis), in contact "
              f"{whole_times['contact_median']:.3f} over {whole_times['contact_steps']} steps "
              f"({THESIS_PER_STEP_S / whole_times['contact_median']:.0f}x), mean {whole_times['mean']:.3f} "
              f"({THESIS_PER_STEP_S / whole_times['mean']:.0f}x), slowest {whole_times['max']:.1f}")
        metrics.update({f"whole_push_completed_{tag}": whole.failed is None,
                        f"whole_push_per_step_s_{tag}": whole_times["median"],
                        f"whole_push_mean_step_s_{tag}": whole_times["mean"],
                        f"whole_push_per_step_s_in_contact_{tag}": whole_times["contact_median"],
                        f"whole_push_max_step_s_{tag}": whole_times["max"],
                        "whole_push_tip_advance_m": _advance(whole),
                        "whole_push_max_surface_penetration_m": whole_deep["distance"] + radius})
    if coarse:
        # the convergence in m of the push with the thesis' contact: the end of the tip against m = 300's
        runs = {**coarse, points: push, THESIS_POINTS: same_m}
        ref = same_m.tip[-1] if same_m is not None and same_m.failed is None else None
        table = {}
        for m in sorted(runs):
            r, d = runs[m], _deepest(runs[m])
            off = float(np.linalg.norm(r.tip[-1] - ref)) if ref is not None and len(r.t) else float("nan")
            table[str(m)] = {"completed": r.failed is None, "steps": int(len(r.t)), "tip_end_m": r.tip[-1].tolist(),
                             "tip_end_from_m300_m": off, "max_penetration_m": d["distance"],
                             "max_penetration_tube_m": d["tube"], "inside": _inside(d)}
            print(f"  m = {m:3d}: {_outcome(r)}; tip end {off * 1e3:.3f} mm from m = {THESIS_POINTS}'s (at "
                  f"{r.tip[-1, 0] * 1e3:.2f}, {r.tip[-1, 1] * 1e3:.2f} mm after {r.t[-1]:.5f} s); deepest "
                  f"{d['distance'] * 1e3:.3f} mm by (4.32)-(4.34), {d['tube'] * 1e3:.3f} mm against the tubes")
        metrics["convergence"] = table
    print(f"slow insertion to {cmp_.inserted_length_m * 1e3:.1f} mm, held 1 s: quasi-static vs dynamic shapes differ "
          f"by at most {cmp_.max_difference_m * 1e3:.3f} mm = {100 * cmp_.max_difference_relative:.2f} % of the "
          f"inserted length (tips {cmp_.tip_distance_m * 1e6:.1f} um apart); failed ticks {cmp_.failed_ticks}; "
          f"median tick {', '.join(f'{k} {v * 1e3:.1f} ms' for k, v in cmp_.tick_s.items())}; wall {wall:.0f} s")
    metrics.update({"slow_insertion_max_difference_m": cmp_.max_difference_m,
                    "slow_insertion_max_difference_percent": 100 * cmp_.max_difference_relative,
                    "slow_insertion_tip_distance_m": cmp_.tip_distance_m,
                    "slow_insertion_failed_ticks": cmp_.failed_ticks, "tick_s": cmp_.tick_s})
    same_ok = same_m is None or (same_m.failed is None and same_inside)
    passed = (push.failed is None and inside and _advance(push) > 0.01 and same_ok
              and cmp_.max_difference_relative <= 0.02)
    return {"scenario": "ch4_carotid", "solver": "dynamic (free-free collocation) vs newton",
            "params": dict(CAROTID, points=points, duration=duration, slow_target=target, slow_speed=speed,
                           thesis_points=THESIS_POINTS, convergence_points=list(coarse)),
            "wall_time_s": wall, "sim_time_s": duration, "steps": int(len(push.t)),
            "samples": {"t": push.t.tolist(), "tip": push.tip.tolist()}, "metrics": metrics,
            "passed": bool(passed)}
