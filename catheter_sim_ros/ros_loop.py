"""What the executables with a 1 kHz loop thread share (ROS side): polled inputs and a main() that stops cleanly.

* :func:`take` takes a message from a subscription no executor waits on, so that a loop thread can poll its
  inputs itself: an executor wake per message (a device at 1 kHz) holds the GIL for a few tenths of a
  millisecond in rclpy, which cost a 1 kHz loop on a 2-core machine 1-3 ms of p99 jitter;
* :func:`run_node` is their ``main()``: ``--help``, SIGINT and SIGTERM taken as KeyboardInterrupt (rclpy's own
  handler would shut the context down before the node's ``stop()`` could send its last messages, and a shell
  starts background jobs with SIGINT ignored), a bounded spin, then ``stop()`` while the context is up.
"""
from __future__ import annotations

import signal
import sys
import threading

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

__all__ = ["take", "ignore", "run_node", "GIL_SWITCH_INTERVAL"]

#: Seconds a thread holds the GIL before another waiting thread may take it (5 ms by default): the loop
#: thread gets it back this soon once its sleep ends.
GIL_SWITCH_INTERVAL = 1e-4


def ignore(msg) -> None:
    """The callback of a polled subscription (never called: no executor waits on it)."""


def take(subscription):
    """The next message of a polled subscription, or None (the executor's own take)."""
    with subscription.handle:
        taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    return None if taken is None else taken[0]


def run_node(name: str, make_node, argv, help_text: str) -> int:
    """Run ``make_node()`` until Ctrl-C, SIGTERM or shutdown, then call its ``stop()``; exit status 0, or 2 (with
    the reason on stderr) when the node refuses its parameters; ``-h`` / ``--help`` prints ``help_text``."""
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    if "-h" in own or "--help" in own:
        print(help_text)
        return 0
    rclpy.init(args=[sys.argv[0] if sys.argv else name] + list(argv), signal_handler_options=SignalHandlerOptions.NO)
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    in_main_thread = threading.current_thread() is threading.main_thread()
    old_handlers = [(sig, signal.signal(sig, _raise_keyboard_interrupt)) for sig in (signal.SIGINT, signal.SIGTERM)] \
        if in_main_thread else []
    try:
        try:
            node = make_node()
        except (ValueError, ParameterException) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while rclpy.ok():
                # a bounded wait: the signal handler's KeyboardInterrupt is raised only between waits
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            node.stop()
            executor.shutdown()
            node.destroy_node()
        return 0
    finally:
        for sig, handler in old_handlers:
            signal.signal(sig, handler)
        rclpy.try_shutdown()


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt
