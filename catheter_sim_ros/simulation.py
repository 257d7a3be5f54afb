"""The ROS-free façade the node and the tools drive (DESIGN.md, "The Simulation façade").

    sim = Simulation.from_yaml("helix_tube")          # built-in name, path, or Simulation.from_dict
    sim.command(insertion_rate=0.01)                  # velocity mode (m/s, rad/s) ...
    sim.command(insertion=0.03, rotation=1.57)        # ... or position mode (rate-limited targets)
    state = sim.step(0.01)                            # advance 10 ms of simulated time

The façade keeps the device (insertion length ``L`` and base rotation ``theta``), the commands, the clock
and the state. The device follows the commands within the speed limits and within ``[min_length,
catheter length]``; each step then hands the move from the last reached device pose to the new one to the
scene's *stepper* (:mod:`catheter_sim_ros.steppers`, chosen by ``solver.name``): the real-time Newton path
(``newton``, default) or the thesis' damped flow (``bdf``, ``radau``, ``rk45``), see
:mod:`catheter_sim_ros.quasi_static_steppers`.

A step that fails (budget exhausted, integrator failure, non-finite values) never raises: the returned
state says ``converged=False`` with a message and shows the last good equilibrium, and the device holds
at the pose that equilibrium belongs to, so it never runs ahead of a frozen catheter; the next step
starts from there again, towards the commanded speed or target. A state with ``relaxing=True`` (also not
converged) is a point of the damped flow toward the equilibrium at its pose, which the stepper spreads over
several ticks of bounded cost (a fold); the device holds there too until the flow has settled.

A scene with ``insertion.max_force`` has a drive that slips: it does not push the catheter in harder than that
(the push is the catheter's force back on the device along the insertion axis, at the last equilibrium). A tick
whose advance would pass the limit advances only as far as the push, extrapolated by the secant of the last
advance, reaches it; a tick that still ends past it by more than DRIVE_FORCE_TOLERANCE (a contact begun within
the tick) is solved again, back to where this tick's secant puts the limit; a state left past it gives way the
next tick (``State.drive_slipping`` in all three); a withdrawal command and rotation are never limited. Without
it the device is position-driven, and a tip jammed head-on against a wall is pushed on whatever the penalty's
stiffness (the 5 Fr preset in the carotid scene: 0.16 N at 1,000 N/m per node, 0.86 N at 10,000, 8-9 % of the
radius deep either way).
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .coaxial import bundle_rod, coaxial_limits, instrument_wrenches
from .kinematics import base_pose
from .scene import Scene, load_scene, scene_from_dict
from .steppers import DevicePose, StepOutcome, make_stepper

__all__ = ["Simulation", "State", "InstrumentState"]


def _finite_number(v) -> bool:
    """A finite real scalar (Python or numpy), not a bool."""
    return (not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, float, np.integer, np.floating))
            and math.isfinite(v))


#: A stepper's pose further than this (m, rad) from the requested one is a tick that fell short (rounding of
#: the substeps' interpolation stays far below it).
_POSE_TOLERANCE = 1e-12
#: The slipping drive extrapolates its push by the secant of the last advance only over one longer than this (m):
#: a shorter one (a rounding-sized step, a rotation alone) gives no slope worth extrapolating.
DRIVE_SECANT_MIN_ADVANCE = 1e-9
#: A tick whose push passes ``insertion.max_force`` by more than this fraction is solved again, short of it: the 5 Fr
#: tip meeting the carotid's wall head-on took the push from 0 to 3.9 times a 0.1 N limit within one 0.1 mm advance
#: (3.2 % of the radius deep); a smaller excess is left to the next tick's give-way, saving the second solve.
DRIVE_FORCE_TOLERANCE = 0.02


@dataclass
class State:
    """Snapshot after a step (SI units, world frame; see DESIGN.md)."""

    time: float
    inserted_length: float
    base_rotation: float
    insertion_rate: float
    rotation_rate: float
    arc_length: np.ndarray          # (N,) distance from the insertion point along the rod
    positions: np.ndarray           # (N, 3)
    rotations: np.ndarray           # (N, 3, 3)
    contact_points: np.ndarray      # (M, 3) nodes that penetrate the wall (gap > 0)
    contact_forces: np.ndarray      # (M, 3) wall force on the catheter there
    contact_gaps: np.ndarray        # (M,) Taubin distance (m), > 0 is penetration
    base_wrench: np.ndarray         # (6,) force, torque the catheter applies on the device
    tip_wrench: np.ndarray          # (6,) wall force (and zero moment) on the tip node
    converged: bool
    iterations: int
    residual: float
    wall_time: float
    message: str = ""
    solver: str = "newton"
    q: np.ndarray = field(default=None, repr=False)
    relaxing: bool = False           # on the damped flow toward the equilibrium at this pose (not converged)
    #: (6, 2) d base_wrench / d (inserted_length, base_rotation): N/m, N m/m | N/rad, N m/rad (rows force then
    #: torque); None until asked for (``Simulation.base_stiffness`` or ``Simulation(stiffness=True)``) or where
    #: the state is no equilibrium (relaxing) or the solver gives none (the dynamic solvers)
    base_stiffness: np.ndarray | None = field(default=None, repr=False)
    #: coaxial scenes: name -> :class:`InstrumentState`, outermost first (the top-level device fields are the
    #: outermost instrument's, the arrays the bundle's); {} for one catheter
    instruments: dict = field(default_factory=dict, repr=False)
    #: the drive slipped this tick (``insertion.max_force``): it advanced less than commanded, or not at all
    drive_slipping: bool = False

    @property
    def tip_position(self) -> np.ndarray:
        return self.positions[-1]

    @property
    def max_penetration(self) -> float:
        return float(self.contact_gaps.max()) if self.contact_gaps.size else 0.0


@dataclass
class InstrumentState:
    """One coaxial instrument in a :class:`State` (SI units, world frame)."""

    name: str
    inserted_length: float          # m, its tip's distance from the insertion point (<= 0: parked behind it)
    base_rotation: float            # rad, at its hub
    insertion_rate: float
    rotation_rate: float
    base_wrench: np.ndarray         # (6,) its share of the bundle's base wrench (coaxial.instrument_wrenches)
    tip_position: np.ndarray        # (3,) its tip (on the insertion axis while parked behind the insertion point)
    clamped: str = ""               # why its command was limited this tick (coaxial constraints), or ""


def _command_kind(insertion_rate, rotation_rate, insertion, rotation) -> tuple[bool, bool]:
    """(velocity mode, position mode) of a command, checked: one mode only, every given value finite."""
    vel = insertion_rate is not None or rotation_rate is not None
    pos = insertion is not None or rotation is not None
    if vel and pos:
        raise ValueError("command: give either rates (insertion_rate, rotation_rate) or targets "
                         "(insertion, rotation), not both")
    for key, v in (("insertion_rate", insertion_rate), ("rotation_rate", rotation_rate),
                   ("insertion", insertion), ("rotation", rotation)):
        if v is not None and not _finite_number(v):
            raise ValueError(f"command.{key}: must be a finite number (got {v!r})")
    return vel, pos


def _device_rates(mode: str, rates, targets, pose, dt: float, max_speed: float,
                  max_rotation_speed: float) -> tuple[float, float]:
    """(insertion m/s, rotation rad/s) a device moves at over the next ``dt``: its rate command in velocity mode,
    else towards its position ``targets`` from ``pose`` at no more than its speed limits."""
    if mode == "velocity":
        return float(rates[0]), float(rates[1])
    return (float(np.clip((targets[0] - pose[0]) / dt, -max_speed, max_speed)),
            float(np.clip((targets[1] - pose[1]) / dt, -max_rotation_speed, max_rotation_speed)))


class Simulation:
    """Catheter simulation of one scene: the device, its commands and the state; the solver is
    ``self.stepper`` (:func:`~catheter_sim_ros.steppers.make_stepper`)."""

    def __init__(self, scene: Scene, stiffness: bool = False):
        self.scene = scene
        self.stepper = make_stepper(scene)
        #: fill every state's ``base_stiffness`` (costs about four Newton iterations per tick on the
        #: quasi-static solvers; :meth:`base_stiffness` gives it on demand instead)
        self.stiffness = bool(stiffness)
        self.reset()

    # -- construction ----------------------------------------------------------------------------
    @classmethod
    def from_yaml(cls, name_or_path: str, stiffness: bool = False) -> "Simulation":
        return cls(load_scene(name_or_path), stiffness=stiffness)

    @classmethod
    def from_dict(cls, data: dict, name: str = "scene", base_dir=None, stiffness: bool = False) -> "Simulation":
        """A simulation of a scene mapping; relative file paths in it (blob sets, meshes, centrelines) are
        resolved against ``base_dir`` (default: the working folder)."""
        return cls(scene_from_dict(copy.deepcopy(data), name, base_dir=None if base_dir is None else Path(base_dir)),
                   stiffness=stiffness)

    @property
    def length(self) -> float:
        return self.scene.rod.length

    # -- commands -----------------------------------------------------------------------------------
    @property
    def instrument_names(self) -> tuple[str, ...]:
        """The coaxial instruments' names, outermost first; () for one catheter."""
        return tuple(ins.name for ins in self.scene.instruments)

    def device_pose(self, instrument: str | None = None) -> tuple[float, float]:
        """Where the device (of a coaxial scene: ``instrument``, default the outermost) is commanded to be now:
        (inserted length m, rotation rad), the start of the next tick's motion."""
        index = self._instrument_index(instrument)
        if self.scene.instruments:
            return float(self._idevice[index, 0]), float(self._idevice[index, 1])
        return float(self._device[0]), float(self._device[1])

    def _instrument_index(self, instrument) -> int:
        if instrument is None:
            return 0
        names = self.instrument_names
        if instrument not in names:
            have = ", ".join(names) if names else "none: this scene has one catheter, command it without a name"
            raise ValueError(f"command.instrument: unknown instrument {instrument!r} (instruments: {have})")
        return names.index(instrument)

    def command(self, insertion_rate: float | None = None, rotation_rate: float | None = None,
                insertion: float | None = None, rotation: float | None = None, instrument: str | None = None) -> None:
        """Velocity mode (``insertion_rate`` m/s, ``rotation_rate`` rad/s, clamped to the limits) or
        position mode (absolute ``insertion`` m, clamped to ``[min_length, length]``, and
        ``rotation`` rad, reached at the speed limits). Non-finite values raise ``ValueError``
        and change nothing. ``instrument``: which one of a coaxial scene (default: the outermost; its limits and,
        each tick, the coaxial constraints of :func:`~catheter_sim_ros.coaxial.coaxial_limits` apply)."""
        index = self._instrument_index(instrument)
        if self.scene.instruments:
            self._command_instrument(index, insertion_rate, rotation_rate, insertion, rotation)
            return
        vel, pos = _command_kind(insertion_rate, rotation_rate, insertion, rotation)
        ins = self.scene.insertion
        if vel:
            self._mode = "velocity"
            if insertion_rate is not None:
                self._rates[0] = float(np.clip(insertion_rate, -ins.max_speed, ins.max_speed))
            if rotation_rate is not None:
                self._rates[1] = float(np.clip(rotation_rate, -ins.max_rotation_speed, ins.max_rotation_speed))
        elif pos:
            self._mode = "position"
            if insertion is not None:
                self._targets[0] = float(np.clip(insertion, ins.min_length, self.length))
            if rotation is not None:
                self._targets[1] = float(rotation)

    def zero_rates(self) -> None:
        """Zero the rate commands of every device in velocity mode (a command watchdog's stop); position targets
        stay."""
        if self.scene.instruments:
            for i, mode in enumerate(self._modes):
                if mode == "velocity":
                    self._irates[i] = 0.0
        elif self._mode == "velocity":
            self._rates = [0.0, 0.0]

    def _command_instrument(self, index, insertion_rate, rotation_rate, insertion, rotation) -> None:
        vel, pos = _command_kind(insertion_rate, rotation_rate, insertion, rotation)
        ins = self.scene.instruments[index]
        if vel:
            self._modes[index] = "velocity"
            if insertion_rate is not None:
                self._irates[index, 0] = float(np.clip(insertion_rate, -ins.max_speed, ins.max_speed))
            if rotation_rate is not None:
                self._irates[index, 1] = float(np.clip(rotation_rate, -ins.max_rotation_speed,
                                                       ins.max_rotation_speed))
        elif pos:
            self._modes[index] = "position"
            if insertion is not None:
                self._itargets[index, 0] = float(np.clip(insertion, -ins.rod.length, ins.rod.length))
            if rotation is not None:
                self._itargets[index, 1] = float(rotation)

    def move_to(self, insertion: float | None = None, rotation: float | None = None, dt: float = 0.05,
                max_time: float = 600.0, instrument: str | None = None) -> State:
        """Drive the device (of a coaxial scene: ``instrument``, default the outermost) to an absolute pose at the
        speed limits (position mode), stepping ``dt``, and return the state on arrival, once a relaxation there has
        settled (or after ``max_time`` s of simulated time; a coaxial constraint or a drive held at its
        ``insertion.max_force`` that keeps it from the target ends it too)."""
        self.command(insertion=insertion, rotation=rotation, instrument=instrument)
        index = self._instrument_index(instrument)
        state = self.state
        for _ in range(max(1, int(math.ceil(max_time / dt)))):
            before = list(self._device) if not self.scene.instruments else self._idevice[index].copy()
            state = self.step(dt)
            if self.scene.instruments:
                device, target = self._idevice[index], self._itargets[index]
                stuck = (np.array_equal(before, device) and bool(state.instruments[self.instrument_names[index]]
                                                                 .clamped) and state.converged)
            else:
                device, target = self._device, self._targets
                stuck = (state.drive_slipping and abs(device[0] - before[0]) < DRIVE_SECANT_MIN_ADVANCE
                         and abs(device[1] - target[1]) < 1e-12)
            if (abs(device[0] - target[0]) < 1e-12 and abs(device[1] - target[1]) < 1e-12 or stuck) \
                    and not state.relaxing:
                break
        return state

    def _advance_device(self, dt: float) -> tuple[float, float, float, float]:
        ins = self.scene.insertion
        L, th = self._device
        vL, vth = _device_rates(self._mode, self._rates, self._targets, self._device, dt, ins.max_speed,
                                ins.max_rotation_speed)
        L_new = float(np.clip(L + vL * dt, ins.min_length, self.length))
        vL = (L_new - L) / dt
        return L_new, th + vth * dt, vL, vth

    def base_stiffness(self) -> np.ndarray | None:
        """The current state's tangent stiffness of ``base_wrench`` with respect to (inserted_length,
        base_rotation), (6, 2) (also stored in ``state.base_stiffness``): what a haptic loop needs to render
        ``F(u) ~ F_k + K_k (u - u_k)`` between ticks. By the implicit function theorem on the equilibrium, with
        the friction anchors held (stick); None where the state is no equilibrium (``relaxing``) or the solver
        gives none. Never raises."""
        st = self.state
        if self.scene.instruments:
            return None                    # not derived for coaxial instruments yet (one column per instrument)
        if st.base_stiffness is None and not st.relaxing:
            compute = getattr(self.stepper, "base_stiffness", None)
            try:
                st.base_stiffness = None if compute is None else compute()
            except Exception:  # noqa: BLE001 - an unavailable stiffness is None, never a crash
                st.base_stiffness = None
        return st.base_stiffness

    # -- stepping -----------------------------------------------------------------------------------
    def reset(self) -> State:
        """Back to the initial state of the scene (straight or pre-shaped rod at rest)."""
        ins = self.scene.insertion
        self.time = 0.0
        self._mode = "velocity"
        self._rates = [0.0, 0.0]
        self._device = [ins.initial_length, ins.initial_rotation]
        self._targets = [ins.initial_length, ins.initial_rotation]
        self._drive_slope = 0.0                 # N/m: the push's secant slope over the last advance, >= 0
        if self.scene.instruments:
            return self._reset_instruments()
        outcome = self.stepper.reset(DevicePose(ins.initial_length, ins.initial_rotation))
        self.state = self._make_state(outcome, 0.0, 0.0, 0.0)
        if self.stiffness:
            self.base_stiffness()
        return self.state

    def pose(self, rotation: float) -> np.ndarray:
        """Pose (4, 4) of the rod at the insertion point for a base ``rotation`` (rad)."""
        ins = self.scene.insertion
        return base_pose(ins.point, ins.frame, rotation)

    def step(self, dt: float) -> State:
        """Advance ``dt`` seconds (> 0) of simulated time and return the new state."""
        if not _finite_number(dt) or dt <= 0:
            raise ValueError(f"step: dt must be a finite number > 0 s (got {dt!r})")
        if self.scene.instruments:
            return self._step_instruments(dt)
        start = time.perf_counter()
        reached = DevicePose(self.state.inserted_length, self.state.base_rotation)
        L, th, vL, vth = self._advance_device(dt)
        L, vL, slipping = self._drive_limit(L, vL, dt)
        self._device = [L, th]
        self.time += dt
        outcome = self._advance_stepper(reached, DevicePose(L, th), dt)
        if self.scene.insertion.max_force is not None:
            outcome, L, vL, slipping = self._drive_give_way(outcome, reached, L, th, vL, slipping, dt)
        behind = (abs(outcome.pose.inserted_length - L) > _POSE_TOLERANCE
                  or abs(outcome.pose.rotation - th) > _POSE_TOLERANCE)
        if not outcome.converged or behind:
            # hold the device where the catheter is: a device that kept moving would leave the frozen rod
            # ever further behind, and the solve would never catch up (a relaxation that converges at its own
            # pose also ends a tick short of the command)
            self._device = [outcome.pose.inserted_length, outcome.pose.rotation]
            vL = vth = 0.0
        previous = self.state
        self.state = self._make_state(outcome, vL, vth, time.perf_counter() - start)
        if self.scene.insertion.max_force is not None and previous.converged and self.state.converged:
            moved = self.state.inserted_length - previous.inserted_length
            if abs(moved) > DRIVE_SECANT_MIN_ADVANCE:      # else the last slope stands (a hold, a rotation)
                self._drive_slope = max((self.push_force() - self.push_force(previous)) / moved, 0.0)
        self.state.drive_slipping = slipping
        if self.stiffness:
            self.base_stiffness()
        return self.state

    def _advance_stepper(self, start: DevicePose, end: DevicePose, dt: float) -> StepOutcome:
        try:
            return self.stepper.advance(start, end, dt)
        except Exception as exc:  # noqa: BLE001 - steppers do not raise; this keeps a broken one from escaping
            return self._failed(exc)

    def _drive_give_way(self, outcome: StepOutcome, reached: DevicePose, L: float, th: float, vL: float,
                        slipping: bool, dt: float):
        """Within the tick: an advance whose equilibrium pushes back harder than ``insertion.max_force`` (by more
        than DRIVE_FORCE_TOLERANCE; a contact begun within the tick, which the last slope could not foresee) is
        taken back, from there, to where the secant of this tick's advance puts the push at the limit: one more
        solve in such a tick. Returns (outcome, inserted length, rate, slipping)."""
        limit = self.scene.insertion.max_force
        advance = L - reached.inserted_length
        if not (outcome.converged and self.state.converged and advance > DRIVE_SECANT_MIN_ADVANCE
                and abs(outcome.pose.inserted_length - L) <= _POSE_TOLERANCE):
            return outcome, L, vL, slipping
        push0, push1 = self.push_force(self.state), self._push(outcome.base_wrench)
        if push1 <= limit * (1.0 + DRIVE_FORCE_TOLERANCE) or push1 <= push0:
            return outcome, L, vL, slipping
        back = reached.inserted_length + max(limit - push0, 0.0) * advance / (push1 - push0)
        self._device = [back, th]
        outcome = self._advance_stepper(DevicePose(L, th), DevicePose(back, th), dt)
        return outcome, back, (back - reached.inserted_length) / dt, True

    def _push(self, base_wrench) -> float:
        return -float(np.asarray(base_wrench[:3]) @ self.scene.insertion.direction)

    def push_force(self, state: State | None = None) -> float:
        """The force (N) with which the catheter pushes back on the device along the insertion axis in
        ``state`` (default: the current one): positive when the device pushes it in against a resistance."""
        return self._push((self.state if state is None else state).base_wrench)

    def _drive_limit(self, L: float, vL: float, dt: float) -> tuple[float, float, bool]:
        """The advance to ``L`` (m) at ``vL`` (m/s) that ``insertion.max_force`` allows from the current state:
        (inserted length, rate, slipping). Only an equilibrium's push is trusted (a relaxing or failed state holds
        the device anyway)."""
        ins = self.scene.insertion
        st = self.state
        if ins.max_force is None or vL < 0.0 or not st.converged:
            return L, vL, False
        L0, push = st.inserted_length, self.push_force(st)
        k = self._drive_slope
        if push > ins.max_force:
            # left past the limit (within DRIVE_FORCE_TOLERANCE of the in-tick re-solve, or pushed there by a
            # rotation): the drive gives way as far as the slope says brings the push back, and holds without one
            back = L0 - (push - ins.max_force) / k if k > 0.0 else L0
            back = min(max(back, ins.min_length), L0)
            return back, (back - L0) / dt, True
        if k > 0.0 and push + k * (L - L0) > ins.max_force:
            reach = L0 + (ins.max_force - push) / k
            return reach, (reach - L0) / dt, True
        return L, vL, False

    def _failed(self, exc: Exception) -> StepOutcome:
        """The outcome of a stepper that raised: the previous state, not converged."""
        st = self.state
        return StepOutcome(False, DevicePose(st.inserted_length, st.base_rotation), 0, math.inf,
                           f"solver error: {type(exc).__name__}: {exc}", st.q, st.arc_length, st.positions,
                           st.rotations, st.contact_points, st.contact_forces, st.contact_gaps, st.base_wrench,
                           st.tip_wrench)

    def _make_state(self, outcome: StepOutcome, vL: float, vth: float, wall: float) -> State:
        return State(
            time=self.time, inserted_length=float(outcome.pose.inserted_length),
            base_rotation=float(outcome.pose.rotation), insertion_rate=vL, rotation_rate=vth,
            arc_length=outcome.arc_length, positions=outcome.positions, rotations=outcome.rotations,
            contact_points=outcome.contact_points, contact_forces=outcome.contact_forces,
            contact_gaps=outcome.contact_gaps, base_wrench=outcome.base_wrench, tip_wrench=outcome.tip_wrench,
            converged=bool(outcome.converged), iterations=int(outcome.iterations),
            residual=float(outcome.residual), wall_time=wall, message=outcome.message,
            solver=self.stepper.name, q=outcome.q, relaxing=bool(outcome.relaxing))

    # -- coaxial instruments ------------------------------------------------------------------------------------
    def _reset_instruments(self) -> State:
        insts = self.scene.instruments
        n = len(insts)
        self._modes = ["velocity"] * n
        self._irates = np.zeros((n, 2))
        self._idevice = np.array([[i.initial_length, i.initial_rotation] for i in insts], dtype=float)
        self._itargets = self._idevice.copy()
        self._bundle = bundle_rod(insts, self._idevice[:, 0], self._idevice[:, 1])
        self.stepper.set_rod(self._bundle)
        outcome = self.stepper.reset(DevicePose(float(self._idevice[:, 0].max()), float(self._idevice[0, 1])))
        self.state = self._instrument_state(outcome, self._idevice, np.zeros((n, 2)), [""] * n, self._bundle, 0.0)
        return self.state

    def _advance_instruments(self, dt: float):
        """The instruments' device poses after ``dt`` (outermost first, each within its limits and the coaxial
        constraints given the new pose of the one around it), their speeds, and what clamped each."""
        insts = self.scene.instruments
        old = self._idevice
        new = old.copy()
        speeds = np.zeros_like(old)
        why = [""] * len(insts)
        min_length = self.scene.insertion.min_length
        for i, ins in enumerate(insts):
            L, th = old[i]
            vL, vth = _device_rates(self._modes[i], self._irates[i], self._itargets[i], old[i], dt, ins.max_speed,
                                    ins.max_rotation_speed)
            lo, hi = coaxial_limits(insts, new[:, 0], i, min_length)
            wanted = L + vL * dt
            L_new = float(np.clip(wanted, lo, hi))
            if abs(L_new - wanted) > _POSE_TOLERANCE:
                if i == 0:
                    why[i] = f"insertion limited to [{lo:.6g}, {hi:.6g}] m"
                elif L_new > wanted:
                    why[i] = (f"carried forward by {insts[i - 1].name}, its tip at that hub (allow_removal: false)"
                              if L_new > L + _POSE_TOLERANCE
                              else f"tip held at the hub of {insts[i - 1].name} (allow_removal: false)")
                else:
                    why[i] = (f"carried back by {insts[i - 1].name}, hub against its hub"
                              if L_new < L - _POSE_TOLERANCE else f"hub against the hub of {insts[i - 1].name}")
            new[i] = (L_new, th + vth * dt)
            speeds[i] = ((L_new - L) / dt, vth)
        return new, speeds, why

    def _step_instruments(self, dt: float) -> State:
        start = time.perf_counter()
        old = self._idevice.copy()
        if self.state.relaxing:
            # a relaxation (or a carried solve) belongs to the bundle it started with: the instruments hold
            new, speeds, why = old.copy(), np.zeros_like(old), [""] * len(old)
        else:
            new, speeds, why = self._advance_instruments(dt)
        self.time += dt
        bundle = bundle_rod(self.scene.instruments, new[:, 0], new[:, 1])
        if bundle.key != self.stepper.rod.rod.key:
            self.stepper.set_rod(bundle)
        target = DevicePose(float(new[:, 0].max()), float(new[0, 1]))
        try:
            outcome = self.stepper.advance(DevicePose(float(old[:, 0].max()), float(old[0, 1])), target, dt)
        except Exception as exc:  # noqa: BLE001 - as in step
            outcome = self._failed(exc)
        behind = (abs(outcome.pose.inserted_length - target.inserted_length) > _POSE_TOLERANCE
                  or abs(outcome.pose.rotation - target.rotation) > _POSE_TOLERANCE)
        if outcome.converged and not behind:
            config = new
        elif outcome.relaxing or outcome.converged:
            # on the way to (or just at) the equilibrium short of the command: each instrument that moved this
            # tick stands at the fraction of its motion the solve reached (the reach's, else the outer rotation's);
            # the others keep their poses, so a held tick never moves an instrument nobody commanded. The solve
            # was of the commanded bundle; the next tick starts from it towards the bundle of these poses.
            start_reach, start_rotation = float(old[:, 0].max()), float(old[0, 1])
            if abs(target.inserted_length - start_reach) > _POSE_TOLERANCE:
                f = (outcome.pose.inserted_length - start_reach) / (target.inserted_length - start_reach)
            elif abs(target.rotation - start_rotation) > _POSE_TOLERANCE:
                f = (outcome.pose.rotation - start_rotation) / (target.rotation - start_rotation)
            else:
                f = 1.0
            config = old + min(max(f, 0.0), 1.0) * (new - old)
            speeds = np.zeros_like(speeds)
            bundle = bundle_rod(self.scene.instruments, config[:, 0], config[:, 1])
        else:
            config, bundle, speeds = old, self._bundle, np.zeros_like(speeds)    # the last good equilibrium's
        self._idevice = config
        self._bundle = bundle
        self.state = self._instrument_state(outcome, config, speeds, why, self._bundle,
                                            time.perf_counter() - start)
        return self.state

    def _instrument_state(self, outcome: StepOutcome, config, speeds, why, bundle, wall: float) -> State:
        st = self._make_state(outcome, float(speeds[0, 0]), float(speeds[0, 1]), wall)
        st.inserted_length, st.base_rotation = float(config[0, 0]), float(config[0, 1])
        R0 = self.pose(float(config[0, 1]))[:3, :3]
        shares = instrument_wrenches(bundle, st.base_wrench, R0)
        ins = self.scene.insertion
        out = {}
        for i, instrument in enumerate(self.scene.instruments):
            L = float(config[i, 0])
            if L <= 0.0:
                tip = ins.point + L * ins.direction
            else:
                tip = np.array([np.interp(min(L, st.arc_length[-1]), st.arc_length, st.positions[:, k])
                                for k in range(3)])
            out[instrument.name] = InstrumentState(instrument.name, L, float(config[i, 1]), float(speeds[i, 0]),
                                                   float(speeds[i, 1]), shares[i], tip, why[i])
        st.instruments = out
        return st
