"""Dynamic Lagrangian rod (thesis (2.27)): the analytic Jacobian against central differences, energy conserved to
the order of the Newmark scheme, agreement with the independent collocation solver, bad input."""
import numpy as np
import pytest

from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import CollocationLoads, DynamicCollocation, StaticCollocation
from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian
from catheter_sim_ros.lie import exp_so3
from catheter_sim_ros.newmark import NewmarkState
from catheter_sim_ros.newton import JacobianReuse
from catheter_sim_ros.rod import RodModel, Section, TipShape


def _three_pieces():
    return RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                     Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                    TipShape("j", radius=0.03, angle=1.0))


def _bent_rod():
    """The thesis' rod bent and released (§3.5.2): l = 0.4 m, square 2 mm, E = 20.7 GPa, rho = 8000 kg/m^3."""
    return RodModel.uniform(0.4, shape="square", side=0.002, youngs_modulus=207e8, poissons_ratio=0.2, density=8000.0)


@pytest.mark.parametrize("dynamic", [False, True])
def test_jacobian_matches_central_differences(rng, dynamic):
    loads = CollocationLoads(gravity=(0.0, 0.0, -9.81), tip_force=(0.0, 2e-3, -1e-3), tip_moment=(0.0, 1e-4, 0.0),
                             distributed_wrench=(2e-4, 0.0, -1e-4, 0.0, 3e-3, 1e-3))
    base = np.eye(4)
    base[:3, :3] = exp_so3(np.array([0.1, 0.5, -0.2]))
    solver = DynamicLagrangian(_three_pieces(), StrainBasis(4), loads, base=base, time_step=1e-3)
    state = NewmarkState(rng.normal(size=solver.size) * 0.3, rng.normal(size=solver.size) * 10.0,
                         rng.normal(size=solver.size) * 1e3)
    q = state.x + rng.normal(size=solver.size) * 1e-2

    def residual(y, jacobian=True):
        if dynamic:
            return solver.evaluate_step(y, state, jacobian)
        return solver.evaluate(y, None, jacobian)

    ev = residual(q)
    J = np.empty_like(ev.jacobian)
    for b in range(q.size):
        e = np.zeros(q.size)
        e[b] = 1e-7
        J[:, b] = (residual(q + e, False).residual - residual(q - e, False).residual) / 2e-7
    err = np.abs(ev.jacobian - J).max(axis=1) / np.abs(J).max(axis=1)
    assert err.max() <= 1e-6, err.max()


def test_the_static_solution_agrees_with_collocation():
    lagrangian = DynamicLagrangian(_bent_rod(), loads=CollocationLoads(tip_force=(0.0, 0.0, -5.0)))
    result = lagrangian.solve_static(steps=10)
    assert result.converged
    reference = StaticCollocation(_bent_rod(), 24, CollocationLoads(tip_force=(0.0, 0.0, -5.0)))
    tip = reference.solve_with_load_steps(10).tip_pose[:3, 3]
    assert tip[2] < -0.35                                         # a large deflection
    assert np.linalg.norm(result.evaluation.tip_pose[:3, 3] - tip) < 1e-6


def test_energy_is_conserved_to_the_order_of_the_time_integrator():
    """No damping, no load: the bent rod released from rest keeps its energy (0.218 J) up to the Newmark error,
    which falls with the time step (measured over 0.05 s: 0.8 %, 0.2 %, 0.07 % at 2, 1, 0.5 ms)."""
    rod = _bent_rod()
    q0 = DynamicLagrangian(rod, loads=CollocationLoads(tip_force=(0.0, 0.0, -5.0))).solve_static(steps=10).x
    drift = []
    for dt in (2e-3, 1e-3, 5e-4):
        solver = DynamicLagrangian(rod, time_step=dt)
        state = solver.rest(q0)
        e0 = sum(solver.energy(state))
        assert e0 > 0.2
        worst, reuse = 0.0, JacobianReuse()
        for _ in range(int(round(0.05 / dt))):
            result, state = solver.step(state, reuse=reuse)
            assert result.converged, result.message
            worst = max(worst, abs(sum(solver.energy(state)) - e0) / e0)
        drift.append(worst)
    assert drift[-1] < 2e-3, drift
    assert drift[1] < 0.4 * drift[0] and drift[2] < 0.4 * drift[1], drift


def test_the_cantilever_agrees_with_collocation():
    """The thesis' cantilever (10 N tip force, Delta t = 2 ms) over one period: the two independent
    discretisations (8 Legendre modes per strain; 30 Chebyshev nodes) agree to 1e-4 of the length."""
    rod = RodModel.uniform(1.0, shape="square", side=0.01, youngs_modulus=210e9, poissons_ratio=0.2, density=7800.0)
    loads = CollocationLoads(tip_force=(0.0, 0.0, -10.0))
    solvers = (DynamicLagrangian(rod, loads=loads, time_step=0.002, max_segment_length=0.005),
               DynamicCollocation(rod, 30, loads, time_step=0.002))
    tips = []
    for solver in solvers:
        state, reuse, path = solver.rest(np.zeros(solver.size)), JacobianReuse(), []
        for _ in range(60):
            result, state = solver.step(state, reuse=reuse)
            assert result.converged, result.message
            path.append(result.evaluation.poses[-1][:3, 3])
        tips.append(np.array(path))
    assert np.abs(tips[1][:, 2]).max() > 0.03
    assert np.linalg.norm(tips[0] - tips[1], axis=1).max() < 1e-4


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="follower loads"):
        DynamicLagrangian(_bent_rod(), loads=CollocationLoads(follower_tip_wrench=(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="newmark dt"):
        DynamicLagrangian(_bent_rod(), time_step=-1.0)
    with pytest.raises(ValueError, match="base"):
        DynamicLagrangian(_bent_rod(), base=np.ones((4, 4)))
    with pytest.raises(ValueError, match="model.modes"):
        DynamicLagrangian(_bent_rod(), basis=StrainBasis(0))


def test_the_mass_matrix_is_the_coefficient_of_the_acceleration(rng):
    """G is affine in q_ddot at fixed q and q_dot with coefficient M_eps(q), which is symmetric (to the fourth-order
    difference of the two Jacobians) and positive definite."""
    solver = DynamicLagrangian(_three_pieces(), StrainBasis(4), CollocationLoads(gravity=(0.0, 0.0, -9.81)))
    q, q_dot = rng.normal(size=solver.size) * 0.3, rng.normal(size=solver.size) * 10.0
    M = solver.mass_matrix(q)
    base = solver.evaluate(q, (q_dot, np.zeros(solver.size), 0.0, 0.0), jacobian=False).residual
    columns = np.stack([solver.evaluate(q, (q_dot, e, 0.0, 0.0), jacobian=False).residual - base
                        for e in np.eye(solver.size)], axis=1)
    np.testing.assert_allclose(columns, M, rtol=0, atol=1e-9 * np.abs(M).max())
    assert np.abs(M - M.T).max() < 1e-4 * np.abs(M).max()
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0.0
