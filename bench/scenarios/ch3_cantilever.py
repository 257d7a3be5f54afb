"""Thesis §3.5.2, the cantilever beam: a straight steel rod (l = 1 m, square 10 mm, E = 210 GPa, rho = 7800 kg/m^3,
nu = 0.2) under a tip force of -10 N (z) for 0.5 s, from rest. Dynamic collocation against the dynamic Lagrangian
model (8 Legendre modes per strain, our second independent solver) and against the linear Euler-Bernoulli modal
solution (exact, and integrated by the same Newmark scheme) and against the shooting method (RK4, 10 mm steps); at
Delta t = 0.5 ms, the smallest m that converges on the default Lobatto nodes and on the thesis' (the roots of T_m,
(3.8)), and how far shooting gets in a wall-time budget. First the linear stability of both node sets: the largest
per-step growth of a mode of the rod linearised at rest."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.analytic import cantilever_step_response
from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import CollocationLoads, DynamicCollocation
from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian
from catheter_sim_ros.rod import RodModel
from catheter_sim_ros.shooting import Shooting

from .common import collocation_entry, dynamic_run, rest_amplification, rod_distance_percent

LENGTH, SIDE, E, RHO, NU, FORCE, DURATION = 1.0, 0.01, 210e9, 7800.0, 0.2, -10.0, 0.5
#: the thesis' times per step (s) on a 3.9 GHz Xeon W-2245: collocation m = 30 at 2 ms, m = 70 at 0.5 ms
THESIS_PER_STEP = {(30, 0.002): 1.27, (70, 0.0005): 15.9}
LAGRANGIAN_SEGMENT = 0.005
SHOOTING_STEP = 0.01
#: wall-time budget of the shooting run at 0.5 ms (s): about 20 Newton iterations per step there, 1.8 s per step
SHOOTING_BUDGET_S = 120.0
THESIS_SHOOTING_PER_STEP = {0.002: 0.749}


def euler_bernoulli_tip(t: np.ndarray, dt: float | None = None) -> np.ndarray:
    """Tip deflection (m) of the linear Euler-Bernoulli cantilever under the step force (exact, or each mode
    integrated by the same Newmark scheme with ``dt``)."""
    return cantilever_step_response(t, LENGTH, E * SIDE ** 4 / 12.0, RHO * SIDE ** 2, FORCE, dt)


def run(quick: bool = False) -> dict:
    """Cantilever under a step tip force: collocation vs the dynamic Lagrangian model and Euler-Bernoulli; the
    smallest m that converges at 0.5 ms."""
    rod = RodModel.uniform(LENGTH, shape="square", side=SIDE, youngs_modulus=E, poissons_ratio=NU, density=RHO)
    loads = CollocationLoads(tip_force=(0.0, 0.0, FORCE))
    duration = 0.1 if quick else DURATION
    plan = {0.002: [30], 0.0005: [20, 30, 40, 70, (30, "roots"), (40, "roots"), (70, "roots")]}
    if quick:
        plan = {0.002: [30], 0.0005: [20, (40, "roots")]}
    metrics, runs, lagrangian = {}, {}, {}
    for dt, points in plan.items():
        metrics.update({f"{k}_dt{dt:g}": v for k, v in rest_amplification(
            rod, dt, sorted({collocation_entry(p)[0] for p in points})).items()})
    wall = 0.0
    print(f"cantilever, tip force {FORCE} N for {duration} s from rest (l^2 sqrt(rho A / EI) = "
          f"{LENGTH ** 2 * np.sqrt(RHO * SIDE ** 2 / (E * SIDE ** 4 / 12)):.4f} s; thesis 0.0667 s)")
    print(f"{'method':>22} {'dt (ms)':>8} {'result':>30} {'ms/step':>9} {'thesis s/step':>14} {'speed-up':>9} "
          f"{'e vs EB-Newmark (%l)':>21} {'e vs EB exact (%l)':>19} {'e_r3 vs Lagr. (%)':>18}")
    for dt, points in plan.items():
        steps = int(round(duration / dt))
        t = dt * np.arange(1, steps + 1)
        exact, discrete = euler_bernoulli_tip(t), euler_bernoulli_tip(t, dt)
        lag = DynamicLagrangian(rod, StrainBasis(8), loads, time_step=dt, max_segment_length=LAGRANGIAN_SEGMENT)
        lagrangian[dt] = dynamic_run(lag, lag.rest(), steps)
        rows = [("lagrangian (8 modes)", None, lagrangian[dt])]
        shooting = Shooting(rod, loads, max_step=SHOOTING_STEP, time_step=dt)
        shot = dynamic_run(shooting, shooting.rest(np.zeros(6)), steps,
                           budget_s=None if dt >= 0.002 else (10.0 if quick else SHOOTING_BUDGET_S))
        rows.append(("shooting", "shooting", shot))
        for entry in points:
            m, node_set, key, shown = collocation_entry(entry)
            solver = DynamicCollocation(rod, m, loads, time_step=dt, node_set=node_set)
            runs[(key, dt)] = dynamic_run(solver, solver.rest(np.zeros(solver.size)), steps)
            label = f"collocation m = {m}" if node_set == "lobatto" else f"coll. m = {shown}"
            rows.append((label, key, runs[(key, dt)]))
        for name, m, r in rows:
            wall += r["wall_s"]
            k = len(r["positions"])
            per_step = float(np.median(r["step_s"]))
            result = "converged" if r["failed_at"] is None else f"failed at t = {(r['failed_at'] + 1) * dt:.4f} s"
            if r.get("stopped_at") is not None:
                result = f"ok to t = {r['stopped_at'] * dt:.3f} s (budget)"
            tip = r["positions"][:, -1, 2] if k else np.zeros(0)
            e_disc = 100.0 * float(np.abs(tip - discrete[:k]).max()) / LENGTH if k else float("nan")
            e_exact = 100.0 * float(np.abs(tip - exact[:k]).max()) / LENGTH if k else float("nan")
            e_r3 = float("nan") if m is None else rod_distance_percent(r, lagrangian[dt], LENGTH)
            thesis = THESIS_SHOOTING_PER_STEP.get(dt) if m == "shooting" else THESIS_PER_STEP.get((m, dt))
            speedup = f"{thesis / per_step:9.0f}" if thesis else f"{'':>9}"
            print(f"{name:>22} {dt * 1e3:8.2f} {result:>30} {per_step * 1e3:9.2f} "
                  f"{(f'{thesis:.3g}' if thesis else ''):>14} {speedup} {e_disc:21.4f} {e_exact:19.4f} "
                  f"{e_r3:18.4f}")
            tag = "lagrangian" if m is None else ("shooting" if m == "shooting" else f"m{m}")
            metrics[f"per_step_s_{tag}_dt{dt:g}"] = per_step
            metrics[f"converged_{tag}_dt{dt:g}"] = r["failed_at"] is None and r.get("stopped_at") is None
            if r.get("stopped_at") is not None:
                metrics[f"reached_s_{tag}_dt{dt:g}"] = r["stopped_at"] * dt
            if r["failed_at"] is None:
                metrics[f"e_vs_euler_bernoulli_newmark_percent_{tag}_dt{dt:g}"] = e_disc
                metrics[f"e_vs_euler_bernoulli_percent_{tag}_dt{dt:g}"] = e_exact
                if m is not None:
                    metrics[f"e_r3_percent_{tag}_dt{dt:g}"] = e_r3
        if dt == 0.002:
            metrics["tip_difference_m_shooting_vs_m30_dt0.002"] = float(np.linalg.norm(
                shot["positions"][:, -1] - runs[(30, dt)]["positions"][:len(shot["positions"]), -1], axis=1).max())
    converging = [m for m in plan[0.0005] if isinstance(m, int) and runs[(m, 0.0005)]["failed_at"] is None]
    metrics["smallest_converging_m_dt0.0005"] = min(converging) if converging else None
    roots = [m for m, node_set, key, _ in map(collocation_entry, plan[0.0005])
             if node_set == "roots" and runs[(key, 0.0005)]["failed_at"] is None]
    metrics["smallest_converging_m_roots_dt0.0005"] = min(roots) if roots else None
    print(f"smallest m that converges at dt = 0.5 ms: {metrics['smallest_converging_m_dt0.0005']} (Lobatto nodes), "
          f"{metrics['smallest_converging_m_roots_dt0.0005']} (the thesis' roots) of those tried (thesis: 70); "
          "thesis shooting: converges at 2 ms, fails at 0.5 ms")
    reference = runs[(plan[0.002][0], 0.002)]
    ok = (reference["failed_at"] is None
          and metrics.get(f"e_r3_percent_m{plan[0.002][0]}_dt0.002", 1.0) < 0.01
          and bool(converging))
    t = 0.002 * np.arange(1, len(reference["positions"]) + 1)
    return {"scenario": "ch3_cantilever", "solver": "collocation",
            "params": {"length": LENGTH, "side": SIDE, "E": E, "density": RHO, "poissons_ratio": NU,
                       "tip_force_N": FORCE, "duration_s": duration,
                       "plan": {str(k): [collocation_entry(p)[3] for p in v] for k, v in plan.items()},
                       "lagrangian_modes": 8, "lagrangian_segment_m": LAGRANGIAN_SEGMENT},
            "wall_time_s": wall, "sim_time_s": duration, "steps": len(t),
            "samples": {"t": t.tolist(), "tip": reference["positions"][:, -1].tolist()},
            "metrics": metrics, "passed": bool(ok)}
