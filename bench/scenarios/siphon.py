"""Tortuous anatomy: J-tip devices advanced through the procedural carotid siphon, straight and steered."""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from catheter_sim_ros import Simulation
from catheter_sim_ros.real_anatomy import TICK_WORK
from catheter_sim_ros.vessel_graph import CentrelinePath, VesselGraph
from catheter_sim_ros.vessels import Branch, carotid_siphon

from .common import DEPTH_MEASURES, surface_depths

SPEED = 0.01           # m/s
DT = 0.01              # s, one 100 Hz tick
TARGET = 0.08          # m inserted, or the end of the vessel
#: Contact as in the anatomy scenes: the gap at the catheter's surface, nodes every 2 mm from the insertion point,
#: the softplus activation (no attraction well).
SURFACE, GRID, SPACING, LAW = "catheter", "fixed", 2e-3, "softplus"
#: J tip of the default scene (carotid.yaml), on both devices.
J_TIP = {"shape": "j", "radius": 0.008, "angle": 0.8, "plane_angle": float(np.pi)}
DEVICES = {"thesis_catheter_j": "thesis_catheter", "diagnostic_5fr_j": "diagnostic_5fr"}
#: Steering: base rotation rate (rad/s) per rad of angle between the J's bend and the route ahead, capped.
STEER_GAIN, STEER_MAX = 4.0, 2.0
#: Route look-ahead (m) from the centreline point nearest the tip.
LOOK_AHEAD = 0.006
#: The catheter surface's penetration of the wall is measured every this many ticks (it costs a wall query).
PENETRATION_EVERY = 10
#: A run stops after this many consecutive failed ticks (the catheter is jammed) or this much wall time (s).
JAM_TICKS, RUN_WALL_LIMIT = 100, 240.0
#: ... or once the catheter has gained less than this insertion (m) over this many ticks: relaxing ticks hold
#: the device where the catheter is, so a catheter that finds no equilibrium further in stays put (stalled).
STALL_ADVANCE, STALL_TICKS = 1e-3, 500


def _scene(preset: str, tortuosity: float) -> dict:
    return {"catheter": {"preset": preset, "length": 0.12, "tip": J_TIP},
            "model": {"strains": "kirchhoff", "modes": 8},
            "vessel": {"type": "carotid_siphon", "tortuosity": tortuosity},
            "insertion": {"point": [0, 0, 0], "direction": [1, 0, 0], "up": [0, 0, 1], "initial_length": 0.005,
                          "max_speed": 0.05},
            "contact": {"nodes": 50, "stiffness": 1000.0, "activation": 0.65e7, "surface": SURFACE, "grid": GRID,
                        "spacing": SPACING, "law": LAW},
            # the real-anatomy scenes' budget: every tick near 20 ms, folds spread over more ticks
            "solver": {"name": "newton", "max_iterations": 12, "tolerance": 1e-8, "tick_work": TICK_WORK}}


def _steer(st, route, tree, s_route) -> float:
    """Rotation rate turning the J's bend towards the route ahead of the tip (signed angle about the shaft)."""
    pts = st.positions
    tip = pts[-1]
    shaft = pts[-1] - pts[max(len(pts) - 8, 0)]
    shaft /= max(np.linalg.norm(shaft), 1e-12)
    i = tree.query(tip)[1]
    ahead = route[min(np.searchsorted(s_route, s_route[i] + LOOK_AHEAD), len(route) - 1)] - tip
    bend = st.rotations[-1][:, 0]                      # the tip's tangent
    a = ahead - (ahead @ shaft) * shaft
    b = bend - (bend @ shaft) * shaft
    if np.linalg.norm(a) < 1e-9 or np.linalg.norm(b) < 1e-9:
        return 0.0
    angle = np.arctan2(np.cross(b, a) @ shaft, a @ b)
    return float(np.clip(STEER_GAIN * angle, -STEER_MAX, STEER_MAX))


def advance(sim, route, s_route, end: float, steered: bool, route_radii=None) -> dict:
    """Advance ``sim`` (already reset) at ``SPEED`` until ``end`` (m) inserted, jammed, or out of wall time;
    steered: the base turns the J towards ``route`` ahead (a centreline (n, 3) with its arc length ``s_route``).
    Returns the run's figures (inserted length, converged and relaxing ticks, tick times, how it ended, and with
    ``route_radii`` (n,) the deepest penetration of the catheter's surface into the wall relative to the
    vessel's radius at the nearest centreline point, every ``PENETRATION_EVERY`` ticks: by the contact's own
    gap (Taubin's estimate, 5.14), by the thesis' distance (4.32)-(4.34), and against the route's tube (the
    centreline with its radii: :meth:`VesselGraph.wall_depth`)), and how far the tip's
    projection on the route lies ahead of the insertion point's by more than the inserted length: a catheter that
    follows the lumen's centreline leads by nothing, one that takes the inside of the bends by a few mm, one
    that has cut through a septum into a later limb of the route by the limbs' arc-length gap; and how far it
    lies behind (the tip's lag: a shaft that prolapses into a wide segment while the tip is held lags by the
    length it buckled into, so "reached" alone does not say the tip got there), the largest and the last."""
    tree = cKDTree(route)
    times, conv, relaxing, streak, start = [], [], 0, 0, time.perf_counter()
    inserted = []
    ahead_of_catheter, route_lead, route_lag = 0.0, -np.inf, -np.inf
    deepest = dict.fromkeys(DEPTH_MEASURES, -np.inf)
    tube = None if route_radii is None else VesselGraph([Branch("route", route, route_radii)])
    path = CentrelinePath(route, np.zeros(len(route)) if route_radii is None else route_radii, ())
    entry = path.project(sim.scene.insertion.point)[0]
    rod, wall = sim.scene.rod, sim.scene.wall
    while True:
        st = sim.state
        rate = _steer(st, route, tree, s_route) if steered else 0.0
        sim.command(insertion_rate=SPEED, rotation_rate=rate)
        st = sim.step(DT)
        times.append(st.wall_time)
        conv.append(st.converged)
        inserted.append(st.inserted_length)
        relaxing += st.relaxing
        streak = 0 if st.converged or st.relaxing else streak + 1
        ahead_of_catheter = max(ahead_of_catheter, abs(sim._device[0] - st.inserted_length))
        if route_radii is not None and len(times) % PENETRATION_EVERY == 0:
            local = route_radii[tree.query(st.positions)[1]]
            for measure, depth in surface_depths(wall, rod, st, local, tube).items():
                deepest[measure] = max(deepest[measure], depth)
            lead = path.project(st.positions[-1])[0] - entry - st.inserted_length
            route_lead, route_lag = max(route_lead, lead), max(route_lag, -lead)
        if st.inserted_length >= end - 1e-9:
            why = "reached"
            break
        if streak >= JAM_TICKS:
            why = f"jammed ({JAM_TICKS} failed ticks in a row)"
            break
        if len(inserted) > STALL_TICKS and inserted[-1] - inserted[-1 - STALL_TICKS] < STALL_ADVANCE:
            why = f"stalled (< {STALL_ADVANCE * 1e3:g} mm in {STALL_TICKS} ticks)"
            break
        if time.perf_counter() - start > RUN_WALL_LIMIT:
            why = f"stopped after {RUN_WALL_LIMIT:g} s of wall time"
            break
    ms = np.array(times) * 1e3
    last_lag = entry + st.inserted_length - path.project(st.positions[-1])[0]
    return dict(inserted=float(st.inserted_length), target=float(end), why=why, ticks=len(ms),
                converged=int(np.sum(conv)), relaxing=relaxing, median_ms=float(np.median(ms)),
                p99_ms=float(np.percentile(ms, 99)), max_ms=float(ms.max()), device_lead_m=float(ahead_of_catheter),
                penetration=deepest["taubin"], penetration_thesis=deepest["thesis"],
                penetration_tube=deepest["tube"], route_lead_m=route_lead, route_lag_m=float(max(route_lag, last_lag)),
                final_lag_m=float(last_lag), message=st.message[:120])


def _run(preset: str, tortuosity: float, steered: bool, sim_cache: dict):
    key = (preset, tortuosity)
    if key not in sim_cache:
        sim_cache[key] = Simulation.from_dict(_scene(preset, tortuosity))
    sim = sim_cache[key]
    sim.reset()
    branch = carotid_siphon(tortuosity)[0]
    return advance(sim, branch.points, branch.arc, min(TARGET, branch.arc[-1] - 0.005), steered, branch.radii)


HEADER = (f"{'mode':>8} {'inserted':>9} {'conv':>11} {'relax':>5} {'median':>8} {'p99':>8} {'max':>8} "
          f"{'pen %r':>6} {'(4.32)':>6} {'tube':>6} {'lead':>7} {'lag':>7} {'end lag':>7}  outcome")


def record(metrics: dict, key: str, label: str, steered: bool, r: dict) -> bool:
    """Print one run of :func:`advance` as a table row, add its figures to ``metrics`` under ``key_<mode>``,
    and return whether it meets the must-show: reached its end, >= 99.9 % of ticks served (converged, or
    relaxing through a fold, which has not failed), p99 <= 20 ms. The device never runs ahead of the catheter."""
    mode = "steered" if steered else "straight"
    print(f"{label} {mode:>8} {r['inserted'] * 1e3:7.1f}mm {r['converged']:5d}/{r['ticks']:<5d} {r['relaxing']:5d} "
          f"{r['median_ms']:7.2f}ms {r['p99_ms']:7.2f}ms {r['max_ms']:7.1f}ms {100 * r['penetration']:6.2f} "
          f"{100 * r['penetration_thesis']:6.2f} {100 * r['penetration_tube']:6.2f} "
          f"{r['route_lead_m'] * 1e3:5.1f}mm {r['route_lag_m'] * 1e3:5.1f}mm {r['final_lag_m'] * 1e3:5.1f}mm  "
          f"{r['why']}"
          + (f": {r['message']}" if r["why"] != "reached" else ""))
    key = f"{key}_{mode}"
    metrics.update({f"{key}_inserted_m": r["inserted"], f"{key}_target_m": r["target"],
                    f"{key}_converged_fraction": r["converged"] / r["ticks"], f"{key}_relaxing_ticks": r["relaxing"],
                    f"{key}_p99_ms": r["p99_ms"], f"{key}_max_ms": r["max_ms"], f"{key}_median_ms": r["median_ms"],
                    f"{key}_device_lead_m": r["device_lead_m"],
                    f"{key}_surface_penetration_of_radius": r["penetration"],
                    f"{key}_surface_penetration_thesis_distance_of_radius": r["penetration_thesis"],
                    f"{key}_surface_penetration_tube_of_radius": r["penetration_tube"],
                    f"{key}_tip_route_lead_m": r["route_lead_m"], f"{key}_tip_route_lag_m": r["route_lag_m"],
                    f"{key}_tip_final_route_lag_m": r["final_lag_m"]})
    assert r["device_lead_m"] <= SPEED * DT + 1e-12, "the device ran ahead of the catheter"
    served = (r["converged"] + r["relaxing"]) / r["ticks"]
    return r["why"] == "reached" and served >= 0.999 and r["p99_ms"] <= 20.0


def run(quick: bool = False) -> dict:
    """The thesis catheter and the 5 Fr preset, both with the default scene's J tip, advanced at 10 mm/s from
    the inlet of the procedural carotid siphon (tortuosity 1; also 1.25 unless quick) until 80 mm inserted or the
    end of the vessel, straight and steered (base turned so the J points along the route). Per run: inserted
    length, converged ticks (and those relaxing through a fold, not failed), tick times; a run stops when jammed
    (100 failed ticks in a row)."""
    tortuosities = (1.0,) if quick else (1.0, 1.25)
    metrics, ok, cache = {}, True, {}
    print(f"{'device':18} {'tort':>4} " + HEADER)
    for tort in tortuosities:
        for name, preset in DEVICES.items():
            for steered in (False, True):
                r = _run(preset, tort, steered, cache)
                ok = record(metrics, f"{name}_t{tort:g}", f"{name:18} {tort:4.2f}", steered, r) and ok
    return {"scenario": "siphon", "solver": "newton",
            "params": {"speed_m_s": SPEED, "target_m": TARGET, "tortuosity": list(tortuosities), "tip": J_TIP,
                       "contact_surface": SURFACE, "contact_grid": GRID,
                       "contact_spacing_m": SPACING, "contact_law": LAW, "tick_work": TICK_WORK},
            "sim_time_s": sum(v for k, v in metrics.items() if k.endswith("_inserted_m")) / SPEED,
            "steps": None, "samples": {}, "metrics": metrics, "passed": bool(ok)}
