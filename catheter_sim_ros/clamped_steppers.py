"""The clamped-free solvers of ch. 3 behind the stepper interface, for scenes without a vessel, so a thesis
benchmark runs from a scene file: ``solver.name: collocation`` with ``mode: dynamic`` (Chebyshev collocation,
§3.4), ``lagrangian_dynamic`` (Legendre strain modes, (2.27)) and ``shooting`` (single shooting on Lambda(0),
(2.20)-(2.22), ``mode: static`` or ``dynamic``). The static collocation stepper is in
:mod:`catheter_sim_ros.collocation`.

The rod is clamped at the insertion point, at the device pose of the reset (its inserted length is the free
length, its rotation turns the clamp), under the scene's loads. It starts at rest, straight (``start: rest``, the
cantilever and the rubber rod) or in its static equilibrium under the loads (``start: static``), and the loads can
be switched off at a time (``release_at``, the rod bent and released). A tick of dt seconds is ceil(dt /
time_step) Newmark steps of equal length. The clamp does not move: a command that would move it is refused
(converged False, the device held at the clamp), since moving the proximal end is the free-free solver's job
(ch. 4, the proximal hand).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .steppers import StepOutcome

__all__ = ["DynamicSettings", "parse_dynamic_settings", "tick_steps", "ClampedStepper", "ClampedDynamicStepper",
           "StaticCollocationStepper", "StaticShootingStepper",
           "make_collocation_stepper", "make_lagrangian_stepper", "make_shooting_stepper"]

#: Newmark steps per tick above this are refused (a 100 Hz tick at 1 us steps): a scene asking for more would stall
#: the node for minutes per tick.
MAX_STEPS_PER_TICK = 10000


@dataclass(frozen=True)
class DynamicSettings:
    """``solver:`` settings of the dynamic clamped-free steppers (SI units).

    Attributes:
        name: ``collocation`` (with ``mode: dynamic``), ``lagrangian_dynamic`` or ``shooting``.
        mode: ``dynamic``; ``static`` for shooting (an equilibrium per tick).
        time_step: largest Newmark step (s), in (0, 0.1].
        beta, gamma: Newmark parameters (1/4, 1/2: no numerical damping).
        start: ``rest`` (stress-free, at rest) or ``static`` (the equilibrium under the loads, at rest).
        release_at: simulation time (s) from which the loads are off, or None (never).
        points: Chebyshev nodes per smooth piece (collocation).
        nodes: the Chebyshev node set, ``lobatto`` or the thesis' ``roots`` (collocation).
        tolerance / max_iterations: Newton's, on the dimensionless residual.
        load_steps: load steps of a static start.
        max_step: largest integration step of shooting (m).
    """

    name: str
    time_step: float = 1e-3
    beta: float = 0.25
    gamma: float = 0.5
    start: str = "rest"
    release_at: float | None = None
    points: int = 30
    nodes: str = "lobatto"
    tolerance: float = 1e-10
    max_iterations: int = 50
    load_steps: int = 10
    mode: str = "dynamic"
    max_step: float = 0.01


DYNAMIC_KEYS = ("name", "mode", "time_step", "beta", "gamma", "start", "release_at", "points", "nodes", "tolerance",
                "max_iterations", "load_steps", "max_step")
#: the keys each solver takes
SOLVER_KEYS = {"collocation": tuple(k for k in DYNAMIC_KEYS if k != "max_step"),
               "lagrangian_dynamic": tuple(k for k in DYNAMIC_KEYS if k not in ("mode", "points", "nodes", "max_step")),
               "shooting": tuple(k for k in DYNAMIC_KEYS if k not in ("points", "nodes"))}


def parse_dynamic_settings(name: str, raw: dict) -> DynamicSettings:
    """The scene's ``solver:`` mapping of a dynamic clamped-free solver, validated (errors name the key and the
    range)."""
    from .chebyshev import NODE_SETS
    from .collocation import MAX_POINTS
    from .config_checks import check_keys, choice, number

    check_keys(raw, SOLVER_KEYS.get(name, DYNAMIC_KEYS), "solver")
    mode = "dynamic"
    if name == "shooting":
        mode = choice(raw, "mode", "solver", ("static", "dynamic"), "static")
    return DynamicSettings(
        name=name, mode=mode,
        max_step=number(raw, "max_step", "solver", default=0.01, low=0.0, high=10.0),
        time_step=number(raw, "time_step", "solver", default=1e-3, low=0.0, high=0.1),
        beta=number(raw, "beta", "solver", default=0.25, low=0.0, high=0.5),
        gamma=number(raw, "gamma", "solver", default=0.5, low=0.5, high=1.0, low_open=False),
        start=choice(raw, "start", "solver", ("rest", "static"), "rest"),
        release_at=number(raw, "release_at", "solver", default=None, low=0.0, low_open=False)
        if raw.get("release_at") is not None else None,
        points=number(raw, "points", "solver", default=30, low=2, high=MAX_POINTS, low_open=False, integer=True),
        nodes=choice(raw, "nodes", "solver", NODE_SETS, "lobatto"),
        tolerance=number(raw, "tolerance", "solver", default=1e-10, low=0.0, high=1e-2),
        max_iterations=number(raw, "max_iterations", "solver", default=50, low=1, high=1000, low_open=False,
                              integer=True),
        load_steps=number(raw, "load_steps", "solver", default=10, low=1, high=1000, low_open=False, integer=True))


class ClampedStepper:
    """What every clamped-free stepper shares: the scene (which must have no vessel), its settings, its loads and
    the clamp pose for a device rotation."""

    def __init__(self, scene, what: str = ""):
        from .collocation import CollocationLoads
        from .kinematics import base_pose

        if scene.wall is not None:
            raise ValueError(f"solver.name: {scene.solver.name}{what} solves a clamped rod without a vessel "
                             "(vessel: {type: none}); for contact use newton")
        self.name = scene.solver.name
        self.settings = scene.solver
        self._scene = scene
        self._base_pose = base_pose
        self._loads = CollocationLoads.from_scene(scene.loads)

    def pose(self, rotation: float) -> np.ndarray:
        """Pose of the clamp for a base ``rotation`` (rad): a 4x4 homogeneous transform."""
        ins = self._scene.insertion
        return self._base_pose(ins.point, ins.frame, rotation)


class ClampedDynamicStepper(ClampedStepper):
    """A dynamic clamped-free solver as a stepper (see the module docstring). ``build(base, inserted_length,
    loads, dt)`` makes the solver (DynamicCollocation, DynamicLagrangian or a dynamic Shooting) for a clamp pose
    (4, 4), a free length (m), the loads and a time step (s); ``static(solver)`` solves its static equilibrium
    under its loads (a NewtonOutcome). Each solver keeps its own factorised Jacobian."""

    _CACHE = 4

    def __init__(self, scene, build, static):
        from .collocation import CollocationLoads

        super().__init__(scene, " (dynamic)")
        self._no_loads = CollocationLoads()
        self._build, self._static = build, static
        self._solvers: dict = {}                  # time step -> (solver, its kept Jacobian)
        self._clamp = None
        self._state = None
        self._result = None
        self.time = 0.0

    def _solver(self, pose, dt):
        """The solver for a time step, and its JacobianReuse."""
        from .newton import JacobianReuse

        key = round(dt, 15)
        entry = self._solvers.get(key)
        if entry is None:
            entry = (self._build(self.pose(pose.rotation), pose.inserted_length, self._loads, dt), JacobianReuse())
            if len(self._solvers) >= self._CACHE:
                self._solvers.pop(next(iter(self._solvers)))
            self._solvers[key] = entry
        return entry

    def _loads_at(self, t: float):
        release = self.settings.release_at
        return self._no_loads if release is not None and t >= release - 1e-12 else self._loads

    def _outcome(self, converged=True, message="", iterations=0, residual=0.0) -> StepOutcome:
        solver, ev = self._result
        g = ev.poses
        empty = np.zeros((0, 3))
        return StepOutcome(converged=converged, pose=self._clamp, iterations=iterations, residual=residual,
                           message=message, q=self._state.x.copy(), arc_length=solver.grid.X - solver.grid.s,
                           positions=g[:, :3, 3].copy(), rotations=g[:, :3, :3].copy(), contact_points=empty,
                           contact_forces=empty, contact_gaps=np.zeros(0), base_wrench=_base_wrench(ev),
                           tip_wrench=np.zeros(6))

    def reset(self, pose) -> StepOutcome:
        self._clamp, self.time = pose, 0.0
        self._solvers.clear()
        dt = float(self.settings.time_step)
        try:
            solver, _ = self._solver(pose, dt)
            if self.settings.start == "static":
                result = self._static(solver)
                if not result.converged:
                    raise ValueError(f"{self.name}: static start: {result.message}")
                x, ev = result.x, result.evaluation
            else:
                x = np.zeros(solver.size)
                ev = solver.evaluate_step(x, solver.rest(x), jacobian=False)
        except ValueError:
            raise
        except Exception as exc:  # noqa: BLE001 - reported as a bad scene, never a traceback
            raise ValueError(f"{self.name}: the initial state could not be built: {exc}") from exc
        self._state = solver.rest(x)
        self._result = (solver, ev)
        return self._outcome()

    def advance(self, start, end, dt: float) -> StepOutcome:
        clamp = self._clamp
        if abs(end.inserted_length - clamp.inserted_length) > 1e-12 or abs(end.rotation - clamp.rotation) > 1e-12:
            return self._outcome(False, f"{self.name} (dynamic, clamped) keeps its clamp at "
                                 f"{clamp.inserted_length:.6g} m inserted and {clamp.rotation:.6g} rad: commands do "
                                 "not move it")
        try:
            n, h = tick_steps(dt, self.settings.time_step)
            solver, reuse = self._solver(clamp, h)
            state, iterations, result = self._state, 0, None
            for k in range(n):
                loads = self._loads_at(self.time + (k + 1) * h)
                result, state = solver.step(state, loads, self.settings.tolerance, self.settings.max_iterations,
                                            reuse=reuse)
                iterations += result.iterations
                if not result.converged:
                    return self._outcome(False, f"step {k + 1}/{n} at t = {self.time + (k + 1) * h:.6g} s: "
                                         f"{result.message}", iterations, result.residual)
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape a tick
            return self._outcome(False, f"solver error: {type(exc).__name__}: {exc}")
        self._state, self.time = state, self.time + dt
        self._result = (solver, result.evaluation)
        return self._outcome(True, "", iterations, result.residual)


def tick_steps(dt: float, time_step: float) -> tuple[int, float]:
    """A tick of ``dt`` seconds as n equal Newmark steps no longer than ``time_step``: (n, dt / n); ValueError for a
    tick that is not > 0 or that needs more than :data:`MAX_STEPS_PER_TICK` steps."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"tick dt must be > 0 s (got {dt!r})")
    n = max(1, math.ceil(dt / time_step - 1e-9))
    if n > MAX_STEPS_PER_TICK:
        raise ValueError(f"a tick of {dt} s needs {n} steps of at most {time_step} s (limit {MAX_STEPS_PER_TICK})")
    return n, dt / n


def _base_wrench(ev) -> np.ndarray:
    """(force, torque about the clamp point) the rod applies on the clamp, world frame: Lambda(0) rotated out of
    the base frame (collocation), or the Lagrangian evaluation's own."""
    if hasattr(ev, "stress"):
        R = ev.poses[0, :3, :3]
        lam = ev.stress[:, 0]
        return np.concatenate((R @ lam[3:], R @ lam[:3]))
    return np.asarray(ev.base_wrench, dtype=float)


def make_collocation_stepper(scene):
    """``solver.name: collocation`` with ``mode: dynamic``."""
    from .collocation import DynamicCollocation

    s = scene.solver

    def build(base, inserted_length, loads, dt):
        l = scene.rod.length
        return DynamicCollocation(scene.rod, s.points, loads, base, scene.max_segment_length,
                                  start=max(l - inserted_length, 0.0), node_set=s.nodes, time_step=dt, beta=s.beta,
                                  gamma=s.gamma)

    def static(solver):
        return solver.solve_with_load_steps(s.load_steps, s.tolerance, s.max_iterations)

    return ClampedDynamicStepper(scene, build, static)


def make_lagrangian_stepper(scene):
    """``solver.name: lagrangian_dynamic``: the scene's strain modes (``model.modes``, ``model.strains``)."""
    from .lagrangian_dynamic import DynamicLagrangian

    s = scene.solver

    def build(base, inserted_length, loads, dt):
        return DynamicLagrangian(scene.rod, scene.basis, loads, base, dt, s.beta, s.gamma, scene.max_segment_length,
                                 inserted_length=min(inserted_length, scene.rod.length))

    def static(solver):
        return solver.solve_static(None, s.load_steps, s.tolerance, s.max_iterations)

    return ClampedDynamicStepper(scene, build, static)


class StaticShootingStepper(ClampedStepper):
    """``solver.name: shooting`` with ``mode: static``: each tick solves the equilibrium of the rod clamped at the
    device's end pose (inserted length = free length, rotation turns the clamp) under the scene's loads, by
    shooting from the previous Lambda(0)."""

    def __init__(self, scene):
        super().__init__(scene)
        self._good = None

    def _solver(self, pose):
        from .shooting import Shooting

        l = self._scene.rod.length
        return Shooting(self._scene.rod, self._loads, self.pose(pose.rotation), self.settings.max_step,
                        start=max(l - pose.inserted_length, 0.0))

    def _outcome(self, solver, result, pose, converged=True, message="") -> StepOutcome:
        ev = result.evaluation
        g = ev.poses
        empty = np.zeros((0, 3))
        return StepOutcome(converged=converged, pose=pose, iterations=result.iterations, residual=result.residual,
                           message=message or result.message, q=result.x.copy(), arc_length=solver.X - solver.start,
                           positions=g[:, :3, 3].copy(), rotations=g[:, :3, :3].copy(), contact_points=empty,
                           contact_forces=empty, contact_gaps=np.zeros(0), base_wrench=ev.base_wrench,
                           tip_wrench=np.zeros(6))

    def reset(self, pose) -> StepOutcome:
        s = self.settings
        try:
            solver = self._solver(pose)
            result = solver.solve_with_load_steps(s.load_steps, s.tolerance, s.max_iterations)
        except Exception as exc:  # noqa: BLE001 - reported as a bad scene, never a traceback
            raise ValueError(f"shooting: the initial state could not be built: {exc}") from exc
        if not result.converged:
            raise ValueError(f"shooting: the initial state did not converge: {result.message}")
        self._good = (solver, result, pose)
        return self._outcome(solver, result, pose)

    def advance(self, start, end, dt: float) -> StepOutcome:
        old_solver, old_result, old_pose = self._good
        try:
            solver = old_solver if end == old_pose else self._solver(end)
            result = solver.solve(old_result.x, None, self.settings.tolerance, self.settings.max_iterations)
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape a tick
            return self._outcome(old_solver, old_result, old_pose, False, f"solver error: {type(exc).__name__}: {exc}")
        if not result.converged:
            return self._outcome(old_solver, old_result, old_pose, False, result.message)
        self._good = (solver, result, end)
        return self._outcome(solver, result, end)


def make_shooting_stepper(scene):
    """``solver.name: shooting``: static (an equilibrium per tick, the clamp follows the device) or dynamic."""
    if scene.solver.mode == "static":
        return StaticShootingStepper(scene)
    from .shooting import Shooting

    s = scene.solver

    def build(base, inserted_length, loads, dt):
        l = scene.rod.length
        return Shooting(scene.rod, loads, base, s.max_step, dt, s.beta, s.gamma, start=max(l - inserted_length, 0.0))

    def static(solver):
        return solver.solve_with_load_steps(s.load_steps, s.tolerance, s.max_iterations)

    return ClampedDynamicStepper(scene, build, static)


class StaticCollocationStepper(ClampedStepper):
    """``solver.name: collocation``: the static clamped-free rod of §3.4 behind the stepper interface, for scenes
    without a vessel (a rod clamped at the insertion point, under the scene's loads). The device's inserted length
    is the free length and its rotation turns the clamp; each tick solves the equilibrium at the end pose,
    warm-started from the previous stress interpolated onto the new nodes. Contact is the dynamic solvers' (ch. 4)."""

    _CACHE = 4

    def __init__(self, scene):
        super().__init__(scene)
        self._solvers: dict = {}
        self._good = None                    # (solver, result, pose) of the last converged state

    @property
    def size(self) -> int:
        return 0 if self._good is None else self._good[0].size

    def _solver(self, pose):
        from .collocation import StaticCollocation

        key = (round(pose.inserted_length, 15), round(pose.rotation, 15))
        solver = self._solvers.get(key)
        if solver is None:
            l = self._scene.rod.length
            solver = StaticCollocation(self._scene.rod, self.settings.points, self._loads, self.pose(pose.rotation),
                                       self._scene.max_segment_length, start=max(l - pose.inserted_length, 0.0),
                                       node_set=self.settings.nodes)
            if len(self._solvers) >= self._CACHE:
                self._solvers.pop(next(iter(self._solvers)))
            self._solvers[key] = solver
        return solver

    def _outcome(self, solver, result, pose, converged=True, message="") -> StepOutcome:
        g = result.evaluation.poses
        w = result.base_wrench
        empty = np.zeros((0, 3))
        return StepOutcome(converged=converged, pose=pose, iterations=result.iterations, residual=result.residual,
                           message=message or result.message, q=result.x.copy(),
                           arc_length=solver.grid.X - solver.grid.s,
                           positions=g[:, :3, 3].copy(), rotations=g[:, :3, :3].copy(), contact_points=empty,
                           contact_forces=empty, contact_gaps=np.zeros(0), base_wrench=np.concatenate((w[3:], w[:3])),
                           tip_wrench=np.zeros(6))

    def reset(self, pose) -> StepOutcome:
        self._good = None
        try:
            solver = self._solver(pose)
            result = solver.solve_with_load_steps(self.settings.load_steps, self.settings.tolerance,
                                                  self.settings.max_iterations)
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape
            raise ValueError(f"collocation: the initial state could not be built: {exc}") from exc
        self._good = (solver, result, pose)                # the initial state is the first good one, as newton's
        return self._outcome(solver, result, pose, converged=result.converged)

    def advance(self, start, end, dt: float) -> StepOutcome:
        old_solver, old_result, old_pose = self._good
        try:
            solver = self._solver(end)
            x0 = old_result.x if solver is old_solver else old_solver.stress_at(old_result.x, solver.nodes).ravel()
            result = solver.solve(x0, None, self.settings.tolerance, self.settings.max_iterations)
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape a tick
            out = self._outcome(old_solver, old_result, old_pose, converged=False,
                                message=f"solver error: {type(exc).__name__}: {exc}")
            return out
        if not result.converged:
            return self._outcome(old_solver, old_result, old_pose, converged=False, message=result.message)
        self._good = (solver, result, end)
        return self._outcome(solver, result, end)
