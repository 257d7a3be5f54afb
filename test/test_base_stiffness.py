"""The tangent stiffness of the base wrench with respect to the device coordinates (haptic rendering):
against central differences of the equilibrium's base wrench, solved tightly at the neighbouring device poses."""
import math

import numpy as np
import pytest


from catheter_sim_ros import Simulation
from catheter_sim_ros.quasi_static import SolverSettings
from catheter_sim_ros.scene import find_scene, scene_data

#: The equilibria of the difference quotient are solved to this relative residual (the ticks' is 1e-8).
TIGHT = SolverSettings(max_iterations=50, tolerance=3e-11)
#: Difference steps of the equilibrium: the contact nodes move ~1e-4 of these (the rod is held by the wall),
#: so the contact law's 0.15 um bend does not limit them; the rotation response is smooth on the rod's scale.
LENGTH_STEP = 1e-7
ROTATION_STEP = 1e-3


def _scene(name, **sections):
    """A built-in scene with some of its sections updated."""
    path = find_scene(name)
    data = scene_data(path)
    for key, changes in sections.items():
        data[key] = {**data.get(key, {}), **changes}
    return Simulation.from_dict(data, base_dir=path.parent)


def _equilibrium_differences(sim, tight=TIGHT, length_step=LENGTH_STEP):
    """d base_wrench / d (L, theta) (6, 2) by central differences of tightly solved equilibria, with the
    friction anchors of the current equilibrium held."""
    stepper = sim.stepper
    good = stepper._good
    cols = []
    for du in ((length_step, 0.0), (0.0, ROTATION_STEP)):
        wrenches = []
        for sign in (1.0, -1.0):
            res = stepper.rod.equilibrium(good.q, good.L + sign * du[0], stepper.pose(good.theta + sign * du[1]),
                                          good.anchors, tight)
            assert res.converged, res.message
            wrenches.append(res.evaluation.base_wrench)
        cols.append((wrenches[0] - wrenches[1]) / (2.0 * max(du)))
    return np.stack(cols, axis=1)


def _relative_error(K, K_fd):
    """Largest error per column, relative to the column's largest entry."""
    return np.abs(K - K_fd).max(axis=0) / np.abs(K_fd).max(axis=0)


@pytest.mark.parametrize("rotation", [0.0, 1.2])
def test_stiffness_matches_differences_of_the_equilibrium_on_the_default_scene(rotation):
    sim = Simulation.from_yaml("carotid")
    st = sim.move_to(insertion=0.0752, rotation=rotation)
    assert st.converged and st.contact_gaps.size >= 1 and np.abs(st.base_wrench[:3]).max() > 1e-6
    K = sim.base_stiffness()
    assert K.shape == (6, 2) and st.base_stiffness is K
    K_fd = _equilibrium_differences(sim)
    assert np.abs(K_fd[:3, 0]).max() > 1e-3          # the wall pushes back: a stiffness worth rendering
    assert np.all(_relative_error(K, K_fd) <= 1e-5), (K, K_fd)


def test_stiffness_with_friction_anchors_and_gravity():
    """Friction held at its anchors (stick) and the weight of the inserted length, which grows with L."""
    sim = _scene("carotid", contact={"friction": 0.2}, loads={"gravity": [0.0, 0.0, -9.81]})
    st = sim.move_to(insertion=0.0752, rotation=1.2)
    assert st.converged and st.contact_gaps.size >= 1
    K = sim.base_stiffness()
    # the friction springs are stiff: Newton stalls near a relative residual of 5e-11 here, so the insertion
    # step is longer, for the solves' error to weigh less (1e-6 m: 1.1e-6, 1e-7 m: 9e-6)
    K_fd = _equilibrium_differences(sim, SolverSettings(max_iterations=50, tolerance=2e-10), length_step=1e-6)
    assert np.all(_relative_error(K, K_fd) <= 1e-5), _relative_error(K, K_fd)


def test_stiffness_at_a_node_birth_and_at_full_insertion_is_one_sided_and_finite():
    sim = Simulation.from_yaml("carotid")      # contact nodes every 2 mm: one is born at the tip at L = 76 mm
    st = sim.move_to(insertion=0.076, rotation=1.2)
    assert st.converged
    K = sim.base_stiffness()
    assert K is not None and np.all(np.isfinite(K))
    # the node weights have a kink at a birth, so the two one-sided derivatives differ a little
    assert np.all(_relative_error(K, _equilibrium_differences(sim)) <= 2e-2)
    st = sim.move_to(insertion=sim.length, rotation=1.2)
    assert st.inserted_length == sim.length
    assert np.all(np.isfinite(sim.base_stiffness()))


def test_a_free_rod_has_no_stiffness_and_asking_changes_no_state():
    sim = Simulation.from_yaml("carotid")
    assert np.array_equal(sim.base_stiffness(), np.zeros((6, 2)))   # straight in, nothing touches: no force
    # a run that fills every state's stiffness goes exactly as one that does not
    with_k, without = Simulation.from_yaml("carotid", stiffness=True), Simulation.from_yaml("carotid")
    for sim_ in (with_k, without):
        sim_.command(insertion_rate=0.05, rotation_rate=0.5)
    for _ in range(150):
        a, b = with_k.step(0.01), without.step(0.01)
        assert (a.base_stiffness is None) == a.relaxing and b.base_stiffness is None   # relaxing: no equilibrium
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.base_wrench, b.base_wrench)


def test_solvers_without_a_stiffness_give_none():
    sim = Simulation.from_yaml("cantilever")               # the dynamic collocation solver
    sim.step(0.002)
    assert sim.base_stiffness() is None and sim.state.base_stiffness is None
    assert not math.isnan(sim.state.residual)
