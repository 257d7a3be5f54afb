"""Thesis §3.5.1, bending by a follower tip force (0 -> 130 kN, 100 load steps): Tables 3.2 and 3.3 with the static
collocation solver. e_r2 (3.33) is against our shooting method (RK4, 0.5 m steps, as the thesis' reference), the
convergence in m against our finest run (m = 80), and Table 3.3's e_Lambda(m, m + 10) needs no reference."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.collocation import CollocationLoads, StaticCollocation
from catheter_sim_ros.rod import RodModel
from catheter_sim_ros.shooting import Shooting

from .common import collocation_load_path, shooting_load_path

STEPS = 100
LENGTH = 100.0
#: Table 3.3's stress components (the thesis names them by their strains): K_3, Gamma_1, Gamma_2.
COMPONENTS = {"K3": 2, "Gamma1": 3, "Gamma2": 4}
#: RK4 step of the shooting reference (m): its tip moves 0.08 mm between 1 m and 0.5 m steps (1e-6 of the length)
SHOOTING_STEP = 0.5
THESIS_E_R2 = {10: 19.2, 20: 0.578, 30: 0.0682, 40: 0.0672, 50: 0.0672, 60: 0.0672, 70: 0.0672, 80: 0.0672}


def run(quick: bool = False) -> dict:
    """Tip error against m = 80 over all load steps, time per step, and e_Lambda (3.34) between m and m + 10."""
    rod = RodModel.uniform(LENGTH, outer_radius=0.57, youngs_modulus=4.015e8, poissons_ratio=0.3)
    loads = CollocationLoads(follower_tip_wrench=(0.0, 0.0, 0.0, 0.0, 130e3, 0.0))
    points = [10, 20, 30, 40, 50, 60, 70, 80]
    if quick:
        points = [10, 20, 30, 40]
    runs = {}
    for m in points:
        solver = StaticCollocation(rod, m, max_segment_length=1.0)
        results, wall = collocation_load_path(solver, loads, STEPS)
        runs[m] = (solver, results, wall)
    shot, _, shot_wall = shooting_load_path(Shooting(rod, loads, max_step=SHOOTING_STEP), loads, STEPS)
    finest = max(points)
    tips = {m: np.array([r.tip_pose[:3, 3] for r in res]) for m, (_, res, _) in runs.items()}
    xq, wq = np.polynomial.legendre.leggauss(200)
    Xq, wq = 0.5 * LENGTH * (xq + 1.0), 0.5 * LENGTH * wq
    metrics = {"shooting_per_step_s": shot_wall / STEPS}
    print(f"follower tip force 0 -> 130 kN, {STEPS} load steps")
    print(f"{'m':>4} {'e_r2 vs shooting (%)':>21} {'tip err vs m=' + str(finest) + ' (%)':>22} {'thesis e_r2 (%)':>16} "
          f"{'ms/step':>9} "
          + " ".join(f"{'e_L(m,m+10) ' + k:>20}" for k in COMPONENTS))
    for m in points:
        solver, results, wall = runs[m]
        err = float(100.0 * np.linalg.norm(tips[m] - tips[finest], axis=1).max() / LENGTH)
        e_r2 = float(100.0 * np.linalg.norm(tips[m] - shot, axis=1).max() / LENGTH)
        metrics[f"tip_error_percent_vs_m{finest}_m{m}"] = err
        metrics[f"e_r2_percent_m{m}"] = e_r2
        metrics[f"per_step_s_m{m}"] = wall / STEPS
        row = [f"{m:4d} {e_r2:21.3e} {err:22.3e} {THESIS_E_R2[m]:16.4g} {wall / STEPS * 1e3:9.2f}"]
        if m + 10 in runs:
            other_solver, other, _ = runs[m + 10]
            diff = np.stack([solver.stress_at(a.x, Xq) - other_solver.stress_at(b.x, Xq)
                             for a, b in zip(results, other)])                       # (steps, nq, 6)
            for name, c in COMPONENTS.items():
                e = float(np.mean(np.sum(wq[None, :] * diff[:, :, c] ** 2, axis=1)))   # (3.34)
                metrics[f"e_lambda_{name}_m{m}_m{m + 10}"] = e
                row.append(f"{e:20.3e}")
        print(" ".join(row))
    print("thesis Table 3.3, e_L(m, m+10) K3: 2.39e12 (10,20), 5.06e8 (20,30), 1.44e4 (30,40), 0.327 (40,50), "
          "5.1e-6 (50,60), 3.96e-9 (60,70), 2.09e-9 (70,80); Table 3.2 time at m = 30: 68.5 ms/step (Xeon W-2245)")
    print(f"shooting (RK4, {SHOOTING_STEP} m steps): {shot_wall / STEPS * 1e3:.1f} ms per load step")
    ok = all(metrics[f"e_r2_percent_m{m}"] <= 0.07 for m in points if m >= 30)
    return {"scenario": "ch3_follower", "solver": "collocation",
            "params": {"length": LENGTH, "radius": 0.57, "E": 4.015e8, "poissons_ratio": 0.3,
                       "follower_force_max_N": 130e3, "load_steps": STEPS, "points": points},
            "wall_time_s": sum(w for _, _, w in runs.values()), "sim_time_s": 1.0, "steps": STEPS,
            "samples": {"t": (np.arange(1, STEPS + 1) / STEPS).tolist(), "tip": tips[finest].tolist()},
            "metrics": metrics, "passed": bool(ok)}
