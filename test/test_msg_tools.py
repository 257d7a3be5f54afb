"""msg_tools without a ROS graph: conversions, the run-log writer/reader, and the command logic."""
import math

import numpy as np
import pytest
import yaml
from rclpy.serialization import serialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState

from catheter_sim_ros import Simulation
from catheter_sim_ros.profile import load_profile, profile_from_dict
from catheter_sim_ros.session import REJECT_FACTOR, CommandError, Limits, Session
from catheter_sim_ros.teleop_keyboard import command_for_key
from msg_tools import convert
from msg_tools.bag import LATCHED, BagReader, BagWriter, exact_cdr, qos_profile, typestore


@pytest.fixture(scope="module")
def state():
    sim = Simulation.from_yaml("catheter_tube")
    sim.command(insertion_rate=0.05)
    for _ in range(120):                           # 60 mm: into the bend, in contact
        st = sim.step(0.01)
    assert st.contact_points.shape[0] > 0
    return st


# -- conversions ---------------------------------------------------------------------------------------
def test_quaternions_match_scipy_including_near_180_degrees():
    R = Rotation.random(2000, random_state=3)
    flips = Rotation.from_rotvec(np.array([[math.pi, 0, 0], [0, math.pi - 1e-9, 0], [0, 0, -math.pi]]))
    mats = np.concatenate((R.as_matrix(), flips.as_matrix()))
    q = convert.quaternions_from_rotations(mats)
    ref = Rotation.from_matrix(mats).as_quat()
    dots = np.abs(np.sum(q * ref, axis=1))
    assert np.all(np.abs(dots - 1) < 1e-12) and np.all(q[:, 3] >= 0)


def test_resample_hits_base_and_tip_and_interpolates_frames(state):
    pos, q = convert.resample(state.arc_length, state.positions, state.rotations, 7)
    assert np.allclose(pos[0], state.positions[0], atol=1e-15) and np.allclose(pos[-1], state.positions[-1], atol=1e-15)
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert np.all(steps > 0)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    tip_q = convert.quaternions_from_rotations(state.rotations[-1])
    assert np.allclose(q[-1], tip_q, atol=1e-12)
    with pytest.raises(ValueError, match="output_points"):
        convert.resample(state.arc_length, state.positions, state.rotations, 1)


def test_contacts_cloud_roundtrip_and_layout(state):
    msg = convert.contacts_cloud(state, "world", 123)
    assert msg.width == state.contact_points.shape[0] and msg.point_step == 28
    assert [f.name for f in msg.fields] == list(convert.CONTACT_FIELDS)
    back = convert.contacts_from_cloud(msg)
    assert np.allclose(back[:, :3], state.contact_points, atol=1e-7)
    assert np.allclose(back[:, 3:6], state.contact_forces, rtol=1e-6, atol=1e-12)
    # survives CDR and the independent decoder
    decoded = typestore().deserialize_cdr(serialize_message(msg), "sensor_msgs/msg/PointCloud2")
    assert np.array_equal(convert.contacts_from_cloud(decoded), back)


def test_joint_state_efforts_are_axial_components_of_base_wrench(state):
    axis = np.array([1.0, 0.0, 0.0])
    msg = convert.joint_state(state, 5, axis)
    assert list(msg.name) == ["insertion", "rotation"]
    assert msg.effort[0] == pytest.approx(state.base_wrench[0]) and msg.effort[1] == pytest.approx(state.base_wrench[3])
    assert msg.position[0] == state.inserted_length


def test_markers_are_valid_for_rviz(state):
    arr = convert.rod_markers(state, "world", 1, 5.6e-4, 0.2)
    kinds = [(m.ns, m.id) for m in arr.markers]
    assert len(kinds) == len(set(kinds)), "duplicate (ns, id) pairs"
    assert arr.markers[0].action == arr.markers[0].DELETEALL
    line = arr.markers[1]
    assert line.type == line.LINE_STRIP and line.scale.x == pytest.approx(5.6e-4)
    arrows = [m for m in arr.markers if m.type == m.ARROW and m.action == m.ADD]
    assert len(arrows) == state.contact_points.shape[0] and all(len(a.points) == 2 for a in arrows)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    vm = convert.vessel_markers(v, np.array([[0, 1, 2]]), "world", 0).markers[0]
    assert vm.type == vm.TRIANGLE_LIST and len(vm.points) == 3 and vm.scale.x * vm.scale.y * vm.scale.z != 0


@pytest.mark.parametrize("names, pos, vel, match", [
    ([], [], [], "empty"), (["insertion", "wrist"], [0.1, 0.2], [], "unknown"),
    (["insertion", "insertion"], [0.1, 0.2], [], "repeated"), (["insertion"], [0.1, 0.2], [], "position has 2"),
    (["rotation"], [1.0], [1.0, 2.0], "velocity has 2")])
def test_joint_targets_reject_malformed_messages(names, pos, vel, match):
    with pytest.raises(ValueError, match=match):
        convert.targets_from_joint_state(JointState(name=names, position=pos, velocity=vel))


def test_joint_targets_accept_a_subset():
    assert convert.targets_from_joint_state(JointState(name=["rotation"], position=[1.5])) == {"rotation": 1.5}


# -- session (the node's command logic) ------------------------------------------------------------------
@pytest.fixture
def session():
    return Session(Simulation.from_yaml("catheter_tube"), 100.0, Limits(0.02, 1.0, 0.5))


def test_rate_commands_clamp_then_reject(session):
    assert session.rate_command(0.05, -2.0) == (0.02, -1.0)
    for bad in (math.nan, math.inf, 1.01 * REJECT_FACTOR * 0.02):
        with pytest.raises(CommandError, match="insertion speed"):
            session.rate_command(bad, 0.0)
    assert session.sim._rates == [0.02, -1.0]              # rejected commands change nothing


def test_watchdog_in_simulated_time(session):
    session.rate_command(0.01, 0.0)
    for _ in range(49):
        session.step()
    assert session.state.insertion_rate == pytest.approx(0.01)
    session.step()                                          # t = 0.50 s: still the 50th tick of motion
    st = session.step()                                     # timeout reached: zeroed before this tick
    assert st.insertion_rate == 0.0
    assert st.inserted_length == pytest.approx(0.005 + 0.01 * 0.5, abs=1e-12)


def test_position_targets_and_reset_keeps_time_monotonic(session):
    session.position_command(insertion=0.015)
    for _ in range(60):
        st = session.step()
    assert st.inserted_length == pytest.approx(0.015, abs=1e-12)
    with pytest.raises(CommandError, match="rotation"):
        session.position_command(rotation=1e6)
    t = session.time
    session.reset()
    assert session.time == t and session.state.inserted_length == pytest.approx(0.005)
    session.position_command(insertion=5.0)                 # clamped to the catheter length
    assert session.sim._targets[0] == pytest.approx(session.sim.length)


def test_limits_are_validated(session):
    with pytest.raises(ValueError, match="max_insertion_speed"):
        session.set_limits(max_insertion_speed=0.0)
    with pytest.raises(ValueError, match="cmd_timeout"):
        Limits(cmd_timeout=math.nan)
    assert session.limits.max_insertion_speed == 0.02


# -- profiles and keys ------------------------------------------------------------------------------------
def test_profile_segments_and_errors(tmp_path):
    p = profile_from_dict({"segments": [{"duration": 1, "insertion_rate": 0.01},
                                        {"duration": 2, "insertion": 0.03}]})
    assert p.duration == 3 and p.at(0.5)[0] == 0 and p.at(1.5)[1].insertion == 0.03 and p.at(3.0) is None
    assert p.at(0.5)[1].rotation_rate == 0.0
    for bad, match in (({"segments": []}, "non-empty"), ({"segments": [{"insertion_rate": 1}]}, "duration"),
                       ({"segments": [{"duration": 1, "insertion_rate": 1, "insertion": 2}]}, "not both"),
                       ({"segments": [{"duration": -1}]}, "> 0"), ({"segs": []}, "unknown keys")):
        with pytest.raises(ValueError, match=match):
            profile_from_dict(bad)
    f = tmp_path / "p.yaml"
    f.write_text("segments: [{duration: 1, insertion_rate: .nan}]")
    with pytest.raises(ValueError, match=r"p.yaml.*insertion_rate"):
        load_profile(f)


def test_demo_profile_is_valid():
    from pathlib import Path
    p = load_profile(Path(__file__).resolve().parent.parent / "config" / "profiles" / "advance_twist.yaml")
    assert 15 <= p.duration <= 25


def test_keyboard_mapping():
    msg, s, t = command_for_key("u", 0.005, 1.0)
    assert msg.linear.x == 0.005 and msg.angular.x == 1.0
    msg, s, t = command_for_key("q", 0.005, 1.0)
    assert msg is None and s == pytest.approx(0.0055) and t == pytest.approx(1.1)
    msg, _, _ = command_for_key("?", 0.005, 1.0)
    assert msg.linear.x == 0.0 and msg.angular.x == 0.0


# -- run logs ---------------------------------------------------------------------------------------------
def _write_sample(path, state, n=5, flush_after=None):
    w = BagWriter(path)
    w.add_topic("/catheter_sim/tip_pose", "geometry_msgs/msg/PoseStamped")
    w.add_topic("/catheter_sim/joint_states", "sensor_msgs/msg/JointState")
    w.add_topic("/catheter_sim/vessel_markers", "visualization_msgs/msg/MarkerArray", LATCHED)
    w.add_metadata("catheter_sim", {"scene_name": "x"})
    for i in range(n):
        ns = i * 10_000_000
        w.write("/catheter_sim/tip_pose", serialize_message(convert.tip_pose(state, "world", ns)), ns)
        js = JointState(name=["insertion"], position=[0.01 * i])      # empty velocity/effort
        w.write("/catheter_sim/joint_states", serialize_message(js), ns)
        if flush_after is not None and i == flush_after:
            w.flush()
    return w


def test_bag_roundtrip_metadata_yaml_v9_and_rosbags(tmp_path, state):
    path = tmp_path / "run"
    _write_sample(path, state).close()
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["message_count"] == 10 and info["relative_file_paths"] == ["run_0.mcap"]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    vm = topics["/catheter_sim/vessel_markers"]["topic_metadata"]
    assert vm["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert topics["/catheter_sim/tip_pose"]["topic_metadata"]["type_description_hash"] == \
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    from rosbags.rosbag2 import Reader
    with Reader(path) as r:
        got = [(c.topic, r_t) for c, r_t, _ in r.messages()]
        for c, _t, raw in r.messages():
            typestore().deserialize_cdr(raw, c.msgtype)
    assert len(got) == 10
    back = BagReader(path)
    assert back.complete and back.metadata["catheter_sim"] == {"scene_name": "x"}
    pose = list(back.messages(["/catheter_sim/tip_pose"]))[-1].decode()
    assert pose.pose.position.x == pytest.approx(state.positions[-1][0], abs=0)


def test_joint_state_cdr_tail_is_trimmed_for_strict_readers():
    raw = serialize_message(JointState(name=["a", "bb", "ccc"], position=[1.0, 2.0, 3.0]))
    exact = exact_cdr(raw, "sensor_msgs/msg/JointState")
    assert len(exact) <= len(raw)
    assert list(typestore().deserialize_cdr(exact, "sensor_msgs/msg/JointState").position) == [1.0, 2.0, 3.0]


def test_truncated_log_reads_up_to_last_flush(tmp_path, state):
    path = tmp_path / "crash"
    w = _write_sample(path, state, n=6, flush_after=2)
    flushed = (path / "crash_0.mcap").stat().st_size
    w._file.flush()
    data = (path / "crash_0.mcap").read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[:flushed + 40])                      # killed while writing the next chunk
    r = BagReader(torn)
    assert not r.complete and r.error
    assert len(list(r.messages(["/catheter_sim/tip_pose"]))) == 3
    w.close()


def test_writer_refuses_existing_or_unwritable_paths(tmp_path):
    existing = tmp_path / "old"
    existing.mkdir()
    with pytest.raises(ValueError, match="already exists"):
        BagWriter(existing)
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(ValueError, match="log_path: cannot create"):
        BagWriter(f / "run")
    with pytest.raises(ValueError, match="durability"):
        qos_profile(durability="sticky")
    w = BagWriter(tmp_path / "new")
    with pytest.raises(ValueError, match="add_topic"):
        w.write("/nope", b"\x00\x01\x00\x00", 0)
    with pytest.raises(ValueError, match="not a ROS 2 Jazzy type"):
        w.add_topic("/x", "my_msgs/msg/Unknown")
    w.close()


def test_params_file_matches_the_declared_defaults():
    from pathlib import Path

    from catheter_sim_ros.sim_node import PARAMETERS
    f = Path(__file__).resolve().parent.parent / "config" / "sim_node.yaml"
    values = yaml.safe_load(f.read_text())["/catheter_sim"]["ros__parameters"]
    assert set(values) == set(PARAMETERS)
    for name, v in values.items():
        default = PARAMETERS[name][0]
        assert type(v) is type(default) and v == pytest.approx(default), name


def test_coaxial_joint_names_targets_and_joint_states():
    names = ("catheter", "wire")
    msg = JointState(name=["insertion", "wire_rotation", "wire_insertion"], position=[0.02, 1.0, 0.03])
    assert convert.instrument_targets_from_joint_state(msg, names) == {
        "catheter": {"insertion": 0.02}, "wire": {"rotation": 1.0, "insertion": 0.03}}
    with pytest.raises(ValueError, match="joint 'insertion' of catheter given twice"):
        convert.instrument_targets_from_joint_state(
            JointState(name=["insertion", "catheter_insertion"], position=[0.02, 0.03]), names)
    with pytest.raises(ValueError, match=r"unknown joint name\(s\) \['wire_insertion'\]; allowed: insertion, "
                                         r"rotation$"):
        convert.targets_from_joint_state(JointState(name=["wire_insertion"], position=[0.02]))
    # the joint states of a coaxial state: each instrument's joints, efforts from its share of the base wrench
    data = {"instruments": [
        {"name": "catheter", "preset": "microcatheter_2_4fr", "length": 0.12, "initial_length": 0.05,
         "tip": {"shape": "j", "radius": 0.01, "angle": 1.0}},
        {"name": "wire", "preset": "guidewire_0014", "length": 0.2, "initial_length": 0.045}],
        "vessel": {"type": "none"}, "loads": {"tip_force": [0.01, 0.0, 0.02]}}
    st = Simulation.from_dict(data).state
    axis = np.array([1.0, 0.0, 0.0])
    js = convert.joint_state(st, 0, axis)
    assert list(js.name) == list(convert.instrument_joint_names(names))
    assert list(js.position) == [0.05, 0.0, 0.045, 0.0]
    assert js.effort[0] + js.effort[2] == pytest.approx(st.base_wrench[:3] @ axis, rel=1e-12)
    assert js.effort[1] + js.effort[3] == pytest.approx(st.base_wrench[3:] @ axis, rel=1e-12, abs=1e-15)
    assert abs(js.effort[2]) > 1e-6                    # the wire carries some of the push
