"""The dynamic clamped-free solvers from a scene file (solver: collocation with mode: dynamic, lagrangian_dynamic):
the shipped thesis scenes run through the façade and match the solvers driven directly, commands do not move the
clamp, bad settings are refused with the key named."""
import copy

import numpy as np
import pytest
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.collocation import CollocationLoads, DynamicCollocation
from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian
from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.newton import JacobianReuse
from catheter_sim_ros.scene import find_scene


def _scene(name):
    return yaml.safe_load(find_scene(name).read_text())


def test_the_cantilever_scene_is_the_collocation_solver_in_time():
    sim = Simulation.from_yaml("cantilever")
    states = [sim.step(0.01) for _ in range(5)]                   # 5 ticks of 5 Newmark steps of 2 ms
    assert all(s.converged for s in states)
    rod = sim.scene.rod
    solver = DynamicCollocation(rod, 30, CollocationLoads(tip_force=(0.0, 0.0, -10.0)), time_step=0.002)
    state, reuse, tips = solver.rest(np.zeros(solver.size)), JacobianReuse(), []
    for _ in range(25):
        result, state = solver.step(state, reuse=reuse)
        tips.append(result.tip_pose[:3, 3])
    np.testing.assert_allclose([s.tip_position for s in states], np.array(tips)[4::5], atol=1e-9)
    # the clamp carries the tip force and the inertia of the rod: not the static reaction
    assert abs(states[-1].base_wrench[2] - 10.0) > 0.5


def test_the_bent_rod_scene_starts_static_and_is_released():
    sim = Simulation.from_yaml("bent_release")
    start = sim.state.tip_position.copy()
    static = DynamicLagrangian(sim.scene.rod, StrainBasis(8), CollocationLoads(tip_force=(0.0, 0.0, -5.0)),
                               max_segment_length=0.005).solve_static(steps=10)
    np.testing.assert_allclose(start, static.evaluation.tip_pose[:3, 3], atol=1e-9)
    np.testing.assert_allclose(sim.state.base_wrench[:3], [0.0, 0.0, -5.0], atol=1e-9)   # the clamp holds the load
    state = sim.step(0.01)
    assert state.converged
    assert state.tip_position[2] > start[2] + 0.005                 # released: the tip springs back up


def test_the_chebyshev_node_set_is_a_solver_setting():
    """``nodes: roots`` runs the thesis' nodes (3.8): the same solver as driven directly, and a tip within 1 nm of
    the default Lobatto nodes' after 10 ms (both converged discretisations of one rod; measured 2e-12 m)."""
    data = _scene("cantilever")
    tips = {}
    for node_set in ("roots", "lobatto"):
        data["solver"]["nodes"] = node_set
        sim = Simulation.from_dict(copy.deepcopy(data))
        tips[node_set] = sim.step(0.01).tip_position
    solver = DynamicCollocation(sim.scene.rod, 30, CollocationLoads(tip_force=(0.0, 0.0, -10.0)), time_step=0.002,
                                node_set="roots")
    state = solver.rest(np.zeros(solver.size))
    for _ in range(5):
        result, state = solver.step(state)
    np.testing.assert_allclose(tips["roots"], result.tip_pose[:3, 3], atol=1e-9)
    gap = np.linalg.norm(tips["roots"] - tips["lobatto"])
    assert 0.0 < gap < 1e-9, gap


def test_commands_do_not_move_the_clamp():
    sim = Simulation.from_yaml("cantilever")
    sim.command(insertion_rate=-0.01, rotation_rate=0.5)
    state = sim.step(0.01)
    assert not state.converged
    assert "keeps its clamp" in state.message
    assert state.inserted_length == pytest.approx(1.0) and state.base_rotation == pytest.approx(0.0)


@pytest.mark.parametrize("change, match", [
    ({"time_step": 0.0}, r"solver\.time_step: must be in \(0\.0, 0\.1\]"),
    ({"start": "moving"}, r"solver\.start: must be one of rest, static"),
    ({"release_at": -1.0}, r"solver\.release_at: must be in \[0\.0, inf\]"),
    ({"gamma": 0.2}, r"solver\.gamma"),
    ({"mode": "fast"}, r"solver\.mode: must be one of static, dynamic"),
    ({"dampign": 1.0}, r"solver\.dampign: unknown key"),
    ({"nodes": "gauss"}, r"solver\.nodes: must be one of lobatto, roots"),
])
def test_bad_dynamic_settings_name_the_key(change, match):
    data = _scene("cantilever")
    data["solver"].update(change)
    with pytest.raises(ValueError, match=match):
        Simulation.from_dict(copy.deepcopy(data))


def test_lagrangian_dynamic_has_no_points_and_refuses_a_vessel():
    data = _scene("bent_release")
    data["solver"]["points"] = 30
    with pytest.raises(ValueError, match=r"solver\.points: unknown key"):
        Simulation.from_dict(copy.deepcopy(data))
    data = _scene("bent_release")
    data["vessel"] = {"type": "sphere", "center": [0, 0, 0], "radius": 1.0}
    with pytest.raises(ValueError, match="without a vessel"):
        Simulation.from_dict(data)
