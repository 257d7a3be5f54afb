"""Thesis §3.5.1, circular bending by a tip moment (0 -> 5 N m, 100 load steps) with the static collocation solver."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.collocation import CollocationLoads, StaticCollocation
from catheter_sim_ros.rod import RodModel

from .common import collocation_load_path

STEPS = 100


def run(quick: bool = False) -> dict:
    """e_r1 (3.32) against the analytic circle, and the time per load step (thesis: 0.0539 %, 29.1 ms per step on
    a Xeon W-2245; quoted, not compared). The stress is constant, so 2 nodes are exact (the thesis used m = 1)."""
    rod = RodModel.uniform(1.0, outer_radius=0.01, youngs_modulus=1e8, poissons_ratio=0.3)
    EI = rod.sections[0].hookean_diagonal()[1]
    solver = StaticCollocation(rod, 2)
    results, wall = collocation_load_path(solver, CollocationLoads(tip_moment=(0.0, 5.0, 0.0)), STEPS)
    X = solver.grid.X
    err, tips = 0.0, []
    for k, res in enumerate(results, start=1):
        kappa = 5.0 * k / STEPS / EI
        exact = np.stack([np.sin(kappa * X) / kappa, 0 * X, -(1 - np.cos(kappa * X)) / kappa], axis=1)
        r = res.evaluation.poses[:, :3, 3]
        err = max(err, 100.0 * np.linalg.norm(r - exact, axis=1).max() / rod.length)
        tips.append(r[-1].tolist())
    print(f"circle bending, tip moment 0 -> 5 N m, {STEPS} load steps, m = 2: e_r1 = {err:.2e} %, "
          f"{wall / STEPS * 1e3:.2f} ms/step, {wall:.3f} s   (thesis: 0.0539 %, 29.1 ms/step, 2.91 s)")
    return {"scenario": "ch3_circle", "solver": "collocation",
            "params": {"length": 1.0, "radius": 0.01, "E": 1e8, "tip_moment_max": 5.0, "load_steps": STEPS,
                       "points": 2},
            "wall_time_s": wall, "sim_time_s": 1.0, "steps": STEPS,
            "samples": {"t": (np.arange(1, STEPS + 1) / STEPS).tolist(), "tip": tips},
            "metrics": {"e_r1_percent": err, "per_step_s": wall / STEPS, "thesis_e_r1_percent": 0.0539,
                        "thesis_per_step_s": 0.0291},
            "passed": bool(err <= 0.01)}
