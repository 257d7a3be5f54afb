"""What one residual and one Jacobian of the quasi-static rod cost, compiled kernels against the NumPy reference."""
from __future__ import annotations

import copy
import time

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.profile import DEMO_PROFILE, load_profile
from catheter_sim_ros.quasi_static import QuasiStaticRod


def _visited(scene: str, ticks: int, stride: int):
    """The arguments of every ``stride``-th residual evaluation of a run: the README demo's profile on the default
    scene, a 10 mm/s advance elsewhere (so the states are those the solver really meets: in contact, with friction
    anchors, mid-Newton)."""
    sim = Simulation.from_yaml(scene)
    rod = sim.stepper.rod
    seen = []
    evaluate = rod.evaluate
    count = [0]

    def record(q, L, g0, anchors=None, jacobian=True, keep_contact_derivatives=False):
        count[0] += 1
        if count[0] % stride == 0:
            a = tuple(x.copy() for x in anchors) if isinstance(anchors, tuple) else (
                None if anchors is None else anchors.copy())
            seen.append((np.array(q, copy=True), L, g0.copy(), a))
        return evaluate(q, L, g0, anchors, jacobian, keep_contact_derivatives)

    rod.evaluate = record
    if scene == "carotid":
        profile = load_profile(DEMO_PROFILE)
        rates = [(seg.insertion_rate or 0.0, seg.rotation_rate or 0.0)
                 for seg in (profile.at((k + 0.5) * 0.01)[1] for k in range(ticks))]
    else:
        sim.move_to(insertion=0.005)
        seen.clear()
        rates = [(0.01, 0.0)] * ticks
    for v, w in rates:
        sim.command(insertion_rate=v, rotation_rate=w)
        sim.step(0.01)
    del rod.evaluate
    return rod, seen


def _time(rod: QuasiStaticRod, states, repeats: int):
    """Median wall time (s) of a residual (with the contact derivatives Newton keeps) and of the Jacobian added to
    it, over the states, best of ``repeats`` passes per state."""
    res, jac = [], []
    for q, L, g0, anchors in states:
        rod.prepare(L)                                   # the grid is cached in a run; not what is measured
        best_r, best_j = np.inf, np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            ev = rod.evaluate(q, L, g0, anchors, jacobian=False, keep_contact_derivatives=True)
            t1 = time.perf_counter()
            rod.add_jacobian(ev)
            t2 = time.perf_counter()
            best_r, best_j = min(best_r, t1 - t0), min(best_j, t2 - t1)
        res.append(best_r)
        jac.append(best_j)
    return float(np.median(res)), float(np.median(jac))


def run(quick: bool = False) -> dict:
    """Residual and Jacobian on the states the default demo (carotid) and the catheter_tube advance visit, with the
    numba kernels and with the NumPy reference code (``QuasiStaticRod(compiled=False)``), in the same run; and the
    largest difference between the two (relative to the largest entry), over the states where Q_e is not zero."""
    metrics = {}
    print(f"{'scene':14} {'states':>6} {'touch':>6} {'residual':>20} {'Jacobian':>20} {'iteration':>10} "
          f"{'max rel diff':>14}")
    print(f"{'':14} {'':>6} {'':>6} {'kernels':>9} {'NumPy':>10} {'kernels':>9} {'NumPy':>10} {'speed-up':>10}"
          f" {'Q_e':>6} {'dG/dq':>7}")
    for scene in ("carotid", "catheter_tube"):
        fast, states = _visited(scene, 400 if quick else (2000 if scene == "carotid" else 900), 20 if quick else 15)
        ref = copy.copy(fast)
        ref.compiled = False
        diff_g, diff_j, touching = 0.0, 0.0, 0
        for q, L, g0, anchors in states:
            a = fast.evaluate(q, L, g0, anchors, jacobian=True)
            b = ref.evaluate(q, L, g0, anchors, jacobian=True)
            touching += bool(np.any(b.gap > 0))
            if np.all(np.isfinite(b.residual)) and np.abs(b.Qe).max() > 0:
                diff_g = max(diff_g, float(np.abs(a.Qe - b.Qe).max() / np.abs(b.Qe).max()))
                diff_j = max(diff_j, float(np.abs(a.jacobian - b.jacobian).max() / np.abs(b.jacobian).max()))
        repeats = 2 if quick else 3
        r_fast, j_fast = _time(fast, states, repeats)
        r_ref, j_ref = _time(ref, states, repeats)
        speedup = (r_ref + j_ref) / (r_fast + j_fast)
        print(f"{scene:14} {len(states):6d} {touching:6d} {r_fast * 1e3:7.3f}ms {r_ref * 1e3:8.3f}ms "
              f"{j_fast * 1e3:7.3f}ms "
              f"{j_ref * 1e3:8.3f}ms {speedup:9.2f}x {diff_g:6.0e} {diff_j:7.0e}")
        metrics.update({f"{scene}_states": len(states), f"{scene}_states_in_contact": touching,
                        f"{scene}_residual_ms_kernels": r_fast * 1e3,
                        f"{scene}_residual_ms_numpy": r_ref * 1e3, f"{scene}_jacobian_ms_kernels": j_fast * 1e3,
                        f"{scene}_jacobian_ms_numpy": j_ref * 1e3, f"{scene}_iteration_speedup": speedup,
                        f"{scene}_max_rel_diff_generalized_force": diff_g, f"{scene}_max_rel_diff_jacobian": diff_j})
    return {"solver": "newton", "params": {"quick": quick}, "metrics": metrics,
            "passed": all(metrics[f"{s}_max_rel_diff_jacobian"] < 1e-6 for s in ("carotid", "catheter_tube"))}
