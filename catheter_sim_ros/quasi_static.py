"""Quasi-static Lagrangian rod in contact with implicit walls (thesis ch. 5) — the fast path.

Balance (5.5)-(5.9), (5.20): ``G(q) = K_eps q + Q_e(q) = 0`` with the generalised external force

    Q_e = -sum_j J_j^T F_j = -sum_i C_i^T W_i,   W_i = sum_{j > i} f_j,

where ``f_j = (r_j x n_j + m_j, n_j)`` is the spatial wrench of the node force n_j (contact plus
applied loads) and ``C_i`` the Jacobian increments of :mod:`kinematics`. ``W_i`` is the wrench
transmitted through segment i, so the same pass gives the base reaction.

Fictitious-time evolution (5.12), (5.13), (5.21): ``qdot = -(mu~ K_eps)^{-1} G(q)``.

Analytic Jacobian (5.22)-(5.35), exact for the discrete map:

    dG/dq = K_eps - sum_j J_j^T df_j/dq - (T1 + T2 + T3),

    T1[a, b] = -sum_i (ad^T_{C_ia} W_i) . J_ib                 (variation of Ad_{g_i}, 5.25)
    T2[a, b] = sum_i L_i . d(dexp)_{Omega_i}[B_ib] B_ia         (variation of dexp, L_i = Ad_{g_i}^T W_i)
    T3[a, b] = sum_i (dexp^T L_i) . d^2 Omega_i / dq_a dq_b      (Magnus commutator term)

T2 is contracted through the dexp series (the same truncation as the forward map, so it is exact to
rounding); every term is vectorised over segments and modes.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import cho_factor, cho_solve, lu_factor, lu_solve

from . import _kernels
from ._blas import limit_blas_threads
from .bases import StrainBasis
from .contact import CANDIDATE_GAP, ContactParams, SegmentPeaks, activation, contact_response, segment_peaks
from .kinematics import (DEFAULT_MAX_SEGMENT_LENGTH, Grid, Kinematics, add_tangents, build_grid, forward,
                         generalized_force, gram, stiffness_matrix, transmitted_wrench_hessian)
from .lie import cross, hat3
from .rod import RodModel
from .surfaces import BlobSurface

__all__ = ["Loads", "QuasiStaticRod", "Evaluation", "EquilibriumResult", "SolverSettings", "FlowInterrupted",
           "interruptible_step", "Watchdog", "WATCHDOG_STEPS", "WATCHDOG_BELOW", "STABILITY_TOLERANCE",
           "WATCHDOG_MAX_MOVE"]

#: Newton uses the convexified contact tangent (see ``QuasiStaticRod._attraction_convexification``)
#: while the relative residual is above this, and the exact tangent below it, where it converges
#: quadratically. On the carotid advance-and-twist it removes 16 % of the iterations and the 0.5 s
#: ticks; using it to convergence instead doubled the iterations of a rod lying along a bend.
CONVEXIFY_ABOVE = 1e-2
#: Newton gives up after this many consecutive line-search failures (each one 8 trial evaluations and a tenfold
#: cut of the pseudo-time step). On the carotid demo a failed full-tick step went on for 12 iterations of 8
#: trials each (95 ms) and failed all the same; the caller's bisection converges from the half step.
LINE_SEARCH_FAILURES = 2
#: Non-monotone Newton steps (a watchdog, Chamberlain et al. 1982), tried once per solve where the line search on
#: ``|G|_{K^-1}`` stalls or fails: each full Newton step (exact tangent, contact-limited) is accepted whatever the
#: residual, and after this many without convergence the solve goes on from the best iterate seen. The contact
#: force along the Taubin normal is not a gradient (the tangent of a real carotid state is 13 % unsymmetric) and a
#: rod lying in a vessel has nearly free modes (condition number 2e5), so the residual norm can have a valley
#: between the iterate and a root that Newton's own steps cross: in C0009 (AneuRisk65) the J-tip thesis catheter,
#: advanced straight from 65.4 to 65.5 mm, stalled at a relative residual of 0.0167 with its steps cut to 1/32 and
#: was relaxed over 14 ticks, to the equilibrium that full steps reach in one solve (the residual rising to 0.7
#: on the way), 0.08 mm from where the solve began.
WATCHDOG_STEPS = 12
#: ... only below this relative residual: a solve that stalls further from a root is nearer a real fold, where
#: full steps jump between distant branches (at 0.2 the real_anatomy bench relaxed 8 % more ticks than at 0.05).
WATCHDOG_BELOW = 0.05
#: An equilibrium found by watchdog steps is kept only if it is stable under the damped flow (5.21), the real
#: parts of the eigenvalues of K^-1 dG/dq (from the last step's tangent) all above -this times their largest
#: modulus (a rod's nearly free modes in a vessel have eigenvalues ~1e-6 of the largest: +1.2e-6 at the least
#: among the roots kept in a run of C0009 steered, whose one saddle had -0.045): unguarded, Newton can
#: converge to a saddle that the flow, and the rod, would leave.
STABILITY_TOLERANCE = 1e-9
#: ... and only if no node is further than this (m) from where the solve began: the watchdog is for the
#: equilibrium nearby that the line search cannot reach; which of two distant branches the rod snaps to is the
#: damped flow's choice (the fold relaxation), not that of Newton's basins. A guard that seldom binds: on the
#: real_anatomy bench (2026-12-24, ticks relaxing with the device held over its 20 runs, 9,266 without the
#: watchdog) 0.2 mm gave 8,054, 0.5 mm 7,591, 1 mm 7,093 and no bound 7,087, every run reaching its end.
WATCHDOG_MAX_MOVE = 1e-3
#: Central-difference step (m) of the device stiffness' smooth insertion parts: it moves the nodes by ~1e-6 m
#: at fixed q and fixed node forces, where the rod bends over millimetres, so the truncation is ~(1e-6 /
#: 1e-3)^2 and the rounding ~1e-16 / 1e-6 of the residual's terms. The contact law, which bends over
#: 1/activation (0.15 um on the anatomy scenes), is never differenced; the rotation needs no difference at all.
STIFFNESS_LENGTH_STEP = 1e-6
#: Where neither a central nor a one-sided difference fits between node births (the grid changes there), the
#: step is cut by this factor, at most STIFFNESS_STEP_CUTS times (down to 1e-6 / 4^6 = 0.24 nm, still far above
#: rounding): the tick poses of a steady advance fall on or next to the births, which come every contact spacing.
STIFFNESS_STEP_CUT = 0.25
STIFFNESS_STEP_CUTS = 6


@dataclass(frozen=True)
class Loads:
    """Applied loads in the world frame: gravity (m/s^2) on the rod weight, a tip force (N) and a
    tip moment (N m). The clamped solvers of ch. 3 also take a ``follower_tip_wrench`` (moment, force in the
    tip's frame) and a world-frame ``distributed_wrench`` (N m/m, N/m); the quasi-static rod refuses them."""

    gravity: tuple = (0.0, 0.0, 0.0)
    tip_force: tuple = (0.0, 0.0, 0.0)
    tip_moment: tuple = (0.0, 0.0, 0.0)
    follower_tip_wrench: tuple = (0.0,) * 6
    distributed_wrench: tuple = (0.0,) * 6

    def __post_init__(self) -> None:
        for key, n in (("gravity", 3), ("tip_force", 3), ("tip_moment", 3), ("follower_tip_wrench", 6),
                       ("distributed_wrench", 6)):
            v = np.asarray(getattr(self, key), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"loads.{key}: must be a list of {n} finite numbers (got {getattr(self, key)!r})")


@dataclass(frozen=True)
class SolverSettings:
    """Settings of the per-tick equilibrium solver (pseudo-transient Newton).

    max_iterations: Newton iterations per tick (the fixed budget), >= 1.
    tolerance: relative residual ``|G|_{K^-1} / (|K q|_{K^-1} + |Q_e|_{K^-1} + floor)`` for
        convergence, in (0, 1e-2].
    pseudo_step: initial pseudo-time step (in units of the K-scaled problem) of the implicit-Euler
        continuation; large values start as pure Newton.
    """

    max_iterations: int = 12
    tolerance: float = 1e-8
    pseudo_step: float = 1e3

    def __post_init__(self) -> None:
        if not (isinstance(self.max_iterations, int) and 1 <= self.max_iterations <= 1000):
            raise ValueError(f"solver.max_iterations: must be an integer in [1, 1000] (got {self.max_iterations!r})")
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance <= 1e-2):
            raise ValueError(f"solver.tolerance: must be in (0, 1e-2] (got {self.tolerance!r})")
        if not (isinstance(self.pseudo_step, (int, float)) and self.pseudo_step > 0):
            raise ValueError(f"solver.pseudo_step: must be > 0 (got {self.pseudo_step!r})")


@dataclass
class Evaluation:
    """G(q) and what the state needs, at one configuration."""

    q: np.ndarray
    kin: Kinematics
    residual: np.ndarray             # G = K q + Q_e
    Qe: np.ndarray
    node_force: np.ndarray           # (n+1, 3) world force on every node (contact + loads)
    contact_force: np.ndarray        # (m_c, 3) wall force on the contact nodes
    gap: np.ndarray                  # (m_c,) Taubin distance, > 0 is penetration
    base_wrench: np.ndarray          # (6,) force then torque of the catheter on the device
    jacobian: np.ndarray | None = None
    _context: tuple = field(default=None, repr=False)
    gap_jacobian: np.ndarray | None = None   # (m_c, k) d gap / dq, for the contact step limiter
    _contact: object = field(default=None, repr=False)   # the ContactResponse with derivatives, if kept
    peaks: "ClosestPoints | None" = None     # contact between the nodes (``contact.closest_point``)
    grid: Grid | None = field(default=None, repr=False)   # the nodes it was evaluated on


@dataclass
class ClosestPoints:
    """Contact at the deepest point of the segments between contact nodes (``contact.closest_point``).

    The fixed grid's node weights w are a trapezoid rule. Where a segment has a point deeper in the wall than both
    its ends, at fraction sigma, that peak pulls the weight of its two nodes towards it: ``B (1 - sigma)`` of its
    left node's and ``B sigma`` of its right node's, ``B = blend ramp`` (the node at the peak gives all of it). A
    node pulled from both sides gives in proportion, at most all its weight: with ``P`` the sum of its pulls it
    keeps ``w (1 - P / max(1, P))``. The weight is conserved and continuous as a peak reaches a node and passes
    into the next segment (sigma -> 1 there is sigma -> 0 here, with the node's whole weight), as it gets deeper
    than the ends (the ramp) and as a node is born at the tip (the blend). A peak inside a node's trapezoid cell
    so takes that cell's weight: at 100 contact nodes on the demo, half-shares left a node 90 um from the
    contact with more weight than the contact itself. The peak's force acts on the Hermite curve between the
    nodes, so it reaches them as forces and moments (its virtual work: ``f . delta p = sum_k c_k f . delta y_k``,
    ``delta t = delta theta x t``).

    peaks: the :class:`~catheter_sim_ros.contact.SegmentPeaks`; left, right (S,): their segments' nodes (indices
    into the contact nodes); blend (S,): B; pull (m_c,): P per node, scale (m_c,): ``1 / max(1, P)``; weight
    (m_c,): every contact node's weight after the move; unit_force (m_c, 3): the nodes' force at unit weight;
    peak_weight (S,), force (S, 3): the peaks' weight and force; tangents (S, 2, 3) at the two nodes.
    """

    peaks: SegmentPeaks
    left: np.ndarray
    right: np.ndarray
    blend: np.ndarray
    pull: np.ndarray
    scale: np.ndarray
    weight: np.ndarray
    unit_force: np.ndarray
    peak_weight: np.ndarray
    force: np.ndarray
    tangents: np.ndarray
    gap_jacobian: np.ndarray | None = None


@dataclass
class EquilibriumResult:
    """A per-tick equilibrium solve: ``exhausted`` when it stopped only because its iterations or its work budget
    ran out (the residual was still falling), not on a failed line search or a singular tangent; ``out_of_work``
    when it was the work budget (``max_work``)."""

    q: np.ndarray
    evaluation: Evaluation
    converged: bool
    iterations: int
    residual: float
    message: str = ""
    exhausted: bool = False
    out_of_work: bool = False
    #: the non-monotone steps under way when the work budget stopped the solve: ``equilibrium(resume=...)``
    #: goes on with them (``q`` above is the best iterate so far, the one to show)
    resume: "Watchdog | None" = None


@dataclass
class Watchdog:
    """Non-monotone Newton steps under way (``WATCHDOG_STEPS``): the current iterate's evaluation, the best one
    seen (where the solve goes on if the steps do not converge), its norm ``|G|_{K^-1}`` and relative residual,
    and the steps left."""

    evaluation: Evaluation
    best_evaluation: Evaluation
    best_norm: float
    best_residual: float
    steps_left: int
    start_positions: np.ndarray      # (N, 3) m, the nodes where the solve started


class QuasiStaticRod:
    """The quasi-static Lagrangian solver of thesis ch. 5.

    Args:
        rod: sections and tip shape.
        basis: strain modes and active strains.
        wall: implicit vessel wall, or None for a rod in free space.
        contact: contact / friction settings.
        loads: applied world-frame loads.
        max_segment_length: the kinematic grid's largest segment (m), > 0 (``model.max_segment_length``).
        compiled: evaluate with the numba kernels (None: where numba is installed) or with the NumPy reference
            code (False; for comparisons: ``python -m bench run evaluation_cost``).
    """

    def __init__(self, rod: RodModel, basis: StrainBasis, wall: BlobSurface | None = None,
                 contact: ContactParams | None = None, loads: Loads | None = None,
                 max_segment_length: float = DEFAULT_MAX_SEGMENT_LENGTH, compiled: bool | None = None):
        limit_blas_threads()
        _kernels.warm_up()
        if not (isinstance(max_segment_length, (int, float)) and math.isfinite(max_segment_length)
                and max_segment_length > 0):
            raise ValueError(f"model.max_segment_length: must be a finite number > 0 m (got {max_segment_length!r})")
        self.max_segment_length = float(max_segment_length)
        self.compiled = compiled
        self.rod = rod
        self.basis = basis
        self.wall = wall
        self.contact = contact or ContactParams()
        self.loads = loads or Loads()
        for key in ("follower_tip_wrench", "distributed_wrench"):
            if np.any(np.asarray(getattr(self.loads, key)) != 0):
                raise ValueError(f"loads.{key}: only the clamped solvers (collocation, shooting) take it")
        self._grid_cache: dict = {}
        self._radii = None
        self.nfev = 0
        self.njev = 0

    @property
    def size(self) -> int:
        return self.basis.size

    def set_rod(self, rod) -> None:
        """Solve for ``rod`` from now on (a coaxial scene's bundle after its instruments moved): the grids, K_eps
        and contact radii cached for the old one are dropped."""
        self.rod = rod
        self._grid_cache.clear()
        self._radii = None

    # -- discretisation per insertion depth -----------------------------------------------------
    def prepare(self, inserted_length: float, keep: bool = True):
        """Grid, K_eps and its Cholesky factor for one inserted length (cached, small LRU; ``keep=False`` does
        not add it to the cache, the device stiffness' one-off lengths would push out the solver's, and has no
        factor)."""
        key = round(float(inserted_length), 15)
        hit = self._grid_cache.get(key)
        if hit is not None:
            return hit
        grid = build_grid(self.rod, self.basis, inserted_length, self.contact.nodes,
                          fixed=self.contact.grid == "fixed", max_segment_length=self.max_segment_length,
                          spacing=self.contact.spacing)
        K = stiffness_matrix(self.rod, self.basis, inserted_length)
        chol = cho_factor(K) if keep else None         # a one-off length needs no solve with K
        # applied nodal forces: weight by trapezoidal lumping, tip force on the last node
        w = np.zeros(grid.X.shape[0])
        lin = self.rod.linear_density(0.5 * (grid.X[:-1] + grid.X[1:])) * grid.h
        w[:-1] += 0.5 * lin
        w[1:] += 0.5 * lin
        applied = w[:, None] * np.asarray(self.loads.gravity, dtype=float)[None, :]
        applied[-1] += np.asarray(self.loads.tip_force, dtype=float)
        moment = np.zeros_like(applied)
        moment[-1] = np.asarray(self.loads.tip_moment, dtype=float)
        entry = (grid, K, chol, applied, moment)
        if not keep:
            return entry
        if len(self._grid_cache) > 8:
            self._grid_cache.pop(next(iter(self._grid_cache)))
        self._grid_cache[key] = entry
        return entry

    # -- residual and Jacobian --------------------------------------------------------------------
    def evaluate(self, q: np.ndarray, inserted_length: float, g0: np.ndarray,
                 anchors: np.ndarray | None = None, jacobian: bool = True,
                 keep_contact_derivatives: bool = False) -> Evaluation:
        """G(q) = K q + Q_e(q) and, if asked, dG/dq, for the rod inserted by ``inserted_length``
        with base pose ``g0``; ``anchors`` are the friction anchors of the contact nodes: positions (m_c, 3),
        or (positions, section frames (m_c, 3, 3)) for friction in twist.
        ``keep_contact_derivatives`` computes the contact derivatives without the Jacobian and keeps
        them for a later :meth:`add_jacobian` (Newton's trial points, most of which get one)."""
        grid, K, _, applied, moment = self.prepare(inserted_length)
        q = np.asarray(q, dtype=float)
        kin = forward(q, grid, g0, derivatives=False, compiled=self.compiled)   # add_jacobian adds derivatives
        r = kin.positions
        force = applied.copy()
        m_c = grid.contact.shape[0]
        if self.wall is not None:
            # kept for Newton's trial points: the wall Hessian is computed at the few nodes near the
            # wall only, which costs less than the second wall query add_jacobian would make
            contact, peaks = self._wall_response(kin, grid, anchors, jacobian or keep_contact_derivatives)
            if peaks is not None:
                contact.force = peaks.unit_force * peaks.weight[:, None]
                moment = moment.copy()
                self._add_peak_loads(force, moment, grid, peaks)
            fc, gap = contact.force, contact.gap
            force[grid.contact] += fc
            if contact.moment.any():                     # friction in twist
                moment = moment.copy()
                moment[grid.contact] += contact.moment
        else:
            contact = peaks = None
            fc, gap = np.zeros((m_c, 3)), np.full(m_c, -np.inf)
        # spatial wrenches of the node forces and the transmitted wrench W_i = sum_{j > i} f_j
        f = np.concatenate((cross(r, force) + moment, force), axis=1)     # (n+1, 6)
        tail = np.cumsum(f[::-1], axis=0)[::-1]                               # tail[j] = sum_{j' >= j}
        W = tail[1:]                                                          # W_i, i = 0..n-1
        Qe = -generalized_force(kin, grid, W, compiled=self.compiled)
        G = K @ q + Qe
        self.nfev += 1
        # reaction: total external wrench about the insertion point (force, then torque)
        r0 = g0[:3, 3]
        total = tail[0]
        base = np.concatenate((total[3:], total[:3] - cross(r0, total[3:])))
        ev = Evaluation(q, kin, G, Qe, force, fc, gap, base, grid=grid)
        ev._context = (inserted_length, anchors, W)
        ev._contact = contact if contact is not None and contact.D is not None else None
        ev.peaks = peaks
        if jacobian:
            self.add_jacobian(ev)
        return ev

    def _contact_response(self, kin, grid, anchors, derivatives: bool, weighted: bool = True):
        """The wall's response at the contact nodes; ``anchors`` is None, the anchor positions (M, 3), or
        (positions, frames (M, 3, 3)) for friction in twist (lever: the section's outer radius). ``weighted``:
        scaled by the fixed grid's node weights (False: at unit weight, for :meth:`_closest_points`)."""
        positions, frames = anchors if isinstance(anchors, tuple) else (anchors, None)
        c = grid.contact
        surface = self.contact.surface == "catheter"
        twist = frames is not None and self.contact.friction > 0.0
        # the outer radius of each node's section: added to the gap at the catheter's surface, and the lever
        # of friction in twist
        radii = self._contact_radii(grid) if surface or twist else None
        res = contact_response(kin.positions[c], self.wall, self.contact, positions, derivatives=derivatives,
                               offset=radii if surface else None, rotations=kin.rotations[c],
                               anchor_rotations=frames, lever=radii if twist else None, compiled=self.compiled,
                               hessian_within=CANDIDATE_GAP if self.contact.closest_point else None)
        if weighted and grid.contact_weight is not None:     # each node carries its share of the rod length
            _scale(res, grid.contact_weight)
        return res

    def _wall_response(self, kin, grid, anchors, derivatives: bool):
        """The contact nodes' response, weighted by the grid's node weights, and None; with
        ``contact.closest_point`` and a segment that has a deeper point, the response at unit weight and the
        :class:`ClosestPoints` that say how the weights move."""
        closest = self.contact.closest_point
        contact = self._contact_response(kin, grid, anchors, derivatives or closest, weighted=not closest)
        peaks = self._closest_points(kin, grid, contact) if closest else None
        if closest and peaks is None:
            _scale(contact, grid.contact_weight)
        return contact, peaks

    def _closest_points(self, kin, grid, unit) -> ClosestPoints | None:
        """The segments' deepest points and the weights they take (:class:`ClosestPoints`), from the nodes'
        unit-weight response ``unit``; None where no segment has one."""
        c = grid.contact
        t = kin.rotations[c][:, :, 0]       # the section normal, the centreline's tangent of a Kirchhoff rod
        length = np.diff(grid.X[c])
        radii = self._contact_radii(grid) if self.contact.surface == "catheter" else None
        dr = np.zeros(length.size) if radii is None else np.diff(radii)
        along = np.einsum("mi,mi->m", unit.dgap, t)          # d gap / d arc length at each node
        near = np.maximum(unit.gap[:-1], unit.gap[1:]) > -CANDIDATE_GAP
        # a deeper point needs the gap to rise from the left node and fall towards the right one
        rising = length * along[:-1] + dr > 0.0
        falling = length * along[1:] + dr < 0.0
        segments = np.flatnonzero(near & rising & falling & (grid.segment_blend > 0.0))
        if segments.size == 0:
            return None
        a, b = segments, segments + 1
        r = kin.positions[c]
        ends = np.concatenate((r[a], t[a], r[b], t[b]), axis=1).reshape(-1, 4, 3)
        radius = np.zeros((a.size, 2)) if radii is None else np.column_stack((radii[a], radii[b]))
        ab = np.column_stack((a, b))
        pk = segment_peaks(ends, length[segments], radius, unit.gap[ab], unit.dgap[ab], self.wall, self.contact,
                           compiled=self.compiled)
        if pk.index.size == 0:
            return None
        seg = segments[pk.index]
        left, right = seg, seg + 1
        blend = grid.segment_blend[seg] * pk.ramp
        sigma = pk.sigma
        w = grid.contact_weight
        pull = np.zeros(w.size)
        np.add.at(pull, left, blend * (1.0 - sigma))
        np.add.at(pull, right, blend * sigma)
        scale = 1.0 / np.maximum(pull, 1.0)
        weight = w * (1.0 - pull * scale)
        peak_weight = blend * ((1.0 - sigma) * w[left] * scale[left] + sigma * w[right] * scale[right])
        tangents = np.stack((t[left], t[right]), axis=1)
        return ClosestPoints(pk, left, right, blend, pull, scale, weight, unit.force.copy(), peak_weight,
                             pk.response.force * peak_weight[:, None], tangents)

    def _contact_radii(self, grid):
        """The catheter's outer radius at the contact nodes (the gap's offset at its surface, the lever of friction
        in twist), kept for the last grid."""
        if self._radii is None or self._radii[0] is not grid:
            self._radii = (grid, self.rod.contact_radius_at(grid.X[grid.contact]))
        return self._radii[1]

    @staticmethod
    def _add_peak_loads(force, moment, grid, peaks: ClosestPoints) -> None:
        """Add the peaks' forces to their segments' nodes as forces and moments (in place)."""
        c = grid.contact
        coef = peaks.peaks.basis[:, 0]                 # (S, 4): r_a, Delta t_a, r_b, Delta t_b
        f = peaks.force
        np.add.at(force, c[peaks.left], coef[:, 0, None] * f)
        np.add.at(force, c[peaks.right], coef[:, 2, None] * f)
        np.add.at(moment, c[peaks.left], coef[:, 1, None] * cross(peaks.tangents[:, 0], f))
        np.add.at(moment, c[peaks.right], coef[:, 3, None] * cross(peaks.tangents[:, 1], f))

    def _peak_derivatives(self, grid, peaks: ClosestPoints, unit, P, Theta):
        """d(node force)/dq and d(node moment)/dq of the contact nodes (m_c, 3, k) that the peaks add, including
        the weights they move, and the peaks' d gap/dq (S, k)."""
        pk = peaks.peaks
        c = grid.contact
        m_c = c.shape[0]
        a, b = peaks.left, peaks.right
        ta, tb = peaks.tangents[:, 0], peaks.tangents[:, 1]
        Pa, Pb = P[c[a]], P[c[b]]
        Ya = -hat3(ta) @ Theta[c[a]]                   # d t_a / dq: delta t = delta theta x t
        Yb = -hat3(tb) @ Theta[c[b]]
        Y = np.stack((Pa, Ya, Pb, Yb), axis=1)         # (S, 4, 3, k)
        basis = pk.basis
        dsigma = np.einsum("sji,sjik->sk", pk.dsigma, Y)                       # (S, k)
        dp = np.einsum("sj,sjik->sik", basis[:, 0], Y) + pk.slope[:, :, None] * dsigma[:, None, :]
        radius_slope = self._peak_radius_slope(grid, peaks)
        dgap = np.einsum("si,sik->sk", pk.response.dgap, dp) + radius_slope[:, None] * dsigma
        # the ramp follows the peak's depth below the deeper end
        deeper = np.where(unit.gap[a] >= unit.gap[b], a, b)
        dend = np.einsum("si,sik->sk", unit.dgap[deeper], P[c[deeper]])
        blend, sigma = peaks.blend, pk.sigma
        dblend = (grid.segment_blend[a] * pk.dramp)[:, None] * (dgap - dend)
        # the pulls B (1 - sigma) on the left node and B sigma on the right one, and the node weights they move
        dpull_a = (1.0 - sigma)[:, None] * dblend - blend[:, None] * dsigma
        dpull_b = sigma[:, None] * dblend + blend[:, None] * dsigma
        dpull = np.zeros((m_c, dsigma.shape[1]))
        np.add.at(dpull, a, dpull_a)
        np.add.at(dpull, b, dpull_b)
        w = grid.contact_weight
        over = peaks.pull > 1.0
        dscale = np.where(over[:, None], -dpull / np.maximum(peaks.pull, 1.0)[:, None] ** 2, 0.0)
        dweight = np.where(over[:, None], 0.0, -w[:, None] * dpull)
        sc = peaks.scale
        dpeak_weight = (w[a, None] * (sc[a, None] * dpull_a + (blend * (1.0 - sigma))[:, None] * dscale[a])
                        + w[b, None] * (sc[b, None] * dpull_b + (blend * sigma)[:, None] * dscale[b]))
        unit_peak = pk.response.force
        dunit = pk.response.D @ dp + pk.dforce_dradius[:, :, None] * (radius_slope[:, None] * dsigma)[:, None, :]
        df = peaks.peak_weight[:, None, None] * dunit + unit_peak[:, :, None] * dpeak_weight[:, None, :]
        f = peaks.force
        dn = np.zeros((m_c, 3, dsigma.shape[1]))
        dm = np.zeros_like(dn)
        np.add.at(dn, a, basis[:, 0, 0, None, None] * df + f[:, :, None] * (basis[:, 1, 0, None] * dsigma)[:, None, :])
        np.add.at(dn, b, basis[:, 0, 2, None, None] * df + f[:, :, None] * (basis[:, 1, 2, None] * dsigma)[:, None, :])
        hf = hat3(f)
        for col, t, Yt in ((1, ta, Ya), (3, tb, Yb)):
            node = a if col == 1 else b
            tf = cross(t, f)
            d = basis[:, 0, col, None, None] * (hat3(t) @ df - hf @ Yt) \
                + tf[:, :, None] * (basis[:, 1, col, None] * dsigma)[:, None, :]
            np.add.at(dm, node, d)
        dn += peaks.unit_force[:, :, None] * dweight[:, None, :]
        return dn, dm, dgap

    def _peak_radius_slope(self, grid, peaks: ClosestPoints) -> np.ndarray:
        """d(gap offset)/d sigma of each peak: the change of the catheter's radius along its segment."""
        if self.contact.surface != "catheter":
            return np.zeros(peaks.left.size)
        radii = self._contact_radii(grid)
        return radii[peaks.right] - radii[peaks.left]

    def add_jacobian(self, ev: Evaluation) -> Evaluation:
        """Fill ``ev.jacobian`` (dG/dq) for an evaluation made without it, reusing its kinematics
        (the contact derivatives are recomputed when the evaluation did not keep them)."""
        if ev.jacobian is not None:
            return ev
        inserted_length, anchors, W = ev._context
        grid, K, _, _, _ = self.prepare(inserted_length)
        kin, q, force = add_tangents(ev.kin, grid, compiled=self.compiled), ev.q, ev.node_force
        r = kin.positions
        n_nodes = r.shape[0]
        Jn = kin.J
        contact = ev._contact
        peaks = ev.peaks
        if self.wall is not None and contact is None:
            contact, peaks = self._wall_response(kin, grid, anchors, derivatives=True)
        self.njev += 1
        k = q.shape[0]
        P = kin.position_jacobian()                                            # (n+1, 3, k)
        # -- sum_j J_j^T df_j/dq: node forces move with their nodes, contact forces change with r (and, for
        #    friction in twist, with the section's rotation theta, d theta/dq = the angular rows of J)
        dn = np.zeros((n_nodes, 3, k))
        dm = None
        if contact is not None:
            c = grid.contact
            if peaks is not None:
                # ``contact`` is at unit weight here; the peaks move part of the node weights
                dn[c] = (contact.D * peaks.weight[:, None, None]) @ P[c]
                dn_peak, dm_peak, peaks.gap_jacobian = self._peak_derivatives(grid, peaks, contact, P, Jn[:, :3, :])
                dn[c] += dn_peak
                dm = np.zeros((n_nodes, 3, k))
                dm[c] = dm_peak
            else:
                dn[c] = contact.D @ P[c]
            ev.gap_jacobian = np.einsum("mi,mik->mk", contact.dgap, P[c])
            if contact.D_rot is not None:
                Theta = Jn[c, :3, :]
                dn[c] += contact.D_rot @ Theta
                dm = np.zeros((n_nodes, 3, k))
                dm[c] = contact.M_r @ P[c] + contact.M_rot @ Theta
        dmoment = hat3(r) @ dn - hat3(force) @ P
        if dm is not None:
            dmoment += dm
        df = np.concatenate((dmoment, dn), axis=1)                             # (n+1, 6, k)
        A = gram(Jn, df)
        T = transmitted_wrench_hessian(kin, grid, W, compiled=self.compiled)
        ev.jacobian = K - A - T
        return ev

    def device_stiffness(self, ev: Evaluation, rotation: float, pose) -> np.ndarray:
        """Tangent stiffness (6, 2) of the base wrench with respect to the device coordinates u = (inserted
        length L in m, base rotation theta in rad) at the equilibrium ``ev`` (made with the base pose
        ``pose(rotation)``), by the implicit function theorem on G(q, u) = 0:

            dq/du = -(dG/dq)^-1 dG/du,        dF/du = d/du sum_j (n_j, (r_j - r_0) x n_j + m_j),

        with the analytic dG/dq (5.22)-(5.35) and the contact law's exact derivatives (D = dn/dr, ...). At
        equilibrium the pushing and the wall's response cancel to ~1e-4 of either, so the contact forces'
        change is never differenced: only the smooth, rod-scale parts of the insertion are, by central differences
        at fixed q and fixed world node forces (how L moves the nodes through the grid, K_eps and the strain basis'
        stretched coordinate, and the nodes' shares of the rod length); the rotation turns the rod rigidly about
        the insertion axis, in closed form.
        Friction anchors are held where they are (the stick stiffness a small device motion meets).

        Column 0 is N/m and N m/m, column 1 N/rad and N m/rad; rows force then torque, as ``base_wrench``.
        Where a node is born at the tip within a step, the difference is one-sided, away from the birth (see
        :meth:`_length_derivatives`). ``ValueError`` for ``contact.closest_point``
        (its moving points are not linearised here)."""
        if self.contact.closest_point and self.wall is not None:
            raise ValueError("device stiffness: not available with contact.closest_point")
        L, anchors, _ = ev._context
        g0 = pose(rotation)
        self.add_jacobian(ev)                       # also fills ev.kin's tangents
        lu = lu_factor(ev.jacobian, check_finite=False)
        grid = self.prepare(L)[0]
        kin, c = ev.kin, grid.contact
        r, R = kin.positions, kin.rotations
        P, Theta = kin.position_jacobian(), kin.J[:, :3, :]
        n_nodes = r.shape[0]
        weight = np.ones(c.shape[0]) if grid.contact_weight is None else grid.contact_weight
        unit = None
        if self.wall is not None:                   # the wall's response at unit weight: n_j = w_j unit_j
            unit = self._contact_response(kin, grid, anchors, derivatives=True, weighted=False)
        fc = np.zeros((c.shape[0], 3)) if unit is None else unit.force * weight[:, None]
        mc = np.zeros((c.shape[0], 3)) if unit is None else unit.moment * weight[:, None]
        out = np.empty((6, 2))
        for k in range(2):
            if k == 0:
                S_u, r_u, applied_u, w_u, th_u = self._length_derivatives(ev.q, L, g0, grid, fc, mc, R)
            else:
                # the base turns the rod rigidly about the insertion axis a through r_0: the nodes move by
                # a x (r - r_0) and turn by a, and the world-fixed forces look turned by -a to the rod (frame
                # invariance of Q_e), so dQ_e/dtheta is the Q_e of -a x (n, m)
                a = g0[:3, 0]
                r_u = cross(np.broadcast_to(a, r.shape), r - g0[:3, 3])
                th_u = np.broadcast_to(a, r.shape)
                applied_u, w_u = np.zeros_like(r), np.zeros(c.shape[0])
                moment = self.prepare(L)[4].copy()
                moment[c] += mc
                S_u = self._generalized_load(kin, grid, -cross(np.broadcast_to(a, r.shape), ev.node_force),
                                             -cross(np.broadcast_to(a, r.shape), moment))

            def contact_change(dr, dth):
                """Change of the contact nodes' force and moment for node motions (dr, dth) (n+1, 3)."""
                if unit is None:
                    return np.zeros((c.shape[0], 3)), np.zeros((c.shape[0], 3))
                dn = _apply(unit.D, dr[c]) + _apply(unit.D_rot, dth[c])
                dm = _apply(unit.M_r, dr[c]) + _apply(unit.M_rot, dth[c])
                return (weight[:, None] * dn + w_u[:, None] * unit.force,
                        weight[:, None] * dm + w_u[:, None] * unit.moment)

            # dG/du at fixed q: the frozen-force part plus the generalised force of the contact forces' change
            dn_c, dm_c = contact_change(r_u, th_u)
            G_u = S_u + self._generalized_load(kin, grid, _at(c, dn_c, (n_nodes, 3)), _at(c, dm_c, (n_nodes, 3)))
            v = -lu_solve(lu, G_u, check_finite=False)
            dr = P @ v + r_u
            dth = Theta @ v + th_u
            dn_c, dm_c = contact_change(dr, dth)
            dn = applied_u.copy()
            dn[c] += dn_c
            dm = np.zeros((n_nodes, 3))
            dm[c] = dm_c
            out[:3, k] = dn.sum(axis=0)
            out[3:, k] = (cross(dr, ev.node_force) + cross(r - g0[:3, 3], dn) + dm).sum(axis=0)
        return out

    def _length_derivatives(self, q, L, g0, grid, fc, mc, R):
        """d/dL at fixed q and fixed world contact forces ``fc`` / moments ``mc``: of the residual, the node
        positions, the applied forces, the contact weights and (as a rotation vector) the node frames ``R``; by
        central differences (``STIFFNESS_LENGTH_STEP``), or by second-order one-sided ones on the side where no
        node is born within two steps (the derivative has a kink at a birth), the step cut where neither works."""
        for h in STIFFNESS_LENGTH_STEP * STIFFNESS_STEP_CUT ** np.arange(STIFFNESS_STEP_CUTS + 1):
            plus = self._frozen_residual(q, L + h, g0, grid, fc, mc)
            minus = self._frozen_residual(q, L - h, g0, grid, fc, mc)
            if plus is not None and minus is not None:
                parts = [(a - b) / (2.0 * h) for a, b in zip(plus, minus)]
                break
            sign, near = (1.0, plus) if plus is not None else (-1.0, minus)
            far = None if near is None else self._frozen_residual(q, L + 2.0 * sign * h, g0, grid, fc, mc)
            if far is not None:
                centre = self._frozen_residual(q, L, g0, grid, fc, mc)
                parts = [sign * (4.0 * b - 3.0 * a - c) / (2.0 * h) for a, b, c in zip(centre, near, far)]
                break
        else:
            raise ValueError(f"device stiffness: the grid changes its nodes within {h:.3g} m of L = {L:.9g} m on "
                             f"both sides")
        S_u, r_u, applied_u, w_u, dR = parts
        skew = dR @ np.swapaxes(R, 1, 2)
        th_u = 0.5 * np.stack((skew[:, 2, 1] - skew[:, 1, 2], skew[:, 0, 2] - skew[:, 2, 0],
                               skew[:, 1, 0] - skew[:, 0, 1]), axis=1)
        return S_u, r_u, applied_u, w_u, th_u

    def _frozen_residual(self, q, inserted_length, g0, grid, contact_force, contact_moment):
        """G at (q, L, g0) with the contact nodes' forces and moments held at the given world values (the
        applied loads are those of L), and the node positions, applied forces, contact weights and rotations
        there, at the nodes of ``grid`` (L's grid may have a breakpoint node more or less, where a section or
        the pre-shaped tip starts at a contact node); None where L's grid has other contact nodes or L is beyond
        the catheter's length."""
        if not 0.0 < inserted_length <= self.rod.length:
            return None                      # the catheter's full length is in: the difference is one-sided
        other, K, _, applied, moment = self.prepare(inserted_length, keep=False)
        if other.contact.shape != grid.contact.shape:
            return None
        # the nodes of ``grid`` in L's grid, by distance from the insertion point (each moves by at most the step)
        d, d_other = grid.X - grid.s, other.X - other.s
        idx = np.clip(np.searchsorted(d_other, d), 1, d_other.size - 1)
        idx -= d - d_other[idx - 1] < d_other[idx] - d
        tolerance = 4.0 * abs(inserted_length - grid.inserted_length) + 1e-12
        if np.any(np.abs(d_other[idx] - d) > tolerance) or not np.array_equal(idx[grid.contact], other.contact):
            return None
        kin = forward(q, other, g0, derivatives=False, compiled=self.compiled)
        force = applied.copy()
        force[other.contact] += contact_force
        moment = moment.copy()
        moment[other.contact] += contact_moment
        G = K @ q + self._generalized_load(kin, other, force, moment)
        weight = np.ones(grid.contact.shape[0]) if other.contact_weight is None else other.contact_weight
        return G, kin.positions[idx], applied[idx], weight, kin.rotations[idx]

    def _generalized_load(self, kin, grid, force, moment):
        """The ``Q_e`` (5.20) of world forces and moments (n+1, 3) on the nodes of ``kin`` (a linear map)."""
        f = np.concatenate((cross(kin.positions, force) + moment, force), axis=1)
        W = np.cumsum(f[::-1], axis=0)[::-1][1:]
        return -generalized_force(kin, grid, W, compiled=self.compiled)

    def residual_norms(self, ev: Evaluation, inserted_length: float) -> tuple[float, float]:
        """``|G|_{K^-1}`` and the relative residual ``|G|_{K^-1} / (|Kq|_{K^-1} + |Q_e|_{K^-1} + floor)``
        (energy norms, so strains of every kind are weighed by their stiffness; the floor is the
        norm of a 1e-9 strain, for a rod at rest)."""
        _, K, chol, _, _ = self.prepare(inserted_length)
        G = ev.residual
        # one solve for both right-hand sides; NaN passes through as NaN (the callers test finiteness)
        solved = cho_solve(chol, np.stack((G, ev.Qe), axis=1), check_finite=False)
        gn = math.sqrt(max(float(G @ solved[:, 0]), 0.0))
        scale = math.sqrt(max(float(ev.q @ K @ ev.q), 0.0)) + math.sqrt(max(float(ev.Qe @ solved[:, 1]), 0.0))
        return gn, gn / (scale + 1e-9 * math.sqrt(float(np.trace(K))))

    # -- fictitious-time integration (the thesis method) -----------------------------------------
    def integrate(self, q0, t_span, boundary, damping: float, method: str = "BDF",
                  jacobian: str = "analytic", t_eval=None, rtol: float = 1e-3, atol: float = 1e-6,
                  anchors=None, max_wall_time: float | None = None, breakpoints=()):
        """Integrate (5.21) ``qdot = -(mu~ K)^{-1} G(q, t)`` with scipy's solve_ivp.

        Args:
            q0: initial generalised coordinates (n,).
            t_span: (t0, t1), fictitious time (s).
            boundary: ``t -> (inserted_length, g0)``: the insertion s(t) and base pose (§5.5).
            damping: mu~ (5.13), > 0.
            method: ``"BDF"``, ``"Radau"`` (implicit) or ``"RK45"`` (explicit).
            jacobian: ``"analytic"`` (5.22)-(5.35) or ``"numerical"`` (scipy's finite differences).
            t_eval: times at which to store the solution (solve_ivp's ``t_eval``), or None.
            rtol: relative tolerance (scipy's default, as in the thesis).
            atol: absolute tolerance (scipy's default, as in the thesis).
            anchors: friction anchors held during the integration (see :meth:`evaluate`), or None.
            max_wall_time: wall-clock budget (s), or None.
            breakpoints: times where s(t) or the base motion has a kink (e.g. T/2 where insertion
                turns into removal); the integration restarts there so no step straddles it.

        Returns the ``OdeResult`` of solve_ivp (with nfev / njev summed over the pieces), or None
        when ``max_wall_time`` (s) ran out (a deterministic, resumable flow with a work count is :meth:`flow`).
        """
        if not (damping > 0):
            raise ValueError(f"solver.damping: must be > 0 (got {damping!r})")
        if method not in ("BDF", "Radau", "RK45", "LSODA"):
            raise ValueError(f"solver.method: must be one of BDF, Radau, RK45, LSODA (got {method!r})")
        if jacobian not in ("analytic", "numerical"):
            raise ValueError(f"solver.jacobian: must be 'analytic' or 'numerical' (got {jacobian!r})")
        start = time.perf_counter()

        class _Timeout(RuntimeError):
            pass

        def charge():
            if max_wall_time is not None and time.perf_counter() - start > max_wall_time:
                raise _Timeout()

        rhs, jac = self._flow_functions(boundary, damping, anchors, charge)

        kwargs = {}
        if method in ("BDF", "Radau", "LSODA") and jacobian == "analytic":
            kwargs["jac"] = jac
        t0, t1 = t_span
        cuts = [t0] + sorted(b for b in breakpoints if t0 < b < t1) + [t1]
        y = np.asarray(q0, dtype=float)
        pieces = []
        try:
            for a, b in zip(cuts[:-1], cuts[1:]):
                te, appended = None, False
                if t_eval is not None:
                    te = np.asarray(t_eval, dtype=float)
                    te = te[(te >= a) & ((te < b) if b < t1 else (te <= b))]
                    if te.size == 0 or te[-1] != b:                  # the state to restart from
                        te, appended = np.append(te, b), True
                sol = solve_ivp(rhs, (a, b), y, method=method, t_eval=te, rtol=rtol, atol=atol, **kwargs)
                y = sol.y[:, -1]
                if appended and sol.t.size and sol.t[-1] == b:
                    sol.t, sol.y = sol.t[:-1], sol.y[:, :-1]
                pieces.append(sol)
                if not sol.success:
                    break
        except _Timeout:
            return None
        if len(pieces) == 1:
            return pieces[0]
        out = pieces[-1]
        out.t = np.concatenate([p.t for p in pieces])
        out.y = np.concatenate([p.y for p in pieces], axis=1)
        out.nfev = sum(p.nfev for p in pieces)
        out.njev = sum(p.njev for p in pieces)
        out.nlu = sum(p.nlu for p in pieces)
        out.success = all(p.success for p in pieces)
        return out

    def _flow_functions(self, boundary, damping: float, anchors, charge):
        """The right-hand side of (5.21) and its analytic Jacobian for scipy's integrators, each calling
        ``charge()`` first (a budget's hook)."""
        inv_mu = 1.0 / damping

        def rhs(t, q):
            charge()
            L, g0 = boundary(t)
            with np.errstate(all="ignore"):   # an explicit trial stage may blow up; scipy rejects it
                ev = self.evaluate(q, L, g0, anchors, jacobian=False)
                _, _, chol, _, _ = self.prepare(L)
                return -inv_mu * cho_solve(chol, ev.residual, check_finite=False)

        def jac(t, q):
            charge()
            L, g0 = boundary(t)
            with np.errstate(all="ignore"):
                ev = self.evaluate(q, L, g0, anchors, jacobian=True)
                self.nfev -= 1
                _, _, chol, _, _ = self.prepare(L)
                return -inv_mu * cho_solve(chol, ev.jacobian, check_finite=False)

        return rhs, jac

    def flow(self, q0: np.ndarray, duration: float, inserted_length: float, g0: np.ndarray, damping: float,
             anchors=None, rtol: float = 1e-6, atol: float = 1e-9):
        """The damped flow of (5.21) at a fixed device pose as a resumable integrator: scipy's ``BDF`` with the
        analytic Jacobian from ``q0`` over ``duration`` (s of fictitious time), advanced by the caller one
        ``step()`` at a time (so that a relaxation can be spread over several ticks). Its ``work`` attribute
        counts the residual evaluations and Jacobians it has made; where its ``work_limit[0]`` is set (None: no
        limit), an evaluation or Jacobian that would take ``work[0]`` past it raises :class:`FlowInterrupted`
        instead, in the middle of a step (:func:`interruptible_step` undoes such a step)."""
        from scipy.integrate import BDF

        work = [0]
        limit = [None]            # the integrator's work_limit, also read while BDF's constructor evaluates

        def charge():
            # an evaluation or a Jacobian: the units of a tick's work budget
            if limit[0] is not None and work[0] >= limit[0]:
                raise FlowInterrupted(f"flow work limit of {limit[0]} reached")
            work[0] += 1

        rhs, jac = self._flow_functions(lambda t: (inserted_length, g0), damping, anchors, charge)
        solver = BDF(rhs, 0.0, np.asarray(q0, dtype=float), float(duration), jac=jac, rtol=rtol, atol=atol)
        solver.work = work
        solver.work_limit = limit
        return solver

    # -- per-tick equilibrium (real-time path) ------------------------------------------------------
    def _attraction_convexification(self, ev: Evaluation):
        """Positive correction to the Newton tangent for nodes in the SiLU's attraction well.

        For ``z phi < -1.28`` the activation (5.16) decreases with the penetration, so a node there
        adds a negative normal stiffness ``lambda a'(phi) grad(phi) grad(phi)^T`` (down to -0.1 lambda,
        thousands of times the bending stiffness of a catheter tip). A Newton step from such a
        state - a tip grazing the wall with almost no force, where the predictor often lands -
        points away from the wall and stalls. Adding ``lambda max(-a', 0) grad(phi) grad(phi)^T``
        (a modified Newton tangent) removes the negative part; the residual and its exact Jacobian
        are unchanged, so the converged equilibrium is the same. A node can rest in the well (held
        by the rod between nodes), where only the exact tangent converges quadratically, so the
        solver applies this far from convergence only (``CONVEXIFY_ABOVE``). Returns 0 where no
        node is in the well."""
        if ev.gap_jacobian is None:
            return 0.0
        _, da = activation(ev.gap, self.contact.activation, self.contact.law)
        well = np.flatnonzero(da < 0.0)
        if well.size == 0:
            return 0.0
        Jg = ev.gap_jacobian[well]
        return (Jg.T * (-self.contact.stiffness * da[well])) @ Jg

    def equilibrium(self, q0: np.ndarray, inserted_length: float, g0: np.ndarray,
                    anchors: np.ndarray | None = None,
                    settings: SolverSettings | None = None, max_work: int | None = None,
                    resume: Watchdog | None = None) -> EquilibriumResult:
        """Solve G(q) = 0 from ``q0`` by pseudo-transient continuation (implicit Euler in pseudo-time
        with the K-scaled mass ``K/tau``, tau grown as the residual falls; tau -> inf is Newton)
        with a backtracking line search on ``|G|_{K^-1}``; where that search stalls or fails, once per solve,
        ``WATCHDOG_STEPS`` full Newton steps accepted whatever the residual (a root they reach is kept only if
        it is stable under the flow (5.21) and within ``WATCHDOG_MAX_MOVE``), then the search again from the
        best iterate. ``max_work`` bounds
        the residual evaluations plus Jacobians of the call (None: only ``settings.max_iterations`` does); a
        solve it stops is ``exhausted``, with the best accepted iterate, and with watchdog steps under way
        their state in ``resume``, which a call with the same pose and anchors continues. Never raises for a
        failed solve: the result says ``converged=False``."""
        settings = settings or SolverSettings()
        _, K, _, _, _ = self.prepare(inserted_length)
        work0 = self.nfev + self.njev
        norm_of = lambda e: self.residual_norms(e, inserted_length)  # noqa: E731
        watchdog = resume
        watched = resume is not None          # the watchdog is tried once per solve (and its resumptions)
        if watchdog is None:
            q = np.array(q0, dtype=float)
            ev = self.evaluate(q, inserted_length, g0, anchors, jacobian=False, keep_contact_derivatives=True)
        else:
            q, ev = watchdog.evaluation.q, watchdog.evaluation
        start_positions = ev.kin.positions if watchdog is None else watchdog.start_positions
        tau = settings.pseudo_step

        def work_left():
            return math.inf if max_work is None else max_work - (self.nfev + self.njev - work0)

        gn, rel = norm_of(ev)
        it = 0
        failures = 0
        message = ""
        out_of_work = False
        last_jacobian = None
        # the watchdog's steps come on top of settings.max_iterations (the work budget bounds them): begun late in
        # a solve they would otherwise be cut short, and their work lost
        while rel > settings.tolerance and (it < settings.max_iterations or watchdog is not None):
            if work_left() < (1 if ev.jacobian is not None else 2):    # a Jacobian and at least one trial
                out_of_work = True
                break
            it += 1
            self.add_jacobian(ev)        # only where another iteration is needed
            if not np.all(np.isfinite(ev.jacobian)):
                message = "non-finite Jacobian"
                break
            last_jacobian = ev.jacobian
            if watchdog is not None:
                q, ev, gn, rel, watchdog = self._watchdog_step(watchdog, ev, inserted_length, g0, anchors)
                continue
            A = ev.jacobian + K / tau
            if rel > CONVEXIFY_ABOVE:
                A = A + self._attraction_convexification(ev)
            try:
                dq = -lu_solve(lu_factor(A, check_finite=False), ev.residual, check_finite=False)
            except (ValueError, np.linalg.LinAlgError):
                message = "singular tangent"
                break
            step = _contact_step_limit(ev, dq, self.contact.activation)
            accepted = False
            for _ in range(8):
                if work_left() < 1:
                    out_of_work = True
                    break
                trial = self.evaluate(q + step * dq, inserted_length, g0, anchors, jacobian=False,
                                      keep_contact_derivatives=True)
                if np.all(np.isfinite(trial.residual)):
                    tgn, trel = norm_of(trial)
                    if tgn <= (1.0 - 1e-4 * step) * gn or trel <= settings.tolerance:
                        accepted = True
                        break
                step *= 0.5
            if out_of_work:
                break
            if not accepted:
                if not watched and WATCHDOG_STEPS > 0 and rel < WATCHDOG_BELOW:
                    watched = True
                    watchdog = Watchdog(ev, ev, gn, rel, WATCHDOG_STEPS, start_positions)
                    continue
                tau *= 0.1          # more pseudo-time damping: closer to a gradient step
                failures += 1
                if tau < 1e-8 or failures >= LINE_SEARCH_FAILURES:
                    message = "line search failed"
                    break
                continue
            failures = 0
            q = trial.q
            stalled = tgn > 0.5 * gn and step < 0.5
            if stalled and not watched and WATCHDOG_STEPS > 0 and settings.tolerance < trel < WATCHDOG_BELOW:
                watched = True
                watchdog = Watchdog(trial, trial, tgn, trel, WATCHDOG_STEPS, start_positions)
            elif stalled:
                # stagnation (typically a fold: the branch ends as contact moves between nodes):
                # follow the damped flow of (5.21) instead of Newton until a new branch is reached
                tau = max(tau * 0.05, 1e-9)
            else:                      # switched evolution relaxation: tau grows as |G| falls
                tau = min(tau * max(gn / max(tgn, 1e-300), 1.0) * (2.0 if step == 1.0 else 1.0), 1e12)
            ev = trial
            gn, rel = tgn, trel
        converged = bool(rel <= settings.tolerance and np.all(np.isfinite(q)))
        if converged and watched:
            moved = float(np.max(np.linalg.norm(ev.kin.positions - start_positions, axis=1)))
            if moved > WATCHDOG_MAX_MOVE:
                converged = False
                message = (f"the watchdog's Newton steps reached an equilibrium {moved * 1e3:.3g} mm away, further "
                           f"than {WATCHDOG_MAX_MOVE * 1e3:g} mm: the damped flow chooses the branch")
            elif not self._stable(last_jacobian, K):
                converged = False
                message = (f"the watchdog's Newton steps reached an equilibrium that is unstable under the damped "
                           f"flow (residual {rel:.3g})")
        resume_state = None
        if watchdog is not None and not converged and not message:
            # stopped by the work or iteration budget with watchdog steps under way: show the best iterate,
            # carry the steps
            resume_state = watchdog
            q, ev = watchdog.best_evaluation.q, watchdog.best_evaluation
            gn, rel = watchdog.best_norm, watchdog.best_residual
        exhausted = not converged and not message
        if exhausted:
            message = (f"work budget of {max_work} evaluations spent after {it} iterations (residual {rel:.3g})"
                       if out_of_work else
                       f"no convergence in {settings.max_iterations} iterations (residual {rel:.3g})")
        return EquilibriumResult(q, ev, converged, it, rel, message, exhausted, exhausted and out_of_work,
                                 resume_state)

    def _watchdog_step(self, watchdog: Watchdog, ev: Evaluation, inserted_length: float, g0: np.ndarray,
                       anchors):
        """One non-monotone Newton step (exact tangent, contact-limited, accepted whatever the residual) from
        the watchdog's iterate ``ev`` (its Jacobian computed). Returns (q, evaluation, |G|_{K^-1}, relative
        residual, watchdog): the new iterate and the steps under way, or, once they are spent (or a step
        gives a singular tangent or a non-finite residual), the best iterate seen and None."""
        try:
            dq = -lu_solve(lu_factor(ev.jacobian, check_finite=False), ev.residual, check_finite=False)
            ok = bool(np.all(np.isfinite(dq)))
        except (ValueError, np.linalg.LinAlgError):
            ok = False
        trial = None
        if ok:
            step = _contact_step_limit(ev, dq, self.contact.activation)
            trial = self.evaluate(ev.q + step * dq, inserted_length, g0, anchors, jacobian=False,
                                  keep_contact_derivatives=True)
            ok = bool(np.all(np.isfinite(trial.residual)))
        if ok:
            gn, rel = self.residual_norms(trial, inserted_length)
            best = gn < watchdog.best_norm
            watchdog = replace(watchdog, evaluation=trial, steps_left=watchdog.steps_left - 1,
                               **({"best_evaluation": trial, "best_norm": gn, "best_residual": rel} if best else {}))
            if watchdog.steps_left > 0:
                return trial.q, trial, gn, rel, watchdog
        best = watchdog.best_evaluation
        return best.q, best, watchdog.best_norm, watchdog.best_residual, None

    @staticmethod
    def _stable(jacobian: np.ndarray | None, K: np.ndarray) -> bool:
        """Whether an equilibrium with (nearly) this tangent dG/dq is stable under the damped flow (5.21)
        ``mu K qdot = -G``: every eigenvalue of K^-1 dG/dq has a real part above ``-STABILITY_TOLERANCE`` times
        their largest modulus. True without a tangent (no Newton step was taken)."""
        if jacobian is None:
            return True
        eig = np.linalg.eigvals(np.linalg.solve(K, jacobian))
        if not np.all(np.isfinite(eig)):
            return False
        return bool(eig.real.min() >= -STABILITY_TOLERANCE * np.abs(eig).max())


class FlowInterrupted(Exception):
    """A flow integrator's evaluation would have passed its ``work_limit`` (:meth:`QuasiStaticRod.flow`)."""


def interruptible_step(flow, work_limit: int | None) -> tuple[bool, str | None]:
    """One ``step()`` of a :meth:`QuasiStaticRod.flow` integrator that stops where its work counter would pass
    ``work_limit`` (None: no limit). Returns (stepped, the step's message). A step stopped half-way is undone:
    the integrator's state (its arrays copied, as scipy's BDF changes its difference table in place) is put back
    as it was before the step, so the step is taken again, whole, from the same state by the next call, and the
    path does not depend on where the budget fell. The work spent on it stays counted in ``flow.work``."""
    if work_limit is None:
        return True, flow.step()
    saved = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(flow).items()
             if k not in ("work", "work_limit") and not callable(v)}
    flow.work_limit[0] = work_limit
    try:
        return True, flow.step()
    except FlowInterrupted:
        for k, v in saved.items():
            setattr(flow, k, v)
        return False, None
    finally:
        flow.work_limit[0] = None


def _apply(D, x):
    """Batched D @ x for (M, 3, 3) derivatives (None: zero) and (M, 3) motions."""
    return np.zeros_like(x) if D is None else np.einsum("mij,mj->mi", D, x)


def _at(nodes, values, shape):
    """An array of ``shape`` with ``values`` at rows ``nodes`` and zero elsewhere."""
    out = np.zeros(shape)
    out[nodes] = values
    return out


def _scale(res, weight: np.ndarray) -> None:
    """Scale a contact response by per-node weights (M,), in place."""
    res.force = res.force * weight[:, None]
    res.moment = res.moment * weight[:, None]
    for name in ("D", "D_rot", "M_r", "M_rot"):
        value = getattr(res, name)
        if value is not None:
            setattr(res, name, value * weight[:, None, None])


def _contact_step_limit(ev: Evaluation, dq: np.ndarray, activation: float) -> float:
    """Largest step fraction (<= 1) for which the linearised gap of every contact node grows to at
    most ``max(4 gap, gap + 4/z, 4/z)``. Penalty contact is far stiffer than the rod, so a full
    Newton step from a node just off the wall (where the tangent sees no contact) would drive it
    deep into the wall; limiting the predicted penetration lets the next iteration see the contact
    stiffness. Once the active set is right the limit is inactive and Newton converges
    quadratically."""
    if ev.gap_jacobian is None:
        return 1.0
    gap = ev.gap
    rate = ev.gap_jacobian @ dq
    if ev.peaks is not None and ev.peaks.gap_jacobian is not None and ev.peaks.left.size:
        gap = np.concatenate((gap, ev.peaks.peaks.gap))
        rate = np.concatenate((rate, ev.peaks.gap_jacobian @ dq))
    allowed = np.maximum.reduce([4.0 * gap, gap + 4.0 / activation, np.full_like(gap, 4.0 / activation)])
    grow = rate > 0
    if not np.any(grow):
        return 1.0
    alpha = np.min((allowed[grow] - gap[grow]) / rate[grow])
    return float(min(1.0, max(alpha, 1e-6)))
