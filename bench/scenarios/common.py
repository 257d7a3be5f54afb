"""Helpers shared by the scenarios."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.contact import surface_penetration


def mirror_error(t: np.ndarray, y: np.ndarray, T: float) -> float:
    """max_t |y(t) - y(T - t)| for samples y(t) (n, d) on t in [0, T], by linear interpolation."""
    t = np.asarray(t)
    y = np.asarray(y).reshape(len(t), -1)
    back = np.stack([np.interp(T - t, t, y[:, i]) for i in range(y.shape[1])], axis=1)
    return float(np.max(np.linalg.norm(y - back, axis=1)))


#: The measures of :func:`surface_depths`, by the names of its keys.
DEPTH_MEASURES = ("thesis", "taubin", "tube")


def surface_depths(wall, rod, state, local_radius: np.ndarray, tubes) -> dict:
    """The deepest the catheter's surface lies past the wall at ``state``'s nodes, as a share of
    ``local_radius`` (N,) m there, by three measures: ``thesis``, the thesis' distance (4.32)-(4.34) to the
    simulated (blob) ``wall``; ``taubin``, Taubin's estimate (5.14), the contact's own gap; ``tube``, the design's
    tubes (``tubes``: a :class:`~catheter_sim_ros.vessel_graph.VesselGraph`, ``wall_depth``)."""
    depths = {}
    for estimate in ("thesis", "taubin"):
        _, gap = surface_penetration(wall, rod, state.arc_length, state.positions, state.inserted_length,
                                     estimate=estimate)
        depths[estimate] = float(np.max(gap / local_radius))
    outer = rod.contact_radius_at(rod.length - state.inserted_length + state.arc_length)
    depths["tube"] = float(np.max((tubes.wall_depth(state.positions) + outer) / local_radius))
    return depths


def fmt_time(s: float) -> str:
    return f"{s:.2f} s" if s < 120 else f"{s / 60:.1f} min"


def collocation_load_path(solver, loads, steps: int, tolerance: float = 1e-10):
    """Solve a :class:`~catheter_sim_ros.collocation.StaticCollocation` at k/steps of ``loads`` for k = 1..steps,
    each warm-started from the last: the results and the wall time (s)."""
    import time

    x = np.zeros(solver.size)
    results = []
    start = time.perf_counter()
    for k in range(1, steps + 1):
        res = solver.solve(x, loads.scaled(k / steps), tolerance=tolerance)
        if not res.converged:
            raise RuntimeError(f"load step {k}/{steps}: {res.message}")
        x = res.x
        results.append(res)
    return results, time.perf_counter() - start


def shooting_load_path(solver, loads, steps: int):
    """Solve a static :class:`~catheter_sim_ros.shooting.Shooting` at k/steps of ``loads`` for k = 1..steps, each
    from the last Lambda(0): the tip positions (steps, 3), the largest SO(3) drift and the wall time (s)."""
    import time

    x, tips, drift = np.zeros(6), [], 0.0
    start = time.perf_counter()
    for k in range(1, steps + 1):
        res = solver.solve(x, loads.scaled(k / steps))
        if not res.converged:
            raise RuntimeError(f"shooting, load step {k}/{steps}: {res.message}")
        x = res.x
        tips.append(res.evaluation.tip_pose[:3, 3])
        drift = max(drift, res.evaluation.so3_drift)
    return np.array(tips), drift, time.perf_counter() - start


def dynamic_run(solver, state, steps: int, loads=None, budget_s: float | None = None):
    """Time-step a dynamic solver (``step(state, loads, reuse=...)``) from ``state`` for ``steps`` steps, keeping
    the Jacobian (:class:`~catheter_sim_ros.newton.JacobianReuse`). Returns a dict: ``positions`` (k, n+1, 3) of the
    kinematic nodes at the converged steps, ``X`` (n+1,) their material coordinates, ``step_s`` (k,) wall time of
    every step, ``wall_s``, ``failed_at`` (step index or None), ``message``, ``factorisations``, ``evaluations``."""
    import time

    from catheter_sim_ros.newton import JacobianReuse

    reuse = JacobianReuse()
    positions, times, failed, message, stopped = [], [], None, "", None
    start = time.perf_counter()
    for k in range(steps):
        if budget_s is not None and time.perf_counter() - start > budget_s:
            stopped = k
            break
        t0 = time.perf_counter()
        result, state = solver.step(state, loads, reuse=reuse)
        times.append(time.perf_counter() - t0)
        if not result.converged:
            failed, message = k, result.message
            break
        positions.append(result.evaluation.poses[:, :3, 3].copy())
    return {"positions": np.array(positions), "X": np.asarray(solver.grid.X), "step_s": np.array(times),
            "wall_s": time.perf_counter() - start, "failed_at": failed, "message": message,
            "factorisations": reuse.factorisations, "evaluations": reuse.evaluations, "state": state,
            "stopped_at": stopped}


def rod_distance_percent(a: dict, b: dict, length: float) -> float:
    """e_r3 (3.35) between two runs of :func:`dynamic_run`: max over time and arc length of the distance between
    the rods (b interpolated onto a's nodes by a cubic spline in X), in % of the length, over their common steps."""
    from scipy.interpolate import CubicSpline

    n = min(len(a["positions"]), len(b["positions"]))
    if n == 0:
        return float("nan")
    worst = 0.0
    for k in range(n):
        other = CubicSpline(b["X"], b["positions"][k], axis=0)(a["X"])
        worst = max(worst, float(np.linalg.norm(a["positions"][k] - other, axis=1).max()))
    return 100.0 * worst / length


def _with_energy(solver, state, steps, loads):
    """:func:`dynamic_run` and, when no load acts (the energy is conserved), the relative change of the total
    energy from the start to the last converged step as ``energy_drift``."""
    e0 = sum(solver.energy(state)) if not _loaded(loads) else None
    run = dynamic_run(solver, state, steps)
    run["energy_drift"] = None
    if e0:
        run["energy_drift"] = (sum(solver.energy(run["state"])) - e0) / e0
    return run


def _loaded(loads) -> bool:
    return any(np.any(np.asarray(getattr(loads, k)) != 0) for k, _ in loads._KEYS)


def collocation_entry(entry):
    """An entry of a bench's list of collocation runs, m (the default Lobatto nodes) or (m, node_set):
    ``(m, node_set, key, name)``, ``key`` the run's tag in metrics (m, or "m_roots") and ``name`` its printable
    form (m, or "m roots")."""
    m, node_set = (entry, "lobatto") if isinstance(entry, int) else entry
    if node_set == "lobatto":
        return m, node_set, m, m
    return m, node_set, f"{m}_{node_set}", f"{m} {node_set}"


def collocation_vs_lagrangian(name: str, rod, initial_loads, loads, dt: float, duration: float, points,
                              modes=(8,), lagrangian_segment: float = 0.005, thesis: dict | None = None,
                              shooting_budget_s: float | None = None, shooting_step: float = 0.005):
    """A release study of thesis §3.5.2: the rod at rest in its static equilibrium under ``initial_loads`` (None:
    straight), then ``loads`` for ``duration`` s at time step ``dt``, by dynamic collocation for every m in
    ``points`` and by the dynamic Lagrangian model for every number of ``modes``. Prints and returns (runs,
    metrics, reference): for each run whether it converged (or when it failed), its median time per step, and e_r3
    (3.35) against the finest converged collocation (the Lagrangian run against it is the thesis' e_r3). With
    ``shooting_budget_s`` the shooting method is tried too, for at most that wall time. An entry of ``points`` is
    m (the default Lobatto nodes) or (m, node_set), e.g. (200, "roots") for the thesis' nodes
    (:func:`collocation_entry`)."""
    from catheter_sim_ros.bases import StrainBasis
    from catheter_sim_ros.collocation import DynamicCollocation, StaticCollocation
    from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian

    thesis = thesis or {}
    steps = int(round(duration / dt))
    length = rod.length
    runs, metrics = {}, {}
    collocations = []
    for entry in points:
        m, node_set, key, shown = collocation_entry(entry)
        solver = DynamicCollocation(rod, m, loads, time_step=dt, node_set=node_set)
        x0 = np.zeros(solver.size)
        if initial_loads is not None:
            start = StaticCollocation(rod, m, initial_loads, node_set=node_set).solve_with_load_steps(10)
            if not start.converged:
                raise RuntimeError(f"{name}: static start at m = {m}: {start.message}")
            x0 = start.x
        label = f"collocation m = {shown}"
        collocations.append((m, node_set == "lobatto", label))
        runs[label] = (key, None, _with_energy(solver, solver.rest(x0), steps, loads))
    for k in modes:
        solver = DynamicLagrangian(rod, StrainBasis(k), loads, time_step=dt, max_segment_length=lagrangian_segment)
        q0 = np.zeros(solver.size)
        if initial_loads is not None:
            start = DynamicLagrangian(rod, StrainBasis(k), initial_loads, max_segment_length=lagrangian_segment
                                      ).solve_static(steps=10)
            if not start.converged:
                raise RuntimeError(f"{name}: static start with {k} modes: {start.message}")
            q0 = start.x
        runs[f"lagrangian {k} modes"] = (None, k, _with_energy(solver, solver.rest(q0), steps, loads))
    if shooting_budget_s:
        from catheter_sim_ros.shooting import Shooting

        shooting = Shooting(rod, loads, max_step=shooting_step, time_step=dt)
        x0 = np.zeros(6)
        if initial_loads is not None:
            start = Shooting(rod, initial_loads, max_step=shooting_step).solve_with_load_steps(10)
            x0 = start.x
        runs["shooting"] = ("shooting", None,
                            dynamic_run(shooting, shooting.rest(x0), steps, budget_s=shooting_budget_s))
    converged = [(m, default, label) for m, default, label in collocations if runs[label][2]["failed_at"] is None]
    reference, reference_name = None, "none (no collocation run converged)"
    if converged:                          # the finest on the default nodes, else the finest on any
        reference_name = max(converged, key=lambda c: (c[1], c[0]))[2]
    if reference_name in runs:
        reference = runs[reference_name][2]
    print(f"{name}: dt = {dt * 1e3:g} ms, {duration} s ({steps} steps); e_r3 against {reference_name}")
    print(f"{'run':>26} {'result':>28} {'ms/step':>9} {'thesis s/step':>14} {'speed-up':>9} {'e_r3 (%)':>10} "
          f"{'wall (s)':>9} {'Jacobians':>10} {'energy drift':>13}")
    for label, (m, k, r) in runs.items():
        per_step = float(np.median(r["step_s"]))
        result = "converged" if r["failed_at"] is None else f"failed at t = {(r['failed_at'] + 1) * dt:.4f} s"
        if r.get("stopped_at") is not None:
            result = f"ok to t = {r['stopped_at'] * dt:.4f} s (budget)"
        e = float("nan")
        if reference is not None and r["failed_at"] is None:
            e = 0.0 if r is reference else rod_distance_percent(r, reference, length)
        ref = thesis.get(m) if isinstance(m, int) else None
        speedup = f"{ref / per_step:9.0f}" if ref else f"{'':>9}"
        print(f"{label:>26} {result:>28} {per_step * 1e3:9.2f} {(f'{ref:.3g}' if ref else ''):>14} {speedup} "
              f"{e:10.4f} {r['wall_s']:9.1f} {r['factorisations']:10d} "
              f"{'' if r.get('energy_drift') is None else format(r['energy_drift'], '13.2e'):>13}")
        tag = m if m == "shooting" else (f"m{m}" if m is not None else f"lagrangian{k}")
        metrics[f"per_step_s_{tag}_dt{dt:g}"] = per_step
        metrics[f"converged_{tag}"] = r["failed_at"] is None and r.get("stopped_at") is None
        if r.get("stopped_at") is not None:
            metrics[f"reached_s_{tag}"] = r["stopped_at"] * dt
        metrics[f"wall_time_s_{tag}"] = r["wall_s"]
        if r.get("energy_drift") is not None:
            metrics[f"energy_drift_{tag}"] = r["energy_drift"]
        if r["failed_at"] is not None:
            metrics[f"failed_at_s_{tag}"] = (r["failed_at"] + 1) * dt
        elif r is not reference and reference is not None:
            metrics[f"e_r3_percent_{tag}"] = e
    lag = f"e_r3_percent_lagrangian{modes[0]}"
    if lag in metrics:
        metrics["e_r3_percent"] = metrics[lag]          # the thesis' e_r3: collocation against the Lagrangian model
    return runs, metrics, reference


def rest_amplification(rod, dt: float, points, node_sets=("roots", "lobatto")) -> dict:
    """The linear stability of the dynamic collocation: for every m and node set, the largest per-step growth
    factor of the undamped Newmark step over the modes of the rod linearised at rest
    (:meth:`~catheter_sim_ros.collocation.DynamicCollocation.rest_spectrum`), and the growth over the run it
    implies. Prints a table; returns metrics ``rest_amplification_m{m}_{node_set}``."""
    from catheter_sim_ros.collocation import DynamicCollocation

    metrics = {}
    print(f"linearised at rest, dt = {dt * 1e3:g} ms: largest growth per step of a mode (1 = neutral)")
    print(f"{'m':>5} " + " ".join(f"{ns:>12}" for ns in node_sets) + f" {'worst s (1/s) on ' + node_sets[-1]:>28}")
    for m in points:
        row, worst = [], 0j
        for ns in node_sets:
            solver = DynamicCollocation(rod, m, time_step=dt, node_set=ns)
            s = solver.rest_spectrum()
            amp = solver.newmark.amplification(s)
            metrics[f"rest_amplification_m{m}_{ns}"] = float(amp.max())
            row.append(f"{amp.max():12.5f}")
            worst = s[np.argmax(amp)]
        print(f"{m:5d} " + " ".join(row) + f" {worst.real:13.3g} {worst.imag:+13.3g}i")
    return metrics
