"""Centreline graph of a vessel: named branches, targets, shortest paths and "which branch is the tip in".

A scene's vessel carries its centrelines (:attr:`catheter_sim_ros.scene.Scene.centerlines`: the builders'
branches, the shipped blob sets' builders, imported CSV/VTP centrelines). :class:`VesselGraph` joins them into
one graph (consecutive centreline points, plus an edge from each branch end to the nearest point of another
branch where they meet) and answers the questions a navigation task asks:

    graph = VesselGraph(scene.centerlines)
    target = graph.target("ICA")                     # a point DEFAULT_TARGET_DEPTH into the branch
    path = graph.path(scene.insertion.point, target) # shortest path along the centrelines
    path.remaining(tip)                              # path length (m) left from the tip's projection
    graph.branch_at(tip)                             # "internal_carotid" (or None outside every lumen)

Branch names are those of the builders (``common_carotid``, ``internal_carotid``, ...), of VMTK group ids
(``group_3``) or of centreline files (``<stem>_<k>``); :data:`BRANCH_ALIASES` adds the clinical abbreviations
(CCA, ICA, ECA; BCT, LCCA, LSA), and names match case-insensitively. Units: m.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from .polylines import arc_length, polyline_at, project_polyline

__all__ = ["VesselGraph", "CentrelinePath", "BranchLocation", "scene_target", "project_polyline", "BRANCH_ALIASES",
           "DEFAULT_TARGET_DEPTH",
           "JOIN_RADII", "INSIDE_RADII"]

#: Clinical abbreviations of the builders' branch names (carotid bifurcation, aortic arch).
BRANCH_ALIASES = {
    "cca": "common_carotid", "ica": "internal_carotid", "eca": "external_carotid",
    "bct": "brachiocephalic", "lcca": "left_common_carotid", "lsa": "left_subclavian",
}
#: A branch named as a target stands for its centreline point this far (m) past where it leaves its parent
#: (or past its proximal end for the root): 20 mm is inside the branch beyond the carina of every builder,
#: and within the 0.1 m catheters' reach of the carotid scene.
DEFAULT_TARGET_DEPTH = 0.02
#: A branch end within this many (of the other branch's) radii of another centreline joins it there. Builders
#: start children on the parent's centreline (0 radii); VMTK's group ends meet within about one radius.
JOIN_RADII = 1.5
#: A point further than this many local radii from every centreline is in no branch (``branch_at`` gives
#: None): outside the lumen, with room for the blobby wall's swelling at junctions.
INSIDE_RADII = 1.25


@dataclass(frozen=True)
class BranchLocation:
    """The centreline point nearest to a query point: its ``branch``, the arc length ``arc`` (m) along that
    branch, the ``point`` (3,), the local lumen ``radius`` (m) and the ``distance`` (m) to the query."""

    branch: str
    arc: float
    point: np.ndarray
    radius: float
    distance: float

    @property
    def inside(self) -> bool:
        return self.distance <= INSIDE_RADII * self.radius


class CentrelinePath:
    """A path along the centrelines: ``points`` (n, 3), cumulative ``arc`` (n,) from its start (m), the
    lumen ``radii`` (n,) and the ``branches`` it passes, in order."""

    def __init__(self, points: np.ndarray, radii: np.ndarray, branches: tuple[str, ...]):
        keep = np.concatenate(([True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-12))
        self.points = np.asarray(points, dtype=float)[keep]
        self.radii = np.asarray(radii, dtype=float)[keep]
        if self.points.shape[0] == 1:                            # start on the target: a zero-length path
            self.points = np.vstack([self.points, self.points + 1e-9])
            self.radii = np.concatenate([self.radii, self.radii])
        self.arc = arc_length(self.points)
        self.branches = tuple(branches)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def project(self, point) -> tuple[float, float]:
        """(arc length along the path of the nearest path point (m), distance to it (m)) for one point."""
        seg, t, _, d = project_polyline(self.points, np.asarray(point, dtype=float).reshape(1, 3))
        s = self.arc[seg[0]] + t[0] * (self.arc[seg[0] + 1] - self.arc[seg[0]])
        return float(s), float(d[0])

    def remaining(self, point) -> float:
        """Path length (m) from the projection of ``point`` to the path's end."""
        return self.length - self.project(point)[0]

    def point_at(self, s: float) -> np.ndarray:
        """The path point at arc length ``s`` (m), clamped to the path."""
        return polyline_at(self.arc, self.points, float(s))

    def direction_at(self, s: float) -> np.ndarray:
        """Unit tangent (3,) of the path at arc length ``s`` (m)."""
        k = int(np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, self.points.shape[0] - 2))
        d = self.points[k + 1] - self.points[k]
        return d / np.linalg.norm(d)


class VesselGraph:
    """Graph of a vessel's centrelines (a list of :class:`~catheter_sim_ros.vessels.Branch`); see the module
    docstring. Raises ``ValueError`` for an empty list."""

    def __init__(self, branches):
        branches = list(branches)
        if not branches:
            raise ValueError("vessel graph: the vessel has no centrelines (scenes built from a blob set or a "
                             "mesh without its builder carry none); give the target as a point [x, y, z]")
        self.branches = branches
        self.names = tuple(b.name for b in branches)
        sizes = [b.points.shape[0] for b in branches]
        self._offsets = np.concatenate(([0], np.cumsum(sizes)))
        self.points = np.concatenate([b.points for b in branches])
        self.radii = np.concatenate([b.radii for b in branches])
        self._branch_of_node = np.repeat(np.arange(len(branches)), sizes)
        rows, cols, w = [], [], []
        for k, b in enumerate(branches):
            i = np.arange(self._offsets[k], self._offsets[k + 1] - 1)
            rows.append(i)
            cols.append(i + 1)
            w.append(np.linalg.norm(np.diff(b.points, axis=0), axis=1))
        # junctions: each branch end to the nearest point of another branch it meets
        self._parent = {}
        for k, b in enumerate(branches):
            for end, node in ((0, self._offsets[k]), (-1, self._offsets[k + 1] - 1)):
                other = self._branch_of_node != k
                if not other.any():
                    continue
                idx = np.flatnonzero(other)
                d = np.linalg.norm(self.points[idx] - b.points[end], axis=1)
                j = int(np.argmin(d))
                if d[j] <= JOIN_RADII * self.radii[idx[j]] + 1e-12:
                    rows.append(np.array([node]))
                    cols.append(np.array([idx[j]]))
                    w.append(np.array([max(d[j], 1e-12)]))    # 0 would be read as "no edge"
                    if end == 0:
                        self._parent.setdefault(k, int(idx[j]))
        self._adjacency = sparse.coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                                            shape=(self.points.shape[0],) * 2).tocsr()

    # -- names ------------------------------------------------------------------------------------------
    def branch_names(self) -> tuple[str, ...]:
        """The branch names with their aliases, as a user may write them."""
        alias = [f"{a.upper()} ({n})" for a, n in BRANCH_ALIASES.items() if n in self.names]
        return self.names + tuple(alias)

    def resolve(self, name: str) -> int:
        """Index of the branch called ``name`` (its own name or an alias, any case); ``ValueError`` listing the
        branches otherwise."""
        if isinstance(name, str):
            key = name.strip().lower()
            key = BRANCH_ALIASES.get(key, key)
            for k, n in enumerate(self.names):
                if n.lower() == key:
                    return k
        raise ValueError(f"target: unknown branch {name!r} (branches: {', '.join(self.branch_names())})")

    # -- queries ----------------------------------------------------------------------------------------
    def locate(self, point) -> BranchLocation:
        """The nearest centreline point to ``point`` (3,), over all branches."""
        p = np.asarray(point, dtype=float).reshape(1, 3)
        best = None
        for k, b in enumerate(self.branches):
            seg, t, foot, d = project_polyline(b.points, p)
            if best is None or d[0] < best.distance:
                arc = b.arc
                s = arc[seg[0]] + t[0] * (arc[seg[0] + 1] - arc[seg[0]])
                r = b.radii[seg[0]] + t[0] * (b.radii[seg[0] + 1] - b.radii[seg[0]])
                best = BranchLocation(b.name, float(s), foot[0], float(r), float(d[0]))
        return best

    def branch_at(self, point) -> str | None:
        """Name of the branch whose lumen holds ``point`` (the nearest centreline's, within
        :data:`INSIDE_RADII` radii), else None."""
        loc = self.locate(point)
        return loc.branch if loc.inside else None

    def wall_depth(self, points) -> np.ndarray:
        """How far (k,) m each of ``points`` (k, 3) m lies past the wall of the tubes the centrelines describe
        (positive outside every tube, negative inside one): the least over all segments of the distance to the
        segment minus the radius interpolated at the foot, so the vessel is the union of its branches' tubes.

        A measure of the designed geometry, independent of the blob fit that the contact sees (whose plateau
        at a fork makes the field's distance estimates read several times the true depth there)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        depth = np.full(p.shape[0], np.inf)
        for b in self.branches:
            a, ab = b.points[:-1], np.diff(b.points, axis=0)                         # (s, 3)
            t = np.clip(np.einsum("ksj,sj->ks", p[:, None, :] - a[None], ab) / np.einsum("sj,sj->s", ab, ab),
                        0.0, 1.0)                                                  # (k, s)
            gap = np.linalg.norm(a[None] + t[..., None] * ab[None] - p[:, None, :], axis=2)
            radius = b.radii[:-1][None] + t * np.diff(b.radii)[None]
            depth = np.minimum(depth, np.min(gap - radius, axis=1))
        return depth

    def target(self, name: str, depth: float = DEFAULT_TARGET_DEPTH) -> np.ndarray:
        """The centreline point ``depth`` m (>= 0) into the branch ``name`` from where it leaves its parent (its
        proximal end); for a shorter branch its distal end (an outlet) or, where other branches leave there, its
        middle."""
        if not (isinstance(depth, (int, float)) and np.isfinite(depth) and depth >= 0):
            raise ValueError(f"target_depth: must be a finite number >= 0 m (got {depth!r})")
        k = self.resolve(name)
        b = self.branches[k]
        arc = b.arc
        # a branch shorter than the depth: its end if that is an outlet, else its middle (its end is the junction
        # where its children leave, in none of them and in all)
        first, last = self._offsets[k], self._offsets[k + 1]
        parent_of_children = any(first <= node < last for j, node in self._parent.items() if j != k)
        s = float(depth) if depth <= arc[-1] else (0.5 * arc[-1] if parent_of_children else arc[-1])
        return polyline_at(arc, b.points, s)

    def path(self, start, goal) -> CentrelinePath:
        """Shortest path along the centrelines from the projection of ``start`` to that of ``goal`` (points
        (3,), m). ``ValueError`` if no centreline path joins them (separate vessels)."""
        start = np.asarray(start, dtype=float)
        goal = np.asarray(goal, dtype=float)
        a, b = self._attach(start), self._attach(goal)
        # the nearer end of each segment the two points project onto is a graph node; search from both ends
        # of the start's segment to both ends of the goal's
        best = None
        dist = dijkstra(self._adjacency, directed=False, indices=list(a[0]), return_predecessors=True)
        for ia, na in enumerate(a[0]):
            for nb in b[0]:
                total = a[1][ia] + dist[0][ia, nb] + b[1][list(b[0]).index(nb)]
                if np.isfinite(total) and (best is None or total < best[0]):
                    best = (total, ia, na, nb)
        if best is None:
            raise ValueError("path: no centreline path joins the start and the goal (separate vessels?)")
        _, ia, na, nb = best
        chain = [nb]
        pred = dist[1][ia]
        while chain[-1] != na:
            chain.append(int(pred[chain[-1]]))
        chain = chain[::-1]
        pts = np.vstack([a[2], self.points[chain], b[2]])
        radii = np.concatenate([[a[3]], self.radii[chain], [b[3]]])
        names = []
        for n in self._branch_of_node[chain]:
            if not names or names[-1] != self.names[n]:
                names.append(self.names[n])
        return CentrelinePath(pts, radii, tuple(names))

    def _attach(self, point: np.ndarray):
        """The segment ``point`` projects onto: (its two end nodes, the centreline distance from the foot to
        each, the foot (3,), the radius there)."""
        best = None
        for k, br in enumerate(self.branches):
            seg, t, foot, d = project_polyline(br.points, point.reshape(1, 3))
            if best is None or d[0] < best[0]:
                best = (d[0], k, int(seg[0]), float(t[0]), foot[0])
        _, k, seg, t, foot = best
        br = self.branches[k]
        n0 = int(self._offsets[k] + seg)
        length = float(np.linalg.norm(br.points[seg + 1] - br.points[seg]))
        radius = float(br.radii[seg] + t * (br.radii[seg + 1] - br.radii[seg]))
        return (n0, n0 + 1), (t * length, (1.0 - t) * length), foot, radius


def scene_target(scene, target, depth: float = DEFAULT_TARGET_DEPTH):
    """(point (3,) in m, centreline path length (m) from the insertion point or None) of a navigation target in a
    :class:`~catheter_sim_ros.scene.Scene`: a branch name of its vessel (``ValueError`` lists them), a point
    (three numbers, or the string ``"x,y,z"``); (None, None) for None or ``""``."""
    if target is None or (isinstance(target, str) and not target.strip()):
        return None, None
    graph = VesselGraph(scene.centerlines) if scene.centerlines else None
    point = None
    if isinstance(target, str):
        try:
            point = np.array([float(v) for v in target.split(",")])
        except ValueError:
            if graph is None:
                raise ValueError(f"target: the scene's vessel has no centrelines, so no branch {target!r}; give "
                                 "a point x,y,z (m)") from None
            point = graph.target(target, depth)
    else:
        point = np.asarray(target, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"target: a point must be three finite numbers x,y,z in m (got {target!r})")
    length = graph.path(scene.insertion.point, point).length if graph is not None else None
    return point, (length if length else None)
