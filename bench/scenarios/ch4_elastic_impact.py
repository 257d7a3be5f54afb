"""Thesis §4.7.1, elastic longitudinal impact of a free-free rod on a plane, against the analytic solution."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.free_free_cases import IMPACT, impact_solution, impact_stiffness, run_impact

#: Per time step in the thesis (1.69 min at m = 300, all three time steps together, Xeon W-2245 at 3.9 GHz).
THESIS_PER_STEP_S = 1.69 * 60.0
TIME_STEPS = (2.5e-3, 2e-3, 1e-3)
#: The thesis' tolerances of the issue: duration, rebound and compression within 5 %, force within 10 %.
TOLERANCE = {"duration_s": 0.05, "rebound_velocity_mps": 0.05, "max_compression_m": 0.05, "tip_force_N": 0.10}


def run(quick: bool = False) -> dict:
    """For Delta t in 2.5, 2 and 1 ms at the thesis' m = 300 (quick: m = 48) with the thesis' two-stage contact
    (penalty rho A c / Delta t), and at 2 ms with the implicit contact (100 times stiffer): first contact, contact
    duration, rebound velocity, maximum compression and peak tip force against the analytic solution, and the wall
    time per step beside the thesis'."""
    points = 48 if quick else 300
    exact = impact_solution(**IMPACT)
    runs = {}
    start = time.perf_counter()
    for dt in TIME_STEPS:
        runs[("thesis", dt)] = run_impact(points, dt)
    runs[("implicit", 2e-3)] = run_impact(points, 2e-3, mode="implicit")
    wall = time.perf_counter() - start
    print(f"elastic impact (thesis 4.7.1), m = {points}; analytic: contact at {exact.first_contact_s:.3f} s for "
          f"{exact.duration_s:.3f} s, rebound {exact.rebound_velocity_mps:.2f} m/s, compression "
          f"{exact.max_compression_m:.3f} m, tip force {exact.tip_force_N:.0f} N")
    print(f"{'contact':>9} {'dt ms':>6} {'lambda N/m':>11} {'first s':>8} {'dur s':>7} {'v_out':>7} {'compr m':>8} "
          f"{'F_tip N':>8} {'its':>5} {'ms/step':>8} {'thesis/ours':>11}")
    metrics, errors, samples = {}, {}, {}
    passed = True
    for (mode, dt), r in runs.items():
        lam = impact_stiffness(IMPACT["area"], IMPACT["youngs_modulus"], IMPACT["density"], dt) * \
            (100.0 if mode == "implicit" else 1.0)
        tag = f"m{points}_dt{dt * 1e3:g}ms" + ("_implicit" if mode == "implicit" else "")
        metrics[f"per_step_s_{tag}"] = r.per_step_s
        m = r.measured
        if m is None:
            print(f"{mode:>9} {dt * 1e3:6.2f} failed at step {r.failed}: {r.message}")
            passed = False
            continue
        print(f"{mode:>9} {dt * 1e3:6.2f} {lam:11.3g} {m.first_contact_s:8.4f} {m.duration_s:7.4f} "
              f"{m.rebound_velocity_mps:7.3f} {m.max_compression_m:8.4f} {m.tip_force_N:8.0f} {r.iterations:5.2f} "
              f"{r.per_step_s * 1e3:8.2f} {THESIS_PER_STEP_S / r.per_step_s:11.0f}")
        err = {k: abs(getattr(m, k) - getattr(exact, k)) / abs(getattr(exact, k)) for k in TOLERANCE}
        errors[tag] = err
        samples[tag] = {"t": r.t.tolist(), "tip_x": r.tip_x.tolist(), "tip_force": r.tip_force.tolist(),
                        "velocity": r.velocity.tolist()}
        if mode == "thesis" and dt == 2e-3:
            metrics.update(contact_duration_s=m.duration_s, rebound_velocity_mps=m.rebound_velocity_mps,
                           max_compression_m=m.max_compression_m, peak_tip_force_N=m.tip_force_N,
                           first_contact_s=m.first_contact_s)
            passed &= all(err[k] <= TOLERANCE[k] for k in TOLERANCE)
    shrinking = {}
    for k in ("duration_s", "rebound_velocity_mps", "max_compression_m"):
        e = [errors.get(f"m{points}_dt{dt * 1e3:g}ms", {}).get(k, np.inf) for dt in TIME_STEPS]
        shrinking[k] = bool(e[0] > e[1] > e[2])
        metrics[f"error_shrinks_with_dt_{k}"] = shrinking[k]
    passed &= all(shrinking.values())
    metrics["thesis_per_step_s"] = THESIS_PER_STEP_S
    ref = metrics.get(f"per_step_s_m{points}_dt2ms")
    if ref:
        metrics["speedup_vs_thesis_dt2ms"] = THESIS_PER_STEP_S / ref
    print("relative errors:", {tag: {k: round(v, 4) for k, v in e.items()} for tag, e in errors.items()})
    print(f"errors shrink with dt: {shrinking}; wall {wall:.1f} s")
    t = runs[("thesis", 2e-3)].t
    tip = [[x, 0.0, 0.0] for x in runs[("thesis", 2e-3)].tip_x]
    return {"scenario": "ch4_elastic_impact", "solver": "dynamic (free-free collocation)",
            "params": dict(IMPACT, points=points, time_steps=list(TIME_STEPS), contact="thesis two-stage",
                           contact_nodes=2, newmark="beta 1/4, gamma 1/2"),
            "wall_time_s": wall, "sim_time_s": 0.45, "steps": int(sum(len(r.t) for r in runs.values())),
            "samples": {"t": t.tolist(), "tip": tip, "runs": samples},
            "metrics": metrics, "relative_errors": errors, "passed": bool(passed)}
