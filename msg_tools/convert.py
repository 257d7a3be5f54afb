"""Simulation state -> ROS 2 messages (NumPy in, messages out), and back for logged messages.

Pure functions: no node, no rclpy. They need the ROS message packages (geometry_msgs, sensor_msgs,
visualization_msgs, diagnostic_msgs, rosgraph_msgs, builtin_interfaces), which come with a ROS 2
install or the ``standalone`` extra. The ``*_from_msg`` readers only use attribute access, so they
work on rclpy messages and on the dataclasses ``rosbags`` deserialises alike.

Stamps are integer nanoseconds of simulation time. All positions are metres in the world frame.
"""
from __future__ import annotations

import numpy as np

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion, Vector3, Wrench, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

__all__ = [
    "JOINT_NAMES", "instrument_joint_names", "instrument_targets_from_joint_state", "CONTACT_FIELDS", "stamp",
    "header", "quaternions_from_rotations", "resample",
    "pose_array", "tip_pose", "joint_state", "wrench_stamped", "contacts_cloud", "rod_markers",
    "vessel_markers", "INSTRUMENT_COLOURS", "diagnostic_status", "diagnostic_array", "clock",
    "positions_from_pose_array",
    "contacts_from_cloud", "stamp_ns", "targets_from_joint_state", "mono8_image", "image_from_msg",
    "camera_info", "pose_stamped",
]

#: The device "joints" of ``~/joint_states`` and ``~/cmd_position``: a prismatic one (m) and a revolute one (rad).
JOINT_NAMES = ("insertion", "rotation")
#: Fields of the ``~/contacts`` point cloud, all float32, in this order.
CONTACT_FIELDS = ("x", "y", "z", "fx", "fy", "fz", "gap")


# -- stamps -----------------------------------------------------------------------------------------
def stamp(ns: int) -> Time:
    """``builtin_interfaces/Time`` of ``ns`` nanoseconds (>= 0)."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(t) -> int:
    """Nanoseconds of a ``Time`` (or anything with ``sec`` and ``nanosec``)."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(frame_id: str, ns: int) -> Header:
    return Header(stamp=stamp(ns), frame_id=frame_id)


# -- geometry ---------------------------------------------------------------------------------------
def quaternions_from_rotations(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w >= 0, of rotation matrices ``R`` (..., 3, 3).

    Shepperd's method: for each matrix the largest of (trace, R00, R11, R22) picks the formula, so
    no branch divides by a small number."""
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = np.einsum("nii->n", R)
    diag = np.stack((tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]), axis=1)
    k = np.argmax(diag, axis=1)
    q = np.empty((R.shape[0], 4))
    # case trace
    m = k == 0
    s = np.sqrt(np.maximum(1.0 + tr[m], 0.0)) * 2.0
    q[m] = np.stack(((R[m, 2, 1] - R[m, 1, 2]) / s, (R[m, 0, 2] - R[m, 2, 0]) / s,
                     (R[m, 1, 0] - R[m, 0, 1]) / s, 0.25 * s), axis=1)
    for i in range(3):
        m = k == i + 1
        j, l = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(np.maximum(1.0 + 2.0 * R[m, i, i] - tr[m], 0.0)) * 2.0
        qi = np.empty((int(m.sum()), 4))
        qi[:, i] = 0.25 * s
        qi[:, j] = (R[m, j, i] + R[m, i, j]) / s
        qi[:, l] = (R[m, l, i] + R[m, i, l]) / s
        qi[:, 3] = (R[m, l, j] - R[m, j, l]) / s
        q[m] = qi
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(shape + (4,))


def resample(arc_length: np.ndarray, positions: np.ndarray, rotations: np.ndarray, count: int):
    """``count`` (>= 2) frames evenly spaced in arc length from base to tip.

    Positions are interpolated linearly between solver nodes; orientations by normalised linear
    interpolation of the nodes' quaternions (exact at the nodes; the angle between neighbours is a
    few degrees at most). Returns positions (count, 3) and quaternions (count, 4) xyzw."""
    if count < 2:
        raise ValueError(f"output_points: must be >= 2 (got {count})")
    s = np.asarray(arc_length, dtype=float)
    target = np.linspace(s[0], s[-1], count)
    idx = np.clip(np.searchsorted(s, target, side="right") - 1, 0, s.size - 2)
    span = s[idx + 1] - s[idx]
    a = np.where(span > 0, (target - s[idx]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
    pos = (1.0 - a) * positions[idx] + a * positions[idx + 1]
    q = quaternions_from_rotations(rotations)
    q0, q1 = q[idx], q[idx + 1]
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
    qi = (1.0 - a) * q0 + a * q1
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    return pos, qi


def _pose(p, q) -> Pose:
    return Pose(position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def pose_array(state, frame_id: str, ns: int, count: int) -> PoseArray:
    """Cross-section frames along the inserted part, base to tip, resampled to ``count`` frames."""
    pos, q = resample(state.arc_length, state.positions, state.rotations, count)
    return PoseArray(header=header(frame_id, ns), poses=[_pose(p, qq) for p, qq in zip(pos, q)])


def tip_pose(state, frame_id: str, ns: int) -> PoseStamped:
    q = quaternions_from_rotations(state.rotations[-1])
    return PoseStamped(header=header(frame_id, ns), pose=_pose(state.positions[-1], q))


def pose_stamped(pose: np.ndarray, frame_id: str, ns: int) -> PoseStamped:
    """A (4, 4) homogeneous pose as a PoseStamped in ``frame_id``."""
    g = np.asarray(pose, dtype=float)
    return PoseStamped(header=header(frame_id, ns), pose=_pose(g[:3, 3], quaternions_from_rotations(g[:3, :3])))


def instrument_joint_names(instruments) -> tuple[str, ...]:
    """The joints of a coaxial scene's ``instruments`` (names, outermost first): ``<name>_insertion``,
    ``<name>_rotation`` for each; :data:`JOINT_NAMES` for one catheter (``instruments`` empty)."""
    return tuple(f"{n}_{j}" for n in instruments for j in JOINT_NAMES) if instruments else JOINT_NAMES


def joint_state(state, ns: int, axis: np.ndarray) -> JointState:
    """``insertion`` (m) and ``rotation`` (rad): position, velocity and effort. The efforts are the
    axial force (N) and axial torque (N m) the catheter applies on the device at the insertion point,
    i.e. the components of the base wrench along the insertion ``axis`` (unit vector). A coaxial state
    (``state.instruments``) gives each instrument's two joints (:func:`instrument_joint_names`, outermost
    first), the efforts from its share of the base wrench."""
    axis = np.asarray(axis, dtype=float)
    devices = list(state.instruments.values()) if state.instruments else [state]
    position, velocity, effort = [], [], []
    for d in devices:
        w = np.asarray(d.base_wrench, dtype=float)
        position += [float(d.inserted_length), float(d.base_rotation)]
        velocity += [float(d.insertion_rate), float(d.rotation_rate)]
        effort += [float(w[:3] @ axis), float(w[3:] @ axis)]
    return JointState(header=header("", ns), name=list(instrument_joint_names(tuple(state.instruments))),
                      position=position, velocity=velocity, effort=effort)


def wrench_stamped(wrench6: np.ndarray, frame_id: str, ns: int) -> WrenchStamped:
    """Force then torque (N, N m) as a ``WrenchStamped`` expressed in ``frame_id``."""
    w = [float(v) for v in wrench6]
    return WrenchStamped(header=header(frame_id, ns),
                         wrench=Wrench(force=Vector3(x=w[0], y=w[1], z=w[2]),
                                       torque=Vector3(x=w[3], y=w[4], z=w[5])))


def mono8_image(pixels: np.ndarray, frame_id: str, ns: int) -> Image:
    """A (rows, cols) uint8 array as a ``mono8`` Image, rows top to bottom."""
    a = np.ascontiguousarray(pixels, dtype=np.uint8)
    return Image(header=header(frame_id, ns), height=int(a.shape[0]), width=int(a.shape[1]), encoding="mono8",
                 is_bigendian=0, step=int(a.shape[1]), data=a.tobytes())


def camera_info(c_arm, frame_id: str, ns: int) -> CameraInfo:
    """The cone beam of a :class:`~catheter_sim_ros.fluoroscopy.CArm` as a pinhole CameraInfo (no distortion,
    ``K`` = ``P[:, :3]``, ``R`` the identity) for the images stamped ``ns`` in ``frame_id``."""
    K = np.asarray(c_arm.intrinsics, dtype=float)
    rows, cols = c_arm.image_size
    P = np.zeros((3, 4))
    P[:, :3] = K
    return CameraInfo(header=header(frame_id, ns), height=int(rows), width=int(cols), distortion_model="plumb_bob",
                      d=[0.0] * 5, k=K.ravel().tolist(), r=np.eye(3).ravel().tolist(), p=P.ravel().tolist())


def image_from_msg(msg) -> np.ndarray:
    """(rows, cols) uint8 from a ``mono8`` Image."""
    if msg.encoding != "mono8" or int(msg.step) != int(msg.width):
        raise ValueError(f"image: expected mono8 with step = width, got {msg.encoding!r}, step {msg.step}")
    return np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(int(msg.height), int(msg.width))


def contacts_cloud(state, frame_id: str, ns: int) -> PointCloud2:
    """One point per penetrating contact node: x y z (m), fx fy fz (N, wall on catheter), gap (m, > 0
    is penetration), float32, little-endian, unorganised (height 1)."""
    data = np.concatenate((state.contact_points.reshape(-1, 3), state.contact_forces.reshape(-1, 3),
                           state.contact_gaps.reshape(-1, 1)), axis=1).astype("<f4")
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate(CONTACT_FIELDS)]
    n = data.shape[0]
    return PointCloud2(header=header(frame_id, ns), height=1, width=n, fields=fields, is_bigendian=False,
                       point_step=4 * len(CONTACT_FIELDS), row_step=4 * len(CONTACT_FIELDS) * n,
                       data=data.tobytes(), is_dense=True)


def _color(r, g, b, a) -> ColorRGBA:
    return ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))


def _point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


#: Colours of the coaxial instruments' markers, outermost first (then repeating).
INSTRUMENT_COLOURS = ((0.1, 0.4, 0.9), (0.2, 0.8, 0.3), (0.9, 0.5, 0.1), (0.7, 0.3, 0.8))


def _instrument_markers(state, h, instrument_diameters: dict) -> list:
    """Per coaxial instrument: its inserted stretch as a LINE_STRIP (namespace ``instrument/<name>``, its
    diameter) and its tip as a SPHERE (``instrument_tip/<name>``); DELETE for one behind the insertion point."""
    out = []
    s = np.asarray(state.arc_length, dtype=float)
    for k, (name, ins) in enumerate(state.instruments.items()):
        colour = INSTRUMENT_COLOURS[k % len(INSTRUMENT_COLOURS)]
        d = float(instrument_diameters.get(name, 0.0))
        if ins.inserted_length <= 0.0 or s.size < 2:
            out += [Marker(header=h, ns=f"instrument/{name}", id=0, action=Marker.DELETE),
                    Marker(header=h, ns=f"instrument_tip/{name}", id=0, action=Marker.DELETE)]
            continue
        L = min(float(ins.inserted_length), float(s[-1]))
        inside = state.positions[s < L]
        pts = np.vstack((inside, np.asarray(ins.tip_position, dtype=float)[None, :]))
        line = Marker(header=h, ns=f"instrument/{name}", id=0, type=Marker.LINE_STRIP, action=Marker.ADD,
                      color=_color(*colour, 1.0), points=[_point(p) for p in pts])
        line.pose.orientation.w = 1.0
        line.scale.x = d
        tip = Marker(header=h, ns=f"instrument_tip/{name}", id=0, type=Marker.SPHERE, action=Marker.ADD,
                     color=_color(*colour, 1.0))
        tip.pose.position = _point(ins.tip_position)
        tip.pose.orientation.w = 1.0
        tip.scale.x = tip.scale.y = tip.scale.z = 1.5 * d
        out += [line, tip]
    return out


def rod_markers(state, frame_id: str, ns: int, diameter: float, force_scale: float,
                instrument_diameters: dict | None = None) -> MarkerArray:
    """Catheter LINE_STRIP (``scale.x`` = catheter ``diameter``, m), a tip SPHERE, and one ARROW per
    contact force (length ``force_scale`` m per N, from the contact point along the force). A
    DELETEALL of the ``contact_forces`` namespace comes first so arrows of released contacts vanish.
    A coaxial state adds each instrument's stretch and tip (``instrument_diameters``: name -> m)."""
    h = header(frame_id, ns)
    out = [Marker(header=h, ns="contact_forces", id=0, action=Marker.DELETEALL)]
    if state.instruments:
        out += _instrument_markers(state, h, instrument_diameters or {})
    line = Marker(header=h, ns="catheter", id=0, type=Marker.LINE_STRIP, action=Marker.ADD,
                  color=_color(0.1, 0.4, 0.9, 1.0), points=[_point(p) for p in state.positions])
    line.pose.orientation.w = 1.0
    line.scale.x = float(diameter)
    out.append(line)
    tip = Marker(header=h, ns="tip", id=0, type=Marker.SPHERE, action=Marker.ADD,
                 color=_color(1.0, 0.8, 0.0, 1.0))
    tip.pose.position = _point(state.positions[-1])
    tip.pose.orientation.w = 1.0
    tip.scale.x = tip.scale.y = tip.scale.z = 2.0 * float(diameter)
    out.append(tip)
    shaft = 0.5 * float(diameter)
    for i, (p, f) in enumerate(zip(state.contact_points, state.contact_forces), start=1):
        arrow = Marker(header=h, ns="contact_forces", id=i, type=Marker.ARROW, action=Marker.ADD,
                       color=_color(0.9, 0.1, 0.1, 1.0), points=[_point(p), _point(p + force_scale * f)])
        arrow.pose.orientation.w = 1.0
        arrow.scale.x, arrow.scale.y, arrow.scale.z = shaft, 2.0 * shaft, 0.0
        out.append(arrow)
    return MarkerArray(markers=out)


def vessel_markers(vertices: np.ndarray, triangles: np.ndarray, frame_id: str, ns: int) -> MarkerArray:
    """The vessel wall as one translucent TRIANGLE_LIST (vertices in m; triangles (T, 3) indices)."""
    m = Marker(header=header(frame_id, ns), ns="vessel", id=0, type=Marker.TRIANGLE_LIST,
               action=Marker.ADD, color=_color(0.85, 0.3, 0.3, 0.35))
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0          # TRIANGLE_LIST ignores scale but RViz warns on 0
    flat = np.asarray(vertices, dtype=float)[np.asarray(triangles).reshape(-1)]
    m.points = [Point(x=x, y=y, z=z) for x, y, z in flat.tolist()]
    return MarkerArray(markers=[m])


_LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR,
           "stale": DiagnosticStatus.STALE}


def diagnostic_status(name: str, level: str, message: str, values: dict, hardware_id: str = "") -> DiagnosticStatus:
    """One status; ``level`` is ``ok``, ``warn``, ``error`` or ``stale``; values are stringified."""
    return DiagnosticStatus(level=_LEVELS[level], name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])


def diagnostic_array(statuses, ns: int) -> DiagnosticArray:
    return DiagnosticArray(header=header("", ns), status=list(statuses))


def clock(ns: int) -> Clock:
    return Clock(clock=stamp(ns))


# -- messages -> numbers ---------------------------------------------------------------------------
def targets_from_joint_state(msg) -> dict:
    """``{'insertion': m, 'rotation': rad}`` (either may be absent) from a ``~/cmd_position`` JointState.

    Raises ``ValueError`` naming the problem for unknown or repeated joint names, an empty message, or
    a ``position`` array whose length differs from ``name`` (``velocity`` and ``effort`` must be empty
    or match too; their values are ignored: targets are reached at the speed limits)."""
    return instrument_targets_from_joint_state(msg, ())[None]


def instrument_targets_from_joint_state(msg, instruments) -> dict:
    """``{instrument: {'insertion': m, 'rotation': rad}}`` from a ``~/cmd_position`` JointState of a scene
    with coaxial ``instruments`` (names, outermost first; ``()`` for one catheter, whose key is None). Joint
    names: ``<instrument>_insertion`` / ``<instrument>_rotation``, or plain ``insertion`` / ``rotation`` for the
    outermost (the one-catheter names keep working). Errors as :func:`targets_from_joint_state`."""
    names = list(msg.name)
    pos = list(msg.position)
    allowed = JOINT_NAMES + (instrument_joint_names(tuple(instruments)) if instruments else ())
    if not names:
        raise ValueError(f"name is empty; allowed joints: {', '.join(allowed)}")
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise ValueError(f"unknown joint name(s) {unknown}; allowed: {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"repeated joint names {names}")
    if len(pos) != len(names):
        raise ValueError(f"position has {len(pos)} values for {len(names)} names; "
                         f"they must match")
    for field in ("velocity", "effort"):
        n = len(getattr(msg, field))
        if n not in (0, len(names)):
            raise ValueError(f"{field} has {n} values for {len(names)} names; "
                             f"it must be empty or match")
    out = {}
    for n, v in zip(names, pos):
        if n in JOINT_NAMES:
            instrument, joint = (instruments[0] if instruments else None), n
        else:
            instrument, joint = n.rsplit("_", 1)
        joints = out.setdefault(instrument, {})
        if joint in joints:
            raise ValueError(f"joint {joint!r} of {instrument} given twice (as '{joint}' and "
                             f"'{instrument}_{joint}'); give one")
        joints[joint] = float(v)
    return out


# -- logged messages -> arrays -------------------------------------------------------------------------
def positions_from_pose_array(msg) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) and quaternions (N, 4) xyzw of a PoseArray (rclpy or rosbags message)."""
    p = np.array([[q.position.x, q.position.y, q.position.z] for q in msg.poses], dtype=float).reshape(-1, 3)
    o = np.array([[q.orientation.x, q.orientation.y, q.orientation.z, q.orientation.w] for q in msg.poses],
                 dtype=float).reshape(-1, 4)
    return p, o


def contacts_from_cloud(msg) -> np.ndarray:
    """(M, 7) float array x y z fx fy fz gap from a ``~/contacts`` cloud."""
    names = [f.name for f in msg.fields]
    if names != list(CONTACT_FIELDS) or int(msg.point_step) != 4 * len(CONTACT_FIELDS):
        raise ValueError(f"contacts cloud: expected fields {CONTACT_FIELDS}, got {tuple(names)}")
    return np.frombuffer(bytes(msg.data), dtype="<f4").reshape(-1, len(CONTACT_FIELDS)).astype(float)
