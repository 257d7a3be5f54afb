"""Patient geometry from surface meshes: STL, OBJ, PLY and VTP readers and the blob fit of §4.7.3.

    vertices, triangles = load_mesh("vessel.stl")
    wall, report = fit_mesh(vertices, triangles)          # report: fit error in local radii, seconds
    surfaces.save_blobs(wall, "vessel.blobs")              # fit once, load fast afterwards

The fit needs blob centres inside the lumen: each vertex casts a ray inwards along its normal, the
midpoint of the chord it cuts through the lumen is a medial point at the local radius, and medial
points thinned to half a local radius apart become the blob centres. Widths start from the
straight-row inversion and are then fitted, with the centres, so that the mesh vertices lie on ζ = 0
(:func:`catheter_sim_ros.vessels.fit_blobs`). Units: metres in, metres out (``scale`` converts).
"""
from __future__ import annotations

import re
import struct
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .surfaces import BlobSurface, _profile_factor
from .vtk_xml import parse_polydata, read_polydata

__all__ = ["load_mesh", "fit_mesh", "save_stl", "save_obj", "save_ply", "save_vtp", "check_mesh",
           "load_centerline_vtp", "save_centerline_vtp"]


def _fail(path, problem: str):
    raise ValueError(f"mesh {str(path)!r}: {problem}")


# -- readers -------------------------------------------------------------------------------------------
def _read_stl(path: Path, data: bytes):
    if len(data) >= 84:
        n = struct.unpack_from("<I", data, 80)[0]
        if 84 + 50 * n == len(data):                                   # binary STL
            rec = np.frombuffer(data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
                                count=n, offset=84)
            return rec["v"].reshape(-1, 3).astype(float), np.arange(3 * n).reshape(-1, 3)
    text = data.decode("utf-8", errors="replace")
    if not text.lstrip().startswith("solid"):
        _fail(path, "not an ASCII STL (no 'solid') and not a binary STL of consistent length")
    nums = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    try:
        v = np.array(nums, dtype=float).reshape(-1, 3)
    except ValueError:
        _fail(path, "a vertex line has a non-numeric coordinate")
    if v.shape[0] % 3:
        _fail(path, f"{v.shape[0]} vertices is not a whole number of triangles")
    return v, np.arange(v.shape[0]).reshape(-1, 3)


def _read_obj(path: Path, text: str):
    verts, tris = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                tris.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))   # fan
        except ValueError:
            _fail(path, f"line {number}: cannot read {line.strip()!r}")
    return np.array(verts, dtype=float).reshape(-1, 3), np.array(tris, dtype=np.int64).reshape(-1, 3)


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
              "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2",
              "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8"}


def _read_ply(path: Path, data: bytes):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        _fail(path, "not a PLY file (no 'ply' magic or no 'end_header')")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[end + len("end_header"):].lstrip(b"\r").lstrip(b"\n")
    fmt, elements = None, []
    for line in header:
        p = line.split()
        if not p:
            continue
        if p[0] == "format":
            fmt = p[1]
        elif p[0] == "element":
            elements.append([p[1], int(p[2]), []])
        elif p[0] == "property" and elements:
            elements[-1][2].append(p[1:])
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        _fail(path, f"unsupported PLY format {fmt!r}")
    verts, tris = None, []
    if fmt == "ascii":
        tokens = body.decode("ascii", errors="replace").split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = []
                for prop in props:
                    if prop[0] == "list":
                        k = int(float(tokens[pos]))
                        row.append([float(t) for t in tokens[pos + 1:pos + 1 + k]])
                        pos += 1 + k
                    else:
                        row.append(float(tokens[pos]))
                        pos += 1
                rows.append(row)
            if name == "vertex":
                names = [p[-1] for p in props]
                verts = np.array([[r[names.index(c)] for c in "xyz"] for r in rows], dtype=float).reshape(-1, 3)
            elif name == "face":
                for r in rows:
                    idx = [int(i) for i in r[0]]
                    tris.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for name, count, props in elements:
            if all(p[0] != "list" for p in props):
                dt = np.dtype([(p[-1], order + _PLY_TYPES[p[0]]) for p in props])
                rec = np.frombuffer(body, dtype=dt, count=count, offset=pos)
                pos += dt.itemsize * count
                if name == "vertex":
                    verts = np.stack([rec[c].astype(float) for c in "xyz"], axis=1)
                continue
            for _ in range(count):
                for p in props:
                    if p[0] == "list":
                        ct, it = np.dtype(order + _PLY_TYPES[p[1]]), np.dtype(order + _PLY_TYPES[p[2]])
                        k = int(np.frombuffer(body, ct, 1, pos)[0])
                        idx = np.frombuffer(body, it, k, pos + ct.itemsize).astype(np.int64)
                        pos += ct.itemsize + k * it.itemsize
                        if name == "face":
                            tris.extend([idx[0], idx[j], idx[j + 1]] for j in range(1, k - 1))
                    else:
                        pos += np.dtype(_PLY_TYPES[p[0]]).itemsize
    if verts is None:
        _fail(path, "no 'vertex' element with x, y, z")
    return verts, np.array(tris, dtype=np.int64).reshape(-1, 3)


def _read_vtp(path: Path, data: bytes):
    poly = parse_polydata(data, path, "mesh")
    tris = [np.stack([idx[0].repeat(len(idx) - 2), idx[1:-1], idx[2:]], axis=1) for idx in poly.polys if len(idx) >= 3]
    return poly.points, (np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)).astype(np.int64)


def load_centerline_vtp(path, radius_array: str = "MaximumInscribedSphereRadius", scale: float = 1.0):
    """Centrelines as VMTK writes them: a VTP PolyData (any encoding, see :mod:`catheter_sim_ros.vtk_xml`) whose
    Lines are centrelines and whose point array ``radius_array`` holds the radius; coordinates and radii times
    ``scale``. Returns a list of :class:`~catheter_sim_ros.vessels.Branch` forming a tree:

    - with a ``GroupIds`` cell array (``vmtkbranchextractor``), one branch per group, named ``group_<id>``;
    - otherwise the lines are a ``vmtkcenterlines`` network (one line from the inlet to each outlet, overlapping
      along their shared trunks), split at the bifurcations by :func:`~catheter_sim_ros.vessels.centerline_tree`.
    """
    from .vessels import Branch, centerline_tree, warn_implausible_radii
    p = Path(path)
    poly = read_polydata(p, "centreline")
    if not poly.lines:
        raise ValueError(f"centreline {str(p)!r}: no Lines (a surface mesh? use vessel type 'mesh')")
    if radius_array not in poly.point_data:
        have = ", ".join(sorted(poly.point_data)) or "none"
        raise ValueError(f"centreline {str(p)!r}: no point array {radius_array!r} (point arrays: {have})")
    xyz = poly.points * scale
    r = np.asarray(poly.point_data[radius_array], dtype=float).ravel() * scale
    if r.shape[0] != xyz.shape[0]:
        raise ValueError(f"centreline {str(p)!r}: {r.shape[0]} radii for {xyz.shape[0]} points")
    warn_implausible_radii(r, f"centreline {str(p)!r}", scale)
    try:
        groups = poly.cell_data.get("GroupIds")
        if groups is not None and len(groups) == len(poly.lines):
            branches, seen = [], set()
            for idx, gid in zip(poly.lines, np.asarray(groups).ravel().astype(int)):
                if gid in seen or len(idx) < 2:
                    continue
                seen.add(gid)
                branches.append(Branch(f"group_{gid}", xyz[idx], r[idx]))
            return branches
        return centerline_tree([(xyz[idx], r[idx]) for idx in poly.lines if len(idx) >= 2])
    except ValueError as exc:
        raise ValueError(f"centreline {str(p)!r}: {exc}") from None


def save_centerline_vtp(path, branches, radius_array: str = "MaximumInscribedSphereRadius") -> None:
    """Write branches as a VMTK-style centreline VTP (ASCII)."""
    pts = np.concatenate([b.points for b in branches])
    rad = np.concatenate([b.radii for b in branches])
    offs = np.cumsum([b.points.shape[0] for b in branches])
    xml = (f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n'
           f'<PolyData><Piece NumberOfPoints="{pts.shape[0]}" NumberOfLines="{len(branches)}">\n'
           f'<PointData><DataArray type="Float64" Name="{radius_array}" format="ascii">'
           f'{" ".join(repr(x) for x in rad.tolist())}</DataArray></PointData>\n'
           f'<Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">'
           f'{" ".join(repr(x) for x in pts.reshape(-1).tolist())}</DataArray></Points>\n'
           f'<Lines><DataArray type="Int64" Name="connectivity" format="ascii">'
           f'{" ".join(str(i) for i in range(pts.shape[0]))}</DataArray>\n'
           f'<DataArray type="Int64" Name="offsets" format="ascii">{" ".join(str(o) for o in offs.tolist())}'
           f'</DataArray></Lines>\n</Piece></PolyData></VTKFile>\n')
    Path(path).write_text(xml, encoding="utf-8")


def check_mesh(vertices, triangles, path="mesh") -> tuple[np.ndarray, np.ndarray]:
    """Merge duplicate vertices, drop degenerate triangles, and reject meshes a fit cannot use: empty,
    non-finite, indices out of range, or non-manifold (an edge shared by more than two triangles)."""
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles, dtype=np.int64)
    if v.size == 0 or t.size == 0:
        _fail(path, "empty (no vertices or no triangles)")
    if not np.all(np.isfinite(v)):
        _fail(path, "a vertex coordinate is NaN or infinite")
    if t.min() < 0 or t.max() >= v.shape[0]:
        _fail(path, f"a triangle refers to a vertex outside 0..{v.shape[0] - 1}")
    scale = float(np.ptp(v, axis=0).max()) or 1.0
    key = np.round(v / (1e-9 * scale)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    v, t = v[first], inverse.reshape(-1)[t]
    t = t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])]
    if t.size == 0:
        _fail(path, "every triangle is degenerate")
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if counts.max() > 2:
        _fail(path, f"non-manifold: {int(np.sum(counts > 2))} edges are shared by more than two triangles")
    return v, t


def load_mesh(path, scale: float = 1.0):
    """Vertices (V, 3) in m (times ``scale``, e.g. 1e-3 for a mesh in mm) and triangles (T, 3) of an STL
    (ASCII or binary), OBJ, PLY (ASCII or binary) or VTP (every VTK XML encoding, VMTK's appended and compressed
    one included) file. A mesh over 0.5 m across or under 1 mm is warned about (units)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"mesh {str(p)!r}: cannot read ({exc.strerror or exc})") from None
    suffix = p.suffix.lower()
    if suffix == ".stl":
        v, t = _read_stl(p, data)
    elif suffix == ".obj":
        v, t = _read_obj(p, data.decode("utf-8", errors="replace"))
    elif suffix == ".ply":
        v, t = _read_ply(p, data)
    elif suffix == ".vtp":
        v, t = _read_vtp(p, data)
    else:
        _fail(p, f"unknown format {suffix!r} (use .stl, .obj, .ply or .vtp)")
    if not (np.isfinite(scale) and scale > 0):
        _fail(p, f"scale must be > 0 (got {scale!r})")
    v, t = check_mesh(v, t, p)
    extent = float(np.ptp(v * scale, axis=0).max())
    if not 1e-3 <= extent <= 0.5:
        warnings.warn(f"mesh {str(p)!r}: {extent:.3g} m across after scale {scale:g}, not a blood vessel's size; "
                      f"are the units right? (a mesh in mm needs scale: 0.001)", UserWarning, stacklevel=2)
    return v * scale, t


# -- writers (tests, exports) ------------------------------------------------------------------------------
def save_stl(path, vertices, triangles) -> None:
    tri = np.asarray(vertices, dtype="<f4")[np.asarray(triangles)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    rec = np.zeros(tri.shape[0], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"], rec["v"] = n, tri
    with open(path, "wb") as fh:
        fh.write(b"catheter_sim_ros".ljust(80, b" "))
        fh.write(struct.pack("<I", tri.shape[0]))
        fh.write(rec.tobytes())


def save_obj(path, vertices, triangles) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in np.asarray(vertices, dtype=float))
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in np.asarray(triangles))


def save_ply(path, vertices, triangles, binary: bool = True) -> None:
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles)
    head = (f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex {v.shape[0]}\n"
            f"property double x\nproperty double y\nproperty double z\nelement face {t.shape[0]}\n"
            f"property list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        if binary:
            fh.write(v.astype("<f8").tobytes())
            face = np.zeros(t.shape[0], dtype=np.dtype([("k", "u1"), ("i", "<i4", 3)]))
            face["k"], face["i"] = 3, t
            fh.write(face.tobytes())
        else:
            fh.write("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in v.tolist()).encode())
            fh.write("".join(f"3 {a} {b} {c}\n" for a, b, c in t.tolist()).encode())


def save_vtp(path, vertices, triangles) -> None:
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles, dtype=np.int64)
    pts = " ".join(repr(x) for x in v.reshape(-1).tolist())
    conn = " ".join(str(i) for i in t.reshape(-1).tolist())
    offs = " ".join(str(3 * (k + 1)) for k in range(t.shape[0]))
    xml = (f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n'
           f'<PolyData><Piece NumberOfPoints="{v.shape[0]}" NumberOfPolys="{t.shape[0]}">\n'
           f'<Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">{pts}</DataArray></Points>\n'
           f'<Polys><DataArray type="Int64" Name="connectivity" format="ascii">{conn}</DataArray>\n'
           f'<DataArray type="Int64" Name="offsets" format="ascii">{offs}</DataArray></Polys>\n'
           f'</Piece></PolyData></VTKFile>\n')
    Path(path).write_text(xml, encoding="utf-8")


# -- fitting ------------------------------------------------------------------------------------------------
def _vertex_normals(v, t):
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, t[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def _first_hit(origins, directions, v, t, chunk: int = 64):
    """Distance along each ray to the nearest triangle crossed beyond a small offset (inf if none),
    by the Moller-Trumbore test, vectorised over triangles."""
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    e1, e2 = b - a, c - a
    out = np.full(origins.shape[0], np.inf)
    eps = 1e-9 * float(np.ptp(v, axis=0).max())
    for s in range(0, origins.shape[0], chunk):
        o, d = origins[s:s + chunk, None, :], directions[s:s + chunk, None, :]
        p = np.cross(d, e2[None])
        det = np.einsum("rti,ti->rt", p, e1)
        inv = 1.0 / np.where(np.abs(det) > 1e-300, det, np.inf)
        tv = o - a[None]
        u = np.einsum("rti,rti->rt", tv, p) * inv
        q = np.cross(tv, e1[None])
        w = np.einsum("rti,rti->rt", np.broadcast_to(d, q.shape), q) * inv
        dist = np.einsum("ti,rti->rt", e2, q) * inv
        ok = (u >= 0) & (w >= 0) & (u + w <= 1) & (dist > eps)
        out[s:s + chunk] = np.where(ok, dist, np.inf).min(axis=1)
    return out


def fit_mesh(vertices, triangles, targets: int = 3000, width_ratio: float = 0.2, spacing_ratio: float = 2.5,
             name: str = "mesh", seed: int = 0, **fit_options):
    """Blob set whose ζ = 0 passes through the mesh (see the module docstring). ``targets`` vertices (at
    most) are used as fit targets. Returns (surface, :class:`~catheter_sim_ros.vessels.FitReport`); the
    report's errors are distances of the target vertices to the wall in units of the local radius."""
    from .vessels import fit_blobs
    v, t = check_mesh(vertices, triangles, name)
    rng = np.random.default_rng(seed)
    pick = rng.choice(v.shape[0], size=min(targets, v.shape[0]), replace=False)
    P = v[pick]
    nrm = _vertex_normals(v, t)[pick]
    # the inward side is the one whose ray crosses the lumen (the outward ray leaves the vessel)
    hit_p = _first_hit(P, nrm, v, t)
    hit_m = _first_hit(P, -nrm, v, t)
    inward = np.where((hit_m <= hit_p)[:, None], -nrm, nrm)
    chord = np.minimum(hit_p, hit_m)
    good = np.isfinite(chord)
    if good.sum() < 10:
        _fail(name, "no lumen found: too few vertex normals cross the mesh (is it a vessel surface?)")
    P, inward, chord = P[good], inward[good], chord[good]
    radius = 0.5 * chord
    medial = P + inward * radius[:, None]
    # thin the medial points to about half a local radius apart (largest radius first)
    order = np.argsort(-radius)
    tree = cKDTree(medial)
    taken = np.zeros(medial.shape[0], dtype=bool)
    blocked = np.zeros(medial.shape[0], dtype=bool)
    for i in order:
        if blocked[i]:
            continue
        taken[i] = True
        blocked[tree.query_ball_point(medial[i], 0.5 * spacing_ratio * width_ratio * radius[i] * 2.0)] = True
    centers, r_c = medial[taken], radius[taken]
    betas = np.linspace(0.03, 1.0, 400)
    table = _profile_factor(betas, spacing_ratio)
    S = float(np.percentile(r_c, 5) * np.interp(width_ratio, betas, table))
    widths = np.interp(S / r_c, table, betas) * r_c
    wall = BlobSurface(centers, widths, S, name=name)
    return fit_blobs(wall, P, radius, name=name, **fit_options)
