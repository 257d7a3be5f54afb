"""Thesis §3.5.1: a straight rod bent into a circle by a tip moment 0 -> 5 N m (100 load steps)."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.contact import ContactParams
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod, SolverSettings
from catheter_sim_ros.rod import RodModel


def _run(n_modes: int, steps: int):
    rod = RodModel.uniform(1.0, outer_radius=0.01, youngs_modulus=1e8, poissons_ratio=0.3)
    basis = StrainBasis(n_modes)
    EI = rod.sections[0].hookean_diagonal()[1]
    q = np.zeros(basis.size)
    err, tips, ts, iters = 0.0, [], [], 0
    start = time.perf_counter()
    for i in range(1, steps + 1):
        M = 5.0 * i / steps
        # 100 integration nodes, as in the published figure (the default grid is 50)
        solver = QuasiStaticRod(rod, basis, None, ContactParams(nodes=100), loads=Loads(tip_moment=(0.0, M, 0.0)))
        res = solver.equilibrium(q, 1.0, np.eye(4), settings=SolverSettings(tolerance=1e-12, max_iterations=50))
        if not res.converged:
            raise RuntimeError(f"load step {i} did not converge: {res.message}")
        q, iters = res.q, iters + res.iterations
        X = solver.prepare(1.0)[0].X
        k = M / EI
        exact = np.stack([np.sin(k * X) / k, 0 * X, -(1 - np.cos(k * X)) / k], axis=1)   # (3.32)
        r = res.evaluation.kin.positions
        err = max(err, 100.0 * np.linalg.norm(r - exact, axis=1).max() / 1.0)
        tips.append(r[-1].tolist())
        ts.append(i / steps)
    return err, time.perf_counter() - start, iters, ts, tips


def run(quick: bool = False) -> dict:
    """Circle bending, static, e_r1 (3.32) against the analytic circle (thesis: 0.0539 %)."""
    steps = 100
    err1, wall1, it1, ts, tips = _run(1, steps)
    err8, wall8, it8, _, _ = _run(8, steps)
    print(f"{'modes':>6} {'e_r1 (%)':>12} {'wall (s)':>10} {'s/step':>10} {'Newton its':>10}")
    print(f"{1:6d} {err1:12.3e} {wall1:10.3f} {wall1 / steps:10.5f} {it1:10d}")
    print(f"{8:6d} {err8:12.3e} {wall8:10.3f} {wall8 / steps:10.5f} {it8:10d}")
    print("thesis (collocation, m = 1): e_r1 = 0.0539 %, 2.91 s, 0.0291 s/step")
    return {"scenario": "circle_bending", "solver": "newton",
            "params": {"length": 1.0, "radius": 0.01, "E": 1e8, "tip_moment_max": 5.0, "load_steps": steps,
                       "modes": [1, 8]},
            "wall_time_s": wall1, "sim_time_s": 1.0, "steps": steps, "samples": {"t": ts, "tip": tips},
            "metrics": {"e_r1_percent": err1, "e_r1_percent_8_modes": err8, "wall_time_s_1_mode": wall1,
                        "wall_time_s_8_modes": wall8, "thesis_e_r1_percent": 0.0539, "thesis_wall_time_s": 2.91},
            "passed": bool(err1 <= 0.01 and err8 <= 0.01)}
