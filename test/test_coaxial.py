"""Coaxial instruments (catheter_sim_ros.coaxial): the bundle's rest curvature is the stiffness-weighted closed form
and recovers when the wire is pulled back, each instrument turns on its own, the Jacobian stays exact, the base
wrench splits into shares that sum to it, and bad commands are refused or clamped."""
import math

import numpy as np
import pytest

from catheter_sim_ros import Simulation
from catheter_sim_ros.coaxial import bundle_rod
from catheter_sim_ros.scene import scene_data

from test_jacobian import _fd_jacobian

E_CATHETER, E_WIRE = 3.0e8, 6.0e10            # Pa: polymer, nitinol
R_OUT, R_IN, R_WIRE = 5.0e-4, 3.0e-4, 2.0e-4
J_RADIUS, J_ANGLE = 0.01, 1.2                  # the catheter's J: 12 mm of arc at its tip


def _second_moment(r_out, r_in=0.0):
    return math.pi * (r_out ** 4 - r_in ** 4) / 4.0


def _scene(catheter_tip=None, wire_tip=None, wire_length=0.3, vessel=None, **insertion):
    catheter = {"name": "catheter", "initial_length": insertion.pop("catheter", 0.05),
                "sections": [{"length": 0.2, "outer_radius": R_OUT, "inner_radius": R_IN,
                              "youngs_modulus": E_CATHETER, "poissons_ratio": 0.4}]}
    wire = {"name": "wire", "initial_length": insertion.pop("wire", 0.0),
            "sections": [{"length": wire_length, "outer_radius": R_WIRE, "youngs_modulus": E_WIRE,
                          "poissons_ratio": 0.3}]}
    if catheter_tip:
        catheter["tip"] = catheter_tip
    if wire_tip:
        wire["tip"] = wire_tip
    return {"instruments": [catheter, wire], "vessel": vessel or {"type": "none"},
            "model": {"modes": 10, "max_segment_length": 1e-3},
            "insertion": {"min_length": 1e-3, "max_speed": 0.05, **insertion}}


def _turn(st, s0, s1):
    """The angle (rad) between the centreline tangents at arc lengths s0 and s1."""
    t = np.array([np.interp(s, st.arc_length, st.rotations[:, k, 0]) for s in (s0, s1) for k in range(3)])
    a, b = t[:3] / np.linalg.norm(t[:3]), t[3:] / np.linalg.norm(t[3:])
    return float(np.arccos(np.clip(a @ b, -1.0, 1.0)))


def test_a_stiff_wire_straightens_the_j_to_the_stiffness_weighted_curvature_and_pulled_back_restores_it():
    sim = Simulation.from_dict(_scene(catheter_tip={"shape": "j", "radius": J_RADIUS, "angle": J_ANGLE}))
    arc = J_RADIUS * J_ANGLE
    L = 0.05
    alone = sim.state
    assert alone.converged and _turn(alone, L - arc, L) == pytest.approx(J_ANGLE, rel=1e-3)
    # the wire advanced 10 mm past the catheter's tip: over the J the bundle's rest curvature is
    # EI_c kappa / (EI_c + EI_w), and with no load the equilibrium takes it
    st = sim.move_to(insertion=L + 0.01, instrument="wire")
    assert st.converged and st.instruments["wire"].inserted_length == pytest.approx(L + 0.01)
    EI_c, EI_w = E_CATHETER * _second_moment(R_OUT, R_IN), E_WIRE * _second_moment(R_WIRE)
    closed_form = EI_c / (EI_c + EI_w) * J_ANGLE
    assert EI_w > 2 * EI_c                                       # a real straightening, not a nudge
    assert _turn(st, L - arc, L) == pytest.approx(closed_form, rel=0.01)
    # beyond the catheter the wire continues straight, along the J's last tangent
    assert _turn(st, L, L + 0.01) < 1e-6
    # the wire pulled back behind the J: the catheter recovers its shape
    st = sim.move_to(insertion=L - arc - 0.005, instrument="wire")
    assert st.converged and _turn(st, L - arc, L) == pytest.approx(J_ANGLE, rel=1e-3)
    assert np.allclose(st.instruments["catheter"].tip_position, alone.instruments["catheter"].tip_position,
                       atol=1e-7)


def test_rotating_only_the_wire_turns_its_tip_and_not_the_catheter_and_vice_versa():
    # a straight catheter with a J wire 15 mm beyond it: the wire's J sits alone past the catheter's tip
    sim = Simulation.from_dict(_scene(wire_tip={"shape": "j", "radius": J_RADIUS, "angle": J_ANGLE}, wire=0.065))
    start = sim.state
    axis = sim.scene.insertion.direction
    catheter_tip, wire_tip = start.instruments["catheter"].tip_position, start.instruments["wire"].tip_position
    assert np.linalg.norm(np.cross(wire_tip - sim.scene.insertion.point, axis)) > 5e-3   # the J bends off axis
    st = sim.move_to(rotation=math.pi / 2, instrument="wire")
    assert st.converged and st.instruments["wire"].base_rotation == pytest.approx(math.pi / 2)
    assert st.instruments["catheter"].base_rotation == 0.0 and st.base_rotation == 0.0
    assert np.allclose(st.instruments["catheter"].tip_position, catheter_tip, atol=1e-9)

    def lateral(p):
        d = p - sim.scene.insertion.point
        return d - (d @ axis) * axis

    before, after = lateral(wire_tip), lateral(st.instruments["wire"].tip_position)
    assert np.linalg.norm(after) == pytest.approx(np.linalg.norm(before), rel=1e-6)
    turned = math.atan2(np.cross(before, after) @ axis, before @ after)
    assert turned == pytest.approx(math.pi / 2, abs=1e-6)
    # now the catheter alone: its hub turns, the wire's hub and tip stay (no friction between them)
    st = sim.move_to(rotation=1.0, instrument="catheter")
    assert st.converged and st.base_rotation == pytest.approx(1.0)
    assert st.instruments["wire"].base_rotation == pytest.approx(math.pi / 2)
    assert np.allclose(lateral(st.instruments["wire"].tip_position), after, atol=1e-8)


@pytest.mark.parametrize("wire_length, contacts", [(0.038, 1), (0.05, 5)])
def test_jacobian_of_an_overlapping_bundle_in_contact_matches_central_differences(wire_length, contacts):
    # a J-tipped microcatheter turned in the bend of the tube with a wire inside it: first up to its J (the
    # catheter is the reach), then 10 mm past its tip (the wire is the reach), with surface contact and friction
    data = scene_data("catheter_tube")
    data["instruments"] = [
        {"name": "catheter", "preset": "microcatheter_2_4fr", "length": 0.12, "initial_length": 0.015,
         "tip": {"shape": "j", "radius": 0.006, "angle": 0.6}},
        {"name": "wire", "preset": "guidewire_0014", "length": 0.2, "initial_length": 0.01,
         "initial_rotation": 0.7}]
    del data["catheter"]
    data["contact"].update(surface="catheter", friction=0.2)
    sim = Simulation.from_dict(data)
    if wire_length > 0.04:
        # the wire leads: it emerges in the straight lead-in, then the catheter follows over it into the bend (a
        # wire emerging from a catheter tip pressed on the wall is a fold: it relaxes through it over a few 10 ms
        # ticks, but not always in move_to's 50 ms steps)
        sim.move_to(insertion=wire_length, instrument="wire", max_time=10.0)
    st = sim.move_to(insertion=0.04, rotation=0.4, dt=0.01, max_time=10.0)
    st = sim.move_to(insertion=wire_length, instrument="wire", dt=0.01, max_time=10.0)
    assert st.converged and st.instruments["catheter"].inserted_length == pytest.approx(0.04)
    assert st.instruments["wire"].inserted_length == pytest.approx(wire_length)
    solver = sim.stepper.rod
    assert solver.rod.key == bundle_rod(sim.scene.instruments, [0.04, wire_length], [0.4, 0.7]).key
    L, g0 = st.inserted_length, sim.pose(st.base_rotation)
    anchors = sim.stepper._anchors_for(L)
    rng = np.random.default_rng(3)
    q = st.q * (1 + 0.01 * rng.normal(size=st.q.size))
    ev = solver.evaluate(q, L, g0, anchors)
    assert np.sum(ev.gap > 0) >= contacts, "configuration should be in contact"
    Jfd = _fd_jacobian(solver, q, L, g0, anchors)
    assert np.abs(ev.jacobian - Jfd).max() / np.abs(Jfd).max() <= 1e-6


def test_the_base_wrench_splits_into_shares_that_sum_to_it():
    # a curved catheter holding a straight wire and a tip load: the shares carry the load and the internal stress
    data = _scene(catheter_tip={"shape": "j", "radius": J_RADIUS, "angle": J_ANGLE}, wire=0.045)
    data["loads"] = {"tip_force": [0.0, 0.0, 0.02]}
    sim = Simulation.from_dict(data)
    st = sim.state
    assert st.converged
    shares = np.array([v.base_wrench for v in st.instruments.values()])
    assert np.allclose(shares.sum(axis=0), st.base_wrench, rtol=0, atol=1e-12 * np.abs(st.base_wrench).max())
    assert np.all(np.abs(shares).max(axis=1) > 1e-4 * np.abs(st.base_wrench).max())   # both carry some
    # a wire parked behind the insertion point carries nothing
    st = sim.move_to(insertion=-0.01, instrument="wire")
    assert np.array_equal(st.instruments["wire"].base_wrench, np.zeros(6))
    assert np.allclose(st.instruments["catheter"].base_wrench, st.base_wrench)


def test_one_catheter_code_is_unchanged_and_names_are_checked():
    sim = Simulation.from_dict(_scene())
    assert sim.instrument_names == ("catheter", "wire")
    with pytest.raises(ValueError, match=r"command.instrument: unknown instrument 'guide' \(instruments: "
                                         r"catheter, wire\)"):
        sim.command(insertion_rate=0.01, instrument="guide")
    with pytest.raises(ValueError, match="command.insertion_rate: must be a finite number"):
        sim.command(insertion_rate=float("nan"), instrument="wire")
    # without a name the outermost moves, as in a one-catheter scene
    sim.command(insertion_rate=0.01)
    st = sim.step(0.1)
    assert st.inserted_length == pytest.approx(0.051) and st.instruments["wire"].inserted_length == 0.0
    one = Simulation.from_yaml("catheter_tube")
    assert one.instrument_names == () and one.state.instruments == {}
    with pytest.raises(ValueError, match="this scene has one catheter"):
        one.command(insertion_rate=0.01, instrument="wire")


def test_coaxial_constraints_clamp_and_report():
    sim = Simulation.from_dict(_scene(wire=0.02))
    # pulled back: the wire's tip stops at the catheter's hub (0.05 - 0.2 m), reported
    st = sim.move_to(insertion=-0.5, instrument="wire", dt=0.5)
    assert st.converged and st.instruments["wire"].inserted_length == pytest.approx(0.05 - 0.2)
    assert "hub of catheter" in st.instruments["wire"].clamped
    # pushed: its hub stops at the catheter's hub (the wire is 0.3 m: 0.1 m past the catheter's tip at most)
    st = sim.move_to(insertion=0.25, instrument="wire", dt=0.5)
    assert st.instruments["wire"].inserted_length == pytest.approx(0.05 + 0.1)
    assert "hub against the hub of catheter" in st.instruments["wire"].clamped
    # the catheter pulled back drags the wire whose hub is against its own
    sim.command(insertion_rate=-0.05)
    st = sim.step(0.1)
    assert st.inserted_length == pytest.approx(0.045)
    assert st.instruments["wire"].inserted_length == pytest.approx(0.145)
    assert st.instruments["wire"].clamped == "carried back by catheter, hub against its hub"


@pytest.mark.parametrize("change, message", [
    (lambda d: d["instruments"][1]["sections"][0].update(outer_radius=3.5e-4),
     r"instruments\[1\]: must fit inside catheter"),
    (lambda d: d["instruments"][1]["sections"][0].update(length=0.15), r"instruments\[1\].length: must exceed"),
    (lambda d: d["instruments"][1].update(name="catheter"), r"instruments\[1\].name: must be unique"),
    (lambda d: d["instruments"][1].update(initial_length=0.2), r"instruments\[1\].initial_length: must be in"),
    (lambda d: d["instruments"][1].update(colour="red"), r"instruments\[1\]"),
    (lambda d: d.update(catheter={"preset": "thesis_catheter"}), "either catheter .* or instruments"),
    (lambda d: d.update(solver={"name": "bdf"}), "coaxial instruments run on the newton solver only"),
    (lambda d: d.update(instruments=[]), "instruments: must be a non-empty list"),
])
def test_bad_instrument_lists_are_refused_with_the_key(change, message):
    data = _scene()
    change(data)
    with pytest.raises(ValueError, match=message):
        Simulation.from_dict(data)


def test_a_bundle_with_the_wire_parked_is_the_catheter_alone_up_to_its_tip():
    # the wire behind the insertion point: on the inserted part (its tip included, where nothing continues) the
    # bundle has the catheter's own stiffness, rest strain, contact radius and density, and its unknowns are the
    # catheter's (the same compliance weights)
    data = _scene(catheter_tip={"shape": "j", "radius": J_RADIUS, "angle": J_ANGLE}, wire=-0.05)
    sim = Simulation.from_dict(data)
    bundle, catheter = sim.stepper.rod.rod, sim.scene.instruments[0].rod
    X = bundle.length - 0.05 + np.linspace(0.0, 0.05, 26)          # the inserted part, tip last
    Xc = X - bundle.length + catheter.length
    for prop in ("hookean", "reference_strain", "contact_radius_at", "linear_density"):
        assert np.array_equal(getattr(bundle, prop)(X), getattr(catheter, prop)(Xc)), prop
    assert np.array_equal(bundle.reference_hookean(), catheter.reference_hookean())


def test_a_session_commands_each_instrument_and_its_watchdog_stops_them_all():
    from catheter_sim_ros.session import CommandError, Limits, Session
    session = Session(Simulation.from_dict(_scene()), rate=100.0, limits=Limits(0.02, math.pi, cmd_timeout=0.1))
    session.rate_command(0.01, 0.0, instrument="wire")
    session.rate_command(0.01, 0.0)                              # the outermost
    for _ in range(5):
        st = session.step()
    assert st.instruments["wire"].inserted_length == pytest.approx(0.0005)
    assert st.instruments["catheter"].inserted_length == pytest.approx(0.0505)
    for _ in range(10):                                         # silent for longer than cmd_timeout: both stop
        st = session.step()
    stopped = {n: v.inserted_length for n, v in st.instruments.items()}
    assert stopped["wire"] == pytest.approx(0.001) and stopped["catheter"] == pytest.approx(0.051)
    st = session.step()
    assert {n: v.inserted_length for n, v in st.instruments.items()} == stopped
    # a position target for one joint of the wire keeps its other joint and the catheter where they are
    session.position_command(rotation=0.5, instrument="wire")
    for _ in range(30):
        st = session.step()
    assert st.instruments["wire"].base_rotation == pytest.approx(0.5)
    assert st.instruments["wire"].inserted_length == pytest.approx(0.001) and st.base_rotation == 0.0
    with pytest.raises(CommandError, match="unknown instrument 'guide'"):
        session.rate_command(0.01, 0.0, instrument="guide")
    with pytest.raises(CommandError, match="unknown instrument 'guide'"):
        session.position_command(insertion=0.01, instrument="guide")


def test_in_the_arch_the_wire_leads_the_catheter_into_a_branch_it_does_not_enter_alone():
    from catheter_sim_ros.vessel_graph import VesselGraph

    sim = Simulation.from_yaml("aortic_arch_wire_catheter")
    graph = VesselGraph(sim.scene.centerlines)

    def branch(st, instrument):
        return graph.branch_at(st.instruments[instrument].tip_position)

    # the straight catheter alone slides along the roof of the arch past the LSA ostium, into the LCCA
    st = sim.move_to(insertion=0.15, dt=0.02)
    assert st.converged and st.inserted_length == pytest.approx(0.15)
    assert branch(st, "catheter") == "left_common_carotid"
    # the wire first, its angled tip turned to the LSA ostium, then the catheter over it
    sim.reset()
    st = sim.move_to(rotation=-0.8, instrument="guidewire", dt=0.02)
    st = sim.move_to(insertion=0.15, instrument="guidewire", dt=0.02)
    assert st.converged and branch(st, "guidewire") == "left_subclavian"
    st = sim.move_to(insertion=0.145, dt=0.02)
    assert st.converged and st.inserted_length == pytest.approx(0.145)
    assert branch(st, "catheter") == "left_subclavian" and branch(st, "guidewire") == "left_subclavian"


def test_the_catheter_tip_stays_a_contact_node_with_its_radius_as_the_wire_emerges():
    sim = Simulation.from_yaml("carotid_wire_catheter")               # fixed 2 mm grid, catheter at 15 mm
    catheter = sim.scene.instruments[0].rod
    r_catheter = float(catheter.contact_radius_at(np.array([catheter.length]))[0])
    weights = {}
    for wire in (0.015, 0.015 + 1e-6, 0.0155, 0.02):
        st = sim.move_to(insertion=wire, instrument="guidewire")
        assert st.converged and st.inserted_length == pytest.approx(0.015)
        grid = sim.stepper.rod.prepare(wire)[0]
        s = grid.X[grid.contact] - grid.s                           # contact nodes from the insertion point (m)
        radii = sim.stepper.rod.rod.contact_radius_at(grid.X[grid.contact])
        weights[wire] = grid.contact_weight
        if wire > 0.015:
            at = int(np.argmin(np.abs(s - 0.015)))
            assert s[at] == pytest.approx(0.015, abs=1e-12) and radii[at] == r_catheter
            assert grid.contact_weight[at] == pytest.approx(0.5)
            assert grid.contact_weight[-1] == pytest.approx(0.5 * min((wire - 0.015) / 2e-3, 1.0))
            assert radii[-1] < 0.6 * r_catheter                      # the wire's own
    # no jump in the contact weights as the wire leaves the catheter: the catheter's tip node keeps its weight
    before, after = weights[0.015], weights[0.015 + 1e-6]
    assert after.size == before.size + 1
    assert np.allclose(after[:-1], before, atol=1e-3) and after[-1] < 1e-3


def test_torsion_is_carried_by_the_outermost_instrument_present():
    # the wire 10 mm past the catheter: inside the catheter bending adds and torsion is the catheter's alone (the
    # wire turns freely inside it); beyond it the wire's own; a twist load on the tip is all the catheter's at the
    # base, the bending load shared
    data = _scene(wire=0.06)
    data["loads"] = {"tip_moment": [0.0, 0.0, 0.0]}
    sim = Simulation.from_dict(data)
    bundle = sim.stepper.rod.rod
    catheter, wire = (ins.rod for ins in sim.scene.instruments)
    inside, beyond = bundle.length - 0.06 + 0.02, bundle.length - 0.005
    H_in, H_out = bundle.hookean(np.array([inside, beyond]))
    Hc, Hw = catheter.hookean(np.array([catheter.length - 0.03]))[0], wire.hookean(np.array([wire.length]))[0]
    assert H_in[0] == Hc[0] and np.allclose(H_in[1:], Hc[1:] + Hw[1:], rtol=1e-14)
    assert np.allclose(H_out, Hw, rtol=1e-14)
    data["loads"] = {"tip_moment": [1e-4, 0.0, 0.0], "tip_force": [0.0, 0.0, 0.01]}
    st = Simulation.from_dict(data).state
    axis = np.array([1.0, 0.0, 0.0])
    wire_share, catheter_share = st.instruments["wire"].base_wrench, st.instruments["catheter"].base_wrench
    assert abs(wire_share[3:] @ axis) <= 1e-12 * abs(st.base_wrench[3:] @ axis)
    assert catheter_share[3:] @ axis == pytest.approx(st.base_wrench[3:] @ axis, rel=1e-12)
    assert abs(wire_share[4:]).max() > 0.1 * abs(st.base_wrench[4:]).max()       # bending is shared
