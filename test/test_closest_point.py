"""Contact at the deepest point between contact nodes (``contact.closest_point``): the Hermite curve, the point's
place against the wall field sampled densely, the weights it moves, and its exact Jacobian."""
import math

import numpy as np
import pytest

from catheter_sim_ros import Simulation
from catheter_sim_ros.contact import ContactParams, hermite_basis
from catheter_sim_ros.scene import find_scene, scene_data
from test_jacobian import _fd_jacobian


def _carotid(closest_point=True, **contact):
    data = scene_data("carotid")
    data["contact"]["closest_point"] = closest_point
    data["contact"].update(contact)
    return Simulation.from_dict(data, base_dir=find_scene("carotid").parent)


@pytest.fixture(scope="module")
def corner_state():
    """The thesis catheter turned to the external carotid, 70 mm in: it wraps the fork's corner between two
    contact nodes and presses there."""
    sim = _carotid()
    st = sim.move_to(insertion=0.07, rotation=math.pi)
    assert st.converged
    return sim, st


def test_hermite_curve_meets_its_ends_and_tangents():
    rng = np.random.default_rng(1)
    ends = rng.normal(size=(4, 4, 3))
    length = np.array([1e-3, 2e-3, 5e-3, 1e-2])
    for sigma, end_point, end_tangent in ((0.0, 0, 1), (1.0, 2, 3)):
        basis = hermite_basis(np.full(4, sigma), length)
        curve = np.einsum("sdk,ski->sdi", basis, ends)
        np.testing.assert_allclose(curve[:, 0], ends[:, end_point], atol=1e-15)
        np.testing.assert_allclose(curve[:, 1], length[:, None] * ends[:, end_tangent], atol=1e-15)
    # the sigma derivatives are those of the curve itself
    sigma, h = np.array([0.1, 0.35, 0.6, 0.9]), 1e-6
    curve = lambda s: np.einsum("sdk,ski->sdi", hermite_basis(s, length), ends)  # noqa: E731
    fd = (curve(sigma + h) - curve(sigma - h)) / (2 * h)
    np.testing.assert_allclose(fd[:, 0], curve(sigma)[:, 1], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(fd[:, 1], curve(sigma)[:, 2], rtol=1e-8, atol=1e-12)


def test_closest_point_needs_the_fixed_grid_and_no_friction():
    with pytest.raises(ValueError, match="contact.closest_point.*grid: fixed"):
        ContactParams(closest_point=True)
    with pytest.raises(ValueError, match="contact.closest_point.*friction"):
        ContactParams(closest_point=True, grid="fixed", friction=0.1)
    with pytest.raises(ValueError, match="contact.closest_point"):
        _carotid(closest_point="yes")


def test_the_point_is_where_the_segment_is_deepest_and_the_weights_are_conserved(corner_state):
    sim, st = corner_state
    rod = sim.stepper.rod
    ev = rod.evaluate(st.q, st.inserted_length, sim.pose(st.base_rotation), None)
    peaks = ev.peaks
    assert peaks is not None
    pressing = np.flatnonzero((peaks.peaks.gap > 0) & (peaks.blend > 0.99))
    assert pressing.size >= 1
    grid = rod.prepare(st.inserted_length)[0]
    # the weight the peaks take is the weight their nodes give up
    assert peaks.weight.sum() + peaks.peak_weight.sum() == pytest.approx(grid.contact_weight.sum(), rel=1e-12)
    assert np.all(peaks.weight >= 0) and np.all(peaks.peak_weight >= 0)
    c = grid.contact
    r, t = ev.kin.positions[c], ev.kin.rotations[c][:, :, 0]
    for i in pressing:
        a, b = peaks.left[i], peaks.right[i]
        delta = grid.X[c[b]] - grid.X[c[a]]
        sigma = np.linspace(0.0, 1.0, 4001)
        ends = np.repeat(np.stack((r[a], t[a], r[b], t[b]))[None], sigma.size, axis=0)
        curve = np.einsum("sk,ski->si", hermite_basis(sigma, np.full(sigma.size, delta))[:, 0], ends)
        radius = sim.scene.rod.contact_radius_at(np.array([grid.X[c[a]]]))[0]
        gap = sim.scene.wall.evaluate(curve, hessian=False).distance + radius
        best = sigma[np.argmax(gap)]
        # Newton puts the point at the dense maximum (sampled every 0.5 um) and its depth on the deepest point's
        assert abs(peaks.peaks.sigma[i] - best) < 2.5e-4, (i, peaks.peaks.sigma[i], best)
        assert peaks.peaks.gap[i] == pytest.approx(gap.max(), abs=1e-7)
        # and the nodes of the segment are well off the wall: it touches between them
        assert max(ev.gap[a], ev.gap[b]) < peaks.peaks.gap[i] - 1e-5


def _fd(solver, q, L, g0):
    # a step of 3e-7: the deepest point's place carries the wall field's round-off (~1e-14 of a segment, amplified
    # by the flat top of the gap profile), which 1e-7 turns into noise of 8e-7, while at 1e-6 the truncation error
    # of the peaks' stiff contact is 1.4e-6 (at 3e-7: 2e-7)
    return _fd_jacobian(solver, q, L, g0, None, step=3e-7)


def test_the_peaks_jacobian_matches_central_differences(corner_state):
    """The part of the residual and its Jacobian that the peaks change (with against without them), so the check
    is not drowned by the rest of the rod's Jacobian."""
    sim, st = corner_state
    with_peaks = sim.stepper.rod
    without = _carotid(closest_point=False).stepper.rod
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    rng = np.random.default_rng(7)
    for trial in range(3):
        q = st.q * (1 + 0.01 * trial * rng.normal(size=st.q.size))
        ev = with_peaks.evaluate(q, L, g0, None)
        assert ev.peaks is not None and np.any(ev.peaks.peaks.gap > 0)
        dJ = ev.jacobian - without.evaluate(q, L, g0, None).jacobian
        dJ_fd = _fd(with_peaks, q, L, g0) - _fd(without, q, L, g0)
        scale = np.abs(dJ_fd).max()
        assert scale > 1e-3 * np.abs(ev.jacobian).max(), "the peaks should change the Jacobian"
        err = np.abs(dJ - dJ_fd).max() / scale
        assert err <= 1e-6, (trial, err)


def test_node_weights_follow_the_trapezoid_rule_and_the_blend_grows_with_the_youngest_node():
    sim = _carotid()
    rod = sim.stepper.rod
    spacing = sim.scene.contact.spacing
    for L in np.linspace(0.0101, 0.0139, 40):           # across the births at 12 mm
        grid = rod.prepare(L)[0]
        blend, weight = grid.segment_blend, grid.contact_weight
        assert np.all(weight >= 0) and np.all((blend >= 0) & (blend <= 1))
        assert weight.sum() == pytest.approx(L / spacing, rel=1e-9)     # the trapezoid rule's total
        age = (L - (grid.X[grid.contact[-2]] - grid.s)) / spacing
        assert weight[-1] == 0.5 and weight[-2] == pytest.approx(age, abs=1e-9)
        assert blend[-1] == 0.0 and blend[-2] == pytest.approx(min(age, 1.0), abs=1e-9)
        assert np.all(blend[:-2] == 1.0)


def test_the_compiled_search_matches_the_numpy_reference(corner_state):
    sim, st = corner_state
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    out = {}
    for compiled in (True, False):
        rod = _carotid().stepper.rod
        rod.compiled = compiled
        out[compiled] = rod.evaluate(st.q, L, g0, None)
    a, b = out[True].peaks, out[False].peaks
    np.testing.assert_array_equal(a.left, b.left)
    for name in ("sigma", "gap", "dsigma", "point"):
        np.testing.assert_allclose(getattr(a.peaks, name), getattr(b.peaks, name), rtol=1e-9, atol=1e-15,
                                   err_msg=name)
    np.testing.assert_allclose(out[True].jacobian, out[False].jacobian, rtol=1e-9,
                               atol=1e-9 * np.abs(out[False].jacobian).max())


def test_a_run_with_contact_between_nodes_repeats_bit_for_bit():
    """``catheter_log verify`` replays a run and expects the same states: the search keeps no state between
    evaluations."""
    runs = []
    for _ in range(2):
        sim = _carotid()
        sim.move_to(insertion=0.068, rotation=math.pi)
        qs = []
        for _ in range(30):
            sim.command(insertion_rate=0.01, rotation_rate=0.5)
            st = sim.step(0.01)
            assert st.converged
            qs.append(st.q.copy())
        ev = sim.stepper.rod.evaluate(st.q, st.inserted_length, sim.pose(st.base_rotation), None)
        assert ev.peaks is not None and np.any(ev.peaks.peaks.gap > 0), "the run should press between nodes"
        runs.append(np.array(qs))
    assert np.array_equal(runs[0], runs[1])
