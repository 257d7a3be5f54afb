"""Thesis §4.7.2, a rubber rod pushed into a helical tube by a follower force, for three friction coefficients."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.free_free_cases import HELIX, run_helix

FRICTIONS = (0.0, 0.1, 0.2)
#: Per time step in the thesis: 6.16 min at m = 500 (mu = 0) and 4.2 min at m = 400 (mu = 0.1, 0.2).
THESIS_PER_STEP_S = {0.0: 6.16 * 60.0, 0.1: 4.2 * 60.0, 0.2: 4.2 * 60.0}
#: ... and the collocation points it used (full mode reruns ours at these, for the speed at the same m and dt).
THESIS_POINTS = {0.0: 500, 0.1: 400, 0.2: 400}
#: Those runs stop here (s): the rod meets the tube's wall at about 0.06 s, so this times some 30 steps in contact
#: besides the free flight before them (a step in contact costs several times one out of it; the whole run at
#: m = 400-500 would take an hour here).
SAME_M_DURATION = 0.075
#: ... for these frictions (0.2 costs what 0.1 does).
SAME_M_FRICTIONS = (0.0, 0.1)
#: The configuration that runs the whole insertion: the implicit contact (forces as functions of the unknowns) and a
#: Newmark scheme damped just enough (gamma = 0.6, beta = 0.3025) to keep the collocation's spurious modes from
#: growing. The thesis' own (two-stage contact, undamped) is run too, to show where it stops at this m.
ROBUST = {"mode": "implicit", "gamma": 0.6}
THESIS = {"mode": "thesis", "gamma": 0.5}
#: The quasi-static path's friction in the same configuration (issue 11: offer it and compare on the same bench):
#: the elastic-plastic stick-slip law instead of the sliding one; with mu = 0 the two are the same run.
STICK_SLIP = dict(ROBUST, friction_law="stick_slip")
#: The tip has reached the tube's end when it is this close (m) to the end of the centreline along x (the blobby
#: tube is closed there: the tip stops against the cap).
END_REACHED = 0.01


def step_times(r) -> dict:
    """Median wall time per step (s) over a run's steps, over those in contact (penetration > 0 at the step's
    end) and out of it, and the mean over all."""
    walls = np.asarray(r.step_s)[:len(r.t)]
    touching = np.asarray(r.penetration) > 0.0
    med = (lambda w: float(np.median(w)) if len(w) else float("nan"))  # noqa: E731
    return {"median": med(walls), "contact_median": med(walls[touching]), "free_median": med(walls[~touching]),
            "mean": float(np.mean(walls)) if len(walls) else float("nan"), "contact_steps": int(np.sum(touching))}


def _progress(r) -> float:
    """Tip x at the end (m), along the tube's axis."""
    return float(r.tip[-1, 0]) if len(r.t) else float("nan")


def run(quick: bool = False) -> dict:
    """For mu = 0, 0.1, 0.2: the tip's progress along the tube axis, the deepest centreline penetration (the rod
    stays inside while it is below the rod's radius: its axis never leaves the tube by more than its own
    thickness), whether the tip reaches the tube's far end by 0.2125 s (within :data:`END_REACHED` of the end of
    its centreline), and the time per step beside the thesis' (ours at m = 24, the thesis' at 400-500); the same
    with the stick-slip friction law for mu = 0.1, 0.2; and (full mode) our configuration at the thesis' own m
    (500 for mu = 0, 400 for 0.1) to :data:`SAME_M_DURATION`, for the speed at the same m and dt, in contact and
    out of it. Quick: m = 16, the first 0.1 s."""
    points = 16 if quick else 24
    duration = 0.1 if quick else HELIX["duration"]
    rows, metrics, samples = [], {}, {}
    start = time.perf_counter()
    for label, config in (("implicit", ROBUST), ("stick_slip", STICK_SLIP), ("thesis", THESIS)):
        for mu in FRICTIONS:
            if label == "stick_slip" and mu == 0.0:
                continue
            r = run_helix(points, mu, duration=duration, **config)
            rows.append((label, mu, r))
            tag = f"{label}_mu{mu:g}"
            metrics[f"per_step_s_m{points}_dt{HELIX['time_step'] * 1e3:g}ms_{tag}"] = r.per_step_s
            metrics[f"tip_x_end_m_{tag}"] = _progress(r)
            metrics[f"max_penetration_m_{tag}"] = float(np.max(r.penetration)) if len(r.t) else float("nan")
            metrics[f"completed_s_{tag}"] = float(r.t[-1]) if len(r.t) else 0.0
            samples[tag] = {"t": r.t.tolist(), "tip": r.tip.tolist()}
    same_m = []
    if not quick:
        # the speed goal is per step at the thesis' own m and dt (issue 11): our configuration there, to SAME_M_DURATION
        for mu in SAME_M_FRICTIONS:
            m = THESIS_POINTS[mu]
            r = run_helix(m, mu, duration=SAME_M_DURATION, **ROBUST)
            times = step_times(r)
            same_m.append((mu, m, r, times))
            tag = f"implicit_mu{mu:g}"
            dt_tag = f"dt{HELIX['time_step'] * 1e3:g}ms"
            metrics[f"per_step_s_m{m}_{dt_tag}_{tag}"] = times["median"]
            metrics[f"per_step_s_in_contact_m{m}_{dt_tag}_{tag}"] = times["contact_median"]
            metrics[f"mean_step_s_m{m}_{dt_tag}_{tag}"] = times["mean"]
            metrics[f"completed_s_m{m}_{tag}"] = float(r.t[-1]) if len(r.t) else 0.0
    wall = time.perf_counter() - start
    end_x = rows[0][2].tube_end_x
    print(f"helical tube (thesis 4.7.2), m = {points}, dt = {HELIX['time_step'] * 1e3:g} ms, {duration:g} s; "
          f"the tube's centreline ends at x = {end_x:.3f} m")
    print(f"{'contact':>10} {'mu':>4} {'ran to s':>9} {'tip x m':>8} {'depth mm':>9} {'its':>5} {'ms/step':>8} "
          f"{'thesis/ours':>11}  note")
    for label, mu, r in rows:
        depth = float(np.max(r.penetration)) * 1e3 if len(r.t) else float("nan")
        note = f"failed at step {r.failed}: {r.message}" if r.failed is not None else ""
        print(f"{label:>10} {mu:4.1f} {r.t[-1] if len(r.t) else 0:9.4f} {_progress(r):8.4f} {depth:9.3f} "
              f"{r.iterations:5.1f} {r.per_step_s * 1e3:8.1f} {THESIS_PER_STEP_S[mu] / max(r.per_step_s, 1e-12):11.0f}"
              f"  {note}")
    for mu, m, r, tm in same_m:
        note = f"; failed at step {r.failed}: {r.message}" if r.failed is not None else ""
        print(f"at the thesis' m = {m}, mu = {mu:g}, to {SAME_M_DURATION:g} s: ran to {r.t[-1] if len(r.t) else 0:.4f} "
              f"s, {r.iterations:.1f} iterations/step; s per step: median {tm['median']:.3f} (thesis/ours "
              f"{THESIS_PER_STEP_S[mu] / max(tm['median'], 1e-12):.0f}), in contact {tm['contact_median']:.3f} over "
              f"{tm['contact_steps']} steps ({THESIS_PER_STEP_S[mu] / max(tm['contact_median'], 1e-12):.0f}), mean "
              f"{tm['mean']:.3f} ({THESIS_PER_STEP_S[mu] / max(tm['mean'], 1e-12):.0f}){note}")
    robust = [r for label, _, r in rows if label == "implicit"]
    progress = [_progress(r) for r in robust]
    complete = all(r.failed is None for r in robust)
    inside = all(np.max(r.penetration) < HELIX["radius"] for r in robust)
    ordered = progress[0] > progress[1] > progress[2]
    reached = [p >= end_x - END_REACHED for p in progress]
    metrics.update(robust_completed=complete, robust_inside=inside, robust_ordered_by_friction=ordered,
                   robust_only_mu0_reaches_end=bool(reached[0] and not any(reached[1:])), tube_end_x_m=end_x)
    passed = complete and inside and ordered and (quick or metrics["robust_only_mu0_reaches_end"])
    sticky = [r for label, _, r in rows if label == "stick_slip"]
    sticky_progress = [progress[0]] + [_progress(r) for r in sticky]
    metrics.update(stick_slip_completed=all(r.failed is None for r in sticky),
                   stick_slip_inside=all(np.max(r.penetration) < HELIX["radius"] for r in sticky if len(r.t)),
                   stick_slip_ordered_by_friction=bool(sticky_progress[0] > sticky_progress[1] > sticky_progress[2]))
    print(f"implicit: completed {complete}, inside {inside}, ordered by mu {ordered}, reaches the end {reached}; "
          f"stick-slip (mu = 0.1, 0.2): completed {metrics['stick_slip_completed']}, ordered by mu (with mu = 0) "
          f"{metrics['stick_slip_ordered_by_friction']}, tip x against the sliding law's "
          f"{', '.join(f'{a:.4f} / {b:.4f}' for a, b in zip(sticky_progress[1:], progress[1:]))} m; wall {wall:.0f} s")
    first = robust[0]
    return {"scenario": "ch4_helical_friction", "solver": "dynamic (free-free collocation)",
            "params": dict(HELIX, points=points, duration=duration, frictions=list(FRICTIONS), robust=ROBUST,
                           thesis=THESIS, stick_slip=STICK_SLIP, thesis_points=THESIS_POINTS,
                           same_m_duration=SAME_M_DURATION),
            "wall_time_s": wall, "sim_time_s": duration, "steps": int(sum(len(r.t) for _, _, r in rows)),
            "samples": {"t": first.t.tolist(), "tip": first.tip.tolist(), "runs": samples},
            "metrics": metrics, "passed": bool(passed)}
