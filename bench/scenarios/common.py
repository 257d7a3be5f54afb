"""Helpers shared by the scenarios."""
from __future__ import annotations

import numpy as np


def mirror_error(t: np.ndarray, y: np.ndarray, T: float) -> float:
    """max_t |y(t) - y(T - t)| for samples y(t) (n, d) on t in [0, T], by linear interpolation."""
    t = np.asarray(t)
    y = np.asarray(y).reshape(len(t), -1)
    back = np.stack([np.interp(T - t, t, y[:, i]) for i in range(y.shape[1])], axis=1)
    return float(np.max(np.linalg.norm(y - back, axis=1)))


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
