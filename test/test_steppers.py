"""The stepper interface behind the Simulation façade: registry, outcomes, failures that never raise, and a
device that holds where the catheter is when a tick cannot follow the command."""
import dataclasses

import numpy as np
import pytest

from catheter_sim_ros import Simulation, steppers
from catheter_sim_ros.quasi_static_steppers import FlowStepper, NewtonStepper, QuasiStaticSettings, parse_settings
from catheter_sim_ros.scene import find_scene, load_scene, scene_data
from catheter_sim_ros.steppers import DevicePose, StepOutcome, Stepper, make_stepper, register_stepper
from test_simulation import _sim          # catheter_tube with solver settings changed


def test_registry_builds_the_stepper_the_scene_names():
    scene = load_scene("catheter_tube")
    assert isinstance(make_stepper(scene), NewtonStepper)
    for name in ("bdf", "radau", "rk45"):
        st = make_stepper(dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, name=name)))
        assert isinstance(st, FlowStepper) and st.name == name and isinstance(st, Stepper)
    bad = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, name="euler"))
    with pytest.raises(ValueError, match="solver.name: must be one of newton, bdf, radau, rk45, collocation"):
        make_stepper(bad)
    with pytest.raises(ValueError, match="stepper name: must be an identifier"):
        register_stepper("not a name", NewtonStepper)


def test_a_registered_stepper_runs_through_the_facade_and_the_scene(monkeypatch):
    calls = []

    class Counting(NewtonStepper):
        def advance(self, start, end, dt):
            calls.append((start, end, dt))
            return super().advance(start, end, dt)

    monkeypatch.setattr(steppers, "_REGISTERED", {})
    register_stepper("counting", Counting, parse_settings)
    sim = _sim(name="counting")                       # the scene parser accepts registered names
    sim.command(insertion_rate=0.01)
    a = [sim.step(0.01) for _ in range(3)]
    assert [c[2] for c in calls] == [0.01] * 3 and all(s.converged and s.solver == "counting" for s in a)
    # start is the pose the catheter reached, end the device pose of the tick
    assert calls[1][0] == DevicePose(a[0].inserted_length, a[0].base_rotation)
    assert calls[1][1].inserted_length == pytest.approx(a[0].inserted_length + 1e-4)


def test_each_solver_parses_its_own_settings(monkeypatch):
    """The scene hands the ``solver:`` mapping to the named solver's module: the quasi-static one checks its
    keys and ranges; a stepper registered without a parser gets the mapping as it is."""
    data = scene_data("catheter_tube")
    scene = Simulation.from_dict(data).scene
    assert isinstance(scene.solver, QuasiStaticSettings) and scene.solver.equilibrium.max_iterations == 12
    data["solver"]["max_iterations"] = 0
    with pytest.raises(ValueError, match=r"solver\.max_iterations: must be in \[1, 1000\]"):
        Simulation.from_dict(data)
    seen = []

    class Custom(NewtonStepper):
        def __init__(self, scene):
            seen.append(scene.solver)
            super().__init__(dataclasses.replace(scene, solver=QuasiStaticSettings(name="custom")))

    monkeypatch.setattr(steppers, "_REGISTERED", {})
    register_stepper("custom", Custom)
    data["solver"] = {"name": "custom", "horizon": 3}
    Simulation.from_dict(data)
    assert seen == [steppers.SolverOptions("custom", {"name": "custom", "horizon": 3})]


def test_outcome_carries_the_state_the_facade_publishes():
    sim = _sim()
    sim.command(insertion_rate=0.02)
    st = sim.step(0.01)
    out = sim.stepper.advance(DevicePose(st.inserted_length, st.base_rotation),
                              DevicePose(st.inserted_length + 2e-4, 0.0), 0.01)
    assert isinstance(out, StepOutcome) and out.converged and out.pose.inserted_length == st.inserted_length + 2e-4
    n = out.positions.shape[0]
    assert out.rotations.shape == (n, 3, 3) and out.arc_length.shape == (n,)
    assert out.arc_length[0] == 0.0 and out.arc_length[-1] == pytest.approx(out.pose.inserted_length)
    assert out.base_wrench.shape == (6,) and out.tip_wrench.shape == (6,)


def test_a_failing_tick_holds_the_device_where_the_catheter_is_and_recovers_at_once():
    """Before, the device kept advancing while every tick failed, so the catheter fell ever further behind and
    the next solve had to jump the whole gap."""
    sim = _sim()
    sim.command(insertion_rate=0.02)
    good = sim.step(0.01)
    rod = sim.stepper.rod
    real = rod.equilibrium

    def broken(*a, **k):
        raise FloatingPointError("injected")

    rod.equilibrium = broken
    failed = [sim.step(0.01) for _ in range(5)]
    assert all(not s.converged and "solver error: FloatingPointError: injected" in s.message for s in failed)
    assert all(s.inserted_length == good.inserted_length and s.insertion_rate == 0.0 for s in failed)
    assert np.array_equal(failed[-1].positions, good.positions)
    rod.equilibrium = real
    back = sim.step(0.01)
    assert back.converged and back.inserted_length == pytest.approx(good.inserted_length + 0.02 * 0.01)


def test_a_position_target_is_still_reached_after_failed_ticks():
    sim = _sim()
    target = sim.state.inserted_length + 0.004
    sim.command(insertion=target)
    rod = sim.stepper.rod
    real = rod.equilibrium
    rod.equilibrium = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("injected"))
    for _ in range(3):
        assert not sim.step(0.01).converged
    rod.equilibrium = real
    st = sim.state
    for _ in range(50):
        st = sim.step(0.01)
    assert st.converged and st.inserted_length == pytest.approx(target)


def test_from_dict_resolves_relative_files_against_base_dir(tmp_path):
    data = scene_data("carotid")
    assert data["vessel"]["path"].startswith("../vessels/")
    with pytest.raises(ValueError, match="cannot be read"):
        Simulation.from_dict(data)                    # relative to the working folder: not there
    sim = Simulation.from_dict(data, base_dir=find_scene("carotid").parent)
    assert sim.scene.wall is not None and sim.scene.wall.n_blobs > 100


def test_a_hard_tick_costs_tens_of_evaluations_not_hundreds(carotid_centerline):
    """Twisting the J tip onto the carotid's branch wall (the README demo, ticks 1000-1100, centreline gap): the secant
    predictor starts some ticks with the tip deep in the wall, where no Newton direction decreases the residual.
    Newton gives up after two line-search failures and restarts from the last equilibrium (it used to spend
    12 iterations of 8 trial evaluations, 110 evaluations in one tick); the states are those of a solve that
    converges from there, or relax toward it over a few ticks (issue 15's bounded ticks), never failed."""
    from catheter_sim_ros.profile import DEMO_PROFILE, load_profile

    sim = carotid_centerline()
    profile = load_profile(DEMO_PROFILE)
    rod = sim.stepper.rod
    worst = 0
    for k in range(1100):
        seg = profile.at((k + 0.5) * 0.01)[1]
        sim.command(insertion_rate=seg.insertion_rate or 0.0, rotation_rate=seg.rotation_rate or 0.0)
        before = rod.nfev
        st = sim.step(0.01)
        assert st.converged or st.relaxing, st.message
        worst = max(worst, rod.nfev - before)
    assert 10 < worst <= 50, worst


@pytest.mark.parametrize("eigenvalues, stable", [((1.0, 2.0), True), ((1.0, -0.5), False), ((1.0, -1e-12), True),
                                                 ((1.0, -1e-6), False)])
def test_stability_under_the_damped_flow_is_judged_by_the_eigenvalues_of_k_inverse_j(eigenvalues, stable):
    """An equilibrium the watchdog's Newton steps reach is kept only if the flow (5.21) K qdot = -G would stay
    there: every eigenvalue of K^-1 dG/dq with a positive real part (within STABILITY_TOLERANCE of the largest,
    for the nearly free modes of a rod in a vessel); K is any SPD matrix, J need not be symmetric."""
    from catheter_sim_ros.quasi_static import QuasiStaticRod

    rng = np.random.default_rng(3)
    B = rng.normal(size=(2, 2))
    K = B @ B.T + 2.0 * np.eye(2)
    V = rng.normal(size=(2, 2))
    J = K @ V @ np.diag(eigenvalues) @ np.linalg.inv(V)          # K^-1 J has exactly these eigenvalues
    assert QuasiStaticRod._stable(J, K) is stable
    spiral = K @ np.array([[1.0, -5.0], [5.0, 1.0]])              # the complex pair 1 +- 5i: a damped spiral
    assert QuasiStaticRod._stable(spiral, K)
    assert not QuasiStaticRod._stable(-spiral, K)
    assert QuasiStaticRod._stable(None, K)
