"""Lumen contact: every device preset advanced through every built-in anatomy, surface vs centreline gap."""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from catheter_sim_ros import Simulation
from catheter_sim_ros.devices import DEVICE_PRESETS
from catheter_sim_ros.scene import find_scene, scene_data
from catheter_sim_ros.vessel_graph import VesselGraph
from catheter_sim_ros.vessels import named_branches

from .common import DEPTH_MEASURES, surface_depths

ANATOMIES = {"carotid": "carotid_bifurcation", "y_bifurcation": "y_bifurcation",
             "aortic_arch_I": "aortic_arch_I", "aortic_arch_II": "aortic_arch_II", "aortic_arch_III": "aortic_arch_III"}
#: The must-show bound: the catheter surface may penetrate the wall by at most this fraction of the local radius,
#: judged by the thesis' distance (4.32)-(4.34) to the simulated (blob) wall. Taubin's estimate (5.14), the
#: contact's own gap, reads walls that are not there at a fork's plateau (8 % where the tubes say the 5 Fr's
#: surface is 1.47 mm clear); the design's tubes add the blob fit's own error (~1 %). Both are reported.
PENETRATION_BOUND = 0.02
SPEED = 0.01          # m/s
DT = 0.01             # s, one 100 Hz tick


def _local_radius(branches):
    """(points -> nominal radius of the nearest centreline point) for a built-in anatomy."""
    pts = np.concatenate([b.points for b in branches])
    rad = np.concatenate([np.broadcast_to(b.radii, (b.points.shape[0],)) for b in branches])
    tree = cKDTree(pts)
    return lambda x: rad[tree.query(x)[1]]


def _run(scene_name: str, preset: str, surface: str, advance: float, radius_of, tubes: VesselGraph):
    data = scene_data(scene_name)
    tip = data["catheter"].get("tip")
    data["catheter"] = {"preset": preset, **({"tip": tip} if tip else {})}
    data["contact"]["surface"] = surface
    sim = Simulation.from_dict(data, base_dir=find_scene(scene_name).parent)
    n = int(round(advance / SPEED / DT))
    rod, wall = sim.scene.rod, sim.scene.wall
    worst, conv, times, slipping, push = dict.fromkeys(DEPTH_MEASURES, -np.inf), 0, [], 0, 0.0
    for _ in range(n):
        sim.command(insertion_rate=SPEED)
        st = sim.step(DT)
        conv += st.converged or st.relaxing           # a tick relaxing through a fold has not failed
        slipping += st.drive_slipping
        push = max(push, sim.push_force())
        times.append(st.wall_time)
        # penetration of the catheter's surface at every node, whichever gap the contact law used
        for measure, depth in surface_depths(wall, rod, st, radius_of(st.positions), tubes).items():
            worst[measure] = max(worst[measure], depth)
    return dict(worst=worst, converged=conv, ticks=n, median_ms=float(np.median(times) * 1e3),
                p99_ms=float(np.percentile(times, 99) * 1e3), inserted=float(st.inserted_length),
                slipping=slipping, push=push, stiffness=sim.scene.contact.stiffness)


def run(quick: bool = False) -> dict:
    """Each preset (straight device, the scene's tip shape kept) commanded 60 mm (quick: 15 mm) at 10 mm/s through
    each anatomy with contact at the catheter surface, with the scene's drive (``insertion.max_force``: it holds a
    device whose tip has jammed, short of 60 mm: the inserted length and the ticks it slipped are reported) and the
    contact stiffness that follows the device's tip; the largest surface penetration relative to the local vessel
    radius (bound 2 %, by the thesis' distance to the simulated wall; Taubin's estimate and the design's tubes
    reported beside it), and the same with the thesis' centreline gap for comparison."""
    advance = 0.015 if quick else 0.06
    presets = list(DEVICE_PRESETS)
    metrics, ok = {}, True
    start = time.perf_counter()
    print(f"{'anatomy':16} {'preset':20} {'surface':>10} {'%r (4.32)':>9} {'Taubin':>7} {'tube':>7} {'conv':>9} "
          f"{'median':>8} {'p99':>8} {'inserted':>9} {'slipped':>7} {'push':>8} {'lambda':>7}")
    for scene_name, anatomy in ANATOMIES.items():
        branches = named_branches(anatomy)
        radius_of, tubes = _local_radius(branches), VesselGraph(branches)
        for preset in presets:
            for surface in ("catheter", "centerline"):
                r = _run(scene_name, preset, surface, advance, radius_of, tubes)
                key = f"{scene_name}_{preset}_{surface}"
                worst = r["worst"]
                print(f"{scene_name:16} {preset:20} {surface:>10} {100 * worst['thesis']:8.2f}% "
                      f"{100 * worst['taubin']:6.2f}% {100 * worst['tube']:6.2f}% "
                      f"{r['converged']:4d}/{r['ticks']:<4d} {r['median_ms']:7.2f}ms {r['p99_ms']:7.2f}ms "
                      f"{r['inserted'] * 1e3:7.1f}mm {r['slipping']:7d} {r['push']:7.3f}N {r['stiffness']:7.0f}")
                metrics.update({f"{key}_worst_penetration_pct": 100 * worst["thesis"],
                                f"{key}_worst_penetration_taubin_pct": 100 * worst["taubin"],
                                f"{key}_worst_penetration_tube_pct": 100 * worst["tube"],
                                f"{key}_converged": r["converged"], f"{key}_ticks": r["ticks"],
                                f"{key}_median_ms": r["median_ms"], f"{key}_p99_ms": r["p99_ms"],
                                f"{key}_inserted_m": r["inserted"], f"{key}_drive_slipping_ticks": r["slipping"],
                                f"{key}_max_push_N": r["push"]})
                if surface == "catheter":
                    ok = ok and worst["thesis"] <= PENETRATION_BOUND
    for surface in ("catheter", "centerline"):
        for suffix in ("", "_taubin", "_tube"):
            metrics[f"worst_surface_penetration{suffix}_pct_{surface}_contact"] = max(
                v for k, v in metrics.items() if k.endswith(f"_{surface}_worst_penetration{suffix}_pct"))
    runs = len(ANATOMIES) * len(presets) * 2          # both gaps
    params = {"advance_m": advance, "speed_m_s": SPEED, "bound": PENETRATION_BOUND}
    return {"scenario": "lumen", "solver": "newton", "params": params,
            "wall_time_s": time.perf_counter() - start, "sim_time_s": advance / SPEED * runs,
            "steps": int(round(advance / SPEED / DT)) * runs, "samples": {"t": [], "tip": []}, "metrics": metrics,
            "passed": ok}
