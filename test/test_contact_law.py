"""The contact activation laws: the thesis' SiLU (5.16) and softplus, which has no attraction well.

The laws' derivatives inside the full contact law and the rod's Jacobian are checked against central differences
in test_lumen_contact, test_friction_details and test_jacobian (both laws), the compiled kernel against NumPy in
test_kernels. Here: the laws themselves, the choice, and what the softplus law buys on the real-time path.
"""
import math

import numpy as np
import pytest
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.contact import LAWS, ContactParams, activation, silu, softplus
from catheter_sim_ros.scene import find_scene

Z = 6.5e6          # the scenes' activation sharpness (1/m)


def test_softplus_is_positive_increasing_and_meets_the_silu_asymptotes():
    phi = np.linspace(-60.0, 60.0, 24001) / Z
    a, da = softplus(phi, Z)
    assert np.all(a > 0.0) and np.all(np.diff(a) > 0.0)           # no attraction anywhere
    assert np.all(da > 0.0) and np.all(da <= 1.0) and np.all(np.diff(da) >= 0.0)   # convex energy
    s, ds = silu(phi, Z)
    assert s.min() == pytest.approx(-0.2785 / Z, rel=1e-3) and ds.min() < -0.09   # SiLU's well, for contrast
    far, deep = phi < -40.0 / Z, phi > 40.0 / Z
    assert np.all(a[far] < 1e-17 / Z) and np.all(np.abs(s[far]) < 1e-15 / Z)
    np.testing.assert_allclose(a[deep], phi[deep], rtol=1e-15, atol=1e-18 / Z)
    np.testing.assert_allclose(a[deep], s[deep], rtol=1e-15, atol=1e-16 / Z)
    assert softplus(np.array([0.0]), Z)[0][0] == pytest.approx(math.log(2.0) / Z, rel=1e-15)
    # the derivative is exact, and nothing overflows far out
    h = 1e-4 / Z
    np.testing.assert_allclose(da, (softplus(phi + h, Z)[0] - softplus(phi - h, Z)[0]) / (2 * h), rtol=1e-6,
                               atol=1e-12)
    with np.errstate(over="raise", invalid="raise", divide="raise"):      # underflow to 0 is the answer
        a, da = softplus(np.array([-1e4, 1e4]) / Z, Z)
    assert a[0] == 0.0 and a[1] == pytest.approx(1e4 / Z) and da.tolist() == [0.0, 1.0]


def test_the_law_is_a_checked_choice():
    assert LAWS == ("silu", "softplus") and ContactParams().law == "silu"           # the thesis' by default
    with pytest.raises(ValueError, match="contact.law: must be one of silu, softplus"):
        ContactParams(law="relu")
    data = yaml.safe_load(find_scene("catheter_tube").read_text())
    data["contact"]["law"] = "ReLU"
    with pytest.raises(ValueError, match="contact.law"):
        Simulation.from_dict(data, base_dir=find_scene("catheter_tube").parent)
    assert activation(np.array([1e-6]), Z, "silu")[0] == silu(np.array([1e-6]), Z)[0]


def _tube(law):
    path = find_scene("catheter_tube")
    data = yaml.safe_load(path.read_text())
    data["contact"]["law"] = law
    return Simulation.from_dict(data, base_dir=path.parent)


def test_both_laws_give_the_same_equilibrium_up_to_the_soft_layer():
    """The laws differ only within a few 1/z (0.15 um) of the wall: the equilibria of the thesis catheter lying on
    the curved tube's wall agree to a fraction of a micrometre and their reactions to a fraction of a per cent."""
    a, b = (_tube(law).move_to(insertion=0.07) for law in LAWS)
    assert a.converged and b.converged
    assert (a.contact_gaps > 0).sum() >= 2 and (b.contact_gaps > 0).sum() >= 2       # resting on the wall
    assert np.abs(a.positions - b.positions).max() < 1e-6
    np.testing.assert_allclose(a.base_wrench[:3], b.base_wrench[:3], rtol=0,
                               atol=5e-3 * np.linalg.norm(b.base_wrench[:3]))


def test_softplus_advances_the_curved_tube_without_a_fold():
    """The realtime_step bench's catheter_curved_tube case (10 mm/s from 5 to 95 mm): with SiLU the Newton path
    meets folds where a node enters the attraction well (2 ticks relax, each spending the whole budget of 150
    evaluations and Jacobians); with softplus every tick converges in its own tick (19 at most here)."""
    sim = _tube("softplus")
    sim.move_to(insertion=0.005)
    rod = sim.stepper.rod
    worst = 0
    for _ in range(900):
        sim.command(insertion_rate=0.01)
        before = rod.nfev + rod.njev
        st = sim.step(0.01)
        assert st.converged, st.message
        worst = max(worst, rod.nfev + rod.njev - before)
    assert st.inserted_length == pytest.approx(0.095)
    assert worst <= 40, worst


def test_the_fixed_grid_spacing_is_a_length_and_checked():
    """``contact.spacing`` places the fixed grid's nodes every so many metres whatever the device length (a 1.8 m
    guidewire with 50 nodes had them 37 mm apart); it is refused where it does not apply."""
    from catheter_sim_ros.contact import node_spacing

    sim = Simulation.from_yaml("carotid")
    params = sim.scene.contact
    assert params.grid == "fixed" and params.spacing == 2e-3
    st = sim.move_to(insertion=0.0301)
    grid = sim.stepper.rod.prepare(st.inserted_length)[0]
    offsets = grid.X[grid.contact] - grid.s
    np.testing.assert_allclose(np.diff(offsets[:-1]), 2e-3, rtol=1e-12)            # every 2 mm, then the tip
    assert offsets.size == 17 and offsets[-1] == pytest.approx(0.0301)
    assert node_spacing(params, 1.8, 0.03) == 2e-3
    assert node_spacing(ContactParams(grid="fixed", nodes=51), 1.5, 0.03) == pytest.approx(0.03)
    assert node_spacing(ContactParams(nodes=51), 1.5, 0.03) == pytest.approx(6e-4)
    with pytest.raises(ValueError, match="contact.spacing: applies to grid: fixed only"):
        ContactParams(spacing=1e-3)
    with pytest.raises(ValueError, match=r"contact.spacing: must be a finite number > 0 m"):
        ContactParams(grid="fixed", spacing=0.0)
    data = yaml.safe_load(find_scene("carotid").read_text())
    data["contact"]["spacing"] = -1.0
    with pytest.raises(ValueError, match=r"contact.spacing: must be in \(0.0, 1.0\]"):
        Simulation.from_dict(data, base_dir=find_scene("carotid").parent)
