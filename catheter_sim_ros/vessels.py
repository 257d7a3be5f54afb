"""Vessel library: branching vessels from centrelines, blob fitting (§4.7.3) and anatomical builders.

A vessel is a set of :class:`Branch` centrelines with radius profiles. :func:`vessel_tree` puts a row of
blobs along each (one threshold S for the whole tree, widths from the straight-row inversion of
:func:`~catheter_sim_ros.surfaces.vessel_from_centerline`) and then *fits* blob widths and centres so
that rings of points at the nominal radius lie on ζ = 0 (:func:`fit_blobs`, the least-squares approach
of §4.7.3). The fit removes the swelling of a blobby tube on the inside of tight bends and the bulge of
overlapping rows at a junction. :func:`check_vessel` measures what a catheter meets: the wall radius
along each centreline (rays in 8 directions) and whether the whole centreline is inside (ζ < 0).

Anatomical numbers (diameters, angles) are quoted with their sources beside each builder.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.linalg import cho_factor, cho_solve
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from .polylines import arc_length, polyline_at
from .surfaces import BlobSurface, _cutoff_window, _profile_factor, ball_pairs, blob_row, cauchy_profile

__all__ = ["Branch", "FitReport", "vessel_tree", "fit_blobs", "check_vessel", "ring_points",
           "y_bifurcation", "carotid_bifurcation", "aortic_arch", "carotid_siphon", "ANATOMY_BUILDERS",
           "named_branches", "centerline_tree", "split_concatenated", "warn_implausible_radii",
           "SHARED_TRUNK_FRACTION", "PLAUSIBLE_RADII"]

#: A point of an inlet-to-outlet centreline within this fraction of its radius of a line already in the tree
#: lies on their shared trunk: VMTK's lines of one network run within a few per cent of the radius of each
#: other there, and part at a bifurcation by about a radius.
SHARED_TRUNK_FRACTION = 0.5
#: Vessel radii (m) outside this range are warned about: most likely a file in mm read without ``scale``.
PLAUSIBLE_RADII = (1e-4, 2e-2)
#: In a CSV of concatenated centrelines, a step this many times the median point spacing starts a new line.
LINE_BREAK_SPACINGS = 5.0
#: Up to this many unknowns (4 per blob) the fit forms its normal matrix densely with BLAS: every target point
#: touches about 100 blobs, so J^T J is nearly full, and the dense product is 16-50 times faster than the
#: sparse one for the 100-300 blobs of the builders and VMTK trees (measured). Beyond it (large mesh fits)
#: the dense matrices would not fit in memory, and the sparse path is used.
DENSE_NORMAL_UNKNOWNS = 2500


@dataclass(frozen=True)
class Branch:
    """One vessel segment: centreline ``points`` (n >= 2, 3) in m and ``radii`` (n,) in m."""

    name: str
    points: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        p = np.asarray(self.points, dtype=float)
        r = np.broadcast_to(np.asarray(self.radii, dtype=float), (p.shape[0],)) if p.ndim == 2 else None
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
            raise ValueError(f"branch {self.name!r}: centreline must have shape (n >= 2, 3) (got {p.shape})")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError(f"branch {self.name!r}: points must be finite and radii finite and > 0")
        if np.any(np.linalg.norm(np.diff(p, axis=0), axis=1) <= 0):
            raise ValueError(f"branch {self.name!r}: consecutive centreline points must differ")
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "radii", np.array(r))

    @property
    def arc(self) -> np.ndarray:
        return arc_length(self.points)

    def sample(self, spacing: float):
        """Points, tangents and radii every ``spacing`` m of arc length (ends included)."""
        s = self.arc
        t = np.linspace(0.0, s[-1], max(int(math.ceil(s[-1] / spacing)), 1) + 1)
        p = polyline_at(s, self.points, t)
        tan = np.gradient(p, t, axis=0)
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        return p, tan, np.interp(t, s, self.radii)


def _perpendiculars(tangents: np.ndarray, count: int) -> np.ndarray:
    """(n, count, 3) unit vectors perpendicular to each tangent, evenly spread in angle."""
    ref = np.where(np.abs(tangents[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(tangents, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(tangents, u)
    ang = 2.0 * np.pi * np.arange(count) / count
    return np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :]


def _near_other_branch(points: np.ndarray, branches, own: int, factor: float, own_radius=None) -> np.ndarray:
    """Mask of points within ``factor`` x (the other branch's radius + ``own_radius``) of another
    branch's centreline (junction zones)."""
    mask = np.zeros(points.shape[0], dtype=bool)
    extra = 0.0 if own_radius is None else np.asarray(own_radius, dtype=float)
    for k, b in enumerate(branches):
        if k == own:
            continue
        p, _, r = b.sample(0.25 * float(b.radii.min()))
        d, i = cKDTree(p).query(points)
        mask |= d < factor * (r[i] + extra)
    return mask


def ring_points(branches, spacing_ratio: float = 0.5, count: int = 12):
    """Target points of the fit: rings of ``count`` points at the nominal radius every
    ``spacing_ratio`` radii along each branch, minus those that fall inside another branch's lumen.
    Returns points (m, 3) and the local radius (m,)."""
    pts, rad = [], []
    for k, b in enumerate(branches):
        c, t, r = b.sample(spacing_ratio * float(b.radii.min()))
        ring = c[:, None, :] + r[:, None, None] * _perpendiculars(t, count)
        ring = ring.reshape(-1, 3)
        rr = np.repeat(r, count)
        keep = ~_near_other_branch(ring, branches, k, 1.0)
        pts.append(ring[keep])
        rad.append(rr[keep])
    return np.concatenate(pts), np.concatenate(rad)


@dataclass(frozen=True)
class FitReport:
    """Distance of the target points to ζ = 0 in units of the local radius, before and after."""

    mean_error: float
    max_error: float
    initial_mean_error: float
    initial_max_error: float
    iterations: int
    seconds: float
    points: int
    blobs: int


def _pairs_and_terms(wall: BlobSurface, P: np.ndarray):
    """Per (point, blob) pair within the cut-off: indices and the blob term's derivatives."""
    tree = wall._tree if wall._tree is not None else cKDTree(wall.centers)      # dense walls keep none
    pi, bj = ball_pairs(tree, P, wall.cutoff)
    d = P[pi] - wall.centers[bj]
    r2 = np.einsum("pi,pi->p", d, d)
    keep = r2 < wall._blob_cutoff2[bj]                          # each blob's own cut-off, as evaluate
    pi, bj, d, r2 = pi[keep], bj[keep], d[keep], r2[keep]
    rho = wall.widths[bj]
    x = r2 / (rho * rho)
    Psi, psi, _ = cauchy_profile(x)
    w, dw, _ = _cutoff_window(r2, wall._blob_taper2[bj], wall._blob_cutoff2[bj])
    dzeta_dlogrho = -rho * w * (Psi - 2.0 * x * psi)          # d zeta / d log(rho_i)
    g1 = psi / rho * w + rho * Psi * dw
    dzeta_dc = 2.0 * g1[:, None] * d                           # d zeta / d c_i
    return pi, bj, dzeta_dlogrho, dzeta_dc


def _solve_damped(A: np.ndarray, damping: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(A + diag(damping)) x = rhs for the symmetric positive (semi-)definite normal matrix A."""
    M = A + np.diag(damping)
    try:
        return cho_solve(cho_factor(M, check_finite=False), rhs, check_finite=False)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(M, rhs, rcond=None)[0]


def fit_blobs(wall: BlobSurface, targets: np.ndarray, radius: np.ndarray, move_centers: bool = True,
              iterations: int = 30, center_weight: float = 0.05, tol: float = 1e-4, name: str | None = None):
    """Fit blob widths (and centres) so that ``targets`` lie on ζ = 0 (§4.7.3), by Levenberg-Marquardt on
    the residuals ζ(p) / (|∇ζ(p)| a(p)) - the first-order distance to the wall in units of the local
    radius ``radius``. Centre moves are damped by ``center_weight`` (in radius units) so blobs stay
    near the centreline; the threshold S is kept. Returns the fitted surface and a :class:`FitReport`."""
    start = time.perf_counter()
    P = np.asarray(targets, dtype=float)
    a = np.asarray(radius, dtype=float)
    n = wall.n_blobs
    c0 = wall.centers.copy()
    # each blob's local radius scale for the centre penalty: radius of the nearest target
    a_blob = a[cKDTree(P).query(c0)[1]]
    logw = np.log(wall.widths.copy())
    centers = c0.copy()

    def make(lw, cc):
        return BlobSurface(cc, np.exp(lw), wall.threshold, name=name or wall.name)

    def residuals(surface):
        ev = surface.evaluate(P, hessian=False)
        g = np.linalg.norm(ev.gradient, axis=1)
        return ev.zeta / (np.maximum(g, 1e-300) * a), g

    cur = make(logw, centers)
    res, grad = residuals(cur)
    first = np.abs(res)
    mu = 1e-3
    done = 0
    for it in range(iterations):
        done = it + 1
        pi, bj, dlr, dc = _pairs_and_terms(cur, P)
        scale = 1.0 / (np.maximum(grad[pi], 1e-300) * a[pi])
        cols = [sparse.csr_matrix((dlr * scale, (pi, bj)), shape=(P.shape[0], n))]
        if move_centers:
            for k in range(3):
                cols.append(sparse.csr_matrix((dc[:, k] * scale, (pi, bj)), shape=(P.shape[0], n)))
        J = sparse.hstack(cols).tocsr()
        penalty = np.zeros(0)
        if move_centers:
            wpen = center_weight / a_blob
            penalty = np.concatenate([wpen * (centers[:, k] - c0[:, k]) for k in range(3)])
            Jp = sparse.diags(np.concatenate([np.zeros(n)] + [wpen] * 3))
        cost = float(res @ res + penalty @ penalty)
        dense = J.shape[1] <= DENSE_NORMAL_UNKNOWNS
        if dense:
            Jd = J.toarray()
            JtJ = Jd.T @ Jd
            rhs = Jd.T @ res
        else:
            JtJ = (J.T @ J).tocsc()
            rhs = J.T @ res
        if move_centers:
            wp2 = np.concatenate([np.zeros(n)] + [wpen ** 2] * 3)
            JtJ = JtJ + (np.diag(wp2) if dense else sparse.diags(wp2))
            rhs = rhs + Jp.T @ np.concatenate([np.zeros(n), penalty])
        diag = JtJ.diagonal() + 1e-12
        accepted = False
        for _ in range(8):
            if dense:
                step = -_solve_damped(JtJ, mu * diag, rhs)
            else:
                step = -spsolve((JtJ + sparse.diags(mu * diag)).tocsc(), rhs)
            dl = np.clip(step[:n], -0.3, 0.3)
            dcent = step[n:].reshape(3, n).T if move_centers else 0.0
            if move_centers:
                lim = 0.2 * a_blob[:, None]
                dcent = np.clip(dcent, -lim, lim)
            trial = make(logw + dl, centers + dcent)
            tres, tgrad = residuals(trial)
            tpen = (np.concatenate([center_weight / a_blob * (centers + dcent - c0)[:, k] for k in range(3)])
                    if move_centers else np.zeros(0))
            if np.all(np.isfinite(tres)) and float(tres @ tres + tpen @ tpen) < cost:
                logw, centers, cur, res, grad = logw + dl, centers + dcent, trial, tres, tgrad
                mu = max(mu / 3.0, 1e-9)
                accepted = True
                break
            mu *= 10.0
        if not accepted or np.abs(res).max() < tol:
            break
    err = np.abs(res)
    return cur, FitReport(float(err.mean()), float(err.max()), float(first.mean()), float(first.max()),
                          done, time.perf_counter() - start, P.shape[0], n)


def warn_implausible_radii(radii, what: str, scale: float = 1.0) -> None:
    """Warn (``UserWarning``) when radii (m) leave ``PLAUSIBLE_RADII``: the units are most likely wrong."""
    r = np.asarray(radii, dtype=float)
    low, high = PLAUSIBLE_RADII
    if r.size and (r.max() > high or r.min() < low):
        hint = " (data in mm needs scale: 0.001)" if r.max() > high else ""
        warnings.warn(f"{what}: radii {r.min():.3g}-{r.max():.3g} m after scale {scale:g}, outside the "
                      f"{low * 1e3:g}-{high * 1e3:g} mm of blood vessels; are the units right?{hint}",
                      UserWarning, stacklevel=3)


def split_concatenated(points, radii) -> list[tuple[np.ndarray, np.ndarray]]:
    """Centrelines written one after the other in one table (VMTK's CSV export of a network: every line from
    the inlet to one outlet): a new line starts where a step exceeds ``LINE_BREAK_SPACINGS`` times the median
    point spacing. Returns (points (n, 3), radii (n,)) per line."""
    p = np.asarray(points, dtype=float)
    r = np.asarray(radii, dtype=float)
    if p.shape[0] < 3:
        return [(p, r)]
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    breaks = np.flatnonzero(step > LINE_BREAK_SPACINGS * np.median(step)) + 1
    bounds = np.concatenate(([0], breaks, [p.shape[0]]))
    return [(p[a:b], r[a:b]) for a, b in zip(bounds[:-1], bounds[1:]) if b - a >= 2]


def centerline_tree(lines, name: str = "line") -> list[Branch]:
    """Branches of a vessel tree from centrelines that share their trunks (``vmtkcenterlines`` gives one line
    from the inlet to each outlet, all overlapping from the inlet). The first line is kept whole; each later
    one keeps only the part after it leaves the lines already taken for good (its points beyond
    ``SHARED_TRUNK_FRACTION`` of the local radius from them), starting at its last shared point, so the
    branch joins its parent. A line wholly on earlier ones is dropped; one that never touches them is kept
    whole (a separate vessel). Branches are named ``<name>_<k>``, k the line's index."""
    branches: list[Branch] = []
    taken = None
    for k, (p, r) in enumerate(lines):
        p = np.asarray(p, dtype=float)
        r = np.broadcast_to(np.asarray(r, dtype=float), (p.shape[0],))
        keep = slice(0, None)
        if taken is not None:
            d, _ = taken.query(p)
            shared = np.flatnonzero(d <= SHARED_TRUNK_FRACTION * r)
            if shared.size == p.shape[0] or (shared.size and shared[-1] == p.shape[0] - 1):
                continue                                        # on earlier lines to its end
            if shared.size:
                keep = slice(int(shared[-1]), None)
        branch = Branch(f"{name}_{k}", p[keep], r[keep])
        branches.append(branch)
        taken = cKDTree(np.concatenate([b.points for b in branches]))
    if not branches:
        raise ValueError("no centreline with at least two points")
    return branches


def vessel_tree(branches, width_ratio: float = 0.2, spacing_ratio: float = 2.5, fit: bool = True,
                name: str = "vessel", **fit_options):
    """Blobby vessel of several branches (a tree or a single tube) with one threshold S.

    Each branch gets a row of blobs (:func:`~catheter_sim_ros.surfaces.blob_row`); with ``fit`` the
    widths and centres are then fitted so that rings at the nominal radius lie on ζ = 0
    (:func:`fit_blobs`). Returns (surface, report or None)."""
    branches = list(branches)
    if not branches:
        raise ValueError(f"{name}: needs at least one branch")
    betas = np.linspace(0.03, 1.0, 400)
    table = _profile_factor(betas, spacing_ratio)
    S = float(min(b.radii.min() for b in branches) * np.interp(width_ratio, betas, table))
    rows = [blob_row(b.points, b.radii, S, spacing_ratio, betas, table) for b in branches]
    wall = BlobSurface(np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows]), S, name=name)
    if not fit:
        return wall, None
    targets, radius = ring_points(branches)
    return fit_blobs(wall, targets, radius, name=name, **fit_options)


def wall_radii(wall: BlobSurface, centers: np.ndarray, tangents: np.ndarray, radii: np.ndarray,
               directions: int = 8, reach: float = 1.6) -> np.ndarray:
    """Distance (n, directions) m from each centreline sample ``centers`` (n, 3) to the wall along
    ``directions`` rays perpendicular to its unit tangent ``tangents`` (n, 3), found by bisection on ζ to
    ~1e-12 of the ray; ``inf`` where no wall lies within ``reach`` x the nominal radius ``radii`` (n,) (a
    swelling). ``reach`` 1.6, not more: in a tight C-turn the far end of a longer ray lies in the other limb's
    lumen."""
    dirs = _perpendiculars(tangents, directions)                   # (n, d, 3)
    lo = np.zeros(dirs.shape[:2])
    hi = np.broadcast_to(reach * np.asarray(radii, dtype=float)[:, None], lo.shape).copy()
    base = np.repeat(np.asarray(centers, dtype=float)[:, None, :], directions, axis=1)
    outside = wall.zeta((base + hi[..., None] * dirs).reshape(-1, 3)).reshape(lo.shape) > 0
    for _ in range(40):                                          # bisection on zeta along each ray
        mid = 0.5 * (lo + hi)
        inside = wall.zeta((base + mid[..., None] * dirs).reshape(-1, 3)).reshape(lo.shape) < 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return np.where(outside, 0.5 * (lo + hi), np.inf)


def check_vessel(wall: BlobSurface, branches, junction_factor: float = 1.25, directions: int = 8,
                 spacing_ratio: float = 0.5) -> dict:
    """What a catheter meets, per branch: the largest relative deviation of the wall from the nominal
    radius along the centreline (rays in ``directions`` directions at samples every ``spacing_ratio``
    radii), and the largest ζ on the whole centreline (must be < 0: no pockets). Where branches meet
    there is no single nominal radius: samples closer to another branch's centreline than
    ``junction_factor`` x (both radii), and rays whose nominal wall point lies within 1.5 radii of another
    branch, are skipped (a blobby wall cannot form the thin septum of a crotch)."""
    out = {}
    for k, b in enumerate(branches):
        c, t, r = b.sample(spacing_ratio * float(b.radii.min()))
        zeta_max = float(wall.zeta(c).max())
        keep = ~_near_other_branch(c, branches, k, junction_factor, own_radius=r)
        dev = 0.0
        if keep.any():
            cc, tt, rr = c[keep], t[keep], r[keep]
            radius = wall_radii(wall, cc, tt, rr, directions)
            nominal = (cc[:, None, :] + rr[:, None, None] * _perpendiculars(tt, directions)).reshape(-1, 3)
            open_ray = _near_other_branch(nominal, branches, k, 1.5).reshape(radius.shape)
            rel = np.where(open_ray, 0.0, np.abs(radius - rr[:, None]) / rr[:, None])
            dev = float(rel.max())
        out[b.name] = {"max_radius_error": dev, "max_centerline_zeta": zeta_max,
                       "samples": int(keep.sum()), "inside": zeta_max < 0}
    return out


# -- centreline helpers ---------------------------------------------------------------------------------
def _polyline(*pieces) -> np.ndarray:
    pts = np.concatenate(pieces)
    keep = np.concatenate(([True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12))
    return pts[keep]


def _line(p0, direction, length, n=20):
    d = np.asarray(direction, dtype=float)
    d /= np.linalg.norm(d)
    return np.asarray(p0, dtype=float) + np.linspace(0.0, length, n)[:, None] * d


def _arc(p0, tangent, normal, radius, angle, n=60):
    """Circular arc from ``p0`` leaving along ``tangent``, turning towards ``normal`` (both unit)."""
    t = np.asarray(tangent, dtype=float) / np.linalg.norm(tangent)
    nrm = np.asarray(normal, dtype=float)
    nrm = nrm - (nrm @ t) * t
    nrm /= np.linalg.norm(nrm)
    a = np.linspace(0.0, angle, n)[:, None]
    return np.asarray(p0, dtype=float) + radius * (np.sin(a) * t + (1.0 - np.cos(a)) * nrm)


def _end_tangent(points):
    d = points[-1] - points[-2]
    return d / np.linalg.norm(d)


def _rotate(v, axis, angle):
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    v = np.asarray(v, dtype=float)
    return v * math.cos(angle) + np.cross(k, v) * math.sin(angle) + k * (k @ v) * (1 - math.cos(angle))


# -- anatomical builders ----------------------------------------------------------------------------------
def y_bifurcation(parent_radius: float = 3.0e-3, child_radii=(2.2e-3, 2.2e-3), half_angle: float = 0.5,
                  parent_length: float = 0.05, child_length: float = 0.05, back: float = 0.005):
    """Symmetric Y: a parent along +x from ``x = -back`` splitting at ``x = parent_length`` into two
    children at ±``half_angle`` (rad) in the x-y plane. Returns the branches."""
    fork = np.array([parent_length, 0.0, 0.0])
    parent = Branch("parent", _line([-back, 0, 0], [1, 0, 0], parent_length + back), parent_radius)
    kids = []
    for sign, r, name in ((1.0, child_radii[0], "left"), (-1.0, child_radii[1], "right")):
        d = np.array([math.cos(half_angle), sign * math.sin(half_angle), 0.0])
        kids.append(Branch(name, _line(fork, d, child_length), r))
    return [parent] + kids


def carotid_bifurcation(back: float = 0.005):
    """Synthetic left carotid bifurcation in the x-y plane (insertion at the origin along +x, +y cranial
    side of the fork towards the ICA), with a siphon-like loop on the internal carotid.

    Numbers (lumen diameters from CT angiography):
    * common carotid (CCA) 6.8 mm, internal carotid (ICA) 4.9 mm distal to the bulb, external carotid
      (ECA) 4.3 mm, bifurcation angle 36-49 deg (<= 40 y / > 40 y): "Imaging-anatomic measurements of
      carotid artery bifurcation", West Indian Med J 2015 (64-slice CTA, 92 subjects).
    * ICA 4.67 mm below the skull base and 4.53 mm at its first intracranial segment: Baz et al.,
      Medicina 2021;57(8):832 (CTA, 70 patients).
    * Our choices (no source): 45 deg total angle, split 20 deg ICA / 25 deg ECA; the carotid bulb is
      not modelled (a 7.6 mm bulb would be a local dilation); the siphon is a C-shaped 180 deg loop of
      6 mm centreline radius out of the plane, with a 2.3 mm lumen radius (kappa a = 0.38), standing
      for the cavernous segment.
    """
    cca_r, ica_r, eca_r = 3.4e-3, 2.45e-3, 2.15e-3
    fork = np.array([0.045, 0.0, 0.0])
    cca = Branch("common_carotid", _line([-back, 0, 0], [1, 0, 0], fork[0] + back), cca_r)
    z = np.array([0.0, 0.0, 1.0])
    ica_dir = _rotate([1.0, 0.0, 0.0], z, math.radians(20.0))
    eca_dir = _rotate([1.0, 0.0, 0.0], z, -math.radians(25.0))
    cervical = _line(fork, ica_dir, 0.05, 30)
    bend = _arc(cervical[-1], ica_dir, [0.0, 0.0, 1.0], 0.008, math.radians(70.0))   # towards the skull base
    petrous = _line(bend[-1], _end_tangent(bend), 0.015, 10)
    siphon = _arc(petrous[-1], _end_tangent(petrous), -ica_dir + 0.3 * z, 0.006, math.pi, 90)
    tail = _line(siphon[-1], _end_tangent(siphon), 0.012, 10)
    ica_pts = _polyline(cervical, bend, petrous, siphon, tail)
    s = arc_length(ica_pts)
    s_siphon = s[len(cervical) + len(bend) + len(petrous) - 3]
    ica_radius = np.interp(s, [0.0, s_siphon, s[-1]], [ica_r, 2.3e-3, 2.3e-3])
    ica = Branch("internal_carotid", ica_pts, ica_radius)
    eca = Branch("external_carotid", _line(fork, eca_dir, 0.05, 30), eca_r)
    return [cca, ica, eca]


def carotid_siphon(tortuosity: float = 1.0, back: float = 0.005):
    """Procedural internal carotid artery with a tortuous siphon, from the cervical segment (insertion at the
    origin along +x) to the terminal ICA: the kind of bends our gentle builders never have.

    Segments (Bouthillier's C1-C7 naming): cervical, straight 40 mm; petrous, a 90 deg bend up (8 mm centreline
    radius), 10 mm vertical, a 90 deg bend forward-medial (6 mm), 15 mm horizontal; cavernous, the posterior
    genu (90 deg up, 5 mm / ``tortuosity``), 8 mm, the anterior genu (a 180 deg C-turn backwards, 3.5 mm /
    ``tortuosity``, out of the petrous plane); supraclinoid, rising 45 deg (5 mm) then 10 mm. Lumen radius
    2.45 mm cervical (ICA diameter 4.9 mm, West Indian Med J 2015, CTA of 92 subjects) narrowing to 2.2 mm
    petrous, 1.9 mm cavernous and 1.7 mm supraclinoid (our choice, within the 3.2-3.8 mm C6-C7 diameters
    reported in CTA series). The genu
    radii are our choice for a tortuous siphon: at ``tortuosity = 1`` the anterior genu has kappa a = 0.54
    (lumen radius over bend radius); ``tortuosity`` up to 1.25 tightens both genua (kappa a = 0.68; beyond, the
    limbs of the C-turn come closer than a blobby wall can separate). Returns one branch."""
    if not (isinstance(tortuosity, (int, float)) and 0.5 <= tortuosity <= 1.25):
        raise ValueError(f"tortuosity: must be in [0.5, 1.25] (got {tortuosity!r})")
    x, y, z = np.eye(3)
    cervical = _line([-back, 0, 0], x, 0.04 + back, 30)
    petrous_up = _arc(cervical[-1], x, z, 0.008, math.pi / 2, 40)
    vertical = _line(petrous_up[-1], _end_tangent(petrous_up), 0.010, 10)
    forward = _rotate(x, z, math.radians(30.0))                  # forward and medial
    petrous_turn = _arc(vertical[-1], _end_tangent(vertical), forward, 0.006, math.pi / 2, 40)
    horizontal = _line(petrous_turn[-1], _end_tangent(petrous_turn), 0.015, 12)
    posterior = _arc(horizontal[-1], _end_tangent(horizontal), z, 0.005 / tortuosity, math.pi / 2, 40)
    cavernous = _line(posterior[-1], _end_tangent(posterior), 0.008, 8)
    back_out = -_end_tangent(horizontal) + 0.5 * np.cross(_end_tangent(cavernous), _end_tangent(horizontal))
    anterior = _arc(cavernous[-1], _end_tangent(cavernous), back_out, 0.0035 / tortuosity, math.pi, 80)
    rise = _arc(anterior[-1], _end_tangent(anterior), z, 0.005, math.pi / 4, 20)     # up, clear of the petrous
    supraclinoid = _line(rise[-1], _end_tangent(rise), 0.010, 10)
    pieces = (cervical, petrous_up, vertical, petrous_turn, horizontal, posterior, cavernous, anterior, rise,
              supraclinoid)
    pts = _polyline(*pieces)
    s = arc_length(pts)
    ends = np.cumsum([len(p) - 1 for p in pieces])               # index where each piece ends in pts
    knots = [0.0, s[ends[0]], s[ends[4]], s[ends[6]], s[-1]]     # cervical, petrous, cavernous, terminal
    radius = np.interp(s, knots, [2.45e-3, 2.45e-3, 2.2e-3, 1.9e-3, 1.7e-3])
    return [Branch("internal_carotid", pts, radius)]


#: Aortic arch type by the height of the arch top above the brachiocephalic-trunk origin, in left
#: common carotid diameters: type I < 1, type II 1-2, type III > 2 (the classification used in carotid
#: stenting; see Tayal et al., J Cardiol Curr Res 2016;6(1):00191).
ARCH_DROP = {"I": 0.5, "II": 1.5, "III": 2.5}


def aortic_arch(arch_type: str = "II", back: float = 0.01):
    """Aortic arch with brachiocephalic trunk (BCT), left common carotid (LCCA) and left subclavian (LSA),
    for a catheter climbing the descending aorta (femoral access): insertion at the origin along +z, the
    arch turning over towards +x in the x-z plane, the ascending aorta coming down at x = 2R.

    Numbers: ascending aorta 34.6 mm; ostia of BCT 12.5 mm, LCCA 8.3 mm, LSA 10.4 mm; gaps between ostia
    BCT-LCCA 4.4 mm, LCCA-LSA 6.4 mm (CTA of 217 normal arches, Yan Y. et al., 2017, in Chinese: "aortic
    arch morphology for endovascular treatment"); the aorta narrows by 24.8 % over 200 mm, 31.8 ->
    23.9 mm, and the take-off angles are BCT 45 deg, LCCA 26 deg, LSA 29 deg (CT of 118 patients,
    "Aortic arch mapping by computed tomography for actual anatomic studies in times of emerging
    endovascular therapies"). The arch type sets the height of the arch top above the BCT origin
    (:data:`ARCH_DROP`, in LCCA diameters). Our choices (no source): a 30 mm centreline radius of the
    arch; straight 80 mm branches; take-off angles read as the tilt of each branch from the vertical
    towards the ascending side; BCT and LSA also lean 30 deg towards the patient's right (-y) and left
    (+y), as they head for the right and left arm.
    """
    if arch_type not in ARCH_DROP:
        raise ValueError(f"vessel.arch_type: must be one of {', '.join(ARCH_DROP)} (got {arch_type!r})")
    R, lcca_d, rise = 0.03, 8.3e-3, 0.06
    desc = _line([0, 0, -back], [0, 0, 1], rise + back, 30)
    arch = _arc(desc[-1], [0, 0, 1], [1, 0, 0], R, math.pi, 120)
    asc = _line(arch[-1], [0, 0, -1], 0.05, 20)
    pts = _polyline(desc, arch, asc)
    s = arc_length(pts)
    aorta = Branch("aorta", pts, np.interp(s, [0.0, s[-1]], [0.5 * 23.9e-3, 0.5 * 31.8e-3]))
    centre = np.array([R, 0.0, rise])
    # angle from the arch top towards the ascending side; the BCT origin sits ARCH_DROP LCCA diameters
    # below the top
    phi = math.acos(1.0 - ARCH_DROP[arch_type] * lcca_d / R)
    out = [aorta]
    prev_r = None
    for name, diam, takeoff, gap, lateral in (("brachiocephalic", 12.5e-3, 45.0, 0.0, -30.0),
                                              ("left_common_carotid", 8.3e-3, 26.0, 4.4e-3, 0.0),
                                              ("left_subclavian", 10.4e-3, 29.0, 6.4e-3, 30.0)):
        if prev_r is not None:
            phi -= (prev_r + gap + 0.5 * diam) / R
        prev_r = 0.5 * diam
        origin = centre + R * np.array([math.sin(phi), 0.0, math.cos(phi)])
        tilt, side = math.radians(takeoff), math.radians(lateral)
        direction = np.array([math.sin(tilt), math.sin(side), math.cos(tilt) * math.cos(side)])
        out.append(Branch(name, _line(origin, direction, 0.08, 40), 0.5 * diam))
    return out


ANATOMY_BUILDERS = {"y_bifurcation": y_bifurcation, "carotid_bifurcation": carotid_bifurcation,
                    "aortic_arch": aortic_arch, "carotid_siphon": carotid_siphon}


def named_branches(name: str) -> list[Branch]:
    """The centrelines of a built-in anatomy by the name its blob set carries (``carotid_bifurcation``,
    ``y_bifurcation``, ``aortic_arch_II``, ...); [] for any other name. No fitting: cheap enough for labels."""
    if name in ANATOMY_BUILDERS:
        return ANATOMY_BUILDERS[name]()
    if name.startswith("aortic_arch_") and name[len("aortic_arch_"):] in ("I", "II", "III"):
        return aortic_arch(name[len("aortic_arch_"):])
    return []


def main(argv=None) -> int:
    """``python -m catheter_sim_ros.vessels build NAME [--arch-type II] -o FILE``: build, fit, check and save
    an anatomy as a blob file (one row per blob), so that scenes load it without fitting."""
    import argparse

    from .surfaces import save_blobs
    parser = argparse.ArgumentParser(prog="python -m catheter_sim_ros.vessels", description=main.__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build")
    b.add_argument("name", choices=sorted(ANATOMY_BUILDERS))
    b.add_argument("--arch-type", default="II", choices=sorted(ARCH_DROP))
    b.add_argument("-o", "--output", required=True)
    args = parser.parse_args(argv)
    kw = {"arch_type": args.arch_type} if args.name == "aortic_arch" else {}
    branches = ANATOMY_BUILDERS[args.name](**kw)
    wall, report = vessel_tree(branches, name=args.name + (f"_{args.arch_type}" if kw else ""))
    print(f"{wall.n_blobs} blobs fitted to {report.points} wall points in {report.seconds:.1f} s "
          f"({report.iterations} iterations): distance to the wall mean {report.mean_error:.2e}, max "
          f"{report.max_error:.2e} radii (before the fit {report.initial_mean_error:.2e} / "
          f"{report.initial_max_error:.2e})")
    for name, c in check_vessel(wall, branches).items():
        print(f"  {name:22s} wall radius within {100 * c['max_radius_error']:.2f} % of nominal over "
              f"{c['samples']} samples; centreline inside: {c['inside']}")
    save_blobs(wall, args.output)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
