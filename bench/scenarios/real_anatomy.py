"""Real anatomy: J-tip devices advanced through the AneuRisk65 internal carotids, straight and steered."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.devices import DEVICE_PRESETS
from catheter_sim_ros.real_anatomy import (INLET_OFFSET, real_case_centerline, real_case_scene, real_cases,
                                           save_real_case_wall)

from .siphon import DEVICES, HEADER, J_TIP, SPEED, TARGET, advance, record

#: The route ends this far (m) before the end of the published centreline: the fitted wall closes there.
END_MARGIN = 5e-3
#: A device goes no further than where the vessel's radius falls below this multiple of its outer radius: a
#: 5 Fr catheter (0.83 mm) does not enter a distal branch of 0.8 mm radius, in a patient or here. The route's
#: end for that device is the vessel's end.
LUMEN_MARGIN = 1.25


def _device_radius(preset: str) -> float:
    """The largest outer radius (m) along a preset device."""
    return max(float(section["outer_radius"]) for _, section in DEVICE_PRESETS[preset][1])


def _route_end(radii, arc, device_radius: float) -> tuple[float, str]:
    """Insertion (m, from the insertion point) where the route ends for a device, and why."""
    ends = [(TARGET, "target"), (arc[-1] - END_MARGIN - INLET_OFFSET, "vessel end")]
    narrow = np.flatnonzero((radii < LUMEN_MARGIN * device_radius) & (arc > INLET_OFFSET))
    if narrow.size:
        ends.append((arc[narrow[0]] - INLET_OFFSET, f"lumen < {LUMEN_MARGIN:g} x radius"))
    end, why = min(ends)
    return float(end), why


#: ``real_anatomy_ray``: the contact settings it changes in the real-case scenes: the thesis' distance in the gap
#: and each device's own scaled stiffness (``scene.default_contact_stiffness``; the scenes' 1,000 N/m per node is
#: the thesis catheter's and lets a 5 Fr through the wall once the gap is the true distance).
RAY_CONTACT = {"distance": "ray", "stiffness": None}


def run_ray(quick: bool = False) -> dict:
    """As ``real_anatomy``, with the thesis' signed distance (4.32)-(4.34) in the contact gap
    (``contact.distance: ray``) and each device's scaled contact stiffness, for the comparison with the Taubin
    gap the real-case scenes keep."""
    out = run(quick, contact=RAY_CONTACT)
    out["scenario"] = "real_anatomy_ray"
    return out


def _scene(case: str, preset: str, wall_file, contact: dict | None) -> dict:
    data = real_case_scene(case, preset, tip=J_TIP, wall_file=wall_file)
    for key, value in (contact or {}).items():
        if value is None:
            data["contact"].pop(key, None)       # the scene default (the device-scaled stiffness)
        else:
            data["contact"][key] = value
    return data


def run(quick: bool = False, contact: dict | None = None) -> dict:
    """The thesis catheter and the 5 Fr preset, with the default scene's J tip, advanced at 10 mm/s from the
    inlet of every real case (AneuRisk65 internal carotids, loaded from the VMTK centreline files as published,
    fitted at load) until 80 mm inserted, the end of the vessel, or where the lumen becomes too narrow for the
    device; straight and steered (the base turned so that the J points along the route). Quick: the first case
    only."""
    cases = real_cases()
    if not cases:
        raise RuntimeError("no real anatomy case files found (config/anatomy/aneurisk)")
    names = sorted(cases)[:1] if quick else sorted(cases)
    metrics, ok, ends = {}, True, {}
    print(f"{'case':6} {'device':18} {'route end':>29} " + HEADER)
    with tempfile.TemporaryDirectory() as tmp:
        for case in names:
            points, radii, arc = real_case_centerline(case)
            fit = time.perf_counter()
            # fitted once per case (up to 15 s), then loaded by each device's scene
            wall_file = save_real_case_wall(case, Path(tmp) / f"{case}.blobs")
            metrics[f"{case}_fit_s"] = time.perf_counter() - fit
            for label, preset in DEVICES.items():
                end, why = _route_end(radii, arc, _device_radius(preset))
                ends[f"{case}_{label}"] = (end, why)
                sim = Simulation.from_dict(_scene(case, preset, wall_file, contact))
                for steered in (False, True):
                    sim.reset()
                    r = advance(sim, points, arc, end, steered, radii)
                    ok = record(metrics, f"{case}_{label}", f"{case:6} {label:18} {end * 1e3:5.1f}mm {why:>21}",
                                steered, r) and ok
    return {"scenario": "real_anatomy", "solver": "newton",
            "params": {"speed_m_s": SPEED, "target_m": TARGET, "tip": J_TIP, "cases": names, "contact": contact or {},
                       "lumen_margin": LUMEN_MARGIN, "inlet_offset_m": INLET_OFFSET,
                       "route_ends": {k: {"end_m": e, "why": w} for k, (e, w) in ends.items()}},
            "sim_time_s": sum(v for k, v in metrics.items() if k.endswith("_inserted_m")) / SPEED,
            "steps": None, "samples": {}, "metrics": metrics, "passed": bool(ok)}
