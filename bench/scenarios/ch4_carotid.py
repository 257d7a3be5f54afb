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
#: and with ours at the surface, for the speed at the same m and dt and the shape at the thesis' resolution: at
#: m = 24 the centreline contact dips into the carina's plateau and stops at step 498 of 500, at m = 300 it
#: completes).
THESIS_POINTS = 300
#: The slow insertion goes this far (m): the catheter first touches the wall at 72.4 mm inserted, and short of that
#: both solvers only reproduce the stress-free J (they agreed to below a micrometre at 20 and 30 mm).
SLOW_TARGET = 0.08


def run(quick: bool = False) -> dict:
    """(1) The thesis' catheter, contact and numerical settings (0.01 N follower push, Delta t = 5e-5 s, 0.025 s)
    in the carotid scene's vessel, free-free with the implicit contact at m = 24 (quick: m = 16, 0.01 s): the
    catheter advances and its centreline stays within a catheter radius of the wall. (2) A slow insertion of the
    carotid scene's catheter to :data:`SLOW_TARGET` at 10 mm/s, held 1 s, by the quasi-static solver and by
    ``dynamic``: the final shapes must agree within 2 % of the inserted length (quick: 20 mm, in free space, where
    only the stress-free shape is compared). (3) Full mode: the whole push again at the thesis' m = 300, with the
    thesis' centreline contact and with the contact at the catheter's surface, for the time per step at the same m
    and dt, in contact and out, and whether the centreline stays within a catheter radius of the wall there."""
    points = 16 if quick else 24
    duration = 0.01 if quick else CAROTID["duration"]
    start = time.perf_counter()
    push = run_carotid_push(points, duration=duration)
    advance = float(push.tip[-1, 0] - push.tip[0, 0]) if len(push.t) else 0.0
    depth = float(np.max(push.penetration)) if len(push.t) else float("nan")
    # the same push with the contact at the catheter's surface (the quasi-static path's lumen gap), for comparison
    lumen = run_carotid_push(points, duration=duration, surface=True)
    lumen_advance = float(lumen.tip[-1, 0] - lumen.tip[0, 0]) if len(lumen.t) else 0.0
    lumen_depth = float(np.max(lumen.penetration)) if len(lumen.t) else float("nan")
    # the speed goal is per step at the thesis' own m and dt (issue 11): the same push there
    same_m = None if quick else run_carotid_push(THESIS_POINTS)
    tm = None if same_m is None else step_times(same_m)
    same_m_depth = float(np.max(same_m.penetration)) if same_m is not None and len(same_m.t) else float("nan")
    same_m_advance = float(same_m.tip[-1, 0] - same_m.tip[0, 0]) if same_m is not None and len(same_m.t) else 0.0
    whole = None if quick else run_carotid_push(THESIS_POINTS, surface=True)
    target, speed = (0.02, 0.01) if quick else (SLOW_TARGET, 0.01)
    cmp_ = compare_slow_insertion("carotid", target, speed)
    wall = time.perf_counter() - start
    inside = bool(depth < CAROTID["radius"])
    print(f"carotid push (thesis 4.7.3 settings), m = {points}, dt = {CAROTID['time_step']:g} s, {duration:g} s: "
          f"{'completed' if push.failed is None else f'failed at step {push.failed}: {push.message}'}; the tip "
          f"advanced {advance * 1e3:.1f} mm to {np.round(push.tip[-1], 4).tolist() if len(push.t) else '-'}; "
          f"deepest centreline penetration {depth * 1e3:.3f} mm (catheter radius {CAROTID['radius'] * 1e3:g} mm); "
          f"{push.per_step_s * 1e3:.2f} ms/step median, {push.iterations:.2f} iterations/step, "
          f"thesis/ours {THESIS_PER_STEP_S / max(push.per_step_s, 1e-12):.0f} (thesis at m = 300)")
    if same_m is not None:
        print(f"the same push at the thesis' m = {THESIS_POINTS}: "
              f"{'completed' if same_m.failed is None else f'failed at step {same_m.failed}: {same_m.message}'}; "
              f"the tip advanced {same_m_advance * 1e3:.1f} mm, deepest centreline "
              f"penetration {same_m_depth * 1e3:.3f} mm; "
              f"{same_m.iterations:.2f} iterations/step; s per step: median {tm['median']:.3f} (thesis/ours "
              f"{THESIS_PER_STEP_S / max(tm['median'], 1e-12):.0f}), in contact {tm['contact_median']:.3f} over "
              f"{tm['contact_steps']} steps ({THESIS_PER_STEP_S / max(tm['contact_median'], 1e-12):.0f}), mean "
              f"{tm['mean']:.3f} ({THESIS_PER_STEP_S / max(tm['mean'], 1e-12):.0f})")
    radius = CAROTID["radius"]
    if whole is not None:
        # in contact where the surface is at the wall, not the centreline: step_times on the surface's penetration
        whole_times = dict(step_times(replace(whole, penetration=whole.penetration + radius)),
                           max=float(np.max(whole.step_s[:len(whole.t)])),
                           tip_advance_m=float(whole.tip[-1, 0] - whole.tip[0, 0]),
                           max_surface_penetration_m=float(np.max(whole.penetration)) + radius)
        print(f"the whole push at m = {THESIS_POINTS} ({CAROTID['duration']:g} s), contact at the catheter's surface: "
              f"{'completed' if whole.failed is None else f'failed at step {whole.failed}: {whole.message}'}; "
              f"the tip advanced {whole_times['tip_advance_m'] * 1e3:.1f} mm, deepest surface penetration "
              f"{whole_times['max_surface_penetration_m'] * 1e3:.3f} mm; s per step: median "
              f"{whole_times['median']:.3f} ({THESIS_PER_STEP_S / whole_times['median']:.0f}x the thesis), in contact "
              f"{whole_times['contact_median']:.3f} over {whole_times['contact_steps']} steps, mean "
              f"{whole_times['mean']:.3f} ({THESIS_PER_STEP_S / whole_times['mean']:.0f}x), slowest "
              f"{whole_times['max']:.1f}")
    print(f"the same push, contact at the catheter's surface: "
          f"{'completed' if lumen.failed is None else f'failed at step {lumen.failed}: {lumen.message}'}; the tip "
          f"advanced {lumen_advance * 1e3:.1f} mm; deepest surface penetration {(lumen_depth + radius) * 1e3:.3f} mm "
          f"against {(depth + radius) * 1e3:.3f} mm with the thesis' centreline contact; "
          f"{lumen.per_step_s * 1e3:.2f} ms/step median")
    print(f"slow insertion to {cmp_.inserted_length_m * 1e3:.1f} mm, held 1 s: quasi-static vs dynamic shapes differ "
          f"by at most {cmp_.max_difference_m * 1e3:.3f} mm = {100 * cmp_.max_difference_relative:.2f} % of the "
          f"inserted length (tips {cmp_.tip_distance_m * 1e6:.1f} um apart); failed ticks {cmp_.failed_ticks}; "
          f"median tick {', '.join(f'{k} {v * 1e3:.1f} ms' for k, v in cmp_.tick_s.items())}; wall {wall:.0f} s")
    metrics = {f"per_step_s_m{points}_dt{CAROTID['time_step']:g}": push.per_step_s,
               "push_completed": push.failed is None, "push_tip_advance_m": advance,
               "push_max_penetration_m": depth, "push_inside": inside, "thesis_per_step_s": THESIS_PER_STEP_S,
               "push_max_surface_penetration_m": depth + radius,
               "surface_push_completed": lumen.failed is None, "surface_push_tip_advance_m": lumen_advance,
               "surface_push_max_surface_penetration_m": lumen_depth + radius,
               "surface_push_per_step_s": lumen.per_step_s,
               "slow_insertion_max_difference_m": cmp_.max_difference_m,
               "slow_insertion_max_difference_percent": 100 * cmp_.max_difference_relative,
               "slow_insertion_tip_distance_m": cmp_.tip_distance_m,
               "slow_insertion_failed_ticks": cmp_.failed_ticks, "tick_s": cmp_.tick_s}
    tag = f"m{THESIS_POINTS}_dt{CAROTID['time_step']:g}"
    if same_m is not None:
        metrics.update({f"per_step_s_{tag}": tm["median"], f"per_step_s_in_contact_{tag}": tm["contact_median"],
                        f"mean_step_s_{tag}": tm["mean"], f"push_completed_m{THESIS_POINTS}": same_m.failed is None,
                        f"push_tip_advance_m{THESIS_POINTS}_m": same_m_advance,
                        f"push_max_penetration_m{THESIS_POINTS}_m": same_m_depth,
                        f"push_inside_m{THESIS_POINTS}": bool(same_m_depth < CAROTID["radius"])})
    if whole is not None:
        metrics.update({f"whole_push_completed_{tag}": whole.failed is None,
                        f"whole_push_per_step_s_{tag}": whole_times["median"],
                        f"whole_push_mean_step_s_{tag}": whole_times["mean"],
                        f"whole_push_per_step_s_in_contact_{tag}": whole_times["contact_median"],
                        f"whole_push_max_step_s_{tag}": whole_times["max"],
                        "whole_push_tip_advance_m": whole_times["tip_advance_m"],
                        "whole_push_max_surface_penetration_m": whole_times["max_surface_penetration_m"]})
    passed = push.failed is None and inside and advance > 0.01 and cmp_.max_difference_relative <= 0.02
    return {"scenario": "ch4_carotid", "solver": "dynamic (free-free collocation) vs newton",
            "params": dict(CAROTID, points=points, duration=duration, slow_target=target, slow_speed=speed,
                           thesis_points=THESIS_POINTS),
            "wall_time_s": wall, "sim_time_s": duration, "steps": int(len(push.t)),
            "samples": {"t": push.t.tolist(), "tip": push.tip.tolist()}, "metrics": metrics,
            "passed": bool(passed)}
