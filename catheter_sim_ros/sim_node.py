"""``sim_node``: the catheter simulator as a ROS 2 node (node name ``catheter_sim``).

A thin rclpy adapter: commands go into a :class:`~catheter_sim_ros.session.Session` (the ROS-free command
logic and fixed-tick stepping), states come out through :mod:`msg_tools.convert`, and everything the
node publishes or receives goes into an MCAP run log (:class:`msg_tools.bag.BagWriter`) when
``log_path`` is set. Topics, services and parameters are in DESIGN.md and the README.

    ros2 run catheter_sim_ros sim_node --ros-args -p scene:=helix_tube -p log_path:=runs/first
"""
from __future__ import annotations

import collections
import functools
import json
import math
import re
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

from msg_tools import convert
from msg_tools.bag import LATCHED, RELIABLE, BagWriter

from . import __version__, _kernels
from .fluoroscopy import Fluoroscope, FluoroscopySettings
from .scene import DEFAULT_SCENE, find_scene
from .skill_metrics import SkillMeter
from .vessel_graph import scene_target
from .ros_parameters import coerce, declare, table_help
from .session import CommandError, Limits, Session, build_simulation
from .surfaces import isosurface

__all__ = ["CatheterSimNode", "PARAMETERS", "main"]

NODE_NAME = "catheter_sim"
#: Topic that only exists in run logs: resets, pauses and run-time parameter changes (JSON strings),
#: so that ``catheter_log verify`` can re-create the run.
EVENTS_TOPIC = "~/events"

#: The tangent stiffness of ~/base_wrench (publisher key: topic), one WrenchStamped per device coordinate:
#: d wrench / d inserted length (N/m, N m/m) and d wrench / d base rotation (N/rad, N m/rad), stamped as the state.
STIFFNESS_TOPICS = {"base_stiffness_insertion": "~/base_stiffness/insertion",
                    "base_stiffness_rotation": "~/base_stiffness/rotation"}

# name: (default, description, range (low, high) or None, read_only)
PARAMETERS = {
    "scene": (DEFAULT_SCENE, "Scene: built-in name (see config/scenes) or path to a scene YAML file.", None, True),
    "solver": ("", "Solver override by name (newton, bdf, radau, rk45; dynamic: the free-free rod of thesis ch. 4, "
               "on its own clock); empty keeps the scene's solver.", None, True),
    "rate": (100.0, "Simulation ticks and state messages per second (Hz).", (1.0, 1000.0), True),
    "world_frame": ("world", "frame_id of every published pose, wrench, cloud and marker.", None, True),
    "cmd_timeout": (0.5, "Seconds of simulated time without a cmd_vel message after which the speeds are "
                    "zeroed (watchdog).", (0.01, 60.0), False),
    "max_insertion_speed": (0.02, "Insertion speed limit (m/s); cmd_vel and cmd_position are clamped to it.",
                            (1e-4, 1.0), False),
    "max_rotation_speed": (math.pi, "Axial rotation speed limit (rad/s).", (1e-3, 50.0), False),
    "output_points": (50, "Number of frames in ~/poses, evenly spaced base to tip.", (2, 10000), False),
    "marker_decimation": (1, "Publish ~/markers every N-th tick.", (1, 1000), False),
    "marker_force_scale": (0.2, "Length of contact-force arrows per newton (m/N).", (0.0, 1000.0), False),
    "vessel_mesh_samples": (100000, "Grid samples for the vessel-wall mesh of ~/vessel_markers (more: finer).",
                            (1000, 20000000), True),
    "log_path": ("", "Run-log bag directory to create (must not exist); empty: no log.", None, True),
    "start_paused": (False, "Start paused (call ~/pause with false to run), e.g. to attach RViz first.", None,
                     True),
    "publish_stiffness": (True, "Publish ~/base_stiffness/insertion and ~/base_stiffness/rotation (the tangent "
                          "stiffness of ~/base_wrench, for haptic rendering) on ticks where someone subscribes to "
                          "them; it costs about four Newton iterations (2.6 ms on a 2-core VM) per tick.", None, False),
    "realtime": (True, "true: tick on the wall clock at `rate`; false: tick as fast as the solver goes and "
                 "publish /clock.", None, True),
    "fluoroscopy_rate": (0.0, "Frames per second of ~/fluoroscopy (sensor_msgs/Image mono8 from the virtual C-arm); "
                         "0: off. Like an X-ray pedal: the time it is on counts as fluoroscopy time in "
                         "~/skill_metrics. A 256 px frame costs about 5 ms.", (0.0, 60.0), False),
    "fluoroscopy_size": (256, "Rows and columns (px) of the ~/fluoroscopy image.", (32, 1024), True),
    "fluoroscopy_primary_angle": (0.0, "C-arm swing (rad) about the image's row axis, from the view that sees the "
                                  "vessel face on.", (-math.pi, math.pi), True),
    "fluoroscopy_secondary_angle": (0.0, "C-arm tilt (rad) about the image's column axis.", (-math.pi, math.pi),
                                    True),
    "target": ("", "Navigation target of ~/skill_metrics: a branch of the scene's vessel (ICA, ECA, LCCA, ...) or "
               "'x,y,z' in m; empty: none (no success or path ratio).", None, True),
}
#: ~/skill_metrics (std_msgs/String, JSON) is published with /diagnostics, once a second.
METRICS_TOPIC = "~/skill_metrics"
#: frame_id of ~/fluoroscopy and its camera_info: the C-arm's optical frame (origin at the X-ray source, z along
#: the beam, x along the columns, y down the rows); there is no tf2 here: its pose in the world frame travels with
#: every frame on ~/fluoroscopy/c_arm_pose.
FLUOROSCOPY_FRAME = "c_arm"
USAGE = """usage: sim_node [-h] [--ros-args -p NAME:=VALUE ... --params-file FILE]

The catheter simulator node (name catheter_sim): insertion/rotation commands in on ~/cmd_vel and
~/cmd_position; poses, wrenches, contacts, markers and /diagnostics out; a run log (MCAP) with
log_path. Topics, services and the log format: the README ("The node").

  sim_node --ros-args -p scene:=aortic_arch_II -p log_path:=runs/first
  ros2 run catheter_sim_ros sim_node --ros-args --params-file config/sim_node.yaml
  ros2 launch catheter_sim_ros sim.launch.py rviz:=true

Invalid values exit with status 2 and the reason; misspelt names are warned about."""
#: Real-time pacing: a lag behind the wall clock (s) beyond which the simulation stops chasing it.
MAX_LAG = 0.5
_RUNTIME_LIMITS = ("cmd_timeout", "max_insertion_speed", "max_rotation_speed")
_FRAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_/]*$")


def _serialised(method):
    """Run a callback under the node's lock. Ticks run in the simulation thread, callbacks in the
    executor's; the session and the run log must see one event at a time, in the order logged. A
    waiting callback makes the simulation thread hold back before its next tick (fairness)."""
    @functools.wraps(method)
    def wrapper(self, *args):
        with self._waiting_lock:
            self._waiting += 1
        try:
            with self._lock:
                return method(self, *args)
        finally:
            with self._waiting_lock:
                self._waiting -= 1
    return wrapper


def _coerce(name: str, value):
    """``value`` of sim_node's parameter ``name``, type- and range-checked (:func:`ros_parameters.coerce`)."""
    return coerce(PARAMETERS, name, value)


def parameters_help() -> str:
    """The parameter table ``sim_node --help`` prints."""
    return table_help(PARAMETERS, "sim_node")


class CatheterSimNode(Node):
    """The simulator node. Raises ``ValueError`` (or rclpy's ``ParameterException``) at construction
    when a parameter, the scene or the log directory is invalid; after that nothing a client sends
    stops it."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._lock = threading.RLock()
        self._waiting_lock = threading.Lock()
        self._waiting = 0
        self._running = False
        self._thread = None
        p = declare(self, PARAMETERS)
        self._params = p
        if not _FRAME_RE.match(p["world_frame"]):
            raise ValueError(f"world_frame: must be a tf2 frame name (letters, digits, '_' and '/', not "
                             f"starting with '/' or a digit; got {p['world_frame']!r})")
        self._frame = p["world_frame"]
        self._log = None
        if p["log_path"]:                            # fail before the slow scene set-up
            self._log = BagWriter(p["log_path"], library=f"catheter_sim_ros/{__version__}")
        try:
            self._setup(p)
        except BaseException:
            if self._log is not None:
                self._log.close()
            raise

    # -- set-up -------------------------------------------------------------------------------------
    def _setup(self, p: dict) -> None:
        scene_path = find_scene(str(p["scene"])).resolve()
        self.get_logger().info("loading the solver's compiled kernels (numba compiles them once after an install, "
                               "about 30 s; later starts load them from its cache in about a second)")
        self.get_logger().info(f"solver kernels ready in {_kernels.warm_up():.1f} s")
        sim = build_simulation(str(scene_path), p["solver"])
        self.session = Session(sim, p["rate"], Limits(p["max_insertion_speed"], p["max_rotation_speed"],
                                                      p["cmd_timeout"]))
        scene = sim.scene
        self._axis = scene.insertion.direction.copy()
        self._diameter = 2.0 * scene.rod.sections[-1].outer_radius
        self._instruments = sim.instrument_names          # () for one catheter
        self._instrument_diameters = {ins.name: 2.0 * float(ins.rod.contact_radius_at(np.array([ins.rod.length]))[0])
                                      for ins in scene.instruments}
        self._realtime = bool(p["realtime"])
        if scene.solver.name == "dynamic" and self._realtime:
            # the dynamic rod runs slower than real time on the scenes we ship (0.05-0.6 s per 10 ms tick on a
            # 2-core VM): paced on the wall clock it would drop lag every tick; its own clock keeps every step
            self.get_logger().info("solver dynamic: ticking on the node's own clock (/clock, use_sim_time), "
                                   "the real-time factor in /diagnostics")
            self._realtime = False
        # Stamps: simulation time. On the wall clock it starts at the wall time of start-up so that
        # tools without use_sim_time see current stamps; on its own clock it starts at 0 (/clock).
        self._origin_ns = time.time_ns() if self._realtime else 0
        self._paused = bool(p["start_paused"])
        self._overruns = 0
        target, path_length = scene_target(scene, p["target"])
        self._meter = SkillMeter(target, path_length=path_length)
        self._fluoroscope = None
        self._fluoroscope_ready = threading.Event()
        if p["fluoroscopy_rate"] > 0:
            self._prepare_fluoroscopy(scene, background=False)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
        self._pubs = {}
        for key, mtype, qos in (("poses", PoseArray, reliable), ("tip_pose", PoseStamped, reliable),
                                ("joint_states", JointState, reliable), ("base_wrench", WrenchStamped, reliable),
                                ("tip_wrench", WrenchStamped, reliable), ("contacts", PointCloud2, reliable),
                                ("markers", MarkerArray, reliable), ("vessel_markers", MarkerArray, latched)):
            self._pubs[key] = self.create_publisher(mtype, "~/" + key, qos)
        for key in STIFFNESS_TOPICS:
            self._pubs[key] = self.create_publisher(WrenchStamped, STIFFNESS_TOPICS[key], reliable)
        for name in self._instruments:                   # each coaxial instrument's share of ~/base_wrench
            self._pubs[f"{name}/base_wrench"] = self.create_publisher(WrenchStamped, f"~/{name}/base_wrench",
                                                                      reliable)
        self._pubs["fluoroscopy"] = self.create_publisher(Image, "~/fluoroscopy", reliable)
        self._pubs["fluoroscopy_info"] = self.create_publisher(CameraInfo, "~/fluoroscopy/camera_info", reliable)
        self._pubs["fluoroscopy_pose"] = self.create_publisher(PoseStamped, "~/fluoroscopy/c_arm_pose", reliable)
        self._pubs["skill_metrics"] = self.create_publisher(String, METRICS_TOPIC, reliable)
        self._pubs["diagnostics"] = self.create_publisher(DiagnosticArray, "/diagnostics", reliable)
        if not self._realtime:
            clock_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._pubs["clock"] = self.create_publisher(ClockMsg, "/clock", clock_qos)
        self._events_topic = self.resolve_topic_name(EVENTS_TOPIC)

        # diagnostics bookkeeping (last second)
        self._window = collections.deque()
        self._window_start = (time.monotonic(), self.session.time)
        self._rejected_total = 0
        self._rejected_window = 0
        self._last_rejection = ""
        self._failed_total = 0
        self._log_error = ""

        vessel = self._vessel_mesh(scene, int(p["vessel_mesh_samples"]))
        # Subscriptions and services last: a client that sees them can expect an answer now, not
        # after the vessel mesh (seconds) is built.
        self._cmd_vel = self.create_subscription(Twist, "~/cmd_vel", self._on_cmd_vel, reliable)
        self._cmd_position = self.create_subscription(JointState, "~/cmd_position", self._on_cmd_position,
                                                      reliable)
        # a coaxial scene's instruments each on their own ~/<name>/cmd_vel (~/cmd_vel drives the outermost)
        self._instrument_cmd_vel = {
            name: self.create_subscription(Twist, f"~/{name}/cmd_vel",
                                           functools.partial(self._on_instrument_cmd_vel, name), reliable)
            for name in self._instruments}
        if self._log is not None:
            self._start_log(scene_path, scene)
        self._publish("vessel_markers", vessel, self._stamp())
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        self._pause_srv = self.create_service(SetBool, "~/pause", self._on_pause)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(1.0, self._on_diagnostics, clock=steady)
        self.get_logger().info(
            f"scene {scene.name!r} ({scene_path}), solver {scene.solver.name}, {p['rate']:g} Hz, "
            f"{'wall clock' if self._realtime else 'own clock (/clock)'}, frame {self._frame!r}, "
            f"log {str(self._log.path) if self._log else 'off'}")

    def _start_log(self, scene_path: Path, scene) -> None:
        log = self._log
        for key, pub in self._pubs.items():
            log.add_topic(pub.topic_name, _type_name(pub.msg_type),
                          LATCHED if key in ("vessel_markers", "clock") else RELIABLE)
        for sub in (self._cmd_vel, self._cmd_position, *self._instrument_cmd_vel.values()):
            log.add_topic(sub.topic_name, _type_name(sub.msg_type), RELIABLE)
        log.add_topic(self._events_topic, "std_msgs/msg/String", RELIABLE)
        log.add_metadata("catheter_sim", {
            "version": __version__,
            "node": self.get_fully_qualified_name(),
            "scene_name": scene.name,
            "scene_path": str(scene_path),
            "scene_base_dir": str(scene_path.parent),
            "scene_yaml": yaml.safe_dump(scene.source, sort_keys=False),
            "parameters": yaml.safe_dump(self._params, sort_keys=False),
            "origin_ns": str(self._origin_ns),
            "topics": json.dumps({k: p.topic_name for k, p in self._pubs.items()}),
            "commands": json.dumps({"cmd_vel": self._cmd_vel.topic_name,
                                    "cmd_position": self._cmd_position.topic_name,
                                    "events": self._events_topic,
                                    "instrument_cmd_vel": {n: sub.topic_name
                                                           for n, sub in self._instrument_cmd_vel.items()}}),
        })
        log.flush()

    def _vessel_mesh(self, scene, samples: int) -> MarkerArray:
        if scene.wall is None:
            return MarkerArray()
        start = time.perf_counter()
        vertices, triangles = isosurface(scene.wall, max_points=samples)
        self.get_logger().info(f"vessel mesh: {triangles.shape[0]} triangles in "
                               f"{time.perf_counter() - start:.2f} s")
        return convert.vessel_markers(vertices, triangles, self._frame, self._stamp())

    def _prepare_fluoroscopy(self, scene, background: bool) -> None:
        """Set up the virtual C-arm and compute its (static) vessel image: about a second at 256 px, so in a
        thread of its own when switched on at run time (frames start once it is ready)."""
        if self._fluoroscope is not None:
            return
        p = self._params
        n = int(p["fluoroscopy_size"])
        settings = FluoroscopySettings(image_size=(n, n), primary_angle=float(p["fluoroscopy_primary_angle"]),
                                       secondary_angle=float(p["fluoroscopy_secondary_angle"]))
        self._fluoroscope = Fluoroscope.for_scene(scene, settings)

        def build():
            start = time.perf_counter()
            self._fluoroscope.vessel_path_length()
            self._fluoroscope_ready.set()
            self.get_logger().info(f"fluoroscopy: {n} px C-arm view ready in {time.perf_counter() - start:.2f} s")

        if background:
            threading.Thread(target=build, name="catheter_sim_fluoroscopy", daemon=True).start()
        else:
            build()

    # -- helpers ------------------------------------------------------------------------------------
    def _stamp(self) -> int:
        return self._origin_ns + int(round(self.session.time * 1e9))

    def _publish(self, key: str, msg, ns: int) -> None:
        pub = self._pubs[key]
        data = msg if self._log is None else serialize_message(msg)
        try:
            pub.publish(data)
        except Exception:  # noqa: BLE001 - rclpy's RCLError is private; anything else while the context is up
            if self.context.ok():
                raise
            # SIGTERM or Ctrl-C shut the context down while a timer callback or a tick was publishing: what
            # was not published is not logged either, and main() finishes the log
            return
        if self._log is not None:
            self._log_write(pub.topic_name, data, ns)

    def _log_write(self, topic: str, data: bytes, ns: int) -> None:
        if self._log is None:
            return
        try:
            self._log.write(topic, data, ns)
        except (OSError, ValueError) as exc:       # disk full, ...: keep simulating, stop logging
            self._log_error = f"run log stopped: {exc}"
            self.get_logger().error(self._log_error)
            try:
                self._log.close()
            except Exception:  # noqa: BLE001 - the file is already broken; the error above says so
                pass
            self._log = None

    def _log_event(self, **event) -> None:
        self._log_write(self._events_topic, serialize_message(String(data=json.dumps(event))), self._stamp())

    def _reject(self, what: str, reason: str) -> None:
        self._rejected_total += 1
        self._rejected_window += 1
        self._last_rejection = f"{what}: {reason}"
        self.get_logger().warning(f"rejected {what}: {reason}", throttle_duration_sec=1.0)

    # -- callbacks ----------------------------------------------------------------------------------
    @_serialised
    def _on_cmd_vel(self, msg: Twist) -> None:
        self._log_write(self._cmd_vel.topic_name, serialize_message(msg), self._stamp())
        try:
            self.session.rate_command(msg.linear.x, msg.angular.x)
        except CommandError as exc:
            self._reject("cmd_vel", str(exc))

    @_serialised
    def _on_instrument_cmd_vel(self, name: str, msg: Twist) -> None:
        self._log_write(self._instrument_cmd_vel[name].topic_name, serialize_message(msg), self._stamp())
        try:
            self.session.rate_command(msg.linear.x, msg.angular.x, instrument=name)
        except CommandError as exc:
            self._reject(f"{name}/cmd_vel", str(exc))

    @_serialised
    def _on_cmd_position(self, msg: JointState) -> None:
        self._log_write(self._cmd_position.topic_name, serialize_message(msg), self._stamp())
        try:
            self.session.position_commands(convert.instrument_targets_from_joint_state(msg, self._instruments))
        except (CommandError, ValueError) as exc:
            self._reject("cmd_position", str(exc))

    # -- the simulation thread ------------------------------------------------------------------------
    def start(self) -> None:
        """Start ticking in the simulation thread (the executor keeps serving callbacks)."""
        if self._thread is None:
            self._window_start = (time.monotonic(), self.session.time)     # start-up is not lag
            self._running = True
            self._thread = threading.Thread(target=self._run, name="catheter_sim_ticks", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop ticking; waits for a running tick to finish."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def _run(self) -> None:
        """Ticks at ``rate`` on the wall clock (``realtime``) or back to back. After a slow tick (a fold of
        the equilibrium path can take 0.2-0.4 s) the ticks that fell due are taken at once, so simulated
        time keeps up with the wall clock; a lag beyond MAX_LAG is dropped rather than chased. Ticks are
        in a thread of their own so that commands and services are answered while a tick runs."""
        period = self.session.dt
        next_due = None
        while self._running:
            if self._paused:
                next_due = None
                time.sleep(0.01)
                continue
            if self._realtime:
                now = time.monotonic()
                if next_due is None:
                    next_due = now
                if now < next_due:
                    time.sleep(min(next_due - now, 0.05))
                    continue
                if now - next_due > MAX_LAG:
                    self._overruns += 1
                    self.get_logger().warning(f"simulation {now - next_due:.2f} s behind the wall clock; "
                                              f"dropping the lag", throttle_duration_sec=5.0)
                    next_due = now
            while self._waiting and self._running:
                time.sleep(0.0002)            # a command or service is waiting for the lock: let it in
            with self._lock:
                if self._paused or not self._running:
                    continue
                try:
                    self._tick()
                except Exception as exc:  # noqa: BLE001 - the node must keep serving
                    if not self.context.ok():
                        return                # shut down while publishing
                    self._failed_total += 1
                    self.get_logger().error(f"tick at t={self.session.time:.3f} s failed: "
                                            f"{type(exc).__name__}: {exc}", throttle_duration_sec=1.0)
            if next_due is not None:
                next_due += period
            else:
                time.sleep(0)                 # as fast as possible, but let callbacks run

    def _tick(self) -> None:
        state = self.session.step()
        ns = self._stamp()
        if "clock" in self._pubs:
            self._publish("clock", convert.clock(ns), ns)
        frame = self._frame
        self._publish("poses", convert.pose_array(state, frame, ns, int(self._params["output_points"])), ns)
        self._publish("tip_pose", convert.tip_pose(state, frame, ns), ns)
        self._publish("joint_states", convert.joint_state(state, ns, self._axis), ns)
        self._publish("base_wrench", convert.wrench_stamped(state.base_wrench, frame, ns), ns)
        self._publish("tip_wrench", convert.wrench_stamped(state.tip_wrench, frame, ns), ns)
        for name, ins in state.instruments.items():
            self._publish(f"{name}/base_wrench", convert.wrench_stamped(ins.base_wrench, frame, ns), ns)
        if self._params["publish_stiffness"] and any(self._pubs[k].get_subscription_count()
                                                     for k in STIFFNESS_TOPICS):
            # zero where there is none (a relaxing state, a dynamic solver): the local model is then the held force
            K = self.session.sim.base_stiffness()
            K = np.zeros((6, 2)) if K is None else K
            for column, key in enumerate(STIFFNESS_TOPICS):
                self._publish(key, convert.wrench_stamped(K[:, column], frame, ns), ns)
        self._publish("contacts", convert.contacts_cloud(state, frame, ns), ns)
        fluoroscopy = self._params["fluoroscopy_rate"] > 0
        self._meter.update(self.session.time, state.tip_position, state.tip_wrench[:3], state.contact_forces,
                           fluoroscopy)
        if fluoroscopy and self._fluoroscope_ready.is_set():
            every = max(1, int(round(self._params["rate"] / self._params["fluoroscopy_rate"])))
            if self.session.tick % every == 0:
                image = self._fluoroscope.render_state(state, self.session.sim.scene.rod)
                c_arm = self._fluoroscope.camera
                # what image_transport / image_geometry expect beside an Image: the pinhole of the cone beam, and
                # (without tf2) where that optical frame stands
                self._publish("fluoroscopy_info", convert.camera_info(c_arm, FLUOROSCOPY_FRAME, ns), ns)
                self._publish("fluoroscopy_pose", convert.pose_stamped(c_arm.source_pose, frame, ns), ns)
                self._publish("fluoroscopy", convert.mono8_image(image, FLUOROSCOPY_FRAME, ns), ns)
        if self.session.tick % int(self._params["marker_decimation"]) == 0:
            self._publish("markers", convert.rod_markers(state, frame, ns, self._diameter,
                                                         float(self._params["marker_force_scale"]),
                                                         self._instrument_diameters), ns)
        if not state.converged and not state.relaxing:
            self._failed_total += 1
            self.get_logger().warning(f"step at t={self.session.time:.3f} s did not converge: {state.message}",
                                      throttle_duration_sec=1.0)
        self._window.append((state.wall_time, state.iterations, state.residual, state.converged or state.relaxing,
                             state.relaxing, state.drive_slipping))

    @_serialised
    def _on_reset(self, request, response):
        self.session.reset()
        self._meter.reset()                    # the skill metrics are those of the attempt since the last reset
        self._log_event(event="reset")
        response.success = True
        response.message = f"reset to the initial state of scene {self.session.sim.scene.name!r}"
        self.get_logger().info(response.message)
        return response

    @_serialised
    def _on_pause(self, request, response):
        self._paused = bool(request.data)
        self._log_event(event="pause", paused=self._paused)
        response.success = True
        response.message = "paused" if self._paused else "running"
        return response

    @_serialised
    def _on_set_parameters(self, params) -> SetParametersResult:
        limits = {}
        other = {}
        for prm in params:
            if prm.name not in PARAMETERS:
                continue
            try:
                value = _coerce(prm.name, prm.value)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            if prm.name in _RUNTIME_LIMITS:
                limits[prm.name] = value
            elif prm.name in ("output_points", "marker_decimation", "marker_force_scale", "publish_stiffness",
                              "fluoroscopy_rate"):
                other[prm.name] = value
        if limits:
            try:
                self.session.set_limits(**limits)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        self._params.update(limits)
        self._params.update(other)
        if other.get("fluoroscopy_rate", 0.0) > 0:
            self._prepare_fluoroscopy(self.session.sim.scene, background=True)
        if limits or other:
            self._log_event(event="parameters", values={**limits, **other})
        return SetParametersResult(successful=True)

    @_serialised
    def _on_diagnostics(self) -> None:
        now = time.monotonic()
        wall0, sim0 = self._window_start
        elapsed = max(now - wall0, 1e-9)
        rtf = (self.session.time - sim0) / elapsed
        self._window_start = (now, self.session.time)
        window = list(self._window)
        self._window.clear()
        state = self.session.state
        if window:
            step_ms = np.array([w[0] for w in window]) * 1e3
            failed = sum(not w[3] for w in window)
            relaxing = sum(w[4] for w in window)
            slipping = sum(w[5] for w in window)
            iters = float(np.mean([w[1] for w in window]))
            step_median, step_max = float(np.median(step_ms)), float(step_ms.max())
        else:
            failed, relaxing, slipping, iters, step_median, step_max = 0, 0, 0, 0.0, 0.0, 0.0
        if self._paused:
            level, message = "ok", "paused"
        elif failed:
            level, message = "warn", f"{failed} of {len(window)} steps did not converge: {state.message}"
        elif relaxing:
            # a fold spread over several ticks: the device waits for the rod, each tick keeps its cost
            level, message = "ok", f"running; {relaxing} of {len(window)} steps relaxing through a fold"
        elif slipping:
            # insertion.max_force: the drive does not push harder, as a hand would not; not a fault
            level, message = "ok", f"running; the drive slipped at its max_force in {slipping} of {len(window)} steps"
        else:
            level, message = "ok", "running"
        solver = convert.diagnostic_status(
            f"{NODE_NAME}: solver", level, message, {
                "solver": self.session.sim.scene.solver.name, "steps": len(window),
                "step_time_median_ms": f"{step_median:.3f}", "step_time_max_ms": f"{step_max:.3f}",
                "real_time_factor": f"{rtf:.3f}", "iterations": f"{iters:.2f}",
                "residual": f"{state.residual:.3e}", "converged": str(bool(state.converged)),
                "relaxing": str(bool(state.relaxing)), "relaxing_steps": relaxing, "drive_slipping_steps": slipping,
                "failed_steps_total": self._failed_total, "lag_drops_total": self._overruns,
                "sim_time": f"{self.session.time:.3f}",
                "inserted_length": f"{state.inserted_length:.6f}", "paused": str(self._paused)},
            hardware_id=NODE_NAME)
        commands = convert.diagnostic_status(
            f"{NODE_NAME}: commands", "warn" if self._rejected_window else "ok",
            f"{self._rejected_window} commands rejected in the last second: {self._last_rejection}"
            if self._rejected_window else "ok",
            {"rejected_total": self._rejected_total, "last_rejection": self._last_rejection},
            hardware_id=NODE_NAME)
        self._rejected_window = 0
        if self._log is not None:
            log_status = convert.diagnostic_status(
                f"{NODE_NAME}: run log", "ok", "recording",
                {"path": str(self._log.path), "messages": sum(self._log.message_counts.values())},
                hardware_id=NODE_NAME)
        else:
            log_status = convert.diagnostic_status(
                f"{NODE_NAME}: run log", "error" if self._log_error else "ok", self._log_error or "off", {},
                hardware_id=NODE_NAME)
        ns = self._stamp()
        self._publish("skill_metrics", String(data=self._meter.result().as_json(time=self.session.time)), ns)
        # logging this message also flushes the run log when a second has passed (BagWriter.write),
        # so a paused node still flushes once a second
        self._publish("diagnostics", convert.diagnostic_array([solver, commands, log_status], ns), ns)

    # -- shutdown -----------------------------------------------------------------------------------
    def close(self) -> Path | None:
        """Finish the run log (idempotent); returns its path if one was open."""
        with self._lock:
            log, self._log = self._log, None
        if log is None:
            return None
        log.close()
        return log.path


def _type_name(msg_type) -> str:
    """``geometry_msgs/msg/Twist`` from the rclpy message class."""
    module = msg_type.__module__.split(".")[0]
    return f"{module}/msg/{msg_type.__name__}"


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    if "-h" in own or "--help" in own:
        print(USAGE + "\n\n" + parameters_help())
        return 0
    rclpy.init(args=[sys.argv[0] if sys.argv else "sim_node"] + argv)
    try:
        node = CatheterSimNode()
    except (ValueError, ParameterException) as exc:
        print(f"sim_node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C while the scene is set up (seconds on a busy machine): the constructor has closed the run
        # log already; a stop the user asked for is not an error and deserves no traceback
        print("[catheter_sim] interrupted during start-up, before the first tick", file=sys.stderr)
        rclpy.try_shutdown()
        return 0
    node.start()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stop()                               # lets a running tick finish
        path = node.close()
        if path is not None:     # the context may be shut down already: no rosout logging here
            print(f"[catheter_sim] run log written: {path}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
