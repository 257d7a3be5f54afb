"""Thesis §5.6.2: the rubber rod inserted into, then removed from, the helical tube (T = 3000 s)."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.quasi_static import QuasiStaticRod
from catheter_sim_ros.scene import load_scene

from .common import fmt_time, mirror_error


def run(quick: bool = False) -> dict:
    """Insertion/removal by s(t) (5.38), BDF with the analytic Jacobian, T/mu~ = 1000 (quick: 100)."""
    scene = load_scene("helix_tube")
    l = scene.rod.length
    T, mu = (300.0, 3.0) if quick else (3000.0, 3.0)
    solver = QuasiStaticRod(scene.rod, scene.basis, scene.wall, scene.contact, scene.loads,
                            max_segment_length=scene.max_segment_length)
    L_min = 1e-3 * l
    g0 = np.eye(4)

    def inserted(t):
        a = t / T
        s = 2 * l * (0.5 - a) if a <= 0.5 else 2 * l * (a - 0.5)       # (5.38)
        return max(l - s, L_min)

    def boundary(t):
        return inserted(t), g0

    t_eval = np.linspace(0.0, T, 601)
    start = time.perf_counter()
    sol = solver.integrate(np.zeros(solver.size), (0.0, T), boundary, mu, "BDF", "analytic", t_eval=t_eval,
                           breakpoints=(T / 2.0,))
    wall = time.perf_counter() - start
    tips, tip_force, pen, base_force = [], [], [], []
    for t, q in zip(sol.t, sol.y.T):
        ev = solver.evaluate(q, inserted(t), g0, jacobian=False)
        tips.append(ev.kin.positions[-1])
        tip_force.append(np.linalg.norm(ev.contact_force[-1]))
        pen.append(max(float(ev.gap.max()), 0.0))
        base_force.append(ev.base_wrench[:3])
    tips, tip_force, pen = np.array(tips), np.array(tip_force), np.array(pen)
    radius = scene.vessel.get("tube_radius", 0.016)
    mirror = mirror_error(sol.t, tips, T) / l
    in_contact = sol.t[tip_force > 1e-3 * tip_force.max()]
    first, last = (float(in_contact[0]), float(in_contact[-1])) if in_contact.size else (np.nan, np.nan)
    force_mirror = mirror_error(sol.t, tip_force, T) / max(tip_force.max(), 1e-300)
    print(f"T = {T:g} s, mu~ = {mu:g} (T/mu~ = {T / mu:g}), BDF + analytic Jacobian, success = {sol.success}")
    print(f"{'':24} {'ours':>14} {'thesis':>14}")
    print(f"{'wall time':24} {fmt_time(wall):>14} {'8 min' if not quick else '169 s':>14}")
    print(f"{'nfev':24} {sol.nfev:>14d} {'16,405' if not quick else '6,998':>14}")
    print(f"{'njev':24} {sol.njev:>14d} {'1,728' if not quick else '777':>14}")
    print(f"max penetration          {pen.max() * 1e3:.3f} mm = {100 * pen.max() / radius:.2f} % of the tube radius "
          f"(goal <= 5 %)")
    print(f"insertion vs removal     tip paths differ by at most {100 * mirror:.3f} % of l (goal <= 2 %)")
    print(f"tip contact force        first contact t = {first:.0f} s, last t = {last:.0f} s (thesis ~750 / ~2250 s), "
          f"peak {tip_force.max():.3f} N, mirror asymmetry {100 * force_mirror:.2f} % of the peak")
    metrics = {"wall_time_s": wall, "nfev": int(sol.nfev), "njev": int(sol.njev),
               "thesis_wall_time_s": 480.0 if not quick else 169.0, "thesis_nfev": 16405 if not quick else 6998,
               "thesis_njev": 1728 if not quick else 777,
               "speedup_vs_thesis_wall_time": (480.0 if not quick else 169.0) / wall,
               "max_penetration_m": float(pen.max()), "max_penetration_over_radius": float(pen.max() / radius),
               "mirror_error_over_l": mirror, "tip_force_first_contact_s": first, "tip_force_last_contact_s": last,
               "tip_force_peak_N": float(tip_force.max()), "tip_force_mirror_over_peak": force_mirror,
               "success": bool(sol.success)}
    return {"scenario": "helix_insertion", "solver": "BDF analytic", "params": {"T": T, "mu": mu, "length": l},
            "wall_time_s": wall, "sim_time_s": T, "steps": int(sol.t.size),
            "samples": {"t": sol.t.tolist(), "tip": tips.tolist(), "tip_force": tip_force.tolist(),
                        "penetration": pen.tolist()},
            "metrics": metrics,
            "passed": bool(sol.success and pen.max() <= 0.05 * radius and mirror <= 0.02)}
