"""Scene files: YAML (or dict) -> validated configuration dataclasses.

Every value is checked at this boundary; a bad value raises ``ValueError`` whose message starts with
the dotted key (``catheter.sections[0].youngs_modulus: must be ...``) and states the allowed range.
Unknown keys are errors too, so a typo never silently falls back to a default. The schema is
documented in the README ("Scene files") and by the scenes in ``config/scenes/``.
"""
from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from . import surfaces
from .config_checks import check_keys as _check_keys
from .config_checks import choice as _choice
from .config_checks import fail as _fail
from .config_checks import flag as _flag
from .config_checks import mapping as _mapping
from .config_checks import number as _number
from .config_checks import yaml_float as _yaml_float
from .bases import ACTIVE_STRAIN_SETS, StrainBasis
from .contact import DISTANCES, GRIDS, LAWS, SURFACES, ContactParams
from .kinematics import DEFAULT_MAX_SEGMENT_LENGTH
from .quasi_static import Loads
from .resources import builtin_files
from .steppers import parse_solver_settings
from .rod import RodModel, Section, TipShape

__all__ = ["Scene", "InsertionSettings", "load_scene", "scene_data", "scene_from_dict", "default_contact_stiffness",
           "DEFAULT_CONTACT_STIFFNESS",
           "builtin_scenes", "find_scene", "VESSEL_BUILDERS", "SOLVER_NAMES", "DEFAULT_SCENE"]

#: The scene sim_node, ``python -m catheter_sim_ros`` and the demo use when none is named: the thesis
#: catheter with a J tip in the carotid bifurcation (choose the branch by rotating the base).
DEFAULT_SCENE = "carotid"
#: ``contact.stiffness`` (N/m per node) where a scene leaves it out, for a device whose distal section bends no
#: harder than REFERENCE_TIP_BENDING_STIFFNESS; a stiffer tip gets it in proportion (default_contact_stiffness).
DEFAULT_CONTACT_STIFFNESS = 1000.0
#: N m^2, just above the thesis catheter's EI (1.4482e-6: E 300 MPa, radius 0.28 mm), which the anatomy scenes'
#: 1,000 N/m were tuned for: that catheter, and every preset tip softer than it, keeps 1,000 N/m exactly.
REFERENCE_TIP_BENDING_STIFFNESS = 1.45e-6

VESSEL_BUILDERS = {
    "sphere": surfaces.sphere,
    "straight_tube": surfaces.straight_tube,
    "curved_tube": surfaces.curved_tube,
    "helix_tube": surfaces.helix_tube,
}
#: The built-in solver names (steppers registered later are accepted too: steppers.stepper_names()).
SOLVER_NAMES = ("newton", "bdf", "radau", "rk45")
#: branching anatomy builders of catheter_sim_ros.vessels (imported on use)
_ANATOMY = ("y_bifurcation", "carotid_bifurcation", "aortic_arch", "carotid_siphon")
_ANATOMY_OPTIONS = {"aortic_arch": ("arch_type",), "carotid_siphon": ("tortuosity",)}


def _vector(d: dict, name: str, key: str, default, unit: bool = False) -> np.ndarray:
    full = f"{key}.{name}"
    n = 3 if default is None else len(default)
    v = d.get(name, default)
    if isinstance(v, (list, tuple)):
        v = [_yaml_float(x) for x in v]
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        _fail(full, f"must be a list of {n} numbers (got {v!r})")
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        _fail(full, f"must be a list of {n} finite numbers (got {v!r})")
    if unit:
        n = np.linalg.norm(arr)
        if n < 1e-12:
            _fail(full, "must be a non-zero vector")
        arr = arr / n
    return arr


@dataclass(frozen=True)
class InsertionSettings:
    """Where and how the catheter enters the vessel.

    point: insertion point (m). direction: insertion direction (unit). frame: 3x3 rotation whose
    x axis is the direction (its z axis is the direction-orthogonal part of ``up``).
    initial_length / min_length: inserted length at start / lower clamp (m).
    max_speed (m/s), max_rotation_speed (rad/s): command limits. initial_rotation: rad.
    max_force: N, > 0, or None: the drive slips (does not advance) while the catheter pushes back on it along
    the insertion axis with more than this, as a hand or a robot's rollers do; None: a position-driven device
    that pushes as hard as the advance takes.
    """

    point: np.ndarray
    frame: np.ndarray
    initial_length: float
    min_length: float
    max_speed: float
    max_rotation_speed: float
    initial_rotation: float = 0.0
    max_force: float | None = None

    @property
    def direction(self) -> np.ndarray:
        return self.frame[:, 0]


@dataclass(frozen=True)
class Scene:
    name: str
    rod: RodModel
    basis: StrainBasis
    wall: surfaces.BlobSurface | None
    vessel: dict
    insertion: InsertionSettings
    contact: ContactParams
    loads: Loads
    solver: object                  # the stepper's settings (steppers.parse_solver_settings), with .name
    source: dict
    max_segment_length: float = DEFAULT_MAX_SEGMENT_LENGTH   # the kinematic grid's largest segment (m)
    #: the vessel's centrelines (:class:`~catheter_sim_ros.vessels.Branch`, for targets and paths:
    #: :mod:`catheter_sim_ros.vessel_graph`): the anatomy builders' branches, those of the builder a shipped
    #: blob set was made by (its ``# name:``), imported centrelines, the tube builders' axes; () otherwise
    centerlines: tuple = ()
    #: the coaxial instruments (:class:`~catheter_sim_ros.coaxial.Instrument`), outermost first, of a scene with an
    #: ``instruments`` list; () for one catheter. With them ``rod`` is the bundle at the initial configuration.
    instruments: tuple = ()


def _parse_sections(raw, key: str) -> tuple[Section, ...]:
    if not isinstance(raw, list) or not raw:
        _fail(key, "must be a non-empty list of sections")
    allowed = ("length", "shape", "outer_radius", "inner_radius", "side", "youngs_modulus",
               "poissons_ratio", "shear_modulus", "density", "name", "stiffness")
    out = []
    for i, sec in enumerate(raw):
        k = f"{key}[{i}]"
        sec = _mapping(sec, k)
        _check_keys(sec, allowed, k)
        shape = sec.get("shape", "circular")
        if shape not in ("circular", "square"):
            _fail(f"{k}.shape", f"must be 'circular' or 'square' (got {shape!r})")
        kw = dict(length=_number(sec, "length", k, low=0.0),
                  youngs_modulus=_number(sec, "youngs_modulus", k, low=0.0),
                  density=_number(sec, "density", k, default=1000.0, low=0.0),
                  shape=shape, name=k)
        if shape == "circular":
            kw["outer_radius"] = _number(sec, "outer_radius", k, low=0.0)
            kw["inner_radius"] = _number(sec, "inner_radius", k, default=0.0, low=0.0, low_open=False,
                                         high=kw["outer_radius"], high_open=True)
        else:
            kw["side"] = _number(sec, "side", k, low=0.0)
        if "shear_modulus" in sec:
            kw["shear_modulus"] = _number(sec, "shear_modulus", k, low=0.0)
            kw["poissons_ratio"] = None
        else:
            kw["poissons_ratio"] = _number(sec, "poissons_ratio", k, default=0.5, low=-1.0, high=0.5)
        if "stiffness" in sec:                      # Section checks it: 6 finite numbers > 0
            value = sec["stiffness"]
            kw["stiffness"] = tuple(value) if isinstance(value, (list, tuple)) else value
        out.append(Section(**kw))
    return tuple(out)


def _parse_tip(raw, key: str) -> TipShape:
    raw = _mapping(raw, key)
    shape = raw.get("shape", "straight")
    allowed = {"straight": ("shape",), "j": ("shape", "radius", "angle", "plane_angle"),
               "hockey_stick": ("shape", "radius", "angle", "plane_angle", "tip_length"),
               "simmons": ("shape", "radius", "angle", "plane_angle", "tip_length", "reverse_radius",
                           "reverse_angle")}
    if shape not in allowed:
        _fail(f"{key}.shape", f"must be one of {', '.join(allowed)} (got {shape!r})")
    _check_keys(raw, allowed[shape], key)
    if shape == "straight":
        return TipShape()
    kw = dict(radius=_number(raw, "radius", key, low=0.0),
              angle=_number(raw, "angle", key, low=0.0, high=2 * math.pi),
              plane_angle=_number(raw, "plane_angle", key, default=0.0))
    if shape in ("hockey_stick", "simmons"):
        kw["tip_length"] = _number(raw, "tip_length", key, default=0.0, low=0.0, low_open=False)
    if shape == "simmons":
        kw["reverse_radius"] = _number(raw, "reverse_radius", key, low=0.0)
        kw["reverse_angle"] = _number(raw, "reverse_angle", key, low=0.0, high=2 * math.pi)
    return TipShape(shape, **kw)


def _file_key(raw: dict, key: str, base_dir: Path | None, what: str) -> Path:
    """``raw['path']`` checked and resolved against the scene file's folder."""
    if not isinstance(raw.get("path"), str) or not raw["path"]:
        _fail(f"{key}.path", f"must be the path of {what}")
    path = Path(raw["path"])
    return base_dir / path if not path.is_absolute() and base_dir is not None else path


def _parse_vessel(raw, key: str = "vessel", base_dir: Path | None = None):
    """(wall or None, the vessel mapping, its centrelines as a tuple of Branch)."""
    raw = _mapping(raw, key)
    if not raw:
        return None, {}, ()
    kind = raw.get("type")
    if kind in (None, "none"):
        _check_keys(raw, ("type",), key)
        return None, {"type": "none"}, ()
    if kind == "blobs":
        _check_keys(raw, ("type", "path", "threshold"), key)
        path = _file_key(raw, key, base_dir, "a blob file (x y z width rows)")
        threshold = _number(raw, "threshold", key, low=0.0) if "threshold" in raw else None
        try:
            wall = surfaces.load_blobs(path, threshold)
        except ValueError as exc:
            _fail(key, str(exc))
        from .vessels import named_branches
        return wall, dict(raw), tuple(named_branches(wall.name))
    if kind in ("centerline", "mesh", *_ANATOMY):
        # imported on use: only these need the fitter, and importing vessels from the package's own
        # import made `python -m catheter_sim_ros.vessels` warn about a double import
        from . import vessels
    if kind == "centerline":
        # a CSV (x, y, z, radius rows: one line, or several one after the other) or a VMTK centreline VTP,
        # split into a tree where the lines share trunks; fitted so the wall sits at the nominal radius also
        # in tight bends (fit: false skips it)
        _check_keys(raw, ("type", "path", "width_ratio", "spacing_ratio", "fit", "scale"), key)
        path = _file_key(raw, key, base_dir, "a centreline CSV (x, y, z, radius rows) or VTP")
        kw = {}
        if "width_ratio" in raw:
            kw["width_ratio"] = _number(raw, "width_ratio", key, low=0.03, high=1.0)
        if "spacing_ratio" in raw:
            kw["spacing_ratio"] = _number(raw, "spacing_ratio", key, low=0.0, high=10.0)
        fit = raw.get("fit", True)
        if not isinstance(fit, bool):
            _fail(f"{key}.fit", f"must be true or false (got {fit!r})")
        scale = _number(raw, "scale", key, default=1.0, low=0.0)
        try:
            if path.suffix.lower() == ".vtp":
                from .meshes import load_centerline_vtp
                branches = load_centerline_vtp(path, scale=scale)
            else:
                points, radii = surfaces.load_centerline_csv(path)
                vessels.warn_implausible_radii(radii * scale, f"centreline {str(path)!r}", scale)
                lines = vessels.split_concatenated(points * scale, radii * scale)
                branches = vessels.centerline_tree(lines, name=path.stem)
            wall, _ = vessels.vessel_tree(branches, fit=fit, name=path.name, **kw)
            return wall, dict(raw), tuple(branches)
        except ValueError as exc:
            _fail(key, str(exc))
    if kind == "mesh":
        # a surface mesh (STL, OBJ, PLY, VTP) fitted at load (seconds): save the blobs for reuse
        _check_keys(raw, ("type", "path", "scale"), key)
        path = _file_key(raw, key, base_dir, "a surface mesh (.stl, .obj, .ply or .vtp)")
        scale = _number(raw, "scale", key, default=1.0, low=0.0)
        try:
            from . import meshes
            wall, _ = meshes.fit_mesh(*meshes.load_mesh(path, scale), name=path.name)
        except ValueError as exc:
            _fail(key, str(exc))
        return wall, dict(raw), ()
    if kind in _ANATOMY:
        # branching anatomy: built from its centrelines and fitted at load (seconds; the shipped
        # scenes load the fitted blob files instead)
        _check_keys(raw, ("type", *_ANATOMY_OPTIONS.get(kind, ())), key)
        kw = {"arch_type": str(raw["arch_type"])} if "arch_type" in raw else {}
        if "tortuosity" in raw:
            kw["tortuosity"] = _number(raw, "tortuosity", key, low=0.5, high=1.25, low_open=False)
        try:
            branches = vessels.ANATOMY_BUILDERS[kind](**kw)
            wall, _ = vessels.vessel_tree(branches, name=kind)
        except ValueError as exc:
            _fail(key, str(exc))
        return wall, dict(raw), tuple(branches)
    if kind not in VESSEL_BUILDERS:
        _fail(f"{key}.type", f"must be one of "
              f"{', '.join(['none', 'blobs', 'centerline', 'mesh', *VESSEL_BUILDERS, *_ANATOMY])} "
              f"(got {kind!r})")
    builder = VESSEL_BUILDERS[kind]
    params = inspect.signature(builder).parameters
    allowed = [p for p, v in params.items() if v.kind == v.POSITIONAL_OR_KEYWORD]
    _check_keys(raw, ["type", *allowed], key)
    kwargs = {}
    for name, value in raw.items():
        if name == "type":
            continue
        if isinstance(value, list):
            kwargs[name] = _vector(raw, name, key, None)
        else:
            kwargs[name] = _number(raw, name, key, low=None)
        if name in ("radius", "tube_radius", "blob_width", "threshold", "bend_radius", "length",
                    "helix_radius", "pitch") and kwargs[name] <= 0:
            _fail(f"{key}.{name}", f"must be > 0 (got {value!r})")
    try:
        wall = builder(**kwargs)
    except ValueError as exc:
        _fail(key, str(exc))
    return wall, dict(raw), _builder_centerlines(kind, kwargs)


def _builder_centerlines(kind: str, kwargs: dict) -> tuple:
    """The tube builders' centrelines as one branch named ``tube`` (the sphere has none)."""
    from .vessels import Branch
    if kind not in ("straight_tube", "curved_tube", "helix_tube"):
        return ()
    builder = VESSEL_BUILDERS[kind]
    given = {**{p: v.default for p, v in inspect.signature(builder).parameters.items()
                if v.default is not inspect.Parameter.empty}, **kwargs}
    if kind == "straight_tube":
        start = np.asarray(given["start"], dtype=float)
        d = np.asarray(given["direction"], dtype=float)
        points, radius = np.stack([start, start + float(given["length"]) * d / np.linalg.norm(d)]), given["radius"]
    elif kind == "curved_tube":
        points = surfaces.curved_tube_centerline(given["bend_radius"], given["bend_angle"], given["lead_in"],
                                                 given["lead_out"], given["back"], int(given["n_arc"]))
        radius = given["radius"]
    else:
        points = surfaces.helix_centerline(given["lead_in"], given["ramp"], given["helix_radius"], given["pitch"],
                                           given["length"])
        radius = given["tube_radius"]
    return (Branch("tube", points, float(radius)),)


#: The keys of an ``instruments`` entry beyond a ``catheter``'s (sections or preset, length, tip).
INSTRUMENT_KEYS = ("name", "initial_length", "initial_rotation", "max_speed", "max_rotation_speed", "allow_removal")


def _parse_device(cat: dict, key: str, instrument: bool = False) -> RodModel:
    """The rod of a ``catheter`` mapping or of one ``instruments`` entry (its own keys are read later)."""
    _check_keys(cat, ("sections", "tip", "preset", "length") + (INSTRUMENT_KEYS if instrument else ()), key)
    if "preset" in cat:
        if "sections" in cat:
            _fail(key, "give either sections or a preset, not both")
        from .devices import preset_sections
        length = _number(cat, "length", key, low=0.0) if "length" in cat else None
        try:
            raw_sections = preset_sections(str(cat["preset"]), length)
        except ValueError as exc:
            raise ValueError(str(exc).replace("catheter.", f"{key}.")) from None
        sections = _parse_sections(raw_sections, f"{key}.preset")
    else:
        if "sections" not in cat:
            _fail(f"{key}.sections", "is required (or give a preset)")
        if "length" in cat:
            _fail(f"{key}.length", "only goes with a preset (sections carry their own lengths)")
        sections = _parse_sections(cat["sections"], f"{key}.sections")
    tip = _parse_tip(cat.get("tip"), f"{key}.tip")
    return RodModel(sections, tip)


def default_contact_stiffness(rod) -> float:
    """``contact.stiffness`` (N/m per node) where a scene leaves it out: DEFAULT_CONTACT_STIFFNESS, times the
    ratio of the rod's distal bending stiffness to REFERENCE_TIP_BENDING_STIFFNESS where that is above 1.

    Why the tip's: the wall's force straightens the distal curve (a J) that meets it, so the force, and the
    penetration a penalty lets through (force / stiffness), grow with the tip's EI. The 5 Fr preset's tip (EI 18.6
    times the thesis catheter's) sank 8.8-13.1 % of the radius at 1,000 N/m in the carotid and Y scenes, 1.3-1.9 %
    at the 18,547 N/m this gives (with ``insertion.max_force``); the guidewires' stiff shafts (up to 1,016 times)
    stayed within 0.02 % at 1,000 N/m, their tips soft."""
    tip_bending = float(rod.hookean(np.array([rod.length]))[0, 1])
    return DEFAULT_CONTACT_STIFFNESS * max(1.0, tip_bending / REFERENCE_TIP_BENDING_STIFFNESS)


def _parse_instruments(raw: list, rods: list, insertion: InsertionSettings) -> tuple:
    """The coaxial instruments (:class:`~catheter_sim_ros.coaxial.Instrument`), outermost first, validated: unique
    names, each inner one fitting inside the lumen of the one around it and longer than it, and initial lengths
    within :func:`~catheter_sim_ros.coaxial.coaxial_limits`."""
    from .coaxial import Instrument, coaxial_limits
    out = []
    for i, (entry, rod) in enumerate(zip(raw, rods)):
        key = f"instruments[{i}]"
        default_name = str(entry.get("preset", f"instrument{i}"))
        ins_name = entry.get("name", default_name)
        if not isinstance(ins_name, str) or not ins_name.replace("_", "").isalnum():
            _fail(f"{key}.name", f"must be letters, digits and underscores (got {ins_name!r})")
        if any(o.name == ins_name for o in out):
            _fail(f"{key}.name", f"must be unique (got {ins_name!r} twice)")
        if i > 0:
            outer = rods[i - 1]
            lumen = min(sec.inner_radius for sec in outer.sections)
            widest = max(sec.contact_radius for sec in rod.sections)
            if not widest < lumen:
                _fail(key, f"must fit inside {out[-1].name}: outer radius {widest:.6g} m, but the narrowest lumen "
                           f"there is {lumen:.6g} m")
            if not rod.length > outer.length:
                _fail(f"{key}.length", f"must exceed {out[-1].name}'s {outer.length:g} m (to reach past its tip "
                                       f"and be held at its hub; got {rod.length:g} m)")
        default_initial = insertion.initial_length if i == 0 else 0.0
        allow = entry.get("allow_removal", False)
        if not isinstance(allow, bool):
            _fail(f"{key}.allow_removal", f"must be true or false (got {allow!r})")
        out.append(Instrument(
            name=ins_name, rod=rod,
            initial_length=_number(entry, "initial_length", key, default=default_initial, low=-rod.length,
                                   low_open=False, high=rod.length),
            initial_rotation=_number(entry, "initial_rotation", key, default=0.0 if i else insertion.initial_rotation),
            max_speed=_number(entry, "max_speed", key, default=insertion.max_speed, low=0.0, high=10.0),
            max_rotation_speed=_number(entry, "max_rotation_speed", key, default=insertion.max_rotation_speed,
                                       low=0.0, high=1000.0),
            allow_removal=allow))
    lengths = [ins.initial_length for ins in out]
    for i, ins in enumerate(out):
        lo, hi = coaxial_limits(out, lengths, i, insertion.min_length)
        if not lo - 1e-12 <= ins.initial_length <= hi + 1e-12:
            _fail(f"instruments[{i}].initial_length",
                  f"must be in [{lo:.6g}, {hi:.6g}] m with the instruments around it where they start "
                  f"(got {ins.initial_length!r})")
    return tuple(out)


def scene_from_dict(data: dict, name: str = "scene", base_dir=None) -> Scene:
    """Validate a scene mapping and build the physics objects; relative file paths in it (blob
    files) are resolved against ``base_dir`` (the scene file's folder), else the working folder."""
    data = _mapping(data, "scene")
    top = ("name", "description", "catheter", "instruments", "model", "vessel", "insertion", "contact", "loads",
           "solver")
    _check_keys(data, top, "")
    name = str(data.get("name", name))

    if "instruments" in data:
        if "catheter" in data:
            _fail("instruments", "give either catheter (one device) or instruments (coaxial), not both")
        raw_instruments = data["instruments"]
        if not isinstance(raw_instruments, list) or not raw_instruments:
            _fail("instruments", "must be a non-empty list of devices, outermost first")
        rods = [_parse_device(_mapping(raw, f"instruments[{i}]"), f"instruments[{i}]", instrument=True)
                for i, raw in enumerate(raw_instruments)]
        rod = rods[0]
    else:
        rod = _parse_device(_mapping(data.get("catheter"), "catheter"), "catheter")
        raw_instruments, rods = None, None

    model = _mapping(data.get("model"), "model")
    _check_keys(model, ("strains", "modes", "max_segment_length"), "model")
    strains = model.get("strains", "cosserat")
    if strains not in ACTIVE_STRAIN_SETS:
        _fail("model.strains", f"must be one of {', '.join(ACTIVE_STRAIN_SETS)} (got {strains!r})")
    modes = _number(model, "modes", "model", default=8, low=1, high=30, low_open=False, integer=True)
    basis = StrainBasis(modes, ACTIVE_STRAIN_SETS[strains])
    max_segment_length = _number(model, "max_segment_length", "model", default=DEFAULT_MAX_SEGMENT_LENGTH,
                                 low=0.0, high=10.0)

    wall, vessel, centerlines = _parse_vessel(data.get("vessel"), base_dir=Path(base_dir) if base_dir else None)

    ins = _mapping(data.get("insertion"), "insertion")
    _check_keys(ins, ("point", "direction", "up", "initial_length", "min_length", "max_speed",
                      "max_rotation_speed", "initial_rotation", "max_force"), "insertion")
    point = _vector(ins, "point", "insertion", [0.0, 0.0, 0.0])
    direction = _vector(ins, "direction", "insertion", [1.0, 0.0, 0.0], unit=True)
    up = _vector(ins, "up", "insertion", [0.0, 0.0, 1.0], unit=True)
    up = up - direction * float(up @ direction)
    if np.linalg.norm(up) < 1e-9:
        up = np.array([0.0, 1.0, 0.0]) if abs(direction[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        up = up - direction * float(up @ direction)
    up /= np.linalg.norm(up)
    frame = np.stack([direction, np.cross(up, direction), up], axis=1)
    length = rod.length
    min_length = _number(ins, "min_length", "insertion", default=min(1e-3 * length, 1e-3), low=0.0,
                         high=length)
    init = _number(ins, "initial_length", "insertion", default=min_length, low=0.0, low_open=False,
                   high=length)
    insertion = InsertionSettings(
        point=point, frame=frame, initial_length=max(init, min_length), min_length=min_length,
        max_speed=_number(ins, "max_speed", "insertion", default=0.05, low=0.0, high=10.0),
        max_rotation_speed=_number(ins, "max_rotation_speed", "insertion", default=2 * math.pi, low=0.0,
                                   high=1000.0),
        initial_rotation=_number(ins, "initial_rotation", "insertion", default=0.0),
        max_force=(_number(ins, "max_force", "insertion", low=0.0, high=1000.0)
                   if ins.get("max_force") is not None else None))

    con = _mapping(data.get("contact"), "contact")
    _check_keys(con, ("nodes", "stiffness", "activation", "friction", "slip_length", "surface", "grid", "law",
                      "spacing", "closest_point", "distance"), "contact")
    contact = ContactParams(
        nodes=_number(con, "nodes", "contact", default=50, low=2, high=2000, low_open=False, integer=True),
        stiffness=(_number(con, "stiffness", "contact", low=0.0) if con.get("stiffness") is not None
                   else default_contact_stiffness(rod)),
        activation=_number(con, "activation", "contact", default=1e6, low=0.0),
        friction=_number(con, "friction", "contact", default=0.0, low=0.0, low_open=False, high=10.0),
        slip_length=_number(con, "slip_length", "contact", default=1e-5, low=0.0),
        surface=_choice(con, "surface", "contact", SURFACES, default="centerline"),
        grid=_choice(con, "grid", "contact", GRIDS, default="fractional"),
        law=_choice(con, "law", "contact", LAWS, default="silu"),
        spacing=_number(con, "spacing", "contact", low=0.0, high=1.0) if "spacing" in con else None,
        closest_point=_flag(con, "closest_point", "contact", default=False),
        distance=_choice(con, "distance", "contact", DISTANCES, default="taubin"))

    ld = _mapping(data.get("loads"), "loads")
    _check_keys(ld, ("gravity", "tip_force", "tip_moment", "follower_tip_wrench", "distributed_wrench"), "loads")
    loads = Loads(tuple(_vector(ld, "gravity", "loads", [0, 0, 0])),
                  tuple(_vector(ld, "tip_force", "loads", [0, 0, 0])),
                  tuple(_vector(ld, "tip_moment", "loads", [0, 0, 0])),
                  tuple(_vector(ld, "follower_tip_wrench", "loads", [0] * 6)),
                  tuple(_vector(ld, "distributed_wrench", "loads", [0] * 6)))

    # each solver parses its own settings (steppers.register_stepper)
    solver = parse_solver_settings(_mapping(data.get("solver"), "solver"))
    instruments = ()
    if raw_instruments is not None:
        if solver.name != "newton":
            _fail("solver.name", f"coaxial instruments run on the newton solver only (got {solver.name!r})")
        if contact.closest_point:
            _fail("contact.closest_point", "not with coaxial instruments yet (their radius steps add contact nodes "
                                           "the peak search does not know)")
        if insertion.max_force is not None:
            _fail("insertion.max_force", "not with coaxial instruments yet (each instrument has its own drive)")
        instruments = _parse_instruments(raw_instruments, rods, insertion)
        from .coaxial import bundle_rod
        rod = bundle_rod(instruments, [i.initial_length for i in instruments],
                         [i.initial_rotation for i in instruments])
        insertion = dataclasses.replace(insertion, initial_length=instruments[0].initial_length,
                                        initial_rotation=instruments[0].initial_rotation)
        if con.get("stiffness") is None:                # the bundle's tip is the innermost instrument's
            contact = dataclasses.replace(contact, stiffness=default_contact_stiffness(rod))
    return Scene(name, rod, basis, wall, vessel, insertion, contact, loads, solver, data, max_segment_length,
                 centerlines, instruments)


# -- files ------------------------------------------------------------------------------------------

def builtin_scenes() -> dict[str, Path]:
    """Built-in scene names -> files: ``CATHETER_SIM_SCENE_PATH`` first, then the package's ``config/scenes``
    wherever it is installed (source tree, pip prefix, colcon install via the ament index; see
    :mod:`catheter_sim_ros.resources`). The first directory holding a name wins."""
    return builtin_files("scenes", env="CATHETER_SIM_SCENE_PATH")


def find_scene(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            _fail("scene", f"file {str(p)!r} does not exist")
        return p
    scenes = builtin_scenes()
    if name_or_path not in scenes:
        _fail("scene", f"unknown built-in scene {name_or_path!r} (available: {', '.join(scenes) or 'none'})")
    return scenes[name_or_path]


def scene_data(name_or_path: str) -> dict:
    """The mapping of a scene file (built-in name or path), unparsed: to change a key or two before
    ``Simulation.from_dict(data, base_dir=find_scene(name).parent)``; errors name the file."""
    path = find_scene(str(name_or_path))
    try:
        with open(path, "r", encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise ValueError(f"scene {str(path)!r}: malformed YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"scene {str(path)!r}: top level must be a mapping")
    return data


def load_scene(name_or_path: str) -> Scene:
    """Load a scene by built-in name (``helix_tube``) or path; errors name the file."""
    path = find_scene(str(name_or_path))
    data = scene_data(path)
    try:
        return scene_from_dict(data, name=path.stem, base_dir=path.resolve().parent)
    except ValueError as exc:
        raise ValueError(f"scene {str(path)!r}: {exc}") from None
