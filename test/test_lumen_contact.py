"""Contact at the catheter's surface (contact.surface: catheter): the gap is the Taubin distance plus the outer
radius of each node's section, with exact derivatives, and a catheter in a tube keeps its surface, not its
centreline, at the wall."""
import copy

import numpy as np
import pytest

from catheter_sim_ros import Simulation
from catheter_sim_ros.contact import ContactParams, contact_forces
from catheter_sim_ros.scene import scene_data

BASE = scene_data("catheter_tube")


def _sim(surface, **contact):
    data = copy.deepcopy(BASE)
    data["contact"].update(surface=surface, **contact)
    return Simulation.from_dict(data)


@pytest.mark.parametrize("law", ["silu", "softplus"])
def test_gap_is_shifted_by_the_offset_and_the_force_derivative_is_exact(law, rng):
    sim = _sim("centerline")
    wall = sim.scene.wall
    # points from 1.5 radii inside the wall to just through it, where a 0.3 mm offset matters
    st = sim.move_to(insertion=0.06)
    base = st.positions[::4]
    sample = wall.evaluate(base, hessian=False)
    normal, distance = sample.normal, sample.zeta / sample.grad_norm
    r = base + (distance[:, None] + rng.uniform(-1e-5, 4e-4, size=(base.shape[0], 1))) * normal
    offset = rng.uniform(2e-4, 4e-4, size=r.shape[0])
    params = ContactParams(stiffness=1000.0, activation=6.5e6, friction=0.2, slip_length=1e-5, surface="catheter",
                           law=law)
    anchors = r + rng.normal(size=r.shape) * 1e-5
    f0, _, gap0, dgap0 = contact_forces(r, wall, params, anchors)
    f, D, gap, dgap = contact_forces(r, wall, params, anchors, offset=offset)
    assert np.allclose(gap, gap0 + offset, rtol=0, atol=1e-15)
    # d gap / dr is the Taubin distance's (where the centreline law also computed its Hessian)
    both = params.activation * gap0 > -40.0
    assert both.any() and np.array_equal(dgap[both], dgap0[both])
    assert np.any(gap > 0) and np.any(gap0 < -20 / params.activation)   # the offset brings nodes into contact
    h = 1e-8
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fp = contact_forces(r + e, wall, params, anchors, derivatives=False, offset=offset)[0]
        fm = contact_forces(r - e, wall, params, anchors, derivatives=False, offset=offset)[0]
        fd = (fp - fm) / (2 * h)
        scale = np.abs(D).max()
        assert np.abs(D[:, :, i] - fd).max() <= 1e-6 * scale, i


def test_catheter_surface_stays_at_the_wall_where_the_centreline_model_lets_it_sink_by_its_radius():
    radius = BASE["catheter"]["sections"][0]["outer_radius"]
    out = {}
    for surface in ("centerline", "catheter"):
        sim = _sim(surface)
        st = sim.move_to(insertion=0.07)
        assert st.converged
        wall = sim.scene.wall
        sample = wall.evaluate(st.positions, hessian=False)
        out[surface] = (sample.zeta / sample.grad_norm, st)
    centre_c, st_c = out["centerline"]
    centre_s, st_s = out["catheter"]
    # centreline contact: the centreline reaches the wall (the catheter's surface would be a radius beyond it)
    assert centre_c.max() > -0.1 * radius
    # surface contact: the centreline stays about a radius inside, the surface penetrates little
    assert centre_s.max() < -0.9 * radius
    assert st_s.contact_gaps.size and st_s.contact_gaps.max() < 0.05 * radius
    assert st_s.contact_gaps.max() == pytest.approx(centre_s.max() + radius, abs=0.05 * radius)


def test_surface_must_be_a_known_choice():
    with pytest.raises(ValueError, match="contact.surface: must be one of centerline, catheter"):
        _sim("outer")


def test_surface_penetration_is_the_centreline_gap_plus_the_radius_at_nodes_and_between_them():
    from catheter_sim_ros.contact import surface_penetration
    sim = _sim("catheter")
    st = sim.move_to(insertion=0.07)
    rod, wall = sim.scene.rod, sim.scene.wall
    s, gaps = surface_penetration(wall, rod, st.arc_length, st.positions, st.inserted_length)
    sample = wall.evaluate(st.positions, hessian=False)
    radius = rod.contact_radius_at(rod.length - st.inserted_length + st.arc_length)
    assert np.array_equal(s, st.arc_length) and np.allclose(gaps, sample.zeta / sample.grad_norm + radius, atol=1e-15)
    # the nodes' contact gaps are the same measure (where the law reports contact)
    assert st.contact_gaps.size and gaps.max() == pytest.approx(st.contact_gaps.max(), abs=1e-9)
    # sampled every 50 um along the spline through the nodes: as deep at least as at the nodes, never far off
    dense_s, dense = surface_penetration(wall, rod, st.arc_length, st.positions, st.inserted_length,
                                         sample_spacing=5e-5)
    assert dense_s.size > 10 * s.size and dense.max() >= gaps.max() - 1e-6
    assert dense.max() < gaps.max() + 0.1 * radius.max()
    with pytest.raises(ValueError, match="sample_spacing: must be a finite length > 0 m"):
        surface_penetration(wall, rod, st.arc_length, st.positions, st.inserted_length, sample_spacing=0.0)
    # by the thesis' distance: the same side of the wall node for node, and each centreline point moved along its
    # normal by that distance lands on the wall; in the lumen Taubin's estimate reads the wall nearer than it is
    _, thesis = surface_penetration(wall, rod, st.arc_length, st.positions, st.inserted_length, estimate="thesis")
    centre = thesis - radius
    assert np.array_equal(np.sign(centre), np.sign(sample.zeta))
    # (where the ray misses the wall, at the fork, the Taubin estimate is kept)
    on_wall = np.abs(wall.evaluate(st.positions + centre[:, None] * sample.normal, hessian=False).zeta) < \
        1e-6 * wall.threshold
    near = np.abs(centre) < 0.5e-3                                       # the thesis catheter within 0.2 mm of touching
    assert near.sum() > 5 and on_wall[near].mean() > 0.8
    assert np.all(centre[near & on_wall] < gaps[near & on_wall] - radius[near & on_wall])
    with pytest.raises(ValueError, match="estimate: must be 'taubin' or 'thesis'"):
        surface_penetration(wall, rod, st.arc_length, st.positions, st.inserted_length, estimate="exact")


def _points_across_the_wall(sim, rng):
    """Contact nodes from inside the lumen to just through the curved tube's wall, and catheter radii there."""
    wall = sim.scene.wall
    base = sim.move_to(insertion=0.06).positions[::2]
    sample = wall.evaluate(base, hessian=False)
    r = base + (sample.zeta / sample.grad_norm + rng.uniform(-1e-5, 4e-4, size=base.shape[0]))[:, None] * \
        sample.normal
    return r, rng.uniform(2e-4, 4e-4, size=r.shape[0])


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("friction", [0.0, 0.2])
def test_ray_distance_gap_is_the_thesis_distance_and_its_derivatives_are_exact(compiled, friction, rng):
    """contact.distance: ray: the gap is the thesis' distance (4.32)-(4.34) plus the radius wherever the node can
    touch, d gap / dr and the force's derivative (through the implicit landing) match central differences, and
    inside the lumen the gap reads the wall farther than the Taubin gap does."""
    from catheter_sim_ros.contact import contact_response
    from catheter_sim_ros.surfaces import ray_distance

    sim = _sim("catheter")
    wall = sim.scene.wall
    r, offset = _points_across_the_wall(sim, rng)
    params = ContactParams(stiffness=1000.0, activation=6.5e6, friction=friction, slip_length=1e-5,
                           surface="catheter", law="softplus", distance="ray")
    taubin = ContactParams(stiffness=1000.0, activation=6.5e6, friction=friction, slip_length=1e-5,
                           surface="catheter", law="softplus")
    anchors = r + rng.normal(size=r.shape) * 1e-5
    res = contact_response(r, wall, params, anchors, offset=offset, compiled=compiled)
    ref = contact_response(r, wall, taubin, anchors, offset=offset, compiled=compiled)
    near = res.gap > -40.0 / params.activation
    assert near.sum() >= 4 and np.any(res.gap > 0)
    assert np.allclose(res.gap[near], ray_distance(wall, r[near]) + offset[near], rtol=0, atol=1e-12)
    # with the centreline in the lumen near the wall the Taubin estimate reads the wall nearer; a node farther
    # from it than the activation's reach reads out of contact (its ray stopped there, the activation < 1e-17)
    candidates = ref.gap > -40.0 / params.activation
    inside = candidates & (wall.evaluate(r, hessian=False).zeta < 0)
    assert inside.sum() >= 4 and np.all(res.gap[inside] <= ref.gap[inside])
    assert np.max(ref.gap[inside] - res.gap[inside]) > 1e-6
    assert np.all(res.gap[~near] <= -40.0 / params.activation)
    h = 1e-8
    scale = np.abs(res.D).max()
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        plus = contact_response(r + e, wall, params, anchors, derivatives=False, offset=offset, compiled=compiled)
        minus = contact_response(r - e, wall, params, anchors, derivatives=False, offset=offset, compiled=compiled)
        assert np.abs(res.D[:, :, i] - (plus.force - minus.force) / (2 * h)).max() <= 1e-6 * scale, i
        assert np.abs(res.dgap[near, i] - (plus.gap - minus.gap)[near] / (2 * h)).max() <= 1e-6, i
    # where the Taubin gap differs from the ray's, so does its slope: the derivative is not the Taubin one
    assert np.abs(res.dgap[near] - ref.dgap[near]).max() > 1e-3


def test_distance_is_a_checked_choice_and_excludes_the_closest_point_search():
    with pytest.raises(ValueError, match="contact.distance: must be one of taubin, ray"):
        ContactParams(distance="exact")
    with pytest.raises(ValueError, match="contact.closest_point: needs distance: taubin"):
        ContactParams(grid="fixed", closest_point=True, distance="ray")
    data = copy.deepcopy(BASE)
    data["contact"].update(surface="catheter", distance="ray")
    assert Simulation.from_dict(data).scene.contact.distance == "ray"
    data["contact"]["distance"] = "nearest"
    with pytest.raises(ValueError, match="contact.distance"):
        Simulation.from_dict(data)
