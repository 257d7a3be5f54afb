"""``haptic_bridge``: force feedback between a haptic device and ``sim_node`` (node name ``haptic_bridge``).

A thin rclpy adapter around :mod:`catheter_sim_ros.haptics`:

* reads the device as its ROS 2 driver publishes it: a CRTK-style ``measured_cp`` PoseStamped
  (``device_source:=pose``) or ``measured_js`` JointState (``joint``), topic ``device_topic``; a std_msgs/Bool on
  ``clutch_topic`` (true: pressed, the hand moves freely and the catheter holds);
* sends the mapped insertion and rotation targets to ``<sim_node>/cmd_position`` at ``command_rate``;
* renders the local model of each state (``<sim_node>/joint_states``, ``base_wrench`` and
  ``base_stiffness/{insertion,rotation}`` of one stamp) at ``rate`` Hz in a thread of its own, and publishes it
  as a ``servo_cf``-like WrenchStamped on ``force_topic`` (force along ``insertion_axis``, torque about
  ``rotation_axis``, device frame), clamped, ramped on jumps, zero when the simulation is stale and on shutdown;
* reports the loop's rate and jitter, staleness and rejected readings on ``/diagnostics`` once a second, and
  writes its loop statistics to ``stats_path`` (JSON) at shutdown when set.

    ros2 run catheter_sim_ros haptic_bridge --ros-args -p device_topic:=/arm/measured_cp -p force_scale:=200.0
"""
from __future__ import annotations

import collections
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from msg_tools import convert

from .haptics import BridgeSettings, DeviceMap, ForceRenderer, LocalModel, joint_reading, pose_reading
from .ros_loop import ignore, run_node, take
from .ros_parameters import declare, table_help

__all__ = ["HapticBridge", "PARAMETERS", "main", "loop_statistics"]

NODE_NAME = "haptic_bridge"
_SETTINGS = {f for f in BridgeSettings.__dataclass_fields__}

# name: (default, description, range (low, high) or None, read_only)
PARAMETERS = {
    "sim_node": ("/catheter_sim", "Fully qualified name of the sim_node to drive.", None, True),
    "device_source": ("pose", "pose: the device publishes a PoseStamped (CRTK measured_cp); joint: a JointState "
                      "(measured_js).", None, True),
    "device_topic": ("/arm/measured_cp", "The device's pose or joint state topic.", None, True),
    "clutch_topic": ("/arm/clutch", "std_msgs/Bool: true while the clutch is pressed (the catheter holds).", None,
                     True),
    "force_topic": ("/arm/servo_cf", "WrenchStamped force command to the device (CRTK servo_cf).", None, True),
    "force_frame": ("", "frame_id of the force command; empty: the device message's.", None, True),
    "rate": (1000.0, "Force updates per second (Hz).", (10.0, 5000.0), True),
    "command_rate": (100.0, "Position commands to sim_node per second (Hz), while the target moves.",
                     (1.0, 1000.0), True),
    "insertion_axis": ([1.0, 0.0, 0.0], "Device-frame axis whose displacement is insertion (pose source).", None,
                       True),
    "rotation_axis": ([1.0, 0.0, 0.0], "Device-frame axis whose twist is rotation (pose source).", None, True),
    "insertion_joint": ("insertion", "Device joint that drives insertion (joint source).", None, True),
    "rotation_joint": ("rotation", "Device joint that drives rotation (joint source).", None, True),
    "insertion_scale": (1.0, "Catheter m per device m (or joint unit).", (1e-4, 1e4), True),
    "rotation_scale": (1.0, "Catheter rad per device rad (or joint unit).", (1e-4, 1e4), True),
    "dead_band_insertion": (0.0, "Device motion (m) along the insertion axis that moves nothing (backlash).",
                            (0.0, 0.1), True),
    "dead_band_rotation": (0.0, "Device rotation (rad) that moves nothing (backlash).", (0.0, 1.0), True),
    "workspace_insertion": (0.5, "Readings further (m) from the first one are rejected.", (1e-4, 100.0), True),
    "workspace_rotation": (100.0 * math.pi, "Readings further (rad) from the first one are rejected.",
                           (1e-3, 1e6), True),
    "insertion_direction": ([1.0, 0.0, 0.0], "The scene's insertion direction (world): the base wrench is "
                            "projected onto it.", None, True),
    "force_scale": (1.0, "Device N per catheter N.", (1e-6, 1e6), True),
    "torque_scale": (1.0, "Device N m per catheter N m.", (1e-6, 1e6), True),
    "max_force": (3.0, "Largest device force (N); the output is clamped.", (1e-6, 100.0), True),
    "max_torque": (0.05, "Largest device torque (N m); the output is clamped.", (1e-9, 10.0), True),
    "ramp_time": (0.02, "Seconds over which a jump of the model is blended in (0: none).", (0.0, 1.0), True),
    "jump_force": (0.05, "A model change larger than this (device N) is ramped.", (0.0, 100.0), True),
    "jump_torque": (0.002, "A model change larger than this (device N m) is ramped.", (0.0, 10.0), True),
    "stale_after": (0.025, "Seconds without a state after which the force is zero.", (1e-3, 10.0), True),
    "tick_period": (0.01, "The simulation's tick (s): the catheter moves at most this long toward the target "
                    "ahead of the last state.", (1e-4, 1.0), True),
    "max_insertion_speed": (0.02, "sim_node's insertion speed limit (m/s).", (1e-4, 1.0), True),
    "max_rotation_speed": (math.pi, "sim_node's rotation speed limit (rad/s).", (1e-3, 50.0), True),
    "use_stiffness": (True, "Render the local model F_k + K_k (u - u_k); false: hold F_k between ticks.", None,
                      True),
    "stats_path": ("", "Write the loop statistics (JSON) here at shutdown; empty: do not.", None, True),
    "loop_priority": (0, "Real-time (SCHED_FIFO) priority of the force loop's thread, 1-99, where the system "
                      "allows it (root or CAP_SYS_NICE; otherwise a warning and normal scheduling); 0: normal "
                      "scheduling. Keeps other processes from pre-empting the loop on a loaded machine.", (0, 99),
                      True),
}
USAGE = "usage: haptic_bridge [-h] [--ros-args -p NAME:=VALUE ... --params-file FILE]"
#: States kept while their messages (joint state, wrench, stiffness pair) come in.
_PENDING = 8
#: States whose device force changed by less than this (N) are not scored in the force-error statistics.
ERROR_FLOOR = 1e-6
#: Loop periods kept for the statistics (a minute at 1 kHz).
_PERIODS = 60000


def loop_statistics(periods_s, nominal_s: float) -> dict:
    """Rate and jitter of a loop from its periods (s): ``rate_hz`` (mean), ``period_median_ms``,
    ``jitter_p99_ms`` / ``jitter_max_ms`` (|period - nominal|), ``late_fraction`` (periods over 1.5 x nominal)."""
    p = np.asarray(periods_s, dtype=float)
    if p.size == 0:
        return {"updates": 0}
    jitter = np.abs(p - nominal_s) * 1e3
    return {"updates": int(p.size), "rate_hz": float(1.0 / p.mean()), "period_median_ms": float(np.median(p) * 1e3),
            "jitter_median_ms": float(np.median(jitter)), "jitter_p99_ms": float(np.percentile(jitter, 99)),
            "jitter_max_ms": float(jitter.max()), "late_fraction": float(np.mean(p > 1.5 * nominal_s))}


class HapticBridge(Node):
    """The bridge node (see the module docstring). ``ValueError`` / ``ParameterException`` at construction for
    an invalid parameter; nothing a device or the simulation sends stops it afterwards."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = declare(self, PARAMETERS)
        p["source"] = p["device_source"]
        self.settings = BridgeSettings(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in p.items()
                                          if k in _SETTINGS})
        self._params = p
        self._lock = threading.Lock()
        self.map = DeviceMap(self.settings)
        self.renderer = ForceRenderer(self.settings)
        self._pending = collections.OrderedDict()      # stamp ns -> {"joints", "wrench", "insertion", "rotation"}
        self._angle = None
        self._frame = p["force_frame"]
        self._sent = None
        self._periods = collections.deque(maxlen=_PERIODS)
        self._work = collections.deque(maxlen=_PERIODS)      # each update's own time (s): polling, model, publish
        self._window = collections.deque()
        self._errors = collections.deque(maxlen=_PERIODS)   # (model error, held error) at each new state, device N
        self._stale_spells = 0
        self._stale_latency = []         # s from each stale deadline to its zero force
        self._states = 0

        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # the device and the force: only the newest sample matters (a backlog would be old hand motion)
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        base = p["sim_node"].rstrip("/")
        self.force_pub = self.create_publisher(WrenchStamped, p["force_topic"], latest)
        self.command_pub = self.create_publisher(JointState, f"{base}/cmd_position", qos)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos)
        # inputs are polled by the force loop, on a node no executor waits on (see ros_loop.take): the device at
        # 1 kHz and the states at 4 x 100 Hz would otherwise wake the executor ~1,400 times a second
        self._io = Node(NODE_NAME + "_inputs", context=self.context, start_parameter_services=False)
        device_type = PoseStamped if self.settings.source == "pose" else JointState
        self._device_sub = self._io.create_subscription(device_type, p["device_topic"], ignore, latest)
        self._inputs = [(self._io.create_subscription(JointState, f"{base}/joint_states", ignore, qos),
                         self._on_joints),
                        (self._io.create_subscription(WrenchStamped, f"{base}/base_wrench", ignore, qos),
                         self._on_wrench),
                        (self._io.create_subscription(Bool, p["clutch_topic"], ignore, qos), self._on_clutch)]
        if p["use_stiffness"]:
            for key in ("insertion", "rotation"):
                self._inputs.append((self._io.create_subscription(WrenchStamped, f"{base}/base_stiffness/{key}",
                                                                  ignore, qos),
                                     lambda msg, key=key: self._on_part(key, msg)))
        self._command_period = 1.0 / p["command_rate"]
        self._command_sent_at = -math.inf
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._on_diagnostics, clock=steady)
        self._running = True
        self._thread = threading.Thread(target=self._render_loop, name="haptic_render", daemon=True)
        self._thread.start()
        self.get_logger().info(f"device {p['device_topic']} ({self.settings.source}) -> {base}; force "
                               f"{p['force_topic']} at {p['rate']:g} Hz, "
                               f"{'local model' if p['use_stiffness'] else 'held force'}")

    # -- the simulation's state ---------------------------------------------------------------------------
    def _on_joints(self, msg: JointState) -> None:
        if len(msg.position) < 2 or not all(math.isfinite(v) for v in msg.position[:2]):
            return
        self._on_part("joints", msg)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        self._on_part("wrench", msg)

    def _on_part(self, key: str, msg) -> None:
        """Collect one state's messages by stamp; the state becomes the model once all have come."""
        ns = convert.stamp_ns(msg.header.stamp)
        with self._lock:
            parts = self._pending.setdefault(ns, {})
            parts[key] = msg
            while len(self._pending) > _PENDING:
                self._pending.popitem(last=False)
            need = ("joints", "wrench", "insertion", "rotation") if self._params["use_stiffness"] else \
                ("joints", "wrench")
            if not all(k in parts for k in need):
                return
            del self._pending[ns]
            now = time.monotonic()
            j = parts["joints"]
            u = np.array(j.position[:2], dtype=float)
            model = LocalModel(u, _wrench6(parts["wrench"]),
                               np.stack((_wrench6(parts["insertion"]), _wrench6(parts["rotation"])), axis=1)
                               if "insertion" in parts else np.zeros((6, 2)), now)
            if not (np.all(np.isfinite(model.wrench)) and np.all(np.isfinite(model.stiffness))):
                return
            if self.map._catheter is None:
                self.map.engage(u)
            target = self.map.target
            previous = self.renderer.model
            if previous is not None and not self.renderer.stale(now):
                # the force error against this tick: the last model at this state's pose, and the held force
                out_new = self.renderer.device_output(model.wrench)
                out_model = self.renderer.device_output(previous.wrench_at(model.u))
                out_held = self.renderer.device_output(previous.wrench)
                self._errors.append((abs(out_model[0] - out_new[0]), abs(out_held[0] - out_new[0])))
            self.renderer.set_model(model, target, now)
            self._states += 1

    # -- the device ---------------------------------------------------------------------------------------
    def _on_device(self, msg) -> None:
        try:
            if self.settings.source == "pose":
                p, o = msg.pose.position, msg.pose.orientation
                raw = pose_reading((p.x, p.y, p.z), (o.x, o.y, o.z, o.w), self.settings, self._angle)
            else:
                raw = joint_reading(msg.name, msg.position, self.settings)
        except ValueError as exc:
            with self._lock:
                self.map._reject(str(exc))
            self.get_logger().warning(f"device reading rejected: {exc}", throttle_duration_sec=1.0)
            return
        with self._lock:
            before = self.map.rejected
            self.map.update(raw)
            if self.map.rejected == before and self.settings.source == "pose":
                self._angle = raw[1]
            if not self._frame:
                self._frame = msg.header.frame_id
            rejected = self.map.rejected != before
        if rejected:
            self.get_logger().warning(f"device reading rejected: {self.map.last_rejection}",
                                      throttle_duration_sec=1.0)

    def _on_clutch(self, msg: Bool) -> None:
        with self._lock:
            self.map.set_clutch(bool(msg.data))

    def _send_command(self, now: float) -> None:
        """The target to sim_node's cmd_position, at most every 1/command_rate s, when it has moved."""
        target = self.map.target
        if target is None or target == self._sent or now - self._command_sent_at < self._command_period:
            return
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(convert.JOINT_NAMES)
        msg.position = [float(target[0]), float(target[1])]
        self.command_pub.publish(msg)
        self._sent, self._command_sent_at = target, now

    def _poll(self, now: float) -> None:
        """Take what has come in: every state message, the newest device sample."""
        for sub, handler in self._inputs:
            while (msg := take(sub)) is not None:
                handler(msg)
        newest = None
        while (msg := take(self._device_sub)) is not None:
            newest = msg
        if newest is not None:
            self._on_device(newest)
        self._send_command(now)

    # -- the force loop -----------------------------------------------------------------------------------
    def _render_loop(self) -> None:
        priority = self._params["loop_priority"]
        if priority:
            try:                                         # on Linux, pid 0 is the calling thread
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except (AttributeError, OSError) as exc:
                self.get_logger().warning(f"loop_priority {priority}: not allowed here ({exc}); the force loop "
                                          f"runs with normal scheduling")
        period = 1.0 / self._params["rate"]
        deadline = time.monotonic()
        last = None
        while self._running:
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            if now - deadline > 5 * period:
                deadline = now                 # fell far behind (a stall): resume the schedule from here
            try:
                self._poll(now)
            except Exception as exc:  # noqa: BLE001 - a bad message must not end the loop (and the force)
                self.get_logger().error(f"input failed: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0)
            with self._lock:
                live = self.renderer.model is not None and not self.renderer.zeroed
                out = self.renderer.output(self.map.target, now)
                if live and self.renderer.zeroed:
                    self._stale_spells += 1
                    # how long after the state went stale the zero force went out
                    self._stale_latency.append(now - self.renderer.model.received - self.settings.stale_after)
            self._publish_force(out)
            self._work.append(time.monotonic() - now)
            if last is not None:
                self._periods.append(now - last)
                self._window.append(now - last)
            last = now

    def _publish_force(self, out) -> None:
        force, torque = self.renderer.device_wrench(out)
        msg = WrenchStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._frame
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in force)
        msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (float(v) for v in torque)
        try:
            self.force_pub.publish(msg)
        except Exception:  # noqa: BLE001 - the context is going down: the loop ends with the node
            self._running = False

    def _on_diagnostics(self) -> None:
        window = list(self._window)
        self._window.clear()
        stats = loop_statistics(window, 1.0 / self._params["rate"])
        now = time.monotonic()
        with self._lock:
            stale = self.renderer.stale(now)
            rejected, why = self.map.rejected, self.map.last_rejection
        if stale:
            level, message = "warn", "no state from the simulation: force is zero"
        elif stats.get("updates", 0) and stats["jitter_p99_ms"] > 0.5:
            level, message = "warn", f"force loop jitter p99 {stats['jitter_p99_ms']:.2f} ms"
        else:
            level, message = "ok", "rendering the local model" if self._params["use_stiffness"] else "holding"
        values = {k: (f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in stats.items()}
        values.update(states=str(self._states), stale_spells=str(self._stale_spells), rejected=str(rejected),
                      last_rejection=why, clutch=str(self.map.clutch))
        status = convert.diagnostic_status(f"{NODE_NAME}: force loop", level, message, values, hardware_id=NODE_NAME)
        self.diagnostics_pub.publish(convert.diagnostic_array([status], time.time_ns()))

    # -- shutdown -----------------------------------------------------------------------------------------
    def stop(self) -> None:
        """End the force loop and send zero force (idempotent); write the statistics if asked."""
        if not self._running and not self._thread.is_alive():
            return
        self._running = False
        self._thread.join(timeout=2.0)
        for _ in range(3):
            self._publish_force(np.zeros(2))
        self._io.destroy_node()
        path = self._params["stats_path"]
        if path:
            Path(path).write_text(json.dumps(self.statistics(), indent=1))

    def statistics(self) -> dict:
        """The loop's statistics so far, with the force error of the local model and of a held force against
        each new state (device N: median, p99)."""
        out = loop_statistics(list(self._periods), 1.0 / self._params["rate"])
        if self._work:
            work = np.array(self._work) * 1e3
            out.update(work_median_ms=float(np.median(work)), work_p99_ms=float(np.percentile(work, 99)))
        err = np.array(self._errors) if self._errors else np.zeros((0, 2))
        # scored where the force changed (the held force's error is the change): off the wall both are exact
        err = err[err[:, 1] > ERROR_FLOOR]
        out["scored_states"] = int(err.shape[0])
        for i, key in enumerate(("model", "held")):
            if err.shape[0]:
                out[f"{key}_error_median_N"] = float(np.median(err[:, i]))
                out[f"{key}_error_p99_N"] = float(np.percentile(err[:, i], 99))
        if err.shape[0]:
            out["model_error_relative_median"] = float(np.median(err[:, 0] / err[:, 1]))
        out.update(states=self._states, stale_spells=self._stale_spells, rejected=self.map.rejected)
        if self._stale_latency:
            out["stale_zero_latency_max_ms"] = float(max(self._stale_latency) * 1e3)
        return out


def _wrench6(msg: WrenchStamped) -> np.ndarray:
    f, t = msg.wrench.force, msg.wrench.torque
    return np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=float)


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    return run_node(NODE_NAME, HapticBridge, argv, USAGE + "\n\n" + __doc__.split("\n\n")[0] + "\n\n"
                    + table_help(PARAMETERS, NODE_NAME))


if __name__ == "__main__":
    sys.exit(main())
