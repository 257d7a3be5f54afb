"""The training stack without ROS: the vessel graph and its targets, CatheterNav-v0 and the skill metrics."""
import math

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import catheter_sim_ros  # noqa: E402,F401  (registers CatheterNav-v0)
from catheter_sim_ros.nav_env import RewardWeights  # noqa: E402
from catheter_sim_ros.nav_policies import CentrelineFollower  # noqa: E402
from catheter_sim_ros.scene import load_scene  # noqa: E402
from catheter_sim_ros.skill_metrics import SkillMeter  # noqa: E402
from catheter_sim_ros.vessel_graph import VesselGraph  # noqa: E402

FORK_X = 0.045          # the carotid builder's bifurcation, 45 mm ahead of the insertion point


def make(**kw):
    kw.setdefault("scene", "carotid")
    return gymnasium.make("catheter_sim_ros:CatheterNav-v0", **kw).unwrapped


def run(env, policy, seed=0, steps=300):
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            return terminated, truncated, info
    raise AssertionError("episode did not end")


# -- vessel graph ---------------------------------------------------------------------------------------
def test_carotid_graph_paths_targets_and_branches():
    scene = load_scene("carotid")
    graph = VesselGraph(scene.centerlines)
    assert graph.names == ("common_carotid", "internal_carotid", "external_carotid")
    for alias, name, side in (("ICA", "internal_carotid", 1.0), ("eca", "external_carotid", -1.0)):
        target = graph.target(alias, depth=0.02)
        path = graph.path(scene.insertion.point, target)
        # straight CCA to the fork, then 20 mm of the straight cervical segment: 45 + 20 mm
        assert path.length == pytest.approx(FORK_X + 0.02, abs=1e-9)
        assert path.branches == ("common_carotid", name)
        assert graph.branch_at(target) == name
        assert math.copysign(1.0, target[1]) == side
        midway = path.point_at(0.03)
        assert path.remaining(midway) == pytest.approx(path.length - 0.03, abs=1e-9)
    assert graph.branch_at([0.02, 0.0, 0.0]) == "common_carotid"
    assert graph.branch_at([0.02, 0.02, 0.0]) is None            # 20 mm off a 3.4 mm lumen
    with pytest.raises(ValueError, match="unknown branch 'SFA'.*internal_carotid.*ICA"):
        graph.target("SFA")


def test_arch_graph_joins_the_branches_to_the_aorta():
    scene = load_scene("aortic_arch_II")
    graph = VesselGraph(scene.centerlines)
    for alias, name in (("BCT", "brachiocephalic"), ("LCCA", "left_common_carotid"), ("LSA", "left_subclavian")):
        path = graph.path(scene.insertion.point, graph.target(alias))
        assert path.branches == ("aorta", name)
        # no shortcut through the wall: the path is at least the straight distance
        assert path.length >= np.linalg.norm(graph.target(alias) - scene.insertion.point)
    # the LSA leaves the arch first from the descending side (femoral access climbs the descending aorta)
    lengths = [graph.path(scene.insertion.point, graph.target(a)).length for a in ("LSA", "LCCA", "BCT")]
    assert lengths == sorted(lengths)


def test_vmtk_centrelines_make_a_graph_of_their_groups():
    from pathlib import Path

    from catheter_sim_ros.meshes import load_centerline_vtp
    data = Path(__file__).resolve().parent / "data"
    branches = load_centerline_vtp(data / "vmtk_branches_mm.vtp", scale=1e-3)     # vmtkbranchextractor groups
    graph = VesselGraph(branches)
    inlet = branches[0].points[0]
    assert graph.path(inlet, graph.target("group_2")).branches == ("group_0", "group_1", "group_2")
    assert graph.path(inlet, graph.target("group_3")).branches == ("group_0", "group_1", "group_3")
    assert graph.path(inlet, graph.target("group_4")).branches == ("group_0", "group_4")
    # group_0 (15 mm, shorter than the 20 mm depth) ends where its children leave: its target is its middle
    assert graph.path(inlet, graph.target("group_0")).branches == ("group_0",)
    assert graph.branch_at(graph.target("group_0")) == "group_0"
    # a vmtkcenterlines network (overlapping inlet-to-outlet lines) split into a tree
    lines = load_centerline_vtp(data / "vmtk_network_mm.vtp", scale=1e-3)
    network = VesselGraph(lines)
    for b in lines[1:]:
        path = network.path(lines[0].points[0], b.points[-1])
        assert path.branches == (lines[0].name, b.name)
        assert path.length == pytest.approx(np.sum(np.linalg.norm(np.diff(path.points, axis=0), axis=1)))


def test_scene_without_centrelines_needs_a_point_target():
    with pytest.raises(ValueError, match="no vessel graph.*point"):
        make(scene="sphere", target="ICA")
    env = make(scene="sphere", target=[0.0, 0.0, 0.0])
    obs, info = env.reset(seed=1)
    # no graph: the distance to go is the straight distance from the tip
    assert info["branch"] is None
    assert info["distance_to_go"] == pytest.approx(np.linalg.norm(obs["tracking"][0]), abs=1e-6)


def test_tube_builders_carry_their_centrelines():
    # the curved tube: 5 mm behind the insertion point, 20 mm straight, a quarter circle of 20 mm, 60 mm on
    graph = VesselGraph(load_scene("catheter_tube").centerlines)
    assert graph.names == ("tube",)
    assert graph.branches[0].arc[-1] == pytest.approx(0.005 + 0.02 + 0.02 * math.pi / 2 + 0.06, rel=1e-4)
    env = make(scene="catheter_tube", target="tube", target_depth=0.045)
    obs, info = env.reset(seed=0)
    assert env.path.length == pytest.approx(0.04, abs=1e-3) and info["branch"] == "tube"


# -- the environment ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [{"target": "ICA"}, {"target": None, "normalize_actions": True},
                                {"target": "ECA", "observe_image": True, "render_mode": "rgb_array",
                                 "fluoroscopy": {"image_size": (64, 96), "noise": 0.02, "blur": 0.5}}])
def test_check_env_passes(kw):
    check_env(make(**kw), skip_render_check=kw.get("render_mode") is None)


def test_image_observations_are_seeded_and_count_as_fluoroscopy_time():
    kw = dict(target="ICA", observe_image=True, render_mode="rgb_array",
              fluoroscopy={"image_size": (96, 96), "noise": 0.05})
    a, b = make(**kw), make(**kw)
    images = []
    for env in (a, b):
        obs, _ = env.reset(seed=11)
        for _ in range(3):
            obs, *_ = env.step(np.array([[0.03, 0.0]], np.float32))
        images.append(obs["image"])
    assert images[0].shape == (96, 96, 1) and images[0].dtype == np.uint8
    assert np.array_equal(images[0], images[1]) and images[0].std() > 0
    frame = a.render()
    assert frame.shape == (96, 96, 3) and np.array_equal(frame[..., 0], images[0][..., 0])
    m = a.meter.result()
    assert m.fluoroscopy_time == pytest.approx(m.duration) and m.duration == pytest.approx(0.3)
    # without images the fluoroscopy is off; rendering on demand does not change the episode's draws
    c = make(target="ICA", render_mode="rgb_array")
    c.reset(seed=11)
    assert c.render().shape == (256, 256, 3)
    assert c.step(np.zeros((1, 2), np.float32))[4]["time"] == pytest.approx(0.1)
    assert c.meter.result().fluoroscopy_time == 0.0


def test_seeded_episodes_repeat_bit_for_bit():
    def episode(env, seed):
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        flat = [gymnasium.spaces.flatten(env.observation_space, obs)]
        rewards = [info["target"]]
        for _ in range(12):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            flat.append(gymnasium.spaces.flatten(env.observation_space, obs))
            rewards.append((reward, terminated, truncated))
        return np.stack(flat), rewards

    first, second = make(target=None), make(target=None)
    a, b = episode(first, 7), episode(second, 7)
    again = episode(first, 7)                       # the same env, reset: nothing carried over
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[0], again[0])
    assert a[1] == b[1] == again[1]
    assert np.ptp(a[0], axis=0).max() > 1e-3        # the episode moved: a repeat of a still rod proves nothing
    # the targets are sampled: some seed picks the other branch
    picked = {make(target=None).reset(seed=s)[1]["target"] for s in range(8)}
    assert picked == {"internal_carotid", "external_carotid"}


@pytest.mark.parametrize("target,branch", [("ICA", "internal_carotid"), ("ECA", "external_carotid")])
def test_centreline_follower_reaches_the_target(target, branch):
    env = make(target=target)
    terminated, truncated, info = run(env, CentrelineFollower(env))
    assert terminated and not truncated
    assert info["branch"] == branch and info["reward_terms"]["success"] == RewardWeights().success
    m = info["metrics"]
    assert m.success and 0 < m.time_to_target <= m.duration
    assert np.linalg.norm(env.sim.state.tip_position - env.target_point) <= env.goal_radius
    # the tip's own path is no shorter than the centreline path it covered (it started 5 mm in)
    assert 0.8 < m.path_ratio < 1.5


@pytest.mark.parametrize("target,other", [("ICA", "external_carotid"), ("ECA", "internal_carotid")])
def test_wrong_rotation_takes_the_other_branch_and_truncates(target, other):
    env = make(target=target)
    terminated, truncated, info = run(env, CentrelineFollower(env, rotation_offset=math.pi))
    assert truncated and not terminated
    assert info["wrong_branch"] == other and not info["metrics"].success


def test_reward_terms_add_up_and_progress_is_the_path_gained():
    env = make(target="ICA", reward_weights={"progress": 50.0, "step": 0.5})
    obs, info = env.reset(seed=0)
    start = info["distance_to_go"]
    total_progress = 0.0
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.array([[0.02, 0.0]], dtype=np.float32))
        terms = info["reward_terms"]
        assert reward == pytest.approx(sum(terms.values()), abs=1e-12)
        assert terms["step"] == -0.5
        total_progress += terms["progress"]
    # 10 steps of 0.1 s at 20 mm/s along a straight vessel: 20 mm gained
    assert total_progress == pytest.approx(50.0 * (start - info["distance_to_go"]), abs=1e-9)
    assert start - info["distance_to_go"] == pytest.approx(0.02, rel=0.02)


def test_bad_actions_and_parameters():
    env = make(target="ICA")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action: must be finite"):
        env.step(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"action: must have shape \(1, 2\)"):
        env.step(np.zeros(3))
    obs, *_ = env.step(np.array([[10.0, -100.0]]))                # beyond the limits: clipped to them
    limits = env.sim.scene.insertion
    assert np.allclose(obs["last_action"], [[limits.max_speed, -limits.max_rotation_speed]])
    assert env.sim.state.insertion_rate == pytest.approx(limits.max_speed)
    with pytest.raises(ValueError, match="unknown branch 'XYZ'.*ICA"):
        make(target="XYZ")
    with pytest.raises(ValueError, match="reward_weights: unknown terms"):
        make(target="ICA", reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="control_period: must be a whole number of ticks"):
        make(target="ICA", control_period=0.015)
    with pytest.raises(ValueError, match="max_steps"):
        make(target="ICA", max_steps=0)


def test_vector_envs_sync_and_async():
    for cls in (gymnasium.vector.SyncVectorEnv, gymnasium.vector.AsyncVectorEnv):
        envs = cls([lambda: gymnasium.make("catheter_sim_ros:CatheterNav-v0", scene="carotid", target="ICA")] * 2)
        try:
            obs, info = envs.reset(seed=[0, 0])
            for _ in range(3):
                obs, reward, terminated, truncated, info = envs.step(np.full((2, 1, 2), [0.02, 0.0], np.float32))
            assert obs["tracking"].shape == (2, 3, 3)
            assert np.array_equal(obs["tracking"][0], obs["tracking"][1])
            assert np.all(reward > 0)                              # progress along the CCA
        finally:
            envs.close()


# -- metrics --------------------------------------------------------------------------------------------
def test_skill_meter_against_a_hand_computed_run():
    meter = SkillMeter(target=[0.03, 0.0, 0.0], goal_radius=0.005, force_threshold=0.1, path_length=0.03)
    no_contact = np.zeros((0, 3))
    samples = [  # time, tip, tip force, contact forces, fluoroscopy
        (0.0, [0.00, 0, 0], [0, 0, 0], no_contact, False),
        (0.5, [0.01, 0, 0], [0, 0.05, 0], [[0, 0.05, 0]], True),     # contact 1
        (1.0, [0.02, 0, 0], [0, 0, 0], [[0, 0.2, 0], [0, 0.01, 0]], True),   # above the threshold
        (1.5, [0.02, 0.01, 0], [0, 0, 0], no_contact, False),
        (2.0, [0.03, 0.01, 0], [0, 0.3, 0], [[0, 0.3, 0]], False),    # contact 2, above, reached (10 mm > 5?)
        (2.5, [0.03, 0.0, 0], [0, 0, 0], no_contact, False),          # reached here
    ]
    for t, tip, f_tip, cf, fl in samples:
        meter.update(t, tip, f_tip, cf, fl)
    m = meter.result()
    assert m.duration == 2.5 and m.success and m.time_to_target == 2.5
    assert m.tip_path_length == pytest.approx(0.01 + 0.01 + 0.01 + 0.01 + 0.01)
    assert m.path_ratio == pytest.approx(0.05 / 0.03)
    assert m.wall_contacts == 2
    assert m.time_above_force_threshold == pytest.approx(1.0)
    assert m.max_wall_force == pytest.approx(0.3) and m.max_tip_force == pytest.approx(0.3)
    assert m.mean_wall_force == pytest.approx((0.05 + 0.2 + 0.3) * 0.5 / 2.5)
    assert m.mean_tip_force == pytest.approx((0.05 + 0.3) * 0.5 / 2.5)
    assert m.fluoroscopy_time == pytest.approx(1.0)
    with pytest.raises(ValueError, match="goal_radius"):
        SkillMeter(goal_radius=0.0)


def test_env_metrics_match_a_meter_fed_every_tick():
    env = make(target="ECA")
    policy = CentrelineFollower(env)
    obs, info = env.reset(seed=0)
    meter = SkillMeter(env.target_point, env.goal_radius, env.force_threshold, env.path.length)
    meter.update_state(env.sim.state)
    sim_step = env.sim.step
    env.sim.step = lambda dt: (lambda st: (meter.update_state(st), st)[1])(sim_step(dt))
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break
    assert terminated
    assert info["metrics"] == meter.result()
    assert info["metrics"].wall_contacts >= 1 and info["metrics"].max_wall_force > 0   # the ECA route touches


# -- C-arm projection -----------------------------------------------------------------------------------
def test_carm_frames_the_vessel_and_magnifies_as_a_cone_beam():
    from catheter_sim_ros.fluoroscopy import CArm
    points = VesselGraph(load_scene("carotid").centerlines).points
    for angles in ((0.0, 0.0), (0.5, -0.3)):
        cam = CArm.looking_at(points, *angles, image_size=(512, 384))
        px = cam.project(points)
        assert np.all(px >= -0.5) and np.all(px[:, 0] <= 383.5) and np.all(px[:, 1] <= 511.5)
        # the isocentre is on the beam: the image centre
        assert np.allclose(cam.project(cam.isocentre[None]), [[191.5, 255.5]])
        # a step d across the beam at the isocentre spans d * SID / SOD on the detector
        d = 0.01
        step = cam.project(np.stack([cam.isocentre, cam.isocentre + d * cam.axes[:, 0]]))
        assert np.diff(step[:, 0])[0] * cam.pixel_size == pytest.approx(d * cam.magnification, rel=1e-12)
    # the beam runs along the vessel's thinnest extent (seen face on), the columns along its longest
    spread = np.var((points - points.mean(axis=0)) @ CArm.looking_at(points).axes, axis=0)
    assert spread[2] < spread[1] < spread[0]
    with pytest.raises(ValueError, match="primary_angle"):
        CArm.looking_at(points, primary_angle=float("nan"))
    with pytest.raises(ValueError, match="image_size"):
        CArm.looking_at(points, image_size=(4, 4))


def test_a_coaxial_scene_has_one_action_row_per_instrument():
    env = make(scene="carotid_wire_catheter", target="ICA")
    assert env.action_space.shape == (2, 2) and env.observation_space["device"].shape == (2, 2)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs["device"] == pytest.approx(np.array([[0.015, 0.0], [0.005, 0.0]]), abs=1e-8)   # float32
    for _ in range(3):                                  # only the wire: 3 x 0.1 s at 20 mm/s
        obs, _, terminated, truncated, _ = env.step(np.array([[0.0, 0.0], [0.02, 0.5]], dtype=np.float32))
    assert not (terminated or truncated)
    assert obs["device"][0] == pytest.approx([0.015, 0.0], abs=1e-8)
    assert obs["device"][1] == pytest.approx([0.011, 0.15], abs=1e-6)
    with pytest.raises(ValueError, match=r"action: must have shape \(2, 2\)"):
        env.step(np.zeros((1, 2), dtype=np.float32))
    with pytest.raises(ValueError, match="share their instruments' number"):
        make(scene=["carotid_wire_catheter", "carotid"])
