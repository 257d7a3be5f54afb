"""The analytic Jacobian (5.22)-(5.35) against central finite differences, on random
configurations in contact: equilibria of the built-in scenes, perturbed at random."""
import numpy as np
import pytest
from scipy.linalg import expm

from catheter_sim_ros import Simulation
from catheter_sim_ros.lie import hat3
from catheter_sim_ros.scene import scene_data


def _fd_jacobian(solver, q, L, g0, anchors, step=1e-7):
    J = np.empty((q.size, q.size))
    for b in range(q.size):
        h = step * max(1.0, abs(q[b]))
        e = np.zeros(q.size)
        e[b] = h
        J[:, b] = (solver.evaluate(q + e, L, g0, anchors, jacobian=False).residual
                   - solver.evaluate(q - e, L, g0, anchors, jacobian=False).residual) / (2 * h)
    return J


def _scene(name, **changes):
    data = scene_data(name)
    for dotted, value in changes.items():
        d = data
        *path, last = dotted.split(".")
        for p in path:
            d = d.setdefault(p, {})
        d[last] = value
    return Simulation.from_dict(data)


def _equilibrium(sim, inserted, rotation):
    st = sim.move_to(insertion=inserted, rotation=rotation)
    assert st.converged
    assert st.inserted_length == pytest.approx(inserted) and st.base_rotation == pytest.approx(rotation)
    return st


CASES = {
    "helix_cosserat": dict(name="helix_tube", inserted=0.5, changes={"loads.gravity": [0, 0, -9.81]}),
    "helix_friction": dict(name="helix_tube", inserted=0.45, changes={"contact.friction": 0.3,
                                                                      "contact.slip_length": 1e-3}),
    "catheter_two_sections": dict(name="catheter_tube", inserted=0.07, changes={"catheter.sections": [
        {"length": 0.08, "outer_radius": 2.8e-4, "youngs_modulus": 3e8, "poissons_ratio": 0.49},
        {"length": 0.02, "outer_radius": 2.5e-4, "youngs_modulus": 5e7, "poissons_ratio": 0.45}]}),
    # lumen contact: the gap at the surface of two sections of different radii, with friction
    "catheter_surface_two_sections_friction": dict(name="catheter_tube", inserted=0.07, changes={
        "contact.surface": "catheter", "contact.friction": 0.2, "catheter.sections": [
            {"length": 0.08, "outer_radius": 4.0e-4, "youngs_modulus": 3e8, "poissons_ratio": 0.49},
            {"length": 0.02, "outer_radius": 2.5e-4, "youngs_modulus": 5e7, "poissons_ratio": 0.45}]}),
    # contact nodes at fixed distances from the insertion point (trapezoid weights), lumen contact, friction
    "catheter_fixed_contact_grid": dict(name="catheter_tube", inserted=0.09, changes={
        "contact.grid": "fixed", "contact.surface": "catheter", "contact.friction": 0.2}),
    # few contact nodes on a finer kinematic grid: segments split between contact nodes, lumen contact, friction
    "catheter_split_kinematic_grid": dict(name="catheter_tube", inserted=0.08, changes={
        "contact.nodes": 12, "model.max_segment_length": 2.5e-3, "contact.surface": "catheter",
        "contact.friction": 0.2}),
    # the thesis' distance (4.32)-(4.34) in the lumen gap, on the fixed grid, with friction in twist
    "catheter_jtip_ray_distance_fixed_grid_friction": dict(name="catheter_tube", inserted=0.06, changes={
        "catheter.tip": {"shape": "j", "radius": 0.006, "angle": 1.2}, "contact.grid": "fixed",
        "contact.surface": "catheter", "contact.friction": 0.2, "contact.distance": "ray",
        "loads.tip_force": [0.0, 1e-4, 0.0]}),
    "catheter_jtip_friction": dict(name="catheter_tube", inserted=0.06, changes={
        "catheter.tip": {"shape": "j", "radius": 0.006, "angle": 1.2},
        "contact.friction": 0.2, "loads.tip_force": [0.0, 1e-4, 0.0]}),
    # catheter_tube's contact law is softplus: the same with the thesis' SiLU, at the catheter's surface
    "catheter_jtip_friction_silu_surface": dict(name="catheter_tube", inserted=0.06, changes={
        "catheter.tip": {"shape": "j", "radius": 0.006, "angle": 1.2}, "contact.law": "silu",
        "contact.surface": "catheter", "contact.friction": 0.2, "loads.tip_force": [0.0, 1e-4, 0.0]}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_analytic_jacobian_matches_central_differences(case):
    spec = CASES[case]
    sim = _scene(spec["name"], **spec["changes"])
    st = _equilibrium(sim, spec["inserted"], 0.8)
    rng = np.random.default_rng(len(case))
    solver = sim.stepper.rod
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    anchors = sim.stepper._anchors_for(L)
    if anchors is not None:                      # slipped anchors, in position and in twist
        positions, frames = anchors
        tilt = hat3(rng.normal(size=positions.shape) * 0.05)
        anchors = (positions + rng.normal(size=positions.shape) * 2e-5, frames @ expm(tilt))
    for trial in range(2):
        q = st.q * (1 + 0.05 * rng.normal(size=st.q.size)) + 0.02 * rng.normal(size=st.q.size) * np.abs(st.q).max()
        ev = solver.evaluate(q, L, g0, anchors)
        assert np.sum(ev.gap > 0) >= 2, "configuration should be in contact"
        Jfd = _fd_jacobian(solver, q, L, g0, anchors)
        err = np.abs(ev.jacobian - Jfd).max() / np.abs(Jfd).max()
        assert err <= 1e-6, (case, trial, err)


def test_gap_jacobian_matches_finite_differences_and_the_convexification_is_psd():
    """The contact step limiter and the convexified tangent use d gap / dq: check it against central
    differences, and that the correction is symmetric, positive semi-definite, of rank = the number of
    nodes in the SiLU attraction well, and exactly zero when no node is in it."""
    from catheter_sim_ros.contact import silu

    sim = _scene("catheter_tube", **{"contact.law": "silu"})
    st = _equilibrium(sim, 0.06, 0.3)
    solver = sim.stepper.rod
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    ev = solver.evaluate(st.q, L, g0, None)
    Jg_fd = np.empty_like(ev.gap_jacobian)
    for b in range(st.q.size):
        h = 1e-7 * max(1.0, abs(st.q[b]))
        e = np.zeros(st.q.size)
        e[b] = h
        Jg_fd[:, b] = (solver.evaluate(st.q + e, L, g0, None, jacobian=False).gap
                       - solver.evaluate(st.q - e, L, g0, None, jacobian=False).gap) / (2 * h)
    # the wall Hessian (in d gap / dr) is computed only where z phi > -40; farther nodes get -w alone,
    # which is all the step limiter needs from them
    near = solver.contact.activation * ev.gap > -40.0
    assert near.sum() >= 3
    err = np.abs(ev.gap_jacobian[near] - Jg_fd[near]).max() / np.abs(Jg_fd[near]).max()
    assert err <= 1e-6, err
    # put two nodes into the attraction well by shifting the gaps the correction sees
    z = solver.contact.activation
    ev.gap = np.full_like(ev.gap, -1.0)
    assert np.all(solver._attraction_convexification(ev) == 0.0)
    ev.gap[[5, 20]] = -2.4 / z                  # a'(phi) < 0 there
    C = solver._attraction_convexification(ev)
    _, da = silu(ev.gap[[5, 20]], z)
    assert np.all(da < 0)
    expected = sum(-solver.contact.stiffness * d * np.outer(ev.gap_jacobian[i], ev.gap_jacobian[i])
                   for i, d in zip((5, 20), da))
    np.testing.assert_allclose(C, expected, rtol=1e-12, atol=0)
    eig = np.linalg.eigvalsh(C)
    assert eig.min() >= -1e-12 * eig.max() and np.sum(eig > 1e-9 * eig.max()) == 2


def test_grazing_j_tip_converges_with_the_convexified_tangent(monkeypatch, carotid_centerline):
    """A J tip twisted onto a branch wall of the carotid scene (centreline gap): the secant predictor leaves the tip
    node in the attraction well (no force, negative contact stiffness), where the exact Newton tangent points
    away from the wall and stalls. The convexified tangent converges from there."""
    from catheter_sim_ros import quasi_static
    from catheter_sim_ros.contact import silu

    sim = carotid_centerline()
    for k in range(1093):
        sim.command(insertion_rate=0.004, rotation_rate=0.0 if k < 500 else (0.5 if k < 1000 else -0.5))
        assert sim.step(0.01).converged
    L, th = sim.stepper._good.L + 0.004 * 0.01, sim.stepper._good.theta - 0.5 * 0.01
    q0 = sim.stepper._predict(L, th)
    solver = sim.stepper.rod
    ev = solver.evaluate(q0, L, sim.pose(th), sim.stepper._anchors_for(L))
    _, da = silu(ev.gap, solver.contact.activation)
    assert np.any(da < 0), "the predictor should start with a node in the well"
    settings = sim.scene.solver.equilibrium
    res = solver.equilibrium(q0, L, sim.pose(th), sim.stepper._anchors_for(L), settings)
    assert res.converged and res.iterations <= 8, (res.iterations, res.message)
    monkeypatch.setattr(quasi_static, "CONVEXIFY_ABOVE", np.inf)     # the exact tangent only
    exact = solver.equilibrium(q0, L, sim.pose(th), sim.stepper._anchors_for(L), settings)
    assert not exact.converged or exact.iterations > res.iterations
