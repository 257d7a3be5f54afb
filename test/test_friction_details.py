"""Friction details: only the compressive part of the activation carries friction, and a node out of contact
forgets its slip."""
import copy

import numpy as np
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.contact import ContactParams, contact_forces
from catheter_sim_ros.scene import find_scene

BASE = yaml.safe_load(open(find_scene("catheter_tube")))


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
    X, anchors, s = stepper._anchor
    grid = stepper.rod.prepare(st.inserted_length)[0]
    positions = st.positions[grid.contact]
    gap = stepper._good.ev.gap
    assert (gap > 0).any() and (gap <= 0).any()
    lag = np.linalg.norm(anchors - positions, axis=1)
    assert np.all(lag[gap <= 0] == 0.0)                    # out of contact: no slip remembered
    assert np.all(lag[gap > 0] > 0.0)                      # in contact and sliding: the elastic slip kept
