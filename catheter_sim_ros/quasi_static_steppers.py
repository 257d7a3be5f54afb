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
from dataclasses import dataclass, field, replace

import numpy as np

from .config_checks import check_keys, choice, number
from .contact import node_spacing, return_map
from .kinematics import base_pose
from .quasi_static import QuasiStaticRod, SolverSettings, interruptible_step
from .steppers import DevicePose, StepOutcome

__all__ = ["NewtonStepper", "FlowStepper", "QuasiStaticSettings", "parse_settings", "RELAX_EVALUATIONS",
           "RELAX_DURATION", "RELAX_RTOL", "RELAX_ATOL", "RELAX_POLISH_ITERATIONS", "RELAX_POLISH_BELOW",
           "SUBSTEP_NODE_FRACTION", "SUBSTEP_ROTATION", "MIN_SUBSTEP_FRACTION", "DEFAULT_TICK_WORK",
           "NEWTON_ITERATION_WORK", "MAX_CARRIED_TICKS", "RELAX_STEP_WORK", "RELAX_POLISH_TRIES",
           "RELAX_RETRY_RTOL"]

#: Budget of the fold relaxation in residual evaluations plus Jacobians (the units of ``solver.tick_work``). A
#: count, not a wall-clock limit, so that the same commands give the same states on any machine and under any
#: load. A tick spends at most ``tick_work`` of it (the one that finds the fold: what is left of its own);
#: then the tick returns the flow's state, ``relaxing``, and the next tick goes on, so that a fold no longer
#: stalls the node for 0.1-0.6 s in one tick. The flow runs for RELAX_DURATION relaxation times at most: in
#: effect no bound, because the work budget, not the duration, is the bound. Real anatomy has nearly free modes
#: that relax slowly: in the AneuRisk65 carotids a J tip sliding along the outer wall of a 2 mm siphon bend
#: (C0006) needs ~100 relaxation times, and one turning about the vessel's axis as it enters a 3D bend (C0009,
#: |dq| = 33 from the last equilibrium) ~5,000. A flow stopped after 20 (the old bound), or 1,000, left the rod
#: at a relative residual of 1e-4, from which the polish failed, and every tick from then on failed, or relaxed
#: again, at the same fold. Once settled, BDF's steps grow geometrically, so the long tail is cheap (537 units
#: to t = 5,000 in C0009).
RELAX_EVALUATIONS = 2500
RELAX_DURATION = 1.0e5
#: Tolerances of the relaxation's BDF: the flow only has to bring the rod into the new branch's Newton basin
#: (the polish makes it an equilibrium), so its local error need not be scipy's default (1e-3, which the thesis
#: integrates with): at 1e-2 its steps grow sooner, and in the real_anatomy bench (2026-12-24) the ticks spent
#: relaxing fell by 12 % for the thesis catheter (7,447 -> 6,547, fewer in 9 of its 10 runs) and 19 % for the
#: 5 Fr (3,340 -> 2,719, fewer in all 10), every run still reaching its end. Looser is not safe: at 3e-2 the
#: thesis catheter stalled in C0009 at 67 mm, at 1e-1 at 44 mm (20,000 ticks without reaching the vessel's end;
#: at 3e-2 the coarse flow ran its course without ending in a Newton basin, the polish failed and the relaxation
#: began again from the last equilibrium, 99 times).
RELAX_RTOL, RELAX_ATOL = 1e-2, 1e-6
#: A relaxation that ends without an equilibrium (its polish fails, or a BDF step does) begins again once, from
#: the same last equilibrium at the same pose, with this local error (scipy's default, the thesis' setting):
#: deterministic, a coarse flow that ended outside a Newton basin would otherwise end there again at every
#: later tick, and the catheter would stay held for ever. The stall that RELAX_RTOL's note records at 3e-2
#: (C0009, 67.2 mm) is such a loop; with this retry that run reaches the vessel's end.
RELAX_RETRY_RTOL = 1e-3
#: Newton iterations of the polish tried after a tick of relaxation whose state has a relative residual below
#: RELAX_POLISH_BELOW (or when the flow has run its course): from a settled flow Newton converges in one to
#: three; tried earlier it would only spend the tick's budget on a flow still far from equilibrium.
RELAX_POLISH_ITERATIONS = 3
RELAX_POLISH_BELOW = 1e-4
#: Polishes of a finished flow that the tick's work may cut short before the relaxation is given up: the second
#: starts a tick with its whole budget, which three iterations fit unless their line searches fail.
RELAX_POLISH_TRIES = 2
#: A relaxation tick begins another BDF step while the last step's cost, this before the first (a Jacobian and
#: scipy's four Newton evaluations), still fits in its work; a step that costs more is stopped where the work
#: is spent and undone (:func:`~catheter_sim_ros.quasi_static.interruptible_step`), then taken whole as the
#: next tick's first step. Before, a step could not be stopped, so a tick began one only where the costliest
#: step so far fitted: relaxing ticks used a median 8 of their 20 units in the real carotids, and C0009's thesis
#: catheter spent 1,314 ticks relaxing to the vessel's end at tick_work 20, against 736 with stopped steps (910
#: at the 16 the real-anatomy scenes now use, for the same p99 latency). The work of stopped steps does not
#: count against RELAX_EVALUATIONS (it is done again).
RELAX_STEP_WORK = 5
#: Newton substeps keep the insertion change per solve below this fraction of the contact-node spacing:
#: penalty contact converges from a small neighbourhood only where a node is about to touch the wall.
SUBSTEP_NODE_FRACTION = 0.5
#: ... and the base rotation change per solve below this (rad).
SUBSTEP_ROTATION = 0.2
#: A substep that does not converge is bisected down to this fraction of the nominal substep ...
MIN_SUBSTEP_FRACTION = 1.0 / 16.0
#: ... within a bounded budget of work per tick and substep, ``solver.tick_work``, in residual evaluations plus
#: Jacobians (on the default scene's states a residual costs 0.3 ms and a Jacobian 0.35 ms with the compiled
#: kernels on a 2-core VM; with the bookkeeping about 0.8 ms per unit in a hard tick). A solve the budget cuts
#: short goes on in the next tick; a count, not a clock, so that a re-simulation takes the same path. The
#: default is about the old budget of 48 Newton iterations, so ordinary ticks are unchanged and only folds are
#: spread; 24 bounds a real-time tick near 20 ms, at the cost of more ticks with the device held (see the
#: README).
DEFAULT_TICK_WORK = 150
#: What a Newton iteration costs in those units (a Jacobian and a residual, and the line search's extra
#: trial now and then): no solve, retry or polish is begun with less work than this left in the tick (a solve
#: stops where the tick's work runs out, ``QuasiStaticRod.equilibrium(max_work=...)``).
NEWTON_ITERATION_WORK = 3
#: A solve cut short by the work budget goes on for at most this many more ticks before the fold relaxation
#: takes over (a residual that falls this slowly is no longer Newton's quadratic phase).
MAX_CARRIED_TICKS = 4
#: Time scale (s) the secant predictor's insertion rate is measured in (one 100 Hz tick): it weighs an
#: insertion change against a rotation change (rad) when comparing two device motions.
_PREDICTOR_TICK = 0.01


@dataclass(frozen=True)
class QuasiStaticSettings:
    """``solver:`` settings of the quasi-static steppers: ``newton`` (per-tick equilibrium, the real-time
    default) or the thesis' fictitious-time integration with ``bdf`` / ``radau`` (implicit) or ``rk45``
    (explicit); ``jacobian`` ``analytic`` or ``numerical`` for the implicit ones; ``damping`` mu~ (5.13);
    ``rtol`` / ``atol`` the integrators' tolerances; ``equilibrium`` the Newton solve's settings; ``tick_work``
    the work budget of a ``newton`` tick per substep (residual evaluations plus Jacobians)."""

    name: str = "newton"
    jacobian: str = "analytic"
    damping: float = 1e-3
    equilibrium: SolverSettings = field(default_factory=SolverSettings)
    rtol: float = 1e-3
    atol: float = 1e-6
    tick_work: int = DEFAULT_TICK_WORK


def parse_settings(name: str, raw: dict) -> QuasiStaticSettings:
    """The scene's ``solver:`` mapping for the quasi-static steppers, validated (errors name the key and the
    allowed range)."""
    check_keys(raw, ("name", "jacobian", "damping", "max_iterations", "tolerance", "pseudo_step", "rtol", "atol",
                     "tick_work"), "solver")
    jac = choice(raw, "jacobian", "solver", ("analytic", "numerical"), "analytic")
    eq = SolverSettings(
        max_iterations=number(raw, "max_iterations", "solver", default=12, low=1, high=1000, low_open=False,
                              integer=True),
        tolerance=number(raw, "tolerance", "solver", default=1e-8, low=0.0, high=1e-2),
        pseudo_step=number(raw, "pseudo_step", "solver", default=1e3, low=0.0))
    return QuasiStaticSettings(
        name=name, jacobian=jac, damping=number(raw, "damping", "solver", default=1e-3, low=0.0), equilibrium=eq,
        rtol=number(raw, "rtol", "solver", default=1e-3, low=0.0, high=1.0),
        atol=number(raw, "atol", "solver", default=1e-6, low=0.0, high=1.0),
        tick_work=number(raw, "tick_work", "solver", default=DEFAULT_TICK_WORK, low=10, high=100000,
                         low_open=False, integer=True))


class _Equilibrium:
    """One solved (or attempted) equilibrium of the quasi-static rod."""

    __slots__ = ("q", "ev", "converged", "iterations", "residual", "message", "L", "theta", "anchors", "relaxing",
                 "exhausted", "out_of_work", "resume")

    def __init__(self, q, ev, converged, iterations, residual, message, L, theta, anchors, relaxing=False,
                 exhausted=False, out_of_work=False, resume=None):
        self.q, self.ev, self.converged = q, ev, bool(converged)
        self.iterations, self.residual, self.message = int(iterations), float(residual), message
        self.L, self.theta, self.anchors = float(L), float(theta), anchors
        self.relaxing, self.exhausted, self.out_of_work = bool(relaxing), bool(exhausted), bool(out_of_work)
        self.resume = resume           # the solve's watchdog steps under way (QuasiStaticRod.equilibrium)


class _Relaxation:
    """A fold relaxation under way: the resumable flow integrator, its device pose and friction anchors, and why
    Newton gave up."""

    __slots__ = ("flow", "L", "theta", "anchors", "reason", "step_work", "wasted", "polish_tries", "polish_due",
                 "rtol")

    def __init__(self, flow, L, theta, anchors, reason, rtol=RELAX_RTOL):
        self.flow, self.L, self.theta, self.anchors, self.reason = flow, float(L), float(theta), anchors, reason
        self.rtol = float(rtol)                # the flow's local error (RELAX_RTOL, or RELAX_RETRY_RTOL)
        self.step_work = RELAX_STEP_WORK       # the last BDF step's cost, in work units
        self.wasted = 0                        # work of the steps a tick's budget stopped half-way
        self.polish_tries = 0
        self.polish_due = False                # the last tick found the flow settled but had no work to polish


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
        self._relaxation = None        # a fold relaxation spread over ticks (NewtonStepper)
        self._carried = None           # (solve, ticks): a Newton solve the tick's work budget cut short
        self._stiffness = None         # (equilibrium, (6, 2) base stiffness) of the last one asked for

    @property
    def size(self) -> int:
        """Number of generalised coordinates (strain modes)."""
        return self.rod.size

    def pose(self, rotation: float) -> np.ndarray:
        """Base pose g(s) (4, 4) for a base ``rotation`` (rad)."""
        return base_pose(self._point, self._frame, rotation)

    def set_rod(self, rod) -> None:
        """Solve with ``rod`` (a :class:`~catheter_sim_ros.rod.RodModel` or a coaxial
        :class:`~catheter_sim_ros.coaxial.BundleRod` of the same material length) from the next tick on: the
        instruments of a coaxial scene moved relative to each other. The last equilibrium stays the warm start
        (its unknowns are stress-like, ``H_ref P q`` with a fixed H_ref) and keeps the grid it was solved on; the
        friction anchors are in the bundle's material coordinate (the reach instrument's)."""
        if rod.length != self.rod.rod.length:
            raise ValueError(f"set_rod: the material length must stay {self.rod.rod.length} m (got {rod.length})")
        self.rod.set_rod(rod)
        self._stiffness = None

    # -- the Stepper interface ----------------------------------------------------------------------------------
    def reset(self, pose: DevicePose) -> StepOutcome:
        self._good = None
        self._previous = None
        self._anchor = None
        self._relaxation = None
        self._carried = None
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
        if result is not None and (result.converged or result.relaxing):
            return self._outcome(result)
        outcome = self._outcome(self._good)
        outcome.converged = False
        outcome.message, outcome.iterations, outcome.residual = message, iterations, residual
        return outcome

    def base_stiffness(self) -> np.ndarray | None:
        """d ``base_wrench`` / d (inserted length, base rotation) (6, 2) at the last good equilibrium (the state
        a converged or held tick reports), by :meth:`QuasiStaticRod.device_stiffness`; None while no
        equilibrium is known. Computed once per equilibrium (about as much work as four Newton iterations),
        outside the tick's work budget, so asking for it does not change the states."""
        good = self._good
        if good is None or not good.converged:
            return None
        if self._stiffness is not None and self._stiffness[0] is good:
            return self._stiffness[1]
        counts = self.rod.nfev, self.rod.njev
        try:
            stiffness = self.rod.device_stiffness(good.ev, good.theta, self.pose)
        finally:
            self.rod.nfev, self.rod.njev = counts
        if not np.all(np.isfinite(stiffness)):
            return None
        self._stiffness = (good, stiffness)
        return stiffness

    # -- equilibria ------------------------------------------------------------------------------------------
    def _solve(self, L: float, theta: float, q0: np.ndarray, anchors, max_work: int | None = None,
               resume=None) -> _Equilibrium:
        res = self.rod.equilibrium(q0, L, self.pose(theta), anchors, self.settings.equilibrium,
                                   max_work=None if max_work is None else max(int(max_work), 1), resume=resume)
        return _Equilibrium(res.q, res.evaluation, res.converged, res.iterations, res.residual, res.message,
                            L, theta, anchors, exhausted=res.exhausted, out_of_work=res.out_of_work,
                            resume=res.resume)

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
        grid = result.ev.grid if result.ev.grid is not None else self.rod.prepare(result.L)[0]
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
        grid = ev.grid if ev.grid is not None else self.rod.prepare(result.L)[0]
        pos = ev.kin.positions
        active = ev.gap > 0
        tip_force = ev.contact_force[-1] if ev.contact_force.size else np.zeros(3)
        points, forces, gaps = pos[grid.contact][active], ev.contact_force[active], ev.gap[active]
        if ev.peaks is not None and ev.peaks.left.size:      # contact between the nodes (closest_point)
            pk = ev.peaks.peaks
            on = pk.gap > 0
            points = np.concatenate((points, pk.point[on]))
            forces = np.concatenate((forces, ev.peaks.force[on]))
            gaps = np.concatenate((gaps, pk.gap[on]))
        return StepOutcome(
            converged=result.converged, pose=DevicePose(result.L, result.theta), iterations=result.iterations,
            residual=result.residual, message=result.message, q=result.q.copy(), arc_length=grid.X - grid.s,
            positions=pos.copy(), rotations=ev.kin.rotations.copy(),
            contact_points=points.copy(), contact_forces=forces.copy(), contact_gaps=gaps.copy(),
            base_wrench=ev.base_wrench.copy(),
            tip_wrench=np.concatenate((tip_force, np.zeros(3))), relaxing=result.relaxing)

    def _advance(self, L0: float, th0: float, L: float, th: float, dt: float) -> _Equilibrium:
        raise NotImplementedError


class NewtonStepper(_QuasiStaticStepper):
    """The real-time path: per-tick Newton solves of G(q) = 0 (thesis ch. 5 equilibrium, pseudo-transient)."""

    def _advance(self, L0: float, th0: float, L: float, th: float, dt: float) -> _Equilibrium:
        """Move the equilibrium from the device pose (L0, th0) to (L, th).

        Substeps keep the insertion change per solve below ``SUBSTEP_NODE_FRACTION`` of a contact-node spacing
        and the rotation change below ``SUBSTEP_ROTATION``. The tick's work is bounded (``tick_work`` per
        substep): a solve that runs out of it while its residual still falls is carried into the next tick
        (``MAX_CARRIED_TICKS`` at most), its iterate returned flagged ``relaxing``. A substep that fails
        otherwise is bisected down to ``MIN_SUBSTEP_FRACTION`` of its length, then relaxed along the damped flow
        over the next ticks (:meth:`_relax`, a fold). While a solve is carried or a relaxation is under way the
        device holds at its pose (the façade's rule for a state short of the command)."""
        work0 = self._work()
        if self._relaxation is not None:
            return self._relax(self.settings.tick_work)
        spacing = node_spacing(self._contact, self.rod.rod.length, L)
        n_sub = max(1, int(math.ceil(abs(L - L0) / (SUBSTEP_NODE_FRACTION * spacing))),
                    int(math.ceil(abs(th - th0) / SUBSTEP_ROTATION)))
        budget = self.settings.tick_work * n_sub
        if self._carried is not None:
            carried, ticks = self._carried
            self._carried = None
            result = self._solve(carried.L, carried.theta, carried.q, carried.anchors, self._work_left(work0, budget),
                                 resume=carried.resume)
            if not result.converged:
                return self._carry_or_relax(result, ticks + 1, work0, budget)
            self._commit(result)
            if self._work_left(work0, budget) < NEWTON_ITERATION_WORK:
                return result                          # the tick's work is spent: the device holds here
            L0, th0 = result.L, result.theta
        nominal = 1.0 / n_sub
        frac, width = 0.0, nominal
        used = 0
        result = None
        while frac < 1.0 - 1e-12:
            f = min(frac + width, 1.0)
            Li, thi = L0 + (L - L0) * f, th0 + (th - th0) * f
            start, anchors = self._predict(Li, thi), self._anchors_for(Li)
            result = self._solve(Li, thi, start, anchors, self._work_left(work0, budget))
            used += result.iterations
            if not result.converged and not result.exhausted and start is not self._good.q \
                    and self._work_left(work0, budget) >= NEWTON_ITERATION_WORK:
                # the secant step can carry a node deep into the wall, where the residual is all penalty force and
                # no Newton direction decreases it; the last equilibrium is an unbiased start
                result = self._solve(Li, thi, self._good.q, anchors, self._work_left(work0, budget))
                used += result.iterations
            if result.converged:
                self._commit(result)
                frac, width = f, min(2.0 * width, nominal)
                continue
            if result.out_of_work or self._work_left(work0, budget) < NEWTON_ITERATION_WORK:
                # cut short by the tick's budget, not failed: go on next tick
                carried = self._carry_or_relax(result, 1, work0, budget)
                carried.iterations += used - result.iterations
                return carried
            if width <= nominal * MIN_SUBSTEP_FRACTION:
                relaxed = self._start_relaxation(Li, thi, anchors, result.message, work0, budget)
                relaxed.iterations += used
                return relaxed
            width *= 0.5
        result.iterations = used
        return result

    def _carry_or_relax(self, result: _Equilibrium, ticks: int, work0: int, budget: int) -> _Equilibrium:
        """A solve that did not converge: carried into the next tick when its iterations ran out while the
        residual fell (its iterate is the tick's state, flagged ``relaxing``), else, or after
        ``MAX_CARRIED_TICKS``, a fold relaxation from the last equilibrium at the solve's pose."""
        if result.exhausted and ticks <= MAX_CARRIED_TICKS and np.all(np.isfinite(result.q)):
            self._carried = (result, ticks)
            return _Equilibrium(result.q, result.ev, False, result.iterations, result.residual,
                                f"relaxing toward equilibrium: the solve goes on next tick ({ticks} of "
                                f"{MAX_CARRIED_TICKS}; residual {result.residual:.3g})", result.L, result.theta,
                                result.anchors, relaxing=True)
        return self._start_relaxation(result.L, result.theta, result.anchors, result.message, work0, budget)

    def _start_relaxation(self, L: float, theta: float, anchors, reason: str, work0: int,
                          budget: int) -> _Equilibrium:
        """Begin a fold relaxation at the device pose (L, theta) from the last good equilibrium, with the rest
        of this tick's work."""
        self._relaxation = self._new_relaxation(L, theta, anchors, reason, RELAX_RTOL)
        return self._relax(min(budget - (self._work() - work0), self.settings.tick_work))

    def _new_relaxation(self, L: float, theta: float, anchors, reason: str, rtol: float) -> _Relaxation:
        """The damped flow (5.21) at the device pose (L, theta) from the last good equilibrium, not yet stepped."""
        flow = self.rod.flow(self._good.q, RELAX_DURATION, L, self.pose(theta), 1.0, anchors, rtol=rtol,
                             atol=RELAX_ATOL)
        return _Relaxation(flow, L, theta, anchors, reason, rtol)

    def _work(self) -> int:
        """Work done by the rod solver so far: residual evaluations plus Jacobians."""
        return self.rod.nfev + self.rod.njev

    def _work_left(self, work0: int, budget: int) -> int:
        """What is left of the tick's ``budget`` (the tick started at ``work0``)."""
        return budget - (self._work() - work0)

    def _relax(self, work: int) -> _Equilibrium:
        """One tick of the fold relaxation (the rod snaps to another branch as contact moves between nodes):
        the damped flow (5.21) at the relaxation's device pose, from the last good equilibrium, by an implicit
        BDF integrator over at most RELAX_DURATION relaxation times, ``work`` evaluations and Jacobians in this
        tick (none: only the flow's state) and RELAX_EVALUATIONS in all; then a Newton polish of at most
        ``RELAX_POLISH_ITERATIONS``. Returns the converged equilibrium (committed, the relaxation ends), the
        flow's state flagged ``relaxing`` (the next tick goes on), or a failure (the relaxation ends; the
        last good equilibrium stands)."""
        relax = self._relaxation
        flow = relax.flow
        start = flow.work[0]
        message = None
        # A flow the last tick found settled is polished first, with the whole tick's work: stepping it on would
        # only take BDF's ever longer steps through a settled state (one cost 55 units in the curved tube).
        # Otherwise the flow steps while the last step's cost still fits in the tick's work (keeping one unit for
        # the state's evaluation after it); a step costlier than that, which the budget stops half-way, is
        # undone and taken whole by the next tick, so the tick's work is never exceeded and the path does not
        # depend on the budget. The first step of a tick is never stopped: where one step costs more than a
        # tick's work (a small tick_work, BDF refactoring on a stiff contact state) the flow would otherwise
        # never move again, and the device would be held for ever.
        while not relax.polish_due and flow.status == "running" and flow.work[0] - relax.wasted < RELAX_EVALUATIONS \
                and work > 0 and (flow.work[0] == start or flow.work[0] - start + relax.step_work + 1 <= work):
            before = flow.work[0]
            stepped, step_message = interruptible_step(flow, None if before == start else start + work - 1)
            if not stepped:
                relax.wasted += flow.work[0] - before
                break
            relax.step_work = flow.work[0] - before
            if flow.status == "failed" or not np.all(np.isfinite(flow.y)):
                message = f"{relax.reason}; relaxation failed: {step_message or 'non-finite state'}"
                break
        spent = flow.work[0] - start
        if message is None:
            g0 = self.pose(relax.theta)
            q = flow.y.copy()
            ev = self.rod.evaluate(q, relax.L, g0, relax.anchors, jacobian=False)
            residual = self.rod.residual_norms(ev, relax.L)[1]
            going = flow.status == "running" and flow.work[0] - relax.wasted < RELAX_EVALUATIONS
            res = None
            left = work - spent - 1
            relax.polish_due = False
            if (residual < RELAX_POLISH_BELOW or not going) and left < NEWTON_ITERATION_WORK:
                going = relax.polish_due = True     # the polish waits for the next tick's work
            elif residual < RELAX_POLISH_BELOW or not going:
                # a fixed polish, even when solver.max_iterations is smaller (the flow has already done the work)
                polish = replace(self.settings.equilibrium, max_iterations=RELAX_POLISH_ITERATIONS)
                relax.polish_tries += 1
                res = self.rod.equilibrium(q, relax.L, g0, relax.anchors, polish, max_work=left)
                if res.converged:
                    result = _Equilibrium(res.q, res.evaluation, True, res.iterations + spent, res.residual, "",
                                          relax.L, relax.theta, relax.anchors)
                    self._relaxation = None
                    self._commit(result)
                    # the rod snapped: the secant through the equilibrium before the fold would extrapolate the
                    # snap itself into the next tick (|dq| = 33 in a real carotid), a start from which Newton
                    # spends the tick's work and fails, so that the next tick relaxes again
                    self._previous = None
                    return result
                if not going and res.out_of_work and relax.polish_tries < RELAX_POLISH_TRIES:
                    going = True       # the flow is done, the polish was cut short by the tick's work: again
            if going:
                return _Equilibrium(q, ev, False, spent, residual,
                                    f"relaxing toward equilibrium at t = {flow.t:.3g} of {RELAX_DURATION:g} "
                                    f"relaxation times ({relax.reason})", relax.L, relax.theta, relax.anchors,
                                    relaxing=True)
            message = f"relaxation did not reach equilibrium: {res.message}"
        failed = self._good
        if relax.rtol > RELAX_RETRY_RTOL:
            # once more, as finely as the thesis integrates, from the last equilibrium (the state this tick shows,
            # at its own pose); the next tick steps the new flow
            self._relaxation = self._new_relaxation(relax.L, relax.theta, relax.anchors, relax.reason,
                                                    RELAX_RETRY_RTOL)
            return _Equilibrium(failed.q, failed.ev, False, spent, math.inf,
                                f"relaxing toward equilibrium: begun again at rtol {RELAX_RETRY_RTOL:g} ({message})",
                                failed.L, failed.theta, failed.anchors, relaxing=True)
        self._relaxation = None
        return _Equilibrium(failed.q, failed.ev, False, spent, math.inf, message, failed.L, failed.theta,
                            failed.anchors)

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
