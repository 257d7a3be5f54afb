"""The shooting method for the clamped-free rod, static and dynamic (thesis (2.17)-(2.22); Boyer et al. [66]).

The unknown is the stress at the clamp, Lambda(0) (6,). From it the arc-length ODEs (2.17) are integrated to the
tip, and Newton drives the tip residual (2.20) ``R(Lambda(0)) = Lambda(l) - F_+`` to zero:

    R' = R K^,  r' = R Gamma                                                 (2.3), xi = (K, Gamma)
    eta' = -ad_xi eta + xi_dot                                               (2.11)
    eta_dot' = -ad_xi eta_dot - ad_xi_dot eta + xi_ddot                      (2.12)
    Lambda' = M eta_dot - ad_eta^T M eta + ad_xi^T Lambda - Fbar             (2.8)

with ``xi = H^-1 Lambda + xi_o`` (2.6) and, in dynamics, ``xi_ddot = (xi - f_j) / a``, ``xi_dot = b xi_ddot + h_j``
(3.2), so that the Newmark history f_j, h_j is a field along the rod: it is kept at the integration nodes and
interpolated to the midpoints (four-point Lagrange, fourth order). The integrator is the classical fourth-order
Runge-Kutta scheme on a uniform grid per smooth piece of the rod (a node at every breakpoint), vectorised over the
seven trajectories of a forward-difference Jacobian; like the thesis' RK45 on rotation matrices it lets R drift
from SO(3) at the integrator's order (reported, ``so3_drift``). Newton with a line search, as the thesis' hybrid
Powell solver; a time step warm-starts from the previous Lambda(0).

This is the baseline of ch. 3, kept as simple as the thesis' [66]: single shooting is sensitive to Lambda(0) for
soft rods and small time steps (the thesis' fails on its cantilever at 0.5 ms), which is what collocation fixes,
and its Newton basin is small on floppy rods (a two-section J-tipped rod sagging under its weight: Newton and
scipy's hybrid Powell both stall half-way through the load, where collocation converges); a failure is reported,
never raised.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .collocation import CollocationLoads
from .lie import ad, hat3
from .newmark import Newmark, NewmarkState
from .newton import NewtonOutcome, newton
from .rod import RodModel

__all__ = ["Shooting", "ShootingEvaluation", "DEFAULT_MAX_STEP"]

#: Default largest integration step (m): 100 RK4 steps on the thesis' 1 m cantilever, and its tip agrees with
#: collocation to 1e-9 m.
DEFAULT_MAX_STEP = 0.01
#: Forward-difference step of the Jacobian, relative to the stress scale (the square root of the precision of an
#: RK4 solution that is itself accurate to ~1e-13 relative).
FD_STEP = 1e-7


@dataclass
class ShootingEvaluation:
    """R(Lambda(0)) (6,) and dR/dLambda(0) (6, 6) or None, with the node poses (n+1, 4, 4), the stress at the
    nodes (n+1, 6) (moment, force; each node's frame) and the strain at every piece's nodes (for the Newmark
    history)."""

    x: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray | None
    poses: np.ndarray
    node_stress: np.ndarray
    strain: list

    @property
    def base_wrench(self) -> np.ndarray:
        """(force, torque about the clamp point) the rod applies on the clamp, world frame: R(0) Lambda(0)."""
        R = self.poses[0, :3, :3]
        lam = self.node_stress[0]
        return np.concatenate((R @ lam[3:], R @ lam[:3]))

    @property
    def tip_pose(self) -> np.ndarray:
        return self.poses[-1]

    @property
    def so3_drift(self) -> float:
        """max |R^T R - I| over the nodes."""
        R = self.poses[:, :3, :3]
        return float(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max())


def _midpoints(values: np.ndarray) -> np.ndarray:
    """Four-point Lagrange interpolation of node values (k+1, ...) on a uniform grid to the k midpoints (one-sided
    cubic at the ends; linear for 2 nodes, quadratic for 3)."""
    k = values.shape[0] - 1
    if k == 1:
        return 0.5 * (values[:1] + values[1:])
    if k == 2:
        a, b, c = values
        return np.stack((0.375 * a + 0.75 * b - 0.125 * c, -0.125 * a + 0.75 * b + 0.375 * c))
    out = np.empty((k,) + values.shape[1:])
    out[1:-1] = (-values[:-3] + 9.0 * values[1:-2] + 9.0 * values[2:-1] - values[3:]) / 16.0
    out[0] = (5.0 * values[0] + 15.0 * values[1] - 5.0 * values[2] + values[3]) / 16.0
    out[-1] = (values[-4] - 5.0 * values[-3] + 15.0 * values[-2] + 5.0 * values[-1]) / 16.0
    return out


@dataclass(frozen=True)
class Shooting:
    """The clamped-free rod by single shooting on Lambda(0).

    Args:
        rod: sections and pre-shaped tip.
        loads: applied loads (world-frame gravity, tip and distributed loads; follower tip and distributed wrenches).
        base: clamp pose (4, 4).
        max_step: largest arc-length step of the RK4 grid (m), > 0.
        time_step: Delta t (s) for the dynamic problem; None: static.
        beta, gamma: Newmark parameters.
        start: material coordinate of the clamp (m), in [0, l): the rod from there to the tip is free.
    """

    rod: RodModel
    loads: CollocationLoads = field(default_factory=CollocationLoads)
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    max_step: float = DEFAULT_MAX_STEP
    time_step: float | None = None
    beta: float = 0.25
    gamma: float = 0.5
    start: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.max_step, (int, float)) and math.isfinite(self.max_step) and self.max_step > 0):
            raise ValueError(f"shooting max_step: must be a finite number > 0 m (got {self.max_step!r})")
        base = np.asarray(self.base, dtype=float)
        if base.shape != (4, 4) or not np.allclose(base[:3, :3].T @ base[:3, :3], np.eye(3), atol=1e-9):
            raise ValueError("shooting base: must be a 4x4 homogeneous transform with a rotation block")
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "newmark", None if self.time_step is None else
                           Newmark(self.time_step, self.beta, self.gamma))
        l, s0 = self.rod.length, float(self.start)
        if not (math.isfinite(s0) and 0.0 <= s0 < l):
            raise ValueError(f"shooting start: must be in [0, {l}) m (got {self.start!r})")
        bps = self.rod.breakpoints()
        ends = np.concatenate(([s0], bps[bps > s0 + 1e-12 * l], [l]))
        pieces = []
        for a, b in zip(ends[:-1], ends[1:]):
            k = max(1, int(math.ceil((b - a) / self.max_step * (1.0 - 1e-12))))
            mid = np.array([0.5 * (a + b)])
            pieces.append((np.linspace(a, b, k + 1), 1.0 / self.rod.hookean(mid)[0],
                           self.rod.reference_strain(mid)[0], self.rod.inertia(mid)[0],
                           float(self.rod.linear_density(mid)[0])))
        object.__setattr__(self, "pieces", tuple(pieces))
        X = np.concatenate([pieces[0][0]] + [p[0][1:] for p in pieces[1:]])
        object.__setattr__(self, "X", X)

    @property
    def size(self) -> int:
        return 6

    @property
    def grid(self):
        """The node coordinates in the form the steppers read (``X``, ``s``)."""
        return _NodeGrid(self.X, float(self.start))

    # -- the arc-length integration ----------------------------------------------------------------------------

    def _rates(self, y, piece, loads, hist):
        """d/dX of the state y = (R, r, eta, eta_dot, Lambda) (batched) on a piece; also xi."""
        R, r, eta, eta_dot, lam = y
        _, Hinv, xi_o, inertia, density = piece
        xi = lam * Hinv + xi_o
        dR = R @ hat3(xi[:, :3])
        dr = (R @ xi[:, 3:, None])[..., 0]
        dist = np.asarray(loads.distributed_wrench, dtype=float)
        Fbar = np.tile(np.asarray(loads.follower_distributed_wrench, dtype=float), (lam.shape[0], 1))
        RT = np.swapaxes(R, 1, 2)
        Fbar[:, 3:] += RT @ (density * np.asarray(loads.gravity, dtype=float) + dist[3:])
        Fbar[:, :3] += RT @ dist[:3]
        ad_xi = ad(xi)
        dlam = (np.swapaxes(ad_xi, 1, 2) @ lam[..., None])[..., 0] - Fbar
        if hist is None:
            return (dR, dr, None, None, dlam), xi
        f, h = hist
        nm = self.newmark
        xi_dd = (xi - f) / nm.a
        xi_d = nm.b * xi_dd + h
        deta = -(ad_xi @ eta[..., None])[..., 0] + xi_d
        deta_dot = -(ad_xi @ eta_dot[..., None])[..., 0] - (ad(xi_d) @ eta[..., None])[..., 0] + xi_dd
        p = inertia * eta
        dlam = dlam + inertia * eta_dot - (np.swapaxes(ad(eta), 1, 2) @ p[..., None])[..., 0]
        return (dR, dr, deta, deta_dot, dlam), xi

    def _integrate(self, lam0: np.ndarray, loads, history):
        """Integrate B trajectories from Lambda(0) = lam0 (B, 6): node poses (B, n+1, 4, 4), stress (B, n+1, 6)
        and the strain at each piece's nodes [(B, k+1, 6)]."""
        B = lam0.shape[0]
        dynamic = history is not None
        R = np.broadcast_to(self.base[:3, :3], (B, 3, 3)).copy()
        r = np.broadcast_to(self.base[:3, 3], (B, 3)).copy()
        zero = np.zeros((B, 6))
        y = [R, r, zero.copy() if dynamic else None, zero.copy() if dynamic else None, lam0.copy()]
        poses, stress, strains = [], [], []

        def record(y):
            g = np.zeros((B, 4, 4))
            g[:, :3, :3], g[:, :3, 3], g[:, 3, 3] = y[0], y[1], 1.0
            poses.append(g)
            stress.append(y[4].copy())

        def add(y, k, c):
            return [None if a is None else a + c * b for a, b in zip(y, k)]

        record(y)
        for p, piece in enumerate(self.pieces):
            X = piece[0]
            hstep = X[1] - X[0]
            if dynamic:
                f_nodes, h_nodes = history[p]
                f_mid, h_mid = _midpoints(f_nodes), _midpoints(h_nodes)
            xi_nodes = []
            for k in range(X.size - 1):
                hist0 = (f_nodes[k], h_nodes[k]) if dynamic else None
                hist_m = (f_mid[k], h_mid[k]) if dynamic else None
                hist1 = (f_nodes[k + 1], h_nodes[k + 1]) if dynamic else None
                k1, xi0 = self._rates(y, piece, loads, hist0)
                xi_nodes.append(xi0)
                k2, _ = self._rates(add(y, k1, 0.5 * hstep), piece, loads, hist_m)
                k3, _ = self._rates(add(y, k2, 0.5 * hstep), piece, loads, hist_m)
                k4, _ = self._rates(add(y, k3, hstep), piece, loads, hist1)
                y = [None if a is None else a + hstep / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                     for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]
                record(y)
            xi_nodes.append(y[4] * piece[1] + piece[2])
            strains.append(np.stack(xi_nodes, axis=1))
        return np.stack(poses, axis=1), np.stack(stress, axis=1), strains

    def _tip_residual(self, poses, stress, loads) -> np.ndarray:
        """Lambda(l) - F_+ (2.20) per trajectory, F_+ in the tip's frame (world loads rotated by R(l)^T)."""
        Rl = poses[:, -1, :3, :3]
        RlT = np.swapaxes(Rl, 1, 2)
        F_plus = np.asarray(loads.follower_tip_wrench, dtype=float) + np.concatenate(
            (RlT @ np.asarray(loads.tip_moment, dtype=float), RlT @ np.asarray(loads.tip_force, dtype=float)),
            axis=1)
        return stress[:, -1] - F_plus

    def _scale(self, loads, x) -> float:
        """Force scale (N): the loads or the clamp stress, whichever is larger (moments over the length); floor
        1e-12 EI / l^2."""
        l = self.rod.length - self.start
        mass = float(sum(p[4] * (p[0][-1] - p[0][0]) for p in self.pieces))
        return max(loads.force_scale(l, mass), np.abs(x[3:]).max(), np.abs(x[:3]).max() / l,
                   1e-12 * float(self.rod.hookean(np.array([0.0]))[0, 1]) / l ** 2)

    def evaluate(self, x: np.ndarray, loads: CollocationLoads | None = None, jacobian: bool = True,
                 history=None) -> ShootingEvaluation:
        """R(Lambda(0) = x) and, if asked, its forward-difference Jacobian (one batched integration)."""
        loads = loads or self.loads
        x = np.asarray(x, dtype=float)
        batch = x[None, :]
        if jacobian:
            eps = FD_STEP * self._scale(loads, x) * np.array([self.rod.length] * 3 + [1.0] * 3)
            batch = np.concatenate((batch, x[None, :] + np.diag(eps)), axis=0)
        with np.errstate(over="ignore", invalid="ignore"):      # a diverging trial shows as a non-finite residual
            poses, stress, strains = self._integrate(batch, loads, history)
        res = self._tip_residual(poses, stress, loads)
        jac = None
        if jacobian:
            jac = ((res[1:] - res[0]) / eps[:, None]).T
        row_units = np.array([1.0 / self.rod.length] * 3 + [1.0] * 3)
        ev = ShootingEvaluation(x, res[0] * row_units, None if jac is None else jac * row_units[:, None],
                                poses[0], stress[0], [s[0] for s in strains])
        return ev

    def solve(self, x0: np.ndarray | None = None, loads: CollocationLoads | None = None, tolerance: float = 1e-10,
              max_iterations: int = 50, history=None) -> NewtonOutcome:
        """Newton with a line search on the tip residual (moments over the length, over the force scale)."""
        loads = loads or self.loads
        x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
        scale = np.full(6, 1.0 / self._scale(loads, x))
        return newton(lambda y, jacobian=True: self.evaluate(y, loads, jacobian, history), x, scale, tolerance,
                      max_iterations)

    def solve_with_load_steps(self, steps: int = 10, tolerance: float = 1e-10, max_iterations: int = 50,
                              loads: CollocationLoads | None = None) -> NewtonOutcome:
        """Continuation in the load (k/steps of it, k = 1 .. steps), each step warm-started from the last."""
        loads = loads or self.loads
        x, result = np.zeros(6), None
        for k in range(1, steps + 1):
            result = self.solve(x, loads.scaled(k / steps), tolerance, max_iterations)
            if not result.converged:
                result.message = f"load step {k}/{steps}: {result.message}"
                return result
            x = result.x
        return result

    # -- time stepping -------------------------------------------------------------------------------------------

    def rest(self, x: np.ndarray) -> "ShootingState":
        """The state at rest with clamp stress x: the static strain field it integrates to, zero rates."""
        ev = self.evaluate(x, jacobian=False)
        return ShootingState(np.asarray(x, dtype=float).copy(),
                             [NewmarkState(s, np.zeros_like(s), np.zeros_like(s)) for s in ev.strain])

    def evaluate_step(self, x, state: "ShootingState", jacobian: bool = True, loads=None) -> ShootingEvaluation:
        """R(Lambda(0) = x) of the time step from ``state``."""
        return self.evaluate(x, loads, jacobian, [self.newmark.history(s) for s in state.fields])

    def step(self, state: "ShootingState", loads: CollocationLoads | None = None, tolerance: float = 1e-10,
             max_iterations: int = 50, reuse=None):
        """One Newmark step: Newton on Lambda(0) from the previous one (``reuse`` is accepted for the steppers'
        sake and unused: the 6 x 6 Jacobian costs six trajectories of the same batched integration)."""
        if self.newmark is None:
            raise ValueError("shooting: step needs a time_step (a static Shooting solves with solve())")
        loads = loads or self.loads
        history = [self.newmark.history(s) for s in state.fields]
        result = self.solve(state.x, loads, tolerance, max_iterations, history)
        if not result.converged:
            return result, state
        fields = [self.newmark.advance(s, xi) for s, xi in zip(state.fields, result.evaluation.strain)]
        return result, ShootingState(result.x.copy(), fields)


@dataclass
class ShootingState:
    """Lambda(0) and the Newmark state of the strain at every piece's nodes."""

    x: np.ndarray
    fields: list


@dataclass(frozen=True)
class _NodeGrid:
    X: np.ndarray
    s: float
