"""Implicit vessel walls: the blobby model (thesis §4.3, §5.2.1).

``zeta(r) = S - sum_j rho_j Psi(|r - sigma_j|^2 / rho_j^2)`` (4.29) with the squared Cauchy profile
``Psi(x) = (1 + x/5)^-2`` (4.27). ``zeta < 0`` inside the lumen, ``> 0`` in the wall. Gradient (4.30),
Hessian (5.32), Taubin distance ``phi = zeta / |grad zeta|`` (5.14) and normal
``w = -grad zeta / |grad zeta|`` (4.31) are closed-form and vectorised over query points.

Neighbour culling. Each blob's term decreases monotonically with distance, and beyond
``d = rho * c`` it is at most ``rho Psi(c^2)``. A :class:`BlobSurface` built with
``truncation_tolerance = t`` gives each blob j its own cut-off radius ``r_j`` with
``n * rho_j Psi(r_j^2 / rho_j^2) <= t * S`` (so ``r_j`` grows as ``rho_j^1.25``; the neighbour search
uses the largest). With ``truncation_blobs=None`` n is the blob count and the culled blobs change
zeta by at most ``t * S`` anywhere (a guarantee, but the cut-offs then grow with the set). The
default n = 64 assumes the culled tail is worth at most 64 blobs at their cut-offs, true for vessel
skeletons since the terms fall as d^-4; ``python -m bench run contact_query`` measures the actual
error on a 2,500-blob vessel. The gradient and Hessian terms decay faster (``~d^-5``, ``~d^-6``).
Below ``dense_below`` blobs every pair is evaluated.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from . import _kernels
from .polylines import arc_length, polyline_at

__all__ = ["BlobSurface", "WallSample", "cauchy_profile", "ray_distance", "ray_landing", "RayLanding", "sphere",
           "tube_from_centerline",
           "straight_tube", "curved_tube", "curved_tube_centerline", "helix_tube", "helix_centerline",
           "threshold_for_radius",
           "isosurface", "save_blobs", "load_blobs", "vessel_from_centerline",
           "load_centerline_csv", "save_centerline_csv"]


def cauchy_profile(x: np.ndarray):
    """Psi(x), psi = dPsi/dx and dpsi/dx of the squared Cauchy profile (4.27), (4.28), (5.33)."""
    x5 = x + 5.0
    inv = 1.0 / x5
    inv2 = inv * inv
    Psi = 25.0 * inv2
    psi = -50.0 * inv2 * inv
    dpsi = 150.0 * inv2 * inv2
    return Psi, psi, dpsi


@dataclass
class WallSample:
    """Field values at M query points: zeta (M,), gradient (M, 3), Hessian (M, 3, 3) or None."""

    zeta: np.ndarray
    gradient: np.ndarray
    hessian: np.ndarray | None

    @property
    def grad_norm(self) -> np.ndarray:
        return np.sqrt(np.einsum("mi,mi->m", self.gradient, self.gradient))

    @property
    def distance(self) -> np.ndarray:
        """Taubin signed distance, (5.14); positive outside the lumen (penetration)."""
        return self.zeta / self.grad_norm

    @property
    def normal(self) -> np.ndarray:
        """w (4.31): unit vector pointing into the lumen."""
        return -self.gradient / self.grad_norm[:, None]


#: Most Newton iterations of the iterative signed distance (4.33), which stops where every point has landed:
#: quadratic from the Taubin start, three reach rounding for a point within a blob width of the wall, and a point
#: several widths off takes more (seven for a 0.28 mm catheter's centreline 0.34 mm inside the wall of a 0.5 mm
#: branch, where the Taubin start reads 0.14 mm).
DISTANCE_ITERATIONS = 16
#: The projection counts as on the wall where |zeta| there is below this fraction of the iso-level S ...
DISTANCE_LANDED = 1e-6
#: ... and the iterations stop once every point is below this one (rounding: Newton's last step is quadratic).
DISTANCE_CONVERGED = 1e-12
#: :func:`ray_distance` lets a ray go this many times the farthest a landing can be (the wall's padded box): the
#: overshoot of one Newton step where the field is flat along the ray (10 cm in a 2 mm carotid) must be
#: evaluated for the bracket to form; the field at 10^150 m, where an unbounded march went, overflows.
RAY_DISTANCE_REACH = 10.0
#: :meth:`BlobSurface.ray_pairs` gathers the blobs this many times the reach asked for, so that the Newton
#: evaluations of one tick, whose nodes move by far less than that, reuse one neighbour search.
RAY_PAIRS_MARGIN = 1.5


def ray_distance(wall: "BlobSurface", points: np.ndarray, sample: WallSample | None = None) -> np.ndarray:
    """The thesis' signed distance (4.32)-(4.34) of ``points`` (k, 3) m to ``wall``'s surface, (k,) m, positive
    in the wall: each point moved along its fixed normal w (4.31) until zeta vanishes, Newton on the offset from
    the Taubin estimate (5.14). ``sample``: the field already evaluated at ``points`` (saves one evaluation).

    Along a fixed normal there need not be a root (deep in the lumen between two blobs the normal runs along the
    axis): there, or where the projection lands on the other side, the Taubin estimate is kept. Newton is not
    bracketed, so a ray that passes the nearest wall could land on a farther one; a cap on the landing at four
    Taubin estimates was tried and dropped: it refused landings that the tube measure confirms (the real-anatomy
    C0009 run's deepest surface, 6.4 % of the radius uncapped and 5.8 % by the tube, read 22.9 % capped). Outside a wall
    the Taubin estimate reads more than the depth (5 / 13 / 27 % at 0.1 / 0.25 / 0.5 mm outside the carotid
    scene's 3.4 mm common carotid); this one reads the depth to a micrometre there."""
    sample = sample if sample is not None else wall.evaluate(points, hessian=False)
    # every landing lies within the wall's padded box; a Newton step may overshoot it before the bracket turns
    # the ray back, so the ray may go RAY_DISTANCE_REACH times as far: one that leaves that ball (Taubin steps
    # growing where the field is flat, far from every blob) has missed, instead of marching on to overflow
    lo, hi = wall.bounds()
    centre = 0.5 * (lo + hi)
    box = 0.5 * float(np.linalg.norm(hi - lo)) + float(np.max(np.linalg.norm(points - centre, axis=1), initial=0.0))
    landing = ray_landing(wall, points, sample, reach=RAY_DISTANCE_REACH * box)
    return np.where(landing.landed, landing.offset, sample.zeta / np.maximum(sample.grad_norm, 1e-300))


@dataclass
class RayLanding:
    """Where the rays of :func:`ray_landing` land (k points): ``offset`` (k,) m along the normal w (> 0 from a
    point in the wall), ``landed`` (k,) where zeta vanishes there on the side the point is on, ``gradient``
    (k, 3) grad zeta at the landing (at the last point tried where it did not land), ``below`` (k,) where the
    offset fell under the ``floor`` asked for and the search stopped there."""

    offset: np.ndarray
    landed: np.ndarray
    gradient: np.ndarray
    below: np.ndarray


def ray_landing(wall: "BlobSurface", points: np.ndarray, sample: WallSample, pairs: tuple | None = None,
                floor: np.ndarray | float | None = None, reach: float = np.inf,
                compiled: bool | None = None, start: np.ndarray | None = None) -> RayLanding:
    """Newton on the offset o of (4.33), ``zeta(r + o w) = 0``, from the Taubin estimate, for ``points`` (k, 3)
    with the field ``sample`` there: until every point has landed (|zeta| <= ``DISTANCE_CONVERGED`` S) or
    ``DISTANCE_ITERATIONS``. ``pairs``: (point, blob) candidates for balls of radius ``reach`` (m) round
    ``points`` (:meth:`BlobSurface.pairs_near`; the cached neighbour list of the caller's points is not touched
    then): a ray whose offset leaves the ball stops and has not landed. ``floor`` (k,) or scalar, m, above
    ``-reach``: a point in the lumen whose ray is still in the lumen below it, or leaves the ball on the lumen
    side, stops there (``below``): the contact law needs no more of a point that far from the wall. The march is
    one-sided: a Newton step away from the side the root is on (past a dip of the field) is replaced by a Taubin
    step from the projection, and once a ray has crossed the wall it is bracketed: a step that leaves the bracket
    is a bisection instead. ``compiled`` (with ``pairs``): the numba kernel :func:`._kernels.ray_march` (None:
    where numba is installed), or the NumPy loop below, its tested reference. ``start`` (k,) m: the offsets to
    start from (None: the Taubin estimate), on the side of the wall each point is on."""
    norm = np.maximum(sample.grad_norm, 1e-300)
    w = -sample.gradient / norm[:, None]
    o = sample.zeta / norm if start is None else np.array(start, dtype=float)
    k_points = o.shape[0]
    if pairs is not None and (compiled or (compiled is None and _kernels.AVAILABLE)):
        pi, bj = pairs
        ptr = np.searchsorted(pi, np.arange(k_points + 1))
        low = np.full(k_points, -np.inf) if floor is None else \
            np.ascontiguousarray(np.broadcast_to(np.asarray(floor, dtype=float), (k_points,)))
        o, end, grad, below = _kernels.ray_march(
            np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(w), o, ptr, np.ascontiguousarray(bj),
            wall.centers, wall.widths, wall._blob_taper2, wall._blob_cutoff2, wall.threshold, low, float(reach),
            DISTANCE_ITERATIONS, DISTANCE_CONVERGED)
        landed = (~below & (np.abs(end) <= DISTANCE_LANDED * wall.threshold) & np.isfinite(o)
                  & (np.sign(o) == np.sign(sample.zeta)))
        return RayLanding(o, landed, grad, below)
    end = sample.zeta.copy()                # zeta where each point's projection is now
    grad = sample.gradient.copy()
    below = np.zeros(k_points, dtype=bool)
    # the bracket: the last offset found on the point's own side of the wall (the point itself to begin with) and
    # the last one found on the other side (NaN until one is): once the ray has crossed the wall, a step that
    # leaves the bracket is a bisection instead (where the field is nearly flat along the ray a Newton step from
    # the near side overshoots by centimetres, and the next, from the far side, went on to overflow)
    near = np.zeros(k_points)
    far = np.full(k_points, np.nan)
    low = None if floor is None else np.broadcast_to(np.asarray(floor, dtype=float), (k_points,))
    active = np.arange(k_points)            # the points still moving (a ray that misses does not cost the rest)
    for k in range(DISTANCE_ITERATIONS + 1):                      # R_phi(o) = zeta(r + o w) (4.33)
        if reach < np.inf:
            away = np.abs(o[active]) > reach
            end[active[away]] = np.nan
            # a lumen point whose Newton step leaves the ball on the lumen side: the field is flat out there, the
            # wall farther still (as below the floor, which the ball holds)
            below[active[away & (o[active] < 0.0) & (sample.zeta[active] < 0.0) & (low is not None)]] = True
            active = active[~away]
            if active.size == 0:
                break
        moved = wall.evaluate(points[active] + o[active, None] * w[active], hessian=False,
                              pairs=None if pairs is None else select_pairs(pairs, active))
        end[active] = moved.zeta
        grad[active] = moved.gradient
        own_side = (moved.zeta < 0.0) == (sample.zeta[active] < 0.0)
        near[active[own_side]] = o[active[own_side]]
        far[active[~own_side]] = o[active[~own_side]]
        if k == DISTANCE_ITERATIONS:
            break
        slope = np.einsum("ki,ki->k", moved.gradient, w[active])                              # (4.34)
        # a flat field along the ray (beyond every blob's cut-off) ends a ray that has not crossed the wall, and
        # bisects the bracket of one that has
        newton = np.abs(slope) > 1e-300
        step = (np.abs(moved.zeta) > DISTANCE_CONVERGED * wall.threshold) & (newton | ~np.isnan(far[active]))
        delta = np.where(newton, -moved.zeta / np.where(newton, slope, 1.0), np.inf)
        # one-sided: a ray from the lumen only moves towards the wall (o falls) while it is in the lumen, one
        # from the wall only towards the lumen; where Newton's step points the other way (past a dip of the
        # field, across the lumen's axis) a Taubin step from the projection is taken instead
        wrong = step & (np.sign(delta) != np.sign(moved.zeta))
        if wrong.any():
            gn = np.maximum(np.sqrt(np.einsum("ki,ki->k", moved.gradient, moved.gradient)), 1e-300)
            delta[wrong] = (moved.zeta / gn)[wrong]
        if low is not None:
            # below the floor and still in the lumen, from a start in the lumen: the landing is farther still.
            # (From a start in the wall Newton's iterates may cross the floor on their way: no verdict there.)
            deep = step & (o[active] < low[active]) & (moved.zeta < 0.0) & (sample.zeta[active] < 0.0)
            below[active[deep]] = True
            step &= ~deep
        proposed = o[active] + delta
        lo, hi = np.fmin(near[active], far[active]), np.fmax(near[active], far[active])
        outside = ~np.isnan(far[active]) & ~((proposed > lo) & (proposed < hi))
        proposed[outside] = 0.5 * (near[active] + far[active])[outside]
        o[active[step]] = proposed[step]
        active = active[step]
        if active.size == 0:
            break
    landed = (~below & (np.abs(end) <= DISTANCE_LANDED * wall.threshold) & np.isfinite(o)
              & (np.sign(o) == np.sign(sample.zeta)))
    if below.any():
        end[below] = np.nan
    return RayLanding(o, landed, grad, below)


class BlobSurface:
    """A blobby implicit surface.

    Args:
        centers: blob centres sigma_j, (m_b, 3) in metres.
        widths: blob widths rho_j, (m_b,) or a scalar, metres, > 0.
        threshold: iso-level S (metres, as zeta), > 0.
        truncation_tolerance: guaranteed bound on |zeta_culled - zeta| relative to S (see module doc).
        dense_below: evaluate all pairs when there are fewer blobs than this.
        name: label used in errors and markers.
    """

    def __init__(self, centers, widths, threshold: float, truncation_tolerance: float = 1e-3,
                 dense_below: int = 96, name: str = "vessel", truncation_blobs: int | None = 64):
        centers = np.atleast_2d(np.asarray(centers, dtype=float))
        if centers.ndim != 2 or centers.shape[1] != 3 or centers.shape[0] == 0:
            raise ValueError(f"{name}: blob centres must have shape (m_b, 3) with m_b >= 1 "
                             f"(got {centers.shape})")
        widths = np.broadcast_to(np.asarray(widths, dtype=float), (centers.shape[0],)).copy()
        if not (np.all(np.isfinite(centers)) and np.all(np.isfinite(widths)) and np.all(widths > 0)):
            raise ValueError(f"{name}: blob centres must be finite and widths finite and > 0")
        if not (np.isfinite(threshold) and threshold > 0):
            raise ValueError(f"{name}: threshold S must be > 0 (got {threshold!r})")
        if not (0 < truncation_tolerance < 1):
            raise ValueError(f"{name}: truncation_tolerance must be in (0, 1) (got {truncation_tolerance!r})")
        self.name = name
        self.centers = np.ascontiguousarray(centers)
        self.widths = widths
        self.threshold = float(threshold)
        self.truncation_tolerance = float(truncation_tolerance)
        self.dense = centers.shape[0] < dense_below
        # Cut-off per blob j: rho_j Psi(r^2/rho_j^2) * n <= tol * S, with n = m_b (a guarantee) or
        # n = truncation_blobs, the number of culled blobs assumed to sit at their cut-offs: beyond
        # it the terms fall as d^-4, so a tube skeleton's tail is worth a few blobs per crossing of
        # the query sphere (the contact_query bench measures the error).
        m_b = centers.shape[0]
        n_tail = m_b if truncation_blobs is None else min(int(truncation_blobs), m_b)
        self.truncation_guaranteed = n_tail == m_b
        tau = truncation_tolerance * self.threshold / n_tail
        # Per blob: rho Psi(r^2/rho^2) <= tau  <=>  (1 + x/5)^2 >= rho / tau. A narrow blob's term
        # falls below tau much closer in (the cut-off grows as rho^1.25), so anatomy with a wide
        # range of widths (a trunk and its small branches) carries far fewer pairs than with one
        # cut-off set by the widest blob. Terms are cut beyond taper_start by a C2 window that
        # reaches 0 at the blob's cut-off radius, 15 % further out (see evaluate).
        ratio = widths / tau
        x_cut = 5.0 * (np.sqrt(np.maximum(ratio, 1.0)) - 1.0)
        blob_taper = widths * np.sqrt(x_cut)
        self._blob_taper2 = blob_taper ** 2
        self._blob_cutoff2 = (1.15 * blob_taper) ** 2
        self.taper_start = float(blob_taper.max())      # of the widest blob
        self.cutoff = 1.15 * self.taper_start           # the neighbour search radius
        self.truncation_bound = truncation_tolerance * self.threshold
        self._tree = None if self.dense else cKDTree(centers)
        self._centers_t = np.ascontiguousarray(centers.T)
        self._cache_points = None
        self._cache_pairs = None
        self._margin = 0.1 * self.cutoff
        self._reach_cache = None            # (points, reach, pairs) of ray_pairs

    @property
    def n_blobs(self) -> int:
        return self.centers.shape[0]

    # -- neighbour lists ---------------------------------------------------------------------------
    def _pairs(self, points: np.ndarray):
        """Candidate (point index, blob index) pairs: every blob within ``cutoff`` of each point,
        from a Verlet-style cache built with a margin and rebuilt when a point has moved more than
        the margin. Blob indices ascend per point, so after :meth:`evaluate` drops the candidates
        beyond ``cutoff`` the sums run over the same blobs in the same order whatever the cache
        history: results are bit-for-bit reproducible (``catheter_log verify`` relies on it)."""
        if self._cache_points is not None and self._cache_points.shape == points.shape:
            moved = np.max(np.sum((points - self._cache_points) ** 2, axis=1))
            if moved < self._margin ** 2:
                return self._cache_pairs
        pi, bj = ball_pairs(self._tree, points, self.cutoff + self._margin)
        self._cache_points = points.copy()
        self._cache_pairs = (pi, bj)
        return self._cache_pairs

    # -- evaluation ---------------------------------------------------------------------------------
    def evaluate(self, points: np.ndarray, hessian=True, compiled: bool | None = None,
                 pairs: tuple | None = None) -> WallSample:
        """zeta, grad zeta and the Hessian at ``points`` (M, 3). ``hessian`` is a bool, a boolean
        mask (M,) of the points that need it, or a function ``(zeta, grad) -> mask`` (the others get
        zeros): the contact law needs it only where the activation is not negligible. ``compiled``: sum the
        culled pairs with the numba kernel of :mod:`._kernels` (None: where numba is installed; it computes
        every Hessian and zeroes the rows not asked for) or with the NumPy code below, its tested reference.
        ``pairs``: candidate (point, blob) pairs to use instead of the cached neighbour list (:meth:`pairs_near`:
        the search between the contact nodes, which must not evict the nodes' list), point-major with blobs
        ascending; a superset of the blobs within the cut-off gives the same result."""
        points = np.asarray(points, dtype=float)
        M = points.shape[0]
        mask = None
        want = hessian
        if self.dense:
            d = points[:, None, :] - self.centers[None, :, :]          # (M, m_b, 3)
            rho = self.widths[None, :]
            x = np.einsum("mbi,mbi->mb", d, d) / (rho * rho)
            Psi, psi, dpsi = cauchy_profile(x)
            zeta = self.threshold - np.sum(rho * Psi, axis=1)
            c1 = 2.0 * psi / rho                                          # (M, m_b)
            grad = -(c1[:, None, :] @ d)[:, 0, :]
            mask, hessian = _hessian_mask(want, zeta, grad)
            H = None
            if hessian:
                rows = slice(None) if mask is None else mask
                c2 = 4.0 * dpsi[rows] / rho ** 3
                Hr = -(np.swapaxes(c2[..., None] * d[rows], 1, 2) @ d[rows])
                Hr -= np.sum(c1[rows], axis=1)[:, None, None] * np.eye(3)
                H = Hr if mask is None else np.zeros((M, 3, 3))
                if mask is not None:
                    H[mask] = Hr
            elif mask is not None:
                H = np.zeros((M, 3, 3))
            return WallSample(zeta, grad, H)
        if pairs is not None:
            pi, bj = pairs
        else:
            pi, bj = self._pairs(points)
        if compiled or (compiled is None and _kernels.AVAILABLE):
            zeta, grad, H = _kernels.blob_field(np.ascontiguousarray(points), pi, bj, self.centers, self.widths,
                                                self._blob_taper2, self._blob_cutoff2, self.threshold)
            mask, hessian = _hessian_mask(want, zeta, grad)
            if not hessian and mask is None:
                H = None
            elif mask is not None:
                H[~mask] = 0.0
            return WallSample(zeta, grad, H)
        # Pair arrays are laid out component-major, (3, P), with take() gathers: per-component
        # contiguous rows make the products and the segment sums several times faster than (P, 3).
        d = points.T.take(pi, axis=1)
        d -= self._centers_t.take(bj, axis=1)
        r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        # only pairs inside each blob's own cut-off: the margin's extra blobs would make zeta history-dependent
        keep = np.flatnonzero(r2 < self._blob_cutoff2.take(bj))
        bj = bj.take(keep)
        pi, d, r2 = pi.take(keep), d.take(keep, axis=1), r2.take(keep)
        rho = self.widths.take(bj)
        x = r2 / (rho * rho)
        Psi, psi, dpsi = cauchy_profile(x)
        # Each culled term g(t) = rho Psi(t / rho^2) w(t), t = r^2, with a C2 window w that falls from 1
        # at taper_start to 0 at the cut-off, so zeta stays twice differentiable where a blob crosses
        # the cut-off (a hard cut made finite-difference Jacobians and Newton see jumps).
        # grad g = 2 g'(t) d, hess g = 2 g' I + 4 g'' d d^T.
        f = rho * Psi
        g1 = psi / rho
        g2 = dpsi / (rho * rho * rho)
        taper2 = self._blob_taper2.take(bj)
        tail = np.flatnonzero(r2 > taper2)     # most pairs are inside the taper: w = 1
        if tail.size:
            bt = bj.take(tail)
            w, dw, d2w = _cutoff_window(r2.take(tail), taper2.take(tail), self._blob_cutoff2.take(bt))
            ft, g1t = f.take(tail), g1.take(tail)
            f[tail] = ft * w
            g2[tail] = g2.take(tail) * w + 2.0 * g1t * dw + ft * d2w
            g1[tail] = g1t * w + ft * dw
        c1 = 2.0 * g1
        cols = np.empty((4, pi.size))
        cols[0] = f
        np.multiply(c1, d, out=cols[1:])
        starts = _run_starts(pi)
        sums = _segment_sums(pi, M, cols, starts)
        zeta = self.threshold - sums[0]
        grad = -sums[1:4].T
        mask, hessian = _hessian_mask(want, zeta, grad)
        H = None
        if hessian:
            if mask is None:
                ps, ds, c2, c1s, st = pi, d, 4.0 * g2, c1, starts
            else:
                sel = np.flatnonzero(mask.take(pi))
                ps, ds, c2, c1s = pi.take(sel), d.take(sel, axis=1), 4.0 * g2.take(sel), c1.take(sel)
                st = _run_starts(ps)
            cd = c2 * ds
            outer = np.empty((7, ps.size))
            np.multiply(cd, ds, out=outer[0:3])
            np.multiply(cd[0], ds[1:3], out=outer[3:5])
            np.multiply(cd[1], ds[2], out=outer[5])
            outer[6] = c1s
            hs = _segment_sums(ps, M, outer, st)
            H = np.empty((M, 3, 3))
            for row, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):    # symmetric
                H[:, i, j] = H[:, j, i] = -hs[row]
            H -= hs[6][:, None, None] * np.eye(3)
        elif mask is not None:
            H = np.zeros((M, 3, 3))
        return WallSample(zeta, grad, H)

    def ray_pairs(self, points: np.ndarray, reach: float):
        """:meth:`pairs_near` for balls of radius ``reach`` (m) round ``points`` (M, 3), from a Verlet cache of its
        own (not the nodes' list of :meth:`evaluate`): kept while every point has moved less than the reach it
        was built with minus ``reach``; built with ``RAY_PAIRS_MARGIN`` times ``reach`` more. A superset of the
        blobs within the cut-off gives the same field bit for bit, so the cache history does not show."""
        points = np.asarray(points, dtype=float)
        cache = self._reach_cache
        if cache is not None and cache[0].shape == points.shape and cache[1] >= reach:
            moved = np.sqrt(np.max(np.sum((points - cache[0]) ** 2, axis=1))) if points.size else 0.0
            if moved + reach <= cache[1]:
                return cache[2]
        built = RAY_PAIRS_MARGIN * reach
        pairs = self.pairs_near(points, built)
        self._reach_cache = (points.copy(), built, pairs)
        return pairs

    def pairs_near(self, centers: np.ndarray, reach: float):
        """(ball, blob) pairs for balls of radius ``reach`` (m) around ``centers`` (B, 3): every blob that can
        act on a point of a ball, point-major with blobs ascending (for ``pairs`` of :meth:`evaluate` after
        :func:`select_pairs`); all blobs for a set of fewer than ``ALL_PAIRS_BELOW``."""
        centers = np.asarray(centers, dtype=float)
        if self.dense or self.n_blobs < ALL_PAIRS_BELOW:
            B = centers.shape[0]
            return np.repeat(np.arange(B), self.n_blobs), np.tile(np.arange(self.n_blobs), B)
        return ball_pairs(self._tree, centers, self.cutoff + reach)

    def third_derivative_along(self, points: np.ndarray, vectors: np.ndarray,
                               pairs: tuple | None = None) -> np.ndarray:
        """``sum_k d^3 zeta / dx_i dx_j dx_k v_k`` at ``points`` (M, 3) for ``vectors`` v (M, 3): (M, 3, 3),
        symmetric. For the Hessian of the Taubin distance, which the contact point between nodes needs
        (``contact.closest_point``); NumPy over the culled pairs (a few points per call), ``pairs`` as for
        :meth:`evaluate`. A term g(t), t = r^2, of zeta with t-derivatives g2, g3 contributes
        ``-(8 g3 (d.v) d d^T + 4 g2 ((d.v) I + v d^T + d v^T))``."""
        points = np.asarray(points, dtype=float)
        M = points.shape[0]
        if pairs is not None:
            pi, bj = pairs
        elif self.dense:
            pi = np.repeat(np.arange(M), self.n_blobs)
            bj = np.tile(np.arange(self.n_blobs), M)
        else:
            pi, bj = ball_pairs(self._tree, points, self.cutoff)
        d = points[pi] - self.centers[bj]
        r2 = np.einsum("pi,pi->p", d, d)
        if not self.dense:
            keep = r2 < self._blob_cutoff2[bj]
            pi, bj, d, r2 = pi[keep], bj[keep], d[keep], r2[keep]
        rho = self.widths[bj]
        inv = 1.0 / (r2 / (rho * rho) + 5.0)
        g0 = rho * 25.0 * inv ** 2
        g1 = -50.0 * inv ** 3 / rho
        g2 = 150.0 * inv ** 4 / rho ** 3
        g3 = -600.0 * inv ** 5 / rho ** 5
        if not self.dense:
            a, b = self._blob_taper2[bj], self._blob_cutoff2[bj]
            tail = r2 > a
            if np.any(tail):          # the C2 window of evaluate, to third order
                w, w1, w2, w3 = _cutoff_window(r2[tail], a[tail], b[tail], third=True)
                f, f1, f2, f3 = g0[tail], g1[tail], g2[tail], g3[tail]
                g3[tail] = f3 * w + 3.0 * f2 * w1 + 3.0 * f1 * w2 + f * w3
                g2[tail] = f2 * w + 2.0 * f1 * w1 + f * w2
        v = np.asarray(vectors, dtype=float)
        dv = np.einsum("pi,pi->p", d, v[pi])
        A = 8.0 * g3 * dv
        cols = np.empty((10, pi.size))
        cols[0], cols[1], cols[2] = A * d[:, 0] * d[:, 0], A * d[:, 1] * d[:, 1], A * d[:, 2] * d[:, 2]
        cols[3], cols[4], cols[5] = A * d[:, 0] * d[:, 1], A * d[:, 0] * d[:, 2], A * d[:, 1] * d[:, 2]
        cols[6] = 4.0 * g2 * dv
        cols[7:10] = (4.0 * g2)[None, :] * d.T
        sums = _segment_sums(pi, M, cols)
        out = np.empty((M, 3, 3))
        for row, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            out[:, i, j] = out[:, j, i] = sums[row]
        out += sums[6][:, None, None] * np.eye(3)
        cd = sums[7:10].T                                   # sum of 4 g2 d per point
        out += v[:, :, None] * cd[:, None, :] + cd[:, :, None] * v[:, None, :]
        return -out

    def zeta(self, points: np.ndarray) -> np.ndarray:
        return self.evaluate(np.atleast_2d(points), hessian=False).zeta

    def zeta_exact(self, points: np.ndarray) -> np.ndarray:
        """zeta summed over every blob (no culling), in chunks; for checks of the truncation."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.empty(points.shape[0])
        for start in range(0, points.shape[0], 256):
            p = points[start:start + 256]
            d2 = np.sum((p[:, None, :] - self.centers[None]) ** 2, axis=2)
            out[start:start + 256] = self.threshold - np.sum(
                self.widths * cauchy_profile(d2 / self.widths ** 2)[0], axis=1)
        return out

    def bounds(self, pad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box around the blob centres, padded by the largest blob reach + ``pad``."""
        reach = float(self.widths.max()) * 8.0 + pad
        return self.centers.min(axis=0) - reach, self.centers.max(axis=0) + reach


#: :meth:`BlobSurface.pairs_near` lists every blob for each ball below this many blobs: the kernels skip the
#: blobs beyond their cut-off at once, and the tree search for a few balls costs more (~0.15 ms) than that.
ALL_PAIRS_BELOW = 512


def select_pairs(pairs: tuple, rows: np.ndarray):
    """The pairs of ``pairs`` (point, blob) whose point is in ``rows`` (ascending), renumbered 0..len(rows)-1."""
    pi, bj = pairs
    if pi.size == 0:
        return pi, bj
    place = np.full(int(pi.max()) + 1, -1, dtype=np.intp)
    rows = rows[rows < place.size]
    place[rows] = np.arange(rows.size)
    new = place[pi]
    keep = new >= 0
    return new[keep], bj[keep]


def ball_pairs(tree: cKDTree, points: np.ndarray, radius: float):
    """(point index, blob index) pairs within ``radius``, point-major with blob indices ascending.

    A dual-tree search (a small tree over the query points against the blob tree) returns the pairs
    as arrays; it is about 2.5x faster than per-point ball queries, whose Python lists dominate."""
    points = np.asarray(points, dtype=float)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    found = cKDTree(points).sparse_distance_matrix(tree, radius, output_type="ndarray")
    n = tree.n
    key = found["i"].astype(np.int64) * n + found["j"]
    key.sort()                       # the search's own order depends on the trees, not on the indices
    return (key // n).astype(np.intp), (key % n).astype(np.intp)


def _segment_sums(index: np.ndarray, count: int, values: np.ndarray, starts=None) -> np.ndarray:
    """Sums of the columns of ``values`` (k, P) per ``index`` (P,), which must be sorted: (k, count),
    zero columns for indices that do not occur. One pass for all rows (cheaper than a bincount per
    row). ``starts`` (the first position of each run of ``index``) may be passed when known."""
    out = np.zeros((values.shape[0], count))
    if index.size:
        if starts is None:
            starts = _run_starts(index)
        out[:, index.take(starts)] = np.add.reduceat(values, starts, axis=1)
    return out


def _run_starts(index: np.ndarray) -> np.ndarray:
    """Positions where a sorted index array changes value (the first is 0)."""
    if index.size == 0:
        return np.zeros(0, dtype=np.intp)
    change = np.empty(index.size, dtype=bool)
    change[0] = True
    np.not_equal(index[1:], index[:-1], out=change[1:])
    return np.flatnonzero(change)


def _cutoff_window(t, a, b, third: bool = False):
    """w(t) = 1 - smootherstep((t - a) / (b - a)) and its first two t-derivatives (with ``third``, the third
    as well, which ``BlobSurface.third_derivative_along`` needs): 1 below ``a``, 0 at ``b``, C2 across both."""
    span = b - a
    u = np.clip((t - a) / span, 0.0, 1.0)
    w = 1.0 - u * u * u * (u * (6.0 * u - 15.0) + 10.0)
    dw = -30.0 * u * u * (u - 1.0) ** 2 / span
    d2w = -60.0 * u * (u - 1.0) * (2.0 * u - 1.0) / span ** 2
    if not third:
        return w, dw, d2w
    return w, dw, d2w, -60.0 * (6.0 * u * u - 6.0 * u + 1.0) / span ** 3


def _hessian_mask(want, zeta, grad):
    """(mask or None, any) from the ``hessian`` argument of :meth:`BlobSurface.evaluate`."""
    if want is True or want is False:
        return None, bool(want)
    mask = np.asarray(want(zeta, grad) if callable(want) else want, dtype=bool)
    return mask, bool(mask.any())


# -- builders -----------------------------------------------------------------------------------------

def sphere(center=(0.0, 0.0, 0.0), radius: float = 1.0) -> BlobSurface:
    """One blob of width R with S = R Psi(1) = R / 1.44, whose zero level set is the sphere of radius
    R exactly (thesis §5.6.1)."""
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"vessel.radius: must be > 0 (got {radius!r})")
    return BlobSurface(np.asarray(center, dtype=float)[None, :], radius, radius / 1.44, name="sphere")


def threshold_for_radius(radius: float, width: float, spacing: float) -> float:
    """S that puts the zero level set of an infinite straight row of blobs (width ``width``,
    spacing ``spacing``) at distance ``radius`` from the row, averaged over the two extreme
    positions along the row (on a blob and midway between two)."""
    j = np.arange(-2000, 2001) * spacing
    vals = []
    for offset in (0.0, 0.5 * spacing):
        x = (radius ** 2 + (j - offset) ** 2) / width ** 2
        vals.append(np.sum(width * cauchy_profile(x)[0]))
    return float(np.mean(vals))


def _resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    s = arc_length(points)
    n = max(int(np.ceil(s[-1] / spacing)), 1) + 1
    return polyline_at(s, points, np.linspace(0.0, s[-1], n))


def tube_from_centerline(centerline, radius: float, width: float | None = None,
                         spacing: float | None = None, name: str = "tube", **kw) -> BlobSurface:
    """Blobs along a polyline centreline (resampled at ``spacing``) with S chosen so that the wall
    lies at ``radius`` (see :func:`threshold_for_radius`). Defaults: width = radius / 5,
    spacing = radius / 2, which keep the wall ripple well below 1 % of the radius."""
    centerline = np.asarray(centerline, dtype=float)
    if centerline.ndim != 2 or centerline.shape[1] != 3 or centerline.shape[0] < 2:
        raise ValueError(f"{name}: centreline must have shape (n >= 2, 3) (got {centerline.shape})")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"{name}.radius: must be > 0 (got {radius!r})")
    width = radius / 5.0 if width is None else width
    spacing = radius / 2.0 if spacing is None else spacing
    centers = _resample_polyline(centerline, spacing)
    actual = np.linalg.norm(np.diff(centers, axis=0), axis=1).mean()
    S = threshold_for_radius(radius, width, actual)
    return BlobSurface(centers, width, S, name=name, **kw)


def _profile_factor(beta: np.ndarray, gamma: float) -> np.ndarray:
    """f(beta) = zeta-sum per unit radius of an infinite row of blobs of width beta a, spaced
    gamma beta a, seen from distance a (mean of on-blob and mid-gap positions)."""
    k = np.arange(-400, 401)[None, :]
    beta = np.asarray(beta, dtype=float)[:, None]
    vals = [beta[:, 0] * np.sum(cauchy_profile((1.0 + ((k - off) * gamma * beta) ** 2) / beta ** 2)[0], axis=1)
            for off in (0.0, 0.5)]
    return 0.5 * (vals[0] + vals[1])


def vessel_from_centerline(centerline, radii, width_ratio: float = 0.2, spacing_ratio: float = 2.5,
                           name: str = "vessel", **kw) -> BlobSurface:
    """Blobby vessel along a centreline with a radius profile (one radius per centreline point).

    Blobs are placed at an arc-length spacing of ``spacing_ratio`` blob widths. One threshold S
    serves the whole vessel: at the narrowest point the blob width is ``width_ratio`` times the
    radius, and every other blob's width is chosen (by inverting the infinite-row sum) so that the
    wall of a straight stretch lies at the local radius. Bends are not compensated (see the README:
    a blobby tube swells on the inside of bends with curvature x radius >~ 0.2).
    """
    pts = np.asarray(centerline, dtype=float)
    a = np.broadcast_to(np.asarray(radii, dtype=float), (pts.shape[0],)) if pts.ndim == 2 else None
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise ValueError(f"{name}: centreline must have shape (n >= 2, 3) (got {pts.shape})")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(a)) and np.all(a > 0)):
        raise ValueError(f"{name}: centreline points must be finite and radii finite and > 0")
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if np.any(seg <= 0):
        raise ValueError(f"{name}: consecutive centreline points must differ")
    betas = np.linspace(0.03, 1.0, 400)
    table = _profile_factor(betas, spacing_ratio)
    if not np.all(np.diff(table) > 0):
        raise ValueError(f"{name}: spacing_ratio {spacing_ratio} gives a non-monotone blob profile")
    S = float(a.min() * np.interp(width_ratio, betas, table))
    centers, widths = blob_row(pts, a, S, spacing_ratio, betas, table)
    return BlobSurface(centers, widths, S, name=name, **kw)


def blob_row(points: np.ndarray, radii: np.ndarray, S: float, spacing_ratio: float, betas, table):
    """Blob centres and widths marching along a centreline (points (n, 3), radii (n,)) at a spacing of
    ``spacing_ratio`` local widths, each width the straight-row inversion (``table`` =
    :func:`_profile_factor` over ``betas``) that puts the wall at the local radius for threshold S."""
    arc = arc_length(points)
    s_pos, widths = [0.0], []
    while True:
        r_here = float(np.interp(s_pos[-1], arc, radii))
        widths.append(float(np.interp(S / r_here, table, betas)) * r_here)
        nxt = s_pos[-1] + spacing_ratio * widths[-1]
        if nxt >= arc[-1]:
            break
        s_pos.append(nxt)
    if arc[-1] - s_pos[-1] > 0.25 * spacing_ratio * widths[-1]:
        s_pos.append(arc[-1])
        widths.append(float(np.interp(S / radii[-1], table, betas)) * radii[-1])
    s_pos = np.asarray(s_pos)
    centers = polyline_at(arc, points, s_pos)
    return centers, np.asarray(widths)


def _read_rows(path: str, what: str, columns: str, positive: str):
    """Numeric 4-column rows of a text table (comma or white-space separated; ``#`` comments; one
    non-numeric header line allowed first), checked finite with a positive last column.
    Returns the rows (n, 4) and the comment lines; errors name the file and the line."""
    try:
        with open(path, "r", encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError as exc:
        raise ValueError(f"{what} {path!r}: cannot be read ({exc.strerror or exc})") from None
    rows, comments = [], []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        if text.startswith("#"):
            comments.append((number, text[1:].strip()))
            continue
        fields = text.replace(",", " ").split()
        try:
            row = [float(f) for f in fields]
        except ValueError:
            if not rows and not any(ch.isdigit() for ch in text):
                continue                                   # a header row
            raise ValueError(f"{what} {path!r}, line {number}: non-numeric value in {text!r}") from None
        if len(row) != 4:
            raise ValueError(f"{what} {path!r}, line {number}: {len(row)} columns, expected 4 ({columns})")
        if not all(np.isfinite(row)) or row[3] <= 0:
            raise ValueError(f"{what} {path!r}, line {number}: values must be finite and the {positive} > 0")
        rows.append(row)
    return np.asarray(rows).reshape(-1, 4), comments


def load_centerline_csv(path):
    """Centreline + radius from a CSV file: rows ``x, y, z, radius`` (m), an optional header row.
    Errors name the file and the line."""
    path = str(path)
    data, _ = _read_rows(path, "centerline file", "x, y, z, radius", "radius")
    if data.shape[0] < 2:
        raise ValueError(f"centerline file {path!r}: needs at least two points (got {data.shape[0]})")
    return data[:, :3], data[:, 3]


def save_centerline_csv(path, points, radii) -> None:
    """Write ``x, y, z, radius`` rows with a header (the format :func:`load_centerline_csv` reads)."""
    points = np.asarray(points, dtype=float)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (points.shape[0],))
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("x,y,z,radius\n")
        for p, r in zip(points, radii):
            fh.write(",".join(repr(float(v)) for v in (*p, r)) + "\n")


def straight_tube(start=(0.0, 0.0, 0.0), direction=(1.0, 0.0, 0.0), length: float = 0.1,
                  radius: float = 2e-3, **kw) -> BlobSurface:
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    start = np.asarray(start, dtype=float)
    return tube_from_centerline(np.stack([start, start + length * d]), radius, name="straight_tube", **kw)


def curved_tube(radius: float = 2e-3, bend_radius: float = 0.02, bend_angle: float = np.pi / 2,
                lead_in: float = 0.02, lead_out: float = 0.06, back: float = 0.005,
                n_arc: int = 200, **kw) -> BlobSurface:
    """Straight lead-in along +x from ``x = -back``, a circular bend in the x-z plane (towards +z),
    then a straight lead-out. The insertion point of the built-in scenes is the origin."""
    if bend_radius <= radius:
        raise ValueError(f"vessel.bend_radius: must exceed the tube radius {radius} (got {bend_radius!r})")
    pts = curved_tube_centerline(bend_radius, bend_angle, lead_in, lead_out, back, n_arc)
    return tube_from_centerline(pts, radius, name="curved_tube", **kw)


def curved_tube_centerline(bend_radius: float = 0.02, bend_angle: float = np.pi / 2, lead_in: float = 0.02,
                           lead_out: float = 0.06, back: float = 0.005, n_arc: int = 200) -> np.ndarray:
    """Centreline (n, 3) of :func:`curved_tube`."""
    a = np.linspace(0.0, bend_angle, n_arc)
    arc = np.stack([lead_in + bend_radius * np.sin(a), np.zeros_like(a),
                    bend_radius * (1 - np.cos(a))], axis=1)
    end_dir = np.array([np.cos(bend_angle), 0.0, np.sin(bend_angle)])
    return np.vstack([[-back, 0.0, 0.0], arc, arc[-1] + lead_out * end_dir])


def helix_centerline(lead_in: float = 0.25, ramp: float = 0.1, helix_radius: float = 0.03,
                     pitch: float = 0.25, length: float = 0.8, back: float = 0.03,
                     n: int = 6000) -> np.ndarray:
    """Centreline of the helical tube (thesis §4.7.2, §5.6.2): straight along +x from ``x = -back``
    to ``x = lead_in``, then a helix about the x axis, ``(x, rho sin t, rho cos t)`` with
    ``t = 2 pi (x - lead_in) / pitch``, whose radius ``rho`` grows from 0 to ``helix_radius`` over
    ``ramp`` by a quintic smoothstep (tangent and curvature stay continuous). ``length`` is the arc
    length measured from the origin (the insertion point of the built-in scene)."""
    x = np.linspace(-back, lead_in + length, n)   # over-long in x; trimmed by arc length below
    u = np.clip((x - lead_in) / ramp, 0.0, 1.0)
    radial = helix_radius * u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
    theta = 2.0 * np.pi * np.maximum(x - lead_in, 0.0) / pitch
    pts = np.stack([x, radial * np.sin(theta), radial * np.cos(theta)], axis=1)
    s = arc_length(pts)
    s0 = np.interp(0.0, x, s)
    return pts[s - s0 <= length]


def helix_tube(tube_radius: float = 0.016, blob_width: float = 2e-3, threshold: float = 2e-5,
               helix_radius: float = 0.03, pitch: float = 0.25, lead_in: float = 0.25,
               ramp: float = 0.1, length: float = 0.8, back: float = 0.03, **kw) -> BlobSurface:
    """The thesis helical tube: blobs of width 2e-3 and S = 2e-5 along the centreline of
    :func:`helix_centerline`, spaced so that the wall lies at ``tube_radius`` (0.016 m).

    The thesis gives 45 blobs but not the centreline; with its width and threshold a 0.016 m wall
    needs a spacing of about 13.7 mm, so 45 blobs cover only 0.6 m, shorter than the fully inserted
    0.7 m rod of §5.6.2. We keep width, threshold, tube and helix radii and use as many blobs as the
    0.83 m centreline (0.8 m ahead of the insertion point, ``back`` = 0.03 m behind it) needs: 62."""
    from scipy.optimize import brentq
    spacing = brentq(lambda h: threshold_for_radius(tube_radius, blob_width, h) - threshold,
                     0.2 * tube_radius, 3.0 * tube_radius)
    line = helix_centerline(lead_in, ramp, helix_radius, pitch, length, back)
    centers = _resample_polyline(line, spacing)
    return BlobSurface(centers, blob_width, threshold, name="helix_tube", **kw)


# -- iso-surface extraction -------------------------------------------------------------------------

# Marching cubes. Corners are numbered by bits x + 2 y + 4 z; the 12 edges join corners that differ in one
# bit, listed lower corner first. The case table (which edges each triangle cuts, for each of the 256
# inside/outside patterns) is derived rather than typed in: on every cube face the cut edges are paired
# into segments, the segments of a cube close into loops, and each loop is fanned into triangles. A face
# with four cut edges (a saddle) is split so that its inside corners are kept apart; the rule reads only
# the face's own corners, so the two cubes that share a face cut it alike and the mesh is watertight.
_CORNERS = np.array([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])
_EDGES = np.array([(a, a | (1 << axis)) for axis in range(3) for a in range(8) if not a & (1 << axis)])
# faces as corner cycles (consecutive corners share an edge)
_FACES = [(0, 2, 6, 4), (1, 3, 7, 5), (0, 1, 5, 4), (2, 3, 7, 6), (0, 1, 3, 2), (4, 5, 7, 6)]


_EDGE_OF = {(int(a), int(b)): i for i, (a, b) in enumerate(_EDGES)}


def _edge_index(a: int, b: int) -> int:
    return _EDGE_OF[(min(a, b), max(a, b))]


def _marching_cubes_case(inside: int) -> list[tuple[int, int, int]]:
    """Triangles (as triples of edge indices) for the corner pattern ``inside`` (bit c set: corner c is
    inside, zeta < 0)."""
    ins = [(inside >> c) & 1 for c in range(8)]
    links: dict[int, list[int]] = {}
    for face in _FACES:
        edges = [_edge_index(face[k], face[(k + 1) % 4]) for k in range(4)]    # edge k: corners k, k+1
        cut = [k for k in range(4) if ins[face[k]] != ins[face[(k + 1) % 4]]]
        if len(cut) == 2:
            pairs = [(cut[0], cut[1])]
        elif len(cut) == 4:
            # saddle: pair the two cut edges around each inside corner (corner k lies on edges k-1, k)
            k0 = next(k for k in range(4) if ins[face[k]])
            pairs = [((k0 - 1) % 4, k0), ((k0 + 1) % 4, (k0 + 2) % 4)]
        else:
            pairs = []
        for i, j in pairs:
            links.setdefault(edges[i], []).append(edges[j])
            links.setdefault(edges[j], []).append(edges[i])
    triangles, seen = [], set()
    for start in sorted(links):
        if start in seen:
            continue
        loop, prev, cur = [start], None, start          # every cut edge has two neighbours: walk the loop
        seen.add(start)
        while True:
            nxt = links[cur][0] if links[cur][0] != prev else links[cur][1]
            if nxt == start:
                break
            loop.append(nxt)
            seen.add(nxt)
            prev, cur = cur, nxt
        triangles += [(loop[0], loop[k], loop[k + 1]) for k in range(1, len(loop) - 1)]
    return triangles


@functools.cache
def _mc_cases() -> tuple[np.ndarray, ...]:
    """The 256-case table, (triangles, 3) edge indices per case; built on first use, not at import."""
    return tuple(np.array(_marching_cubes_case(c), dtype=np.intp).reshape(-1, 3) for c in range(256))


def isosurface(wall: BlobSurface, lower=None, upper=None, spacing: float | None = None,
               max_points: int = 4_000_000):
    """Triangle mesh of the wall ``zeta = 0`` by marching cubes on a regular grid.

    Args:
        lower, upper: corners of the sampled box (m); default: the blob bounds.
        spacing: grid spacing (m); default: a quarter of the smallest blob width, enlarged when the
            grid would exceed ``max_points`` samples.

    Returns:
        vertices (V, 3) and triangles (T, 3) vertex indices, wound so that normals point out of the
        lumen (along grad zeta). Vertices are found by linear interpolation along grid edges and then
        projected onto zeta = 0 by two Newton steps along the gradient.
    """
    lo, hi = wall.bounds()
    lower = lo if lower is None else np.asarray(lower, dtype=float)
    upper = hi if upper is None else np.asarray(upper, dtype=float)
    if spacing is None:
        spacing = float(wall.widths.min()) / 4.0
    extent = upper - lower
    if not (np.all(np.isfinite(extent)) and np.all(extent > 0) and spacing > 0):
        raise ValueError(f"{wall.name}: isosurface box must have upper > lower and spacing > 0")
    n = np.maximum(np.ceil(extent / spacing).astype(int) + 1, 2)
    while np.prod(n.astype(float)) > max_points:
        spacing *= 1.25
        n = np.maximum(np.ceil(extent / spacing).astype(int) + 1, 2)
    axes = [lower[i] + spacing * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = np.concatenate([wall.evaluate(grid[i:i + 65536], hessian=False).zeta
                             for i in range(0, grid.shape[0], 65536)]).reshape(tuple(n))
    # cubes that the surface crosses
    nx, ny, nz = n
    corner_vals = np.stack([values[cx:nx - 1 + cx, cy:ny - 1 + cy, cz:nz - 1 + cz]
                            for cx, cy, cz in _CORNERS], axis=-1)          # (nx-1, ny-1, nz-1, 8)
    crossing = (corner_vals.min(axis=-1) < 0) & (corner_vals.max(axis=-1) >= 0)
    cubes = np.argwhere(crossing)
    if cubes.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    cv = corner_vals[crossing]                                               # (C, 8)
    case = ((cv < 0) * (1 << np.arange(8))).sum(axis=1)
    # cut points on all 12 edges, each interpolated from its lower corner to its upper one so that the
    # two cubes sharing an edge compute bitwise the same point (shared vertices are merged below)
    va, vb = cv[:, _EDGES[:, 0]], cv[:, _EDGES[:, 1]]                        # (C, 12)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(va != vb, va / (va - vb), 0.5)
    pa = cubes[:, None, :] + _CORNERS[_EDGES[:, 0]][None]                    # integer grid coordinates
    pb = cubes[:, None, :] + _CORNERS[_EDGES[:, 1]][None]
    cuts = lower + spacing * (pa + t[..., None] * (pb - pa))                 # (C, 12, 3)
    tri_pts = []
    for c in np.unique(case):
        table = _mc_cases()[c]
        if table.size:
            rows = np.flatnonzero(case == c)
            tri_pts.append(cuts[rows][:, table].reshape(-1, 3, 3))           # (rows x triangles, 3, 3)
    tris = np.concatenate(tri_pts)                                           # (T, 3, 3)
    # orient every triangle along grad zeta (out of the lumen)
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    keep = np.einsum("ti,ti->t", normal, normal) > 0
    tris, normal = tris[keep], normal[keep]
    grad = wall.evaluate(tris.mean(axis=1), hessian=False).gradient
    flip = np.einsum("ti,ti->t", normal, grad) < 0
    tris[flip] = tris[flip][:, ::-1]
    # shared vertices (cut points computed from the same edge are bitwise equal), then two Newton
    # steps along the gradient onto zeta = 0: linear interpolation alone is off by ~h^2 / (8 rho)
    verts, index = np.unique(tris.reshape(-1, 3), axis=0, return_inverse=True)
    for _ in range(2):
        s = wall.evaluate(verts, hessian=False)
        g2 = np.maximum(np.einsum("vi,vi->v", s.gradient, s.gradient), 1e-300)
        step = (s.zeta / g2)[:, None] * s.gradient
        verts = verts - np.clip(step, -spacing, spacing)
    return verts, index.reshape(-1, 3).astype(np.int64)


# -- blob files ---------------------------------------------------------------------------------------

BLOB_FILE_HEADER = "# catheter_sim_ros blob set v1"


def save_blobs(wall: BlobSurface, path) -> None:
    """Write a blob set: header lines (format, threshold S) then one row per blob,
    ``x y z width`` in metres, so that a fit is done once and loaded many times."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"{BLOB_FILE_HEADER}\n# threshold: {float(wall.threshold)!r}\n# name: {wall.name}\n"
                 "# columns: x y z width (m)\n")
        for c, w in zip(wall.centers, wall.widths):
            fh.write(" ".join(repr(float(v)) for v in (*c, w)) + "\n")


def load_blobs(path, threshold: float | None = None, **kw) -> BlobSurface:
    """Read a blob set written by :func:`save_blobs` (or any whitespace/comma separated table of
    ``x y z width`` rows; ``threshold`` must then be given). Errors name the file and the line."""
    path = str(path)
    data, comments = _read_rows(path, "blob file", "x y z width", "width")
    header_S = None
    header_name = None
    for number, text in comments:
        if text.startswith("name:"):
            header_name = text.split(":", 1)[1].strip() or None
        if text.startswith("threshold:"):
            try:
                header_S = float(text.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"blob file {path!r}, line {number}: threshold is not a number") from None
    if data.shape[0] == 0:
        raise ValueError(f"blob file {path!r}: no blob rows")
    S = threshold if threshold is not None else header_S
    if S is None:
        raise ValueError(f"blob file {path!r}: no '# threshold:' line; give the threshold S explicitly")
    # the set's own name (what built it: save_blobs writes it) labels it and finds its centrelines
    return BlobSurface(data[:, :3], data[:, 3], S, name=kw.pop("name", header_name or os.path.basename(path)), **kw)
