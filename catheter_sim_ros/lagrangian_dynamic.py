"""Dynamic Lagrangian (strain-parameterised) clamped-free rod, thesis (2.26)-(2.27), by its geometric Jacobian.

Strain ``xi = Phi(X) q + xi_o`` with the compliance-weighted Legendre modes of :mod:`catheter_sim_ros.bases` (8 per
strain, as the thesis' comparisons use). Projecting the balance (2.8) on the modes (virtual work) gives (2.27),

    G(q) = K_eps q + int J^T (M eta_dot - ad_eta^T M eta - Fbar) dX - J(l)^T F_+ = 0,

(mass, Coriolis and configuration-dependent forces in one residual, evaluated at q_{j+1} of the Newmark step
(3.2)-(3.3) on q). In the world frame the inertial wrench is the rate of the spatial momentum,
``Ad_g^{-T} (M eta_dot - ad_eta^T M eta) = d/dt (Ad_g^{-T} M eta)``, so the integral is ``sum_j J^s_j^T F_j`` over
node wrenches F_j (the trapezoid rule on the kinematic grid, each segment's half with its own material) and the
exact Jacobian is

    dG/dq = K_eps + sum_j J^s_j^T dF_j/dq + d/dq (sum_j J^s_j^T F_j)|_F,

the last term the second derivative of the discrete map contracted with the transmitted wrench
(:func:`catheter_sim_ros.kinematics.transmitted_wrench_hessian`, shared with ch. 5); eta, eta_dot and their
derivatives are the quadratures of :mod:`catheter_sim_ros.rod_motion`, shared with the collocation. No second
independent integrator: the kinematics are the quasi-static path's, the dynamics the collocation's.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import legendre

from .bases import StrainBasis
from .collocation import CollocationLoads
from .kinematics import (DEFAULT_MAX_SEGMENT_LENGTH, build_grid, compliance_weights, forward, gram, stiffness_matrix,
                         transmitted_wrench_hessian)
from .lie import Ad_inv, coad_matrix, cross, hat3
from .newmark import Newmark, NewmarkState
from .newton import JacobianReuse, NewtonOutcome, newton, simplified_newton
from .rod import RodModel
from .rod_motion import EndBasis, rod_motion

__all__ = ["DynamicLagrangian", "LagrangianEvaluation"]


@dataclass
class LagrangianEvaluation:
    """G(q) (k,) and dG/dq (k, k) or None at one q, with the node poses (n+1, 4, 4) and the ``base_wrench`` (6,)
    the rod applies on the clamp (force, then torque about the clamp point; world frame)."""

    x: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray | None
    poses: np.ndarray
    base_wrench: np.ndarray

    @property
    def tip_pose(self) -> np.ndarray:
        return self.poses[-1]


@dataclass(frozen=True)
class DynamicLagrangian:
    """The clamped-free rod of (2.27) with Newmark time stepping.

    Args:
        rod: sections and pre-shaped tip.
        basis: strain modes (default 8 per strain, all six strains).
        loads: world-frame gravity, tip force and moment, distributed wrench (follower loads are the collocation's).
        base: clamp pose (4, 4).
        time_step: Delta t (s), > 0; beta, gamma: Newmark parameters.
        max_segment_length: kinematic and quadrature grid (m); the node quadrature is second order in it.
        inserted_length: free length from the clamp to the tip (m), in (0, l]; None: the whole rod.
    """

    rod: RodModel
    basis: StrainBasis = field(default_factory=lambda: StrainBasis(8))
    loads: CollocationLoads = field(default_factory=CollocationLoads)
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    time_step: float = 1e-3
    beta: float = 0.25
    gamma: float = 0.5
    max_segment_length: float = DEFAULT_MAX_SEGMENT_LENGTH
    inserted_length: float | None = None

    def __post_init__(self) -> None:
        if any(np.any(np.asarray(v) != 0) for v in (self.loads.follower_tip_wrench,
                                                    self.loads.follower_distributed_wrench)):
            raise ValueError("lagrangian_dynamic loads: follower loads are not supported (use world-frame loads)")
        base = np.asarray(self.base, dtype=float)
        if base.shape != (4, 4) or not np.allclose(base[:3, :3].T @ base[:3, :3], np.eye(3), atol=1e-9):
            raise ValueError("lagrangian_dynamic base: must be a 4x4 homogeneous transform with a rotation block")
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "newmark", Newmark(self.time_step, self.beta, self.gamma))
        L = self.rod.length if self.inserted_length is None else float(self.inserted_length)
        grid = build_grid(self.rod, self.basis, L, 2, max_segment_length=self.max_segment_length)
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "stiffness", stiffness_matrix(self.rod, self.basis, L))
        X, h = grid.X, grid.h
        mid = 0.5 * (X[:-1] + X[1:])
        # node quadrature (trapezoid), each segment's halves with the segment's inertia and density
        object.__setattr__(self, "_node_length", _lumped(h, np.ones(h.size)))
        object.__setattr__(self, "_node_inertia", _lumped(h, self.rod.inertia(mid)))
        object.__setattr__(self, "_node_mass", _lumped(h, self.rod.linear_density(mid)))
        # the modes at both ends of every segment, and their X-derivatives
        nm = self.basis.n_modes
        ends = np.stack((X[:-1], X[1:]), axis=1).ravel()
        u = (ends - grid.s) / L
        scale = np.sqrt(2.0 * np.arange(nm) + 1.0)
        values = legendre.legvander(2.0 * u - 1.0, nm - 1) * scale
        slopes = np.stack([legendre.legval(2.0 * u - 1.0, legendre.legder(np.eye(nm)[i])) for i in range(nm)],
                          axis=1) * scale * (2.0 / L)
        weight = compliance_weights(self.rod, mid)[:, list(self.basis.active)]          # (n, n_active)
        object.__setattr__(self, "_end_basis", EndBasis.factored(h, values.reshape(h.size, 2, nm),
                                                                 slopes.reshape(h.size, 2, nm), weight,
                                                                 self.basis.active, False, grid.xi_o))

    @property
    def size(self) -> int:
        return self.basis.size

    def rest(self, q: np.ndarray | None = None) -> NewmarkState:
        """The state at rest at q (default: the stress-free rod)."""
        q = np.zeros(self.size) if q is None else np.asarray(q, dtype=float)
        return NewmarkState(q.copy(), np.zeros_like(q), np.zeros_like(q))

    def evaluate(self, q: np.ndarray, motion=None, jacobian: bool = True,
                 loads: CollocationLoads | None = None) -> LagrangianEvaluation:
        """G(q) of (2.27) with ``motion = (q_dot, q_ddot, c_v, c_a)``, or the static balance without it."""
        loads = loads or self.loads
        q = np.asarray(q, dtype=float)
        kin = forward(q, self.grid, self.base, derivatives=True)
        r = kin.positions
        # external node forces: the weight, and the tip force and moment (spatial wrenches (r x f + m, f))
        dist = np.asarray(loads.distributed_wrench, dtype=float)
        force = self._node_mass[:, None] * np.asarray(loads.gravity, dtype=float)[None, :] + \
            self._node_length[:, None] * dist[None, 3:]
        force[-1] += np.asarray(loads.tip_force, dtype=float)
        F = -np.concatenate((cross(r, force), force), axis=1)
        F[-1, :3] -= np.asarray(loads.tip_moment, dtype=float)
        F[:, :3] -= self._node_length[:, None] * dist[None, :3]
        d_inertial = None
        if motion is not None:
            q_dot, q_ddot, c_v, c_a = motion
            mo = rod_motion(kin.g, kin.J, self._end_basis, q, q_dot, q_ddot, c_v, c_a, derivatives=jacobian)
            nodes = np.arange(r.shape[0])
            w, dw = mo.inertial(kin.g, kin.J if jacobian else None, nodes, self._node_inertia)
            AiT = np.swapaxes(Ad_inv(kin.g), 1, 2)                               # Ad_g^{-T}: body -> spatial
            f_in = (AiT @ w[..., None])[..., 0]
            F += f_in
            if jacobian:
                d_inertial = AiT @ dw - coad_matrix(f_in) @ kin.J
        tail = np.cumsum(F[::-1], axis=0)[::-1]
        W = tail[1:]                                                              # transmitted through segment i
        G = self.stiffness @ q + np.einsum("iak,ia->k", kin.C, W)
        jac = None
        if jacobian:
            P = kin.position_jacobian()
            dF = np.zeros_like(kin.J)
            dF[:, :3] = hat3(force) @ P                   # d(-r x f) = f x dr (weight and tip force fixed)
            if d_inertial is not None:
                dF += d_inertial
            jac = self.stiffness + gram(kin.J, dF) + transmitted_wrench_hessian(kin, self.grid, W)
        # the clamp balances the rate of momentum less the external wrenches: F summed; the rod pushes back
        total = -tail[0]
        r0 = self.base[:3, 3]
        base_wrench = np.concatenate((total[3:], total[:3] - np.cross(r0, total[3:])))
        return LagrangianEvaluation(q, G, jac, kin.g, base_wrench)

    def evaluate_step(self, q: np.ndarray, state: NewmarkState, jacobian: bool = True,
                      loads: CollocationLoads | None = None) -> LagrangianEvaluation:
        """G(q_{j+1}) of the Newmark step from ``state``."""
        nm = self.newmark
        f, hist = nm.history(state)
        q_dot, q_ddot = nm.rates(q, f, hist)
        return self.evaluate(q, (q_dot, q_ddot, nm.b / nm.a, 1.0 / nm.a), jacobian, loads)

    def _row_scale(self, q: np.ndarray, loads: CollocationLoads) -> np.ndarray:
        """1 / (generalised force scale): the elastic force of q or of the loads' static response, whichever is
        larger, with a floor of 1e-12 of the stiffness (an unloaded rod at rest converges at q = 0)."""
        K = self.stiffness
        elastic = float(np.linalg.norm(K @ q))
        l = self.rod.length
        mass = float(self._node_mass.sum())
        load = loads.force_scale(l, mass) * l                  # a generalised force: a force times a length
        scale = max(elastic, load, 1e-12 * float(np.abs(np.diag(K)).max()))
        return np.full(q.size, 1.0 / scale)

    def solve_static(self, loads: CollocationLoads | None = None, steps: int = 10, tolerance: float = 1e-10,
                     max_iterations: int = 50) -> NewtonOutcome:
        """The static equilibrium under ``loads`` by load continuation (the initial state of a release)."""
        loads = loads or self.loads
        q = np.zeros(self.size)
        result = None
        for k in range(1, steps + 1):
            part = loads.scaled(k / steps)
            result = newton(lambda y, jacobian=True: self.evaluate(y, None, jacobian, part), q,
                            self._row_scale(q, part), tolerance, max_iterations)
            if not result.converged:
                result.message = f"load step {k}/{steps}: {result.message}"
                return result
            q = result.x
        return result

    def step(self, state: NewmarkState, loads: CollocationLoads | None = None, tolerance: float = 1e-10,
             max_iterations: int = 50, reuse: JacobianReuse | None = None) -> tuple[NewtonOutcome, NewmarkState]:
        """One Newmark step from ``state``, warm-started from its q; as :meth:`DynamicCollocation.step`."""
        loads = loads or self.loads
        row_scale = self._row_scale(state.x, loads)

        def evaluate(y, jacobian=True):
            return self.evaluate_step(y, state, jacobian, loads)

        result = None
        if reuse is not None:
            result = simplified_newton(evaluate, state.x.copy(), row_scale, tolerance, max_iterations, reuse)
        if result is None or not result.converged:
            result = newton(evaluate, state.x.copy(), row_scale, tolerance, max_iterations)
            if reuse is not None:
                reuse.lu = None
        if not result.converged:
            return result, state
        return result, self.newmark.advance(state, result.x)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M_eps(q) of (2.27), (k, k): the coefficient of q_ddot in G, ``sum_j J_j^T M_j J~_j`` over the node
        quadrature, J_j the exact body Jacobian of the discrete poses and J~_j = d eta_j / d q_dot that of the
        velocity quadrature (the two agree to fourth order in the segment length, so M_eps is symmetric to that
        order). The Coriolis and centrifugal terms are what the residual adds at q_dot != 0."""
        q = np.asarray(q, dtype=float)
        kin = forward(q, self.grid, self.base, derivatives=True)
        zero = np.zeros_like(q)
        mo = rod_motion(kin.g, kin.J, self._end_basis, q, zero, zero, 1.0, 0.0, derivatives=True)
        Ai = Ad_inv(kin.g)
        J_tilde = Ai @ mo.d_velocity                                  # d eta / d q_dot at the nodes
        J_body = Ai @ kin.J
        return gram(J_body, self._node_inertia[:, :, None] * J_tilde)

    def energy(self, state: NewmarkState) -> tuple[float, float]:
        """Kinetic and elastic energies of a state, in J: ``1/2 int eta^T M eta dX`` on the node quadrature and
        ``1/2 q^T K q``."""
        kin = forward(state.x, self.grid, self.base, derivatives=False)
        mo = rod_motion(kin.g, None, self._end_basis, state.x, state.xdot, state.xddot, derivatives=False)
        eta = (Ad_inv(kin.g) @ mo.velocity[..., None])[..., 0]
        kinetic = 0.5 * float(np.sum(self._node_inertia * eta * eta))
        return kinetic, 0.5 * float(state.x @ self.stiffness @ state.x)


def _lumped(h: np.ndarray, per_length: np.ndarray) -> np.ndarray:
    """A quantity per unit length, constant on each segment (n, ...), lumped on the n + 1 nodes by the trapezoid
    rule: half of every segment to each of its ends."""
    half = 0.5 * h.reshape((-1,) + (1,) * (per_length.ndim - 1)) * per_length
    out = np.zeros((h.size + 1,) + per_length.shape[1:])
    out[:-1] += half
    out[1:] += half
    return out
