"""The ROS-free haptics core: device mapping (scale, clutch, dead band, rejection), the local force model, its
limits, ramp and staleness, and the simulated hand."""
import math

import numpy as np
import pytest

from catheter_sim_ros.haptics import (BridgeSettings, DeviceMap, ForceRenderer, LocalModel, SimulatedHand,
                                      joint_reading, pose_reading, profile_trajectory, twist_angle)
from catheter_sim_ros.profile import profile_from_dict


def _quaternion(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return (*(axis * math.sin(0.5 * angle)), math.cos(0.5 * angle))


@pytest.mark.parametrize("changes, name", [({"source": "cartesian"}, "source"),
                                           ({"insertion_axis": (0, 0, 0)}, "insertion_axis"),
                                           ({"insertion_scale": -1.0}, "insertion_scale"),
                                           ({"max_force": 0.0}, "max_force"),
                                           ({"dead_band_rotation": float("nan")}, "dead_band_rotation"),
                                           ({"rotation_joint": "insertion"}, "rotation_joint")])
def test_settings_errors_name_the_parameter(changes, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        BridgeSettings(**changes)


def test_twist_angle_about_the_axis_unwraps_past_pi():
    axis = np.array([0.0, 0.0, 1.0])
    swing = _quaternion((1.0, 0.0, 0.0), 0.3)                  # a tilt of the handle is not a twist
    for angle in (0.2, -1.0, 3.0):
        twist = _quaternion(axis, angle)
        x1, y1, z1, w1 = twist
        x2, y2, z2, w2 = swing
        combined = (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                    w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)
        assert twist_angle(combined, axis) == pytest.approx(angle, abs=1e-12)
    angles, previous = [], None
    for a in np.linspace(0.0, 4.0 * math.pi, 50):          # two turns: counted on, not wrapped to (-pi, pi]
        previous = twist_angle(_quaternion(axis, a), axis, previous)
        angles.append(previous)
    assert angles[-1] == pytest.approx(4.0 * math.pi) and np.all(np.diff(angles) > 0)


def test_readings_reject_bad_input():
    s = BridgeSettings()
    assert pose_reading((0.01, 0.5, 0.0), _quaternion((1, 0, 0), 0.4), s) == pytest.approx((0.01, 0.4))
    with pytest.raises(ValueError, match="finite"):
        pose_reading((float("nan"), 0.0, 0.0), (0, 0, 0, 1), s)
    with pytest.raises(ValueError, match="norm 1"):
        pose_reading((0.0, 0.0, 0.0), (0, 0, 0, 2.0), s)
    js = BridgeSettings(source="joint", insertion_joint="slide", rotation_joint="roll")
    assert joint_reading(["roll", "slide"], [0.5, 0.02], js) == (0.02, 0.5)
    with pytest.raises(ValueError, match="no joint 'slide'"):
        joint_reading(["roll"], [0.5], js)
    with pytest.raises(ValueError, match="not finite"):
        joint_reading(["roll", "slide"], [0.5, float("inf")], js)


def test_device_map_scale_clutch_dead_band_and_rejection():
    m = DeviceMap(BridgeSettings(insertion_scale=0.5, rotation_scale=2.0, dead_band_insertion=1e-3,
                                 workspace_insertion=0.1))
    assert m.update((0.2, 1.0)) is None                    # not engaged: nothing moves
    m.engage((0.03, 0.4))
    assert m.update((0.2, 1.0)) == pytest.approx((0.03, 0.4))             # the device's pose maps to the catheter's
    assert m.update((0.2008, 1.0)) == pytest.approx((0.03, 0.4))          # tremor inside the dead band
    assert m.update((0.203, 1.1)) == pytest.approx((0.03 + 0.5 * 0.002, 0.4 + 2.0 * 0.1))   # beyond it: the excess
    held = m.target
    m.set_clutch(True)
    assert m.update((0.25, 2.0)) is None and m.target == held           # clutched: the hand repositions
    m.set_clutch(False)
    assert m.update((0.25, 2.0)) == pytest.approx(held)                  # released: no jump
    assert m.update((0.26, 2.0))[0] == pytest.approx(held[0] + 0.5 * 0.01)
    before = m.target
    for bad in ((float("nan"), 2.0), (0.2 + 0.2, 2.0)):                  # non-finite, out of the workspace
        assert m.update(bad) is None and m.target == before
    assert m.rejected == 2 and "workspace_insertion" in m.last_rejection


def _model(now, wrench=(-0.2, 0.0, 0.0, 0.01, 0.0, 0.0), k_insertion=(-10.0, 0, 0, 0, 0, 0), u=(0.05, 0.0)):
    K = np.zeros((6, 2))
    K[:, 0] = k_insertion
    K[3, 1] = -0.02
    return LocalModel(np.array(u), np.array(wrench, dtype=float), K, now)


def test_renderer_local_model_limits_ramp_and_staleness():
    s = BridgeSettings(max_force=1.0, max_torque=0.5, ramp_time=0.02, jump_force=0.05, stale_after=0.025,
                       max_insertion_speed=0.02, tick_period=0.01)
    r = ForceRenderer(s)
    assert np.array_equal(r.output((0.05, 0.0), 0.0), np.zeros(2))         # nothing yet: zero
    t0 = 10.0
    r.set_model(_model(t0), (0.05, 0.0), t0)
    # the first model is ramped in from zero
    assert r.output((0.05, 0.0), t0 + 0.01) == pytest.approx([-0.1, 0.005])
    assert r.output((0.05, 0.0), t0 + 0.021) == pytest.approx([-0.2, 0.01])
    # the local model at the catheter's expected pose: it moves toward the target at 0.02 m/s for one tick at most
    assert r.output((0.06, 0.0), t0 + 0.005) == pytest.approx([-0.2 - 10.0 * 0.02 * 0.005, 0.01])
    assert r.output((0.06, 0.0), t0 + 0.02) == pytest.approx([-0.2 - 10.0 * 0.02 * 0.01, 0.01])
    # clamped
    r.set_model(_model(t0 + 0.02, wrench=(-5.0, 0, 0, 0, 0, 0)), (0.05, 0.0), t0 + 0.02)
    assert r.output((0.05, 0.0), t0 + 0.041)[0] == pytest.approx(-1.0)
    # a small change is not ramped, a jump is: halfway through the ramp, halfway between
    t1 = t0 + 0.06
    r.set_model(_model(t1, wrench=(-0.98, 0, 0, 0, 0, 0)), (0.05, 0.0), t1)
    assert r.output((0.05, 0.0), t1)[0] == pytest.approx(-0.98)
    r.set_model(_model(t1 + 0.01, wrench=(-0.18, 0, 0, 0, 0, 0)), (0.05, 0.0), t1 + 0.01)
    assert r.output((0.05, 0.0), t1 + 0.02)[0] == pytest.approx(-0.58)
    # stale: zero within 3 ms of the deadline (here at once), back with a ramp from zero
    t2 = t1 + 0.01
    assert r.output((0.05, 0.0), t2 + 0.025 - 1e-4)[0] != 0.0
    assert np.array_equal(r.output((0.05, 0.0), t2 + 0.025 + 1e-4), np.zeros(2))
    r.set_model(_model(t2 + 0.1, wrench=(-0.18, 0, 0, 0, 0, 0)), (0.05, 0.0), t2 + 0.1)
    assert r.output((0.05, 0.0), t2 + 0.11)[0] == pytest.approx(-0.09)
    force, torque = r.device_wrench(np.array([-0.5, 0.2]))
    assert force == pytest.approx([-0.5, 0, 0]) and torque == pytest.approx([0.2, 0, 0])


def test_simulated_hand_follows_its_trajectory_and_yields_to_the_force():
    profile = profile_from_dict({"segments": [{"duration": 2.0, "insertion_rate": 0.01, "rotation_rate": 0.5},
                                              {"duration": 2.0}]})
    trajectory = profile_trajectory(profile, insertion_scale=0.5)
    assert trajectory(1.0) == pytest.approx((0.02, 0.5)) and trajectory(3.0) == pytest.approx((0.04, 1.0))
    hand = SimulatedHand(trajectory)
    dt = 1e-3
    for i in range(4000):
        hand.step(i * dt, dt, 0.0, 0.0)
    assert hand.x == pytest.approx(0.04, abs=1e-4) and hand.a == pytest.approx(1.0, abs=1e-2)
    for i in range(4000, 8000):                           # a steady push of 1.5 N: the grip gives 1.5 / 150 m
        hand.step(i * dt, dt, 1.5, 0.0)
    assert hand.x == pytest.approx(0.04 + 1.5 / 150.0, rel=1e-3)
    with pytest.raises(ValueError, match="^mass:"):
        SimulatedHand(trajectory, mass=0.0)
