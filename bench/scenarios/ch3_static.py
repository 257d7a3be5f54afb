"""Thesis §3.5.1, static collocation: circle bending by a tip moment, bending by a follower tip force (with the
convergence in the nodes of Table 3.2), and a rod with sections and a J tip under gravity against the Lagrangian
solver of ch. 5 (the independent second solver), timed in the same run."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import CollocationLoads, StaticCollocation
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod, SolverSettings
from catheter_sim_ros.rod import RodModel, Section, TipShape


def _load_path(solver: StaticCollocation, loads, steps: int):
    """Solve at k/steps of ``loads`` for k = 1..steps, warm-started; tip positions, node poses, wall time."""
    x = np.zeros(solver.size)
    tips, poses, its = [], [], 0
    start = time.perf_counter()
    for k in range(1, steps + 1):
        res = solver.solve(x, loads.scaled(k / steps), tolerance=1e-10)
        if not res.converged:
            raise RuntimeError(f"load step {k}: {res.message}")
        x, its = res.x, its + res.iterations
        tips.append(res.tip_pose[:3, 3].copy())
        poses.append(res.evaluation.poses)
    return np.array(tips), poses, time.perf_counter() - start, its


def _circle(steps: int) -> dict:
    rod = RodModel.uniform(1.0, outer_radius=0.01, youngs_modulus=1e8, poissons_ratio=0.3)
    EI = rod.sections[0].hookean_diagonal()[1]
    solver = StaticCollocation(rod, 2)                                   # the stress is constant: 2 nodes suffice
    _, poses, wall, its = _load_path(solver, CollocationLoads(tip_moment=(0.0, 5.0, 0.0)), steps)
    err = 0.0
    X = solver.grid.X
    for k, g in enumerate(poses, start=1):
        kappa = 5.0 * k / steps / EI
        exact = np.stack([np.sin(kappa * X) / kappa, 0 * X, -(1 - np.cos(kappa * X)) / kappa], axis=1)
        err = max(err, 100.0 * np.linalg.norm(g[:, :3, 3] - exact, axis=1).max())       # e_r1 (3.32)
    return {"e_r1_percent": err, "wall_s": wall, "s_per_step": wall / steps, "iterations": its}


def _follower(points: list[int], steps: int) -> dict:
    rod = RodModel.uniform(100.0, outer_radius=0.57, youngs_modulus=4.015e8, poissons_ratio=0.3)
    loads = CollocationLoads(follower_tip_wrench=(0.0, 0.0, 0.0, 0.0, 130e3, 0.0))
    out = {}
    for m in points:
        tips, _, wall, its = _load_path(StaticCollocation(rod, m, max_segment_length=1.0), loads, steps)
        out[m] = {"tips": tips, "wall_s": wall, "s_per_step": wall / steps, "iterations": its}
    finest = out[max(points)]["tips"]
    for m in points:
        out[m]["tip_e_r2_percent_vs_finest"] = float(100.0 * np.linalg.norm(out[m]["tips"] - finest, axis=1).max()
                                                     / 100.0)
    return out


def _sections_vs_lagrangian(repeats: int) -> dict:
    rod = RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                    Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                   TipShape("j", radius=0.03, angle=1.0))
    world = dict(gravity=(0.0, 0.0, -9.81), tip_force=(0.0, 2e-3, -1e-3), tip_moment=(0.0, 1e-4, 0.0))
    col = StaticCollocation(rod, 16, CollocationLoads(**world))
    lag = QuasiStaticRod(rod, StrainBasis(16), None, None, Loads(world["gravity"], world["tip_force"],
                                                                 world["tip_moment"]), max_segment_length=0.0025)
    settings = SolverSettings(max_iterations=100, tolerance=1e-11)
    t_col, t_lag = [], []
    for _ in range(repeats):                               # from rest, the full load at once, back to back
        t = time.perf_counter()
        rc = col.solve(tolerance=1e-10)
        t_col.append(time.perf_counter() - t)
        t = time.perf_counter()
        rl = lag.equilibrium(np.zeros(lag.size), rod.length, np.eye(4), None, settings)
        t_lag.append(time.perf_counter() - t)
    assert rc.converged and rl.converged
    return {"tip_difference_m": float(np.linalg.norm(rc.tip_pose[:3, 3] - rl.evaluation.kin.positions[-1])),
            "collocation_median_s": float(np.median(t_col)), "lagrangian_median_s": float(np.median(t_lag)),
            "collocation_unknowns": col.size, "lagrangian_unknowns": lag.size,
            "collocation_iterations": rc.iterations, "lagrangian_iterations": rl.iterations}


def run(quick: bool = False) -> dict:
    """Static collocation benchmarks; the thesis' figures are from another machine (Xeon W-2245), quoted only."""
    steps = 100
    circle = _circle(steps)
    print(f"circle bending (tip moment 0 -> 5 N m, {steps} load steps, m = 2): e_r1 = {circle['e_r1_percent']:.2e} %, "
          f"{circle['s_per_step'] * 1e3:.2f} ms/step   (thesis: 0.0539 %, 29.1 ms/step)")
    points = [10, 30] if quick else [10, 20, 30, 40, 60, 80]
    follower = _follower(points, steps)
    print(f"follower tip force 0 -> 130 kN, {steps} load steps; tip e_r2 against m = {max(points)}:")
    print(f"{'m':>4} {'tip e_r2 (%)':>13} {'ms/step':>9} {'Newton its':>10}")
    for m in points:
        f = follower[m]
        print(f"{m:4d} {f['tip_e_r2_percent_vs_finest']:13.3e} {f['s_per_step'] * 1e3:9.2f} {f['iterations']:10d}")
    print("thesis Table 3.2 (vs its shooting method): m = 10: 19.2 %, m = 30: 0.0682 %, 68.5 ms/step")
    sections = _sections_vs_lagrangian(3 if quick else 7)
    t_col, t_lag = sections["collocation_median_s"], sections["lagrangian_median_s"]
    print(f"two sections + J tip, gravity and tip loads: collocation (m = 16 per piece, "
          f"{sections['collocation_unknowns']} unknowns) vs Lagrangian (16 modes, {sections['lagrangian_unknowns']} "
          f"unknowns): tips differ by {sections['tip_difference_m']:.2e} m; median solve {t_col * 1e3:.1f} ms vs "
          f"{t_lag * 1e3:.1f} ms (ratio {t_col / t_lag:.2f})")
    metrics = {"circle_e_r1_percent": circle["e_r1_percent"], "circle_s_per_step": circle["s_per_step"],
               "thesis_circle_e_r1_percent": 0.0539, "thesis_circle_s_per_step": 0.0291,
               "thesis_follower_m30_e_r2_percent": 0.0682, "thesis_follower_m30_s_per_step": 0.0685}
    for m in points:
        metrics[f"follower_m{m}_tip_e_r2_percent"] = follower[m]["tip_e_r2_percent_vs_finest"]
        metrics[f"follower_m{m}_s_per_step"] = follower[m]["s_per_step"]
    metrics.update({f"sections_{k}": v for k, v in sections.items()})
    tips = follower[points[-1]]["tips"]
    return {"scenario": "ch3_static", "solver": "collocation",
            "params": {"load_steps": steps, "follower_points": points, "sections_points_per_piece": 16},
            "wall_time_s": circle["wall_s"] + sum(f["wall_s"] for f in follower.values()), "sim_time_s": 1.0,
            "steps": steps, "samples": {"t": (np.arange(1, steps + 1) / steps).tolist(), "tip": tips.tolist()},
            "metrics": metrics,
            "passed": bool(circle["e_r1_percent"] < 1e-6 and follower[30]["tip_e_r2_percent_vs_finest"] < 0.0682
                           and sections["tip_difference_m"] < 3e-6)}
