"""Thesis §3.5.1, helical bending: a 10 m rod with H = diag(1e2, 1e2, 1e2, 1e4, 1e4, 1e4) under a world-frame tip
force n_2 = 50 N and moment c_2 = 200 pi N m, raised together over 300 load steps (Table 3.1), by the static
collocation solver. e_r2 (3.33) is against our shooting method (RK4, 25 mm steps, the thesis' reference), the
convergence in m against our finest collocation run, and the rotations' drift from SO(3) is measured at every node
for both methods (the point of the thesis' test)."""
from __future__ import annotations

import math

import numpy as np

from catheter_sim_ros.collocation import CollocationLoads, StaticCollocation
from catheter_sim_ros.rod import RodModel, Section
from catheter_sim_ros.shooting import Shooting

from .common import collocation_load_path, shooting_load_path

LENGTH = 10.0
#: largest RK4 step of the shooting reference (m): its tip moves 1.3 mm between 50 and 25 mm steps (fourth order:
#: ~0.1 mm error left at 25 mm, 0.001 % of the length)
SHOOTING_STEP = 0.025
THESIS = {10: (0.116, 0.163), 20: (0.0920, 0.677), 30: (0.0261, 1.42), 40: (0.0116, 3.18), 50: (0.0116, 8.78)}


def run(quick: bool = False) -> dict:
    """Tip error against the finest m over the load path, SO(3) drift, time per load step."""
    steps = 30 if quick else 300
    points = [10, 20, 30, 40, 50, 60]
    rod = RodModel((Section(length=LENGTH, youngs_modulus=1e6, outer_radius=0.1,
                            stiffness=(1e2, 1e2, 1e2, 1e4, 1e4, 1e4)),))
    loads = CollocationLoads(tip_force=(0.0, 50.0, 0.0), tip_moment=(0.0, 200.0 * math.pi, 0.0))
    runs = {}
    for m in points:
        results, wall = collocation_load_path(StaticCollocation(rod, m), loads, steps)
        drift = max(float(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max())
                    for R in (r.evaluation.poses[:, :3, :3] for r in results))
        runs[m] = (np.array([r.tip_pose[:3, 3] for r in results]), wall, drift)
    shot, shot_drift, shot_wall = shooting_load_path(Shooting(rod, loads, max_step=SHOOTING_STEP), loads, steps)
    finest = max(points)
    metrics = {"shooting_per_step_s": shot_wall / steps, "shooting_so3_drift": shot_drift}
    print(f"helix, tip force 0 -> 50 N and moment 0 -> 200 pi N m in the world frame, {steps} load steps")
    print(f"{'m':>4} {'e_r2 vs shooting (%)':>21} {'thesis e_r2 (%)':>16} {'tip err vs m=' + str(finest) + ' (%)':>22} "
          f"{'ms/step':>9} {'thesis s/step':>14} {'max |R^T R - I|':>16}")
    for m in points:
        tips, wall, drift = runs[m]
        err = float(100.0 * np.linalg.norm(tips - runs[finest][0], axis=1).max() / LENGTH)
        e_r2 = float(100.0 * np.linalg.norm(tips - shot, axis=1).max() / LENGTH)          # (3.33), tip over the path
        metrics.update({f"tip_error_percent_vs_m{finest}_m{m}": err, f"per_step_s_m{m}": wall / steps,
                        f"so3_drift_m{m}": drift, f"e_r2_percent_m{m}": e_r2})
        e_t, s_t = THESIS.get(m, (float("nan"), float("nan")))
        print(f"{m:4d} {e_r2:21.3e} {e_t:16.4g} {err:22.3e} {wall / steps * 1e3:9.1f} {s_t:14.3g} {drift:16.2e}")
    print(f"shooting (RK4, {SHOOTING_STEP * 1e3:g} mm steps): {shot_wall / steps * 1e3:.1f} ms per load step, "
          f"max |R^T R - I| {shot_drift:.2e}; thesis: shooting 0.598 min in total")
    print("thesis times are per load step on a Xeon W-2245 (quoted, not compared)")
    drift = max(d for _, _, d in runs.values())
    ok = drift <= 1e-10 and all(metrics[f"e_r2_percent_m{m}"] <= 0.02 for m in (40, 50))
    return {"scenario": "ch3_helix", "solver": "collocation",
            "params": {"length": LENGTH, "hookean": [1e2, 1e2, 1e2, 1e4, 1e4, 1e4], "tip_force_N": 50.0,
                       "tip_moment_Nm": 200 * math.pi, "load_steps": steps, "points": points},
            "wall_time_s": sum(w for _, w, _ in runs.values()), "sim_time_s": 1.0, "steps": steps,
            "samples": {"t": (np.arange(1, steps + 1) / steps).tolist(), "tip": runs[finest][0].tolist()},
            "metrics": metrics, "passed": bool(ok)}
