import numpy as np
from scipy.linalg import expm

from catheter_sim_ros import lie


def test_hat_vee_roundtrip(rng):
    u = rng.normal(size=(5, 6))
    assert np.allclose(lie.vee6(lie.hat6(u)), u)
    w = rng.normal(size=(5, 3))
    x = rng.normal(size=(5, 3))
    assert np.allclose((lie.hat3(w) @ x[..., None])[..., 0], np.cross(w, x))


def test_exp_matches_matrix_exponential_for_all_angle_ranges(rng):
    for scale in (1e-9, 1e-4, 1e-2, 1.0, 3.0):
        u = rng.normal(size=(8, 6)) * scale
        E = lie.exp_se3(u)
        for k in range(8):
            assert np.allclose(E[k], expm(lie.hat6(u[k])), atol=1e-13, rtol=1e-12)
        R = E[:, :3, :3]
        assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-14)


def test_dexp_is_left_trivialised_derivative(rng):
    u = rng.normal(size=6) * 0.7
    d = rng.normal(size=6)
    eps = 1e-6
    dE = (expm(lie.hat6(u + eps * d)) - expm(lie.hat6(u - eps * d))) / (2 * eps)
    lhs = lie.vee6(dE @ np.linalg.inv(expm(lie.hat6(u))))
    assert np.allclose(lhs, lie.dexp_series(u) @ d, atol=1e-8)


def test_adjoint_identities(rng):
    g = lie.exp_se3(rng.normal(size=6))
    u = rng.normal(size=6)
    # Ad_g u^ = g u^ g^-1
    assert np.allclose(lie.hat6(lie.Ad(g) @ u), g @ lie.hat6(u) @ np.linalg.inv(g))
    assert np.allclose(lie.Ad_inv(g) @ lie.Ad(g), np.eye(6))
    assert np.allclose(lie.inverse_se3(g) @ g, np.eye(4))
    y, w = rng.normal(size=6), rng.normal(size=6)
    assert np.allclose(lie.coad_T(y, w), lie.ad(y).T @ w)
    assert np.allclose(lie.coad_matrix(w) @ y, lie.ad(y).T @ w)
