import numpy as np
import pytest
from scipy.integrate import solve_ivp

from catheter_sim_ros import lie
from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.kinematics import base_pose, build_grid, forward, stiffness_matrix
from catheter_sim_ros.quasi_static import QuasiStaticRod, SolverSettings
from catheter_sim_ros.rod import RodModel, Section, TipShape


def _reference_tip(rod, basis, q, L):
    """Tip pose by adaptive RK45 on g' = g xi^ with tight tolerances (independent integrator)."""
    s = rod.length - L

    def rhs(X, y):
        g = y.reshape(4, 4)
        u = (X - s) / L
        xi = basis.matrix(np.array([u]))[0] @ q + rod.reference_strain(np.array([X]))[0]
        return (g @ lie.hat6(xi)).ravel()

    sol = solve_ivp(rhs, (s, rod.length), np.eye(4).ravel(), rtol=1e-12, atol=1e-13)
    return sol.y[:, -1].reshape(4, 4)


def test_magnus_kinematics_converge_at_fourth_order(rng):
    rod = RodModel.uniform(0.5, outer_radius=1e-3, youngs_modulus=1e9)
    basis = StrainBasis(5)
    q = rng.normal(size=basis.size) * np.repeat([3.0, 3.0, 3.0, 0.05, 0.05, 0.05], 5)
    ref = _reference_tip(rod, basis, q, 0.5)
    errs = []
    for n in (10, 20, 40):
        kin = forward(q, build_grid(rod, basis, 0.5, n + 1, max_segment_length=np.inf), np.eye(4),
                      derivatives=False)
        errs.append(np.linalg.norm(kin.g[-1, :3, 3] - ref[:3, 3]))
        R = kin.g[-1, :3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-13)     # no SO(3) drift
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.5), orders


@pytest.mark.parametrize("fixed", [False, True])
def test_kinematic_accuracy_does_not_depend_on_the_contact_nodes(rng, fixed):
    """The kinematic grid splits the segments between contact nodes to ``max_segment_length``: the tip error
    is set by the segment length, not by the 3, 11 or 51 contact nodes, falls as h^4 with it, and the contact
    nodes keep their exact places."""
    rod = RodModel.uniform(0.5, outer_radius=1e-3, youngs_modulus=1e9)
    basis = StrainBasis(5)
    q = rng.normal(size=basis.size) * np.repeat([3.0, 3.0, 3.0, 0.05, 0.05, 0.05], 5)
    L = 0.43
    ref = _reference_tip(rod, basis, q, L)[:3, 3]
    errors = {}
    for n in (3, 11, 51):
        for seg in (np.inf, 0.01, 0.005):
            grid = build_grid(rod, basis, L, n, fixed=fixed, max_segment_length=seg)
            kin = forward(q, grid, np.eye(4), derivatives=False)
            errors[n, seg] = np.linalg.norm(kin.g[-1, :3, 3] - ref)
            assert np.all(grid.h <= seg * (1 + 1e-12))
            d = np.append(np.arange(0.0, L - 1e-9, 0.5 / (n - 1)), L) if fixed else np.linspace(0.0, L, n)
            np.testing.assert_allclose(grid.X[grid.contact], grid.s + d, rtol=0, atol=1e-15)
    for seg in (0.01, 0.005):
        spread = [errors[n, seg] for n in (3, 11, 51)]
        # the split segments are between seg / 2 and seg long, so within (1/2)^4 of each other's error
        assert max(spread) < 5e-7 * (seg / 0.005) ** 4 and max(spread) < 2 * min(spread), spread
    assert errors[11, np.inf] > 100 * errors[11, 0.01]          # what splitting buys at few contact nodes
    assert 12 < errors[3, 0.01] / errors[3, 0.005] < 20          # fourth order in the segment length


def test_max_segment_length_is_validated():
    rod = RodModel.uniform(0.5, outer_radius=1e-3, youngs_modulus=1e9)
    with pytest.raises(ValueError, match="max_segment_length"):
        build_grid(rod, StrainBasis(3), 0.3, 10, max_segment_length=0.0)
    with pytest.raises(ValueError, match="max_segment_length"):
        QuasiStaticRod(rod, StrainBasis(3), max_segment_length=float("nan"))


def test_spatial_jacobian_matches_finite_differences(rng):
    rod = RodModel.uniform(0.3, outer_radius=1e-3, youngs_modulus=1e9)
    basis = StrainBasis(4)
    grid = build_grid(rod, basis, 0.2, 30)
    g0 = base_pose([0.1, 0.2, 0.3], lie.exp_so3(np.array([0.1, 0.2, 0.3])), 0.4)
    q = rng.normal(size=basis.size)
    kin = forward(q, grid, g0)
    eps = 1e-7
    for b in range(basis.size):
        e = np.zeros(basis.size)
        e[b] = eps
        gp = forward(q + e, grid, g0, False).g
        gm = forward(q - e, grid, g0, False).g
        dg = (gp - gm) / (2 * eps)
        twist = lie.vee6(dg @ np.linalg.inv(kin.g))
        assert np.allclose(twist, kin.J[:, :, b], atol=1e-6)
        body = lie.vee6(np.linalg.inv(kin.g) @ dg)                      # (5.10)
        assert np.allclose(body, kin.body_jacobian()[:, :, b], atol=1e-6)
        assert np.allclose((gp[:, :3, 3] - gm[:, :3, 3]) / (2 * eps), kin.position_jacobian()[:, :, b], atol=1e-6)


def test_stiffness_matrix_is_exact_for_piecewise_sections():
    rod = RodModel((Section(0.6, 5e8, outer_radius=1e-3, poissons_ratio=0.4),
                    Section(0.1, 5e6, outer_radius=8e-4, poissons_ratio=0.45)))
    basis = StrainBasis(3, (1,))
    K = stiffness_matrix(rod, basis, 0.3)
    X = np.linspace(0.4, 0.7, 300001)
    P = basis.legendre_values((X - 0.4) / 0.3)
    # compliance-weighted modes: Phi = (H_ref / H) P, so Phi^T H Phi = P^T (H_ref^2 / H) P
    H = rod.sections[0].hookean_diagonal()[1] ** 2 / rod.hookean(X)[:, 1]
    Kn = np.trapezoid((P[:, :, None] * P[:, None, :]) * H[:, None, None], X, axis=0)
    assert np.allclose(K, Kn, rtol=1e-4)


@pytest.mark.parametrize("tip", [
    TipShape("j", radius=0.01, angle=2.2, plane_angle=0.0),
    TipShape("j", radius=0.01, angle=2.2, plane_angle=1.0),
    TipShape("hockey_stick", radius=0.008, angle=0.8, tip_length=0.006, plane_angle=0.4),
    TipShape("simmons", radius=0.012, angle=3.3, reverse_radius=0.006, reverse_angle=1.2, tip_length=0.004),
])
def test_preshaped_tip_at_rest_reproduces_its_reference_shape(tip, rng):
    rod = RodModel((Section(0.05, 3e8, outer_radius=2.8e-4, poissons_ratio=0.49),
                    Section(0.05, 1e8, outer_radius=2.8e-4, poissons_ratio=0.49)), tip)
    basis = StrainBasis(6)
    solver = QuasiStaticRod(rod, basis)
    for L in (0.1, tip.arc_length + 0.005):    # fully inserted, and only the shaft's end and the tip
        res = solver.equilibrium(rng.normal(size=basis.size) * 0.1, L, np.eye(4),
                                 settings=SolverSettings(tolerance=1e-12, max_iterations=50))
        assert res.converged
        grid = solver.prepare(L)[0]
        shape = rod.reference_shape(grid.X) - rod.reference_shape(np.array([grid.s]))
        assert np.abs(res.evaluation.kin.positions - shape).max() <= 1e-9
        # zero internal stress: H (xi - xi_o) = H Phi q = 0
        stress = rod.hookean(grid.X[:-1])[:, None, :] * (grid.Phi_g @ res.q)
        assert np.abs(stress).max() <= 1e-9 * rod.sections[0].hookean_diagonal().max()


def test_fixed_contact_grid_weights_are_continuous_across_node_births():
    """Contact nodes every l/(m_c - 1) from the insertion point: their weights sum to the inserted length in
    spacings, the tip keeps half a spacing, and a node born at the tip starts with zero weight, so the nodes'
    positions from the insertion point and their weights change continuously with the inserted length."""
    from catheter_sim_ros import Simulation

    sim = Simulation.from_yaml("catheter_tube")
    rod, basis = sim.scene.rod, sim.scene.basis
    spacing = rod.length / 49
    for L in (0.004, 0.013, 0.05, 0.0999):
        g = build_grid(rod, basis, L, 50, fixed=True)
        assert g.contact_weight.sum() * spacing == pytest.approx(L, rel=1e-12)
        d = g.X[g.contact] - g.s
        assert d[0] == 0.0 and d[-1] == pytest.approx(L)
        np.testing.assert_allclose(np.diff(d[:-1]), spacing, rtol=1e-9)
    birth = 20 * spacing
    before = build_grid(rod, basis, birth - 1e-10, 50, fixed=True)
    after = build_grid(rod, basis, birth + 1e-10, 50, fixed=True)
    assert after.contact.size == before.contact.size + 1
    assert before.contact_weight[-1] == after.contact_weight[-1] == 0.5
    assert after.contact_weight[-2] == pytest.approx(0.0, abs=1e-7)              # the newborn node
    np.testing.assert_allclose(before.contact_weight[:-1], after.contact_weight[:-2], atol=1e-7)
