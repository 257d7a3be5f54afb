"""``teleop_script``: play a YAML command profile into ``sim_node``, then exit.

    ros2 run catheter_sim_ros teleop_script advance_twist           # a built-in profile, or a path
    teleop_script PROFILE [--node /catheter_sim] [--wait 30] [--timeout 5] [--clock sim|node]

Rate segments are re-sent at the profile's ``rate`` (wall clock) so the node's watchdog stays fed;
position segments are sent once at their start as a ``cmd_position`` JointState. Segment times follow
the simulation (``--clock sim``, default: the stamps of the node's ``joint_states``), so a profile plays
the same in simulated time however the node is paced; ``--clock node`` uses this node's ROS clock
instead (``use_sim_time`` honoured).

At the end a zero Twist is sent until the node acknowledges it and its ``joint_states`` show zero speed
(at most ``final_stop.STOP_TIMEOUT`` s). While playing, the node's ``joint_states`` must keep coming: if
they stop for ``--timeout`` s of wall time (the node died, hangs, or was paused) or the node leaves the
graph, the script sends the stop and exits with status 1 and a message saying so. Exit status: 0 played
and stopped, 1 failed (no node, node lost, stop not confirmed), 2 bad arguments or profile.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import rclpy
from geometry_msgs.msg import Twist
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from .final_stop import send_final_stop
from .profile import Profile, load_profile

__all__ = ["TeleopScript", "main", "LOST_NODE_GRACE"]

#: Seconds the node may be missing from the graph (no subscriber on cmd_vel) before it counts as gone:
#: discovery can briefly drop a participant under load.
LOST_NODE_GRACE = 1.0


class TeleopScript(Node):
    """Publishes a :class:`~catheter_sim_ros.profile.Profile` to ``<sim_node>/cmd_vel`` and
    ``<sim_node>/cmd_position``; ``done`` turns true when it is over, ``failed`` then says why if it failed.

    Args:
        profile: the command profile.
        sim_node: fully qualified name of the node to drive.
        wait: wall-clock seconds to wait for the node to appear.
        clock: ``"sim"`` (segments timed by the node's joint_states stamps) or ``"node"`` (this node's clock).
        timeout: wall-clock seconds without a joint state, once playing, after which the node counts as lost;
            0 waits forever.
    """

    def __init__(self, profile: Profile, sim_node: str = "/catheter_sim", wait: float = 30.0,
                 clock: str = "sim", timeout: float = 5.0, **kwargs):
        super().__init__("catheter_teleop_script", **kwargs)
        if clock not in ("sim", "node"):
            raise ValueError(f"clock: must be 'sim' or 'node' (got {clock!r})")
        if not timeout >= 0:
            raise ValueError(f"timeout: must be >= 0 s (0: wait forever; got {timeout!r})")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        base = sim_node.rstrip("/")
        self.cmd_vel = self.create_publisher(Twist, f"{base}/cmd_vel", qos)
        self.cmd_position = self.create_publisher(JointState, f"{base}/cmd_position", qos)
        self.clock = clock
        self._sim_ns = None
        self._joint_wall = None          # monotonic time of the last joint state
        self._joint_speed = None         # (insertion, rotation) speed of the last joint state
        # depth 1: only the newest stamp matters, and a backlog would make the profile late; the joint
        # states also tell that the node is alive and, at the end, that it has stopped
        self.create_subscription(JointState, f"{base}/joint_states", self._on_joints,
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.profile = profile
        self.wait = wait
        self.timeout = timeout
        self.done = False
        self.failed = ""
        self._segment = None
        self._start = None
        self._announced = False
        self._absent_since = None
        self._created = time.monotonic()
        self._timer = self.create_timer(1.0 / profile.rate, self._on_timer)

    def _on_joints(self, msg: JointState) -> None:
        self._sim_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self._joint_wall = time.monotonic()
        self._joint_speed = tuple(msg.velocity[:2]) if len(msg.velocity) >= 2 else None
        if self.clock == "sim":
            # on the simulation's clock the profile starts and changes segment here, on a stamp that
            # has just arrived: read in the timer it can be a tick period (or a stalled spin) old, and
            # every segment boundary would be up to a timer period late
            self._play(resend=False)

    def stopped_since(self, sent_at: float) -> bool:
        """True when a joint state received after wall time ``sent_at`` shows zero speed."""
        return (self._joint_wall is not None and self._joint_wall > sent_at and self._joint_speed is not None
                and all(v == 0.0 for v in self._joint_speed))

    def _now_ns(self) -> int:
        return self._sim_ns if self.clock == "sim" else self.get_clock().now().nanoseconds

    def _elapsed(self, since_ns: int) -> float:
        return (self._now_ns() - since_ns) * 1e-9

    def _node_lost(self) -> str:
        """Why the node counts as lost while playing, or ''."""
        now = time.monotonic()
        if self.cmd_vel.get_subscription_count() == 0:
            self._absent_since = self._absent_since or now
            if now - self._absent_since > LOST_NODE_GRACE:
                return f"sim_node left the graph (no subscriber on {self.cmd_vel.topic_name})"
        else:
            self._absent_since = None
        if self.timeout > 0 and self._joint_wall is not None and now - self._joint_wall > self.timeout:
            return (f"sim_node's joint_states stopped for {now - self._joint_wall:.1f} s (> --timeout "
                    f"{self.timeout:g} s): the node died, hangs or was paused")
        return ""

    def _on_timer(self) -> None:
        self._play(resend=True)

    def _play(self, resend: bool) -> None:
        """Start the profile, or send the segment due now. ``resend``: called by the timer, which re-sends
        rate commands (the node's watchdog) and watches for a lost node."""
        if self.done:
            return
        if self._start is None:
            if (self.cmd_vel.get_subscription_count() == 0 or self.cmd_position.get_subscription_count() == 0
                    or self._sim_ns is None):
                if resend and time.monotonic() - self._created > self.wait:
                    self.failed = f"no sim_node subscribed to {self.cmd_vel.topic_name} within {self.wait:g} s"
                    self.done = True
                return
            if not self._announced:
                # the first log call can take ~0.1 s; the start is taken after it, on a fresh stamp
                self.get_logger().info(f"playing {len(self.profile.segments)} segments, {self.profile.duration:g} s")
                self._announced = True
                return
            if self.clock == "sim" and resend:
                return                        # started by the next joint state
            self._start = self._now_ns()
        if resend:
            lost = self._node_lost()
            if lost:
                self.failed = lost
                self.done = True
                return
        current = self.profile.at(self._elapsed(self._start))
        if current is None:
            self.done = True
            return
        index, seg = current
        if seg.is_rate:
            if resend or index != self._segment:
                msg = Twist()
                msg.linear.x = seg.insertion_rate
                msg.angular.x = seg.rotation_rate
                self.cmd_vel.publish(msg)
        elif index != self._segment:
            names, pos = [], []
            for name, value in (("insertion", seg.insertion), ("rotation", seg.rotation)):
                if value is not None:
                    names.append(name)
                    pos.append(value)
            self.cmd_position.publish(JointState(name=names, position=pos))
        if index != self._segment:
            self.get_logger().info(f"segment {index}: {seg}")
        self._segment = index


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[:len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog="teleop_script", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("profile", help="YAML command profile: a path or a built-in name (advance_twist)")
    parser.add_argument("--node", default="/catheter_sim", help="fully qualified sim_node name")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds to wait for sim_node (default 30)")
    parser.add_argument("--timeout", type=float, default=5.0,
                        help="seconds without the node's joint_states, while playing, before giving up "
                             "(default 5; 0 waits forever, e.g. to pause the node mid-profile)")
    parser.add_argument("--clock", choices=("sim", "node"), default="sim",
                        help="time segments by the simulation's joint_states stamps (sim, default) or by "
                             "this node's clock (node)")
    opts = parser.parse_args(own)
    if not opts.timeout >= 0:
        parser.error(f"--timeout: must be >= 0 s (got {opts.timeout!r})")
    try:
        profile = load_profile(opts.profile)
    except ValueError as exc:
        print(f"teleop_script: error: {exc}", file=sys.stderr)
        return 2
    # a context of its own: main() can run inside a process that uses rclpy otherwise (tests, tools)
    # rclpy's own SIGINT handler would shut the context down before the final stop could be sent: take
    # SIGINT and SIGTERM as KeyboardInterrupt instead, so the stop goes out on Ctrl-C and on kill too
    context = Context()
    rclpy.init(args=["teleop_script"] + ros_args, context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    in_main_thread = threading.current_thread() is threading.main_thread()
    old_sigterm = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt) if in_main_thread else None
    executor = SingleThreadedExecutor(context=context)
    node = TeleopScript(profile, opts.node, opts.wait, opts.clock, opts.timeout, context=context)
    executor.add_node(node)
    stop_confirmed = True
    try:
        while context.ok() and not node.done:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if context.ok() and node._start is not None:
                # the joint states can only confirm a stop from a node that is still there
                alive = not node.failed
                stop_confirmed = send_final_stop(node.cmd_vel, lambda t: executor.spin_once(timeout_sec=t),
                                                 node.stopped_since if alive else None)
        finally:
            failed = node.failed
            executor.remove_node(node)
            node.destroy_node()
            rclpy.try_shutdown(context=context)
            if in_main_thread:
                signal.signal(signal.SIGTERM, old_sigterm)
    if failed:
        print(f"teleop_script: error: {failed}", file=sys.stderr)
        return 1
    if not stop_confirmed:
        print("teleop_script: error: the final stop was not confirmed by sim_node within "
              "its timeout (its joint_states did not show zero speed); the node's cmd_vel watchdog "
              "stops the device after cmd_timeout", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
