"""Thesis §5.6.1: a steel rod pushed into, then pulled back from, the wall of a sphere."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros.kinematics import base_pose
from catheter_sim_ros.quasi_static import QuasiStaticRod
from catheter_sim_ros.scene import load_scene

from .common import mirror_error

THESIS = {  # Table 5.1: mu~ -> method -> (time s, nfev, njev)
    1.0: {"implicit analytical": (7, 510, 26), "implicit numerical": (14, 480, 26), "explicit": (37, 6.3e3, None)},
    0.1: {"implicit analytical": (13, 700, 53), "implicit numerical": (40, 680, 54), "explicit": (120, 2.0e4, None)},
    0.01: {"implicit analytical": (25, 1.1e3, 100), "implicit numerical": (120, 1.7e3, 160),
           "explicit": (1560, 2.5e5, None)},
    0.001: {"implicit analytical": (60, 4.5e3, 380), "implicit numerical": (780, 1.4e4, 1.3e3),
            "explicit": (14400, 2.6e6, None)},
}
METHODS = {"implicit analytical": ("BDF", "analytic"), "implicit numerical": ("BDF", "numerical"),
           "explicit": ("RK45", "analytic")}


def _solve(solver, l, T, mu, method, jac, n_eval=201, max_wall=None):
    Rs = 0.75
    frame = np.eye(3)

    def boundary(t):
        a = t / T
        x = 2.5 * l * a if a <= 0.5 else 2.5 * l * (1.0 - a)          # (5.37)
        return l, base_pose([x, 0.0, Rs / 2.0], frame, 0.0)

    solver.nfev = solver.njev = 0
    t_eval = np.linspace(0.0, T, n_eval)
    start = time.perf_counter()
    sol = solver.integrate(np.zeros(solver.size), (0.0, T), boundary, mu, method, jac, t_eval=t_eval,
                           max_wall_time=max_wall, breakpoints=(T / 2.0,))
    wall = time.perf_counter() - start
    if sol is None:
        return dict(wall=wall, nfev=solver.nfev, njev=solver.njev, ok=False)
    tips = np.array([solver.evaluate(q, l, boundary(t)[1], jacobian=False).kin.positions[-1]
                     for t, q in zip(sol.t, sol.y.T)])
    return dict(wall=wall, nfev=sol.nfev, njev=sol.njev, ok=bool(sol.success), t=sol.t, tip=tips)


def _newton_path(solver, l, n_steps=200):
    """The same push-pull as a sequence of static equilibria (the real-time path, no damping lag),
    bisecting a load step that does not converge."""
    from catheter_sim_ros.quasi_static import SolverSettings
    Rs, q = 0.75, np.zeros(solver.size)
    settings = SolverSettings(max_iterations=40, tolerance=1e-8)

    def pose(a):
        x = 2.5 * l * a if a <= 0.5 else 2.5 * l * (1.0 - a)
        return base_pose([x, 0.0, Rs / 2.0], np.eye(3), 0.0)

    ts, tips, iters, a = [0.0], [solver.evaluate(q, l, pose(0.0), jacobian=False).kin.positions[-1]], 0, 0.0
    start = time.perf_counter()
    for k in range(1, n_steps + 1):
        target = k / n_steps
        while a < target - 1e-15:
            width = target - a
            while True:
                res = solver.equilibrium(q, l, pose(a + width), settings=settings)
                iters += res.iterations
                if res.converged or width < 1e-6:
                    break
                width *= 0.5
            if not res.converged:
                raise RuntimeError(f"Newton path failed at t/T = {a + width:.4f}: {res.message}")
            a, q = a + width, res.q
        ts.append(a)
        tips.append(res.evaluation.kin.positions[-1])
    return dict(wall=time.perf_counter() - start, t=np.array(ts), tip=np.array(tips), iterations=iters)


def run(quick: bool = False) -> dict:
    """Table 5.1 (implicit analytic / numerical Jacobian, explicit) and the T / mu~ invariance."""
    scene = load_scene("sphere")
    l = scene.rod.length
    solver = QuasiStaticRod(scene.rod, scene.basis, scene.wall, scene.contact, scene.loads,
                            max_segment_length=scene.max_segment_length)
    mus = [1.0, 0.1, 0.01] if quick else [1.0, 0.1, 0.01, 0.001]
    rows, metrics, samples = [], {}, {}
    print(f"{'mu~':>6} {'method':>20} {'wall':>10} {'nfev':>9} {'njev':>6}   thesis (time, nfev, njev)")
    for mu in mus:
        res = {}
        for name, (method, jac) in METHODS.items():
            cap = 300.0 if (name == "explicit" and mu < 0.005) else None   # explicit at mu~ = 0.001 takes hours
            r = _solve(solver, l, 1.0, mu, method, jac, max_wall=cap)
            res[name] = r
            th = THESIS[mu][name]
            status = "" if r["ok"] else "  (stopped at the time cap)"
            njev = r["njev"] if jac == "analytic" and method != "RK45" or name == "implicit numerical" else "-"
            print(f"{mu:6g} {name:>20} {r['wall']:9.2f}s {r['nfev']:9d} {njev:>6}   {th}{status}")
            rows.append({"mu": mu, "method": name, "wall_time_s": r["wall"], "nfev": r["nfev"],
                         "njev": r["njev"], "completed": r["ok"]})
        a, nmr, ex = res["implicit analytical"], res["implicit numerical"], res["explicit"]
        metrics[f"mu{mu}_speedup_vs_explicit"] = ex["wall"] / a["wall"]
        metrics[f"mu{mu}_speedup_vs_numerical"] = nmr["wall"] / a["wall"]
        metrics[f"mu{mu}_explicit_completed"] = ex["ok"]
        print(f"{'':6} same-run ratios: explicit / analytic = {ex['wall'] / a['wall']:.1f}"
              f"{'' if ex['ok'] else ' (lower bound)'}, numerical / analytic = {nmr['wall'] / a['wall']:.1f}")
        if a["ok"]:
            samples[f"mu{mu}"] = {"t": a["t"].tolist(), "tip": a["tip"].tolist()}
            metrics[f"mu{mu}_tip_z_mirror_error_over_l"] = mirror_error(a["t"], a["tip"][:, 2], 1.0) / l
    # equal T / mu~ gives the same trajectory in t / T (the thesis' second experiment)
    r10 = _solve(solver, l, 10.0, 0.1, "BDF", "analytic")
    r1 = _solve(solver, l, 1.0, 0.01, "BDF", "analytic")
    diff = float(np.max(np.linalg.norm(r10["tip"] - r1["tip"], axis=1))) / l
    metrics["equal_T_over_mu_max_tip_difference_over_l"] = diff
    print(f"T = 10, mu~ = 0.1 vs T = 1, mu~ = 0.01: max tip difference {diff * 100:.3g} % of l")
    nw = _newton_path(solver, l)
    metrics["newton_tip_z_mirror_error_over_l"] = mirror_error(nw["t"], nw["tip"][:, 2], 1.0) / l
    metrics["newton_wall_time_s"] = nw["wall"]
    if "mu0.001" in samples:
        ref = np.array(samples["mu0.001"]["tip"])
        tr = np.array(samples["mu0.001"]["t"])
        on = np.stack([np.interp(nw["t"], tr, ref[:, i]) for i in range(3)], axis=1)
        metrics["newton_vs_mu0.001_max_tip_difference_over_l"] = float(
            np.max(np.linalg.norm(nw["tip"] - on, axis=1))) / l
    print(f"quasi-static limit (per-step Newton, 200 steps, {nw['wall']:.2f} s): tip z mirror error "
          f"{100 * metrics['newton_tip_z_mirror_error_over_l']:.3g} % of l")
    for mu in mus:
        key = f"mu{mu}_tip_z_mirror_error_over_l"
        if key in metrics:
            print(f"mu~ = {mu:g}: tip z(t) vs z(T - t): max difference {100 * metrics[key]:.3g} % of l")
    sym = metrics.get("mu0.01_tip_z_mirror_error_over_l", np.inf)
    print(f"mu~ = 0.01: tip z(t) vs z(T - t): max difference {sym * 100:.3g} % of l (goal <= 1 %)")
    passed = (sym <= 0.01 and diff <= 0.01 and metrics["mu0.01_speedup_vs_explicit"] >= 20
              and metrics["mu0.01_speedup_vs_numerical"] >= 3)
    return {"scenario": "sphere_push_pull", "solver": "BDF (analytic / numerical Jacobian), RK45",
            "params": {"T": 1.0, "mu": mus, "contact_nodes": scene.contact.nodes, "stiffness": scene.contact.stiffness,
                       "activation": scene.contact.activation, "modes": scene.basis.n_modes},
            "sim_time_s": 1.0, "steps": len(rows), "samples": samples.get("mu0.01", {}), "all_samples": samples,
            "table": rows, "metrics": metrics, "passed": bool(passed)}
