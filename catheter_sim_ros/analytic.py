"""Closed-form reference solutions the solvers are validated against (tests and benchmarks)."""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

__all__ = ["cantilever_step_response"]


def cantilever_step_response(t: np.ndarray, length: float, bending_stiffness: float, linear_density: float,
                             force: float, dt: float | None = None, modes: int = 40) -> np.ndarray:
    """Tip deflection (m) of a linear Euler-Bernoulli cantilever at rest under a step tip force from t = 0.

    The modal series ``sum_n 4 F / (rho A l w_n^2) (1 - cos w_n t)`` over the clamped-free modes (unit mean square,
    so phi_n(l)^2 = 4), ``w_n = (beta_n l)^2 sqrt(EI / (rho A l^4))`` with ``1 + cos(beta l) cosh(beta l) = 0``.
    With ``dt`` every modal equation is integrated instead by the average-acceleration Newmark scheme from zero
    acceleration, the time discretisation of the dynamic solvers, so a comparison isolates their space error.

    Args:
        t: times (s), (n,); with ``dt`` they must be dt, 2 dt, ... (one per step).
        length: l (m).
        bending_stiffness: EI (N m^2).
        linear_density: rho A (kg/m).
        force: the tip force F (N), transverse.
        dt: Newmark time step (s), or None for the exact series.
        modes: number of modes.
    """
    beta_l = np.array([brentq(lambda b: 1.0 + math.cos(b) * math.cosh(b), (k - 1) * math.pi + 1e-9, k * math.pi)
                       for k in range(1, modes + 1)])
    w = beta_l ** 2 * math.sqrt(bending_stiffness / (linear_density * length ** 4))
    p = 4.0 * force / (linear_density * length)
    t = np.asarray(t, dtype=float)
    if dt is None:
        return (p / w[None, :] ** 2 * (1.0 - np.cos(w[None, :] * t[:, None]))).sum(axis=1)
    y, v, a, out = np.zeros_like(w), np.zeros_like(w), np.zeros_like(w), []
    for _ in t:
        f, h = y + dt * v + 0.25 * dt * dt * a, v + 0.5 * dt * a
        y_new = (f + 0.25 * dt * dt * p) / (1.0 + 0.25 * dt * dt * w ** 2)
        a = (y_new - f) / (0.25 * dt * dt)
        v, y = h + 0.5 * dt * a, y_new
        out.append(y.sum())
    return np.array(out)
