"""The Coulomb law of the contact model (contact.py) and its return mapping, on a block pressed onto the vessel
wall: sticking below the Coulomb limit, sliding at it, rate independence and dissipation around a load cycle.

The block is one contact node on the floor of catheter_tube's straight lead-in, pressed onto the wall by a
constant force and loaded along the tube by a force or by a spring whose far end is driven. Each tick solves
the block's equilibrium with Newton on the exact contact derivative, then updates the anchor with
``return_map``, as the rod steppers do for every contact node.
"""
import numpy as np
import pytest

from catheter_sim_ros import Simulation
from catheter_sim_ros.contact import ContactParams, contact_forces, return_map
from catheter_sim_ros.scene import scene_data

MU = 0.3
PRESS = 1e-3                 # N, normal load
PARAMS = ContactParams(stiffness=1000.0, activation=6.5e6, friction=MU, slip_length=1e-5)


@pytest.fixture(scope="module")
def block():
    wall = Simulation.from_dict(scene_data("catheter_tube")).scene.wall
    r = np.array([[0.01, 0.0, -0.002]])
    for _ in range(3):                                       # onto the wall surface
        s = wall.evaluate(r, hessian=False)
        r = r - (s.zeta / s.grad_norm ** 2)[:, None] * s.gradient
    s = wall.evaluate(r, hessian=False)
    inward = -s.gradient[0] / s.grad_norm[0]                 # the contact force's direction, into the lumen
    along = np.array([1.0, 0.0, 0.0]) - inward[0] * inward   # along the tube, in the tangent plane
    return wall, r, inward, along / np.linalg.norm(along)


def _equilibrium(wall, r, anchors, load, stiffness=0.0, driver=None):
    """Block position where press + load + spring + wall force = 0 (Newton, exact derivative)."""
    for _ in range(60):
        f, D, gap, _ = contact_forces(r, wall, PARAMS, anchors=anchors)
        residual = load + f[0] + (stiffness * (driver - r[0]) if stiffness else 0.0)
        if np.linalg.norm(residual) < 1e-15:
            break
        r = r - np.linalg.solve(D[0] - stiffness * np.eye(3), residual)[None]
    else:
        raise AssertionError("block equilibrium did not converge")
    f, _, gap, _ = contact_forces(r, wall, PARAMS, anchors=anchors, derivatives=False)
    return r, f[0], gap


def _split(wall, r, force):
    """Normal force magnitude and tangential force vector."""
    n = wall.evaluate(r, hessian=False).normal[0]
    fn = force @ n
    return abs(fn), force - fn * n


def _drive(block, path, stiffness):
    """Ticks with the spring's far end at each point of ``path``; per tick: block position, |normal force|,
    tangential force, |anchor motion| (the plastic slip), spring force."""
    wall, r0, inward, _ = block
    r, anchors, out = r0.copy(), r0.copy(), []
    for p in path:
        r, f, gap = _equilibrium(wall, r, anchors, -PRESS * inward, stiffness, p)
        normal = wall.evaluate(r, hessian=False).normal
        moved = return_map(r, anchors, normal, gap, PARAMS.slip_length)
        fn, ft = _split(wall, r, f)
        step = (moved - anchors)[0]
        plastic = float(np.linalg.norm(step - (step @ normal[0]) * normal[0]))     # the anchor's tangential move
        out.append((r[0].copy(), fn, ft, plastic, stiffness * (p - r[0])))
        anchors = moved
    return out, r, anchors


@pytest.mark.parametrize("fraction", [0.5, 0.97, 0.999])
def test_block_sticks_below_the_coulomb_limit_for_1000_ticks(block, fraction):
    """A tangential load below mu |n| holds: the block takes its elastic slip (< the slip length) while the
    load ramps up, then does not move over 1,000 ticks. (The law before this change slid above
    3/sqrt(10) = 0.95 of the limit.)"""
    wall, r0, inward, along = block
    r, anchors, track = r0.copy(), r0.copy(), []
    for tick in range(1010):
        load = -PRESS * inward + along * fraction * MU * PRESS * min(1.0, tick / 10)
        r, f, gap = _equilibrium(wall, r, anchors, load)
        anchors = return_map(r, anchors, wall.evaluate(r, hessian=False).normal, gap, PARAMS.slip_length)
        track.append(r[0].copy())
    track = np.array(track)
    drift = np.linalg.norm(track[10:] - track[10], axis=1).max()
    assert drift <= 1e-12, f"drifted {drift:.3g} m under {fraction} of the Coulomb limit"
    slip = (track[-1] - r0[0]) @ along
    assert 0.0 < slip < PARAMS.slip_length
    fn, ft = _split(wall, r, f)
    assert -(ft @ along) / (MU * fn) == pytest.approx(fraction, rel=1e-4)     # the wall takes the whole load


@pytest.mark.parametrize("dt", [0.01, 0.001])
def test_block_slides_at_exactly_mu_times_the_normal_force(block, dt):
    """Dragged along the wall at 1 mm/s on a stiff spring, the block slides with a friction force of
    mu |n| (+-1 %, measured: exact to the solver tolerance), at 100 Hz and at 1 kHz ticks."""
    wall, r0, inward, along = block
    n = int(round(0.1 / dt))
    out, _, _ = _drive(block, [r0[0] + along * 1e-3 * dt * i for i in range(n)], stiffness=100.0)
    sliding = [o for o in out if o[3] > 1e-7 * PARAMS.slip_length]          # ticks with plastic slip
    assert len(sliding) >= n // 2
    for _, fn, ft, _, _ in sliding:
        assert np.linalg.norm(ft) == pytest.approx(MU * fn, rel=0.01)
        assert ft @ along < 0.0
    assert np.linalg.norm(sliding[-1][2]) == pytest.approx(MU * sliding[-1][1], rel=1e-9)


def test_block_dissipates_over_a_load_cycle_the_same_at_100_hz_and_1_khz(block):
    """Driven forth and back through +-50 um (a closed path), the driver's work is positive and equals the
    friction dissipation mu |n| |plastic slip| plus the energy still stored at the end (spring and elastic
    slip), and does not depend on the tick rate."""
    wall, r0, inward, along = block
    stiffness, amplitude, eps = 100.0, 5e-5, PARAMS.slip_length
    work = {}
    for n in (100, 1000):            # ticks per quarter cycle
        s = np.concatenate((np.linspace(0, amplitude, n), np.linspace(amplitude, -amplitude, 2 * n)[1:],
                            np.linspace(-amplitude, 0, n)[1:]))
        path = [r0[0] + along * x for x in s]
        out, r, anchors = _drive(block, path, stiffness)
        driver = sum(0.5 * (a[4] + b[4]) @ (q - p) for a, b, p, q in zip(out, out[1:], path, path[1:]))
        dissipated = sum(MU * fn * slip for _, fn, _, slip, _ in out[1:])
        elastic = np.linalg.norm(r[0] - anchors[0])
        assert elastic <= eps
        stored = 0.5 * stiffness * np.sum((path[-1] - r[0]) ** 2) + \
            MU * out[-1][1] * (elastic ** 2 / eps - elastic ** 3 / (3 * eps ** 2))   # mu|n| * integral of h
        assert driver > 0.0 and dissipated > 0.0
        assert driver == pytest.approx(dissipated + stored, rel=0.01)
        work[n] = driver
    assert work[1000] == pytest.approx(work[100], rel=0.01)
