"""sim_node in its own process, driven and observed over DDS (loopback only, see conftest.py).

One node runs through the module (tests run in file order); its run log is checked at the end against
what the observer received live. Separate short-lived nodes cover start-up errors, SIGKILL and the
as-fast-as-possible clock.
"""
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from catheter_sim_ros.scene import scene_data
from catheter_sim_ros.sim_node import MAX_LAG
from msg_tools import convert
from msg_tools.bag import BagReader
from msg_tools.catheter_log import main as catheter_log_main
from msg_tools.catheter_log import RunLog, completeness, log_info, verify_log
from ros_harness import NODE, OUTPUTS, Observer, node_command, start_node, stop_node

RATE = 100.0
INITIAL = 0.005          # catheter_tube's initial inserted length (m)
FAST_MESH = "vessel_mesh_samples:=20000"
#: ~/skill_metrics' target in catheter_tube (no vessel graph: a point), 7 mm past the initial tip
TARGET = "0.012,0.0,0.0"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("node")
    log_path = tmp / "run"
    obs = Observer()
    proc = start_node(tmp, "start_paused:=true", f"rate:={RATE}", "cmd_timeout:=0.5", FAST_MESH,
                      f"target:={TARGET}", log_path=log_path)
    try:
        obs.wait_for(lambda: obs.counts["vessel_markers"] >= 1 and obs.cmd_vel.get_subscription_count() > 0
                     and obs.node.count_publishers(f"{NODE}/markers") > 0, 60.0, "sim_node to start")
        obs.wait_for(lambda: all(obs.node.count_publishers(f"{NODE}/{k}") > 0 for k in OUTPUTS), 10.0,
                     "all publishers")
        time.sleep(0.5)
        assert obs.call(obs.pause_client, SetBool.Request(data=False)).success
        obs.wait_for(lambda: len(obs.joints) > 5, 10.0, "joint states")
        yield dict(obs=obs, proc=proc, log_path=log_path, tmp=tmp)
    finally:
        if proc.poll() is None:
            stop_node(proc)
        obs.close()


def insertion(j):
    return j[2].position[0]


def _lag_drops(obs) -> int:
    """The largest ``lag_drops_total`` the node's solver status has reported so far."""
    with obs.lock:
        statuses = [s for d in obs.diagnostics for s in d.status if s.name.endswith("solver")]
    return max((int({kv.key: kv.value for kv in s.values}.get("lag_drops_total", 0)) for s in statuses), default=0)


def test_cmd_vel_advances_at_commanded_speed(run):
    obs = run["obs"]
    before = obs.wait_joint_after(time.monotonic())
    start = time.monotonic()
    while time.monotonic() - start < 2.0:          # 2 s of cmd_vel at 10 mm/s, re-sent at 20 Hz
        obs.twist(0.010)
        time.sleep(0.05)
    obs.twist(0.0)
    time.sleep(0.3)
    after = obs.wait_joint_after(time.monotonic())
    moved = insertion(after) - insertion(before)
    # the commanded speed holds in simulation time: the displacement is the reported insertion rate integrated
    # over the node's stamps (a lag the node drops on a CPU-starved machine shortens the simulated time, not
    # the speed; colcon's run of this test once saw 16.8 mm in 2 s of wall time)
    with obs.lock:
        seen = [j for j in obs.joints if before[1] <= j[1] <= after[1]]
    advancing = [abs(a[2].velocity[0] - 0.010) < 1e-9 for a in seen]
    commanded = sum((b[1] - a[1]) * 1e-9 for a, b, on in zip(seen, seen[1:], advancing) if on)
    assert abs(moved - 0.010 * commanded) <= 5e-4, (moved, commanded)
    # 2 s of wall time is at most 2 s of simulated time (a tick of slack), and less only by lag the node
    # dropped, and then says so: how much a CPU-starved machine drops is a benchmark's business, not a test's
    # (CI's colcon run once advanced 1.05 s here, its first seconds after start-up stalled by compilation)
    assert 0.0 < commanded <= 2.0 + 0.1, f"advanced for {commanded:.2f} s of simulation time"
    if commanded < 2.0 - MAX_LAG - 0.1:
        obs.wait_for(lambda: _lag_drops(obs) > 0, 3.0, "lag drops reported in /diagnostics")
    assert max(j[2].velocity[0] for j in seen) <= 0.010 + 1e-9
    assert after[2].velocity[0] == 0.0


def test_watchdog_zeroes_speed_after_cmd_timeout(run):
    obs = run["obs"]
    before = obs.wait_joint_after(time.monotonic())
    obs.twist(0.010)                                # one message, then silence
    time.sleep(0.5)
    # cmd_timeout counts simulated time, which a starved machine runs slower than the wall clock: wait for the
    # stop (within 10 s) rather than for a wall-clock interval
    obs.wait_for(lambda: obs.latest_joint()[2].velocity[0] == 0.0, 10.0, "the cmd_timeout stop")
    a = obs.wait_joint_after(time.monotonic())
    time.sleep(0.3)
    b = obs.wait_joint_after(time.monotonic())
    assert a[2].velocity[0] == 0.0 and insertion(a) == insertion(b)
    moved = insertion(b) - insertion(before)
    assert abs(moved - 0.010 * 0.5) <= 0.0011, f"moved {moved * 1e3:.2f} mm during the 0.5 s timeout"


def test_cmd_position_reached_at_speed_limits(run):
    obs = run["obs"]
    now = obs.wait_joint_after(time.monotonic())
    target = insertion(now) + 0.010
    t0 = time.monotonic()
    obs.cmd_position.publish(JointState(name=["insertion", "rotation"], position=[target, 1.0]))
    obs.wait_for(lambda: abs(insertion(obs.latest_joint()) - target) < 1e-12
                 and abs(obs.latest_joint()[2].position[1] - 1.0) < 1e-12, 5.0, "the position target")
    with obs.lock:
        moving = [j[2] for j in obs.joints if j[0] > t0 and j[2].velocity[0] != 0.0]
    assert moving, "no joint state while moving"
    speeds = np.array([m.velocity[0] for m in moving])
    # full-speed ticks run at the 20 mm/s limit exactly; only the last tick is shorter
    assert np.sum(np.isclose(speeds, 0.02, rtol=0, atol=1e-9)) >= len(speeds) - 1
    rot = np.array([m.velocity[1] for m in moving if m.velocity[1] != 0.0])
    assert np.sum(np.isclose(rot, math.pi, rtol=0, atol=1e-9)) >= len(rot) - 1
    # back to zero rotation so later tests start straight
    obs.cmd_position.publish(JointState(name=["rotation"], position=[0.0]))
    obs.wait_for(lambda: abs(obs.latest_joint()[2].position[1]) < 1e-12, 5.0, "rotation back to 0")


def test_every_output_topic_arrives_at_rate(run):
    # Every tick publishes every output once, so each topic's count over a window is RATE times the
    # simulated time that passed in it (from the joint states' stamps). The simulated time follows the wall
    # clock within MAX_LAG: after a slow tick the node takes the ticks that fell due at once, so a 3 s
    # window that opens on a lag sees up to MAX_LAG * RATE extra messages in wall time (CI once saw
    # 112.6 Hz), which is the pacing the node promises, not a fault.
    # A CPU-starved machine falls further behind than MAX_LAG and drops the lag: the window's simulated time
    # is then shorter by the drop, which the node reports in /diagnostics (how much it drops is a benchmark's
    # figure, not a test's).
    obs = run["obs"]
    time.sleep(0.2)
    drops = _lag_drops(obs)
    with obs.lock:
        start = {k: obs.counts[k] for k in OUTPUTS}
        stamp0 = obs.joints[-1][1]
    t0 = time.monotonic()
    time.sleep(3.0)
    with obs.lock:
        counts = {k: obs.counts[k] - start[k] for k in OUTPUTS}
        stamp1 = obs.joints[-1][1]
    elapsed = time.monotonic() - t0
    simulated = (stamp1 - stamp0) * 1e-9
    assert simulated - elapsed <= MAX_LAG + 2.0 / RATE, (simulated, elapsed)
    if elapsed - simulated > MAX_LAG + 2.0 / RATE:
        obs.wait_for(lambda: _lag_drops(obs) > drops, 3.0, "lag drops reported in /diagnostics")
    for key, n in counts.items():
        # a message of each topic may be in flight at either end of the window
        assert abs(n - RATE * simulated) <= 3, f"{key}: {n} messages in {simulated:.3f} s of simulated time"


def test_late_subscriber_gets_vessel_markers(run):
    from visualization_msgs.msg import MarkerArray

    from ros_harness import LATCHED
    obs = run["obs"]
    got = []
    sub = obs.create("subscription", MarkerArray, f"{NODE}/vessel_markers", got.append, LATCHED)
    try:
        obs.wait_for(lambda: len(got) == 1, 10.0, "latched vessel markers")
        marker = got[0].markers[0]
        assert marker.type == marker.TRIANGLE_LIST and len(marker.points) % 3 == 0 and len(marker.points) > 300
        assert marker.header.frame_id == "world"
    finally:
        obs.destroy("subscription", sub)


def test_bad_input_is_rejected_and_node_keeps_serving(run):
    obs = run["obs"]
    before = obs.wait_joint_after(time.monotonic())
    for value in (math.nan, math.inf, -math.inf, 1e9):
        obs.twist(value)
    obs.twist(0.0, math.nan)
    obs.cmd_position.publish(JointState(name=["insertion", "elbow"], position=[0.05, 1.0]))
    obs.cmd_position.publish(JointState(name=["insertion", "rotation"], position=[0.05]))
    obs.cmd_position.publish(JointState(name=["insertion"], position=[math.nan]))
    time.sleep(1.5)
    after = obs.wait_joint_after(time.monotonic())
    assert run["proc"].poll() is None, "sim_node died on bad input"
    assert insertion(after) == insertion(before) and after[2].velocity[0] == 0.0
    obs.wait_for(lambda: any(s.name.endswith("commands") and s.level == s.WARN
                             for d in obs.diagnostics[-3:] for s in d.status), 3.0, "a WARN diagnostics entry")
    with obs.lock:
        statuses = [s for d in obs.diagnostics for s in d.status if s.name.endswith("commands")]
    rejected = int({kv.key: kv.value for kv in statuses[-1].values}["rejected_total"])
    assert rejected >= 8
    # each rejection names its topic once ("rejected cmd_position: unknown joint name(s) ['elbow'] ...")
    last = {kv.key: kv.value for kv in statuses[-1].values}["last_rejection"]
    assert last.startswith(("cmd_vel: ", "cmd_position: ")) and last.count("cmd_position:") <= 1, last
    text = run["proc"].output_path.read_text()
    assert "rejected cmd_vel: insertion speed (linear.x): must be a finite number" in text, text[-3000:]
    assert "cmd_position: cmd_position" not in text
    solver = [s for d in obs.diagnostics for s in d.status if s.name.endswith("solver")][-1]
    values = {kv.key: kv.value for kv in solver.values}
    assert {"solver", "step_time_median_ms", "real_time_factor", "iterations", "residual", "converged"} <= set(values)
    assert values["converged"] == "True"


def _set_parameters(obs, **values):
    client = obs.create("client", SetParameters, f"{NODE}/set_parameters")
    try:
        params = []
        for name, v in values.items():
            if isinstance(v, float):
                pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
            else:
                pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
            params.append(Parameter(name=name, value=pv))
        return obs.call(client, SetParameters.Request(parameters=params)).results
    finally:
        obs.destroy("client", client)


def test_invalid_runtime_parameters_are_refused_with_reason(run):
    obs = run["obs"]
    (res,) = _set_parameters(obs, max_insertion_speed=-1.0)
    assert not res.successful and res.reason
    (res,) = _set_parameters(obs, rate=50.0)
    assert not res.successful and "read-only" in res.reason.lower()
    (res,) = _set_parameters(obs, output_points=1)
    assert not res.successful
    (res,) = _set_parameters(obs, output_points=20)
    assert res.successful
    got = []
    sub = obs.create("subscription", __import__("geometry_msgs.msg").msg.PoseArray, f"{NODE}/poses", got.append, 10)
    try:
        obs.wait_for(lambda: len(got) >= 2, 5.0, "poses")
        assert len(got[-1].poses) == 20
    finally:
        obs.destroy("subscription", sub)


def test_fluoroscopy_switched_on_at_run_time_publishes_images(run):
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image

    from msg_tools.convert import image_from_msg, stamp_ns
    obs = run["obs"]
    got, infos, c_arm, tips = [], [], [], []
    subs = [obs.create("subscription", Image, f"{NODE}/fluoroscopy", got.append, 10),
            obs.create("subscription", CameraInfo, f"{NODE}/fluoroscopy/camera_info", infos.append, 10),
            obs.create("subscription", PoseStamped, f"{NODE}/fluoroscopy/c_arm_pose", c_arm.append, 10),
            obs.create("subscription", PoseStamped, f"{NODE}/tip_pose", tips.append, 10)]
    try:
        switched_on = obs.latest_joint()[1]
        (res,) = _set_parameters(obs, fluoroscopy_rate=20.0)
        assert res.successful
        # into the tube's bend, where the catheter meets the wall (the skill metrics' contacts: see the score test)
        obs.cmd_position.publish(JointState(name=["insertion"], position=[0.035]))
        obs.wait_for(lambda: abs(insertion(obs.latest_joint()) - 0.035) < 1e-9, 10.0, "35 mm inserted")
        obs.wait_for(lambda: len(got) >= 3, 30.0, "fluoroscopy images")   # the view is built first (seconds)
        img = image_from_msg(got[-1])
        assert img.shape == (256, 256) and got[-1].header.frame_id == "c_arm"
        assert img.max() > img.min() + 50                     # vessel and catheter over the background
        # each image has its pinhole and the C-arm's pose at its stamp; the tip, projected with them, is drawn
        ns = stamp_ns(got[-1].header.stamp)
        obs.wait_for(lambda: any(stamp_ns(m.header.stamp) == ns for m in tips), 5.0, "the image's tip pose")
        info = next(m for m in infos if stamp_ns(m.header.stamp) == ns)
        pose = next(m for m in c_arm if stamp_ns(m.header.stamp) == ns)
        tip = next(m for m in tips if stamp_ns(m.header.stamp) == ns)
        assert info.header.frame_id == "c_arm" and (info.height, info.width) == (256, 256)
        assert pose.header.frame_id == "world"
        q = pose.pose.orientation
        x, y, z, w = q.x, q.y, q.z, q.w
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        origin = np.array([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z])
        p = tip.pose.position
        local = R.T @ (np.array([p.x, p.y, p.z]) - origin)
        col, row, depth = np.array(info.k).reshape(3, 3) @ local
        col, row = int(round(col / depth)), int(round(row / depth))
        assert 0 <= row < 256 and 0 <= col < 256
        # the radio-opaque tip marker (attenuation display: bright) stands out from the image's median
        assert img[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2].max() > np.median(img) + 50
        # on for a second of simulated time at least, which the score test finds in the skill metrics (a cheap view
        # is built and the 35 mm reached in less, and a node that drops lag while building runs slower than real time)
        obs.wait_for(lambda: obs.latest_joint()[1] - switched_on > 1.2e9, 20.0, "1.2 s of simulated time")
        (res,) = _set_parameters(obs, fluoroscopy_rate=-1.0)
        assert not res.successful and "fluoroscopy_rate" in res.reason
    finally:
        (res,) = _set_parameters(obs, fluoroscopy_rate=0.0)
        for sub in subs:
            obs.destroy("subscription", sub)
    assert res.successful
    n = len(got)
    time.sleep(0.5)
    assert len(got) <= n + 1                                  # off again (one may have been in flight)


def test_pause_stops_simulated_time(run):
    obs = run["obs"]
    assert obs.call(obs.pause_client, SetBool.Request(data=True)).success
    time.sleep(0.3)
    with obs.lock:
        n = len(obs.joints)
        last_stamp = obs.joints[-1][1]
    time.sleep(1.0)
    with obs.lock:
        assert len(obs.joints) == n, "joint states kept coming while paused"
    assert obs.call(obs.pause_client, SetBool.Request(data=False)).success
    resumed = obs.wait_joint_after(time.monotonic())
    # simulated time went on from where it stopped, not by the 1.3 s of wall time
    assert 0 < resumed[1] - last_stamp <= 0.2e9


def test_reset_restores_initial_state(run):
    obs = run["obs"]
    start = time.monotonic()
    while time.monotonic() - start < 0.5:
        obs.twist(0.02, 1.0)
        time.sleep(0.05)
    obs.twist(0.0)
    # topics and services are separate DDS entities with no ordering between them: wait until the
    # stop has been applied before asking for the reset
    obs.wait_for(lambda: obs.latest_joint()[2].velocity[0] == 0.0, 5.0, "the stop")
    moved = obs.wait_joint_after(time.monotonic())
    assert insertion(moved) > INITIAL + 0.005
    res = obs.call(obs.reset_client, Trigger.Request())
    assert res.success
    time.sleep(0.2)
    after = obs.wait_joint_after(time.monotonic())
    assert abs(insertion(after) - INITIAL) < 1e-12 and after[2].position[1] == 0.0
    assert after[2].velocity[0] == 0.0 and after[1] > moved[1]          # time keeps running forward


def test_teleop_script_plays_a_profile_in_simulated_time(run, tmp_path):
    obs = run["obs"]
    start = obs.wait_joint_after(time.monotonic())
    target = insertion(start) + 0.015
    profile = tmp_path / "p.yaml"
    profile.write_text("rate: 20\nsegments:\n  - {duration: 1.0, insertion_rate: 0.01}\n"
                       f"  - {{duration: 1.5, insertion: {target!r}, rotation: 0.5}}\n")
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "catheter_sim_ros.teleop_script", str(profile), "--wait", "20"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    end = obs.wait_joint_after(time.monotonic())
    assert abs(insertion(end) - target) < 1e-12 and abs(end[2].position[1] - 0.5) < 1e-12
    with obs.lock:
        after = [j for j in obs.joints if j[0] > t0]
    first = next(i for i, j in enumerate(after) if abs(j[2].velocity[0] - 0.01) < 1e-9)
    # the rate segment ends where position mode starts turning the catheter (a tick that fails to
    # converge reports zero speed, so the speed would not tell)
    last = next(i for i in range(first, len(after)) if after[i][2].position[1] != start[2].position[1])
    span = (after[last][1] - after[first][1]) * 1e-9
    # both edges lag by the command's trip (joint state to the script, command back to the node); the end
    # lags further when the first ticks of the turn fail to converge and hold the state. A loaded 2-core
    # CI machine showed 1.17 s, so the upper bound allows 0.3 s; a profile timed by wall clock on a node
    # slower than real time, or a segment cut short, still fails
    assert 0.9 <= span <= 1.3, f"rate segment lasted {span:.2f} s of simulated time"
    bad = tmp_path / "bad.yaml"
    bad.write_text("segments: [{duration: 1, insertion_rate: fast}]")
    res = subprocess.run([sys.executable, "-m", "catheter_sim_ros.teleop_script", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "insertion_rate" in res.stderr
    obs.cmd_position.publish(JointState(name=["rotation"], position=[0.0]))


def test_info_says_a_live_log_is_still_being_written(run):
    text = log_info(run["log_path"])
    assert "complete     NO: still being written (pid " in text, text


def test_sigterm_leaves_complete_log_matching_live_counts(run):
    obs, proc = run["obs"], run["proc"]
    # a last bit of motion so the log ends mid-run, with commands in flight
    for _ in range(10):
        obs.twist(0.005)
        time.sleep(0.05)
    assert obs.call(obs.pause_client, SetBool.Request(data=True)).success
    time.sleep(1.0)                                  # let every published message arrive
    rc = stop_node(proc, signal.SIGTERM)
    assert rc == 0, proc.output_path.read_text()
    reader = BagReader(run["log_path"])
    assert reader.complete, reader.error
    for key in list(OUTPUTS) + ["vessel_markers"]:
        topic = f"{NODE}/{key}"
        logged = reader.topics[topic]["count"]
        assert abs(logged - obs.counts[key]) <= 1, f"{topic}: {logged} logged, {obs.counts[key]} received live"
    # /diagnostics runs at 1 Hz from start-up (before the observer's subscription matched) and through
    # the pause to the shutdown, so the log holds a few more; every one received live must be in it,
    # and none logged between the first and the last live one may be missing
    with obs.lock:
        live = [convert.stamp_ns(m.header.stamp) for m in obs.diagnostics]
    logged = [m.log_time for m in reader.messages(["/diagnostics"])]
    # (a paused node repeats its stamp, so the first and the last live stamps may occur more often in the log)
    assert live and set(live) <= set(logged)
    assert [t for t in logged if live[0] < t < live[-1]] == [t for t in live if live[0] < t < live[-1]]
    assert all(logged.count(t) >= live.count(t) for t in (live[0], live[-1]))
    assert reader.topics[f"{NODE}/vessel_markers"]["qos"][0]["durability"] == "transient_local"
    assert reader.topics[f"{NODE}/cmd_vel"]["count"] > 60
    assert reader.topics[f"{NODE}/cmd_position"]["count"] >= 5


def test_log_opens_in_independent_readers(run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = run["log_path"]
    counts = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)            # every message decodes
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert counts == {t: i["count"] for t, i in BagReader(path).topics.items() if i["count"]}
    assert qos[f"{NODE}/vessel_markers"][0].durability.name == "TRANSIENT_LOCAL"
    n = 0
    with open(path / "run_0.mcap", "rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert r.get_header().profile == "ros2"
        for schema, channel, _msg, decoded in r.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
            n += 1
    assert n == sum(counts.values())


def test_verify_reproduces_the_run_and_catches_altered_states(run, tmp_path):
    res = verify_log(run["log_path"])
    assert res["ok"], res["message"]
    assert res["ticks"] > 500 and res["max_position_error"] <= 1e-9
    # alter one pose by 1 um and write the log again
    from msg_tools.bag import BagWriter, typestore
    src = BagReader(run["log_path"])
    altered = tmp_path / "altered"
    ts = typestore()
    poses_seen = 0
    with BagWriter(altered) as w:
        for name, data in src.metadata.items():
            w.add_metadata(name, data)
        for topic, info in src.topics.items():
            w.add_topic(topic, info["type"], info["qos"])
        for m in src.messages():
            data = m.data
            if m.topic == f"{NODE}/poses":
                poses_seen += 1
                if poses_seen == 300:
                    msg = m.decode()
                    msg.poses[-1].position.x += 1e-6
                    data = bytes(ts.serialize_cdr(msg, m.msgtype))
            w.write(m.topic, data, m.log_time, m.publish_time)
    bad = verify_log(altered)
    assert not bad["ok"] and abs(bad["max_position_error"] - 1e-6) < 1e-9
    assert catheter_log_main(["verify", str(altered)]) == 1
    assert catheter_log_main(["verify", str(run["log_path"])]) == 0


def test_score_from_the_log_matches_the_live_skill_metrics(run, capsys):
    """The node's ~/skill_metrics (computed live, tick by tick, since the last reset) and catheter_log score of the
    log up to the same time agree."""
    import json

    from msg_tools.catheter_log import score_log
    logged = [json.loads(m.decode().data) for m in BagReader(run["log_path"]).messages([f"{NODE}/skill_metrics"])]
    # the run's last metrics, the first with the run's largest wall force (an attempt that pushed into the tube's
    # bend) and the first with the most fluoroscopy time (switched on in the fluoroscopy test)
    pushed = max(logged, key=lambda m: m["max_wall_force"])
    imaged = max(logged, key=lambda m: m["fluoroscopy_time"])
    # the largest force depends on the path the earlier tests' wall-clock commands took (a starved machine
    # covers less simulated time with them): 2.6 mN on an idle machine, 0.66 mN once with two CPU burners
    assert pushed["max_wall_force"] > 1e-4 and pushed["wall_contacts"] >= 1 and imaged["fluoroscopy_time"] > 0.5
    for live in (logged[-1], pushed, imaged):
        scored = score_log(run["log_path"], target=TARGET, until=live["time"]).as_dict()
        assert set(scored) == set(live) - {"time"}
        for key, value in scored.items():
            if value != value:                                   # NaN from the log is null live
                assert live[key] is None, key
            else:
                # contact forces travel as float32 in ~/contacts; the node has them in double
                assert live[key] == pytest.approx(value, rel=1e-5, abs=1e-9), key
        assert live["tip_path_length"] > 0.005
    assert catheter_log_main(["score", str(run["log_path"]), "--target", "0.01,0,0"]) == 0
    assert "success                    yes" in capsys.readouterr().out
    assert catheter_log_main(["score", str(run["log_path"]), "--target", "ICA"]) == 2      # the tube's only branch
    assert "unknown branch 'ICA' (branches: tube)" in capsys.readouterr().err


def test_dataset_export_is_in_the_environments_spaces(run, tmp_path):
    from msg_tools.catheter_log import dataset_from_log, log_tables
    data = dataset_from_log(run["log_path"], target=TARGET)
    env, obs, actions = data["env"], data["observations"], data["actions"]
    n = actions.shape[0]
    assert n > 30 and actions.shape == (n, 1, 2) and set(obs) == set(env.observation_space.spaces)
    for i in range(n):
        assert env.observation_space.contains({k: v[i] for k, v in obs.items()}), i
        assert env.action_space.contains(actions[i]), i
    # the observed device pose is the logged joint state of that tick; the action the device's speed after it
    joints = log_tables(RunLog(run["log_path"]))["joints"][1]
    row = np.searchsorted(joints[:, 0], data["times"][5] - 1e-9)
    assert obs["device"][5, 0, 0] == pytest.approx(joints[row, 1], abs=1e-7)
    assert actions[5, 0, 0] == pytest.approx(np.mean(joints[row + 1:row + 11, 3]), abs=1e-6)
    assert obs["last_action"][6, 0, 0] == pytest.approx(actions[5, 0, 0], abs=1e-6)
    # the run was reset (the reset test): a new episode, starting from a zero last action
    assert data["episodes"].max() >= 1
    first = np.flatnonzero(np.diff(data["episodes"]))[0] + 1
    assert np.all(obs["last_action"][first] == 0.0)
    assert catheter_log_main(["export", str(run["log_path"]), "-o", str(tmp_path / "demos"), "--format", "dataset",
                              "--target", TARGET]) == 0
    saved = np.load(tmp_path / "demos.npz")
    assert np.array_equal(saved["actions"], actions) and "observation_space" in str(saved["spaces_yaml"])
    assert catheter_log_main(["export", str(run["log_path"]), "-o", str(tmp_path / "x"), "--format",
                              "dataset"]) == 2                              # no target


def test_export_and_plot(run, tmp_path):
    out = tmp_path / "csv"
    assert catheter_log_main(["export", str(run["log_path"]), "-o", str(out)]) == 0
    tip = np.loadtxt(out / "tip.csv", delimiter=",", skiprows=1)
    reader = BagReader(run["log_path"])
    info = yaml.safe_load((out / "export.yaml").read_text())
    # run time: seconds since the node's origin (the wall time it started at), which export.yaml gives
    origin = int(reader.metadata["catheter_sim"]["origin_ns"])
    assert info["time"]["origin_ns"] == origin and origin > 10**18
    assert 0.0 <= tip[0, 0] < 60.0 and abs(tip[0, 0] - (reader.start_time - origin) * 1e-9) < 1.0
    assert info["legends"]["commands.kind"] == {0: "cmd_vel", 1: "cmd_position"}
    assert [c["name"] for c in info["tables"]["joints"]["columns"]][:3] == ["t", "insertion", "rotation"]
    assert all("unit" in c for t in info["tables"].values() for c in t["columns"])
    assert tip.shape == (reader.topics[f"{NODE}/tip_pose"]["count"], 4) and np.all(np.diff(tip[:, 0]) > 0)
    cmds = np.loadtxt(out / "commands.csv", delimiter=",", skiprows=1)
    assert cmds.shape[0] == reader.topics[f"{NODE}/cmd_vel"]["count"] + reader.topics[f"{NODE}/cmd_position"]["count"]
    contacts = np.loadtxt(out / "contacts.csv", delimiter=",", skiprows=1, ndmin=2)
    assert contacts.shape[1] == 8
    npz = tmp_path / "run.npz"
    assert catheter_log_main(["export", str(run["log_path"]), "-o", str(npz), "--format", "npz"]) == 0
    data = np.load(npz)
    assert yaml.safe_load(str(data["export_yaml"]))["time"]["origin_ns"] == origin
    assert np.array_equal(data["tip"], tip) and list(data["joints_columns"])[:3] == ["t", "insertion", "rotation"]
    png = tmp_path / "run.png"
    assert catheter_log_main(["plot", str(run["log_path"]), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert catheter_log_main(["info", str(tmp_path / "missing")]) == 2


def test_replay_republishes_with_recorded_timing_and_qos(run, tmp_path):
    from visualization_msgs.msg import MarkerArray

    from ros_harness import LATCHED
    obs = Observer("catheter_test_replay")
    try:
        reader = BagReader(run["log_path"])
        n_poses = reader.topics[f"{NODE}/poses"]["count"]
        duration = (reader.end_time - reader.start_time) * 1e-9
        # the live rate (100 poses/s): at 2x a Python subscriber short of CPU lost 20 % of them, which
        # reliable KEEP_LAST 10 allows
        rate = 1.0
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "msg_tools.catheter_log", "replay", str(run["log_path"]),
                               "--rate", str(rate), "--topics", f"{NODE}/poses", f"{NODE}/vessel_markers"],
                              capture_output=True, text=True, timeout=120)
        elapsed = time.monotonic() - t0
        assert proc.returncode == 0, proc.stderr
        assert elapsed >= duration / rate                       # paced, not dumped
        time.sleep(0.5)
        # every message is published (the replay's own count) ...
        n_markers = reader.topics[f"{NODE}/vessel_markers"]["count"]
        assert f"published {n_poses + n_markers} messages" in proc.stdout, proc.stdout
        # ... and reaches a subscriber in the same process as the other node tests: reliable KEEP_LAST 10 (the
        # recorded QoS) lets a reader short of CPU on this 2-core VM lose some (7 % in one run of four)
        assert 0.85 * n_poses <= obs.counts["poses"] <= n_poses + 1, (obs.counts["poses"], n_poses)
        assert obs.counts["joint_states"] == 0                    # --topics left it out
        assert obs.counts["vessel_markers"] == 1
        # the vessel was replayed latched: a subscriber that joins after the replay is over... cannot
        # get it (the replay process is gone), so check a late joiner during a second, looping replay
        looping = subprocess.Popen([sys.executable, "-m", "msg_tools.catheter_log", "replay", str(run["log_path"]),
                                    "--rate", "4", "--loop", "--topics", f"{NODE}/vessel_markers"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(3.0)
            got = []
            sub = obs.create("subscription", MarkerArray, f"{NODE}/vessel_markers", got.append, LATCHED)
            obs.wait_for(lambda: len(got) >= 1, 10.0, "latched vessel markers from the replay")
            obs.destroy("subscription", sub)
        finally:
            looping.send_signal(signal.SIGINT)
            looping.wait(timeout=20)
    finally:
        obs.close()


# -- separate nodes ----------------------------------------------------------------------------------

def _run_to_exit(*params, timeout=60.0):
    return subprocess.run(node_command(*params, FAST_MESH), capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("param, word", [("rate:=-5.0", "rate"), ("rate:=fast", "rate"),
                                         ("solver:=euler", "solver"), ("scene:=no_such_scene", "scene"),
                                         ("world_frame:=/bad frame", "world_frame")])
def test_invalid_start_parameters_exit_nonzero_with_message(param, word):
    res = _run_to_exit(param)
    assert res.returncode != 0
    assert word in res.stderr, res.stderr


def test_help_prints_the_parameters_and_exits():
    res = subprocess.run([sys.executable, "-m", "catheter_sim_ros.sim_node", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.startswith("usage: sim_node")
    assert "rate                 default 100.0 [1, 1000]; read-only" in res.stdout
    assert "max_insertion_speed" in res.stdout and "settable at run time" in res.stdout


def test_integer_for_a_float_parameter_is_accepted_and_a_misspelt_name_is_named(tmp_path):
    from ros_harness import RELIABLE

    log_path = tmp_path / "int_rate"
    obs = Observer("catheter_test_int")
    ticks = []
    obs.create("subscription", JointState, "/catheter_sim_int/joint_states", ticks.append, RELIABLE)
    proc = subprocess.Popen(node_command("rate:=50", "scen:=helix_tube", FAST_MESH, log_path=log_path) +
                            ["-r", "__node:=catheter_sim_int"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        # Ctrl-C once it ticks (the set-up takes 2 s on an idle machine, longer on a busy one)
        obs.wait_for(lambda: len(ticks) > 20 or proc.poll() is not None, 60.0, "the renamed node's joint states")
    finally:
        stop_node(proc, signal.SIGINT)
        obs.close()
    out = proc.stdout.read()
    assert proc.returncode == 0, out
    assert "unknown parameter 'scen' ignored; did you mean 'scene'?" in out, out
    reader = BagReader(log_path)
    assert yaml.safe_load(reader.metadata["catheter_sim"]["parameters"])["rate"] == 50.0
    stamps = [m.log_time for m in reader.messages(["/catheter_sim_int/joint_states"])]
    assert len(stamps) > 10 and set(np.diff(stamps)) == {20_000_000}      # 50 Hz ticks


def test_ctrl_c_during_start_up_exits_cleanly_and_keeps_a_readable_log(tmp_path):
    """SIGINT while the scene is being set up (after the log is opened, before the first tick): exit status
    0, no traceback, a finished (not truncated) log file."""
    log_path = tmp_path / "interrupted"
    proc = subprocess.Popen(node_command(FAST_MESH, log_path=log_path), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        while "loading the solver's compiled kernels" not in line and proc.poll() is None:
            line = proc.stdout.readline()
    finally:
        stop_node(proc, signal.SIGINT)
    out = line + proc.stdout.read()
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "interrupted during start-up" in out, out
    reader = BagReader(log_path)
    assert reader.complete, reader.error


def test_existing_or_unwritable_log_path_is_refused(tmp_path):
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("precious")
    res = _run_to_exit(f"log_path:={existing}")
    assert res.returncode != 0 and "already exists" in res.stderr
    assert [p.name for p in existing.iterdir()] == ["keep.txt"] and (existing / "keep.txt").read_text() == "precious"
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    res = _run_to_exit(f"log_path:={blocker / 'run'}")
    assert res.returncode != 0 and "log_path" in res.stderr
    assert blocker.is_file()


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    obs = Observer("catheter_test_kill")
    log_path = tmp_path / "killed"
    proc = start_node(tmp_path, FAST_MESH, log_path=log_path)
    try:
        obs.wait_for(lambda: len(obs.joints) > 250, 60.0, "2.5 s of joint states")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        last_live = obs.joints[-1][1]
    finally:
        if proc.poll() is None:
            proc.kill()
        obs.close()
    reader = BagReader(log_path)
    assert not reader.complete
    assert completeness(reader).startswith("NO: truncated - the writer stopped without finishing the file")
    assert reader.error and not reader.error.endswith(": ")         # a reason, not an empty 'EndOfFile:'
    joints = list(reader.messages([f"{NODE}/joint_states"]))
    assert joints, "nothing readable after SIGKILL"
    last_logged = joints[-1].decode().header.stamp
    lost = (last_live - (last_logged.sec * 10**9 + last_logged.nanosec)) * 1e-9
    assert lost <= 1.0 + 0.1, f"{lost:.2f} s of states lost"
    assert verify_log(log_path)["ok"]            # what was kept is still a faithful, re-playable run


def test_own_clock_runs_faster_than_real_time(tmp_path):
    obs = Observer("catheter_test_clock")
    proc = start_node(tmp_path, FAST_MESH, "realtime:=false")
    try:
        obs.wait_for(lambda: len(obs.clock_ns) > 10, 60.0, "/clock")
        # past its first second (the previous test's node may still be shutting down beside it), over 2 s: alone
        # it runs at 1.8-2.8 times real time on the 2-core VM; the suite once measured 0.91 over its first second
        time.sleep(1.0)
        t0, c0 = time.monotonic(), obs.clock_ns[-1]
        time.sleep(2.0)
        with obs.lock:
            c1 = obs.clock_ns[-1]
            stamps = [j[1] for j in obs.joints[-20:]]
        assert (c1 - c0) * 1e-9 > 1.0 * (time.monotonic() - t0), "own clock is not faster than the wall clock"
        assert stamps[0] < 10**12               # stamps on the simulation clock start at 0
        assert np.all(np.diff(stamps) > 0)
    finally:
        stop_node(proc)
        obs.close()


def test_a_fold_is_reported_as_relaxing_not_as_failed(tmp_path):
    """The curved tube with lumen contact, SiLU and a tight work budget (tick_work: 24) meets a fold at 28.1 mm: the
    node spreads it over several ticks and says so in /diagnostics (``relaxing_steps``, level OK), without
    counting failed steps or warning."""
    scene = scene_data("catheter_tube")
    scene["contact"]["surface"] = "catheter"
    scene["contact"]["law"] = "silu"              # the fold is the SiLU's (the scene's softplus has none here)
    scene["solver"]["tick_work"] = 24
    scene["insertion"]["initial_length"] = 0.027
    path = tmp_path / "fold.yaml"
    path.write_text(yaml.safe_dump(scene))
    obs = Observer("catheter_test_fold")
    proc = start_node(tmp_path, FAST_MESH, f"scene:={path}")
    try:
        obs.wait_for(lambda: obs.cmd_vel.get_subscription_count() > 0 and len(obs.joints) > 5, 60.0, "sim_node")

        # 10 mm/s: the fold is 1.1 mm away, yet one fresh-clone CI run saw no report in 20 s (cause not found; a
        # fresh install compiles its kernels on first use); the loop ends as soon as the fold is reported
        found, end = None, time.monotonic() + 60.0
        while found is None and time.monotonic() < end:
            obs.twist(0.010)
            time.sleep(0.05)
            with obs.lock:
                statuses = [s for d in obs.diagnostics for s in d.status if s.name.endswith("solver")]
            found = next((s for s in statuses if int({kv.key: kv.value for kv in s.values}.get(
                "relaxing_steps", 0)) > 0), None)
        obs.twist(0.0)
        assert found is not None, "no solver status with relaxing steps in 60 s"
        values = {kv.key: kv.value for kv in found.values}
        assert found.level == found.OK and "relaxing through a fold" in found.message, found.message
        assert values["failed_steps_total"] == "0" and values["drive_slipping_steps"] == "0"
    finally:
        stop_node(proc)
        obs.close()
    assert "did not converge" not in proc.output_path.read_text()


def test_coaxial_instruments_are_commanded_and_published_each_on_their_own_and_verified(tmp_path):
    """A microcatheter over a wire in the curved tube: the wire's own ~/wire/cmd_vel advances it and not the
    catheter, a cmd_position joint ``wire_rotation`` turns it alone, ~/joint_states carries both instruments'
    joints, ~/wire/base_wrench and per-instrument markers arrive, bad names and NaN are rejected while the node
    serves on, and the log re-simulates exactly."""
    from geometry_msgs.msg import Twist, Vector3, WrenchStamped
    from visualization_msgs.msg import MarkerArray

    from ros_harness import RELIABLE

    scene = scene_data("catheter_tube")
    del scene["catheter"]
    scene["instruments"] = [
        {"name": "catheter", "preset": "microcatheter_2_4fr", "length": 0.12, "initial_length": 0.01},
        {"name": "wire", "preset": "guidewire_0014", "length": 0.2, "initial_length": 0.005}]
    path = tmp_path / "coaxial.yaml"
    path.write_text(yaml.safe_dump(scene))
    log_path = tmp_path / "coaxial_run"
    obs = Observer("catheter_test_coaxial")
    wrenches, markers = [], []
    obs.create("subscription", WrenchStamped, f"{NODE}/wire/base_wrench", wrenches.append, RELIABLE)
    obs.create("subscription", MarkerArray, f"{NODE}/markers", markers.append, RELIABLE)
    wire_cmd = obs.create("publisher", Twist, f"{NODE}/wire/cmd_vel", 10)
    proc = start_node(tmp_path, FAST_MESH, f"scene:={path}", log_path=log_path)
    try:
        obs.wait_for(lambda: wire_cmd.get_subscription_count() > 0 and len(obs.joints) > 5, 60.0, "sim_node")
        first = obs.latest_joint()[2]
        assert list(first.name) == ["catheter_insertion", "catheter_rotation", "wire_insertion", "wire_rotation"]
        assert first.position[0] == pytest.approx(0.01) and first.position[2] == pytest.approx(0.005)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            wire_cmd.publish(Twist(linear=Vector3(x=0.01)))
            time.sleep(0.05)
        # cmd_timeout (0.5 s) counts simulated time, which a loaded CI machine runs slower than the wall clock
        # (0.8 s of wall time after the last command was not enough there): wait for the stop itself
        obs.wait_for(lambda: obs.latest_joint()[2].velocity[2] == 0.0, 10.0, "the wire's cmd_timeout stop")
        j = obs.wait_joint_after(time.monotonic())[2]
        assert j.position[0] == pytest.approx(0.01) and j.velocity[2] == 0.0
        # 1 s of commands at 10 mm/s, then up to cmd_timeout (0.5 s): at most 16.5 mm. The advance itself is wall
        # time times the node's real-time factor, which a loaded CI machine took to 0.86 (8.6 mm): the lower bound
        # only says the wire moved, the upper that it stopped
        assert 0.005 + 0.003 < j.position[2] < 0.005 + 0.0165
        obs.cmd_position.publish(JointState(name=["wire_rotation"], position=[0.5]))
        obs.wait_for(lambda: abs(obs.latest_joint()[2].position[3] - 0.5) < 1e-9, 10.0, "the wire turned")
        j = obs.latest_joint()[2]
        assert j.position[1] == 0.0 and j.position[0] == pytest.approx(0.01)
        # bad input: unknown instrument joint, NaN on an instrument's cmd_vel; the node serves on
        obs.cmd_position.publish(JointState(name=["guide_insertion"], position=[0.05]))
        time.sleep(1.1)                              # rejections are logged at most once a second
        bad = Twist()
        bad.linear.x = math.nan
        wire_cmd.publish(bad)
        time.sleep(0.5)
        assert proc.poll() is None
        text = proc.output_path.read_text()
        assert "unknown joint name(s) ['guide_insertion']" in text and "wire_insertion" in text, text[-2000:]
        assert "rejected wire/cmd_vel: insertion speed (linear.x): must be a finite number" in text
        assert wrenches and markers
        namespaces = {m.ns for m in markers[-1].markers}
        assert {"instrument/catheter", "instrument/wire", "instrument_tip/wire"} <= namespaces
    finally:
        stop_node(proc)
        obs.close()
    result = verify_log(log_path)
    assert result["ok"] and result["ticks"] > 100, result["message"]


def test_dynamic_solver_moves_the_tip_publishes_everything_and_verifies(tmp_path):
    """``solver:=dynamic`` (the free-free rod of ch. 4, pushed by a hand on its hub): cmd_vel insertion moves the
    tip, every topic publishes, the node runs on its own clock with the real-time factor in /diagnostics, and the
    log replays to 1e-9 m."""
    log_path = tmp_path / "dynamic_run"
    obs = Observer("catheter_test_dynamic")
    proc = start_node(tmp_path, FAST_MESH, "solver:=dynamic", log_path=log_path)
    try:
        obs.wait_for(lambda: obs.cmd_vel.get_subscription_count() > 0 and len(obs.joints) > 5, 90.0, "sim_node")
        with obs.lock:
            before = obs.joints[-1][2].position[0]
        obs.wait_for(lambda: len(obs.clock_ns) > 2, 10.0, "/clock")
        obs.drive(0.01, 4.0)
        obs.twist(0.0)
        obs.wait_for(lambda: any(s.name.endswith("solver") for d in obs.diagnostics for s in d.status), 10.0,
                     "diagnostics")
        with obs.lock:
            after = obs.joints[-1][2].position[0]
            counts = dict(obs.counts)
            statuses = [s for d in obs.diagnostics for s in d.status if s.name.endswith("solver")]
        assert after > before + 1e-3, (before, after)
        assert all(counts[k] > 0 for k in OUTPUTS), counts
        values = {kv.key: kv.value for kv in statuses[-1].values}
        assert values["solver"] == "dynamic" and float(values["real_time_factor"]) > 0
        assert values["failed_steps_total"] == "0", statuses[-1].message
    finally:
        stop_node(proc)
        obs.close()
    res = verify_log(log_path)
    assert res["ok"], res["message"]
    assert res["max_position_error"] <= 1e-9


def test_dynamic_solver_reports_a_step_that_fails_and_keeps_serving(tmp_path):
    """A dynamic step that cannot converge (one Newton iteration allowed) is reported in /diagnostics as a
    warning, and the node keeps publishing."""
    scene = scene_data("catheter_tube")
    scene["solver"] = {"name": "dynamic", "max_iterations": 1, "tolerance": 1e-12}
    path = tmp_path / "dynamic_fail.yaml"
    path.write_text(yaml.safe_dump(scene))
    obs = Observer("catheter_test_dynamic_fail")
    proc = start_node(tmp_path, FAST_MESH, f"scene:={path}")
    try:
        obs.wait_for(lambda: obs.cmd_vel.get_subscription_count() > 0 and len(obs.joints) > 2, 90.0, "sim_node")
        obs.drive(0.01, 3.0)

        def warned():
            with obs.lock:
                return [s for d in obs.diagnostics for s in d.status
                        if s.name.endswith("solver") and int({kv.key: kv.value for kv in s.values}.get(
                            "failed_steps_total", 0)) > 0]
        obs.wait_for(lambda: bool(warned()), 15.0, "a failed step in /diagnostics")
        status = warned()[-1]
        assert status.level == status.WARN and "did not converge" in status.message
        n = len(obs.joints)
        obs.wait_for(lambda: len(obs.joints) > n + 2, 10.0, "joint states after the failure")
        assert proc.poll() is None
    finally:
        stop_node(proc)
        obs.close()
