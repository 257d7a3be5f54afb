import copy
import math

import numpy as np
import pytest

from catheter_sim_ros import Simulation
from catheter_sim_ros.scene import scene_data

BASE = scene_data("catheter_tube")


def _sim(**solver):
    data = copy.deepcopy(BASE)
    data["solver"].update(solver)
    return Simulation.from_dict(data)


def test_velocity_commands_are_clamped_and_integrated():
    sim = _sim()
    L0 = sim.state.inserted_length
    sim.command(insertion_rate=1.0)                       # above max_speed = 0.05 m/s
    st = sim.step(0.1)
    assert st.inserted_length == pytest.approx(L0 + 0.005)
    assert st.insertion_rate == pytest.approx(0.05)
    sim.command(insertion_rate=-1.0)
    for _ in range(5):
        st = sim.step(0.1)
    assert st.inserted_length == pytest.approx(sim.scene.insertion.min_length)
    assert st.converged


def test_position_commands_reach_targets_at_the_speed_limit():
    sim = _sim()
    sim.command(insertion=0.02, rotation=1.0)
    st = sim.step(0.1)
    assert st.inserted_length == pytest.approx(sim.scene.insertion.initial_length + 0.005)
    for _ in range(10):
        st = sim.step(0.1)
    assert st.inserted_length == pytest.approx(0.02)
    assert st.base_rotation == pytest.approx(1.0)
    sim.command(insertion=10.0)                           # clamped to the catheter length
    assert sim._targets[0] == pytest.approx(sim.length)


@pytest.mark.parametrize("kw", [dict(insertion_rate=math.nan), dict(rotation_rate=math.inf),
                                dict(insertion="fast"), dict(insertion_rate=0.01, insertion=0.02)])
def test_bad_commands_raise_and_change_nothing(kw):
    sim = _sim()
    sim.command(insertion_rate=0.01)
    with pytest.raises(ValueError):
        sim.command(**kw)
    assert sim._rates == [0.01, 0.0] and sim._mode == "velocity"
    with pytest.raises(ValueError, match="dt"):
        sim.step(-1.0)


def test_failed_tick_is_reported_and_the_next_starts_from_the_last_good_equilibrium():
    sim = _sim()
    good = sim.state
    sim.command(insertion_rate=0.05)
    # make every solve fail: the equilibrium solver raises inside step()
    orig = sim.stepper.rod.equilibrium

    def broken(*a, **k):
        raise FloatingPointError("injected")

    sim.stepper.rod.equilibrium = broken
    st = sim.step(0.01)
    assert not st.converged and "injected" in st.message
    assert np.array_equal(st.positions, good.positions)      # last good equilibrium shown
    sim.stepper.rod.equilibrium = orig
    st2 = sim.step(0.01)
    assert st2.converged and st2.inserted_length > good.inserted_length


def test_budget_exhaustion_is_reported_not_raised():
    """An unreachable tolerance with a tight work budget: the ticks that cannot converge relax over several
    ticks, then report the failure; every one says why, and the device never runs ahead of the catheter."""
    data = copy.deepcopy(BASE)
    data["solver"].update(max_iterations=1, tolerance=1e-12, tick_work=24)
    data["contact"]["law"] = "silu"         # whose folds end the relaxations sooner than the scene's softplus
    sim = Simulation.from_dict(data)
    sim.command(insertion=0.06)
    states = [sim.step(0.05) for _ in range(30)]
    assert all(isinstance(s.converged, bool) for s in states)
    failed = [s for s in states if not s.converged]
    assert failed and all(s.message for s in failed)
    assert any(s.relaxing for s in failed) and any(not s.relaxing for s in failed)
    assert all("relaxing toward equilibrium" in s.message for s in failed if s.relaxing)
    assert max(s.inserted_length for s in states) < 0.06


def test_reset_restores_the_initial_state():
    sim = _sim()
    first = sim.state
    sim.command(insertion_rate=0.02, rotation_rate=0.5)
    for _ in range(20):
        sim.step(0.01)
    st = sim.reset()
    assert st.time == 0.0 and st.inserted_length == first.inserted_length
    assert np.allclose(st.positions, first.positions)


def test_base_wrench_balances_contact_forces_and_loads():
    data = copy.deepcopy(BASE)
    data["loads"] = {"gravity": [0.0, 0.0, -9.81]}
    sim = Simulation.from_dict(data)
    st = sim.move_to(insertion=0.06)
    assert st.converged and len(st.contact_points) >= 1
    ev = sim.stepper.rod.evaluate(st.q, st.inserted_length, sim.pose(st.base_rotation), jacobian=False)
    total_force = ev.node_force.sum(axis=0)
    assert np.allclose(st.base_wrench[:3], total_force, atol=1e-15)
    r0 = sim.scene.insertion.point
    torque = np.cross(ev.kin.positions - r0, ev.node_force).sum(axis=0)
    assert np.allclose(st.base_wrench[3:], torque, atol=1e-15)
    # pushing into the bend: the catheter pushes the device back (against the insertion direction)
    assert st.base_wrench[:3] @ sim.scene.insertion.direction < 0


def test_friction_zero_is_exactly_frictionless():
    a = copy.deepcopy(BASE)
    a["contact"]["friction"] = 0.0
    b = copy.deepcopy(BASE)
    b["contact"].pop("friction")
    sa, sb = Simulation.from_dict(a), Simulation.from_dict(b)
    xa, xb = sa.move_to(insertion=0.05), sb.move_to(insertion=0.05)
    assert np.array_equal(xa.positions, xb.positions)
    # and the contact law with anchors but mu = 0 adds exactly nothing
    from catheter_sim_ros.contact import ContactParams, contact_forces
    r = xa.positions[-5:]
    p0 = ContactParams(stiffness=1000.0, activation=6.5e6, friction=0.0)
    f1, D1, _, _ = contact_forces(r, sa.scene.wall, p0, anchors=r + 1e-4)
    f2, D2, _, _ = contact_forces(r, sa.scene.wall, p0, anchors=None)
    assert np.array_equal(f1, f2) and np.array_equal(D1, D2)


def test_friction_resists_withdrawal():
    out = {}
    for mu in (0.0, 0.3):
        data = copy.deepcopy(BASE)
        data["contact"]["friction"] = mu
        sim = Simulation.from_dict(data)
        sim.move_to(insertion=0.06)
        sim.command(insertion_rate=-0.01)
        forces = [sim.step(0.01).base_wrench[:3] @ sim.scene.insertion.direction for _ in range(30)]
        out[mu] = np.median(forces[10:])
    assert out[0.3] > out[0.0]


def test_ode_path_relaxes_to_the_newton_equilibrium():
    """Second solver check: the thesis' damped flow (BDF) integrated long enough at a fixed
    insertion reaches the equilibrium the Newton path finds."""
    sim = _sim()
    st = sim.move_to(insertion=0.05)
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    q_start = st.q * 0.9
    sol = sim.stepper.rod.integrate(q_start, (0.0, 50.0), lambda t: (L, g0), 1.0, "BDF", "analytic",
                                    rtol=1e-8, atol=1e-10)
    assert sol.success
    ev = sim.stepper.rod.evaluate(sol.y[:, -1], L, g0, jacobian=False)
    assert np.abs(ev.kin.positions - st.positions).max() < 1e-6


@pytest.mark.parametrize("name", ["bdf", "radau"])
def test_flow_solvers_step_through_the_facade(name):
    sim = _sim(name=name, damping=1e-3)
    sim.command(insertion_rate=0.01)
    for _ in range(5):
        st = sim.step(0.01)
    assert st.converged and st.solver == name
    assert st.inserted_length == pytest.approx(sim.scene.insertion.initial_length + 5e-4)
    assert st.residual < 1e-3


def test_frictionless_insertion_and_removal_pass_through_the_same_equilibria():
    """Without friction the quasi-static state depends on the insertion depth only: the Newton path
    reaches the same equilibria advancing and withdrawing."""
    sim = _sim()
    sim.move_to(insertion=0.03)
    depths = [0.035, 0.045, 0.055]
    forward, backward = {}, {}
    sim.command(insertion_rate=0.01)
    for _ in range(300):
        st = sim.step(0.01)
        for d in depths:
            if abs(st.inserted_length - d) < 1e-9:
                forward[d] = st.positions
        if st.inserted_length >= 0.06 - 1e-12:
            break
    sim.command(insertion_rate=-0.01)
    for _ in range(300):
        st = sim.step(0.01)
        for d in depths:
            if abs(st.inserted_length - d) < 1e-9:
                backward[d] = st.positions
        if st.inserted_length <= 0.03 + 1e-12:
            break
    assert set(forward) == set(backward) == set(depths)
    for d in depths:
        assert np.abs(forward[d] - backward[d]).max() < 1e-6, d


def test_friction_force_does_not_depend_on_the_tick_rate():
    """Withdrawing at 10 mm/s with 100 Hz and 1 kHz ticks gives the same resisting force at every depth
    within 1 %, although the slip per tick (0.1 mm vs 0.01 mm) is 10 and 1 slip lengths. (Measured: 2e-8;
    the law before the return mapping to exactly the Coulomb limit differed by 3-5 %.)"""
    out = {}
    for dt in (0.01, 0.001):
        data = copy.deepcopy(BASE)
        data["contact"]["friction"] = 0.3
        sim = Simulation.from_dict(data)
        sim.move_to(insertion=0.06)
        sim.command(insertion_rate=-0.01)
        depth, force = [], []
        for _ in range(int(round(0.2 / dt))):
            st = sim.step(dt)
            assert st.converged
            depth.append(st.inserted_length)
            force.append(st.base_wrench[:3] @ sim.scene.insertion.direction)
        out[dt] = np.array(depth[::-1]), np.array(force[::-1])
    depth, coarse = out[0.01]
    fine = np.interp(depth, *out[0.001])
    settled = depth < depth[-1] - 0.0005             # after the first 0.5 mm, where the slip builds up
    assert np.all(coarse[settled] > 0)               # the withdrawal is resisted (frictionless: < 0)
    assert np.abs(fine[settled] - coarse[settled]).max() <= 0.01 * np.abs(coarse[settled]).mean()


def test_move_to_arrives_at_the_target_pose():
    sim = _sim()
    st = sim.move_to(insertion=0.04, rotation=-0.5)
    assert st.converged
    assert st.inserted_length == pytest.approx(0.04) and st.base_rotation == pytest.approx(-0.5)
    assert st.time == pytest.approx(0.05 * math.ceil((0.04 - 0.005) / 0.05 / 0.05 - 1e-9), abs=0.051)


def test_free_rod_without_vessel_and_numpy_scalars():
    data = copy.deepcopy(BASE)
    data["vessel"] = {"type": "none"}
    data["loads"] = {"gravity": [0.0, 0.0, -9.81]}
    sim = Simulation.from_dict(data)
    sim.command(insertion_rate=np.float32(0.02), rotation_rate=np.int64(1))
    st = sim.step(np.float64(0.5))
    assert st.converged and st.contact_points.shape == (0, 3)
    assert st.inserted_length == pytest.approx(sim.scene.insertion.initial_length + 0.01)
    # the weight of the free part is carried by the device
    weight = sim.scene.rod.linear_density(np.array([0.0]))[0] * st.inserted_length * 9.81
    assert st.base_wrench[2] == pytest.approx(-weight, rel=1e-9)
    assert st.positions[-1, 2] < 0.0                          # it sags


def test_runs_are_bit_for_bit_reproducible_whatever_the_wall_query_history():
    """catheter_log verify re-simulates a run and expects identical states: wall queries made in between
    (the node's vessel mesh, a viewer's distance checks) must not change the physics."""
    from catheter_sim_ros.surfaces import isosurface
    runs = []
    for pollute in (False, True):
        sim = Simulation.from_yaml("catheter_tube")
        assert not sim.scene.wall.dense
        if pollute:
            isosurface(sim.scene.wall, max_points=5000)
        sim.command(insertion_rate=0.05, rotation_rate=0.5)
        out = []
        for i in range(140):                                   # into the bend: contact from ~tick 80
            st = sim.step(0.01)
            out.append(st.positions.copy())
            if pollute and i % 7 == 0:
                sim.scene.wall.evaluate(st.positions[::3] + 1e-3, hessian=False)
        assert st.contact_points.shape[0] > 0
        runs.append(np.array(out))
    assert np.array_equal(runs[0], runs[1])


def _fold_scene(tick_work=24):
    """The curved tube with lumen contact and SiLU, the catheter moved to 27 mm, just before the fold."""
    data = copy.deepcopy(BASE)
    data["contact"]["surface"] = "catheter"
    data["contact"]["law"] = "silu"         # the fold is the SiLU's: the scene's softplus advances through it
    data["solver"]["tick_work"] = tick_work
    sim = Simulation.from_dict(data)
    sim.move_to(insertion=0.027)
    return sim


def _fold_run(ticks=40, tick_work=24):
    """The thesis catheter in the curved tube with lumen contact and SiLU, advanced at 10 mm/s from 27 mm: at 28.1 mm
    Newton meets a fold (the tip snaps along the wall). Per tick: the state and the rod solver's work."""
    from catheter_sim_ros.quasi_static_steppers import NewtonStepper

    sim = _fold_scene(tick_work)
    assert isinstance(sim.stepper, NewtonStepper)
    rod, rows = sim.stepper.rod, []
    for _ in range(ticks):
        work = rod.nfev + rod.njev
        sim.command(insertion_rate=0.01)
        st = sim.step(0.01)
        rows.append((st, rod.nfev + rod.njev - work))
    return rows


def test_a_fold_relaxes_over_several_ticks_of_bounded_work():
    """Issue 15, bounded latency with ``tick_work: 24``: the snap is spread over ticks of ordinary cost (the old
    single-tick relaxation spent 622 evaluations and 41 Jacobians, 0.5 s, in one tick here). While relaxing, the
    state is the damped flow's, flagged, not converged and not failed, and the device holds; then the catheter
    advances again."""
    tick_work = 24
    rows = _fold_run(tick_work=tick_work)
    relaxing = [k for k, (st, _) in enumerate(rows) if st.relaxing]
    assert len(relaxing) >= 3, relaxing
    assert relaxing == list(range(relaxing[0], relaxing[-1] + 1))          # one relaxation, tick after tick
    assert all(st.converged or st.relaxing for st, _ in rows)             # nothing failed
    assert all(not st.converged for st, _ in rows if st.relaxing)
    held = rows[relaxing[0]][0].inserted_length
    assert all(rows[k][0].inserted_length == held for k in relaxing)
    after = rows[relaxing[-1] + 1][0]
    assert after.converged and after.inserted_length == held and "relaxing" not in after.message
    # then advancing again at the commanded 0.1 mm per tick
    assert rows[-1][0].inserted_length == pytest.approx(held + 1e-4 * (len(rows) - relaxing[-1] - 2), abs=1e-9)
    # the work of every tick: the budget (Newton, the polish and the flow's steps stop at it; only the first flow
    # step of a tick, which is never stopped, could pass it, by less than a step's cost, and here none does)
    assert max(w for _, w in rows) <= tick_work, [w for _, w in rows]
    # and with the default budget the same fold takes fewer, larger ticks, to the same equilibrium
    default = _fold_run(ticks=relaxing[-1] + 2, tick_work=150)
    assert 1 <= sum(st.relaxing for st, _ in default) < len(relaxing)
    assert max(w for _, w in default) <= 150
    settled = next(st for st, _ in default[relaxing[0] + 1:] if st.converged)
    assert settled.inserted_length == held
    np.testing.assert_allclose(settled.positions, after.positions, atol=1e-6)


def test_a_flow_step_the_budget_stops_is_taken_again_whole():
    """The fold relaxation's BDF steps stop where a tick's work is spent (interruptible_step): the stopped step
    is undone and taken whole the next time, so the flow takes the same path, to the last digit, whatever the
    budget (verify replays the budgets of the log, but the path must not hinge on them), and a limited step
    never passes its limit."""
    from catheter_sim_ros.quasi_static import interruptible_step
    from catheter_sim_ros.quasi_static_steppers import RELAX_ATOL, RELAX_RTOL

    data = copy.deepcopy(BASE)
    data["contact"]["surface"] = "catheter"
    sim = Simulation.from_dict(data)
    sim.move_to(insertion=0.027)
    stepper = sim.stepper
    good = stepper._good

    def flow():      # the damped flow from the equilibrium at 27 mm to that at 28.5 mm, the tip along the wall
        return stepper.rod.flow(good.q, 1e5, 0.0285, stepper.pose(0.0), 1.0, None, rtol=RELAX_RTOL,
                                atol=RELAX_ATOL)

    whole, path = flow(), []
    for _ in range(60):                 # steps of 2-11 units: those that refactor are stopped half-way below
        if whole.status != "running":   # the flow has settled and run its course
            break
        whole.step()
        path.append((whole.t, whole.y.copy()))
    assert len(path) >= 20, len(path)   # enough steps, refactoring ones among them, to stop some
    # a stopped step is retried without a limit, as the next tick's first step is; a step stopped after a
    # rejected Newton attempt (8 units) has already halved its step in BDF's difference table, in place
    for room in (2, 5, 8):
        cut, stopped, k, limited = flow(), 0, 0, True
        while k < len(path):
            limit = cut.work[0] + room if limited else None
            stepped, _ = interruptible_step(cut, limit)
            if not stepped:
                stopped += 1
                assert cut.work[0] <= limit
                limited = False
                continue
            limited = True
            assert cut.t == path[k][0], (room, k)
            np.testing.assert_array_equal(cut.y, path[k][1])
            k += 1
        assert stopped > 0, room                # some steps cost more than room: the test stopped them
        assert cut.work[0] > whole.work[0]      # and the stopped steps' work counts


def _failing_flows(monkeypatch, sim, fail):
    """Make the rod's relaxation flows whose BDF ``rtol`` passes ``fail(rtol)`` end failed after their first step
    (as a flow that leaves the rod outside every Newton basin ends); returns the rtol of every flow begun."""
    rod, begun = sim.stepper.rod, []
    real = rod.flow

    def flow(*args, **kwargs):
        integrator = real(*args, **kwargs)
        begun.append(kwargs["rtol"])
        if fail(kwargs["rtol"]):
            step = integrator.step

            def failing():
                step()
                integrator.status = "failed"
                return "injected failure"
            integrator.step = failing
        return integrator

    monkeypatch.setattr(rod, "flow", flow)
    return begun


def test_a_relaxation_that_fails_begins_again_once_at_the_thesis_tolerance(monkeypatch):
    """A fold relaxation that ends without an equilibrium begins again, once, from the last equilibrium with the
    thesis' BDF tolerance (RELAX_RETRY_RTOL), the tick held and flagged relaxing, not failed: relaxations are
    deterministic, so the same coarse flow would end the same way at every later tick and the catheter would
    stay held for ever (C0009 at rtol 3e-2). The retry reaches the equilibrium the coarse flow reaches."""
    from catheter_sim_ros.quasi_static_steppers import RELAX_RETRY_RTOL, RELAX_RTOL

    reference = [st for st, _ in _fold_run(40)]
    sim = _fold_scene()
    begun = _failing_flows(monkeypatch, sim, lambda rtol: rtol > RELAX_RETRY_RTOL)
    states = []
    for _ in range(40):
        sim.command(insertion_rate=0.01)
        states.append(sim.step(0.01))
    assert begun[:2] == [RELAX_RTOL, RELAX_RETRY_RTOL], begun
    assert all(st.converged or st.relaxing for st in states), [st.message for st in states]   # nothing failed
    again = [k for k, st in enumerate(states) if "begun again" in st.message]
    assert len(again) == 1 and "injected failure" in states[again[0]].message
    # the relaxation ends where the unbroken run's does, then the catheter advances
    settled = next(st for st in states[again[0]:] if st.converged)
    same = next(st for st in reference if st.converged and st.inserted_length == settled.inserted_length)
    np.testing.assert_allclose(settled.positions, same.positions, atol=1e-6)
    assert states[-1].converged and states[-1].inserted_length > settled.inserted_length + 1e-3


def test_a_retried_relaxation_that_fails_again_is_reported_and_the_next_begins_coarse(monkeypatch):
    """Once only: where the retry fails too, the tick fails with the reason (the last equilibrium stands) and
    the next tick's relaxation is the coarse one again."""
    from catheter_sim_ros.quasi_static_steppers import RELAX_RETRY_RTOL, RELAX_RTOL

    sim = _fold_scene()
    begun = _failing_flows(monkeypatch, sim, lambda rtol: True)
    states = []
    for _ in range(15):
        sim.command(insertion_rate=0.01)
        states.append(sim.step(0.01))
    failed = [k for k, st in enumerate(states) if not st.converged and not st.relaxing]
    assert failed, [st.message for st in states]
    assert "relaxation failed: injected failure" in states[failed[0]].message
    assert begun[:3] == [RELAX_RTOL, RELAX_RETRY_RTOL, RELAX_RTOL], begun


def test_a_relaxation_is_deterministic():
    """verify re-simulates a log from its commands: the relaxation must take the same path every time."""
    first, second = _fold_run(30), _fold_run(30)
    for (a, _), (b, _) in zip(first, second):
        assert a.relaxing == b.relaxing
        np.testing.assert_array_equal(a.positions, b.positions)


def _push_run(max_force=None, ticks=300):
    data = copy.deepcopy(BASE)
    if max_force is not None:
        data["insertion"]["max_force"] = max_force
    sim = Simulation.from_dict(data)
    sim.command(insertion_rate=0.02)
    states = [sim.step(0.01) for _ in range(ticks)]
    return sim, states, [sim.push_force(st) for st in states]


def test_a_drive_with_max_force_slips_at_its_limit_and_withdraws_freely():
    """``insertion.max_force``: the curved tube's bend resists the advance with up to 2.1 mN (the position-driven
    device pushes through it); a drive limited to 1.5 mN stops where the push reaches it and stays there, within
    2 % of the limit, while the command goes on; withdrawal is at the commanded speed."""
    _, free, free_push = _push_run()
    assert max(free_push) > 2.0e-3 and free[-1].inserted_length > 0.06 and not any(s.drive_slipping for s in free)
    limit = 1.5e-3
    sim, states, push = _push_run(limit)
    assert all(st.converged for st in states)
    first = next(i for i, st in enumerate(states) if st.drive_slipping)
    # up to the first slip it is the free run, tick for tick
    assert [st.inserted_length for st in states[:first]] == [st.inserted_length for st in free[:first]]
    assert max(push) <= 1.02 * limit and abs(push[-1] - limit) <= 0.02 * limit
    assert all(st.drive_slipping for st in states[first + 5:])          # held at the limit ever after
    assert states[-1].inserted_length < free[first + 5].inserted_length
    assert abs(states[-1].inserted_length - states[first + 5].inserted_length) < 1e-4
    sim.command(insertion_rate=-0.02)
    back = sim.step(0.01)
    assert not back.drive_slipping and back.insertion_rate == pytest.approx(-0.02)


@pytest.mark.parametrize("value, word", [(-1.0, "must be in"), (0.0, "must be in"), ("hard", "must be a number")])
def test_max_force_is_checked(value, word):
    data = copy.deepcopy(BASE)
    data["insertion"]["max_force"] = value
    with pytest.raises(ValueError, match=f"insertion.max_force: {word}"):
        Simulation.from_dict(data)


def test_move_to_ends_where_the_drive_holds_at_its_limit():
    data = copy.deepcopy(BASE)
    data["insertion"]["max_force"] = 1.5e-3
    sim = Simulation.from_dict(data)
    st = sim.move_to(insertion=0.08, dt=0.01)
    assert st.drive_slipping and st.time < 5.0 and st.inserted_length < 0.045
    assert sim.push_force() == pytest.approx(1.5e-3, rel=0.02)


def test_a_tip_meeting_the_wall_head_on_within_a_tick_is_taken_back_to_the_drive_limit():
    """The 5 Fr preset's J tip meets the carotid's wall head-on past the fork at 48.5 mm: within one 0.1 mm
    advance the push jumps from nothing to 0.41 N, past the scene's 0.3 N drive; the tick is solved again short
    of it (``DRIVE_FORCE_TOLERANCE``), so no tick pushes harder than 2 % over the limit, and the drive holds."""
    from catheter_sim_ros.scene import find_scene
    data = scene_data("carotid")
    data["catheter"] = {"preset": "diagnostic_5fr", "tip": data["catheter"]["tip"]}
    sim = Simulation.from_dict(data, base_dir=find_scene("carotid").parent)
    limit = sim.scene.insertion.max_force
    assert limit == 0.3
    sim.command(insertion_rate=0.01)
    pushes, states = [], []
    for _ in range(480):
        states.append(sim.step(0.01))
        pushes.append(sim.push_force())
    assert all(st.converged for st in states)
    assert limit < max(pushes) <= 1.02 * limit
    assert states[-1].drive_slipping and 0.045 < states[-1].inserted_length < 0.05
