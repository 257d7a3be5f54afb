"""``haptic_sim_device``: a simulated haptic device for loops without hardware (node name ``haptic_sim_device``).

A mass-spring hand (:class:`~catheter_sim_ros.haptics.SimulatedHand`) replays a command profile as device
motion, feels the force command the bridge sends, and publishes its pose as a device driver would (a CRTK
``measured_cp`` PoseStamped):

    ros2 run catheter_sim_ros sim_node &
    ros2 run catheter_sim_ros haptic_bridge &
    ros2 run catheter_sim_ros haptic_sim_device --ros-args -p profile:=advance_twist

The profile's catheter motion is divided by the bridge's scales (``insertion_scale``, ``rotation_scale``, which
must match the bridge's), so the catheter follows the profile as ``teleop_script`` would play it, give or take
the hand's lag and the forces it feels.
"""
from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from .haptics import SimulatedHand, profile_trajectory
from .profile import load_profile
from .ros_loop import ignore, run_node, take
from .ros_parameters import declare, table_help

__all__ = ["SimulatedDevice", "PARAMETERS", "main"]

NODE_NAME = "haptic_sim_device"
PARAMETERS = {
    "profile": ("advance_twist", "Command profile the hand replays: a built-in name or a path.", None, True),
    "device_topic": ("/arm/measured_cp", "PoseStamped the device publishes.", None, True),
    "force_topic": ("/arm/servo_cf", "WrenchStamped force command the device renders.", None, True),
    "frame_id": ("haptic_device", "frame_id of the published pose.", None, True),
    "rate": (1000.0, "Pose updates per second (Hz).", (10.0, 5000.0), True),
    "start_delay": (2.0, "Seconds to hold still before the profile starts (the bridge connects).", (0.0, 600.0),
                    True),
    "insertion_axis": ([1.0, 0.0, 0.0], "Device-frame insertion axis (as the bridge's).", None, True),
    "rotation_axis": ([1.0, 0.0, 0.0], "Device-frame rotation axis (as the bridge's).", None, True),
    "insertion_scale": (1.0, "The bridge's catheter m per device m.", (1e-4, 1e4), True),
    "rotation_scale": (1.0, "The bridge's catheter rad per device rad.", (1e-4, 1e4), True),
    "mass": (0.15, "Hand and handle mass (kg).", (1e-3, 100.0), True),
    "stiffness": (150.0, "Grip stiffness toward the replayed motion (N/m).", (1e-3, 1e6), True),
    "inertia": (2e-5, "Hand and handle inertia about the rotation axis (kg m^2).", (1e-9, 10.0), True),
    "torsional_stiffness": (0.02, "Grip stiffness in rotation (N m/rad).", (1e-9, 1e3), True),
    "damping_ratio": (0.7, "Grip damping ratio.", (0.0, 9.0), True),
}


class SimulatedDevice(Node):
    """Publishes the simulated hand's pose at ``rate`` from a thread of its own and applies the latest force
    command to it."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = declare(self, PARAMETERS)
        self._params = p
        for name in ("insertion_axis", "rotation_axis"):
            v = np.asarray(p[name], dtype=float)
            if np.linalg.norm(v) < 1e-9:
                raise ValueError(f"{name}: must not be zero (got {p[name]!r})")
            p[name] = v / np.linalg.norm(v)
        profile = load_profile(p["profile"])
        replay = profile_trajectory(profile, p["insertion_scale"], p["rotation_scale"])
        delay = p["start_delay"]
        self.hand = SimulatedHand(lambda t: replay(max(t - delay, 0.0)), p["mass"], p["stiffness"], p["inertia"],
                                  p["torsional_stiffness"], p["damping_ratio"])
        self.duration = delay + profile.duration
        self._command = (0.0, 0.0)
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.pose_pub = self.create_publisher(PoseStamped, p["device_topic"], latest)
        # polled by the loop, on a node no executor waits on (as haptic_bridge does: an executor wake per 1 kHz
        # message costs the other 1 kHz loops on a small machine their jitter)
        self._io = Node(NODE_NAME + "_inputs", context=self.context, start_parameter_services=False)
        self._force_sub = self._io.create_subscription(WrenchStamped, p["force_topic"], ignore, latest)
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="haptic_sim_device", daemon=True)
        self._thread.start()

    def _on_force(self, msg: WrenchStamped) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        force = float(np.dot((f.x, f.y, f.z), self._params["insertion_axis"]))
        torque = float(np.dot((t.x, t.y, t.z), self._params["rotation_axis"]))
        if math.isfinite(force) and math.isfinite(torque):
            self._command = (force, torque)

    def _loop(self) -> None:
        period = 1.0 / self._params["rate"]
        start = time.monotonic()
        deadline, t = start, 0.0
        while self._running:
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            newest = None
            while (msg := take(self._force_sub)) is not None:
                newest = msg
            if newest is not None:
                self._on_force(newest)
            x, a = self.hand.step(t, period, *self._command)
            t += period
            self._publish(x, a)

    def _publish(self, x: float, a: float) -> None:
        p = self._params
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = p["frame_id"]
        pos = x * p["insertion_axis"]
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
        axis = p["rotation_axis"] * math.sin(0.5 * a)
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z = (float(v) for v in axis)
        msg.pose.orientation.w = math.cos(0.5 * a)
        try:
            self.pose_pub.publish(msg)
        except Exception:  # noqa: BLE001 - the context is going down
            self._running = False

    def stop(self) -> None:
        if self._thread.is_alive():
            self._running = False
            self._thread.join(timeout=2.0)
            self._io.destroy_node()


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    return run_node(NODE_NAME, SimulatedDevice, argv, __doc__ + "\n" + table_help(PARAMETERS, NODE_NAME))


if __name__ == "__main__":
    sys.exit(main())
