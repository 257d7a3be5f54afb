"""The validation cases of thesis §4.7 for the free-free rod (:mod:`catheter_sim_ros.free_free`), shared by the
tests and the ``ch4_*`` benchmarks.

Elastic longitudinal impact (§4.7.1, after [71], [109]): a rod of length l moving along its axis at V_0 hits a
rigid plane with its tip. A compression wave runs to the far end and back at ``c = sqrt(E / rho)``: the contact
lasts ``2 l / c``, the tip force is ``E A V_0 / c`` throughout, the rod is compressed by ``V_0 / c`` of its length
when the wave reaches the far end (l/4 for the thesis' rod) and leaves at -V_0.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .free_free import SHEATH_CLEARANCE, FreeFreeCollocation, PenaltyContact, PlaneWall
from .rod import RodModel

__all__ = ["ImpactSolution", "ImpactRun", "impact_solution", "impact_rod", "run_impact", "impact_stiffness",
           "HelixRun", "helix_wall", "run_helix", "PushRun", "run_carotid_push", "InsertionComparison",
           "compare_slow_insertion", "centreline_at"]

#: The thesis' impact (§4.7.1): l = 1 m, E = 4e5 Pa, A = 0.1 m^2, rho = 1000 kg/m^3, V_0 = 5 m/s, the plane 1 m
#: ahead of the tip.
IMPACT = {"length": 1.0, "youngs_modulus": 4e5, "area": 0.1, "density": 1000.0, "speed": 5.0, "gap": 1.0}


@dataclass(frozen=True)
class ImpactSolution:
    """The analytic impact: ``first_contact_s``, ``duration_s``, ``rebound_velocity_mps`` (along the approach),
    ``max_compression_m`` and ``tip_force_N`` (its magnitude while in contact, (4.46))."""

    first_contact_s: float
    duration_s: float
    rebound_velocity_mps: float
    max_compression_m: float
    tip_force_N: float


def impact_solution(length: float, youngs_modulus: float, area: float, density: float, speed: float,
                    gap: float) -> ImpactSolution:
    """The rigid-wall solution for a uniform rod (SI units; ``gap``: tip to plane at t = 0, m)."""
    c = math.sqrt(youngs_modulus / density)
    return ImpactSolution(gap / speed, 2.0 * length / c, -speed, length * speed / c,
                          youngs_modulus * area * speed / c)


def impact_rod(length: float, youngs_modulus: float, area: float, density: float) -> RodModel:
    """A square rod of cross-section ``area`` (the axial wave sees only E, A and rho)."""
    return RodModel.uniform(length, shape="square", side=math.sqrt(area), youngs_modulus=youngs_modulus,
                            poissons_ratio=0.5, density=density)


def impact_stiffness(area: float, youngs_modulus: float, density: float, dt: float) -> float:
    """The penalty of the thesis' two-stage contact for a time step dt: the rod's wave impedance over the step,
    ``rho A c / dt`` (N/m). With the force taken from the unconstrained step, a stiffer penalty overshoots
    (it is unstable beyond twice this) and a softer one lets the tip sink in by ``E A V_0 / c / lambda``."""
    return density * area * math.sqrt(youngs_modulus / density) / dt


@dataclass
class ImpactRun:
    """A simulated impact: samples per step (``t``, ``tip_x``, ``base_x``, ``tip_force`` along the approach,
    ``velocity`` of the centre of mass) and the metrics of :class:`ImpactSolution` measured on them, plus
    ``per_step_s`` (median wall time of a step), ``iterations`` (mean Newton iterations per step) and
    ``failed`` (the step that did not converge, or None)."""

    t: np.ndarray
    tip_x: np.ndarray
    base_x: np.ndarray
    tip_force: np.ndarray
    velocity: np.ndarray
    measured: ImpactSolution | None
    per_step_s: float
    iterations: float
    failed: int | None = None
    message: str = ""


@dataclass
class _Steps:
    """What :func:`_time_steps` measured: a record per converged step, wall times (s), iterations, the failure."""

    records: list
    walls: list
    iterations: list
    failed: int | None
    message: str

    @property
    def per_step_s(self) -> float:
        return float(np.median(self.walls)) if self.walls else 0.0

    @property
    def mean_iterations(self) -> float:
        return float(np.mean(self.iterations)) if self.iterations else 0.0


def _time_steps(solver, state, steps: int, record, reuse: bool = True, split: int = 0) -> _Steps:
    """Advance ``solver`` from ``state`` for ``steps`` steps with the warm starts of Algorithm 2 (and the kept
    Jacobians with ``reuse``), ``record(step)`` of each converged one; stops at the first that fails."""
    guesses: dict = {}
    out = _Steps([], [], [], None, "")
    for k in range(steps):
        t0 = time.perf_counter()
        step = solver.advance(state, guesses=guesses, reuse=reuse, split=split)
        out.walls.append(time.perf_counter() - t0)
        if not step.converged:
            out.failed, out.message = k, step.result.message
            break
        state = step.state
        out.iterations.append(step.iterations)
        out.records.append(record(step))
    return out


def _crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where y goes from <= 0 to > 0 or back, by linear interpolation (a sample exactly at 0 is the
    crossing)."""
    inside = y > 0
    k = np.nonzero(inside[:-1] != inside[1:])[0]
    return t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])


def run_impact(points: int, dt: float, duration: float = 0.45, mode: str = "thesis", stiffness: float | None = None,
               reuse: bool = True, case: dict | None = None) -> ImpactRun:
    """Simulate the impact with ``points`` Chebyshev nodes and time step ``dt`` (s) for ``duration`` (s).

    The kinematic grid keeps the thesis' largest arc-length step l / (2 m). ``stiffness`` defaults to
    :func:`impact_stiffness` in the thesis mode and to 100 times it in the implicit one. Contact times are where
    the tip crosses the plane (interpolated between steps); the rebound velocity is the linear momentum over the
    mass at the end."""
    case = dict(IMPACT, **(case or {}))
    l, E, A, rho, V0, gap = (case[k] for k in ("length", "youngs_modulus", "area", "density", "speed", "gap"))
    lam = stiffness or impact_stiffness(A, E, rho, dt) * (100.0 if mode == "implicit" else 1.0)
    wall = PlaneWall(point=(l + gap, 0.0, 0.0), normal=(1.0, 0.0, 0.0))
    solver = FreeFreeCollocation(impact_rod(l, E, A, rho), points=points, time_step=dt,
                                 contact=PenaltyContact(wall, lam, 0.0, nodes=2, mode=mode),
                                 max_segment_length=l / (2 * points))
    state = solver.rest_state(velocity=(V0, 0.0, 0.0))
    mass = rho * A * l

    def record(step):
        poses = step.result.evaluation.poses
        return (step.state.time, poses[-1, 0, 3], poses[0, 0, 3], -step.tip_force[0],
                solver.momentum(step.state)[3] / mass)
    run = _time_steps(solver, state, int(round(duration / dt)), record, reuse)
    failed, message, rows = run.failed, run.message, run.records
    r = np.array(rows).reshape(-1, 5)
    measured = None
    if failed is None and r.shape[0] > 2:
        t = np.concatenate(([0.0], r[:, 0]))
        gap_now = np.concatenate(([-gap], r[:, 1] - (l + gap)))
        cross = _crossings(t, gap_now)
        if cross.size >= 2:
            measured = ImpactSolution(float(cross[0]), float(cross[-1] - cross[0]), float(r[-1, 4]),
                                      float(np.max(l - (r[:, 1] - r[:, 2]))), float(np.max(r[:, 3])))
    return ImpactRun(r[:, 0], r[:, 1], r[:, 2], r[:, 3], r[:, 4], measured, run.per_step_s, run.mean_iterations,
                     failed, message)


# -- frictional insertion into a helical tube (§4.7.2) ------------------------------------------------------------

#: The thesis' rubber rod and tube (§4.7.2): l = 0.35 m, radius 5 mm, E = 5e6 Pa, nu = 0.5, rho = 1100 kg/m^3,
#: pushed by a follower force of 1 N at its base; penalty 6000 N/m on 100 contact nodes; Delta t = 0.5 ms for
#: 0.2125 s. The thesis does not give where the rod starts: here straight in the lead-in, its tip where the helix
#: begins to rise (x = 0.25 m), the tube extended behind the base so that the whole rod starts inside.
HELIX = {"length": 0.35, "radius": 5e-3, "youngs_modulus": 5e6, "poissons_ratio": 0.5, "density": 1100.0,
         "push": 1.0, "stiffness": 6000.0, "contact_nodes": 100, "time_step": 5e-4, "duration": 0.2125,
         "lead_in": 0.25}


@dataclass
class HelixRun:
    """A simulated insertion: per step ``t``, the tip position ``tip`` (k, 3), the deepest centreline penetration
    ``penetration`` (m, positive in the wall) and ``per_step_s`` (median wall time), ``iterations`` (mean per step),
    ``failed`` and ``message``; ``tube_end_x`` is where the tube's centreline ends."""

    t: np.ndarray
    tip: np.ndarray
    penetration: np.ndarray
    per_step_s: float
    iterations: float
    tube_end_x: float
    failed: int | None = None
    message: str = ""
    #: wall time (s) of every step, converged or not
    step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


def helix_wall():
    """The helical tube of :func:`catheter_sim_ros.surfaces.helix_tube`, extended 0.15 m behind the origin."""
    from .surfaces import helix_tube
    return helix_tube(back=0.15)


def run_helix(points: int, friction: float, time_step: float | None = None, duration: float | None = None,
              mode: str = "thesis", wall=None, gamma: float = 0.5, reuse: bool = True,
              friction_law: str = "sliding") -> HelixRun:
    """Push the rubber rod into the helical tube with friction ``friction`` (see :data:`HELIX`); ``gamma`` > 1/2
    damps the Newmark scheme (beta = (gamma + 1/2)^2 / 4); ``friction_law`` as :class:`PenaltyContact`'s."""
    from .free_free import BlobWall, ProximalWrench
    from .surfaces import helix_centerline

    h = HELIX
    dt = time_step or h["time_step"]
    T = duration or h["duration"]
    rod = RodModel.uniform(h["length"], outer_radius=h["radius"], youngs_modulus=h["youngs_modulus"],
                           poissons_ratio=h["poissons_ratio"], density=h["density"])
    wall = wall or helix_wall()
    base = np.eye(4)
    base[0, 3] = h["lead_in"] - h["length"]
    # the implicit contact needs the derivatives of the distance, which only the Taubin estimate has
    estimate = "taubin" if mode == "implicit" else "iterative"
    contact = PenaltyContact(BlobWall(wall, estimate), h["stiffness"], friction, nodes=h["contact_nodes"], mode=mode,
                             friction_law=friction_law)
    solver = FreeFreeCollocation(rod, points=points, time_step=dt, base=base, contact=contact,
                                 proximal=ProximalWrench(follower=(0.0, 0.0, 0.0, h["push"], 0.0, 0.0)),
                                 gamma=gamma, beta=(gamma + 0.5) ** 2 / 4)
    state = solver.rest_state()

    def record(step):
        return (step.state.time, step.result.evaluation.poses[-1, :3, 3].copy(),
                float(np.max(contact.wall.distance(step.contact_points)[0])))
    run = _time_steps(solver, state, int(round(T / dt)), record, reuse)
    t, tips, depth = (list(col) for col in zip(*run.records)) if run.records else ([], [], [])
    end_x = float(helix_centerline()[-1, 0])
    return HelixRun(np.array(t), np.array(tips).reshape(-1, 3), np.array(depth), run.per_step_s,
                    run.mean_iterations, end_x, run.failed, run.message, np.array(run.walls))


# -- catheter insertion into a carotid artery (§4.7.3) ------------------------------------------------------------

#: The thesis' catheter, contact and numerical settings (§4.7.3): l = 0.065 m, radius 0.28 mm, E = 300 MPa,
#: nu = 0.49, rho = 1998 kg/m^3, a follower push of 0.01 N at the base for 0.025 s, penalty 300 N/m on 100 nodes,
#: mu = 0.05, Delta t = 5e-5 s. Ours runs in the carotid scene's vessel (the thesis' patient model is not
#: public), the catheter's tip 5 mm past the insertion point at the start and the rest of it in an introducer
#: sheath behind it (the centreline's play there a tenth of the catheter's radius, as in the node).
CAROTID = {"length": 0.065, "radius": 2.8e-4, "youngs_modulus": 300e6, "poissons_ratio": 0.49, "density": 1998.0,
           "push": 0.01, "stiffness": 300.0, "friction": 0.05, "contact_nodes": 100, "time_step": 5e-5,
           "duration": 0.025, "initial_length": 0.005}


#: Halvings of a failed step in the pushed-catheter case: the tip meets the vessel wall at several m/s.
SPLIT = 3


@dataclass
class PushRun:
    """A catheter pushed by a constant follower force: per step ``t``, ``tip`` (k, 3), the deepest centreline
    penetration of the vessel part (m; the sheath's excluded) and the timing; ``failed``, ``message``.

    ``penetration`` is by the thesis' signed distance (4.32)-(4.34); ``penetration_taubin`` by its first-order
    estimate zeta / |grad zeta| (5.14), which the implicit contact uses for its derivatives and which reads more
    than the depth away from the wall (13 % more at 0.25 mm outside the carotid scene's common carotid); and
    ``penetration_tube`` against the tubes of the scene's centrelines (:meth:`VesselGraph.wall_depth`: the designed
    geometry, independent of the blob fit; NaN for a scene without centrelines)."""

    t: np.ndarray
    tip: np.ndarray
    penetration: np.ndarray
    per_step_s: float
    iterations: float
    failed: int | None = None
    message: str = ""
    #: wall time (s) of every step, converged or not
    step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    penetration_taubin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    penetration_tube: np.ndarray = field(default_factory=lambda: np.zeros(0))


def run_carotid_push(points: int, scene: str = "carotid", time_step: float | None = None,
                     duration: float | None = None, gamma: float = 0.6, mode: str = "implicit",
                     surface: bool = False, contact_damping: float = 0.0, fluid_viscosity: float = 0.0) -> PushRun:
    """Push the thesis' catheter into a scene's vessel (see :data:`CAROTID`) with the free-free rod; with
    ``surface`` the contact is at the catheter's surface (the quasi-static solver's lumen gap), else at its
    centreline as in the thesis. ``penetration`` is the centreline's in either case. ``contact_damping`` (s/m) and
    ``fluid_viscosity`` (Pa s): the node's Hunt-Crossley damping and blood's drag; 0 (the thesis): neither."""
    from .free_free import BlobWall, ProximalWrench, SheathedWall
    from .kinematics import base_pose
    from .scene import load_scene
    from .vessel_graph import VesselGraph

    c = CAROTID
    dt = time_step or c["time_step"]
    T = duration or c["duration"]
    sc = load_scene(scene)
    ins = sc.insertion
    rod = RodModel.uniform(c["length"], outer_radius=c["radius"], youngs_modulus=c["youngs_modulus"],
                           poissons_ratio=c["poissons_ratio"], density=c["density"])
    vessel = BlobWall(sc.wall, "taubin" if mode == "implicit" else "iterative")
    wall = SheathedWall(vessel, ins.point, ins.direction, SHEATH_CLEARANCE * c["radius"],
                        c["radius"] if surface else 0.0)
    contact = PenaltyContact(wall, c["stiffness"], c["friction"], nodes=c["contact_nodes"], mode=mode,
                             damping=contact_damping)
    base = base_pose(np.asarray(ins.point) + (c["initial_length"] - c["length"]) * ins.direction, ins.frame, 0.0)
    solver = FreeFreeCollocation(rod, points=points, time_step=dt, base=base, contact=contact,
                                 proximal=ProximalWrench(follower=(0.0, 0.0, 0.0, c["push"], 0.0, 0.0)),
                                 gamma=gamma, beta=(gamma + 0.5) ** 2 / 4, fluid_viscosity=fluid_viscosity)
    state = solver.rest_state()

    # the depth by the thesis' distance whichever estimate the contact uses, by Taubin's, and by the design's tubes
    graph = VesselGraph(sc.centerlines) if sc.centerlines else None
    thesis_wall, taubin_wall = BlobWall(sc.wall, "iterative"), BlobWall(sc.wall, "taubin")
    measures = (lambda p: thesis_wall.distance(p)[0], lambda p: taubin_wall.distance(p)[0],
                lambda p: graph.wall_depth(p) if graph is not None else np.full(len(p), np.nan))

    def record(step):
        pts = step.contact_points
        pts = pts[(pts - np.asarray(ins.point)) @ ins.direction >= 0]
        deepest = [float(np.max(m(pts))) if len(pts) else -np.inf for m in measures]
        return (step.state.time, step.result.evaluation.poses[-1, :3, 3].copy(), *deepest)
    run = _time_steps(solver, state, int(round(T / dt)), record, split=SPLIT)
    t, tips, depth, taubin, tube = (list(col) for col in zip(*run.records)) if run.records else ([],) * 5
    return PushRun(np.array(t), np.array(tips).reshape(-1, 3), np.array(depth), run.per_step_s,
                   run.mean_iterations, run.failed, run.message, np.array(run.walls), np.array(taubin),
                   np.array(tube))


@dataclass
class InsertionComparison:
    """A slow insertion by both solvers of a scene, then held: the largest distance between the two centrelines
    over the inserted part (m, at equal arc length from the insertion point), the same relative to the inserted
    length, the tip distance (m), ticks that failed per solver and the median wall time per tick (s)."""

    max_difference_m: float
    max_difference_relative: float
    tip_distance_m: float
    inserted_length_m: float
    failed_ticks: dict
    tick_s: dict


def compare_slow_insertion(scene: str, target: float, speed: float, hold: float = 1.0,
                           tick: float = 0.01) -> InsertionComparison:
    """Insert the scene's catheter at ``speed`` (m/s) to ``target`` inserted length (m) with its own solver and with
    ``dynamic``, hold it for ``hold`` seconds, and compare the two final shapes."""
    from .session import build_simulation

    shapes, failed, ticks = {}, {}, {}
    for solver in ("", "dynamic"):
        sim = build_simulation(scene, solver)
        st = sim.state
        sim.command(insertion_rate=speed)
        walls, bad = [], 0
        while st.inserted_length < target - 1e-9 and len(walls) < 100000:
            t0 = time.perf_counter()
            st = sim.step(tick)
            walls.append(time.perf_counter() - t0)
            bad += not st.converged and not st.relaxing
        sim.command(insertion_rate=0.0)
        for _ in range(int(round(hold / tick))):
            t0 = time.perf_counter()
            st = sim.step(tick)
            walls.append(time.perf_counter() - t0)
            bad += not st.converged and not st.relaxing
        key = solver or "scene"
        shapes[key] = (np.asarray(st.arc_length), st.positions, st.rotations, float(st.inserted_length))
        failed[key], ticks[key] = bad, float(np.median(walls))
    (sa, pa, ra, L), (sb, pb, rb, _) = shapes["scene"], shapes["dynamic"]
    grid = np.linspace(0.0, min(sa[-1], sb[-1]), 400)
    A, B = centreline_at(sa, pa, ra, grid), centreline_at(sb, pb, rb, grid)
    d = float(np.linalg.norm(A - B, axis=1).max())
    return InsertionComparison(d, d / L, float(np.linalg.norm(pa[-1] - pb[-1])), L, failed, ticks)


def centreline_at(arc: np.ndarray, points: np.ndarray, rotations: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (k, 3) at arc lengths ``s`` (k,) m of a rod given at its nodes (arc (n,) m, points (n, 3) m, section
    rotations (n, 3, 3), the first axis the centreline's tangent): the cubic Hermite curve through the nodes with
    their tangents, clamped to the ends. Its error is O(h^4 kappa^3) on segments of length h where a polyline's is
    h^2 kappa / 8: 0.1 mm on the 2 mm segments of a quasi-static J tip, which a comparison would count as a
    difference in shape."""
    from .contact import hermite_basis

    s = np.clip(np.asarray(s, dtype=float), arc[0], arc[-1])
    i = np.clip(np.searchsorted(arc, s, side="right") - 1, 0, arc.size - 2)
    length = arc[i + 1] - arc[i]
    sigma = np.divide(s - arc[i], length, out=np.zeros_like(s), where=length > 0)
    tangent = rotations[:, :, 0] / np.linalg.norm(rotations[:, :, 0], axis=1)[:, None]
    b = hermite_basis(sigma, length)[:, 0, :]
    return (b[:, 0, None] * points[i] + b[:, 1, None] * tangent[i] + b[:, 2, None] * points[i + 1]
            + b[:, 3, None] * tangent[i + 1])
