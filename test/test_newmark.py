"""The Newmark scheme (thesis (3.2)-(3.3)) on a linear oscillator, and the cross-section inertia of the rod."""
import math

import numpy as np
import pytest

from catheter_sim_ros.newmark import Newmark, NewmarkState
from catheter_sim_ros.rod import Section


def _oscillate(scheme, omega, steps, x0=(1.0, -0.5)):
    """x'' = -omega^2 x for a vector of two oscillators; the step is linear, x_{j+1} = f_j / (1 + a omega^2)."""
    x = np.array(x0)
    state = NewmarkState(x, np.zeros_like(x), -omega ** 2 * x)
    energy = []
    for _ in range(steps):
        f, _ = scheme.history(state)
        state = scheme.advance(state, f / (1.0 + scheme.a * omega ** 2))
        np.testing.assert_allclose(state.xddot, -omega ** 2 * state.x, rtol=1e-10, atol=1e-12)
        energy.append(0.5 * state.xdot ** 2 + 0.5 * omega ** 2 * state.x ** 2)
    return state, np.array(energy)


def test_average_acceleration_keeps_the_energy_and_is_second_order():
    omega, T = 2 * math.pi, 1.3
    errors = []
    for n in (100, 200, 400):
        state, energy = _oscillate(Newmark(T / n), omega, n)
        np.testing.assert_allclose(energy, np.broadcast_to(energy[0], energy.shape), rtol=1e-12)   # no damping
        errors.append(np.abs(state.x - np.array([1.0, -0.5]) * math.cos(omega * T)).max())
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - 2.0) < 0.1), orders


def test_gamma_above_one_half_damps():
    gamma = 0.6
    _, energy = _oscillate(Newmark(0.05, beta=(gamma + 0.5) ** 2 / 4, gamma=gamma), 2 * math.pi, 200)
    assert np.all(np.diff(energy[:, 0]) < 0) and energy[-1, 0] < 0.5 * energy[0, 0]


def test_rates_are_affine_in_the_unknown():
    scheme = Newmark(0.002)
    state = NewmarkState(np.array([0.1, 0.2]), np.array([1.0, -1.0]), np.array([3.0, 4.0]))
    f, h = scheme.history(state)
    x = np.array([0.103, 0.197])
    v0, a0 = scheme.rates(x, f, h)
    v1, a1 = scheme.rates(x + 1e-6, f, h)
    np.testing.assert_allclose((a1 - a0) / 1e-6, 1 / scheme.a, rtol=1e-6)
    np.testing.assert_allclose((v1 - v0) / 1e-6, scheme.b / scheme.a, rtol=1e-6)


@pytest.mark.parametrize("kwargs, match", [({"dt": 0.0}, "dt: must be"), ({"dt": 1e-3, "beta": 0.0}, "beta"),
                                           ({"dt": 1e-3, "gamma": 0.4}, "gamma")])
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Newmark(**kwargs)


def test_cross_section_inertia():
    sec = Section(length=0.1, outer_radius=1e-3, inner_radius=0.5e-3, youngs_modulus=1e9, density=1500.0)
    A = math.pi * (1e-6 - 0.25e-6)
    I = math.pi / 4 * (1e-12 - 0.0625e-12)
    np.testing.assert_allclose(sec.inertia_diagonal(), 1500.0 * np.array([2 * I, I, I, A, A, A]), rtol=1e-12)
    square = Section(length=0.1, shape="square", side=2e-3, youngs_modulus=1e9, density=1000.0)
    assert square.inertia_diagonal()[0] == pytest.approx(1000.0 * 2e-3 ** 4 / 6, rel=1e-12)


def test_a_stiffness_override_replaces_the_material_hookean():
    sec = Section(length=10.0, youngs_modulus=1e6, outer_radius=0.1, stiffness=(1e2, 1e2, 1e2, 1e4, 1e4, 1e4))
    np.testing.assert_array_equal(sec.hookean_diagonal(), [1e2, 1e2, 1e2, 1e4, 1e4, 1e4])
    assert sec.inertia_diagonal()[3] == pytest.approx(1000.0 * math.pi * 0.01)       # the shape still gives mass
    with pytest.raises(ValueError, match=r"section\.stiffness: must be 6 finite numbers > 0"):
        Section(length=1.0, youngs_modulus=1e6, outer_radius=0.1, stiffness=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"section\.stiffness: must be 6 finite numbers > 0"):
        Section(length=1.0, youngs_modulus=1e6, outer_radius=0.1, stiffness=(1.0, 1.0, 1.0, 1.0, 1.0, -1.0))


def test_amplification_is_one_for_conservative_modes_and_grows_with_re_s():
    """The step's spectral radius: 1 for s = i omega (undamped, any omega dt), the closed form
    max |(1 +- s dt / 2) / (1 -+ s dt / 2)| for complex s (the pair exp(+-s t)), below 1 at high frequency with
    gamma > 1/2; it is the growth of the oscillator stepped by _oscillate."""
    scheme = Newmark(2.5e-4)
    omega = np.array([1.0, 1e3, 1e5, 1e7])
    np.testing.assert_allclose(scheme.amplification(1j * omega), 1.0, atol=1e-12)
    s = np.array([611.0 + 3771.0j, 404.0 + 2.69e4j, -50.0 + 1e3j])
    z = s * scheme.dt / 2
    closed_form = np.maximum(np.abs((1 + z) / (1 - z)), np.abs((1 - z) / (1 + z)))
    np.testing.assert_allclose(scheme.amplification(s), closed_form, rtol=1e-12)
    np.testing.assert_allclose(scheme.amplification(-s), scheme.amplification(s), rtol=1e-12)
    assert scheme.amplification(s)[0] > 1.13
    gamma = 0.6
    damped = Newmark(0.05, beta=(gamma + 0.5) ** 2 / 4, gamma=gamma)
    assert np.all(np.diff(damped.amplification(1j * np.array([1.0, 10.0, 100.0, 1e4]))) < 0)
    # the energy of the damped oscillator decays by the squared spectral radius per step, asymptotically
    _, energy = _oscillate(damped, 2 * math.pi, 400, x0=(1.0, 1.0))
    rate = (energy[-1, 0] / energy[-101, 0]) ** (1 / 100)
    assert rate == pytest.approx(damped.amplification(2j * math.pi) ** 2, rel=1e-3)
