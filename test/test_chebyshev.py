"""Chebyshev interpolation and differentiation on the arc length (thesis (3.8), (3.15)-(3.19))."""
import numpy as np
import pytest
from numpy.polynomial import chebyshev as C

from catheter_sim_ros.chebyshev import NODE_SETS, ChebyshevGrid, chebyshev_extrema, chebyshev_roots


def _poly(rng, grid, degree):
    """A random polynomial of ``degree`` on the rod (a Chebyshev series in the mapped variable) and its derivative."""
    c = rng.normal(size=degree + 1)
    return (lambda X: C.chebval(grid.to_chebyshev(X), c)), \
        (lambda X: C.chebval(grid.to_chebyshev(X), C.chebder(c)) * grid.scale)


def test_roots_nodes_are_the_shifted_roots_with_the_base_and_the_tip():
    grid = ChebyshevGrid(9, 0.25, "roots")
    assert grid.nodes[0] == 0.0 and grid.nodes[-1] == 0.25 and np.all(np.diff(grid.nodes) > 0)
    np.testing.assert_allclose(C.chebval(grid.to_chebyshev(grid.nodes), np.eye(10)[9]), 0.0, atol=1e-14)
    np.testing.assert_allclose(grid.reference_nodes, np.sort(np.cos((np.arange(1, 10) - 0.5) * np.pi / 9)),
                               atol=1e-15)


def test_lobatto_nodes_are_the_extrema_of_T_m_minus_1():
    grid = ChebyshevGrid(9, 0.25)
    assert grid.node_set == "lobatto"
    assert grid.nodes[0] == 0.0 and grid.nodes[-1] == 0.25 and np.all(np.diff(grid.nodes) > 0)
    np.testing.assert_array_equal(grid.reference_nodes, chebyshev_extrema(9))
    # T_8' vanishes at the 7 interior points, |T_8| = 1 at all 9
    t = grid.reference_nodes
    np.testing.assert_allclose(C.chebval(t[1:-1], C.chebder(np.eye(9)[8])), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(C.chebval(t, np.eye(9)[8])), 1.0, atol=1e-14)
    np.testing.assert_allclose(grid.nodes, 0.125 * (1.0 - np.cos(np.arange(9) * np.pi / 8)), atol=1e-16)


@pytest.mark.parametrize("node_set", NODE_SETS)
@pytest.mark.parametrize("m", [2, 5, 12, 30])
def test_interpolation_and_differentiation_are_exact_to_degree_m_minus_1(rng, m, node_set):
    length = 0.7
    grid = ChebyshevGrid(m, length, node_set)
    f, df = _poly(rng, grid, m - 1)
    X = np.linspace(0.0, length, 41)
    values = np.stack([f(grid.nodes), 2.0 * f(grid.nodes)])             # (2, m): fields are rows
    np.testing.assert_allclose(grid.interpolate(values, X), np.stack([f(X), 2.0 * f(X)]), atol=1e-10)
    np.testing.assert_allclose(grid.derivative_at_nodes(values)[0], df(grid.nodes),
                               atol=1e-8 * np.abs(df(grid.nodes)).max())
    np.testing.assert_allclose(grid.basis(grid.nodes), np.eye(m), atol=1e-12)
    # one degree more is not exact: the interpolant of the node polynomial prod (X - tau_k) (degree m) is 0
    node_poly = np.prod(X[:, None] - grid.nodes[None, :], axis=1)
    assert np.abs(grid.interpolate(np.zeros(m), X) - node_poly).max() > 0.1 * np.abs(node_poly).max() > 0.0


def test_differentiation_matrix_is_the_closed_form():
    """D_m of (3.19) from T_m' and T_m'' at the roots (the Lagrange basis of the roots), mapped to arc length."""
    m, length = 11, 0.4
    grid = ChebyshevGrid(m, length, "roots")
    t = grid.reference_nodes
    T1 = C.chebval(t, C.chebder(np.eye(m + 1)[m]))
    T2 = C.chebval(t, C.chebder(np.eye(m + 1)[m], 2))
    D = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            D[i, j] = 0.5 * T2[i] / T1[i] if i == j else T1[j] / ((t[j] - t[i]) * T1[i])
    np.testing.assert_allclose(grid.differentiation, D * grid.scale, rtol=0, atol=1e-11 * np.abs(D).max())


@pytest.mark.parametrize("node_set", NODE_SETS)
def test_differentiation_matrix_is_the_barycentric_formula(node_set):
    """D_m[i, j] = l_i'(tau_j) from the barycentric weights w_i = 1 / prod_k (tau_i - tau_k): for j != i
    (w_i / w_j) / (tau_j - tau_i), and the columns sum to zero (constants have zero derivative)."""
    m, length = 13, 0.4
    grid = ChebyshevGrid(m, length, node_set)
    t = grid.nodes
    diff = t[:, None] - t[None, :]
    np.fill_diagonal(diff, 1.0)
    w = 1.0 / np.prod(diff, axis=1)
    D = (w[:, None] / w[None, :]) / (t[None, :] - t[:, None] + np.eye(m))
    np.fill_diagonal(D, 0.0)
    D[np.arange(m), np.arange(m)] = -D.sum(axis=0)
    np.testing.assert_allclose(grid.differentiation, D, rtol=0, atol=1e-11 * np.abs(D).max())


def test_basis_derivative_matches_finite_differences():
    grid = ChebyshevGrid(7, 0.3)
    X = np.array([0.01, 0.1, 0.29])
    h = 1e-7
    fd = (grid.basis(X + h) - grid.basis(X - h)) / (2 * h)
    np.testing.assert_allclose(grid.basis_derivative(X), fd, rtol=1e-6, atol=1e-6)


def test_interpolation_converges_spectrally_on_a_smooth_stress():
    length = 0.5
    f = lambda X: np.exp(3 * X / length) * np.sin(7 * X / length)      # noqa: E731
    X = np.linspace(0, length, 201)
    err = [np.abs(ChebyshevGrid(m, length).interpolate(f(ChebyshevGrid(m, length).nodes), X) - f(X)).max()
           for m in (8, 16, 24)]
    assert err[1] < 1e-4 * err[0] and err[2] < 1e-3 * err[1], err


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="m: must be an integer >= 2"):
        chebyshev_roots(1)
    with pytest.raises(ValueError, match="length: must be a finite number > 0"):
        ChebyshevGrid(5, 0.0)
    with pytest.raises(ValueError, match="m: must be an integer >= 2"):
        chebyshev_extrema(1)
    with pytest.raises(ValueError, match="nodes: must be one of lobatto, roots"):
        ChebyshevGrid(5, 0.3, "gauss")
