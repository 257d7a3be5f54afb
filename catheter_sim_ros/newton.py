"""Newton's method for the implicit solvers' residuals R(x) = 0, with a line search or with a kept Jacobian.

An ``evaluate(x, jacobian=True)`` callable returns an object with ``x``, ``residual`` (N,) and ``jacobian``
(N, N) or None; ``row_scale`` (N,) makes the residual dimensionless for the convergence test. Nothing here raises
for a solve that fails: the outcome says ``converged=False`` with the reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lu_factor, lu_solve

__all__ = ["NewtonOutcome", "JacobianReuse", "newton", "simplified_newton", "REFRESH_CONTRACTION", "STEP_TOLERANCE",
           "ROUNDING_MARGIN"]

#: Newton also stops, converged, when its full correction moves x by less than this relative to |x| while the
#: residual is within ROUNDING_MARGIN of the tolerance: the iterate sits on the rounding floor (the rubber rod at
#: m = 250 Chebyshev nodes stalled at a scaled residual of 1.01e-10 against a tolerance of 1e-10).
STEP_TOLERANCE = 1e-10
ROUNDING_MARGIN = 100.0
#: A simplified-Newton iteration that contracts the residual by less than this refreshes the Jacobian (it has gone
#: stale). At Delta t = 2 ms on the thesis' cantilever the Jacobian of the first step serves all 250 steps, 7
#: iterations each; a fresh one per step costs 17 residual evaluations' worth at m = 30.
REFRESH_CONTRACTION = 0.2


@dataclass
class NewtonOutcome:
    """A solved (or attempted) system: the last iterate ``x``, its ``evaluation``, ``converged``, the
    ``iterations``, the scaled ``residual`` norm and a ``message`` when it failed."""

    x: np.ndarray
    evaluation: object
    converged: bool
    iterations: int
    residual: float
    message: str = ""


@dataclass
class JacobianReuse:
    """The LU factors a simplified Newton keeps from solve to solve (time step to time step), and counters of
    what it did: Jacobian ``factorisations`` and ``evaluations`` of the residual."""

    lu: tuple | None = None
    factorisations: int = 0
    evaluations: int = 0


def newton(evaluate, x: np.ndarray, row_scale: np.ndarray, tolerance: float, max_iterations: int,
           outcome=NewtonOutcome):
    """Newton's method with a backtracking (Armijo) line search on |row_scale * R| from x. The Jacobian is
    evaluated only at the iterates an iteration starts from: line-search trials and the converged iterate need the
    residual alone (at m = 300 a free-free Jacobian costs about twenty residuals, and the full Newton of a step in
    contact took 7-12 iterations)."""
    ev = evaluate(x, jacobian=False)
    norm = float(np.linalg.norm(ev.residual * row_scale))
    it, message = 0, ""
    if not math.isfinite(norm):
        return outcome(x, ev, False, 0, norm, "non-finite residual at the initial guess")
    while norm > tolerance and it < max_iterations:
        it += 1
        if ev.jacobian is None:
            ev = evaluate(x, jacobian=True)
        if not np.all(np.isfinite(ev.jacobian)):
            message = "non-finite Jacobian"
            break
        try:
            dx = -lu_solve(lu_factor(ev.jacobian, check_finite=False), ev.residual, check_finite=False)
        except (ValueError, np.linalg.LinAlgError):
            message = "singular Jacobian"
            break
        step, accepted = 1.0, False
        for _ in range(30):
            trial = evaluate(x + step * dx, jacobian=False)
            tnorm = float(np.linalg.norm(trial.residual * row_scale))
            if math.isfinite(tnorm) and tnorm <= (1.0 - 1e-4 * step) * norm:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            if norm <= ROUNDING_MARGIN * tolerance and \
                    np.linalg.norm(dx) <= STEP_TOLERANCE * max(float(np.linalg.norm(x)), 1e-300):
                return outcome(x, ev, True, it, norm, "converged to the rounding floor")
            message = "line search failed"
            break
        x, ev, norm = trial.x, trial, tnorm
    converged = norm <= tolerance
    if not converged and not message:
        message = f"no convergence in {max_iterations} iterations (residual {norm:.3g})"
    return outcome(x, ev, converged, it, norm, message)


def simplified_newton(evaluate, x: np.ndarray, row_scale: np.ndarray, tolerance: float, max_iterations: int,
                      reuse: JacobianReuse, outcome=NewtonOutcome):
    """Newton with a kept factorisation (``reuse.lu``): factorised at the start if there is none, and again
    whenever an iteration contracts the scaled residual by less than :data:`REFRESH_CONTRACTION`. Returns None if
    the Jacobian cannot be factorised, an outcome flagged not converged if even a fresh one does not contract."""
    ev = evaluate(x, jacobian=False)
    reuse.evaluations += 1
    norm = float(np.linalg.norm(ev.residual * row_scale))
    if not math.isfinite(norm):
        return outcome(x, ev, False, 0, norm, "non-finite residual at the initial guess")
    fresh = False
    it = 0
    while norm > tolerance and it < max_iterations:
        if reuse.lu is None:
            ev = evaluate(x, jacobian=True)
            reuse.evaluations += 1
            if not np.all(np.isfinite(ev.jacobian)):
                return None
            try:
                reuse.lu = lu_factor(ev.jacobian, check_finite=False)
            except (ValueError, np.linalg.LinAlgError):
                return None
            reuse.factorisations += 1
            fresh = True
        it += 1
        dx = -lu_solve(reuse.lu, ev.residual, check_finite=False)
        trial = evaluate(x + dx, jacobian=False)
        reuse.evaluations += 1
        tnorm = float(np.linalg.norm(trial.residual * row_scale))
        if not math.isfinite(tnorm) or tnorm > REFRESH_CONTRACTION * norm:
            if fresh and not (math.isfinite(tnorm) and tnorm < norm):
                return outcome(x, ev, False, it, norm, "simplified Newton diverged")
            reuse.lu = None                                  # stale: refresh at the current point
            if math.isfinite(tnorm) and tnorm < norm:
                x, ev, norm = trial.x, trial, tnorm
            fresh = False
            continue
        x, ev, norm = trial.x, trial, tnorm
    converged = norm <= tolerance
    return outcome(x, ev, converged, it, norm, "" if converged else
                   f"no convergence in {max_iterations} iterations (residual {norm:.3g})")
