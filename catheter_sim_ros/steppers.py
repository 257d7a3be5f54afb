"""The stepper interface: how every rod solver plugs in behind the :class:`~catheter_sim_ros.Simulation` façade.

The façade owns the device (inserted length and base rotation), the commands, the speed limits and the clock;
a *stepper* owns everything solver-specific (its unknowns, warm starts, friction anchors, substeps and fallbacks)
and moves the rod's equilibrium (or dynamic state) from one device pose to the next::

    stepper = make_stepper(scene)                      # by scene.solver.name, from the registry
    outcome = stepper.reset(DevicePose(L0, theta0))    # the initial state
    outcome = stepper.advance(start, end, dt)          # one tick: device pose start -> end over dt seconds

Neither call raises for a solve that fails: the outcome says ``converged=False`` with a message and carries the
last good state, whose device pose (``outcome.pose``) is where the catheter actually is, so the façade can hold
the device there instead of running ahead of a frozen catheter.

A stepper may also offer ``base_stiffness() -> (6, 2) array or None``: the tangent stiffness of the last
reported equilibrium's base wrench with respect to (inserted length, rotation), for haptic rendering
(:meth:`~catheter_sim_ros.Simulation.base_stiffness`); the quasi-static steppers do.

A new solver is a class with ``name``, ``reset`` and ``advance`` registered under a name (see
:func:`register_stepper`), with the function of its own module that parses and validates its ``solver:``
settings (:func:`parse_solver_settings` hands it the mapping).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np

__all__ = ["DevicePose", "StepOutcome", "Stepper", "SolverOptions", "register_stepper", "make_stepper",
           "stepper_names", "parse_solver_settings"]


@dataclass(frozen=True)
class DevicePose:
    """Pose of the insertion device: ``inserted_length`` (m) and base ``rotation`` (rad)."""

    inserted_length: float
    rotation: float


@dataclass
class StepOutcome:
    """What a stepper returns for a reset or a tick (SI units, world frame).

    ``pose`` is the device pose the arrays belong to: the requested end pose when ``converged`` (or the pose a
    relaxation converged at, short of it), the last pose the solver reached otherwise. ``relaxing`` (with
    ``converged`` False) marks a state on the way to the equilibrium at ``pose``, a point of the damped flow that a
    solver spreads over several ticks to keep each tick's cost bounded; the façade holds the device there, as for
    a failed tick, until it converges.
    Arrays: ``arc_length`` (N,) from the insertion point, ``positions`` (N, 3), ``rotations`` (N, 3, 3),
    penetrating contacts ``contact_points`` / ``contact_forces`` (M, 3) (wall on catheter) / ``contact_gaps``
    (M,) (> 0 is penetration), ``base_wrench`` (6,) (force then torque the catheter applies on the device),
    ``tip_wrench`` (6,), and the solver's unknowns ``q``.
    """

    converged: bool
    pose: DevicePose
    iterations: int
    residual: float
    message: str
    q: np.ndarray = field(repr=False)
    arc_length: np.ndarray = field(repr=False)
    positions: np.ndarray = field(repr=False)
    rotations: np.ndarray = field(repr=False)
    contact_points: np.ndarray = field(repr=False)
    contact_forces: np.ndarray = field(repr=False)
    contact_gaps: np.ndarray = field(repr=False)
    base_wrench: np.ndarray = field(repr=False)
    tip_wrench: np.ndarray = field(repr=False)
    relaxing: bool = False


@runtime_checkable
class Stepper(Protocol):
    """What the façade needs of a solver (see the module docstring)."""

    name: str

    def reset(self, pose: DevicePose) -> StepOutcome:
        """Forget all history and return the state at rest for ``pose``."""
        ...

    def advance(self, start: DevicePose, end: DevicePose, dt: float) -> StepOutcome:
        """Move from the state at ``start`` (the previous outcome's pose) to ``end`` over ``dt`` seconds."""
        ...


@dataclass(frozen=True)
class SolverOptions:
    """Settings of a stepper registered without a parser: its ``name`` and the scene's ``solver:`` mapping."""

    name: str
    options: dict = field(default_factory=dict)


#: Built-in steppers by solver name: (module, class, settings parser), imported on first use so that a scene
#: only loads the solver it runs.
_BUILTIN = {
    "newton": ("catheter_sim_ros.quasi_static_steppers", "NewtonStepper", "parse_settings"),
    "bdf": ("catheter_sim_ros.quasi_static_steppers", "FlowStepper", "parse_settings"),
    "radau": ("catheter_sim_ros.quasi_static_steppers", "FlowStepper", "parse_settings"),
    "rk45": ("catheter_sim_ros.quasi_static_steppers", "FlowStepper", "parse_settings"),
    "collocation": ("catheter_sim_ros.collocation", "make_stepper", "parse_settings"),
    "lagrangian_dynamic": ("catheter_sim_ros.clamped_steppers", "make_lagrangian_stepper", "parse_dynamic_settings"),
    "shooting": ("catheter_sim_ros.clamped_steppers", "make_shooting_stepper", "parse_dynamic_settings"),
    "dynamic": ("catheter_sim_ros.free_free", "make_stepper", "parse_settings"),
}
_REGISTERED: dict[str, tuple[Callable, Callable | None]] = {}


def register_stepper(name: str, factory: Callable, parse_settings: Callable | None = None) -> None:
    """Make ``factory(scene) -> Stepper`` available as ``solver.name: <name>`` (a later registration of the same
    name replaces the earlier one, built-ins included). ``parse_settings(name, mapping)`` validates the scene's
    ``solver:`` mapping and returns the settings the stepper finds as ``scene.solver`` (with ``.name``);
    without it the stepper gets a :class:`SolverOptions`."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"stepper name: must be an identifier (got {name!r})")
    _REGISTERED[name] = (factory, parse_settings)


def stepper_names() -> tuple[str, ...]:
    """Every solver name a scene may give."""
    return tuple(dict.fromkeys([*_BUILTIN, *_REGISTERED]))


def _lookup(name: str):
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _BUILTIN:
        module, cls, parser = _BUILTIN[name]
        mod = importlib.import_module(module)
        return getattr(mod, cls), getattr(mod, parser)
    raise ValueError(f"solver.name: must be one of {', '.join(stepper_names())} (got {name!r})")


def parse_solver_settings(raw: dict):
    """The settings of the solver a scene's ``solver:`` mapping names (default ``newton``), parsed by that
    solver's own module; ``ValueError`` names the key and the allowed values."""
    name = raw.get("name", "newton")
    if not isinstance(name, str):
        raise ValueError(f"solver.name: must be one of {', '.join(stepper_names())} (got {name!r})")
    _, parser = _lookup(name)
    if parser is None:
        return SolverOptions(name, dict(raw))
    return parser(name, raw)


def make_stepper(scene) -> Stepper:
    """The stepper for ``scene.solver.name``; ``ValueError`` names the allowed solvers."""
    factory, _ = _lookup(scene.solver.name)
    return factory(scene)
