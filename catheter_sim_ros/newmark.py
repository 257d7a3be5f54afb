"""Newmark time discretisation (thesis (3.2)-(3.3)), shared by every dynamic solver.

For a field x (the space-rate twist xi in ch. 3, the base position r_0 and rotation vector Theta_0 in ch. 4) with
velocity xdot and acceleration xddot at step j, the implicit step to j + 1 is written in the unknown x_{j+1}:

    xddot_{j+1} = (x_{j+1} - f_j) / a,     xdot_{j+1} = b xddot_{j+1} + h_j                   (3.2)
    a = beta dt^2,   b = gamma dt,
    f_j = x_j + dt xdot_j + dt^2 (1/2 - beta) xddot_j,   h_j = xdot_j + dt (1 - gamma) xddot_j  (3.3)

so a solver iterates on x_{j+1} alone and d xddot / d x = 1/a, d xdot / d x = b/a. (beta, gamma) = (1/4, 1/2),
the thesis' choice, is the average-acceleration rule: unconditionally stable, second order, no numerical damping
(a linear oscillator keeps its energy exactly); gamma > 1/2 damps the high frequencies. Every function works on
arrays of any shape, elementwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Newmark", "NewmarkState"]


@dataclass(frozen=True)
class NewmarkState:
    """x, xdot, xddot at one time step (arrays of one shape, SI units of the field)."""

    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray


@dataclass(frozen=True)
class Newmark:
    """The Newmark scheme (3.2)-(3.3) for a time step ``dt`` (s).

    Attributes:
        dt: time step (s), > 0.
        beta: in (0, 1/2]; 1/4 (the thesis) is the average-acceleration rule.
        gamma: in [1/2, 1]; 1/2 is undamped, larger values damp (stable for beta >= (gamma + 1/2)^2 / 4).
    """

    dt: float
    beta: float = 0.25
    gamma: float = 0.5

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"newmark dt: must be a finite number > 0 s (got {self.dt!r})")
        if not (0.0 < self.beta <= 0.5):
            raise ValueError(f"newmark beta: must be in (0, 0.5] (got {self.beta!r})")
        if not (0.5 <= self.gamma <= 1.0):
            raise ValueError(f"newmark gamma: must be in [0.5, 1] (got {self.gamma!r})")

    @property
    def a(self) -> float:
        """beta dt^2 (s^2) of (3.3)."""
        return self.beta * self.dt ** 2

    @property
    def b(self) -> float:
        """gamma dt (s) of (3.3)."""
        return self.gamma * self.dt

    def history(self, state: NewmarkState) -> tuple[np.ndarray, np.ndarray]:
        """f_j and h_j of (3.3): what the step j + 1 knows of step j."""
        dt, beta, gamma = self.dt, self.beta, self.gamma
        f = state.x + dt * state.xdot + dt * dt * (0.5 - beta) * state.xddot
        h = state.xdot + dt * (1.0 - gamma) * state.xddot
        return f, h

    def rates(self, x_next: np.ndarray, f: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xdot_{j+1}, xddot_{j+1}) of (3.2) for a trial x_{j+1}; their derivatives in x_{j+1} are b/a and 1/a."""
        xddot = (np.asarray(x_next, dtype=float) - f) / self.a
        return self.b * xddot + h, xddot

    def amplification(self, s) -> np.ndarray:
        """Spectral radius of one step for the mode pair ``x'' = s^2 x`` of a linear system (s complex, 1/s; its
        solutions are exp(+-s t), a conservative system has s = +-i omega), (...,) -> (...,), even in s. Above 1
        the pair grows by that factor per step; the undamped rule gives exactly 1 for imaginary s and the larger of
        ``|(1 +- s dt / 2) / (1 -+ s dt / 2)|`` in general."""
        lam = np.asarray(s, dtype=complex) ** 2
        dt, beta, gamma = self.dt, self.beta, self.gamma
        # (x, v)_{j+1} = A (x, v)_j from (3.2)-(3.3) with xddot = lam x
        d = 1.0 - beta * dt * dt * lam
        a11 = (1.0 + (0.5 - beta) * dt * dt * lam) / d
        a12 = dt / d
        a21 = dt * (1.0 - gamma) * lam + dt * gamma * lam * a11
        a22 = 1.0 + dt * gamma * lam * a12
        tr, det = a11 + a22, a11 * a22 - a12 * a21
        root = np.sqrt(tr * tr / 4.0 - det)
        return np.maximum(np.abs(tr / 2.0 + root), np.abs(tr / 2.0 - root))

    def advance(self, state: NewmarkState, x_next: np.ndarray) -> NewmarkState:
        """The state at j + 1 once x_{j+1} is solved."""
        f, h = self.history(state)
        xdot, xddot = self.rates(x_next, f, h)
        return NewmarkState(np.asarray(x_next, dtype=float), xdot, xddot)
