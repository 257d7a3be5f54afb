"""Static collocation against the Lagrangian solver of ch. 5 (the independent second solver) on a rod the thesis'
benchmarks do not have: a stiff shaft, a soft distal section and a J tip, under gravity and world-frame tip loads;
both solvers timed back to back in the same run."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import CollocationLoads, StaticCollocation
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod, SolverSettings
from catheter_sim_ros.rod import RodModel, Section, TipShape

WORLD = dict(gravity=(0.0, 0.0, -9.81), tip_force=(0.0, 2e-3, -1e-3), tip_moment=(0.0, 1e-4, 0.0))


def run(quick: bool = False) -> dict:
    """Tip difference, and the median solve time from rest (full load at once) of either solver."""
    rod = RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                    Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                   TipShape("j", radius=0.03, angle=1.0))
    col = StaticCollocation(rod, 16, CollocationLoads(**WORLD))
    lag = QuasiStaticRod(rod, StrainBasis(16), None, None, Loads(WORLD["gravity"], WORLD["tip_force"],
                                                                 WORLD["tip_moment"]), max_segment_length=0.0025)
    settings = SolverSettings(max_iterations=100, tolerance=1e-11)
    t_col, t_lag = [], []
    for _ in range(3 if quick else 7):
        t = time.perf_counter()
        rc = col.solve(tolerance=1e-10)
        t_col.append(time.perf_counter() - t)
        t = time.perf_counter()
        rl = lag.equilibrium(np.zeros(lag.size), rod.length, np.eye(4), None, settings)
        t_lag.append(time.perf_counter() - t)
    if not (rc.converged and rl.converged):
        raise RuntimeError(f"collocation: {rc.message}; lagrangian: {rl.message}")
    diff = float(np.linalg.norm(rc.tip_pose[:3, 3] - rl.evaluation.kin.positions[-1]))
    mc, ml = float(np.median(t_col)), float(np.median(t_lag))
    print(f"two sections + J tip, gravity and tip loads: collocation (3 pieces x 16 nodes, {col.size} unknowns) vs "
          f"Lagrangian (16 modes, {lag.size} unknowns, 2.5 mm segments): tips differ by {diff:.2e} m; median solve "
          f"{mc * 1e3:.1f} ms vs {ml * 1e3:.1f} ms (ratio {mc / ml:.2f})")
    return {"scenario": "ch3_sections", "solver": "collocation", "params": {"points_per_piece": 16, "modes": 16},
            "wall_time_s": float(sum(t_col)), "sim_time_s": 0.0, "steps": len(t_col),
            "samples": {"t": [], "tip": [rc.tip_pose[:3, 3].tolist()]},
            "metrics": {"tip_difference_m": diff, "collocation_median_s": mc, "lagrangian_median_s": ml,
                        "collocation_iterations": rc.iterations, "lagrangian_iterations": rl.iterations},
            "passed": bool(diff < 3e-6)}
