"""Real patient anatomy (AneuRisk65 internal carotids, config/anatomy/aneurisk): the files as published in
VMTK's CSV format load, fit, are listed with their provenance, and the catheter passes the siphon's first
bend, where a relaxation stopped after 20 relaxation times once jammed every tick."""
import functools
import warnings

import numpy as np
import pytest

from catheter_sim_ros import Simulation, surfaces, vessels
from catheter_sim_ros.real_anatomy import (INLET_OFFSET, fit_real_case, real_case_centerline, real_case_scene,
                                           real_cases, save_real_case_wall)
from catheter_sim_ros.resources import data_dirs
from catheter_sim_ros.vessel_graph import CentrelinePath

J_TIP = {"shape": "j", "radius": 0.008, "angle": 0.8, "plane_angle": float(np.pi)}
CASES = ("C0006", "C0007", "C0009", "C0010", "C0011")


@functools.lru_cache(maxsize=None)
def _fitted(name: str):
    """(wall, centreline branch) of a case fitted from its CSV (seconds each: once per test session)."""
    return fit_real_case(name)


def test_a_saved_wall_is_the_fitted_one(tmp_path):
    """The blob file a bench fits once per case and reuses for several devices gives the same wall."""
    wall, branch = _fitted("C0010")
    path = save_real_case_wall("C0010", tmp_path / "C0010.blobs")
    scene = real_case_scene("C0010", "diagnostic_5fr", wall_file=path)
    assert scene["vessel"] == {"type": "blobs", "path": str(path)}
    loaded = Simulation.from_dict(scene).scene.wall
    np.testing.assert_array_equal(loaded.centers, wall.centers)
    np.testing.assert_array_equal(loaded.widths, wall.widths)
    assert loaded.threshold == wall.threshold
    np.testing.assert_array_equal(loaded.zeta(branch.points), wall.zeta(branch.points))


def _scene_with_fitted_wall(name: str, tmp_path, **kw) -> dict:
    path = tmp_path / f"{name}.blobs"
    surfaces.save_blobs(_fitted(name)[0], path)
    return real_case_scene(name, wall_file=path, **kw)


def test_every_case_is_found_with_its_provenance():
    cases = real_cases()
    assert sorted(cases) == list(CASES)
    sources = (data_dirs("config", "anatomy", "aneurisk")[0] / "SOURCES.md").read_text(encoding="utf-8")
    for required in ("CC BY-NC 3.0", "Sangalli", "hkjeldsberg/AneuriskDatabase",
                     "b4e1938723e3309f50e1bc316dcfaf5e8d89c012"):
        assert required in sources
    for name, path in cases.items():
        assert path.read_text(encoding="utf-8").splitlines()[0] == "X,Y,Z,MaximumInscribedSphereRadius"
        points, radii, arc = real_case_centerline(name)
        rows = points.shape[0]
        assert f"| {name} | {rows} | {arc[-1] * 1e3:.1f} mm |" in sources, name
        # one published row per millimetre, about: the spacing the notes promise
        assert 0.25e-3 < np.median(np.diff(arc)) < 1.5e-3 and np.all(np.diff(arc) < 1.5e-3)
        assert 0.4e-3 < radii.min() and radii.max() < 3e-3


def test_data_in_mm_without_scale_is_flagged():
    """The published files are in mm: read as metres they are a vessel metres wide, which the import warns of."""
    points, radii = surfaces.load_centerline_csv(real_cases()["C0007"])
    with pytest.warns(UserWarning, match=r"are the units right\?.*scale: 0.001"):
        vessels.warn_implausible_radii(radii, "C0007")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vessels.warn_implausible_radii(radii * 1e-3, "C0007", 1e-3)


@pytest.mark.parametrize("name", CASES)
def test_each_case_fits_its_wall_to_the_published_radius(name):
    """Fitted at load from the CSV: the centreline inside the wall everywhere, and the wall at the published
    radius: median within 1 %, nine in ten samples within 5 % (where the radius changes by half within a few
    mm, at an aneurysm's neck, a blob row cannot follow and the worst samples are off by up to 26 %)."""
    wall, branch = _fitted(name)
    assert wall.zeta(branch.points).max() < 0
    c, t, r = branch.sample(0.5 * float(branch.radii.min()))
    error = np.abs(vessels.wall_radii(wall, c, t, r) - r[:, None]) / r[:, None]    # inf: no wall near
    assert np.median(error) < 0.01, np.median(error)
    assert np.mean(error < 0.05) > 0.9, np.mean(error < 0.05)


def test_scene_enters_at_the_inlet_along_the_vessel():
    points, radii, _ = real_case_centerline("C0010")
    route = CentrelinePath(points, radii, ("C0010",))
    scene = real_case_scene("C0010", "diagnostic_5fr")
    np.testing.assert_allclose(scene["insertion"]["point"], route.point_at(INLET_OFFSET))
    # the vessel's axis at the entry
    chord = route.point_at(INLET_OFFSET + 1e-3) - route.point_at(INLET_OFFSET - 1e-3)
    np.testing.assert_allclose(scene["insertion"]["direction"], chord / np.linalg.norm(chord), atol=1e-12)
    assert abs(np.dot(scene["insertion"]["up"], scene["insertion"]["direction"])) < 1e-12
    with pytest.raises(ValueError, match=r"unknown real anatomy case 'C9999'.*C0006"):
        real_case_scene("C9999")


@pytest.mark.parametrize("tick_work", [24, 10])
def test_thesis_catheter_passes_the_first_siphon_bend(tmp_path, tick_work):
    """C0006 from 40 to 52 mm inserted at 10 mm/s: the J tip meets the siphon's first bend (about 2 mm bend
    radius in a 1.3-1.7 mm lumen) at 45 mm, where the equilibrium folds. Every tick is served (converged, or
    relaxing through the fold with the device held), none fails, and the catheter gets through: also with a
    tick budget below the cost of one relaxation step, which once held the device for ever."""
    scene = _scene_with_fitted_wall("C0006", tmp_path, preset="thesis_catheter", tip=J_TIP)
    scene["solver"]["tick_work"] = tick_work
    sim = Simulation.from_dict(scene)
    assert sim.move_to(insertion=0.040).converged
    failed, relaxing = [], 0
    for _ in range(1500):
        sim.command(insertion_rate=0.01)
        st = sim.step(0.01)
        relaxing += st.relaxing
        if not (st.converged or st.relaxing):
            failed.append((st.inserted_length, st.message))
        if st.inserted_length >= 0.052 - 1e-9:
            break
    assert not failed, failed[:3]
    assert st.inserted_length >= 0.052 - 1e-9, (st.inserted_length, st.message)
    assert relaxing > 0               # the fold was met (else this test no longer tests the relaxation)


def test_newton_steps_cross_the_residual_valley_to_the_equilibrium_the_flow_reaches(tmp_path, monkeypatch):
    """Why Newton failed where no fold was (issue 15): in C0009, the thesis catheter with the J tip advanced
    straight to 65.4 mm meets at 65.5 mm an equilibrium that the line search on |G| cannot reach (40 iterations
    end at a relative residual of ~1e-3; the Taubin contact force is not a gradient and the rod has nearly free
    modes), so the tick was relaxed over 14 ticks. The watchdog's full Newton steps reach it in one solve; it is
    stable, 0.08 mm from the start, and the very equilibrium the fold relaxation, the damped flow (5.21), reaches.
    A solve that the tick's work cuts short in the middle of those steps resumes them to the same equilibrium,
    and a root further than WATCHDOG_MAX_MOVE is left to the flow."""
    from catheter_sim_ros import quasi_static
    from catheter_sim_ros.quasi_static import SolverSettings

    monkeypatch.setattr(quasi_static, "WATCHDOG_STEPS", 0)          # the path the old solver took to 65.4 mm
    sim = Simulation.from_dict(_scene_with_fitted_wall("C0009", tmp_path, preset="thesis_catheter", tip=J_TIP))
    for _ in range(2000):
        if sim.state.inserted_length >= 0.0654 - 1e-9 and sim.state.converged:
            break
        sim.command(insertion_rate=0.01)
        sim.step(0.01)
    assert sim.state.inserted_length == pytest.approx(0.0654, abs=1e-9) and sim.state.converged
    stepper = sim.stepper
    rod, good = stepper.rod, stepper._good
    L, g0, settings = good.L + 1e-4, stepper.pose(good.theta), SolverSettings(max_iterations=40)

    def solve(**kw):
        return rod.equilibrium(good.q, L, g0, None, settings, **kw)

    assert not solve().converged                                     # the line search alone stalls
    monkeypatch.setattr(quasi_static, "WATCHDOG_STEPS", 12)
    root = solve()
    assert root.converged and root.residual <= 1e-8, root.message
    start = rod.evaluate(good.q, L, g0, None, jacobian=False).kin.positions
    moved = np.linalg.norm(root.evaluation.kin.positions - start, axis=1).max()
    assert 1e-5 < moved < quasi_static.WATCHDOG_MAX_MOVE
    # cut into 16-unit pieces, as a real-case tick is: the watchdog's state is carried from call to call
    res, calls, carried = solve(max_work=16), 1, 0
    while res.exhausted and calls < 20:
        carried += res.resume is not None
        res = rod.equilibrium(res.q, L, g0, None, settings, max_work=16, resume=res.resume)
        calls += 1
    assert res.converged and carried > 0, (calls, res.message)
    np.testing.assert_allclose(res.evaluation.kin.positions, root.evaluation.kin.positions, atol=1e-9)
    # a root further away than the watchdog may go: left to the flow (the stepper relaxes)
    monkeypatch.setattr(quasi_static, "WATCHDOG_MAX_MOVE", 0.5 * moved)
    far = solve()
    assert not far.converged and "the damped flow chooses the branch" in far.message
    # the second solver: the fold relaxation without the watchdog ends at the same equilibrium
    monkeypatch.setattr(quasi_static, "WATCHDOG_STEPS", 0)
    for ticks in range(1, 200):
        sim.command(insertion_rate=0.01)
        st = sim.step(0.01)
        if st.converged:
            break
    assert ticks > 3 and st.inserted_length == pytest.approx(L, abs=1e-12)
    np.testing.assert_allclose(st.positions, root.evaluation.kin.positions, atol=1e-9)
