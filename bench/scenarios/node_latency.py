"""Command latency of sim_node: from a cmd_vel publish to the first joint state that reflects it."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time

import numpy as np

RATE = 100.0


def run(quick: bool = False) -> dict:
    """sim_node (default scene, 100 Hz, wall clock) in its own process; this process publishes cmd_vel
    changes at random phases of the tick and times the first ~/joint_states whose insertion rate equals
    the new command (DDS both ways, loopback)."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(110, 209)))
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    n_commands = 30 if quick else 200
    proc = subprocess.Popen([sys.executable, "-m", "catheter_sim_ros.sim_node", "--ros-args", "-p", f"rate:={RATE}",
                             "-p", "scene:=catheter_tube",
                             "-p", "vessel_mesh_samples:=20000"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node("catheter_bench_latency")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    lock = threading.Lock()
    joints: list[tuple[float, float]] = []          # (receive monotonic time, insertion rate)
    tip = [np.zeros(3)]

    def on_joint(msg):
        with lock:
            joints.append((time.monotonic(), msg.velocity[0]))

    def on_tip(msg):
        p = msg.pose.position
        tip[0] = np.array([p.x, p.y, p.z])

    node.create_subscription(JointState, "/catheter_sim/joint_states", on_joint, qos)
    node.create_subscription(PoseStamped, "/catheter_sim/tip_pose", on_tip, qos)
    pub = node.create_publisher(Twist, "/catheter_sim/cmd_vel", qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = False

    def spin():
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    latencies, t_samples, tips = [], [], []
    rng = random.Random(7)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not (pub.get_subscription_count() and len(joints) > 20):
            time.sleep(0.05)
        if not joints:
            raise RuntimeError("sim_node did not start")
        t0 = time.monotonic()
        for i in range(n_commands):
            # small alternating speeds keep the catheter near its start; distinct values make each
            # command recognisable in the joint states
            v = (1.0 if i % 2 == 0 else -1.0) * (0.001 + 1e-5 * (i % 50))
            time.sleep(0.05 + rng.random() / RATE)
            msg = Twist()
            msg.linear.x = v
            t_pub = time.monotonic()
            pub.publish(msg)
            deadline = t_pub + 2.0
            seen = None
            while time.monotonic() < deadline and seen is None:
                with lock:
                    for t, rate in reversed(joints):
                        if t <= t_pub:
                            break
                        if abs(rate - v) < 1e-9:
                            seen = t
                time.sleep(0.0005)
            if seen is None:
                latencies.append(float("nan"))
            else:
                with lock:
                    first = min(t for t, rate in joints if t > t_pub and abs(rate - v) < 1e-9)
                latencies.append(first - t_pub)
            t_samples.append(t_pub - t0)
            tips.append(tip[0].tolist())
        pub.publish(Twist())
    finally:
        stop = True
        thread.join(timeout=5)
        node.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    lat = np.array(latencies) * 1e3
    ok_lat = lat[np.isfinite(lat)]
    period = 1e3 / RATE
    med, p90, p99 = (np.percentile(ok_lat, q) for q in (50, 90, 99)) if ok_lat.size else (np.nan,) * 3
    print(f"{'commands':>9} {'seen':>5} {'median':>9} {'p90':>9} {'p99':>9} {'max':>9}   "
          f"(control period {period:g} ms)")
    print(f"{len(lat):9d} {ok_lat.size:5d} {med:8.2f}ms {p90:8.2f}ms {p99:8.2f}ms {ok_lat.max():8.2f}ms")
    hist, edges = np.histogram(ok_lat / period, bins=[0, 0.5, 1, 1.5, 2, 3, 5, 10, 1e9])
    print("distribution (control periods): " + ", ".join(
        f"[{edges[i]:g},{edges[i + 1]:g}): {hist[i]}" for i in range(len(hist)) if hist[i]))
    metrics = {"commands": len(lat), "reflected": int(ok_lat.size), "median_ms": float(med), "p90_ms": float(p90),
               "p99_ms": float(p99), "max_ms": float(ok_lat.max()), "median_periods": float(med / period),
               "p99_periods": float(p99 / period), "control_period_ms": period}
    passed = ok_lat.size == len(lat) and med <= 2 * period
    return {"scenario": "node_latency", "solver": "newton", "params": {"rate_hz": RATE, "scene": "catheter_tube"},
            "sim_time_s": float(t_samples[-1]) if t_samples else 0.0, "steps": len(lat),
            "samples": {"t": t_samples, "tip": tips, "latency_ms": lat.tolist()}, "metrics": metrics,
            "passed": bool(passed)}
