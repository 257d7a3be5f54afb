"""The last command a teleoperation client sends: a zero Twist that must reach ``sim_node``.

A reliable publisher destroyed right after ``publish`` can take the message with it (in about one demo run
in eleven the zero never arrived and the catheter advanced until the node's watchdog fired). So the zero is
re-sent until every subscriber has acknowledged it (``wait_for_all_acked``) and, where the caller can see the
node's ``joint_states``, until the node also reports zero speed; both are bounded in time.

Zero speed alone does not prove delivery: when the node's subscription matches a new publisher late, the profile's
rate commands and the zero are still in flight while the node, never having moved, reports zero speed; a client
that then destroyed its publisher could leave the node with the last rate command and no zero (one CI run in 50).
The acknowledgement of the zero covers every earlier command too (reliable delivery is in order).
"""
from __future__ import annotations

import time

from geometry_msgs.msg import Twist
from rclpy.duration import Duration

__all__ = ["STOP_TIMEOUT", "send_final_stop"]

#: Wall-clock seconds a client spends making its final stop arrive before it gives up and says so.
STOP_TIMEOUT = 3.0
#: Interval (s) at which the zero is re-sent while waiting: a fifth of the node's default 0.5 s watchdog.
_RESEND_PERIOD = 0.1


def send_final_stop(publisher, spin_once, stopped=None, timeout: float = STOP_TIMEOUT) -> bool:
    """Publish a zero Twist on ``publisher`` until it is delivered; True when it was.

    Args:
        publisher: the ``cmd_vel`` publisher (reliable QoS).
        spin_once: callable(timeout_s) that runs the caller's callbacks for up to ``timeout_s`` (so that
            ``stopped`` can see new joint states).
        stopped: optional callable(sent_at) -> bool: True once the node has reported zero speed in a state
            received after wall time ``sent_at`` (``time.monotonic()``). Delivery means every matched
            subscriber acknowledged the zero and, with ``stopped``, that the node reported zero speed after that.
        timeout: wall-clock bound (s).
    """
    end = time.monotonic() + timeout
    while True:
        sent_at = time.monotonic()
        publisher.publish(Twist())
        acked = publisher.wait_for_all_acked(Duration(seconds=max(0.0, min(_RESEND_PERIOD, end - sent_at))))
        if stopped is None:
            if acked:
                return True
        elif acked:
            acked_at = time.monotonic()
            while time.monotonic() < min(end, sent_at + _RESEND_PERIOD):
                spin_once(0.01)
                if stopped(acked_at):
                    return True
        if time.monotonic() >= end:
            return False
