"""Test harness: sim_node in its own process, observed from an rclpy node spun in a background thread."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

NODE = "/catheter_sim"
OUTPUTS = {"poses": PoseArray, "tip_pose": PoseStamped, "joint_states": JointState, "base_wrench": WrenchStamped,
           "tip_wrench": WrenchStamped, "contacts": PointCloud2, "markers": MarkerArray}
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def node_command(*params: str, log_path=None) -> list[str]:
    # the node tests use the curved-tube scene (no branch to choose): they are about the node, and their
    # timings were set on it; an explicit scene:= later on the command line wins
    cmd = [sys.executable, "-m", "catheter_sim_ros.sim_node", "--ros-args", "-p", "scene:=catheter_tube"]
    for p in params:
        cmd += ["-p", p]
    if log_path is not None:
        cmd += ["-p", f"log_path:={log_path}"]
    return cmd


def start_node(tmp: Path, *params: str, log_path=None) -> subprocess.Popen:
    out = open(tmp / f"sim_node_{time.monotonic_ns()}.log", "w")
    proc = subprocess.Popen(node_command(*params, log_path=log_path), stdout=out, stderr=subprocess.STDOUT,
                            env=dict(os.environ))
    proc.output_path = Path(out.name)
    return proc


def stop_node(proc: subprocess.Popen, sig=signal.SIGTERM, timeout=20.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    return proc.wait(timeout=timeout)


class Observer:
    """Counts every output topic (raw, no deserialisation), keeps joint states and diagnostics."""

    def __init__(self, name="catheter_test_observer"):
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node(name)
        self.lock = threading.Lock()
        self.counts = {k: 0 for k in OUTPUTS}
        self.counts.update(vessel_markers=0, diagnostics=0, clock=0)
        self.arrivals = {k: [] for k in self.counts}
        self.joints: list[tuple[float, int, JointState]] = []     # (wall time, stamp ns, msg)
        self.diagnostics: list[DiagnosticArray] = []
        self.clock_ns: list[int] = []
        self._subs = []
        for key, mtype in OUTPUTS.items():
            self._subs.append(self.node.create_subscription(mtype, f"{NODE}/{key}", self._counter(key), RELIABLE,
                                                            raw=True))
        self._subs.append(self.node.create_subscription(JointState, f"{NODE}/joint_states", self._on_joints,
                                                        RELIABLE))
        self._subs.append(self.node.create_subscription(MarkerArray, f"{NODE}/vessel_markers",
                                                        self._counter("vessel_markers"), LATCHED, raw=True))
        self._subs.append(self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, RELIABLE))
        self._subs.append(self.node.create_subscription(Clock, "/clock", self._on_clock, RELIABLE))
        self.cmd_vel = self.node.create_publisher(Twist, f"{NODE}/cmd_vel", 10)
        self.cmd_position = self.node.create_publisher(JointState, f"{NODE}/cmd_position", 10)
        self.reset_client = self.node.create_client(Trigger, f"{NODE}/reset")
        self.pause_client = self.node.create_client(SetBool, f"{NODE}/pause")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        # entities made or destroyed from a test's thread while the executor builds its wait set raise
        # InvalidHandle in the spin thread and end it (every later test then saw no messages): both go
        # through create()/destroy(), which hold this lock, as does each spin_once; _entity_change makes the
        # spin loop stand aside for them, so that it never has to sleep between callbacks otherwise (a
        # sleep per callback let the observer fall behind the node's ~800 messages/s)
        self._spin_lock = threading.Lock()
        self._entity_change = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop and rclpy.ok():
            if self._entity_change.is_set():
                time.sleep(0.001)
                continue
            with self._spin_lock:
                self.executor.spin_once(timeout_sec=0.02)

    def _changing(self, action):
        self._entity_change.set()
        try:
            with self._spin_lock:
                return action()
        finally:
            self._entity_change.clear()

    def create(self, kind: str, *args, **kwargs):
        """``node.create_<kind>(*args)`` (``subscription``, ``client``, ...) safely while spinning."""
        return self._changing(lambda: getattr(self.node, f"create_{kind}")(*args, **kwargs))

    def destroy(self, kind: str, entity) -> None:
        """``node.destroy_<kind>(entity)`` safely while spinning."""
        self._changing(lambda: getattr(self.node, f"destroy_{kind}")(entity))

    def _counter(self, key):
        def cb(_msg):
            with self.lock:
                self.counts[key] += 1
                self.arrivals[key].append(time.monotonic())
        return cb

    def _on_joints(self, msg):
        with self.lock:
            self.joints.append((time.monotonic(), msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg))

    def _on_diag(self, msg):
        with self.lock:
            self.counts["diagnostics"] += 1
            self.diagnostics.append(msg)

    def _on_clock(self, msg):
        with self.lock:
            self.counts["clock"] += 1
            self.clock_ns.append(msg.clock.sec * 10**9 + msg.clock.nanosec)

    # -- helpers ----------------------------------------------------------------------------------
    def latest_joint(self):
        with self.lock:
            return self.joints[-1] if self.joints else None

    def wait_for(self, predicate, timeout=20.0, what="condition"):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def wait_joint_after(self, t_wall: float, timeout=5.0, stamp_ns: int | None = None):
        """The first joint state received after wall time ``t_wall`` or, given ``stamp_ns``, the first whose
        node stamp is later than that (what the node did then, however far behind delivery is)."""
        late = (lambda j: j[0] > t_wall) if stamp_ns is None else (lambda j: j[1] > stamp_ns)

        def found():
            with self.lock:
                return any(late(j) for j in self.joints)
        self.wait_for(found, timeout, "a joint state")
        with self.lock:
            return next(j for j in self.joints if late(j))

    def call(self, client, request, timeout=10.0):
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f"service {client.srv_name} not available")
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.01)
        assert future.done(), f"service {client.srv_name} did not answer"
        return future.result()

    def twist(self, insertion_rate=0.0, rotation_rate=0.0):
        msg = Twist()
        msg.linear.x = float(insertion_rate)
        msg.angular.x = float(rotation_rate)
        self.cmd_vel.publish(msg)

    def drive(self, insertion_rate: float, seconds: float, period: float = 0.05):
        """Send ``twist(insertion_rate)`` every ``period`` seconds for ``seconds`` of wall time (ahead of the
        node's cmd_vel watchdog)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.twist(insertion_rate)
            time.sleep(period)

    def close(self, timeout=30.0):
        """Stop the spin thread, shut the executor down, then destroy the node.

        rclpy does not support destroying a node that another thread is spinning (ros2/rclpy#663): one CI
        run segfaulted in ``destroy_node`` here, when the join had a 5 s limit and nothing checked that the
        thread had ended. The executor is shut down first too, so that its suspended wait generator is
        dropped before the entities it refers to.
        """
        if self.node is None:
            return
        self._stop = True
        self._thread.join(timeout=timeout)
        if self._thread.is_alive():
            raise AssertionError(f"the observer's spin thread did not stop within {timeout} s")
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=timeout)
        self.node.destroy_node()
        self.node = None
