"""Dynamic clamped-free Chebyshev collocation (thesis §3.1, §3.4) and the shared section motion (rod_motion): the
analytic Jacobian against central differences, the motion against the time derivative of the poses, a cantilever
against the Euler-Bernoulli modal solution, bad input."""

import numpy as np
import pytest
from scipy.linalg import logm

from catheter_sim_ros.analytic import cantilever_step_response
from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import CollocationLoads, DynamicCollocation
from catheter_sim_ros.free_free import FreeFreeCollocation
from catheter_sim_ros.newton import JacobianReuse
from catheter_sim_ros.kinematics import forward
from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian
from catheter_sim_ros.lie import exp_se3, exp_so3, vee6
from catheter_sim_ros.newmark import NewmarkState
from catheter_sim_ros.rod import RodModel, Section, TipShape
from catheter_sim_ros.rod_motion import EndBasis, Motion, inertial_wrench, rod_motion


def _three_pieces():
    return RodModel((Section(length=0.2, outer_radius=1e-3, youngs_modulus=1e8, density=1500.0),
                     Section(length=0.1, outer_radius=0.7e-3, youngs_modulus=3e7, density=1200.0)),
                    TipShape("j", radius=0.03, angle=1.0))


def _random_state(rng, size):
    return NewmarkState(rng.normal(size=size) * 2e-4, rng.normal(size=size) * 1e-2, rng.normal(size=size) * 1.0)


@pytest.mark.parametrize("block_bytes, viscosity", [(None, 0.0), (1, 0.0), (None, 50.0)])
def test_dynamic_jacobian_matches_central_differences(rng, monkeypatch, block_bytes, viscosity):
    """(3.21) against central differences; with ``block_bytes`` 1 the section motion's derivatives are built one
    segment at a time (``rod_motion.MOTION_BLOCK_BYTES``), as a large m does, instead of in one block; with a
    ``viscosity`` (Pa s, far above blood's so that it counts) the fluid's drag joins the inertial term."""
    if block_bytes is not None:
        monkeypatch.setattr("catheter_sim_ros.rod_motion.MOTION_BLOCK_BYTES", block_bytes)
    loads = CollocationLoads(gravity=(0.0, 0.0, -9.81), tip_force=(0.0, 2e-3, -1e-3), tip_moment=(0.0, 1e-4, 0.0),
                             follower_tip_wrench=(1e-5, 0.0, 2e-5, 0.0, 1e-4, 0.0),
                             distributed_wrench=(2e-4, 0.0, -1e-4, 0.0, 3e-3, 1e-3))
    base = np.eye(4)
    base[:3, :3] = exp_so3(np.array([0.2, -0.4, 0.3]))
    solver = DynamicCollocation(_three_pieces(), 5, loads, base=base, time_step=1e-3, fluid_viscosity=viscosity)
    assert len(solver.pieces) == 3
    state = _random_state(rng, solver.size)
    x = state.x + rng.normal(size=solver.size) * 1e-5
    ev = solver.evaluate_step(x, state)
    J = np.empty_like(ev.jacobian)
    for b in range(x.size):
        e = np.zeros(x.size)
        e[b] = 1e-8
        J[:, b] = (solver.evaluate_step(x + e, state, jacobian=False).residual
                   - solver.evaluate_step(x - e, state, jacobian=False).residual) / 2e-8
    # the inertial part (c_a = 4e6 / s^2 times the mass) dominates; check every row block against its own scale
    err = np.abs(ev.jacobian - J).max(axis=1) / np.maximum(np.abs(J).max(axis=1), 1e-300)
    assert err.max() <= 1e-6, err.max()
    # and the inertial term is really there: the static Jacobian differs
    static = solver.evaluate(x).jacobian
    assert np.abs(static - ev.jacobian).max() > 1e3 * np.abs(ev.jacobian - J).max()


def test_section_motion_derivatives_do_not_depend_on_how_the_segments_are_blocked(rng, monkeypatch):
    """The derivatives of the section motion built in blocks of one, two and every segment agree to rounding (the
    integrals carry over from block to block), and so do the values."""
    import catheter_sim_ros.rod_motion as motion

    solver = DynamicCollocation(_three_pieces(), 5, time_step=1e-3)
    state = _random_state(rng, solver.size)
    kin = forward(state.x, solver.grid, solver.base)
    N = solver.size
    base = (rng.normal(size=6), rng.normal(size=6), rng.normal(size=(6, N)), rng.normal(size=(6, N)))
    out = {}
    for segments in (1, 2, None):
        monkeypatch.setattr(motion, "MOTION_BLOCK_BYTES", 1 << 40 if segments is None else segments * 2 * 24 * N * 8)
        out[segments] = rod_motion(kin.g, kin.J, solver._end_basis, state.x, state.xdot, state.xddot, 2e3, 4e6,
                                   base=base)
    assert solver._end_basis.h.size > 4
    ref = out[None]
    for segments in (1, 2):
        for name in ("velocity", "acceleration", "d_velocity", "d_acceleration"):
            a, b = getattr(out[segments], name), getattr(ref, name)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())


def _motion(solver, x, x_dot, x_ddot):
    kin = forward(x, solver.grid, solver.base)
    return rod_motion(kin.g, kin.J, solver._end_basis, x, x_dot, x_ddot, derivatives=False)


def test_section_motion_is_the_time_derivative_of_the_poses_to_fourth_order(rng):
    """eta_s and a_s from the quadratures against central differences in time of the Magnus poses along a path
    x(t): both are fourth-order discretisations of the same field. The grid keeps the Chebyshev nodes and splits
    only the segments longer than h; from h = 5 mm on every segment of this rod is split, so each halving halves
    them all: measured 12-16x per halving here (fourth order)."""
    rod = _three_pieces()
    n = 6 * 15
    x0, xd, xdd = (rng.normal(size=n) * 2e-4 for _ in range(3))
    errors = []
    for h in (0.005, 0.0025, 0.00125):
        solver = DynamicCollocation(rod, 5, max_segment_length=h)
        path = [x0 + t * xd + 0.5 * t * t * xdd for t in (-1e-4, 1e-4)]
        gm, gp = (forward(p, solver.grid, solver.base, derivatives=False).g for p in path)
        velocity = np.array([vee6(np.real(logm(a @ np.linalg.inv(b)))) for a, b in zip(gp, gm)]) / 2e-4
        acceleration = (_motion(solver, path[1], xd + 1e-4 * xdd, xdd).velocity
                        - _motion(solver, path[0], xd - 1e-4 * xdd, xdd).velocity) / 2e-4
        mo = _motion(solver, x0, xd, xdd)
        errors.append((np.abs(mo.velocity - velocity).max() / np.abs(velocity).max(),
                       np.abs(mo.acceleration - acceleration).max() / np.abs(acceleration).max()))
    errors = np.array(errors)
    assert errors[-1].max() < 3e-5, errors
    assert np.all(errors[1:] < errors[:-1] / 8.0), errors


@pytest.mark.parametrize("component", [np.tile(np.arange(6), 4), np.repeat([1, 2, 3], 5), np.array([0, 3, 1, 1, 5])])
def test_end_basis_products_match_the_dense_basis(rng, component):
    n, N = 3, component.size
    basis = EndBasis(np.ones(n), component, rng.normal(size=(n, 2, N)), rng.normal(size=(n, 2, N)), np.zeros((n, 6)))
    P = np.zeros((n, 2, 6, N))
    P[:, :, component, np.arange(N)] = basis.value
    M = rng.normal(size=(n, 2, 4, 6))
    np.testing.assert_allclose(basis.times(M), M @ P, rtol=0, atol=1e-14)
    np.testing.assert_allclose(basis.times(M[1:], segments=slice(1, 3)), (M @ P)[1:], rtol=0, atol=1e-14)
    y = rng.normal(size=N)
    np.testing.assert_allclose(basis.apply(y), P @ y, rtol=0, atol=1e-14)


@pytest.mark.parametrize("by_node, components", [(True, np.arange(6)), (False, np.array([1, 2, 3])),
                                                 (False, np.arange(6))])
def test_a_factored_end_basis_is_the_dense_one(rng, by_node, components):
    n, K = 4, 5
    shapes, slopes = rng.normal(size=(n, 2, K)), rng.normal(size=(n, 2, K))
    weights = rng.uniform(1.0, 2.0, size=(n, components.size))
    basis = EndBasis.factored(np.ones(n), shapes, slopes, weights, components, by_node, np.zeros((n, 6)))
    dense = EndBasis(basis.h, basis.component, basis.value, basis.slope, basis.xi_o)
    k = 2                                   # unknown (shape k, component c) has the shape function shapes_k w_c
    c = 1
    j = k * 6 + c if by_node else c * K + k
    assert basis.component[j] == components[c]
    np.testing.assert_allclose(basis.value[..., j], shapes[..., k] * weights[:, None, c], rtol=1e-15)
    y = rng.normal(size=basis.component.size)
    for slope in (False, True):
        np.testing.assert_allclose(basis.apply(y, slope), dense.apply(y, slope), rtol=1e-12, atol=1e-12)
    # a segment's sum over its ends e of G_e0 @ P_e + G_e1 @ P'_e, from the explicit (6, N) matrices
    P = np.zeros((n, 2, 2, 6, basis.component.size))
    P[:, :, 0, basis.component, np.arange(basis.component.size)] = basis.value
    P[:, :, 1, basis.component, np.arange(basis.component.size)] = basis.slope
    G = rng.normal(size=(n, 2, 2, 3, 6))
    expected = np.einsum("iesrc,iescj->irj", G, P)
    for b in (basis, dense):
        np.testing.assert_allclose(b.segment_products(G), expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.segment_products(G[1:3], slice(1, 3)), expected[1:3], rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="weights"):
        EndBasis.factored(np.ones(n), shapes, slopes, weights[:, :1], components, by_node, np.zeros((n, 6)))


@pytest.mark.parametrize("with_drag", [False, True])
def test_the_fused_inertial_term_is_the_composed_one(rng, with_drag):
    """Motion.inertial (three fused products) against inertial_wrench of Motion.body, derivatives included, and
    the derivative against central differences of the composed term along a random direction."""
    k, N = 4, 9
    g = exp_se3(rng.normal(size=(k, 6)))
    J = rng.normal(size=(k, 6, N))
    motion = Motion(rng.normal(size=(k, 6)), rng.normal(size=(k, 6)), rng.normal(size=(k, 6, N)),
                    rng.normal(size=(k, 6, N)))
    inertia = rng.uniform(0.5, 2.0, size=(k, 6))
    drag = rng.uniform(0.1, 1.0, size=(k, 6)) if with_drag else None
    nodes = np.arange(k)
    w, dw = motion.inertial(g, J, nodes, inertia, drag)
    w_ref, dw_ref = inertial_wrench(inertia, *motion.body(g, J, nodes), drag=drag)
    np.testing.assert_allclose(w, w_ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(dw, dw_ref, rtol=1e-12, atol=1e-12)
    d = rng.normal(size=N)
    eps = 1e-6

    def moved(t):                        # the motion and poses moved along x + t d (delta g = hat(J d) g)
        m = Motion(motion.velocity + t * motion.d_velocity @ d, motion.acceleration + t * motion.d_acceleration @ d)
        return m.inertial(exp_se3(t * (J @ d)) @ g, None, nodes, inertia, drag)[0]
    np.testing.assert_allclose(dw @ d, (moved(eps) - moved(-eps)) / (2 * eps), rtol=1e-6, atol=1e-7)
    assert motion.inertial(g, None, nodes, inertia, drag)[1] is None


def test_the_dynamic_solvers_build_factored_bases():
    """The fast ``apply`` is used by every dynamic solver (its products are checked above and through every
    rod_motion test)."""
    rod = RodModel.uniform(0.1, outer_radius=1e-3, youngs_modulus=1e7, density=1000.0)
    solvers = [DynamicCollocation(rod, points=6, time_step=1e-3),
               DynamicLagrangian(rod, StrainBasis(3), time_step=1e-3),
               FreeFreeCollocation(rod, points=6, time_step=1e-3)]
    for basis in [solvers[0]._end_basis, solvers[1]._end_basis, solvers[2]._end_basis_ext]:
        assert basis.shapes is not None
    ext = solvers[2]._end_basis_ext
    np.testing.assert_array_equal(ext.value[..., :6], 0.0)
    np.testing.assert_array_equal(ext.value[..., 6:], solvers[2]._end_basis.value)


# -- the thesis' cantilever (§3.5.2): l = 1 m, square 10 mm, E = 210 GPa, rho = 7800 kg/m^3, nu = 0.2 -------------

def _cantilever():
    return RodModel.uniform(1.0, shape="square", side=0.01, youngs_modulus=210e9, poissons_ratio=0.2, density=7800.0)


def euler_bernoulli_tip(force: float, t: np.ndarray, dt: float | None = None) -> np.ndarray:
    """The thesis' cantilever as a linear Euler-Bernoulli beam (:mod:`catheter_sim_ros.analytic`)."""
    return cantilever_step_response(t, 1.0, 210e9 * 0.01 ** 4 / 12.0, 7800.0 * 0.01 ** 2, force, dt)


def _run(solver, steps, reuse=None):
    state = solver.rest(np.zeros(solver.size))
    tips = []
    for _ in range(steps):
        result, state = solver.step(state, reuse=reuse)
        assert result.converged, result.message
        tips.append(result.tip_pose[:3, 3])
    return np.array(tips)


def test_cantilever_follows_the_euler_bernoulli_modes():
    """A 1 N step tip force (deflection 0.2 % of l, so the linear theory holds): the collocation's tip agrees with
    the modal solution integrated by the same Newmark scheme to 0.2 % of the amplitude over one period (0.12 s);
    against the exact modal solution the error (4.2 % at 2 ms, 2.0 % at 1 ms: the higher modes, w_2 dt = 0.66 at
    2 ms, and the start from zero acceleration under a step load) halves with the time step."""
    rod = _cantilever()
    errors = {}
    for dt in (0.002, 0.001):
        steps = int(round(0.12 / dt))
        t = dt * np.arange(1, steps + 1)
        reuse = JacobianReuse()
        tip = _run(DynamicCollocation(rod, 20, CollocationLoads(tip_force=(0.0, 0.0, -1.0)), time_step=dt), steps,
                   reuse)
        amplitude = np.abs(euler_bernoulli_tip(-1.0, t)).max()
        assert amplitude > 3.5e-3
        discrete = np.abs(tip[:, 2] - euler_bernoulli_tip(-1.0, t, dt)).max() / amplitude
        assert discrete < 2e-3, (dt, discrete)
        errors[dt] = np.abs(tip[:, 2] - euler_bernoulli_tip(-1.0, t)).max() / amplitude
        assert reuse.factorisations < steps / 10                 # the simplified Newton keeps its Jacobian
    assert errors[0.001] < 0.6 * errors[0.002], errors


def test_a_failing_step_keeps_the_state_and_says_so():
    solver = DynamicCollocation(_cantilever(), 8, CollocationLoads(tip_force=(0.0, 0.0, -10.0)), time_step=0.002)
    state = solver.rest(np.zeros(solver.size))
    result, after = solver.step(state, max_iterations=1)
    assert not result.converged and result.message
    assert after is state


@pytest.mark.parametrize("kwargs, match", [
    (dict(time_step=0.0), "newmark dt"), (dict(time_step=float("nan")), "newmark dt"),
    (dict(beta=0.7), "newmark beta"), (dict(gamma=0.3), "newmark gamma"), (dict(points=1), "collocation.points")])
def test_bad_dynamic_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DynamicCollocation(_cantilever(), **{"points": 8, **kwargs})


def test_energy_of_a_released_rod_matches_the_lagrangian_model_and_is_kept():
    """The thesis' rod bent by 5 N and released: the elastic energy of the static state by collocation agrees with
    the Lagrangian model's (0.2175 J), and 40 undamped steps keep the total to 1e-3."""
    from catheter_sim_ros.lagrangian_dynamic import DynamicLagrangian
    from catheter_sim_ros.collocation import StaticCollocation

    rod = RodModel.uniform(0.4, shape="square", side=0.002, youngs_modulus=207e8, poissons_ratio=0.2, density=8000.0)
    bent = CollocationLoads(tip_force=(0.0, 0.0, -5.0))
    x0 = StaticCollocation(rod, 30, bent).solve_with_load_steps(10).x
    solver = DynamicCollocation(rod, 30, time_step=5e-4)
    state = solver.rest(x0)
    kinetic, elastic = solver.energy(state)
    assert kinetic == 0.0
    lagrangian = DynamicLagrangian(rod, loads=bent)
    reference = sum(lagrangian.energy(lagrangian.rest(lagrangian.solve_static(steps=10).x)))
    assert elastic == pytest.approx(reference, rel=1e-3)
    reuse, worst = JacobianReuse(), 0.0
    for _ in range(40):
        result, state = solver.step(state, reuse=reuse)
        assert result.converged
        worst = max(worst, abs(sum(solver.energy(state)) - elastic) / elastic)
    assert solver.energy(state)[0] > 0.1 * elastic               # it moves
    assert worst < 1e-3, worst


def test_newton_accepts_the_rounding_floor_but_not_a_stall():
    """A residual that cannot drop below the tolerance (a linear system with a floor of deterministic noise of
    5e-12 to 1e-11, like rounding) converges once the correction is below the step tolerance; the same noise at 1e-3 is
    a stall, and fails."""
    import hashlib

    from catheter_sim_ros.newton import newton

    def noise(x, amplitude):
        h = int.from_bytes(hashlib.sha256(np.float64(x).tobytes()).digest()[:8], "little") / 2.0 ** 64
        return amplitude * (0.5 + 0.5 * h)

    class Ev:
        def __init__(self, x, amplitude):
            self.x, self.jacobian = x, np.eye(1)
            floor = noise(x[0], amplitude)                  # never below it, whatever x: no cancellation
            self.residual = np.array([x[0] - 1.0 if abs(x[0] - 1.0) > floor else floor])

    floor = newton(lambda y, jacobian=True: Ev(y, 1e-11), np.array([0.0]), np.ones(1), 1e-12, 200)
    assert floor.converged and floor.message == "converged to the rounding floor", floor
    stall = newton(lambda y, jacobian=True: Ev(y, 1e-3), np.array([0.0]), np.ones(1), 1e-12, 200)
    assert not stall.converged


def test_lobatto_nodes_keep_the_rest_modes_near_neutral_where_the_thesis_roots_grow():
    """The rubber rod of thesis §3.5.2 linearised at rest: the lowest mode is the first bending mode (Euler-Bernoulli
    1.8751^2 sqrt(EI / (rho A l^4)), shear a 1e-4 correction here) on both node sets; on the thesis' roots (3.8)
    spurious axial modes have Re s > 0 and an undamped step amplifies them by 1.13 (m = 10) and 1.23 (m = 40),
    on the Lobatto points by less than a tenth of that excess."""
    rod = RodModel.uniform(0.3, shape="square", side=0.005, youngs_modulus=5e6, poissons_ratio=0.5, density=1100.0)
    side, E, rho, l = 0.005, 5e6, 1100.0, 0.3
    omega_1 = 1.8751041 ** 2 * np.sqrt(E * side ** 4 / 12 / (rho * side ** 2 * l ** 4))
    for m in (10, 40):
        excess = {}
        for node_set in ("roots", "lobatto"):
            solver = DynamicCollocation(rod, m, time_step=2.5e-4, node_set=node_set)
            s = solver.rest_spectrum()
            np.testing.assert_allclose(np.abs(s).min(), omega_1, rtol=1e-3)
            excess[node_set] = solver.newmark.amplification(s).max() - 1.0
        assert excess["roots"] > 0.1, excess
        assert 0.0 <= excess["lobatto"] < 0.1 * excess["roots"], excess
