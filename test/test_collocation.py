"""Static clamped-free Chebyshev collocation (thesis §3.4): the analytic Jacobian against central differences, an
exact circle, agreement with the independent Lagrangian solver, convergence in the number of nodes, bad input."""
import math

import numpy as np
import pytest

from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import CollocationLoads, StaticCollocation
from catheter_sim_ros.lie import exp_so3
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod, SolverSettings
from catheter_sim_ros.rod import RodModel, Section, TipShape

WORLD = dict(gravity=(0.0, 0.0, -9.81), tip_force=(0.0, 2e-3, -1e-3), tip_moment=(0.0, 1e-4, 0.0))


def _two_sections_j_tip():
    """A stiff shaft and a soft distal section with a J tip: three pieces (a section end and the tip's start)."""
    return RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                     Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                    TipShape("j", radius=0.03, angle=1.0))


def test_analytic_jacobian_matches_central_differences(rng):
    loads = CollocationLoads(**WORLD, follower_tip_wrench=(1e-4, 2e-4, 0.0, 0.0, 1e-3, 0.0),
                             follower_distributed_wrench=(0.0, 1e-4, 0.0, 0.0, 0.0, 1e-2),
                             distributed_wrench=(2e-4, 0.0, -1e-4, 0.0, 3e-3, 1e-3))
    base = np.eye(4)
    base[:3, :3] = exp_so3(np.array([0.2, -0.4, 0.3]))
    base[:3, 3] = [0.01, 0.02, -0.03]
    solver = StaticCollocation(_two_sections_j_tip(), 6, loads, base=base)
    assert len(solver.pieces) == 3
    for trial in range(2):
        x = rng.normal(size=solver.size) * 2e-3
        ev = solver.evaluate(x)
        J = np.empty_like(ev.jacobian)
        for b in range(x.size):
            e = np.zeros(x.size)
            e[b] = 1e-7
            J[:, b] = (solver.evaluate(x + e, jacobian=False).residual
                       - solver.evaluate(x - e, jacobian=False).residual) / 2e-7
        err = np.abs(ev.jacobian - J).max() / np.abs(J).max()
        assert err <= 1e-6, (trial, err)


@pytest.mark.parametrize("points", [2, 8])
def test_a_tip_moment_bends_the_rod_into_the_exact_circle(points):
    rod = RodModel.uniform(0.3, outer_radius=1e-3, youngs_modulus=1e8)
    EI = rod.sections[0].hookean_diagonal()[1]
    M = EI * math.pi / 0.3                                      # a half circle of radius EI / M
    result = StaticCollocation(rod, points, CollocationLoads(tip_moment=(0.0, M, 0.0))).solve_with_load_steps(4)
    assert result.converged
    radius = EI / M
    np.testing.assert_allclose(result.tip_pose[:3, 3], [0.0, 0.0, -2 * radius], atol=1e-12)
    np.testing.assert_allclose(result.stress, np.outer([0, M, 0, 0, 0, 0], np.ones(result.stress.shape[1])),
                               atol=1e-12 * M)
    np.testing.assert_allclose(result.base_wrench, [0, M, 0, 0, 0, 0], atol=1e-12 * M)


def test_agrees_with_the_lagrangian_solver_and_converges_in_the_nodes():
    """Gravity and world-frame tip loads on the three-piece rod: collocation with 8, 12, 16, 24 nodes per piece
    against the strain-parameterised solver of ch. 5 (16 modes, 2.5 mm segments), an independent method."""
    rod = _two_sections_j_tip()
    tips = {m: StaticCollocation(rod, m, CollocationLoads(**WORLD)).solve_with_load_steps(4) for m in (8, 12, 16, 24)}
    assert all(r.converged for r in tips.values())
    tip = {m: r.tip_pose[:3, 3] for m, r in tips.items()}
    errors = [np.linalg.norm(tip[m] - tip[24]) for m in (8, 12, 16)]
    assert errors[0] > 1e-5 and errors[1] < 0.1 * errors[0] and errors[2] < 1e-7, errors
    lagrangian = QuasiStaticRod(rod, StrainBasis(16), None, None,
                                Loads(WORLD["gravity"], WORLD["tip_force"], WORLD["tip_moment"]),
                                max_segment_length=0.0025)
    res = lagrangian.equilibrium(np.zeros(lagrangian.size), rod.length, np.eye(4), None,
                                 SolverSettings(max_iterations=100, tolerance=1e-11))
    assert res.converged
    # the Lagrangian lumps the weight on its nodes (second order in the segment length): 1.5 um at 2.5 mm
    assert np.linalg.norm(res.evaluation.kin.positions[-1] - tip[24]) < 3e-6
    # the clamp carries the weight and the tip force
    weight = sum(s.density * s.area * s.length for s in rod.sections) * np.array(WORLD["gravity"])
    np.testing.assert_allclose(tips[24].base_wrench[3:], weight + np.array(WORLD["tip_force"]), atol=1e-9)


def test_a_solve_that_cannot_converge_reports_it():
    rod = RodModel.uniform(0.3, outer_radius=1e-3, youngs_modulus=1e8)
    solver = StaticCollocation(rod, 8, CollocationLoads(tip_force=(0.0, 0.0, -5.0)))
    result = solver.solve(max_iterations=1)
    assert not result.converged and "no convergence in 1 iterations" in result.message


@pytest.mark.parametrize("kwargs, match", [
    ({"points": 1}, r"collocation\.points: must be an integer in \[2, 500\]"),
    ({"base": np.ones((4, 4))}, "collocation base: must be a 4x4 homogeneous transform"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StaticCollocation(RodModel.uniform(0.3, outer_radius=1e-3, youngs_modulus=1e8), **kwargs)


def test_bad_loads_are_refused():
    with pytest.raises(ValueError, match=r"loads\.tip_force: must be a list of 3 finite numbers"):
        CollocationLoads(tip_force=(0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match=r"loads\.follower_tip_wrench: must be a list of 6"):
        CollocationLoads(follower_tip_wrench=(0.0, 1.0, 0.0))


def _clamped_scene(solver):
    from catheter_sim_ros.scene import scene_data

    data = scene_data("catheter_tube")
    data["vessel"] = {"type": "none"}
    data["catheter"]["tip"] = {"shape": "j", "radius": 0.01, "angle": 1.0}
    data["model"] = {"strains": "cosserat", "modes": 12, "max_segment_length": 0.0025}
    data["loads"] = {"gravity": [0.0, 0.0, -9.81], "tip_force": [0.0, 1e-3, 0.0]}
    data["solver"] = solver
    return data


def test_the_collocation_stepper_runs_a_scene_and_agrees_with_newton():
    """``solver: collocation`` on a clamped J-tipped catheter under gravity and a tip force, driven through the
    façade: insertion and rotation give the same tips and base wrenches as the Lagrangian Newton path."""
    from catheter_sim_ros import Simulation

    col = Simulation.from_dict(_clamped_scene({"name": "collocation", "points": 14}))
    new = Simulation.from_dict(_clamped_scene({"name": "newton", "tolerance": 1e-10}))
    for insertion, rotation in ((0.04, 0.0), (0.07, 0.6), (0.09, -0.4)):
        a = col.move_to(insertion=insertion, rotation=rotation)
        b = new.move_to(insertion=insertion, rotation=rotation)
        assert a.converged and b.converged
        assert a.inserted_length == pytest.approx(insertion) and a.base_rotation == pytest.approx(rotation)
        # 5-9e-6 of the inserted length, falling to 2e-6 as the Lagrangian's modes and segments are refined
        assert np.linalg.norm(a.tip_position - b.tip_position) < 1.5e-5 * insertion
        np.testing.assert_allclose(a.base_wrench, b.base_wrench, rtol=0, atol=1e-4 * np.abs(b.base_wrench).max())


def test_the_collocation_stepper_refuses_a_vessel_and_bad_settings():
    from catheter_sim_ros import Simulation
    from catheter_sim_ros.scene import scene_data

    data = scene_data("catheter_tube")
    data["solver"] = {"name": "collocation"}
    with pytest.raises(ValueError, match="collocation solves a clamped rod without a vessel"):
        Simulation.from_dict(data)
    with pytest.raises(ValueError, match=r"solver\.points: must be in \[2, 500\]"):
        Simulation.from_dict(_clamped_scene({"name": "collocation", "points": 1}))
    with pytest.raises(ValueError, match=r"solver\.damping: unknown key"):
        Simulation.from_dict(_clamped_scene({"name": "collocation", "damping": 1e-3}))


@pytest.mark.parametrize("past", [1e-7, 4e-5, 1e-3])
def test_a_clamp_just_past_a_breakpoint_converges(past):
    """The clamp a little proximal of the J tip's start leaves a piece ``past`` long whose differentiation matrix
    is of order m^2 / past: the row scaling keeps its rounding noise below the tolerance (it stalled at 2.5e-10
    with 40 um before)."""
    rod = RodModel.uniform(0.1, tip=TipShape("j", radius=0.01, angle=1.0), outer_radius=2.8e-4, youngs_modulus=3e8,
                           poissons_ratio=0.49, density=1998.0)
    solver = StaticCollocation(rod, 12, CollocationLoads(**WORLD), start=rod.tip_start - past)
    assert solver.pieces[0][1].length == pytest.approx(past, rel=1e-6)
    result = solver.solve(tolerance=1e-10)
    assert result.converged and result.iterations <= 6, (result.iterations, result.residual, result.message)
