"""``teleop_keyboard``: drive ``sim_node`` from the keyboard (like teleop_twist_keyboard).

Needs an interactive terminal; on exit (Ctrl-C) it sends a stop that the node acknowledges:

    ros2 run catheter_sim_ros teleop_keyboard [--ros-args -p speed:=0.005 -p turn:=1.0]
"""
from __future__ import annotations

import os
import select
import sys

import rclpy
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from .final_stop import send_final_stop

__all__ = ["HELP", "KEYS", "TeleopKeyboard", "command_for_key", "main"]

HELP = """
Catheter teleoperation -> {topic}
---------------------------------------------
   i : advance            , : retract
   j : twist +            l : twist -
   u : advance + twist +  o : advance + twist -
   m : retract + twist +  . : retract + twist -
   k or space : stop
   q / z : all speeds x1.1 / x0.9
   w / x : insertion speed x1.1 / x0.9
   e / c : rotation speed x1.1 / x0.9
   Ctrl-C : quit (sends a stop)
Commands time out in the node after cmd_timeout: hold a key to keep moving.
"""

#: key -> (insertion direction, rotation direction)
KEYS = {"i": (1, 0), ",": (-1, 0), "j": (0, 1), "l": (0, -1), "u": (1, 1), "o": (1, -1),
        "m": (-1, 1), ".": (-1, -1), "k": (0, 0), " ": (0, 0)}
#: key -> (insertion speed factor, rotation speed factor)
SCALES = {"q": (1.1, 1.1), "z": (0.9, 0.9), "w": (1.1, 1.0), "x": (0.9, 1.0), "e": (1.0, 1.1), "c": (1.0, 0.9)}


def command_for_key(key: str, speed: float, turn: float):
    """(Twist or None, new speed, new turn) for one key press. Unknown keys stop the device, as in
    teleop_twist_keyboard."""
    if key in SCALES:
        a, b = SCALES[key]
        return None, speed * a, turn * b
    ins, rot = KEYS.get(key, (0, 0))
    msg = Twist()
    msg.linear.x = float(ins * speed)
    msg.angular.x = float(rot * turn)
    return msg, speed, turn


class TeleopKeyboard(Node):
    def __init__(self):
        super().__init__("catheter_teleop_keyboard")
        self.declare_parameter("speed", 0.005, ParameterDescriptor(
            description="insertion speed per key press (m/s)",
            floating_point_range=[FloatingPointRange(from_value=1e-5, to_value=1.0)]))
        self.declare_parameter("turn", 1.0, ParameterDescriptor(
            description="rotation speed per key press (rad/s)",
            floating_point_range=[FloatingPointRange(from_value=1e-4, to_value=50.0)]))
        self.declare_parameter("sim_node", "/catheter_sim", ParameterDescriptor(
            description="fully qualified name of the sim_node to drive", read_only=True))
        base = self.get_parameter("sim_node").value.rstrip("/")
        self.pub = self.create_publisher(Twist, f"{base}/cmd_vel",
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.speed = self.get_parameter("speed").value
        self.turn = self.get_parameter("turn").value

    def key(self, key: str) -> None:
        msg, self.speed, self.turn = command_for_key(key, self.speed, self.turn)
        if msg is None:
            print(f"\rspeed {self.speed * 1e3:.2f} mm/s, turn {self.turn:.2f} rad/s      ", end="", flush=True)
        else:
            self.pub.publish(msg)


def _read_key(timeout: float) -> str:
    ready, _, _ = select.select([sys.stdin], [], [], timeout)
    return os.read(sys.stdin.fileno(), 1).decode(errors="ignore") if ready else ""


def main(args=None) -> int:
    if not sys.stdin.isatty():
        print("teleop_keyboard: error: needs an interactive terminal (stdin is not a TTY); "
              "use teleop_script for scripted commands", file=sys.stderr)
        return 2
    import termios
    import tty
    rclpy.init(args=args)
    node = TeleopKeyboard()
    saved = termios.tcgetattr(sys.stdin)
    print(HELP.format(topic=node.pub.topic_name))
    try:
        tty.setraw(sys.stdin.fileno())
        while rclpy.ok():
            key = _read_key(0.1)
            if key == "\x03":
                break
            if key:
                node.key(key)
            rclpy.spin_once(node, timeout_sec=0.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        termios.tcsetattr(sys.stdin, termios.TCSADRAIN, saved)
        if rclpy.ok():       # a stop that is acknowledged before the node goes (see final_stop)
            send_final_stop(node.pub, lambda t: rclpy.spin_once(node, timeout_sec=t))
        node.destroy_node()
        rclpy.try_shutdown()
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
