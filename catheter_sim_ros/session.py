"""A run of the simulation driven by timed commands: the command logic the node and the log tools share.

``sim_node`` receives commands at arbitrary times and steps the solver on a fixed tick; ``catheter_log
verify`` re-plays the logged commands through the same logic to re-create the run exactly. Everything
that decides what the device does (speed limits, the command watchdog, position targets, what counts as
an invalid command) lives here, so the two cannot drift apart. ROS-free: plain numbers in, ``State`` out.

Time is the session's simulated clock: ``tick`` x ``1/rate`` seconds since the session started. It keeps
running forward through :meth:`reset` (which restores the rod), so stamps and logs stay monotonic.
"""
from __future__ import annotations

import dataclasses
import math

from .scene import load_scene, scene_from_dict
from .simulation import Simulation, State, _finite_number
from .steppers import parse_solver_settings, stepper_names

__all__ = ["CommandError", "Limits", "Session", "REJECT_FACTOR", "MAX_ROTATION_TARGET"]

#: A rate command beyond this multiple of its speed limit is rejected, not clamped: at that size it is
#: almost surely a unit error (mm/s sent as m/s) or a corrupted message, and clamping would turn it
#: into full speed.
REJECT_FACTOR = 10.0
#: Largest accepted |rotation| target (rad), 100 turns.
MAX_ROTATION_TARGET = 200.0 * math.pi


class CommandError(ValueError):
    """A command that was rejected; the message names the field and the allowed range."""


@dataclasses.dataclass(frozen=True)
class Limits:
    """Device limits of a session (validated at construction).

    max_insertion_speed: m/s, > 0.  max_rotation_speed: rad/s, > 0.
    cmd_timeout: s of simulated time without a rate command after which the rates are zeroed, > 0.
    """

    max_insertion_speed: float = 0.02
    max_rotation_speed: float = math.pi
    cmd_timeout: float = 0.5

    def __post_init__(self):
        for name in ("max_insertion_speed", "max_rotation_speed", "cmd_timeout"):
            v = getattr(self, name)
            if not _finite_number(v) or v <= 0:
                raise ValueError(f"{name}: must be a finite number > 0 (got {v!r})")


def build_simulation(scene, solver: str = "", base_dir=None) -> Simulation:
    """A :class:`Simulation` for ``scene`` (built-in name, path, or a scene dict) with the solver
    optionally overridden by name (``''`` keeps the scene's)."""
    if isinstance(scene, dict):
        sc = scene_from_dict(scene, name=str(scene.get("name", "scene")), base_dir=base_dir)
    else:
        sc = load_scene(str(scene))
    if solver:
        if solver not in stepper_names():
            raise ValueError(f"solver: must be one of {', '.join(stepper_names())} or '' for the scene's "
                             f"(got {solver!r})")
        # the scene's solver settings, parsed again by the other solver's own module
        raw = dict(sc.source.get("solver") or {}) if isinstance(sc.source, dict) else {}
        sc = dataclasses.replace(sc, solver=parse_solver_settings({**raw, "name": solver}))
    return Simulation(sc)


class Session:
    """Fixed-tick stepping of a :class:`Simulation` under rate and position commands.

    Args:
        sim: the simulation (its scene's speed limits are replaced by ``limits``).
        rate: ticks per second of simulated time (Hz), > 0.
        limits: speed limits and watchdog timeout.
    """

    def __init__(self, sim: Simulation, rate: float, limits: Limits = Limits()):
        if not _finite_number(rate) or rate <= 0:
            raise ValueError(f"rate: must be a finite number > 0 Hz (got {rate!r})")
        self.sim = sim
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self.tick = 0
        self.limits = limits
        self._apply_limits()
        self._last_rate_command = 0.0
        self._watchdog_armed = False

    @property
    def time(self) -> float:
        """Simulated time since the session started (s)."""
        return self.tick * self.dt

    @property
    def state(self) -> State:
        return self.sim.state

    def set_limits(self, **changes) -> None:
        """Change ``max_insertion_speed``, ``max_rotation_speed`` and/or ``cmd_timeout``; invalid values
        raise ``ValueError`` and change nothing."""
        self.limits = dataclasses.replace(self.limits, **changes)
        self._apply_limits()

    def _apply_limits(self) -> None:
        sc = self.sim.scene
        ins = dataclasses.replace(sc.insertion, max_speed=self.limits.max_insertion_speed,
                                  max_rotation_speed=self.limits.max_rotation_speed)
        self.sim.scene = dataclasses.replace(sc, insertion=ins)

    # -- commands ---------------------------------------------------------------------------------
    def rate_command(self, insertion_rate: float, rotation_rate: float,
                     instrument: str | None = None) -> tuple[float, float]:
        """Velocity mode (m/s, rad/s). Values within ``REJECT_FACTOR`` x the limit are clamped to the
        limit; non-finite or larger ones raise :class:`CommandError` and change nothing. Returns the
        rates in force. Re-arms the watchdog. ``instrument``: which one of a coaxial scene (default: the
        outermost; an unknown name raises :class:`CommandError`)."""
        self._check_instrument(instrument)
        lim = self.limits
        checks = (("insertion speed (linear.x)", insertion_rate, lim.max_insertion_speed, "m/s"),
                  ("rotation speed (angular.x)", rotation_rate, lim.max_rotation_speed, "rad/s"))
        for what, v, limit, unit in checks:
            if not _finite_number(v):
                raise CommandError(f"{what}: must be a finite number (got {v!r})")
            if abs(v) > REJECT_FACTOR * limit:
                raise CommandError(f"{what}: {v:g} {unit} is more than {REJECT_FACTOR:g} x the limit "
                                   f"{limit:g} {unit}; allowed |value| <= {REJECT_FACTOR * limit:g} "
                                   f"(values up to that are clamped to the limit)")
        vL = max(-lim.max_insertion_speed, min(lim.max_insertion_speed, float(insertion_rate)))
        vth = max(-lim.max_rotation_speed, min(lim.max_rotation_speed, float(rotation_rate)))
        self.sim.command(insertion_rate=vL, rotation_rate=vth, instrument=instrument)
        self._last_rate_command = self.time
        self._watchdog_armed = True
        return vL, vth

    def _check_instrument(self, instrument) -> None:
        try:
            self.sim.device_pose(instrument)
        except ValueError as exc:
            raise CommandError(str(exc)) from None

    def position_command(self, insertion: float | None = None, rotation: float | None = None,
                         instrument: str | None = None) -> None:
        """Position mode: absolute targets, reached at the speed limits. ``insertion`` (m) is clamped to
        [minimum inserted length, catheter length]; ``rotation`` (rad) must satisfy |rotation| <=
        ``MAX_ROTATION_TARGET``. Invalid values raise :class:`CommandError` and change nothing."""
        self.position_commands({instrument: {"insertion": insertion, "rotation": rotation}})

    def position_commands(self, targets: dict) -> None:
        """Targets of several instruments at once, ``{instrument (None: the outermost): {'insertion': m,
        'rotation': rad}}`` (either joint may be absent or None), as :meth:`position_command`: every one is
        checked before any applies, so a message with one bad joint moves nothing."""
        checked = []
        for instrument, joints in targets.items():
            insertion, rotation = joints.get("insertion"), joints.get("rotation")
            if insertion is None and rotation is None:
                raise CommandError("position command: give at least one of insertion, rotation")
            if insertion is not None and not _finite_number(insertion):
                raise CommandError(f"insertion: must be a finite number of metres (got {insertion!r})")
            if rotation is not None and (not _finite_number(rotation) or abs(rotation) > MAX_ROTATION_TARGET):
                raise CommandError(f"rotation: must be a finite number of radians with |rotation| <= "
                                   f"{MAX_ROTATION_TARGET:.1f} (got {rotation!r})")
            self._check_instrument(instrument)
            checked.append((instrument, insertion, rotation))
        for instrument, insertion, rotation in checked:
            # a target for one joint only keeps the other where the device is now
            dev = self.sim.device_pose(instrument)
            self.sim.command(insertion=dev[0] if insertion is None else float(insertion),
                             rotation=dev[1] if rotation is None else float(rotation), instrument=instrument)
        if not self.sim.instrument_names:
            # one device: it has left velocity mode, nothing for the watchdog to stop (with coaxial instruments
            # others may still run on rates)
            self._watchdog_armed = False

    def reset(self) -> State:
        """Restore the scene's initial rod and device state and zero the commands; time goes on."""
        self._watchdog_armed = False
        return self.sim.reset()

    # -- stepping ---------------------------------------------------------------------------------
    def watchdog_expired(self) -> bool:
        return self._watchdog_armed and self.time - self._last_rate_command >= self.limits.cmd_timeout - 1e-12

    def step(self) -> State:
        """One tick: apply the watchdog, advance ``1/rate`` s, return the new state."""
        if self.watchdog_expired():
            self.sim.zero_rates()       # every instrument's: the console that went silent may have driven any
            self._watchdog_armed = False
        state = self.sim.step(self.dt)
        self.tick += 1
        return state
