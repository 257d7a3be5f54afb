"""The analytic Jacobian (5.22)-(5.35) against central finite differences, on random
configurations in contact: equilibria of the built-in scenes, perturbed at random."""
import numpy as np
import pytest
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.scene import find_scene


def _fd_jacobian(solver, q, L, g0, anchors):
    J = np.empty((q.size, q.size))
    for b in range(q.size):
        h = 1e-7 * max(1.0, abs(q[b]))
        e = np.zeros(q.size)
        e[b] = h
        J[:, b] = (solver.evaluate(q + e, L, g0, anchors, jacobian=False).residual
                   - solver.evaluate(q - e, L, g0, anchors, jacobian=False).residual) / (2 * h)
    return J


def _scene(name, **changes):
    data = yaml.safe_load(open(find_scene(name)))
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
    "catheter_jtip_friction": dict(name="catheter_tube", inserted=0.06, changes={
        "catheter.tip": {"shape": "j", "radius": 0.006, "angle": 1.2},
        "contact.friction": 0.2, "loads.tip_force": [0.0, 1e-4, 0.0]}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_analytic_jacobian_matches_central_differences(case):
    spec = CASES[case]
    sim = _scene(spec["name"], **spec["changes"])
    st = _equilibrium(sim, spec["inserted"], 0.8)
    rng = np.random.default_rng(len(case))
    solver = sim.solver
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    anchors = sim._anchors_for(L)
    if anchors is not None:
        anchors = anchors + rng.normal(size=anchors.shape) * 2e-5
    for trial in range(2):
        q = st.q * (1 + 0.05 * rng.normal(size=st.q.size)) + 0.02 * rng.normal(size=st.q.size) * np.abs(st.q).max()
        ev = solver.evaluate(q, L, g0, anchors)
        assert np.sum(ev.gap > 0) >= 2, "configuration should be in contact"
        Jfd = _fd_jacobian(solver, q, L, g0, anchors)
        err = np.abs(ev.jacobian - Jfd).max() / np.abs(Jfd).max()
        assert err <= 1e-6, (case, trial, err)
