"""haptic_bridge in its own process between a fake simulation and a fake device (this process, over loopback DDS),
and sim_node's stiffness topics."""
import json
import math
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState

from msg_tools import convert
from msg_tools.catheter_log import RunLog, verify_log
from ros_harness import NODE, RELIABLE, Observer, start_node, stop_node

FORCE_SCALE = 10.0
STALE_AFTER = 0.05
#: The fake simulation's state: device pose, base wrench (N, N m), stiffness d/dL (N/m) and d/dtheta.
U = (0.05, 0.3)
WRENCH = (-0.02, 0.001, 0.0, 0.0004, 0.0, 0.0)
K_INSERTION = (-2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
K_ROTATION = (0.0, 0.0, 0.0, -0.001, 0.0, 0.0)


def _wrench(values, ns, frame="world"):
    return convert.wrench_stamped(np.asarray(values, dtype=float), frame, ns)


class FakeSimulation:
    """Publishes sim_node's state topics at 100 Hz from a thread until ``stop``."""

    def __init__(self, obs):
        node = obs.node
        self.pubs = {k: obs.create("publisher", t, f"{NODE}/{k}", RELIABLE)
                     for k, t in (("joint_states", JointState), ("base_wrench", WrenchStamped),
                                  ("base_stiffness/insertion", WrenchStamped),
                                  ("base_stiffness/rotation", WrenchStamped))}
        self.node = node
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while self.running:
            ns = time.time_ns()
            js = JointState()
            js.header = convert.header("", ns)
            js.name = ["insertion", "rotation"]
            js.position = list(U)
            self.pubs["joint_states"].publish(js)
            self.pubs["base_wrench"].publish(_wrench(WRENCH, ns))
            self.pubs["base_stiffness/insertion"].publish(_wrench(K_INSERTION, ns))
            self.pubs["base_stiffness/rotation"].publish(_wrench(K_ROTATION, ns))
            time.sleep(0.01)

    def stop(self):
        self.running = False
        self.thread.join(timeout=2)


@pytest.fixture
def bridge(tmp_path):
    obs = Observer("haptic_test_observer")
    forces, commands = [], []
    lock = threading.Lock()

    def on_force(msg):
        with lock:
            forces.append((time.monotonic(), msg.wrench.force.x, msg.wrench.torque.x))

    def on_command(msg):
        with lock:
            commands.append((time.monotonic(), list(msg.name), list(msg.position)))
    obs.create("subscription", WrenchStamped, "/arm/servo_cf", on_force, RELIABLE)
    obs.create("subscription", JointState, f"{NODE}/cmd_position", on_command, RELIABLE)
    device = obs.create("publisher", PoseStamped, "/arm/measured_cp", RELIABLE)
    stats = tmp_path / "stats.json"
    out = open(tmp_path / "bridge.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "catheter_sim_ros.haptic_bridge", "--ros-args",
                             "-p", f"force_scale:={FORCE_SCALE}", "-p", f"stale_after:={STALE_AFTER}",
                             "-p", "insertion_scale:=0.5", "-p", f"stats_path:={stats}"],
                            stdout=out, stderr=subprocess.STDOUT)
    try:
        obs.wait_for(lambda: len(forces) > 50 and device.get_subscription_count() > 0, 30.0, "the bridge")
        yield dict(obs=obs, forces=forces, commands=commands, lock=lock, device=device, proc=proc, stats=stats,
                   log=tmp_path / "bridge.log")
    finally:
        if proc.poll() is None:
            proc.kill()
        obs.close()


def _pose(x, angle=0.0):
    msg = PoseStamped()
    msg.header = convert.header("haptic_device", time.time_ns())
    msg.pose.position.x = float(x)
    msg.pose.orientation.x = math.sin(0.5 * angle)
    msg.pose.orientation.w = math.cos(0.5 * angle)
    return msg


def test_bridge_renders_the_local_model_maps_the_device_and_releases_the_device(bridge):
    obs, forces, commands, lock = bridge["obs"], bridge["forces"], bridge["commands"], bridge["lock"]
    with lock:
        assert all(f == 0.0 and t == 0.0 for _, f, t in forces)          # no simulation yet: no force
    sim = FakeSimulation(obs)
    try:
        device = bridge["device"]
        for _ in range(20):                                             # at rest: engages at the catheter's pose
            device.publish(_pose(0.1))
            time.sleep(0.005)
        # the bridge discovers the new simulation's publishers (DDS: 0.1 s to over a second on a loaded machine)
        # and ramps the force in; from then on it renders F_k
        rest_force = FORCE_SCALE * WRENCH[0]
        obs.wait_for(lambda: forces and forces[-1][1] == pytest.approx(rest_force, rel=1e-9), 10.0,
                     "the bridge to render the simulation's force")
        t_rest = time.monotonic()
        time.sleep(0.1)
        with lock:
            rest = [f for t, f, _ in forces if t > t_rest]
        # F_k along the insertion direction, scaled (the device is where the catheter is: no model term). On a loaded
        # machine the fake simulation's 100 Hz thread can miss two ticks, and the bridge then rightly fades the
        # force towards zero for a moment (stale state): such samples may lie between 0 and F_k, never beyond it
        exact = np.isclose(rest, rest_force, rtol=1e-9)
        assert rest and exact.mean() >= 0.8, rest[:5]
        assert all(0.0 <= f / rest_force <= 1.0 + 1e-9 for f in rest), [f for f in rest if not 0 <= f / rest_force]
        for i in range(1, 41):                                          # 4 mm of device: 2 mm of catheter
            device.publish(_pose(0.1 + 1e-4 * i))
            time.sleep(0.005)
        obs.wait_for(lambda: commands and abs(commands[-1][2][0] - (U[0] + 0.002)) < 1e-9, 5.0, "the command")
        assert commands[-1][1] == ["insertion", "rotation"] and commands[-1][2][1] == pytest.approx(U[1])
        time.sleep(0.1)
        t_moved = time.monotonic()
        time.sleep(0.1)
        with lock:
            moved = [f for t, f, _ in forces if t > t_moved]
        # the local model at the catheter's expected pose: one tick of travel at 0.02 m/s toward the target
        low = FORCE_SCALE * (WRENCH[0] + K_INSERTION[0] * 0.02 * 0.01)
        modelled = [low - 1e-9 <= f <= rest_force + 1e-9 for f in moved]
        # as at rest, a stale moment on a loaded machine fades the force towards zero, never beyond the model
        assert moved and np.mean(modelled) >= 0.8 and min(moved) < rest_force - 1e-6, moved[:5]
        assert all(ok or 0.0 <= f / rest_force <= 1.0 + 1e-9 for ok, f in zip(modelled, moved)), moved
        # bad readings move nothing
        n_commands = len(commands)
        for bad in (_pose(float("nan")), _pose(0.1 + 5.0)):
            device.publish(bad)
            time.sleep(0.05)                  # the bridge renders the newest sample only
        time.sleep(0.2)
        assert len(commands) == n_commands
        # a stale simulation: zero force soon after stale_after
        sim.stop()
        t_stop = time.monotonic()
        # a zero rendered after the stop (on a loaded machine a stale moment may already have faded it to zero
        # just before, and a wait on any zero would then return before the first one after the stop is in)
        obs.wait_for(lambda: forces[-1][0] > t_stop and forces[-1][1] == 0.0, 2.0, "zero force")
        with lock:
            first_zero = next(t for t, f, _ in forces if t > t_stop and f == 0.0)
        assert first_zero - t_stop <= STALE_AFTER + 0.1
    finally:
        sim.stop()
    # shutdown: the device is released with a zero force
    bridge["proc"].send_signal(signal.SIGINT)
    assert bridge["proc"].wait(timeout=10) == 0
    time.sleep(0.2)
    with lock:
        assert forces[-1][1:] == (0.0, 0.0)
    stats = json.loads(bridge["stats"].read_text())
    # the loop is paced at 1 kHz: its median period, which a few stalls of a loaded machine do not move (its mean
    # rate, 782 Hz in one CI run against the usual ~1,000, is the haptic_loop bench's business, not a test's)
    assert stats["rejected"] == 2 and stats["states"] > 20 and 0.9 <= stats["period_median_ms"] <= 1.2, stats
    # the stale simulation's zero force went out within 3 ms of the deadline (the bridge's own clock)
    assert stats["stale_spells"] >= 1 and stats["stale_zero_latency_max_ms"] <= 3.0
    assert "device reading rejected" in bridge["log"].read_text()


def test_bridge_refuses_bad_parameters():
    out = subprocess.run([sys.executable, "-m", "catheter_sim_ros.haptic_bridge", "--ros-args", "-p",
                          "device_source:=cartesian"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "source: must be one of pose, joint" in out.stderr
    out = subprocess.run([sys.executable, "-m", "catheter_sim_ros.haptic_bridge", "--ros-args", "-p",
                          "max_force:=-1.0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "max_force" in out.stderr and "range" in out.stderr


def test_sim_node_publishes_the_stiffness_stamped_like_the_state(tmp_path):
    obs = Observer("stiffness_observer")
    got = {"base_wrench": [], "base_stiffness/insertion": [], "base_stiffness/rotation": []}

    def keep(key):
        return lambda msg: got[key].append(convert.stamp_ns(msg.header.stamp))
    for key in got:
        obs.create("subscription", WrenchStamped, f"{NODE}/{key}", keep(key), RELIABLE)
    log_path = tmp_path / "run"
    proc = start_node(tmp_path, "vessel_mesh_samples:=20000", log_path=log_path)
    try:
        obs.wait_for(lambda: len(got["base_stiffness/rotation"]) > 20, 60.0, "the stiffness")
        obs.twist(0.01)                               # the stiffness' work does not change the states
        time.sleep(1.0)
        stamps = set(got["base_wrench"])
        assert set(got["base_stiffness/insertion"][:-2]) <= stamps and set(got["base_stiffness/rotation"][:-2]) \
            <= stamps
    finally:
        stop_node(proc)
        obs.close()
    # the run log holds the stiffness beside the states, and re-simulates exactly
    log = RunLog(log_path)
    topic = log.topics["base_stiffness_insertion"]
    assert topic == f"{NODE}/base_stiffness/insertion" and sum(1 for _ in log.reader.messages([topic])) > 20
    result = verify_log(log_path)
    assert result["ok"] and result["max_position_error"] == 0.0, result["message"]
