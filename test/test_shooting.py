"""The shooting method (thesis (2.20)-(2.22)): the exact circle, agreement with collocation in statics (a sectioned
J-tipped rod under world loads) and dynamics (the thesis' cantilever at 2 ms), fourth-order convergence in the
step, scenes with solver: shooting, bad input."""
import copy
import math

import numpy as np
import pytest
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.collocation import CollocationLoads, DynamicCollocation, StaticCollocation
from catheter_sim_ros.newton import JacobianReuse
from catheter_sim_ros.rod import RodModel, Section, TipShape
from catheter_sim_ros.scene import find_scene
from catheter_sim_ros.shooting import Shooting


def test_a_tip_moment_bends_the_rod_into_the_exact_circle():
    rod = RodModel.uniform(0.3, outer_radius=1e-3, youngs_modulus=1e8)
    EI = rod.sections[0].hookean_diagonal()[1]
    M = EI * math.pi / 0.3
    result = Shooting(rod, CollocationLoads(tip_moment=(0.0, M, 0.0)), max_step=0.01).solve_with_load_steps(4)
    assert result.converged
    np.testing.assert_allclose(result.evaluation.tip_pose[:3, 3], [0.0, 0.0, -2 * EI / M], atol=1e-6)
    np.testing.assert_allclose(result.x, [0.0, M, 0.0, 0.0, 0.0, 0.0], atol=1e-9 * M)


def test_statics_agree_with_collocation_and_converge_in_the_step():
    """Three pieces (two sections and a J tip), gravity and world tip loads, a tenth of those the collocation test
    uses (under the full ones single shooting fails half-way through the load, with Newton and with the thesis'
    hybrid Powell solver alike, while collocation converges): the tip against collocation with 24 nodes per
    piece, for integration steps of 20, 10 and 5 mm (measured errors 36, 7.2, 0.45 um)."""
    rod = RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                    Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                   TipShape("j", radius=0.03, angle=1.0))
    loads = CollocationLoads(gravity=(0.0, 0.0, -1.0), tip_force=(0.0, 2e-4, -1e-4), tip_moment=(0.0, 1e-5, 0.0))
    reference = StaticCollocation(rod, 24, loads).solve_with_load_steps(4).tip_pose[:3, 3]
    errors = []
    for step in (0.02, 0.01, 0.005):
        result = Shooting(rod, loads, max_step=step).solve_with_load_steps(4)
        assert result.converged, result.message
        errors.append(np.linalg.norm(result.evaluation.tip_pose[:3, 3] - reference))
    assert errors[-1] < 1e-6, errors
    assert errors[1] < errors[0] / 4 and errors[2] < errors[1] / 10, errors


def test_dynamics_agree_with_collocation_on_the_cantilever():
    """The thesis' cantilever at Delta t = 2 ms (where its shooting and collocation agree), 0.1 s."""
    rod = RodModel.uniform(1.0, shape="square", side=0.01, youngs_modulus=210e9, poissons_ratio=0.2, density=7800.0)
    loads = CollocationLoads(tip_force=(0.0, 0.0, -10.0))
    shooting = Shooting(rod, loads, max_step=0.02, time_step=0.002)
    collocation = DynamicCollocation(rod, 30, loads, time_step=0.002)
    s_state, c_state, reuse = shooting.rest(np.zeros(6)), collocation.rest(np.zeros(collocation.size)), JacobianReuse()
    worst, deepest = 0.0, 0.0
    for _ in range(50):
        s_result, s_state = shooting.step(s_state)
        c_result, c_state = collocation.step(c_state, reuse=reuse)
        assert s_result.converged and c_result.converged
        worst = max(worst, np.linalg.norm(s_result.evaluation.tip_pose[:3, 3] - c_result.tip_pose[:3, 3]))
        deepest = max(deepest, -c_result.tip_pose[2, 3])
    assert deepest > 0.03
    assert worst < 1e-6, worst


def test_a_diverging_shot_is_reported_not_raised():
    rod = RodModel.uniform(1.0, outer_radius=1e-3, youngs_modulus=1e8)
    result = Shooting(rod, CollocationLoads(tip_force=(0.0, 0.0, -50.0))).solve(max_iterations=2)
    assert not result.converged and result.message


@pytest.mark.parametrize("kwargs, match", [(dict(max_step=0.0), "shooting max_step"),
                                           (dict(start=2.0), "shooting start"),
                                           (dict(time_step=-1.0), "newmark dt"),
                                           (dict(base=np.zeros((4, 4))), "shooting base")])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Shooting(RodModel.uniform(1.0, outer_radius=1e-3, youngs_modulus=1e8), **kwargs)


def _cantilever_scene():
    return yaml.safe_load(find_scene("cantilever").read_text())


def test_scenes_with_solver_shooting():
    data = _cantilever_scene()
    data["solver"] = {"name": "shooting", "mode": "dynamic", "time_step": 0.002, "max_step": 0.02}
    dynamic = Simulation.from_dict(copy.deepcopy(data))
    data["solver"] = {"name": "collocation", "mode": "dynamic", "time_step": 0.002, "points": 30}
    reference = Simulation.from_dict(copy.deepcopy(data))
    for _ in range(3):
        a, b = dynamic.step(0.01), reference.step(0.01)
        assert a.converged and b.converged
        np.testing.assert_allclose(a.tip_position, b.tip_position, atol=1e-6)
    # static: the clamp follows the device; the equilibrium under the tip force at every inserted length
    data["solver"] = {"name": "shooting", "max_step": 0.02}
    data["insertion"]["initial_length"] = 0.5
    sim = Simulation.from_dict(copy.deepcopy(data))
    sim.command(insertion_rate=0.05)
    state = sim.step(0.1)
    assert state.converged and state.inserted_length == pytest.approx(0.505)
    EI = sim.scene.rod.sections[0].hookean_diagonal()[1]
    assert state.tip_position[2] == pytest.approx(-10.0 * 0.505 ** 3 / (3 * EI), rel=2e-3)   # small deflection
    np.testing.assert_allclose(state.base_wrench[:3], [0.0, 0.0, -10.0], atol=1e-9)
    data["solver"] = {"name": "shooting", "points": 3}
    with pytest.raises(ValueError, match=r"solver\.points: unknown key"):
        Simulation.from_dict(data)


def test_world_distributed_and_follower_loads_agree_across_the_three_solvers():
    """A distributed world-frame wrench (3.27) and a follower tip wrench: shooting against collocation; the
    distributed wrench also against the Lagrangian model (which takes no follower loads)."""
    from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian

    rod = RodModel.uniform(0.5, outer_radius=1e-3, youngs_modulus=2e8, density=1000.0)
    loads = CollocationLoads(distributed_wrench=(0.0, 0.0, 2e-4, 0.0, 0.0, -5e-3),
                             follower_tip_wrench=(0.0, 1e-4, 0.0, 0.0, 0.0, 0.0))
    tip = StaticCollocation(rod, 16, loads).solve_with_load_steps(4).tip_pose[:3, 3]
    shot = Shooting(rod, loads, max_step=0.005).solve_with_load_steps(4)
    assert shot.converged
    assert np.linalg.norm(shot.evaluation.tip_pose[:3, 3] - tip) < 1e-7
    assert np.linalg.norm(tip - [0.5, 0.0, 0.0]) > 0.05                   # a large deflection
    world = CollocationLoads(distributed_wrench=loads.distributed_wrench)
    reference = StaticCollocation(rod, 16, world).solve_with_load_steps(4).tip_pose[:3, 3]
    lagrangian = DynamicLagrangian(rod, loads=world, max_segment_length=0.0025).solve_static(steps=4)
    assert lagrangian.converged
    # the Lagrangian lumps the distributed load on its nodes: second order in the segment length
    assert np.linalg.norm(lagrangian.evaluation.tip_pose[:3, 3] - reference) < 2e-5


def test_scene_loads_for_the_clamped_solvers_only():
    data = _cantilever_scene()
    data["solver"] = {"name": "collocation", "points": 16}
    data["loads"] = {"follower_tip_wrench": [0, 0, 0, 0, 0, -10.0], "distributed_wrench": [0, 0, 0, 0, 0, -1.0]}
    sim = Simulation.from_dict(copy.deepcopy(data))
    assert sim.state.converged and sim.state.tip_position[2] < -1e-3
    data["solver"] = {"name": "newton"}
    with pytest.raises(ValueError, match=r"loads\.follower_tip_wrench: only the clamped solvers"):
        Simulation.from_dict(copy.deepcopy(data))
    data["loads"] = {"distributed_wrench": [0, 0, 1]}
    with pytest.raises(ValueError, match=r"loads\.distributed_wrench: must be a list of 6"):
        Simulation.from_dict(data)
