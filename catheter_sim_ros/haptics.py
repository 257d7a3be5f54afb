"""Force feedback for haptic consoles: the ROS-free core of ``haptic_bridge``.

The solver ticks at ~100 Hz; a haptic device needs a force every millisecond. Holding the last force between
ticks renders steps, so the bridge renders the *local model* of each tick k,

    F(u) = F_k + K_k (u - u_k),

with the base wrench F_k, its tangent stiffness K_k = dF/du (:meth:`Simulation.base_stiffness`) and the device
pose u_k = (inserted length, base rotation) the state belongs to. u is where the catheter's device will be at the
render time: it follows the commanded target at its speed limits, so u moves from u_k toward the target by at
most one tick's travel.

Pieces, each usable on its own (the node wires them to topics):

* :class:`BridgeSettings`: mapping, scales, limits, validated at construction (errors name the parameter);
* :func:`pose_reading` / :func:`joint_reading`: a device's pose or joint state -> raw device coordinates
  (displacement along the insertion axis, twist angle about the rotation axis, unwrapped);
* :class:`DeviceMap`: raw coordinates -> catheter targets, with scale, clutch and dead band; rejects
  non-finite or out-of-workspace readings without moving the catheter;
* :class:`LocalModel` and :class:`ForceRenderer`: the local model, its projection onto the device's axes,
  the force limits, the ramp when the model jumps (reset, contact change), zero when the simulation is stale;
* :class:`SimulatedHand` and :func:`profile_trajectory`: a mass-spring hand replaying a command profile, the
  device of a loop without hardware (``haptic_sim_device``).

Times are seconds of a monotonic clock; forces in N and torques in N m (catheter side before the scales,
device side after them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BridgeSettings", "pose_reading", "joint_reading", "DeviceMap", "LocalModel", "ForceRenderer",
           "twist_angle", "DEVICE_SOURCES", "SimulatedHand", "profile_trajectory"]

#: ``source`` values: a Cartesian pose (CRTK ``measured_cp``, PoseStamped) or joint positions (``measured_js``).
DEVICE_SOURCES = ("pose", "joint")


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
        raise ValueError(f"{name}: must be 3 finite numbers, not all zero (got {v!r})")
    return a / np.linalg.norm(a)


@dataclass(frozen=True)
class BridgeSettings:
    """How the bridge maps a device to the catheter and the catheter's wrench back to the device.

    source: ``pose`` or ``joint`` (``DEVICE_SOURCES``).
    insertion_axis / rotation_axis: device-frame unit axes (pose source): the displacement along the first is
        insertion, the twist about the second is rotation.
    insertion_joint / rotation_joint: joint names (joint source).
    insertion_scale: catheter m per device m (or joint unit), > 0. rotation_scale: catheter rad per device rad.
    dead_band_insertion (device m) / dead_band_rotation (device rad), >= 0: device motion smaller than this
        moves nothing (backlash, so tremor and sensor noise do not move the catheter, with no drift).
    workspace_insertion (device m) / workspace_rotation (device rad), > 0: a reading further than this from
        where the device was when the bridge engaged is rejected (a glitch, a wrong unit).
    insertion_direction: the scene's insertion direction (world), onto which the base wrench is projected.
    force_scale / torque_scale: device N per catheter N, device N m per catheter N m, > 0.
    max_force (N) / max_torque (N m), > 0: the device output is clamped to these.
    ramp_time (s), >= 0: a jump of the model larger than ``jump_force`` / ``jump_torque`` (device units) is
        blended in linearly over this time; so is the first model and the return from a stale simulation.
    stale_after (s), > 0: no new state for this long -> zero output (two 100 Hz ticks and a margin).
    tick_period (s), > 0: the simulation's tick; the catheter's device moves at most one tick's travel ahead
        of the last state. max_insertion_speed (m/s) / max_rotation_speed (rad/s), > 0: the sim's limits.
    """

    source: str = "pose"
    insertion_axis: tuple = (1.0, 0.0, 0.0)
    rotation_axis: tuple = (1.0, 0.0, 0.0)
    insertion_joint: str = "insertion"
    rotation_joint: str = "rotation"
    insertion_scale: float = 1.0
    rotation_scale: float = 1.0
    dead_band_insertion: float = 0.0
    dead_band_rotation: float = 0.0
    workspace_insertion: float = 0.5
    workspace_rotation: float = 100.0 * math.pi
    insertion_direction: tuple = (1.0, 0.0, 0.0)
    force_scale: float = 1.0
    torque_scale: float = 1.0
    max_force: float = 3.0
    max_torque: float = 0.05
    ramp_time: float = 0.02
    jump_force: float = 0.05
    jump_torque: float = 0.002
    stale_after: float = 0.025
    tick_period: float = 0.01
    max_insertion_speed: float = 0.02
    max_rotation_speed: float = math.pi

    def __post_init__(self):
        if self.source not in DEVICE_SOURCES:
            raise ValueError(f"source: must be one of {', '.join(DEVICE_SOURCES)} (got {self.source!r})")
        for name in ("insertion_axis", "rotation_axis", "insertion_direction"):
            object.__setattr__(self, name, tuple(_unit(getattr(self, name), name)))
        for name in ("insertion_joint", "rotation_joint"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"{name}: must be a non-empty joint name (got {getattr(self, name)!r})")
        if self.insertion_joint == self.rotation_joint:
            raise ValueError(f"rotation_joint: must differ from insertion_joint (both {self.rotation_joint!r})")
        positive = ("insertion_scale", "rotation_scale", "workspace_insertion", "workspace_rotation", "force_scale",
                    "torque_scale", "max_force", "max_torque", "stale_after", "tick_period", "max_insertion_speed",
                    "max_rotation_speed")
        for name in positive + ("dead_band_insertion", "dead_band_rotation", "ramp_time", "jump_force",
                                "jump_torque"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name}: must be a finite number (got {v!r})")
            if v < 0 or (v == 0 and name in positive):
                raise ValueError(f"{name}: must be {'> 0' if name in positive else '>= 0'} (got {v!r})")


def twist_angle(quaternion, axis, previous: float | None = None) -> float:
    """Angle (rad) of the twist of a unit ``quaternion`` (x, y, z, w) about the unit ``axis`` (swing-twist
    decomposition), unwrapped to within pi of ``previous`` so that a device turned on and on keeps counting."""
    x, y, z, w = quaternion
    angle = 2.0 * math.atan2(float(np.dot((x, y, z), axis)), w)
    if previous is not None:
        angle += 2.0 * math.pi * round((previous - angle) / (2.0 * math.pi))
    return angle


def pose_reading(position, quaternion, settings: BridgeSettings, previous_angle: float | None = None):
    """Raw device coordinates (displacement along ``insertion_axis`` m, twist about ``rotation_axis`` rad) of a
    pose; ``ValueError`` for non-finite values or a quaternion whose norm is not 1 (within 1e-3)."""
    p, q = np.asarray(position, dtype=float), np.asarray(quaternion, dtype=float)
    if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise ValueError("device pose: position and orientation must be finite")
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ValueError(f"device pose: the orientation quaternion must have norm 1 (got {np.linalg.norm(q):.6g})")
    return (float(p @ np.asarray(settings.insertion_axis)),
            twist_angle(q / np.linalg.norm(q), np.asarray(settings.rotation_axis), previous_angle))


def joint_reading(names, positions, settings: BridgeSettings):
    """Raw device coordinates from a joint state's ``names`` and ``positions``; ``ValueError`` names a missing
    joint or a non-finite position."""
    names, positions = list(names), list(positions)
    if len(names) != len(positions):
        raise ValueError(f"device joint state: {len(positions)} positions for {len(names)} names")
    out = []
    for joint in (settings.insertion_joint, settings.rotation_joint):
        if joint not in names:
            raise ValueError(f"device joint state: no joint {joint!r} (has {names}); set insertion_joint / "
                             f"rotation_joint")
        v = float(positions[names.index(joint)])
        if not math.isfinite(v):
            raise ValueError(f"device joint state: joint {joint!r} position is not finite ({v!r})")
        out.append(v)
    return out[0], out[1]


class DeviceMap:
    """Raw device coordinates -> catheter targets (inserted length m, rotation rad).

    The first reading after :meth:`engage` (and every reading while the clutch is held) only sets the
    reference: the device's pose there maps to the catheter's pose then, so nothing jumps. With the clutch
    released the target is ``reference target + scale * (dead-banded reading - reference reading)``.
    """

    def __init__(self, settings: BridgeSettings):
        self.settings = settings
        self.target: tuple[float, float] | None = None
        self.rejected = 0
        self.last_rejection = ""
        self._origin = None        # the first accepted reading (workspace centre)
        self._reference = None     # (raw reference, target reference)
        self._filtered = None      # dead-banded raw reading
        self._catheter = None      # the catheter's device pose, for (re)engaging
        self.clutch = False

    def engage(self, catheter_pose) -> None:
        """Couple the device to the catheter at its device pose (inserted length, rotation), e.g. the first
        state's, or after a reset."""
        self._catheter = (float(catheter_pose[0]), float(catheter_pose[1]))
        self._reference = None
        self.target = None

    def set_clutch(self, pressed: bool) -> None:
        """Clutch pressed: the device moves freely and the catheter holds; released: re-referenced there."""
        pressed = bool(pressed)
        if pressed != self.clutch:
            self.clutch = pressed
            self._reference = None

    def update(self, raw) -> tuple[float, float] | None:
        """Feed one raw reading; returns the new target, or None when nothing moves (clutched, not engaged,
        rejected: ``rejected`` / ``last_rejection`` count and say why)."""
        s = self.settings
        x, a = float(raw[0]), float(raw[1])
        if not (math.isfinite(x) and math.isfinite(a)):
            return self._reject(f"non-finite reading ({x!r}, {a!r})")
        if self._origin is None:
            self._origin = (x, a)
        if abs(x - self._origin[0]) > s.workspace_insertion:
            return self._reject(f"insertion reading {x:.6g} is {abs(x - self._origin[0]):.3g} from the start; "
                                f"allowed <= workspace_insertion = {s.workspace_insertion:g}")
        if abs(a - self._origin[1]) > s.workspace_rotation:
            return self._reject(f"rotation reading {a:.6g} rad is {abs(a - self._origin[1]):.3g} rad from the "
                                f"start; allowed <= workspace_rotation = {s.workspace_rotation:g}")
        if self._filtered is None:
            self._filtered = [x, a]
        for i, (v, band) in enumerate(((x, s.dead_band_insertion), (a, s.dead_band_rotation))):
            self._filtered[i] = min(max(self._filtered[i], v - band), v + band)     # backlash
        if self.clutch or self._catheter is None:
            return None
        if self._reference is None:
            start = self.target if self.target is not None else self._catheter
            self._reference = (tuple(self._filtered), start)
        (x0, a0), (L0, th0) = self._reference
        self.target = (L0 + s.insertion_scale * (self._filtered[0] - x0),
                       th0 + s.rotation_scale * (self._filtered[1] - a0))
        return self.target

    def _reject(self, why: str):
        self.rejected += 1
        self.last_rejection = why
        return None


@dataclass(frozen=True)
class LocalModel:
    """One tick's local model: device pose ``u`` (2,) (m, rad), base wrench (6,) (N, N m; world frame, of the
    catheter on the device), its stiffness (6, 2) (zero: a held force), and when it arrived (s)."""

    u: np.ndarray
    wrench: np.ndarray
    stiffness: np.ndarray
    received: float

    def wrench_at(self, u) -> np.ndarray:
        """F(u) = F_k + K_k (u - u_k) (6,)."""
        return self.wrench + self.stiffness @ (np.asarray(u, dtype=float) - self.u)


@dataclass
class ForceRenderer:
    """The device output of the latest :class:`LocalModel` at the device's target, clamped, ramped and zeroed
    when stale; :meth:`output` returns (axial force N, axial torque N m) on the device side."""

    settings: BridgeSettings
    model: LocalModel | None = None
    _ramp: tuple = field(default=None, repr=False)        # (offset (2,), start time)
    _last: np.ndarray = field(default_factory=lambda: np.zeros(2), repr=False)
    zeroed: bool = True        # the last output was the stale simulation's zero (or nothing came yet)

    def catheter_pose(self, target, now: float) -> np.ndarray:
        """Where the catheter's device is expected at ``now``: from the model's pose toward ``target`` at the
        speed limits, for at most one tick (the next state will be there)."""
        s, m = self.settings, self.model
        if target is None:
            return m.u.copy()
        reach = min(max(now - m.received, 0.0), s.tick_period) * np.array([s.max_insertion_speed,
                                                                           s.max_rotation_speed])
        return m.u + np.clip(np.asarray(target, dtype=float) - m.u, -reach, reach)

    def device_output(self, wrench) -> np.ndarray:
        """(axial force, axial torque) on the device for a base wrench (6,): projected onto the insertion
        direction, scaled, clamped."""
        s = self.settings
        a = np.asarray(s.insertion_direction)
        out = np.array([s.force_scale * float(np.dot(wrench[:3], a)), s.torque_scale * float(np.dot(wrench[3:], a))])
        return np.clip(out, [-s.max_force, -s.max_torque], [s.max_force, s.max_torque])

    def set_model(self, model: LocalModel, target, now: float) -> None:
        """Take a new tick's model; a jump in the output at the current target (or the first model, or one after
        a stale spell) starts a ramp from the last output."""
        s = self.settings
        previous = self._last.copy()
        stale = self.zeroed or self.model is None
        self.model = model
        new = self.device_output(model.wrench_at(self.catheter_pose(target, now)))
        jump = np.abs(new - previous)
        if s.ramp_time > 0 and (stale or jump[0] > s.jump_force or jump[1] > s.jump_torque):
            self._ramp = (previous - new, now)
        else:
            self._ramp = None

    def stale(self, now: float) -> bool:
        return self.model is None or now - self.model.received > self.settings.stale_after

    def output(self, target, now: float) -> np.ndarray:
        """(axial force N, axial torque N m) for the device at ``now``: zero while stale."""
        s = self.settings
        if self.stale(now):
            self.zeroed = True
            self._ramp = None
            self._last = np.zeros(2)
            return self._last.copy()
        self.zeroed = False
        out = self.device_output(self.model.wrench_at(self.catheter_pose(target, now)))
        if self._ramp is not None:
            offset, start = self._ramp
            left = 1.0 - (now - start) / s.ramp_time
            if left <= 0:
                self._ramp = None
            else:
                out = np.clip(out + left * offset, [-s.max_force, -s.max_torque], [s.max_force, s.max_torque])
        self._last = out
        return out.copy()

    def device_wrench(self, output) -> tuple[np.ndarray, np.ndarray]:
        """The (force, torque) 3-vectors in the device frame for an :meth:`output`: along the insertion and
        rotation axes."""
        s = self.settings
        return output[0] * np.asarray(s.insertion_axis), output[1] * np.asarray(s.rotation_axis)


def profile_trajectory(profile, insertion_scale: float = 1.0, rotation_scale: float = 1.0):
    """The device motion (m, rad) that makes a command :class:`~catheter_sim_ros.profile.Profile`'s catheter
    motion through a bridge with these scales: a function ``t -> (x, a)`` (rate segments integrated; position
    segments move to their target, divided by the scale, over their duration)."""
    knots = [(0.0, 0.0, 0.0)]
    for seg in profile.segments:
        t0, x0, a0 = knots[-1]
        if seg.is_rate:
            x1 = x0 + (seg.insertion_rate or 0.0) * seg.duration / insertion_scale
            a1 = a0 + (seg.rotation_rate or 0.0) * seg.duration / rotation_scale
        else:
            x1 = x0 if seg.insertion is None else seg.insertion / insertion_scale
            a1 = a0 if seg.rotation is None else seg.rotation / rotation_scale
        knots.append((t0 + seg.duration, x1, a1))
    t, x, a = (np.array(c) for c in zip(*knots))

    def trajectory(time_s: float) -> tuple[float, float]:
        return float(np.interp(time_s, t, x)), float(np.interp(time_s, t, a))
    return trajectory


@dataclass
class SimulatedHand:
    """A trainee's hand on a two-axis device, for a loop without hardware: a mass on the insertion axis and an
    inertia about the rotation axis, each pulled by a spring-damper toward a recorded trajectory (what the hand
    means to do) and pushed by the device's rendered force and torque.

    trajectory: ``t -> (x m, a rad)``. mass (kg), stiffness (N/m), inertia (kg m^2), torsional_stiffness
    (N m/rad) > 0; damping_ratio >= 0 (0.7: a firm, well-damped grip).
    """

    trajectory: object
    mass: float = 0.15
    stiffness: float = 150.0
    inertia: float = 2e-5
    torsional_stiffness: float = 0.02
    damping_ratio: float = 0.7
    x: float = 0.0
    v: float = 0.0
    a: float = 0.0
    w: float = 0.0

    def __post_init__(self):
        for name in ("mass", "stiffness", "inertia", "torsional_stiffness"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0 (got {v!r})")
        if not (isinstance(self.damping_ratio, (int, float)) and 0 <= self.damping_ratio < 10):
            raise ValueError(f"damping_ratio: must be in [0, 10) (got {self.damping_ratio!r})")
        self.x, self.a = self.trajectory(0.0)

    def step(self, t: float, dt: float, force: float, torque: float) -> tuple[float, float]:
        """Advance ``dt`` s to ``t + dt`` under the device's axial ``force`` (N) and ``torque`` (N m)
        (semi-implicit Euler, stable for dt well below the grip's period, 0.2 s by default); returns (x, a)."""
        x_ref, a_ref = self.trajectory(t + dt)
        c = 2.0 * self.damping_ratio * math.sqrt(self.stiffness * self.mass)
        ct = 2.0 * self.damping_ratio * math.sqrt(self.torsional_stiffness * self.inertia)
        self.v += dt * (self.stiffness * (x_ref - self.x) - c * self.v + force) / self.mass
        self.w += dt * (self.torsional_stiffness * (a_ref - self.a) - ct * self.w + torque) / self.inertia
        self.x += dt * self.v
        self.a += dt * self.w
        return self.x, self.a
