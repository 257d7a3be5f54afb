"""Static clamped-free Cosserat rod by Chebyshev stress collocation (thesis §3.3-3.4), with its analytic Jacobian.

Unknowns: the stress wrench at the m Chebyshev nodes, ``Lambda_m = (Lambda(tau_1), ..., Lambda(tau_m))`` (6, m)
(3.14), as ``x = vec(Lambda_m)`` (node after node, 6m). The stress between nodes is ``Lambda_m Phi(X)`` (3.16) and
the strain ``xi = H^-1 Lambda + xi_o`` (3.11), affine in x, so the shared Magnus kinematics of
:mod:`catheter_sim_ros.kinematics` give the poses g(X) and their exact world-frame Jacobian with respect to x in one
forward pass (no per-column arc-length integration, which §3.6 found to be two thirds of the thesis' time).

Residual (3.20) in the static case, with the balance (2.9) ``Lambda' = ad_xi^T Lambda - Fbar``:

    R_k = ad_{xi(tau_k)}^T Lambda(tau_k) - Fbar(tau_k) - (Lambda_m D_m)_k,   k = 1 .. m-1,
    R_m = Lambda(tau_m) - F_+,

where ``Fbar`` (per unit length) and ``F_+`` are in the cross-section (mobile) frame: follower loads directly, loads
given in the world frame (gravity, a world-frame tip force or moment) rotated by R(tau_k)^T, which is where the
kinematics enter the residual. Wrenches are (moment, force), as everywhere in the package.

Jacobian, exact for the discrete map: the local part is ``ad_xi^T + coad(Lambda) H^-1`` on the node's own block and
``-D_m[j, k] I_6`` from the differentiation matrix; a world-frame load w adds ``-R^T hat(w) J_omega`` with J_omega the
angular rows of the spatial Jacobian at the node (``delta(R^T w) = R^T hat(w) omega``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .chebyshev import NODE_SETS, ChebyshevGrid
from .kinematics import DEFAULT_MAX_SEGMENT_LENGTH, GAUSS_FRACTIONS, Grid, forward, split_to_length
from .lie import Ad_inv, ad, coad_matrix, hat3
from .newmark import Newmark, NewmarkState
from .newton import JacobianReuse, NewtonOutcome, newton, simplified_newton
from .rod import RodModel
from .rod_motion import EndBasis, fluid_drag, rod_motion

__all__ = ["CollocationLoads", "StaticCollocation", "DynamicCollocation", "CollocationEvaluation",
           "CollocationResult", "CollocationSettings",
           "parse_settings", "make_stepper"]


#: Most Chebyshev nodes per piece: the thesis went to 200 (its rubber rod); ours needs more there (the Jacobian is
#: dense, 6m x 6m: 3000 x 3000 at 500, 70 MB).
MAX_POINTS = 500


def _vector(value, n: int, key: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"loads.{key}: must be a list of {n} finite numbers (got {value!r})")
    return v


@dataclass(frozen=True)
class CollocationLoads:
    """Loads on a clamped-free rod.

    Attributes:
        gravity: world-frame acceleration (m/s^2) on the rod's weight.
        tip_force / tip_moment: world-frame tip force (N) and moment (N m).
        follower_tip_wrench: tip wrench (moment N m, force N) in the tip's cross-section frame (it turns with the tip).
        follower_distributed_wrench: wrench per length (N m/m, N/m) in the local cross-section frames.
        distributed_wrench: world-frame wrench per length (N m/m, N/m) (3.27), e.g. a drag or a magnetic load.
    """

    gravity: tuple = (0.0, 0.0, 0.0)
    tip_force: tuple = (0.0, 0.0, 0.0)
    tip_moment: tuple = (0.0, 0.0, 0.0)
    follower_tip_wrench: tuple = (0.0,) * 6
    follower_distributed_wrench: tuple = (0.0,) * 6
    distributed_wrench: tuple = (0.0,) * 6

    _KEYS = (("gravity", 3), ("tip_force", 3), ("tip_moment", 3), ("follower_tip_wrench", 6),
             ("follower_distributed_wrench", 6), ("distributed_wrench", 6))

    def __post_init__(self) -> None:
        for key, n in self._KEYS:
            _vector(getattr(self, key), n, key)

    def scaled(self, factor: float) -> "CollocationLoads":
        """The same loads times ``factor`` (load stepping)."""
        return CollocationLoads(*(tuple(factor * np.asarray(getattr(self, k), dtype=float)) for k, _ in self._KEYS))

    @classmethod
    def from_scene(cls, loads) -> "CollocationLoads":
        """The loads of a scene (:class:`catheter_sim_ros.quasi_static.Loads`)."""
        return cls(loads.gravity, loads.tip_force, loads.tip_moment, loads.follower_tip_wrench,
                   distributed_wrench=loads.distributed_wrench)

    def force_scale(self, length: float, mass: float) -> float:
        """The loads' size as a force (N) on a free length ``length`` (m) of mass ``mass`` (kg): the largest of
        the forces, the moments over the length and the distributed loads times it (the solvers' convergence
        tests are relative to it)."""
        return float(max(np.linalg.norm(self.tip_moment) / length, np.linalg.norm(self.tip_force),
                         mass * np.linalg.norm(self.gravity), np.linalg.norm(self.follower_tip_wrench[:3]) / length,
                         np.linalg.norm(self.follower_tip_wrench[3:]),
                         np.linalg.norm(self.follower_distributed_wrench) * length,
                         np.linalg.norm(self.distributed_wrench) * length))

    @property
    def world(self) -> bool:
        """Whether any load is given in the world frame (then the residual depends on the rotations)."""
        keys = ("gravity", "tip_force", "tip_moment", "distributed_wrench")
        return any(np.any(np.asarray(getattr(self, k)) != 0) for k in keys)


@dataclass
class CollocationEvaluation:
    """R(x) and what a state needs at one x: the residual (6m,), the Jacobian (6m, 6m) or None, the stress at the
    nodes (6, m), the kinematic node poses (n+1, 4, 4) and the index of the Chebyshev nodes among them."""

    x: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray | None
    stress: np.ndarray
    poses: np.ndarray
    node_index: np.ndarray


@dataclass
class CollocationResult(NewtonOutcome):
    """A solved (or attempted) equilibrium or time step; never raised, ``converged`` says."""

    @property
    def stress(self) -> np.ndarray:
        """Lambda_m (6, m), mobile frame."""
        return self.evaluation.stress

    @property
    def tip_pose(self) -> np.ndarray:
        return self.evaluation.poses[-1]

    @property
    def base_wrench(self) -> np.ndarray:
        """Wrench (moment about the clamp point, force) the rod applies to the clamp, world frame: Lambda(0), the
        stress the rod beyond X = 0 exerts across the clamped section, rotated out of the base frame."""
        R = self.evaluation.poses[0, :3, :3]
        lam = self.evaluation.stress[:, 0]
        return np.concatenate((R @ lam[:3], R @ lam[3:]))


@dataclass(frozen=True)
class StaticCollocation:
    """The static clamped-free rod of thesis §3.4 on Chebyshev nodes.

    Beyond the thesis, the rod is cut at its breakpoints (section ends, the start of every tip arc) into pieces,
    each with its own m Chebyshev nodes (a spectral-element collocation): there the strain jumps with H or xi_o
    and Lambda' with it, and one global polynomial through such a kink oscillates (a J-tipped rod under a tip force
    was off by 1-3 % of its length at m = 8..64, not converging); piece by piece the stress is smooth and the
    method converges spectrally again. The last node of a piece carries the continuity of Lambda with the next
    piece instead of the balance, the last one of the rod the tip condition; a uniform rod is one piece, exactly
    the thesis' method.

    Args:
        rod: sections (stiffness, density) and pre-shaped tip (reference strain).
        points: Chebyshev nodes m per piece, in [2, 500].
        loads: applied loads.
        base: clamp pose (4, 4), the pose of the section at ``start``.
        max_segment_length: largest segment of the kinematic grid (m), > 0.
        start: material coordinate of the clamp (m), in [0, l): the rod from there to the tip is free (a catheter
            inserted by l - start).
        node_set: Chebyshev nodes, ``"lobatto"`` (default) or the thesis' ``"roots"`` (3.8); see
            :mod:`catheter_sim_ros.chebyshev` for why the default is stabler in dynamics.
    """

    rod: RodModel
    points: int = 12
    loads: CollocationLoads = field(default_factory=CollocationLoads)
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    max_segment_length: float = DEFAULT_MAX_SEGMENT_LENGTH
    start: float = 0.0
    node_set: str = "lobatto"
    pieces: tuple = field(init=False, repr=False)
    nodes: np.ndarray = field(init=False, repr=False)
    grid: Grid = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.points, (int, np.integer)) and 2 <= self.points <= MAX_POINTS):
            raise ValueError(f"collocation.points: must be an integer in [2, {MAX_POINTS}] (got {self.points!r})")
        base = np.asarray(self.base, dtype=float)
        if base.shape != (4, 4) or not np.allclose(base[:3, :3].T @ base[:3, :3], np.eye(3), atol=1e-9):
            raise ValueError("collocation base: must be a 4x4 homogeneous transform with a rotation block")
        object.__setattr__(self, "base", base)
        l = self.rod.length
        s0 = float(self.start)
        if not (math.isfinite(s0) and 0.0 <= s0 < l):
            raise ValueError(f"collocation start: must be in [0, {l}) m (got {self.start!r})")
        bps = self.rod.breakpoints()
        ends = np.concatenate(([s0], bps[bps > s0 + 1e-12 * l], [l]))
        m = int(self.points)
        pieces = tuple((float(a), ChebyshevGrid(m, float(b - a), self.node_set))
                       for a, b in zip(ends[:-1], ends[1:]))
        object.__setattr__(self, "pieces", pieces)
        # a + (b - a) need not round to b: put each piece's last node exactly on the next piece's first, so that the
        # two share one kinematic node instead of leaving a segment of rounding length between them
        nodes = np.concatenate([np.append(a + cheb.nodes[:-1], b) for (a, cheb), b in zip(pieces, ends[1:])])
        object.__setattr__(self, "nodes", nodes)
        # H, xi_o and rho A are constant on a piece: take them at its middle (a node on a breakpoint is ambiguous)
        mids = np.repeat([a + 0.5 * cheb.length for a, cheb in pieces], m)
        object.__setattr__(self, "_node_compliance", 1.0 / self.rod.hookean(mids))
        object.__setattr__(self, "_node_reference", self.rod.reference_strain(mids))
        object.__setattr__(self, "_node_density", self.rod.linear_density(mids))
        # kinematic nodes: the collocation nodes (and so the breakpoints) and any point a subclass samples (the
        # contact points of ch. 4), split to the segment length
        extra = np.asarray(self._kinematic_points(), dtype=float)
        X = split_to_length(np.unique(np.concatenate((nodes, extra[(extra > s0) & (extra < l)]))),
                            self.max_segment_length)
        h = np.diff(X)
        Xg = X[:-1, None] + h[:, None] * GAUSS_FRACTIONS[None, :]
        mid = 0.5 * (X[:-1] + X[1:])
        piece_of = np.searchsorted(ends[1:-1], mid, side="right")          # each segment lies in one piece
        P = np.zeros((h.size, 2, len(pieces) * m))                          # Phi_j of its piece at the Gauss points
        for p, (a, cheb) in enumerate(pieces):
            sel = piece_of == p
            P[sel, :, p * m:(p + 1) * m] = cheb.basis(Xg[sel].ravel() - a).reshape(-1, 2, m)
        compliance = 1.0 / self.rod.hookean(mid)
        Phi_g = np.zeros((h.size, 2, 6, len(pieces) * m, 6))
        for c in range(6):                                                 # xi_c = H_c^-1 sum_j Lambda_m[c, j] Phi_j
            Phi_g[:, :, c, :, c] = compliance[:, None, c, None] * P
        grid = Grid(s0, X, h, np.searchsorted(X, nodes), Phi_g.reshape(h.size, 2, 6, 6 * len(pieces) * m),
                    self.rod.reference_strain(mid), l, strain_shapes=(P, compliance))
        object.__setattr__(self, "grid", grid)
        # the node equations: balance, except at the last node of each piece (continuity / the tip condition)
        D = np.zeros((nodes.size, nodes.size))
        for p, (_, cheb) in enumerate(pieces):
            D[p * m:(p + 1) * m, p * m:(p + 1) * m] = cheb.differentiation
        object.__setattr__(self, "_differentiation", D)
        last = np.arange(1, len(pieces) + 1) * m - 1
        object.__setattr__(self, "_interface", last[:-1])
        object.__setattr__(self, "_balance", np.setdiff1d(np.arange(nodes.size), last))
        # dimensionless rows: a balance row (a stress rate) times its piece's length, moments over the free length.
        # A piece a few micrometres long (the clamp just past a breakpoint) has a differentiation matrix of order
        # m^2 / length; unscaled, its rounding noise set a residual floor above the tolerance.
        per_node = np.ones(nodes.size)
        per_node[self._balance] = np.repeat([cheb.length for _, cheb in pieces], m)[self._balance]
        units = np.array([1.0 / (l - s0)] * 3 + [1.0] * 3)
        object.__setattr__(self, "_row_scale", (per_node[:, None] * units[None, :]).ravel())

    def _kinematic_points(self) -> np.ndarray:
        """Material coordinates (m) beyond the collocation nodes where the kinematic grid needs a node: none."""
        return np.zeros(0)

    @property
    def size(self) -> int:
        """6 m (number of pieces) unknowns."""
        return 6 * self.nodes.size

    def stress_at(self, x: np.ndarray, X) -> np.ndarray:
        """The stress Lambda(X) (n, 6) of the unknowns x at material coordinates X (n,), each X clamped to the
        rod's free part and interpolated on its piece (3.16)."""
        X = np.clip(np.atleast_1d(np.asarray(X, dtype=float)), self.pieces[0][0], self.rod.length)
        lam = np.asarray(x, dtype=float).reshape(len(self.pieces), -1, 6)
        ends = np.array([a for a, _ in self.pieces[1:]])
        which = np.searchsorted(ends, X, side="right")
        out = np.empty((X.size, 6))
        for p, (a, cheb) in enumerate(self.pieces):
            sel = which == p
            if np.any(sel):
                out[sel] = cheb.basis(X[sel] - a) @ lam[p]
        return out

    def evaluate(self, x: np.ndarray, loads: CollocationLoads | None = None, jacobian: bool = True
                 ) -> CollocationEvaluation:
        """R(x) (3.20) and, if asked, dR/dx, for x = vec(Lambda_m) (6 m P,), node after node, piece after piece."""
        return self._evaluate(x, loads or self.loads, jacobian, None)

    def _evaluate(self, x: np.ndarray, loads: CollocationLoads, jacobian: bool, motion) -> CollocationEvaluation:
        """The residual of the static rod, or with ``motion = (x_dot, x_ddot, c_v, c_a)`` of the dynamic one (the
        inertial term of (2.8) at the balance nodes, see :class:`DynamicCollocation`)."""
        n = self.nodes.size
        x = np.asarray(x, dtype=float)
        lam = x.reshape(n, 6)                                           # node k: Lambda(tau_k)
        world = loads.world
        kin = forward(x, self.grid, self.base, derivatives=jacobian and (world or motion is not None))
        idx = self.grid.contact
        R = kin.g[idx, :3, :3]                                         # (n, 3, 3) section frames at the nodes
        Hinv = self._node_compliance
        xi = lam * Hinv + self._node_reference                          # (3.11) at the nodes
        # distributed wrench in the mobile frame (2.9): follower part, then the world force per length (the rod's
        # weight and the distributed wrench) rotated into the section
        dist = np.asarray(loads.distributed_wrench, dtype=float)
        world_force = self._node_density[:, None] * np.asarray(loads.gravity, dtype=float)[None, :] + dist[3:]
        Fbar = np.tile(np.asarray(loads.follower_distributed_wrench, dtype=float), (n, 1))
        Fbar[:, 3:] += np.einsum("kji,kj->ki", R, world_force)
        Fbar[:, :3] += np.einsum("kji,j->ki", R, dist[:3])
        res = np.einsum("kji,kj->ki", ad(xi), lam) - Fbar - (lam.T @ self._differentiation).T
        d_inertial = None
        if motion is not None:
            # (2.8): Lambda' = M eta_dot - ad_eta^T M eta + ad_xi^T Lambda - Fbar
            x_dot, x_ddot, c_v, c_a = motion
            mo = rod_motion(kin.g, kin.J, self._end_basis, x, x_dot, x_ddot, c_v, c_a, derivatives=jacobian)
            inertial, d_inertial = mo.inertial(kin.g[idx], None if kin.J is None else kin.J[idx], idx,
                                               self._node_inertia, self._node_drag)
            res += inertial
        tip_world = np.concatenate((np.asarray(loads.tip_moment, dtype=float), np.asarray(loads.tip_force, float)))
        Rl = R[-1]
        F_plus = np.asarray(loads.follower_tip_wrench, dtype=float) + np.concatenate(
            (Rl.T @ tip_world[:3], Rl.T @ tip_world[3:]))
        i = self._interface
        res[i] = lam[i] - lam[i + 1]                                    # Lambda continuous between pieces
        res[-1] = lam[-1] - F_plus                                      # Lambda(l) = F_+ (2.15)
        jac = None
        if jacobian:
            jac = np.zeros((n, 6, n, 6))
            local = np.swapaxes(ad(xi), 1, 2) + coad_matrix(lam) * Hinv[:, None, :]
            k = np.arange(n)
            jac[k, :, k, :] = local
            jac -= np.einsum("jk,ab->kajb", self._differentiation, np.eye(6))
            if world:
                Jw = kin.J[idx, :3, :]                                  # (n, 3, 6n) spatial angular Jacobian
                jac[:, 3:, :, :] -= (np.swapaxes(R, 1, 2) @ hat3(world_force) @ Jw).reshape(n, 3, n, 6)
                if np.any(dist[:3] != 0):
                    jac[:, :3, :, :] -= (np.swapaxes(R, 1, 2) @ hat3(dist[:3]) @ Jw).reshape(n, 3, n, 6)
            if d_inertial is not None:
                jac += d_inertial.reshape(n, 6, n, 6)
            jac[i] = 0.0
            jac[i, :, i, :] = np.eye(6)
            jac[i, :, i + 1, :] = -np.eye(6)
            jac[-1] = 0.0
            jac[-1, :, -1, :] = np.eye(6)
            if world:
                Jl = kin.J[idx[-1], :3, :]
                jac[-1, :3] -= (Rl.T @ hat3(tip_world[:3]) @ Jl).reshape(3, n, 6)
                jac[-1, 3:] -= (Rl.T @ hat3(tip_world[3:]) @ Jl).reshape(3, n, 6)
            jac = jac.reshape(6 * n, 6 * n)
        return CollocationEvaluation(x, res.ravel(), jac, lam.T.copy(), kin.g, idx)

    def _scale(self, loads: CollocationLoads) -> float:
        """Force scale (N) of the loads for the convergence test (moments divided by the rod length); for an
        unloaded rod a floor of 1e-12 EI / l^2, so that zero loads converge at x = 0."""
        mass = float(np.sum(self.rod.linear_density(0.5 * (self.grid.X[1:] + self.grid.X[:-1])) * self.grid.h))
        l = self.rod.length - self.grid.s
        return max(loads.force_scale(l, mass), 1e-12 * float(self.rod.hookean(np.array([0.0]))[0, 1]) / l ** 2)

    def solve(self, x0: np.ndarray | None = None, loads: CollocationLoads | None = None, tolerance: float = 1e-10,
              max_iterations: int = 50) -> CollocationResult:
        """Newton's method with a backtracking line search on |R| from ``x0`` (default: no stress). The
        residual is made dimensionless row by row (balance rows times their piece's length, moments over the free
        length, all over the load scale); never raises."""
        loads = loads or self.loads
        x = np.zeros(self.size) if x0 is None else np.array(x0, dtype=float)
        return newton(lambda y, jacobian=True: self._evaluate(y, loads, jacobian, None), x,
                      self._row_scale / self._scale(loads), tolerance, max_iterations, CollocationResult)

    def solve_with_load_steps(self, steps: int = 10, tolerance: float = 1e-10,
                              max_iterations: int = 50) -> CollocationResult:
        """Continuation in the load (the thesis' loading steps, §3.5): solve at k/steps of the loads for k = 1 ..
        steps, each warm-started from the previous solution; a step that fails ends it (its result is returned)."""
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"steps: must be an integer >= 1 (got {steps!r})")
        x = np.zeros(self.size)
        result = None
        for k in range(1, steps + 1):
            result = self.solve(x, self.loads.scaled(k / steps), tolerance, max_iterations)
            if not result.converged:
                result.message = f"load step {k}/{steps}: {result.message}"
                return result
            x = result.x
        return result


@dataclass(frozen=True)
class DynamicCollocation(StaticCollocation):
    """The dynamic clamped-free rod of thesis §3.4: the collocation of :class:`StaticCollocation` with the inertial
    term of (2.8) at the balance nodes and the Newmark scheme (3.2)-(3.3) in time.

    The strain is affine in x = vec(Lambda_m) with constant coefficients, so the Newmark scheme on xi is the same
    scheme on x: a step solves for x_{j+1} alone, with ``x_ddot = (x - f_j) / a`` and ``x_dot = b x_ddot + h_j``.
    The clamp is at rest (eta(0) = eta_dot(0) = 0, (2.18)). The velocity and acceleration of the sections are the
    quadratures of :mod:`catheter_sim_ros.rod_motion` on the kinematic grid, with their exact derivatives, so the
    Jacobian (3.21)-(3.31) is analytic and exact for the discrete map.

    Args (beyond :class:`StaticCollocation`'s):
        time_step: Delta t (s), > 0.
        beta, gamma: Newmark parameters (default 1/4, 1/2: no numerical damping, the thesis' choice).
        fluid_viscosity: dynamic viscosity (Pa s, >= 0) of a still fluid round the rod, whose slender-body drag
            (:func:`catheter_sim_ros.rod_motion.fluid_drag`) joins the inertial term; 0 (the thesis' rod): none.
            Blood: :data:`catheter_sim_ros.rod_motion.BLOOD_VISCOSITY`.
    """

    time_step: float = 1e-3
    beta: float = 0.25
    gamma: float = 0.5
    fluid_viscosity: float = 0.0
    newmark: Newmark = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "newmark", Newmark(self.time_step, self.beta, self.gamma))
        m = int(self.points)
        mids = np.repeat([a + 0.5 * cheb.length for a, cheb in self.pieces], m)
        object.__setattr__(self, "_node_inertia", self.rod.inertia(mids))
        if not (math.isfinite(self.fluid_viscosity) and self.fluid_viscosity >= 0):
            raise ValueError(f"fluid_viscosity: must be a finite number >= 0 Pa s (got {self.fluid_viscosity!r})")
        drag = None
        if self.fluid_viscosity > 0:
            drag = fluid_drag(self.rod.contact_radius_at(mids), self.rod.length, self.fluid_viscosity)
        object.__setattr__(self, "_node_drag", drag)
        # the strain basis at both ends of every kinematic segment, with the segment's own piece and material
        X, h = self.grid.X, self.grid.h
        ends = np.array([a for a, _ in self.pieces[1:]])
        mid = 0.5 * (X[:-1] + X[1:])
        piece_of = np.searchsorted(ends, mid, side="right")
        n_nodes = len(self.pieces) * m
        P = np.zeros((h.size, 2, n_nodes))
        dP = np.zeros((h.size, 2, n_nodes))
        for p, (a, cheb) in enumerate(self.pieces):
            sel = piece_of == p
            at = np.stack((X[:-1][sel], X[1:][sel]), axis=1).ravel() - a
            P[sel, :, p * m:(p + 1) * m] = cheb.basis(at).reshape(-1, 2, m)
            dP[sel, :, p * m:(p + 1) * m] = cheb.basis_derivative(at).reshape(-1, 2, m)
        # unknown k * 6 + c is Lambda_c at node k: its shape function is H_c^-1 Phi_k on the node's own piece
        compliance = 1.0 / self.rod.hookean(mid)                           # (n, 6)
        object.__setattr__(self, "_end_basis", EndBasis.factored(h, P, dP, compliance, np.arange(6), True,
                                                                 self.grid.xi_o))

    def energy(self, state: NewmarkState) -> tuple[float, float]:
        """Kinetic and elastic energies of a state, in J: ``1/2 int eta^T M eta dX`` (trapezoid rule on the
        kinematic grid, each segment's halves with its own inertia) and ``1/2 int Lambda^T H^-1 Lambda dX``
        (Gauss-Legendre on every piece, exact for the polynomial stress)."""
        kin = forward(state.x, self.grid, self.base, derivatives=False)
        mo = rod_motion(kin.g, None, self._end_basis, state.x, state.xdot, state.xddot, derivatives=False)
        eta = (Ad_inv(kin.g) @ mo.velocity[..., None])[..., 0]
        X, h = self.grid.X, self.grid.h
        inertia = self.rod.inertia(0.5 * (X[:-1] + X[1:]))
        kinetic = 0.25 * float(np.sum(h[:, None] * inertia * (eta[:-1] ** 2 + eta[1:] ** 2)))
        elastic = 0.0
        xg, wg = np.polynomial.legendre.leggauss(self.points + 1)
        for a, cheb in self.pieces:
            Xq = a + 0.5 * cheb.length * (xg + 1.0)
            lam = self.stress_at(state.x, Xq)
            compliance = 1.0 / self.rod.hookean(np.array([a + 0.5 * cheb.length]))[0]
            elastic += 0.25 * cheb.length * float(np.sum(wg[:, None] * lam * lam * compliance))
        return kinetic, elastic

    def rest_spectrum(self, x: np.ndarray | None = None) -> np.ndarray:
        """The modes of the semi-discrete rod linearised at rest with stress ``x`` (default: none) under its
        loads: the finite s (1/s) of ``(K + s^2 M) v = 0``, K the static Jacobian and M that of the inertial term
        in x_ddot (at rest the gyroscopic terms vanish), both roots +-s of each eigenvalue. A conservative
        discretisation has s = +-i omega; a mode with Re s > 0 grows, by
        ``self.newmark.amplification(s)`` per step. This is how the node sets were compared (see
        :mod:`catheter_sim_ros.chebyshev`)."""
        import scipy.linalg

        x = np.zeros(self.size) if x is None else np.asarray(x, dtype=float)
        zero = np.zeros(self.size)
        K = self._evaluate(x, self.loads, True, None).jacobian
        M = self._evaluate(x, self.loads, True, (zero, zero, 0.0, 1.0)).jacobian - K
        lam = scipy.linalg.eigvals(K, M)                 # K v = lam M v, s^2 = -lam; the boundary rows give inf
        root = np.sqrt(-lam[np.isfinite(lam)].astype(complex))
        return np.concatenate((root, -root))

    def rest(self, x: np.ndarray) -> NewmarkState:
        """The state at rest with stress x: zero rates (the thesis' start from a static solution)."""
        x = np.asarray(x, dtype=float)
        return NewmarkState(x.copy(), np.zeros_like(x), np.zeros_like(x))

    def evaluate_step(self, x: np.ndarray, state: NewmarkState, loads: CollocationLoads | None = None,
                      jacobian: bool = True) -> CollocationEvaluation:
        """R(x_{j+1}) (3.20) of the step from ``state`` (step j) and, if asked, its Jacobian (3.21)."""
        f, hist = self.newmark.history(state)
        x_dot, x_ddot = self.newmark.rates(x, f, hist)
        nm = self.newmark
        return self._evaluate(x, loads or self.loads, jacobian, (x_dot, x_ddot, nm.b / nm.a, 1.0 / nm.a))

    def _stress_scale(self, x: np.ndarray) -> float:
        """Force scale (N) of a stress state: its largest force, or moment over the free length."""
        lam = np.asarray(x, dtype=float).reshape(-1, 6)
        l = self.rod.length - self.grid.s
        return float(max(np.abs(lam[:, 3:]).max(initial=0.0), np.abs(lam[:, :3]).max(initial=0.0) / l))

    def step(self, state: NewmarkState, loads: CollocationLoads | None = None, tolerance: float = 1e-10,
             max_iterations: int = 50, reuse: "JacobianReuse | None" = None) -> tuple[CollocationResult, NewmarkState]:
        """One time step from ``state``, warm-started from its stress (the thesis' initial guess; extrapolating
        at constant velocity starts 1.4x closer on the cantilever, at constant acceleration 60x farther). Returns the
        Newton result and the new state (the old one when the solve failed). The residual is scaled by the loads
        or by the stress of the state, whichever is larger (a released rod has no load left).

        With ``reuse`` the factorised Jacobian of an earlier step is kept and refreshed only when an iteration
        contracts the residual by less than :data:`catheter_sim_ros.newton.REFRESH_CONTRACTION` (a simplified
        Newton, as implicit ODE integrators do): a Jacobian costs 17x a residual at m = 30. A step that still
        fails falls back to the full Newton with line search."""
        loads = loads or self.loads
        row_scale = self._row_scale / max(self._scale(loads), self._stress_scale(state.x))

        def evaluate(y, jacobian=True):
            return self.evaluate_step(y, state, loads, jacobian)

        result = None
        if reuse is not None:
            result = simplified_newton(evaluate, state.x.copy(), row_scale, tolerance, max_iterations, reuse,
                                       CollocationResult)
        if result is None or not result.converged:
            result = newton(evaluate, state.x.copy(), row_scale, tolerance, max_iterations, CollocationResult)
            if reuse is not None:
                reuse.lu = None
        if not result.converged:
            return result, state
        return result, self.newmark.advance(state, result.x)


# -- the stepper (solver.name: collocation) --------------------------------------------------------------------

@dataclass(frozen=True)
class CollocationSettings:
    """``solver:`` settings of the static collocation stepper: ``points`` Chebyshev nodes per piece on the ``nodes``
    set (``lobatto`` or the thesis' ``roots``), Newton's ``tolerance`` (dimensionless residual) and
    ``max_iterations``, and ``load_steps`` for the first solve."""

    name: str = "collocation"
    points: int = 12
    nodes: str = "lobatto"
    tolerance: float = 1e-10
    max_iterations: int = 50
    load_steps: int = 5
    mode: str = "static"


def parse_settings(name: str, raw: dict):
    """The scene's ``solver:`` mapping for ``collocation``, validated (errors name the key and the range):
    :class:`CollocationSettings` for ``mode: static`` (default), the dynamic steppers' settings
    (:func:`catheter_sim_ros.clamped_steppers.parse_dynamic_settings`) for ``mode: dynamic``."""
    from .config_checks import check_keys, choice, number

    mode = choice(raw, "mode", "solver", ("static", "dynamic"), "static")
    if mode == "dynamic":
        from .clamped_steppers import parse_dynamic_settings

        return parse_dynamic_settings(name, raw)
    check_keys(raw, ("name", "mode", "points", "nodes", "tolerance", "max_iterations", "load_steps"), "solver")
    return CollocationSettings(
        name=name, nodes=choice(raw, "nodes", "solver", NODE_SETS, "lobatto"),
        points=number(raw, "points", "solver", default=12, low=2, high=MAX_POINTS, low_open=False, integer=True),
        tolerance=number(raw, "tolerance", "solver", default=1e-10, low=0.0, high=1e-2),
        max_iterations=number(raw, "max_iterations", "solver", default=50, low=1, high=1000, low_open=False,
                              integer=True),
        load_steps=number(raw, "load_steps", "solver", default=5, low=1, high=1000, low_open=False, integer=True))


def make_stepper(scene):
    """The ``collocation`` stepper of a scene: static (:class:`StaticCollocationStepper`) or dynamic
    (:func:`catheter_sim_ros.clamped_steppers.make_collocation_stepper`), as its settings say."""
    from .clamped_steppers import StaticCollocationStepper, make_collocation_stepper

    if getattr(scene.solver, "mode", "static") == "dynamic":
        return make_collocation_stepper(scene)
    return StaticCollocationStepper(scene)
