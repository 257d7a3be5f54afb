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
from scipy.linalg import lu_factor, lu_solve

from .chebyshev import ChebyshevGrid
from .kinematics import DEFAULT_MAX_SEGMENT_LENGTH, GAUSS_FRACTIONS, Grid, forward, split_to_length
from .lie import ad, coad_matrix, hat3
from .rod import RodModel

__all__ = ["CollocationLoads", "StaticCollocation", "CollocationEvaluation", "CollocationResult"]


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
    """

    gravity: tuple = (0.0, 0.0, 0.0)
    tip_force: tuple = (0.0, 0.0, 0.0)
    tip_moment: tuple = (0.0, 0.0, 0.0)
    follower_tip_wrench: tuple = (0.0,) * 6
    follower_distributed_wrench: tuple = (0.0,) * 6

    def __post_init__(self) -> None:
        for key, n in (("gravity", 3), ("tip_force", 3), ("tip_moment", 3), ("follower_tip_wrench", 6),
                       ("follower_distributed_wrench", 6)):
            _vector(getattr(self, key), n, key)

    def scaled(self, factor: float) -> "CollocationLoads":
        """The same loads times ``factor`` (load stepping)."""
        return CollocationLoads(*(tuple(factor * np.asarray(getattr(self, k), dtype=float)) for k in (
            "gravity", "tip_force", "tip_moment", "follower_tip_wrench", "follower_distributed_wrench")))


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
class CollocationResult:
    """A solved (or attempted) equilibrium; never raised, ``converged`` says."""

    x: np.ndarray
    evaluation: CollocationEvaluation
    converged: bool
    iterations: int
    residual: float
    message: str = ""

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
        points: Chebyshev nodes m per piece, in [2, 200].
        loads: applied loads.
        base: clamp pose g(0) (4, 4).
        max_segment_length: largest segment of the kinematic grid (m), > 0.
    """

    rod: RodModel
    points: int = 12
    loads: CollocationLoads = field(default_factory=CollocationLoads)
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    max_segment_length: float = DEFAULT_MAX_SEGMENT_LENGTH
    pieces: tuple = field(init=False, repr=False)
    nodes: np.ndarray = field(init=False, repr=False)
    grid: Grid = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.points, (int, np.integer)) and 2 <= self.points <= 200):
            raise ValueError(f"collocation.points: must be an integer in [2, 200] (got {self.points!r})")
        base = np.asarray(self.base, dtype=float)
        if base.shape != (4, 4) or not np.allclose(base[:3, :3].T @ base[:3, :3], np.eye(3), atol=1e-9):
            raise ValueError("collocation base: must be a 4x4 homogeneous transform with a rotation block")
        object.__setattr__(self, "base", base)
        l = self.rod.length
        ends = np.concatenate(([0.0], self.rod.breakpoints(), [l]))
        m = int(self.points)
        pieces = tuple((float(a), ChebyshevGrid(m, float(b - a))) for a, b in zip(ends[:-1], ends[1:]))
        object.__setattr__(self, "pieces", pieces)
        nodes = np.concatenate([a + cheb.nodes for a, cheb in pieces])
        object.__setattr__(self, "nodes", nodes)
        # H, xi_o and rho A are constant on a piece: take them at its middle (a node on a breakpoint is ambiguous)
        mids = np.repeat([a + 0.5 * cheb.length for a, cheb in pieces], m)
        object.__setattr__(self, "_node_compliance", 1.0 / self.rod.hookean(mids))
        object.__setattr__(self, "_node_reference", self.rod.reference_strain(mids))
        object.__setattr__(self, "_node_density", self.rod.linear_density(mids))
        # kinematic nodes: the collocation nodes (and so the breakpoints), split to the segment length
        X = split_to_length(np.unique(nodes), self.max_segment_length)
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
        grid = Grid(0.0, X, h, np.searchsorted(X, nodes), Phi_g.reshape(h.size, 2, 6, 6 * len(pieces) * m),
                    self.rod.reference_strain(mid), l)
        object.__setattr__(self, "grid", grid)
        # the node equations: balance, except at the last node of each piece (continuity / the tip condition)
        D = np.zeros((nodes.size, nodes.size))
        for p, (_, cheb) in enumerate(pieces):
            D[p * m:(p + 1) * m, p * m:(p + 1) * m] = cheb.differentiation
        object.__setattr__(self, "_differentiation", D)
        last = np.arange(1, len(pieces) + 1) * m - 1
        object.__setattr__(self, "_interface", last[:-1])
        object.__setattr__(self, "_balance", np.setdiff1d(np.arange(nodes.size), last))

    @property
    def size(self) -> int:
        """6 m (number of pieces) unknowns."""
        return 6 * self.nodes.size

    def evaluate(self, x: np.ndarray, loads: CollocationLoads | None = None, jacobian: bool = True
                 ) -> CollocationEvaluation:
        """R(x) (3.20) and, if asked, dR/dx, for x = vec(Lambda_m) (6 m P,), node after node, piece after piece."""
        loads = loads or self.loads
        n = self.nodes.size
        x = np.asarray(x, dtype=float)
        lam = x.reshape(n, 6)                                           # node k: Lambda(tau_k)
        world = any(np.any(np.asarray(v) != 0) for v in (loads.gravity, loads.tip_force, loads.tip_moment))
        kin = forward(x, self.grid, self.base, derivatives=jacobian and world)
        idx = self.grid.contact
        R = kin.g[idx, :3, :3]                                         # (n, 3, 3) section frames at the nodes
        Hinv = self._node_compliance
        xi = lam * Hinv + self._node_reference                          # (3.11) at the nodes
        # distributed wrench in the mobile frame (2.9): follower part, then the weight rotated into the section
        weight = self._node_density[:, None] * np.asarray(loads.gravity, dtype=float)[None, :]
        Fbar = np.tile(np.asarray(loads.follower_distributed_wrench, dtype=float), (n, 1))
        Fbar[:, 3:] += np.einsum("kji,kj->ki", R, weight)
        res = np.einsum("kji,kj->ki", ad(xi), lam) - Fbar - (lam.T @ self._differentiation).T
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
                jac[:, 3:, :, :] -= (np.swapaxes(R, 1, 2) @ hat3(weight) @ Jw).reshape(n, 3, n, 6)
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
        l = self.rod.length
        mass = float(np.sum(self.rod.linear_density(0.5 * (self.grid.X[1:] + self.grid.X[:-1])) * self.grid.h))
        w = [np.linalg.norm(loads.tip_moment) / l, np.linalg.norm(loads.tip_force),
             mass * np.linalg.norm(loads.gravity), np.linalg.norm(loads.follower_tip_wrench[:3]) / l,
             np.linalg.norm(loads.follower_tip_wrench[3:]), np.linalg.norm(loads.follower_distributed_wrench) * l]
        return max(max(w), 1e-12 * float(self.rod.hookean(np.array([0.0]))[0, 1]) / l ** 2)

    def solve(self, x0: np.ndarray | None = None, loads: CollocationLoads | None = None, tolerance: float = 1e-10,
              max_iterations: int = 50) -> CollocationResult:
        """Newton's method with a backtracking line search on |R| from ``x0`` (default: no stress). The
        residual is made dimensionless row by row (moments / l, forces) with the load scale; never raises."""
        loads = loads or self.loads
        x = np.zeros(self.size) if x0 is None else np.array(x0, dtype=float)
        l = self.rod.length
        row_scale = np.tile(np.array([1.0 / l] * 3 + [1.0] * 3), self.nodes.size) / self._scale(loads)
        ev = self.evaluate(x, loads)
        norm = float(np.linalg.norm(ev.residual * row_scale))
        it, message = 0, ""
        while norm > tolerance and it < max_iterations:
            it += 1
            if not np.all(np.isfinite(ev.jacobian)):
                message = "non-finite Jacobian"
                break
            try:
                dx = -lu_solve(lu_factor(ev.jacobian, check_finite=False), ev.residual, check_finite=False)
            except (ValueError, np.linalg.LinAlgError):
                message = "singular Jacobian"
                break
            step, accepted = 1.0, False
            for _ in range(30):
                trial = self.evaluate(x + step * dx, loads)
                tnorm = float(np.linalg.norm(trial.residual * row_scale))
                if math.isfinite(tnorm) and tnorm <= (1.0 - 1e-4 * step) * norm:
                    accepted = True
                    break
                step *= 0.5
            if not accepted:
                message = "line search failed"
                break
            x, ev, norm = trial.x, trial, tnorm
        converged = norm <= tolerance
        if not converged and not message:
            message = f"no convergence in {max_iterations} iterations (residual {norm:.3g})"
        return CollocationResult(x, ev, converged, it, norm, message)

    def solve_with_load_steps(self, steps: int = 10, tolerance: float = 1e-10) -> CollocationResult:
        """Continuation in the load (the thesis' loading steps, §3.5): solve at k/steps of the loads for k = 1 ..
        steps, each warm-started from the previous solution."""
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"steps: must be an integer >= 1 (got {steps!r})")
        x = np.zeros(self.size)
        result = None
        for k in range(1, steps + 1):
            result = self.solve(x, self.loads.scaled(k / steps), tolerance)
            if not result.converged:
                result.message = f"load step {k}/{steps}: {result.message}"
                return result
            x = result.x
        return result
