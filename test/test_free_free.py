"""Free-free dynamic collocation with contact (thesis ch. 4): the analytic Jacobian against central differences
(with the proximal wrench, gravity, contact and friction), momentum, the elastic impact against its analytic
solution, the contact law and bad input."""

import math
from dataclasses import replace

import numpy as np
import pytest

from catheter_sim_ros.collocation import CollocationLoads
from catheter_sim_ros.free_free import (NODE_CONTACT_DAMPING, BaseMotion, BlobWall, FreeFreeCollocation,
                                        FreeFreeState, PenaltyContact, PlaneWall, ProximalHand, ProximalWrench,
                                        SheathedWall, parse_settings, right_jacobian_so3)
from catheter_sim_ros.free_free_cases import IMPACT, centreline_at, impact_solution, run_impact
from catheter_sim_ros.lie import exp_so3, hat3, vee3
from catheter_sim_ros.newmark import NewmarkState
from catheter_sim_ros.rod import RodModel, Section, TipShape
from catheter_sim_ros.rod_motion import BLOOD_VISCOSITY
from catheter_sim_ros.surfaces import straight_tube

RUBBER = dict(shape="square", side=0.005, youngs_modulus=5e6, poissons_ratio=0.5, density=1100.0)


def _three_pieces():
    return RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                     Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                    TipShape("j", radius=0.03, angle=1.0))


def _central_differences(f, y, rel=1e-5, floor=1e-3):
    cols = []
    for j in range(y.size):
        h = rel * max(floor, abs(y[j]))
        e = np.zeros(y.size)
        e[j] = h
        cols.append((f(y + e) - f(y - e)) / (2.0 * h))
    return np.stack(cols, axis=1)


def test_right_jacobian_of_exp_matches_finite_differences():
    theta = np.array([0.3, -0.7, 0.5])
    T = right_jacobian_so3(theta)
    R = exp_so3(theta)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-6
        dR = (exp_so3(theta + e) - exp_so3(theta - e)) / 2e-6
        np.testing.assert_allclose(vee3(R.T @ dR), T[:, k], atol=1e-8)
    np.testing.assert_allclose(right_jacobian_so3(np.array([1e-6, 0, 0])), np.eye(3) - 0.5 * hat3([1e-6, 0, 0]),
                               atol=1e-12)


def test_proximal_wrench_sets_the_first_stress_in_the_mobile_or_the_inertial_frame():
    R0 = exp_so3(np.array([0.4, -0.2, 0.9]))
    follower = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    world = np.array([-1.0, 0.5, 2.0, 0.3, -0.7, 1.1])
    np.testing.assert_allclose(ProximalWrench(follower=follower).stress(R0), -follower)              # (4.9)
    np.testing.assert_allclose(ProximalWrench(world=world).stress(R0),
                               -np.concatenate((R0.T @ world[:3], R0.T @ world[3:])))                # (4.10)
    with pytest.raises(ValueError, match="proximal world wrench: must be 6 finite numbers"):
        ProximalWrench(world=[0.0, np.nan, 0, 0, 0, 0])


def _moving_state(solver, rng, turn=(0.2, -0.4, 0.3), size=2e-4):
    """A step's start with every rate non-zero (stress rates, base velocities and accelerations) and a trial
    Sigma near it; the Jacobian holds at any point, not only at solutions."""
    n = solver.size
    stress = NewmarkState(rng.normal(size=n) * size, rng.normal(size=n) * 50 * size, rng.normal(size=n) * 5e3 * size)
    base = BaseMotion(exp_so3(np.array(turn)), np.array([0.01, -0.02, 0.005]),
                      np.array([0.5, -1.0, 2.0]), np.array([3.0, 1.0, -2.0]), np.array([0.3, 0.1, -0.2]),
                      np.array([-1.0, 2.0, 0.5]))
    state = FreeFreeState(stress, base)
    y = solver.unknowns(state)
    y[:3] += rng.normal(size=3) * 1e-3
    y[6:] += rng.normal(size=y.size - 6) * 0.05 * size
    return state, y


@pytest.mark.parametrize("case", ["free", "fixed_forces", "implicit_plane", "implicit_tube", "hand_in_sheath",
                                  "implicit_stick_slip", "damped_tube_in_fluid", "damped_stick_slip"])
def test_free_free_jacobian_matches_central_differences(case, rng):
    """(3.21) with the first six columns (4.13)-(4.19): to 1e-6 of the largest entry, on a rod of three pieces with
    a follower and a world proximal wrench, gravity, world tip loads and, by case, contact forces held (Algorithm 2's
    constrained stage) or as functions of the unknowns with Coulomb friction (a plane, a blobby tube, and the
    node's set-up: an introducer sheath joined to the tube and a spring-damper hand on the hub), and with the
    Hunt-Crossley contact damping and a fluid's drag (a viscosity far above blood's, so that the drag counts)."""
    loads = CollocationLoads(gravity=(0.0, 0.0, -9.81), tip_force=(0.0, 2e-3, -1e-3), tip_moment=(0.0, 1e-4, 0.0),
                             follower_tip_wrench=(1e-5, 0.0, 2e-5, 0.0, 1e-4, 0.0))
    prox = ProximalWrench(follower=(1e-4, 2e-4, -1e-4, 0.03, 0.005, 0.002), world=(0.0, 1e-4, 0.0, 0.0, 0.01, -0.005))
    contact = None
    damping = 30.0 if case.startswith("damped") else 0.0
    viscosity = 50.0 if case == "damped_tube_in_fluid" else 0.0
    if case in ("fixed_forces", "implicit_plane", "implicit_stick_slip", "damped_stick_slip"):
        contact = PenaltyContact(PlaneWall((0.0, 0.0, -1e-3), (0.0, 0.0, -1.0)), 6000.0, 0.2, nodes=7,
                                 mode="thesis" if case == "fixed_forces" else "implicit",
                                 friction_law="stick_slip" if case.endswith("stick_slip") else "sliding",
                                 slip_length=1e-4, damping=damping)
    elif case in ("implicit_tube", "damped_tube_in_fluid"):
        wall = BlobWall(straight_tube((-0.05, 0.0, 0.0), (1.0, 0.0, 0.0), 0.45, radius=3e-3), "taubin")
        contact = PenaltyContact(wall, 300.0, 0.1, nodes=9, mode="implicit", damping=damping)
    elif case == "hand_in_sheath":
        # the node's set-up: a sheath behind x = 0.1, the vessel ahead, a hand on the hub near its command
        tube = BlobWall(straight_tube((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.45, radius=3e-3), "taubin")
        contact = PenaltyContact(SheathedWall(tube, (0.1, 0.0, 0.0), (1.0, 0.0, 0.0), 1.5e-3), 300.0, 0.1,
                                 nodes=9, mode="implicit")
    hand = None
    rod = _three_pieces()
    if case == "hand_in_sheath":
        rod = RodModel.uniform(0.3, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0)
        pose = np.eye(4)
        pose[:3, :3] = exp_so3(np.array([0.01, 0.02, -0.01]))
        pose[:3, 3] = (1e-5, 1.6e-3, -1.21e-3)
        hand = ProximalHand(pose, 1000.0, 2.0, 0.01, 1e-4, velocity=(0.01, 0.0, 0.0), angular_velocity=(1.0, 0, 0))
    solver = FreeFreeCollocation(rod, 5, loads, time_step=1e-3, proximal=prox, contact=contact,
                                 fluid_viscosity=viscosity)
    # in the tube the rod lies along its axis, nearly straight (a rod leaving the blobs' reach has no distance)
    tube = case in ("implicit_tube", "hand_in_sheath", "damped_tube_in_fluid")
    turn = (0.0, 0.0, 0.05) if case.endswith("tube") or case.endswith("fluid") else (0.0, 0.0, 0.0) if tube \
        else (0.2, -0.4, 0.3)
    state, y = _moving_state(solver, rng, turn, 2e-6 if tube else 2e-4)
    fixed = None
    if case == "fixed_forces":
        fixed = rng.normal(size=(len(solver._contact_X), 3)) * 0.01
    if contact is not None and case != "fixed_forces":
        # the base and the rod near it pressed into the wall (the sheath's radius is 1.5 mm)
        y[3:6] = (0.0, 1.6e-3, -1.2e-3) if case == "hand_in_sheath" else (0.0, 2.2e-3, -2.2e-3)
    implicit = case.startswith("implicit") or case.startswith("damped") or case == "hand_in_sheath"
    if case.endswith("stick_slip"):
        # anchors that leave some nodes sticking (slip below the slip length) and the others sliding
        pts = solver.evaluate_free(y, state, jacobian=False).poses[solver._contact_index, :3, 3]
        offset = rng.normal(size=pts.shape)
        offset[:, 2] = 0.0
        offset *= (np.arange(len(pts)) % 2 * 2.0 + 0.4)[:, None] * 1e-4 / np.linalg.norm(offset, axis=1)[:, None]
        state = replace(state, anchors=pts + offset)

    def residual(z):
        return solver.evaluate_free(z, state, fixed_forces=fixed, implicit_contact=implicit, jacobian=False,
                                    hand=hand).residual
    ev = solver.evaluate_free(y, state, fixed_forces=fixed, implicit_contact=implicit, hand=hand)
    if implicit:
        assert np.any(ev.contact_forces != 0), "the case must be in contact"
    numeric = _central_differences(residual, y)
    err = np.abs(ev.jacobian - numeric).max() / np.abs(numeric).max()
    assert err < 1e-6, err
    # the base columns alone (they are the free-free part) at the same precision
    assert np.abs(ev.jacobian[:, :6] - numeric[:, :6]).max() / np.abs(numeric[:, :6]).max() < 1e-6


def test_centreline_between_nodes_follows_the_rod_not_its_chords():
    """The shapes that ``compare_slow_insertion`` compares: a J of 5 mm radius given at nodes 2 mm apart, behind
    and ahead of s = 0, is found between its nodes to 10 um by the Hermite curve through the nodes and their
    tangents (4 um on the segment across the kink where the J begins, 0.3 um beyond it), where the chords miss it
    by h^2 / (8 r) = 0.1 mm; s = 0 lies between two nodes."""
    from catheter_sim_ros.polylines import polyline_at

    radius = 5e-3
    arc = np.arange(-3e-3, 1.6e-2, 2e-3)
    angle = np.maximum(arc, 0.0) / radius
    points = np.stack((np.where(arc < 0, arc, radius * np.sin(angle)), radius * (1 - np.cos(angle)),
                       np.zeros_like(arc)), axis=1)
    rotations = np.stack([exp_so3(np.array([0.0, 0.0, a])) for a in angle])
    s = np.linspace(0.0, arc[-1], 301)
    a = np.maximum(s, 0.0) / radius
    exact = np.stack((radius * np.sin(a), radius * (1 - np.cos(a)), np.zeros_like(s)), axis=1)
    err = np.linalg.norm(centreline_at(arc, points, rotations, s) - exact, axis=1)
    chords = np.linalg.norm(polyline_at(arc, points, s) - exact, axis=1).max()
    assert err.max() < 1e-5 and err[s > 1e-3].max() < 1e-6 and chords > 5e-5, (err.max(), chords)
    np.testing.assert_allclose(centreline_at(arc, points, rotations, np.array([0.0])), [[0.0, 0.0, 0.0]], atol=1e-5)


def test_contact_force_law_penalty_and_sliding_friction():
    """(4.35)-(4.39): lambda max(0, phi) w, and mu |n| against the tangential velocity; no force outside the wall,
    none along a zero slip in the thesis' exact law, derivatives against differences in the implicit one."""
    wall = PlaneWall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    c = PenaltyContact(wall, 1000.0, 0.3, nodes=2)
    pts = np.array([[0.0, 0.0, 2e-3], [0.0, 0.0, -1e-3], [0.0, 0.0, 1e-3]])
    vel = np.array([[0.1, 0.0, 0.5], [1.0, 0.0, 0.0], [0.0, 0.0, 0.2]])
    f, _, _ = c.forces(pts, vel)
    np.testing.assert_allclose(f[0], [-0.3 * 2.0, 0.0, -2.0])          # pushed out, friction against +x slip
    np.testing.assert_allclose(f[1], 0.0)                               # outside the wall
    np.testing.assert_allclose(f[2], [0.0, 0.0, -1.0])                  # no slip, no friction
    ci = PenaltyContact(wall, 1000.0, 0.3, nodes=2, mode="implicit")
    p0, v0 = np.array([[0.01, 0.0, 2e-3]]), np.array([[0.02, -0.01, 0.3]])
    _, dfr, dfv = ci.forces(p0, v0, derivatives=True)
    for k in range(3):
        e = np.zeros((1, 3))
        e[0, k] = 1e-7
        np.testing.assert_allclose((ci.forces(p0 + e, v0)[0] - ci.forces(p0 - e, v0)[0])[0] / 2e-7, dfr[0, :, k],
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose((ci.forces(p0, v0 + e)[0] - ci.forces(p0, v0 - e)[0])[0] / 2e-7, dfv[0, :, k],
                                   rtol=1e-6, atol=1e-6)


def test_stick_slip_law_sticks_elastically_then_slides_at_the_coulomb_limit():
    """The quasi-static path's elastic-plastic friction in the dynamic contact: a node displaced along the wall from
    its anchor by less than the slip length is held by a spring, beyond it by exactly mu |n|; no anchors, no
    friction; the velocity plays no part; the return mapping keeps the elastic slip and forgets a node off the wall;
    the derivatives against differences."""
    wall = PlaneWall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    eps = 1e-5
    c = PenaltyContact(wall, 1000.0, 0.3, nodes=2, mode="implicit", friction_law="stick_slip", slip_length=eps)
    pts = np.array([[0.0, 0.0, 2e-3], [0.0, 0.0, 2e-3], [0.0, 0.0, -1e-3]])
    anchors = pts - np.array([[0.25 * eps, 0.0, 0.0], [0.0, 5.0 * eps, 0.0], [3.0 * eps, 0.0, 0.0]])
    vel = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    f, _, _ = c.forces(pts, vel, anchors=anchors)
    h = 2 * 0.25 - 0.25 ** 2                                           # h(s) of contact.py at s = eps / 4
    np.testing.assert_allclose(f[0], [-0.3 * 2.0 * h, 0.0, -2.0])      # sticking: against the slip, not the motion
    np.testing.assert_allclose(f[1], [0.0, -0.3 * 2.0, -2.0])          # sliding: exactly mu |n|
    np.testing.assert_allclose(f[2], 0.0)                              # off the wall
    np.testing.assert_allclose(c.forces(pts, vel)[0][:2], [[0.0, 0.0, -2.0]] * 2)
    new = c.next_anchors(pts, anchors)
    np.testing.assert_allclose(new[0], anchors[0])                     # elastic slip kept
    np.testing.assert_allclose(pts[1] - new[1], [0.0, eps, 0.0])       # plastic slip forgotten
    np.testing.assert_allclose(new[2], pts[2])                         # off the wall: anchored where it is
    assert PenaltyContact(wall, 1000.0, 0.0, friction_law="stick_slip").next_anchors(pts, anchors) is None
    p0, a0 = np.array([[0.01, 0.0, 2e-3], [0.0, 0.0, 1e-3]]), np.array([[0.01 - 3e-6, 2e-6, 0.0], [2e-5, -1e-5, 0.0]])
    _, dfr, dfv = c.forces(p0, None, derivatives=True, anchors=a0)
    np.testing.assert_array_equal(dfv, 0.0)
    for k in range(3):
        e = np.zeros((2, 3))
        e[:, k] = 1e-9
        diff = (c.forces(p0 + e, None, anchors=a0)[0] - c.forces(p0 - e, None, anchors=a0)[0]) / 2e-9
        np.testing.assert_allclose(diff, dfr[:, :, k], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="friction_law: must be one of sliding, stick_slip"):
        PenaltyContact(wall, 1000.0, 0.3, friction_law="viscous")
    with pytest.raises(ValueError, match="contact.slip_length: must be a finite number > 0 m"):
        PenaltyContact(wall, 1000.0, 0.3, friction_law="stick_slip", slip_length=0.0)


def _rod_on_a_slope(friction_law: str, tilt: float, steps: int):
    """A free rod (0.1 m) lying on a plane with gravity tilted along it by ``tilt`` times what mu = 0.2 holds;
    returns the base's x (m) and the mean velocity along the slope (m/s) after each step, 2 ms apart."""
    mu, g = 0.2, 9.81
    rod = RodModel.uniform(0.1, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0)
    contact = PenaltyContact(PlaneWall((0.0, 0.0, 0.0), (0.0, 0.0, -1.0)), 1000.0, mu, nodes=11, mode="implicit",
                             friction_law=friction_law)
    solver = FreeFreeCollocation(rod, 6, CollocationLoads(gravity=(tilt * mu * g, 0.0, -g)), time_step=2e-3,
                                 contact=contact, gamma=0.6, beta=1.1 ** 2 / 4)
    mass = float(rod.linear_density(np.array([0.05]))[0]) * 0.1
    state, guesses, x, v = solver.rest_state(), {}, [], []
    for _ in range(steps):
        step = solver.advance(state, guesses=guesses, reuse=True)
        assert step.converged, step.result.message
        state = step.state
        x.append(state.base.r[0])
        v.append(solver.momentum(state)[3] / mass)
    return np.array(x), np.array(v)


def test_stick_slip_friction_holds_a_rod_on_a_slope_that_the_sliding_law_lets_creep():
    """Half the load that mu |n| holds: the thesis' sliding law creeps at the speed where its regularised force
    balances the load (FRICTION_SLIP_SPEED / sqrt(3)), the stick-slip law holds the rod still (its drift over the
    second 0.3 s is rounding); twice that load: both slide with the acceleration g (sin - mu cos) to 1 %."""
    x, _ = _rod_on_a_slope("sliding", 0.5, 300)
    creep = (x[-1] - x[149]) / (150 * 2e-3)
    assert creep == pytest.approx(1e-4 / math.sqrt(3.0), rel=0.02)
    x, _ = _rod_on_a_slope("stick_slip", 0.5, 300)
    assert abs(x[-1] - x[149]) < 1e-8, x[-1] - x[149]
    assert 0.0 < x[-1] < 1e-5                    # the elastic part of the stick, within a slip length
    for law in ("sliding", "stick_slip"):
        _, v = _rod_on_a_slope(law, 2.0, 150)
        accel = (v[-1] - v[49]) / (100 * 2e-3)
        assert accel == pytest.approx(0.2 * 9.81, rel=0.01), (law, accel)


def test_iterative_distance_of_the_thesis_lands_on_the_wall():
    """(4.32)-(4.34): the point moved by phi along its normal has zeta = 0; the Taubin estimate does not."""
    tube = straight_tube((-0.05, 0.0, 0.0), (1.0, 0.0, 0.0), 0.1, radius=2e-3)
    pts = np.array([[0.0, 0.0, 2.4e-3], [0.0, 1.5e-3, 0.0], [0.01, -1.0e-3, -1.9e-3]])
    phi, w, _, _ = BlobWall(tube).distance(pts)
    np.testing.assert_allclose(tube.evaluate(pts + phi[:, None] * w, hessian=False).zeta, 0.0,
                               atol=1e-9 * tube.threshold)
    taubin, _, _, _ = BlobWall(tube, "taubin").distance(pts)
    assert np.abs(tube.evaluate(pts + taubin[:, None] * w, hessian=False).zeta).max() > 1e-4 * tube.threshold
    assert np.all(np.sign(phi) == np.sign(tube.evaluate(pts, hessian=False).zeta))


def test_iterative_distance_is_the_depth_outside_the_carotid_scenes_wall():
    """Outside the carotid scene's common carotid (3.4 mm) the thesis' distance is the depth past the design's
    tube to a micrometre, while Taubin's estimate reads 5 / 13 / 27 % more at 0.1 / 0.25 / 0.5 mm: the carotid
    push's penetration is judged by the former (bench ch4_carotid)."""
    from catheter_sim_ros.scene import load_scene
    from catheter_sim_ros.vessel_graph import VesselGraph
    scene = load_scene("carotid")
    a = np.linspace(0.0, 2 * np.pi, 13)[:-1]
    for depth, excess in ((1e-4, 0.05), (2.5e-4, 0.13), (5e-4, 0.27)):
        r = 3.4e-3 + depth
        pts = np.stack([np.full_like(a, 0.035), r * np.cos(a), r * np.sin(a)], axis=1)
        np.testing.assert_allclose(VesselGraph(scene.centerlines).wall_depth(pts), depth, atol=1e-12)
        np.testing.assert_allclose(BlobWall(scene.wall).distance(pts)[0], depth, atol=1e-6)
        np.testing.assert_allclose(BlobWall(scene.wall, "taubin").distance(pts)[0], (1 + excess) * depth,
                                   rtol=0.01)


def test_rigid_motion_of_an_unloaded_rod_is_exact():
    """An unstressed rod translating and spinning about its own axis is a solution: the stress stays zero, the base
    moves at its velocity, the momentum stays what it was."""
    solver = FreeFreeCollocation(RodModel.uniform(0.3, **RUBBER), 8, time_step=2e-3)
    state = solver.rest_state(velocity=(0.2, -0.1, 0.3), angular_velocity=(4.0, 0.0, 0.0))
    p0 = solver.momentum(state)
    for _ in range(10):
        step = solver.advance(state)
        assert step.converged
        state = step.state
    np.testing.assert_allclose(state.base.r, np.array([0.2, -0.1, 0.3]) * 10 * 2e-3, atol=1e-12)
    np.testing.assert_allclose(state.base.omega, [4.0, 0.0, 0.0], atol=1e-9)
    assert np.abs(state.stress.x).max() < 1e-9
    np.testing.assert_allclose(solver.momentum(state), p0, atol=1e-12)


def test_fluid_drag_slows_a_rigid_rod_as_slender_body_theory_says():
    """A rod moving sideways, along its axis or spinning about it in a still fluid stays rigid and unstressed, and
    each speed decays as v' = -(c / m) v with resistive-force theory's c (sideways c_n, along c_t, spinning
    4 pi mu a^2 over rho J): exactly as the undamped Newmark scheme (the trapezoid) integrates it from the rest
    state's zero acceleration, and as the exponential to O(k dt), that start's error."""
    from catheter_sim_ros.rod_motion import fluid_drag

    radius, length, mu = 5e-4, 0.5, 0.01
    rod = RodModel.uniform(length, outer_radius=radius, youngs_modulus=1e8, density=1000.0)
    c = fluid_drag(radius, length, mu)[0]
    inertia = rod.inertia(np.array([0.1]))[0]
    assert c[4] == pytest.approx(4 * math.pi * mu / (math.log(length / radius) + 0.5))
    assert c[3] == pytest.approx(c[4] / 2, rel=0.2) and c[1] == c[2] == 0.0    # along: about half the sideways drag
    # (velocity, spin, component, step, steps): the spin decays 15 times faster (8 mu / (rho a^2) = 320 1/s)
    for velocity, spin, component, dt, steps in (((0.0, 0.1, 0.0), 0.0, 4, 1e-3, 40),
                                                 ((0.1, 0.0, 0.0), 0.0, 3, 1e-3, 40),
                                                 ((0.0, 0.0, 0.0), 5.0, 0, 1e-4, 30)):
        solver = FreeFreeCollocation(rod, 6, time_step=dt, fluid_viscosity=mu)
        state = solver.rest_state(velocity=velocity, angular_velocity=(spin, 0.0, 0.0))

        def rate(st):
            return st.base.omega[0] if component == 0 else st.base.r_dot[component - 3]
        start = rate(state)
        for _ in range(steps):
            step = solver.advance(state, tolerance=1e-12)
            assert step.converged, step.result.message
            state = step.state
        k = c[component] / inertia[component]
        # the first step starts from a = 0: v_1 (1 + k dt / 2) = v_0; then the trapezoid's factor per step
        trapezoid = ((1 - 0.5 * k * dt) / (1 + 0.5 * k * dt)) ** (steps - 1) / (1 + 0.5 * k * dt)
        assert rate(state) / start == pytest.approx(trapezoid, rel=1e-7), component
        assert rate(state) / start == pytest.approx(math.exp(-k * dt * steps), rel=k * dt)
        assert 0.2 < rate(state) / start < 0.9                      # the drag counts over the run
        assert np.abs(state.stress.x).max() < 1e-9
    assert not np.any(fluid_drag(radius, length, 0.0))
    with pytest.raises(ValueError, match="fluid_viscosity"):
        FreeFreeCollocation(rod, 6, time_step=1e-3, fluid_viscosity=-1.0)
    with pytest.raises(ValueError, match="slender"):
        fluid_drag(0.2, length, mu)


def _drop_on_a_plane(damping: float, speed: float = 0.5) -> float:
    """A short, stiff steel rod (3 cm, nearly rigid beside the contact) falling flat at ``speed`` onto a plane; its
    restitution (rebound over impact speed of the centre of mass)."""
    rod = RodModel.uniform(0.03, outer_radius=1e-3, youngs_modulus=2e11, density=7800.0)
    contact = PenaltyContact(PlaneWall((0.0, -1e-5, 0.0), (0.0, -1.0, 0.0)), 550.0, 0.0, nodes=11, mode="implicit",
                             damping=damping)
    solver = FreeFreeCollocation(rod, 6, time_step=2e-5, contact=contact)
    mass = float(rod.linear_density(np.array([0.01]))[0]) * 0.03
    state, guesses = solver.rest_state(velocity=(0.0, -speed, 0.0)), {}
    for _ in range(150):                                 # about 1 ms in contact, then free again
        step = solver.advance(state, guesses=guesses, reuse=True)
        assert step.converged, step.result.message
        state = step.state
    assert not np.any(step.contact_forces), "still in contact"
    return float(solver.momentum(state)[4] / mass) / speed


def test_hunt_crossley_contact_damping_gives_the_restitution_of_its_ode():
    """``PenaltyContact(damping=alpha)``: the normal force lambda depth max(1 + alpha depth_rate, 0). A flat rigid
    drop's restitution depends on alpha v only, m x'' = -k x max(1 + alpha x', 0) solved accurately gives it; the
    elastic penalty (alpha = 0) gives 1."""
    from scipy.integrate import solve_ivp

    speed, alpha = 0.5, 1.2

    def ode(t, y):
        return [y[1], -y[0] * max(1.0 + alpha * y[1], 0.0)]
    # unit mass and stiffness: the restitution does not depend on either; the contact ends where x = 0 again
    leave = lambda t, y: y[0] - 1e-12 * (t < 0.1)       # noqa: E731
    leave.terminal, leave.direction = True, -1
    sol = solve_ivp(ode, (0.0, 10.0), [0.0, speed], events=leave, rtol=1e-11, atol=1e-13)
    expected = -sol.y_events[0][0][1] / speed
    assert 0.6 < expected < 0.8                          # a real loss, far from either end
    assert _drop_on_a_plane(0.0, speed) == pytest.approx(1.0, abs=0.005)
    assert _drop_on_a_plane(alpha, speed) == pytest.approx(expected, rel=0.005)
    with pytest.raises(ValueError, match="contact.damping"):
        PenaltyContact(PlaneWall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), 1.0, damping=-1.0)


def test_free_floating_rod_keeps_its_momentum_after_a_push():
    """A world wrench at the base ramped on and off smoothly (so the start is consistent) gives the rod exactly its
    impulse, linear and angular about the origin; released, the rod keeps both while it bends and swings."""
    solver = FreeFreeCollocation(RodModel.uniform(0.3, **RUBBER), 12, time_step=1e-3, max_segment_length=2e-3)
    fmax = np.array([0.0, 2e-4, 1e-4, 0.01, 0.02, 0.0])
    T = 0.05
    state = solver.rest_state()
    guesses: dict = {}
    impulse, prev = np.zeros(6), np.zeros(6)
    for k in range(50):
        f = fmax * np.sin(np.pi * (k + 1) * 1e-3 / T) ** 2
        step = solver.advance(state, guesses=guesses, reuse=True, proximal=ProximalWrench(world=f))
        assert step.converged, step.result.message
        state = step.state
        wrench = np.concatenate((f[:3] + np.cross(state.base.r, f[3:]), f[3:]))    # about the origin
        impulse += 0.5e-3 * (prev + wrench)
        prev = wrench
    pushed = solver.momentum(state)
    scale = np.linalg.norm(pushed[:3]) + 0.3 * np.linalg.norm(pushed[3:])          # angular: l |P| beside |L|
    assert np.linalg.norm(pushed[3:] - impulse[3:]) < 1e-3 * np.linalg.norm(impulse[3:])
    assert np.linalg.norm(pushed[:3] - impulse[:3]) < 3e-3 * scale
    moved = solver.poses(state)[:, :3, 3]
    drift = np.zeros(6)
    for _ in range(50):
        step = solver.advance(state, guesses=guesses, reuse=True)
        assert step.converged, step.result.message
        state = step.state
        drift = np.maximum(drift, np.abs(solver.momentum(state) - pushed))
    assert np.linalg.norm(drift[3:]) < 5e-3 * np.linalg.norm(pushed[3:])
    assert np.linalg.norm(drift[:3]) < 1e-2 * scale
    # it did move and deform: not a trivially conserved rest state
    assert np.linalg.norm(solver.poses(state)[:, :3, 3] - moved, axis=1).max() > 5e-3


def test_elastic_impact_against_the_analytic_solution():
    """§4.7.1 at m = 48 (the bench runs the thesis' m = 300): every quantity within the issue's tolerance at
    Delta t = 2 ms, and the errors that the time step sets shrink from 2.5 ms to 1 ms."""
    exact = impact_solution(**IMPACT)
    assert exact.duration_s == pytest.approx(0.1) and exact.max_compression_m == pytest.approx(0.25)
    assert exact.tip_force_N == pytest.approx(1e4) and exact.first_contact_s == pytest.approx(0.2)
    runs = {dt: run_impact(48, dt) for dt in (2.5e-3, 2e-3, 1e-3)}
    for dt, r in runs.items():
        assert r.failed is None and r.measured is not None, (dt, r.message)
    m = runs[2e-3].measured
    assert m.first_contact_s == pytest.approx(0.2, abs=1e-9)
    assert m.duration_s == pytest.approx(0.1, rel=0.05)
    assert m.rebound_velocity_mps == pytest.approx(-5.0, rel=0.05)
    assert m.max_compression_m == pytest.approx(0.25, rel=0.05)
    assert m.tip_force_N == pytest.approx(1e4, rel=0.10)
    for key, ref in (("duration_s", 0.1), ("rebound_velocity_mps", -5.0), ("max_compression_m", 0.25)):
        errs = [abs(getattr(runs[dt].measured, key) - ref) for dt in (2.5e-3, 2e-3, 1e-3)]
        assert errs[0] > errs[1] > errs[2], (key, errs)
    # the tip never sinks into the plane by more than the penalty allows: E A V0 / c / lambda (2 mm at 1 ms)
    r = runs[1e-3]
    assert (r.tip_x - 2.0).max() < 1.5 * 1e4 / (2000.0 / 1e-3)


def test_bad_input_is_rejected_with_the_parameter_named():
    wall = PlaneWall((0, 0, 0), (0, 0, 1))
    with pytest.raises(ValueError, match="contact.stiffness: must be a finite number > 0"):
        PenaltyContact(wall, -1.0)
    with pytest.raises(ValueError, match="contact.friction: must be a finite number >= 0"):
        PenaltyContact(wall, 1.0, friction=float("nan"))
    with pytest.raises(ValueError, match="contact.nodes: must be an integer >= 2"):
        PenaltyContact(wall, 1.0, nodes=1)
    with pytest.raises(ValueError, match="contact.mode: must be 'thesis' or 'implicit'"):
        PenaltyContact(wall, 1.0, mode="explicit")
    with pytest.raises(ValueError, match="plane normal: must not be zero"):
        PlaneWall((0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="contact distance: must be 'iterative' or 'taubin'"):
        BlobWall(None, "exact")


def test_a_failed_step_returns_the_old_state():
    """A step that cannot converge (here: one iteration allowed, far from the solution) is reported, not raised,
    and keeps the state."""
    solver = FreeFreeCollocation(RodModel.uniform(0.3, **RUBBER), 8, time_step=2e-3,
                                 proximal=ProximalWrench(follower=(0.0, 0.0, 0.0, 5.0, 0.0, 0.0)))
    state = solver.rest_state()
    step = solver.advance(state, max_iterations=1, tolerance=1e-14)
    assert not step.converged and step.state is state and step.result.message


def test_a_halved_step_starts_from_the_latest_solution_and_hands_its_own_on(monkeypatch):
    """Warm starts follow the solution across step sizes: a step that fails and is halved starts its first half from
    the last full step's solution, its second half from the extrapolation of those two (equal half steps), and the
    next full step from the second half's solution, extrapolated with nothing of another step size. (Kept per step
    size, a half step started from the previous halving's solution: at m = 300 in the carotid push 8 of 10
    failed.)"""
    solver = FreeFreeCollocation(RodModel.uniform(0.3, **RUBBER), 8, time_step=2e-3,
                                 proximal=ProximalWrench(follower=(0.0, 0.0, 0.0, 5.0, 0.0, 0.0)))
    solve, calls = FreeFreeCollocation._solve_stage, []

    def recorded(self, state, guess, loads, forces, implicit, tolerance, max_iterations, *rest):
        full = self.time_step == solver.time_step
        if full and sum(c[0] for c in calls) == 3:
            max_iterations = 0                     # the fourth full step fails, and is halved
        result = solve(self, state, guess, loads, forces, implicit, tolerance, max_iterations, *rest)
        calls.append((full, np.array(guess), result.x.copy(), result.converged))
        return result
    monkeypatch.setattr(FreeFreeCollocation, "_solve_stage", recorded)
    state, guesses = solver.rest_state(), {}
    for _ in range(5):
        step = solver.advance(state, guesses=guesses, reuse=True, split=1)
        assert step.converged, step.result.message
        state = step.state
    expected = [(True, True)] * 3 + [(True, False), (False, True), (False, True), (True, True)]
    assert [(c[0], c[3]) for c in calls] == expected
    third, first_half, second_half, after = calls[2], calls[4], calls[5], calls[6]
    np.testing.assert_array_equal(first_half[1], third[2])
    np.testing.assert_allclose(second_half[1], 2.0 * first_half[2] - third[2], rtol=0, atol=1e-15)  # equal halves
    np.testing.assert_array_equal(after[1], second_half[2])


def test_a_step_starts_from_the_last_two_solutions_extrapolated():
    """A rod gliding at constant velocity with no load: its last two solutions, extrapolated, are the next one (the
    base moves on by v dt, the stress stays zero), so from the third step Newton has nothing left to do; the last
    solution alone (the base where it was) costs an iteration every step."""
    solver = FreeFreeCollocation(RodModel.uniform(0.3, **RUBBER), 8, time_step=2e-3)
    state, guesses, iterations = solver.rest_state(velocity=(0.5, -0.2, 0.1)), {}, []
    for _ in range(6):
        step = solver.advance(state, guesses=guesses, reuse=True)
        assert step.converged, step.result.message
        state = step.state
        iterations.append(step.iterations)
    assert iterations[:2] == [1, 1] and iterations[2:] == [0, 0, 0, 0]
    np.testing.assert_allclose(solver.poses(state)[0, :3, 3], 6 * 2e-3 * np.array([0.5, -0.2, 0.1]), atol=1e-12)


def test_dynamic_stepper_pushes_and_turns_the_catheter_through_its_hand():
    """``solver.name: dynamic`` behind the facade on the curved tube: 10 mm/s for 0.3 s moves the tip 3 mm along
    the insertion axis (the hand's lag is a fraction of a millimetre), a rotation command turns the hub and the
    tip section with it, and reset returns to the start."""
    from catheter_sim_ros.session import build_simulation

    sim = build_simulation("catheter_tube", "dynamic")
    start = sim.state
    tip0 = start.positions[-1].copy()
    sim.command(insertion_rate=0.01)
    for _ in range(30):
        st = sim.step(0.01)
        assert st.converged, st.message
    moved = st.positions[-1] - tip0
    assert moved[0] == pytest.approx(3e-3, rel=0.05) and np.linalg.norm(moved[1:]) < 1e-4
    assert st.inserted_length == pytest.approx(start.inserted_length + 3e-3, abs=1e-9)
    sim.command(insertion_rate=0.0, rotation_rate=2.0)
    for _ in range(25):
        st = sim.step(0.01)
        assert st.converged, st.message
    sim.command(rotation_rate=0.0)
    for _ in range(20):
        st = sim.step(0.01)
    # the tip section's normal turned by the commanded 0.5 rad about the insertion axis, within the hand's lag
    n0, n1 = start.rotations[-1][:, 1], st.rotations[-1][:, 1]
    assert math.atan2(np.cross(n0, n1) @ np.array([1.0, 0, 0]), n0 @ n1) == pytest.approx(0.5, abs=0.03)
    again = sim.reset()
    np.testing.assert_allclose(again.positions, start.positions, atol=1e-12)


def _pressed_into_tube_wall(solver: dict):
    """The node's dynamic solver (``solver`` settings besides the name) on ``catheter_tube`` with mu = 0.2, the
    thesis catheter entering along the tube's wall and pressed into it."""
    from catheter_sim_ros import Simulation
    from catheter_sim_ros.scene import scene_data

    data = scene_data("catheter_tube")
    data["contact"] = dict(data["contact"], friction=0.2)
    data["insertion"] = dict(data["insertion"], point=[0.0, 0.0, -1.9e-3], direction=[1.0, 0.0, -0.1])
    data["solver"] = dict(solver, name="dynamic")
    return Simulation.from_dict(data)


def test_dynamic_stepper_with_stick_slip_friction_advances_and_replays_bit_for_bit():
    """``solver.friction_law: stick_slip`` behind the facade: the thesis catheter entering the curved tube along its
    wall, pressed into it (mu = 0.2), advances with every tick converged and the wall touching, and a reset replays
    the same run exactly (the anchors start afresh)."""
    sim = _pressed_into_tube_wall({"friction_law": "stick_slip"})

    def run():
        sim.reset()
        sim.command(insertion_rate=0.01)
        states = [sim.step(0.01) for _ in range(4)]
        assert all(st.converged for st in states), [st.message for st in states if not st.converged]
        return states[-1]
    first = run()
    assert len(first.contact_forces) > 0
    assert first.inserted_length == pytest.approx(sim.scene.insertion.initial_length + 4e-4, abs=1e-9)
    np.testing.assert_array_equal(run().positions, first.positions)


def _tube_tip_jumps(solver: dict, ticks: int) -> np.ndarray:
    """The thesis catheter entering the curved tube pressed into its wall (mu = 0.2, the sliding law) at 10 mm/s
    behind the facade: the tip's displacement (m) in each 10 ms tick."""
    sim = _pressed_into_tube_wall(solver)
    tips = [sim.reset().positions[-1]]
    sim.command(insertion_rate=0.01)
    for _ in range(ticks):
        state = sim.step(0.01)
        assert state.converged, state.message
        tips.append(state.positions[-1])
    return np.linalg.norm(np.diff(tips, axis=0), axis=1)


def test_the_node_default_damping_stops_the_catheter_rattling_between_sheath_and_wall():
    """With the thesis' elastic penalty in vacuo the tip, pressed into the wall and pivoting in the introducer
    sheath, bounces off it: 0.9 mm in one tick against the 0.1 mm the device moves. The node's defaults (Hunt-Crossley
    contact damping and blood's drag) keep it sliding along the wall with the device. (The first tick is the J
    settling onto the wall from the reset's stress-free shape.)"""
    elastic = _tube_tip_jumps({"contact_damping": 0.0, "fluid_viscosity": 0.0}, 3)
    assert elastic[1:].max() > 5e-4, elastic
    damped = _tube_tip_jumps({}, 4)
    assert damped[1:].max() < 1.5e-4, damped


def test_contact_at_the_catheter_surface_offsets_the_vessel_only():
    """``contact.surface: catheter`` with the dynamic solver: the vessel's distance grows by the catheter's outer
    radius (contact begins when the surface, not the centreline, reaches the wall), the sheath's clearance stays
    the centreline's, and the stepper takes the offset from the scene."""
    from catheter_sim_ros import Simulation
    from catheter_sim_ros.scene import find_scene, scene_data

    plane = PlaneWall((0.0, 2e-3, 0.0), (0.0, 1.0, 0.0))
    bare = SheathedWall(plane, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-4)
    dressed = SheathedWall(plane, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-4, offset=3e-4)
    points = np.array([[0.01, 1.8e-3, 0.0], [-0.01, 5e-5, 0.0]])            # ahead of / behind the insertion
    phi0, w0, dphi0, dw0 = bare.distance(points, derivatives=True)
    phi1, w1, dphi1, dw1 = dressed.distance(points, derivatives=True)
    np.testing.assert_allclose(phi1 - phi0, [3e-4, 0.0], atol=1e-15)
    for a, b in ((w0, w1), (dphi0, dphi1), (dw0, dw1)):
        np.testing.assert_array_equal(a, b)
    contact = PenaltyContact(dressed, 300.0)
    force, _, _ = contact.forces(points[:1], np.zeros((1, 3)))
    assert force[0, 1] == pytest.approx(-300.0 * 1e-4)                 # 0.1 mm deep at the surface, not free
    with pytest.raises(ValueError, match="contact offset"):
        SheathedWall(plane, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-4, offset=-1.0)
    data = scene_data("catheter_tube")
    data["solver"] = {"name": "dynamic"}
    for surface, expected in (("centerline", 0.0), ("catheter", 2.8e-4)):
        data["contact"]["surface"] = surface
        sim = Simulation.from_dict(data, base_dir=find_scene("catheter_tube").parent)
        assert sim.stepper._wall.offset == pytest.approx(expected)


def test_dynamic_settings_are_validated_with_the_key_named():
    assert parse_settings("dynamic", {"name": "dynamic"}).gamma == 0.6
    with pytest.raises(ValueError, match="solver.points"):
        parse_settings("dynamic", {"points": 1})
    with pytest.raises(ValueError, match="solver.contact"):
        parse_settings("dynamic", {"contact": "soft"})
    with pytest.raises(ValueError, match="solver.distance: the implicit contact needs 'taubin'"):
        parse_settings("dynamic", {"distance": "iterative"})
    assert parse_settings("dynamic", {}).friction_law == "sliding"
    assert parse_settings("dynamic", {"friction_law": "stick_slip"}).friction_law == "stick_slip"
    with pytest.raises(ValueError, match="solver.friction_law: must be one of sliding, stick_slip"):
        parse_settings("dynamic", {"friction_law": "viscous"})
    with pytest.raises(ValueError, match="solver.relax: unknown key"):
        parse_settings("dynamic", {"relax": 3})
    defaults = parse_settings("dynamic", {})
    assert (defaults.contact_damping, defaults.fluid_viscosity) == (NODE_CONTACT_DAMPING, BLOOD_VISCOSITY)
    assert parse_settings("dynamic", {"contact_damping": 0, "fluid_viscosity": 0}).fluid_viscosity == 0.0
    with pytest.raises(ValueError, match="solver.contact_damping"):
        parse_settings("dynamic", {"contact_damping": -1.0})
    with pytest.raises(ValueError, match="solver.fluid_viscosity"):
        parse_settings("dynamic", {"fluid_viscosity": 3.5})             # mPa s given as Pa s
    with pytest.raises(ValueError, match="hand stiffness: must be a finite number >= 0"):
        ProximalHand(np.eye(4), -1.0, 0.0, 0.0, 0.0)
