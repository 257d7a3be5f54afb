"""``teleop_keyboard``: drive ``sim_node`` from the keyboard (like teleop_twist_keyboard).

Needs an interactive terminal; on exit (Ctrl-C) it sends a stop that the node acknowledges:

    ros2 run catheter_sim_ros teleop_keyboard [--ros-args -p speed:=0.005 -p turn:=1.0]

For a coaxial scene name its instruments (outermost first) and switch between them with ``n`` or ``1``-``9``:

    ros2 run catheter_sim_ros teleop_keyboard --ros-args -p instruments:="[catheter, guidewire]"
"""
from __future__ import annotations

import os
import select
import sys

import rclpy
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from .final_stop import send_final_stop

__all__ = ["HELP", "KEYS", "TeleopKeyboard", "command_for_key", "instrument_for_key", "main"]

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
   n or 1-9 : next / n-th instrument (coaxial scenes, parameter instruments; stops the one left)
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


def instrument_for_key(key: str, names: tuple, active: int) -> int | None:
    """The index of the instrument to drive after ``key`` (``n``: the next one, cyclically; ``1``-``9``: that
    one, if there is one), or None when the key does not switch (one device, or a digit past the last)."""
    if len(names) < 2:
        return None
    if key == "n":
        return (active + 1) % len(names)
    if key.isdigit() and 1 <= int(key) <= len(names):
        return int(key) - 1
    return None


class TeleopKeyboard(Node):
    def __init__(self, **kwargs):
        super().__init__("catheter_teleop_keyboard", **kwargs)
        self.declare_parameter("speed", 0.005, ParameterDescriptor(
            description="insertion speed per key press (m/s)",
            floating_point_range=[FloatingPointRange(from_value=1e-5, to_value=1.0)]))
        self.declare_parameter("turn", 1.0, ParameterDescriptor(
            description="rotation speed per key press (rad/s)",
            floating_point_range=[FloatingPointRange(from_value=1e-4, to_value=50.0)]))
        self.declare_parameter("sim_node", "/catheter_sim", ParameterDescriptor(
            description="fully qualified name of the sim_node to drive", read_only=True))
        self.declare_parameter("instruments", [""], ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
            description="a coaxial scene's instruments, outermost first (their ~/<name>/cmd_vel); empty: one device"))
        base = self.get_parameter("sim_node").value.rstrip("/")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.instruments = tuple(n for n in self.get_parameter("instruments").value if n)
        topics = [f"{base}/{n}/cmd_vel" for n in self.instruments] or [f"{base}/cmd_vel"]
        self.pubs = [self.create_publisher(Twist, t, qos) for t in topics]
        self.active = 0
        self.speed = self.get_parameter("speed").value
        self.turn = self.get_parameter("turn").value

    @property
    def pub(self):
        """The publisher of the instrument driven now."""
        return self.pubs[self.active]

    def key(self, key: str) -> None:
        switch = instrument_for_key(key, self.instruments, self.active)
        if switch is not None:
            self.pub.publish(Twist())                 # the instrument left stops at once, not at cmd_timeout
            self.active = switch
            print(f"\rdriving {self.instruments[switch]} ({self.pub.topic_name})      ", end="", flush=True)
            return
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
        if rclpy.ok():       # a stop that is acknowledged before the node goes (see final_stop), for each device
            for pub in node.pubs:
                send_final_stop(pub, lambda t: rclpy.spin_once(node, timeout_sec=t))
        node.destroy_node()
        rclpy.try_shutdown()
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
