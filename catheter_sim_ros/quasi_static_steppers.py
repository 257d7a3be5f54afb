"""Steppers of the quasi-static Lagrangian rod (thesis ch. 5): the real-time Newton path and the thesis flow.

* :class:`NewtonStepper` (``solver.name: newton``, the default): per-tick pseudo-transient Newton warm-started by
  a secant predictor, with substeps, bisection and, at a fold of the equilibrium path, a relaxation along the
  damped flow (5.21);
* :class:`FlowStepper` (``bdf``, ``radau``, ``rk45``): the thesis' damped fictitious-time integration (5.21)
  over the tick, with s(t) and R(s) interpolated linearly inside it (§5.5).

Both keep the friction anchors of the contact nodes between equilibria (a return mapping, so friction does not
depend on the tick rate) and implement :class:`~catheter_sim_ros.steppers.Stepper`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config_checks import check_keys, choice, number
from .contact import return_map
from .kinematics import base_pose
from .quasi_static import QuasiStaticRod, SolverSettings
from .steppers import DevicePose, StepOutcome

__all__ = ["NewtonStepper", "FlowStepper", "QuasiStaticSettings", "parse_settings", "RELAX_EVALUATIONS",
           "SUBSTEP_NODE_FRACTION", "SUBSTEP_ROTATION",
           "MIN_SUBSTEP_FRACTION", "TICK_BUDGET_FACTOR"]

#: Budget of the fold relaxation in residual evaluations (a Jacobian counts 5). A count, not a wall-clock
#: limit, so that the same commands give the same states on any machine and under any load.
RELAX_EVALUATIONS = 2500
#: Newton substeps keep the insertion change per solve below this fraction of the contact-node spacing:
#: penalty contact converges from a small neighbourhood only where a node is about to touch the wall.
SUBSTEP_NODE_FRACTION = 0.5
#: ... and the base rotation change per solve below this (rad).
SUBSTEP_ROTATION = 0.2
#: A substep that does not converge is bisected down to this fraction of the nominal substep ...
MIN_SUBSTEP_FRACTION = 1.0 / 16.0
#: ... or until the tick has spent this many times ``solver.max_iterations`` Newton iterations.
TICK_BUDGET_FACTOR = 4
#: Time scale (s) the secant predictor's insertion rate is measured in (one 100 Hz tick): it weighs an
#: insertion change against a rotation change (rad) when comparing two device motions.
_PREDICTOR_TICK = 0.01


@dataclass(frozen=True)
class QuasiStaticSettings:
    """``solver:`` settings of the quasi-static steppers: ``newton`` (per-tick equilibrium, the real-time
    default) or the thesis' fictitious-time integration with ``bdf`` / ``radau`` (implicit) or ``rk45``
    (explicit); ``jacobian`` ``analytic`` or ``numerical`` for the implicit ones; ``damping`` mu~ (5.13);
    ``rtol`` / ``atol`` the integrators' tolerances; ``equilibrium`` the Newton solve's settings."""

    name: str = "newton"
    jacobian: str = "analytic"
    damping: float = 1e-3
    equilibrium: SolverSettings = field(default_factory=SolverSettings)
    rtol: float = 1e-3
    atol: float = 1e-6


def parse_settings(name: str, raw: dict) -> QuasiStaticSettings:
    """The scene's ``solver:`` mapping for the quasi-static steppers, validated (errors name the key and the
    allowed range)."""
    check_keys(raw, ("name", "jacobian", "damping", "max_iterations", "tolerance", "pseudo_step", "rtol", "atol"),
               "solver")
    jac = choice(raw, "jacobian", "solver", ("analytic", "numerical"), "analytic")
    eq = SolverSettings(
        max_iterations=number(raw, "max_iterations", "solver", default=12, low=1, high=1000, low_open=False,
                              integer=True),
        tolerance=number(raw, "tolerance", "solver", default=1e-8, low=0.0, high=1e-2),
        pseudo_step=number(raw, "pseudo_step", "solver", default=1e3, low=0.0))
    return QuasiStaticSettings(
        name=name, jacobian=jac, damping=number(raw, "damping", "solver", default=1e-3, low=0.0), equilibrium=eq,
        rtol=number(raw, "rtol", "solver", default=1e-3, low=0.0, high=1.0),
        atol=number(raw, "atol", "solver", default=1e-6, low=0.0, high=1.0))


class _Equilibrium:
    """One solved (or attempted) equilibrium of the quasi-static rod."""

    __slots__ = ("q", "ev", "converged", "iterations", "residual", "message", "L", "theta", "anchors")

    def __init__(self, q, ev, converged, iterations, residual, message, L, theta, anchors):
        self.q, self.ev, self.converged = q, ev, bool(converged)
        self.iterations, self.residual, self.message = int(iterations), float(residual), message
        self.L, self.theta, self.anchors = float(L), float(theta), anchors


class _QuasiStaticStepper:
    """What both quasi-static steppers share: the rod solver, the last good equilibrium, the friction anchors
    and the outcome of an equilibrium. Subclasses implement ``_advance``."""

    def __init__(self, scene):
        self.name = scene.solver.name
        self.settings = scene.solver
        self.rod = QuasiStaticRod(scene.rod, scene.basis, scene.wall, scene.contact, scene.loads,
                                  max_segment_length=scene.max_segment_length)
        self._wall = scene.wall
        self._contact = scene.contact
        self._point = np.asarray(scene.insertion.point, dtype=float)
        self._frame = np.asarray(scene.insertion.frame, dtype=float)
        self._direction = np.asarray(scene.insertion.direction, dtype=float)
        self._good: _Equilibrium | None = None
        self._previous = None          # (L, theta, q) of the equilibrium before the last good one
        self._anchor = None            # (X, r, R, s, R_base): the contact nodes' material coordinates, anchor
        #                                positions and frames, the insertion point's s and the base frame

    @property
    def size(self) -> int:
        """Number of generalised coordinates (strain modes)."""
        return self.rod.size

    def pose(self, rotation: float) -> np.ndarray:
        """Base pose g(s) (4, 4) for a base ``rotation`` (rad)."""
        return base_pose(self._point, self._frame, rotation)

    # -- the Stepper interface ----------------------------------------------------------------------------------
    def reset(self, pose: DevicePose) -> StepOutcome:
        self._good = None
        self._previous = None
        self._anchor = None
        self.rod.nfev = self.rod.njev = 0
        result = self._solve(pose.inserted_length, pose.rotation, np.zeros(self.rod.size), None)
        self._commit(result)           # the initial state is the first "good" one, converged or not
        return self._outcome(result)

    def advance(self, start: DevicePose, end: DevicePose, dt: float) -> StepOutcome:
        try:
            result = self._advance(self._good.L, self._good.theta, end.inserted_length, end.rotation, dt)
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape a tick
            result = None
            message, iterations, residual = f"solver error: {type(exc).__name__}: {exc}", 0, math.inf
        else:
            message, iterations, residual = result.message, result.iterations, result.residual
        if result is not None and result.converged:
            return self._outcome(result)
        outcome = self._outcome(self._good)
        outcome.converged = False
        outcome.message, outcome.iterations, outcome.residual = message, iterations, residual
        return outcome

    # -- equilibria ------------------------------------------------------------------------------------------
    def _solve(self, L: float, theta: float, q0: np.ndarray, anchors) -> _Equilibrium:
        res = self.rod.equilibrium(q0, L, self.pose(theta), anchors, self.settings.equilibrium)
        return _Equilibrium(res.q, res.evaluation, res.converged, res.iterations, res.residual, res.message,
                            L, theta, anchors)

    def _commit(self, result: _Equilibrium) -> None:
        good = self._good
        if good is not None and (result.L != good.L or result.theta != good.theta):
            self._previous = (good.L, good.theta, good.q)
        self._good = result
        self._anchor = self._next_anchors(result)

    def _anchors_for(self, inserted_length: float):
        """Friction anchors of the contact nodes at ``inserted_length``: positions (M, 3) and section frames
        (M, 3, 3), interpolated in material coordinate from the previous equilibrium's anchors
        (:meth:`_next_anchors`); material that was still behind the insertion point sat on the insertion axis,
        in the base frame. None without friction."""
        if self._anchor is None or self._contact.friction == 0.0 or self._wall is None:
            return None
        X_prev, r_prev, R_prev, s_prev, R_base = self._anchor
        grid = self.rod.prepare(inserted_length)[0]
        Xc = grid.X[grid.contact]
        out = np.empty((Xc.shape[0], 3))
        frames = np.empty((Xc.shape[0], 3, 3))
        behind = Xc < s_prev
        out[behind] = self._point + np.outer(Xc[behind] - s_prev, self._direction)
        frames[behind] = R_base
        ahead = ~behind
        table = np.concatenate((r_prev, R_prev.reshape(-1, 9)), axis=1)        # positions, then frames
        mixed = np.stack([np.interp(Xc[ahead], X_prev, col) for col in table.T], axis=1)
        out[ahead] = mixed[:, :3]
        U, _, Vt = np.linalg.svd(mixed[:, 3:].reshape(-1, 3, 3))   # the nearest rotation to the interpolated one
        frames[ahead] = U @ Vt
        return out, frames

    def _next_anchors(self, result: _Equilibrium):
        """Friction anchors for the next solve, at this equilibrium's contact nodes (the return mapping
        :func:`~catheter_sim_ros.contact.return_map`, with the slip of the section's rotation): a node that
        sticks keeps its friction force from tick to tick and a sliding one restarts at the Coulomb limit, so
        the force does not depend on the tick rate. The new anchor frames are this equilibrium's."""
        grid = self.rod.prepare(result.L)[0]
        c = grid.contact
        Xc = grid.X[c].copy()
        rc = result.ev.kin.positions[c]
        Rc = result.ev.kin.rotations[c].copy()
        R_base = self.pose(result.theta)[:3, :3]
        used = result.anchors
        if used is None or self._wall is None or self._contact.friction == 0.0:
            return Xc, rc.copy(), Rc, grid.s, R_base
        positions, frames = used
        w = self._wall.evaluate(rc, hessian=False).normal
        moved = return_map(rc, positions, w, result.ev.gap, self._contact.slip_length, rotations=Rc,
                           anchor_rotations=frames, lever=self.rod.rod.contact_radius_at(Xc))
        return Xc, moved, Rc, grid.s, R_base

    def _outcome(self, result: _Equilibrium) -> StepOutcome:
        ev = result.ev
        grid = self.rod.prepare(result.L)[0]
        pos = ev.kin.positions
        active = ev.gap > 0
        tip_force = ev.contact_force[-1] if ev.contact_force.size else np.zeros(3)
        return StepOutcome(
            converged=result.converged, pose=DevicePose(result.L, result.theta), iterations=result.iterations,
            residual=result.residual, message=result.message, q=result.q.copy(), arc_length=grid.X - grid.s,
            positions=pos.copy(), rotations=ev.kin.rotations.copy(),
            contact_points=pos[grid.contact][active].copy(), contact_forces=ev.contact_force[active].copy(),
            contact_gaps=ev.gap[active].copy(), base_wrench=ev.base_wrench.copy(),
            tip_wrench=np.concatenate((tip_force, np.zeros(3))))

    def _advance(self, L0: float, th0: float, L: float, th: float, dt: float) -> _Equilibrium:
        raise NotImplementedError


class NewtonStepper(_QuasiStaticStepper):
    """The real-time path: per-tick Newton solves of G(q) = 0 (thesis ch. 5 equilibrium, pseudo-transient)."""

    def _advance(self, L0: float, th0: float, L: float, th: float, dt: float) -> _Equilibrium:
        """Move the equilibrium from the device pose (L0, th0) to (L, th).

        Substeps keep the insertion change per solve below ``SUBSTEP_NODE_FRACTION`` of a contact-node spacing
        and the rotation change below ``SUBSTEP_ROTATION``; a substep that does not converge is bisected (down
        to ``MIN_SUBSTEP_FRACTION`` of its length) until the tick's budget of ``TICK_BUDGET_FACTOR`` x
        max_iterations is spent, then relaxed along the damped flow (:meth:`_relax`)."""
        spacing = (self.rod.rod.length if self._contact.grid == "fixed" else L) / max(self._contact.nodes - 1, 1)
        n_sub = max(1, int(math.ceil(abs(L - L0) / (SUBSTEP_NODE_FRACTION * spacing))),
                    int(math.ceil(abs(th - th0) / SUBSTEP_ROTATION)))
        nominal = 1.0 / n_sub
        frac, width = 0.0, nominal
        budget = TICK_BUDGET_FACTOR * self.settings.equilibrium.max_iterations
        used = 0
        result = None
        while frac < 1.0 - 1e-12:
            f = min(frac + width, 1.0)
            Li, thi = L0 + (L - L0) * f, th0 + (th - th0) * f
            start, anchors = self._predict(Li, thi), self._anchors_for(Li)
            result = self._solve(Li, thi, start, anchors)
            used += result.iterations
            if not result.converged and start is not self._good.q:
                # the secant step can carry a node deep into the wall, where the residual is all penalty force and
                # no Newton direction decreases it; the last equilibrium is an unbiased start
                result = self._solve(Li, thi, self._good.q, anchors)
                used += result.iterations
            if result.converged:
                self._commit(result)
                frac, width = f, min(2.0 * width, nominal)
                continue
            if width <= nominal * MIN_SUBSTEP_FRACTION or used >= budget:
                result, evaluations = self._relax(Li, thi, result)
                used += evaluations
                if result.converged:
                    self._commit(result)
                    frac, width = f, min(2.0 * width, nominal)
                    continue
                break
            width *= 0.5
        result.iterations = used
        return result

    def _relax(self, L: float, theta: float, failed: _Equilibrium) -> tuple[_Equilibrium, int]:
        """Last resort for a substep Newton cannot finish (a fold of the equilibrium path: the rod snaps to
        another branch as contact moves between nodes): follow the damped flow (5.21) from the last good
        equilibrium with an implicit BDF integrator over 20 relaxation times, then polish with Newton.
        Returns the result and the residual evaluations the relaxation spent."""
        anchors = self._anchors_for(L)
        mu = 1.0
        sol = self.rod.integrate(self._good.q, (0.0, 20.0 * mu), lambda t: (L, self.pose(theta)), mu,
                                 "BDF", "analytic", rtol=1e-6, atol=1e-9, anchors=anchors,
                                 max_evaluations=RELAX_EVALUATIONS)
        if sol is None or not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            failed.message += "; relaxation failed"
            return failed, 0
        res = self._solve(L, theta, sol.y[:, -1], anchors)
        if not res.converged:
            res.message = "relaxation did not reach equilibrium: " + res.message
        return res, int(sol.nfev)

    def _predict(self, L: float, theta: float) -> np.ndarray:
        """Secant predictor: extrapolate q along the last device motion (the Newton start for the real-time
        path; it halves the iterations of a steady advance)."""
        good = self._good
        if self._previous is None:
            return good.q
        Lm, thm, qm = self._previous
        d_old = np.array([(good.L - Lm) / _PREDICTOR_TICK, good.theta - thm])
        d_new = np.array([(L - good.L) / _PREDICTOR_TICK, theta - good.theta])
        n2 = float(d_old @ d_old)
        if n2 < 1e-18:
            return good.q
        ratio = min(max(float(d_new @ d_old) / n2, 0.0), 2.0)
        return good.q + ratio * (good.q - qm)


class FlowStepper(_QuasiStaticStepper):
    """The thesis method: the damped flow (5.21) integrated over each tick by scipy's BDF, Radau or RK45."""

    _METHODS = {"bdf": "BDF", "radau": "Radau", "rk45": "RK45"}

    def __init__(self, scene):
        super().__init__(scene)
        if self.name not in self._METHODS:
            raise ValueError(f"solver.name: FlowStepper runs {', '.join(self._METHODS)} (got {self.name!r})")
        self.method = self._METHODS[self.name]

    def _advance(self, L0: float, th0: float, L: float, th: float, dt: float) -> _Equilibrium:
        cfg = self.settings
        anchors = self._anchors_for(L)

        def boundary(t):
            a = min(max(t / dt, 0.0), 1.0)
            return L0 + a * (L - L0), self.pose(th0 + a * (th - th0))

        nfev0 = self.rod.nfev
        sol = self.rod.integrate(self._good.q, (0.0, dt), boundary, cfg.damping, self.method, cfg.jacobian,
                                 rtol=cfg.rtol, atol=cfg.atol, anchors=anchors)
        ok = sol is not None and sol.success and np.all(np.isfinite(sol.y[:, -1]))
        if not ok:
            return _Equilibrium(self._good.q, self._good.ev, False, self.rod.nfev - nfev0, math.inf,
                                f"{self.method} integration failed: {getattr(sol, 'message', 'time limit')}",
                                L0, th0, anchors)
        q = sol.y[:, -1]
        ev = self.rod.evaluate(q, L, self.pose(th), anchors, jacobian=False)
        residual = self.rod.residual_norms(ev, L)[1]
        result = _Equilibrium(q, ev, True, self.rod.nfev - nfev0, residual, "", L, th, anchors)
        self._commit(result)
        return result
