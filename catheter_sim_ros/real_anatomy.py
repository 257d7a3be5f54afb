"""Real patient anatomy: internal carotid arteries from the public AneuRisk65 data set, as scenes.

Each case is a VMTK centreline CSV (``X,Y,Z,MaximumInscribedSphereRadius``, in mm, the columns and units VMTK
writes) kept under ``config/anatomy/aneurisk`` with its provenance and licence in ``SOURCES.md`` there. The
files hold the first centreline of the published file (inlet to its first outlet) at about one published row
per millimetre, the values unchanged; see ``SOURCES.md`` for why and how.

:func:`real_case_scene` builds a scene for a case: the vessel is fitted from the CSV at load (seconds, the
``centerline`` vessel type with ``scale: 0.001``), and the catheter enters at the inlet along the vessel's
axis. ROS-free.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import surfaces
from .polylines import arc_length
from .resources import data_dirs
from .vessel_graph import CentrelinePath

__all__ = ["REAL_CASE_FOLDER", "INLET_OFFSET", "TICK_WORK", "real_cases", "real_case_centerline", "real_case_scene",
           "fit_real_case", "save_real_case_wall"]

#: Where the case files live under a package data root (the source tree, or ``share/catheter_sim_ros``).
REAL_CASE_FOLDER = ("config", "anatomy", "aneurisk")
#: The published files are in mm.
MM = 1e-3
#: The catheter enters this far (m) along the centreline from the inlet: at the inlet itself the fitted wall
#: closes over the open end of the segmented vessel (a blob row ends in a rounded cap), so the catheter would
#: start against that cap instead of in the lumen.
INLET_OFFSET = 3e-3
#: Chord (m) over which the inlet's axis direction is taken: a few published points, so that the
#: segmentation's sub-millimetre jitter does not tilt the insertion axis.
AXIS_CHORD = 2e-3
#: Work budget of a tick (``solver.tick_work``) in these scenes. Real bends fold the equilibrium path often
#: (a J tip passing a 2 mm siphon bend); each fold is relaxed over several ticks, and with the default budget
#: (150) one such tick took 80-240 ms. Since the relaxation's steps stop where the tick's work is spent, its
#: ticks use the whole budget (about 0.7-1 ms a unit there on a 2-core VM): 16 keeps p99 of the ticks within
#: 20 ms in all 20 real runs, 20 did not in 4 of them (31 % fewer held ticks, p99 up to 23 ms; README,
#: "solver.tick_work").
TICK_WORK = 16


def real_cases() -> dict[str, Path]:
    """The real cases by name (``C0006``, ...) -> their centreline CSV, from the first data root that has them."""
    out: dict[str, Path] = {}
    for folder in data_dirs(*REAL_CASE_FOLDER):
        for f in sorted(folder.glob("*_centerline.csv")):
            out.setdefault(f.name[: -len("_centerline.csv")], f)
    return out


def _case_path(name: str) -> Path:
    cases = real_cases()
    if name not in cases:
        raise ValueError(f"unknown real anatomy case {name!r}; the cases are {', '.join(sorted(cases)) or 'none'} "
                         f"(files in {'/'.join(REAL_CASE_FOLDER)})")
    return cases[name]


def real_case_centerline(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n, 3) m, radii (n,) m, arc length (n,) m) of a case's centreline, from its inlet."""
    points, radii = surfaces.load_centerline_csv(_case_path(name))
    points, radii = points * MM, radii * MM
    arc = arc_length(points)
    return points, radii, arc


def real_case_scene(name: str, preset: str = "thesis_catheter", tip: dict | None = None, length: float = 0.12,
                    contact: dict | None = None, wall_file=None, **catheter) -> dict:
    """A scene mapping (for :meth:`Simulation.from_dict`) of case ``name`` with device ``preset``.

    The vessel is the case's CSV, fitted at load (or, with ``wall_file``, the blob file that
    :func:`save_real_case_wall` wrote for it, so that several scenes of a case fit it once); insertion at
    :data:`INLET_OFFSET` from the inlet along the centreline's direction there, 5 mm initially inserted; contact
    as in the built-in anatomy scenes (at the catheter's surface, fixed points every 2 mm, softplus law) unless
    ``contact`` overrides keys of it; the Newton solver with a tick budget of :data:`TICK_WORK`."""
    route = CentrelinePath(*real_case_centerline(name)[:2], (name,))
    if route.length <= INLET_OFFSET + AXIS_CHORD:
        raise ValueError(f"real anatomy case {name!r}: centreline {route.length * 1e3:.1f} mm long, too short to "
                         "enter")
    point = route.point_at(INLET_OFFSET)
    axis = route.point_at(INLET_OFFSET + 0.5 * AXIS_CHORD) - route.point_at(INLET_OFFSET - 0.5 * AXIS_CHORD)
    axis /= np.linalg.norm(axis)
    # any direction across the axis serves as "up": the straight advance does not depend on it, and the
    # steered one turns the base itself
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    up = helper - (helper @ axis) * axis
    up /= np.linalg.norm(up)
    vessel = ({"type": "blobs", "path": str(wall_file)} if wall_file is not None
              else {"type": "centerline", "path": str(_case_path(name)), "scale": MM})
    device = {"preset": preset, "length": length, **catheter}
    if tip:
        device["tip"] = dict(tip)
    return {"name": f"aneurisk_{name}",
            "catheter": device,
            "model": {"strains": "kirchhoff", "modes": 8},
            "vessel": vessel,
            "insertion": {"point": point.tolist(), "direction": axis.tolist(), "up": up.tolist(),
                          "initial_length": 0.005, "max_speed": 0.05},
            "solver": {"name": "newton", "max_iterations": 12, "tolerance": 1e-8, "tick_work": TICK_WORK},
            "contact": {"nodes": 50, "stiffness": 1000.0, "activation": 0.65e7, "surface": "catheter",
                        "grid": "fixed", "spacing": 2e-3, "law": "softplus", **(contact or {})}}


def fit_real_case(name: str):
    """(wall :class:`~catheter_sim_ros.surfaces.BlobSurface`, centreline :class:`~catheter_sim_ros.vessels.Branch`)
    of case ``name``, fitted from its CSV as a scene of it is (seconds)."""
    from .scene import scene_from_dict
    scene = scene_from_dict(real_case_scene(name))
    (branch,) = scene.centerlines
    return scene.wall, branch


def save_real_case_wall(name: str, path) -> Path:
    """Fit case ``name`` once and write its wall to the blob file ``path`` (returned), for
    ``real_case_scene(name, ..., wall_file=path)``: the blob file keeps every digit, so such a scene is the
    fitted one."""
    surfaces.save_blobs(fit_real_case(name)[0], path)
    return Path(path)
