"""Friction details: only the compressive part of the activation carries friction, and a node out of contact
forgets its slip."""
import copy

import numpy as np
import pytest

from catheter_sim_ros import Simulation
from catheter_sim_ros.contact import ContactParams, contact_forces
from catheter_sim_ros.scene import scene_data

BASE = scene_data("catheter_tube")


def _points_across_the_wall(sim, rng, spread):
    wall = sim.scene.wall
    st = sim.move_to(insertion=0.06)
    base = st.positions[::3]
    sample = wall.evaluate(base, hessian=False)
    r = base + (sample.zeta / sample.grad_norm + rng.uniform(-spread, spread, base.shape[0]))[:, None] * sample.normal
    return wall, r


def test_friction_acts_only_where_the_node_presses_on_the_wall(rng):
    sim = Simulation.from_dict(BASE)
    wall, r = _points_across_the_wall(sim, rng, 3e-6)
    slip = rng.normal(size=r.shape) * 1e-4
    with_mu = ContactParams(stiffness=1000.0, activation=6.5e6, friction=0.3, slip_length=1e-5)
    no_mu = ContactParams(stiffness=1000.0, activation=6.5e6, friction=0.0, slip_length=1e-5)
    f, D, gap, _ = contact_forces(r, wall, with_mu, anchors=r - slip)
    f0, D0, _, _ = contact_forces(r, wall, no_mu, anchors=r - slip)
    well = gap < 0
    assert well.any() and (~well).any()
    # in the attraction well (gap < 0, a < 0) the force is the normal one only; pressing nodes get friction
    assert np.array_equal(f[well], f0[well]) and np.array_equal(D[well], D0[well])
    tangential = f[~well] - f0[~well]
    assert np.all(np.linalg.norm(tangential, axis=1) > 0)
    # and friction opposes the slip there
    assert np.all(np.einsum("mi,mi->m", tangential, slip[~well]) < 0)
    # the derivative stays exact away from gap = 0 (where a+ has its kink)
    h = 1e-9
    away = np.abs(gap) > 1e-7
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (contact_forces(r + e, wall, with_mu, anchors=r - slip, derivatives=False)[0]
              - contact_forces(r - e, wall, with_mu, anchors=r - slip, derivatives=False)[0]) / (2 * h)
        assert np.abs(D[away, :, i] - fd[away]).max() <= 1e-5 * np.abs(D).max()


def test_a_node_out_of_contact_forgets_its_slip():
    data = copy.deepcopy(BASE)
    data["contact"].update(friction=0.2)
    sim = Simulation.from_dict(data)
    sim.move_to(insertion=0.06)
    for _ in range(30):                           # slide along the wall, so that anchors trail the nodes
        sim.command(insertion_rate=0.02)
        st = sim.step(0.01)
    stepper = sim.stepper
    X, anchors, _, s, _ = stepper._anchor
    grid = stepper.rod.prepare(st.inserted_length)[0]
    positions = st.positions[grid.contact]
    gap = stepper._good.ev.gap
    assert (gap > 0).any() and (gap <= 0).any()
    lag = np.linalg.norm(anchors - positions, axis=1)
    assert np.all(lag[gap <= 0] == 0.0)                    # out of contact: no slip remembered
    assert np.all(lag[gap > 0] > 0.0)                      # in contact and sliding: the elastic slip kept


@pytest.mark.parametrize("law", ["silu", "softplus"])
def test_friction_in_twist_derivatives_match_central_differences(law, rng):
    """Friction on the catheter's surface: the force and its moment about the centreline, differentiated in
    the node position and in the section's rotation (delta R = hat(theta) R), against central differences."""
    from scipy.linalg import expm

    from catheter_sim_ros.contact import contact_response
    from catheter_sim_ros.lie import hat3

    sim = Simulation.from_dict(BASE)
    wall = sim.scene.wall
    r = sim.move_to(insertion=0.06).positions[::3]
    for _ in range(4):                                      # onto the wall, then just into it
        smp = wall.evaluate(r, hessian=False)
        r = r - (smp.zeta / smp.grad_norm ** 2)[:, None] * smp.gradient
    r = r - rng.uniform(2e-7, 3e-6, r.shape[0])[:, None] * wall.evaluate(r, hessian=False).normal
    R = expm(hat3(rng.normal(size=r.shape)))
    frames = R @ expm(hat3(rng.normal(size=r.shape) * 0.02))      # the sections turned since the anchors
    lever = np.full(r.shape[0], 2.8e-4)
    params = ContactParams(stiffness=1000.0, activation=6.5e6, friction=0.3, slip_length=1e-5, law=law)
    anchors = r - rng.normal(size=r.shape) * 3e-6
    res = contact_response(r, wall, params, anchors, rotations=R, anchor_rotations=frames, lever=lever)
    pressing = res.gap > 1e-7
    assert pressing.sum() >= 3 and np.all(np.linalg.norm(res.moment[pressing], axis=1) > 0)
    # the moment is that of the friction force at the surface point c = r - lever w, about the centreline
    w = wall.evaluate(r, hessian=False).normal
    friction = res.force - np.einsum("mi,mi->m", res.force, w)[:, None] * w
    np.testing.assert_allclose(res.moment, np.cross(-lever[:, None] * w, friction), rtol=1e-12, atol=1e-18)

    def at(dr=np.zeros(3), dtheta=np.zeros(3)):
        out = contact_response(r + dr, wall, params, anchors, derivatives=False,
                               rotations=expm(hat3(dtheta)) @ R, anchor_rotations=frames, lever=lever)
        return out.force, out.moment

    h = 1e-9
    scale_f = np.abs(res.D).max()
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        (fp, mp), (fm, mm) = at(dr=e), at(dr=-e)
        assert np.abs(res.D[pressing, :, i] - ((fp - fm) / (2 * h))[pressing]).max() <= 1e-5 * scale_f
        assert np.abs(res.M_r[pressing, :, i] - ((mp - mm) / (2 * h))[pressing]).max() <= 1e-5 * scale_f * 2.8e-4
        e = np.zeros(3)
        e[i] = 1e-7
        (fp, mp), (fm, mm) = at(dtheta=e), at(dtheta=-e)
        assert np.abs(res.D_rot[pressing, :, i] - ((fp - fm) / 2e-7)[pressing]).max() <= \
            1e-6 * np.abs(res.D_rot).max()
        assert np.abs(res.M_rot[pressing, :, i] - ((mp - mm) / 2e-7)[pressing]).max() <= \
            1e-6 * np.abs(res.M_rot).max()


def test_rotating_a_j_tip_on_the_wall_meets_friction_in_twist():
    """A J tip resting on the tube wall, the base turned at 1 rad/s: wall friction adds a torque on the device
    against the rotation that grows with mu, and the tip's twist lags the frictionless one; with mu = 0 the
    torque is that of the normal forces alone."""
    data = copy.deepcopy(BASE)
    data["catheter"]["tip"] = {"shape": "j", "radius": 0.006, "angle": 1.2}
    torque, twist = {}, {}
    for mu in (0.0, 0.1, 0.2):
        d = copy.deepcopy(data)
        d["contact"]["friction"] = mu
        sim = Simulation.from_dict(d)
        st = sim.move_to(insertion=0.03)
        assert st.contact_points.shape[0] >= 1
        sim.command(rotation_rate=1.0)
        axial, tips = [], []
        for _ in range(60):
            st = sim.step(0.01)
            assert st.converged
            axial.append(st.base_wrench[3:] @ sim.scene.insertion.direction)
            tips.append(st.rotations[-1])
        torque[mu] = float(np.median(axial[20:]))
        twist[mu] = tips
    lag = {}
    for mu in (0.1, 0.2):
        # the tip frame's turn about its own tangent relative to the frictionless run, at the same base angle
        rel = [a.T @ b for a, b in zip(twist[0.0], twist[mu])]
        lag[mu] = float(np.median([np.arctan2(m[2, 1], m[1, 1]) for m in rel[20:]]))
    friction_torque = {mu: torque[mu] - torque[0.0] for mu in (0.1, 0.2)}
    # the device feels the wall resist the rotation (base_wrench is the catheter's torque on the device)
    assert friction_torque[0.1] < 0 and friction_torque[0.2] < 0
    assert friction_torque[0.2] == pytest.approx(2 * friction_torque[0.1], rel=0.25)
    assert lag[0.2] < lag[0.1] < 0                           # the tip turns less than without friction
