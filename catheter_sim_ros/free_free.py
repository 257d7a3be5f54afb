"""Free-free dynamic Cosserat rod by Chebyshev stress collocation, with penalty contact (thesis ch. 4).

A catheter is pushed and twisted by a hand at its proximal end, not clamped: the rod is free at both ends (2.19),
with ``Lambda(0) = -F_-`` and ``Lambda(l) = F_+``. The proximal pose, velocity and acceleration are then unknown;
§4.1 takes them from the Newmark scheme on the base position r_0 (4.4) and on a rotation vector Theta_0 relative to
the previous step's frame, ``R_0 = R_{0,j} exp(Theta_0^)`` (4.5)-(4.8). §4.2 replaces the first collocation
unknown Lambda(tau_1), now given by the proximal wrench (4.9)-(4.10), by ``nu_0 = (Theta_0, r_0)`` (4.11):

    Sigma = (nu_0, Lambda(tau_2), ..., Lambda(tau_m))                                             (4.12)

and the residual (3.20) is that of the clamped rod of :class:`catheter_sim_ros.collocation.DynamicCollocation`
with the base moving. Its Jacobian differs in the first six columns only (4.13)-(4.19). Here they are not six
extra integrations: the poses depend on nu_0 through the base, whose spatial perturbation ``zeta_0 = S dnu_0`` is
the same at every node (``S`` maps (4.17) to the world frame), and the velocity and acceleration through their
start values (:func:`catheter_sim_ros.rod_motion.rod_motion`'s ``base``), so one pass over the grid serves every
column. ``T(Theta)`` of (4.17) is the right Jacobian of exp on SO(3).

Contact (§4.4-4.6). The wall is an implicit surface; its signed distance phi (positive in the wall) comes from the
iterative projection of (4.32)-(4.34) or, where a derivative is needed, from the Taubin estimate (5.14). The
normal force is the ReLU penalty ``lambda max(0, phi) w`` (4.35), friction is Coulomb sliding against the
tangential velocity (4.37)-(4.38). Forces are sampled at ``m_c`` equidistant nodes (4.44): the two ends' go into
the boundary conditions (4.41), each segment's centre force becomes a distributed force over the segment (4.43),
(4.45). Two ways to take them into a time step:

* ``"thesis"``: Algorithm 2. Solve the step without contact, compute the forces from that state, solve again with
  them held fixed. Each stage starts from the previous step's solution of the same stage.
* ``"implicit"``: the forces are functions of the unknowns inside the residual, with their exact derivatives (the
  friction direction regularised below :data:`FRICTION_SLIP_SPEED`): one Newton solve per step, and the penalty
  needs no relation between its stiffness and the time step.

Everything is in SI units; wrenches are (moment, force), twists (angular, linear).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from .collocation import CollocationEvaluation, CollocationLoads, CollocationResult, DynamicCollocation
from .kinematics import forward
from .lie import Ad, Ad_inv, ad, coad_matrix, cross, exp_so3, hat3, vee3
from .newmark import NewmarkState
from .newton import JacobianReuse, newton, simplified_newton
from .rod_motion import BLOOD_VISCOSITY, EndBasis, rod_motion
from .surfaces import ray_distance

if TYPE_CHECKING:
    from .steppers import StepOutcome

__all__ = ["BaseMotion", "FreeFreeState", "ProximalWrench", "ProximalHand", "PlaneWall", "BlobWall", "SheathedWall",
           "PenaltyContact",
           "FreeFreeCollocation", "FreeFreeStep", "right_jacobian_so3", "FRICTION_SLIP_SPEED", "FRICTION_LAWS",
           "NODE_CONTACT_DAMPING"]

#: Slip speed (m/s) below which the implicit friction force falls linearly to zero instead of jumping between
#: +-mu |n|: the exact Coulomb law (4.37) has no derivative at zero slip. 0.1 mm/s is a hundredth of the slowest
#: insertion speed the node commands, so sliding contact is Coulomb to 0.5 % and a held rod creeps at most at it.
FRICTION_SLIP_SPEED = 1e-4
#: Friction laws of :class:`PenaltyContact`: the thesis' sliding Coulomb law and the quasi-static path's stick-slip.
FRICTION_LAWS = ("sliding", "stick_slip")
#: Default elastic slip (m) of the stick-slip law: the quasi-static scenes' ``contact.slip_length``.
STICK_SLIP_LENGTH = 1e-5
#: A query point farther than this from the origin (m) is a diverged line-search trial, not a catheter: its distance
#: is NaN (the neighbour search overflows on such points).
WILD_TRIAL = 1e6
#: Smallest force scale of a step's convergence test, relative to EI / l^2 (what bends the rod by a radian): a step
#: with no load, no stress and no motion would otherwise be judged against rounding.
FORCE_FLOOR = 1e-6
#: The rod's own weight (N per kg, standard gravity) is the smallest force scale of a step, gravity on or not: a
#: catheter coming to rest in a hand has no other force to judge its residual by, and the rounding of the stiff hand
#: (Jacobian condition ~6e9 for the thesis catheter) leaves ~1e-12 N, above 1e-8 of its vanishing momentum.
WEIGHT_FLOOR = 9.80665


def right_jacobian_so3(theta: np.ndarray) -> np.ndarray:
    """T(Theta) of (4.17): ``exp(Theta^)^-1 d exp(Theta^) = (T(Theta) dTheta)^``, (3,) -> (3, 3)."""
    theta = np.asarray(theta, dtype=float)
    t = float(np.linalg.norm(theta))
    W = hat3(theta)
    if t < 1e-4:
        return np.eye(3) - 0.5 * W + (W @ W) / 6.0
    return np.eye(3) - (1.0 - math.cos(t)) / t ** 2 * W + (t - math.sin(t)) / t ** 3 * (W @ W)


def _vector(value, n: int, key: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{key}: must be {n} finite numbers (got {value!r})")
    return v


@dataclass(frozen=True)
class BaseMotion:
    """The proximal section at one step: frame ``R`` (3, 3) and position ``r`` (3,) (m) in the world, body
    angular velocity ``omega`` (rad/s) and acceleration ``omega_dot`` (rad/s^2) (Omega_0 of (4.1)), world linear
    velocity ``r_dot`` (m/s) and acceleration ``r_ddot`` (m/s^2)."""

    R: np.ndarray
    r: np.ndarray
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    omega_dot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r_dot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r_ddot: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def at(cls, pose: np.ndarray, velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0)) -> "BaseMotion":
        """At pose (4, 4), moving at world ``velocity`` (m/s) and body ``angular_velocity`` (rad/s)."""
        pose = np.asarray(pose, dtype=float)
        return cls(pose[:3, :3].copy(), pose[:3, 3].copy(), _vector(angular_velocity, 3, "angular_velocity"),
                   np.zeros(3), _vector(velocity, 3, "velocity"), np.zeros(3))

    @property
    def pose(self) -> np.ndarray:
        g = np.eye(4)
        g[:3, :3], g[:3, 3] = self.R, self.r
        return g

    def twist(self) -> np.ndarray:
        """eta_0 = (Omega_0, R_0^T r_dot_0) (4.2)."""
        return np.concatenate((self.omega, self.R.T @ self.r_dot))

    def twist_rate(self) -> np.ndarray:
        """eta_dot_0 = (Omega_dot_0, R_0^T r_ddot_0 + V_0 x Omega_0) (4.3)."""
        return np.concatenate((self.omega_dot, self.R.T @ self.r_ddot + cross(self.R.T @ self.r_dot, self.omega)))


#: The keys of an ``advance`` warm-start dict that hold a stage's last solution (Sigma (4.12)); the others hold
#: per-step-size Jacobians (Newmark's coefficients scale with the step), which must not cross between sizes.
SOLUTION_KEYS = ("implicit", "free", "constrained")


def _carry_solutions(source: dict | None, target: dict | None) -> None:
    """Give the target warm-start dict the source's last solutions (not the kept Jacobians): a stage the source has
    none of has none in the target either (an older one would be stale), and the target forgets the solutions
    before them, which were a step of another size."""
    if source is None or target is None:
        return
    for key in SOLUTION_KEYS:
        if key in source:
            target[key] = source[key]
        else:
            target.pop(key, None)
        target.pop(f"{key}_previous", None)


def _warm_start(guesses: dict, stage: str, default: np.ndarray) -> np.ndarray:
    """A stage's first iterate: its last two solutions extrapolated linearly (constant base velocity and stress
    rates over the step), its last one where it has only one, else ``default``. In the carotid push the linear
    guess took 8 % fewer iterations per step than the last solution and cut the slowest step from 13.6 s to 1 s at
    m = 96: a guess at zero motion lies a step's travel (0.2 mm at 4 m/s) from the solution, where contact nodes
    change sides of the wall."""
    last = guesses.get(stage)
    if last is None:
        return default
    before = guesses.get(f"{stage}_previous")
    return last if before is None else 2.0 * last - before


def _remember(guesses: dict, stage: str, x: np.ndarray | None) -> None:
    """Keep a stage's solution of this step for the next one's :func:`_warm_start` (None: the stage did not run
    this step, so its older solutions are no guess for the next one)."""
    if x is None:
        guesses.pop(stage, None)
        guesses.pop(f"{stage}_previous", None)
        return
    if stage in guesses:
        guesses[f"{stage}_previous"] = guesses[stage]
    guesses[stage] = x


def _point_velocities(velocity: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World velocities r_dot (k, 3) of points (k, 3) from the spatial twists (k, 6) of their sections."""
    return velocity[:, 3:] + cross(velocity[:, :3], points)


@dataclass(frozen=True)
class FreeFreeState:
    """A time step's state: the stress unknowns with their Newmark rates (``stress.x = vec(Lambda_m)``, with
    Lambda(tau_1) too), the proximal section's motion, the time (s) and the friction anchors."""

    stress: NewmarkState
    base: BaseMotion
    time: float = 0.0
    #: the stick-slip friction's anchors (k, 3) m at the contact points, or None (none yet, or not that law)
    anchors: np.ndarray | None = None


@dataclass(frozen=True)
class ProximalWrench:
    """The wrench applied to the rod at X = 0 (moment in N m, force in N): ``follower`` F_- in the section's
    frame (it turns with the base, (4.9)) plus ``world`` f_- in the inertial frame (4.10)."""

    follower: np.ndarray = field(default_factory=lambda: np.zeros(6))
    world: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        object.__setattr__(self, "follower", _vector(self.follower, 6, "proximal follower wrench"))
        object.__setattr__(self, "world", _vector(self.world, 6, "proximal world wrench"))

    def stress(self, R0: np.ndarray, extra_force=None) -> np.ndarray:
        """Lambda(tau_1) = -F_- - diag(R_0^T, R_0^T) f_- (4.9)-(4.10); ``extra_force`` (3,) adds to f_-'s force
        (a contact at the base, (4.41))."""
        f = self.world if extra_force is None else self.world + np.concatenate((np.zeros(3), extra_force))
        return -self.follower - np.concatenate((R0.T @ f[:3], R0.T @ f[3:]))


# -- walls ------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlaneWall:
    """The half-space ``(r - point) . normal > 0`` is wall (``normal`` points into it): phi = that distance, w =
    -normal."""

    point: np.ndarray
    normal: np.ndarray

    def __post_init__(self) -> None:
        n = _vector(self.normal, 3, "plane normal")
        if not np.linalg.norm(n) > 0:
            raise ValueError("plane normal: must not be zero")
        object.__setattr__(self, "point", _vector(self.point, 3, "plane point"))
        object.__setattr__(self, "normal", n / np.linalg.norm(n))

    def distance(self, points: np.ndarray, derivatives: bool = False):
        """``(phi (k,), w (k, 3), dphi/dr (k, 3), dw/dr (k, 3, 3))``, the last two None without derivatives."""
        points = np.asarray(points, dtype=float)
        phi = (points - self.point) @ self.normal
        w = np.broadcast_to(-self.normal, points.shape).copy()
        if not derivatives:
            return phi, w, None, None
        return phi, w, np.broadcast_to(self.normal, points.shape).copy(), np.zeros(points.shape + (3,))


@dataclass(frozen=True)
class BlobWall:
    """A blobby vessel (:class:`catheter_sim_ros.surfaces.BlobSurface`; wall where zeta > 0).

    ``distance="iterative"``: (4.32)-(4.34), the point moved along its fixed normal w(r) (4.31) until zeta
    vanishes, Newton on the offset from the Taubin estimate; no derivatives. ``"taubin"``: ``phi = zeta / |grad
    zeta|`` (5.14), with the exact derivatives of phi and w from the Hessian (for the implicit contact)."""

    surface: object
    distance_estimate: str = "iterative"

    def __post_init__(self) -> None:
        if self.distance_estimate not in ("iterative", "taubin"):
            raise ValueError(f"contact distance: must be 'iterative' or 'taubin' (got {self.distance_estimate!r})")

    def distance(self, points: np.ndarray, derivatives: bool = False):
        points = np.asarray(points, dtype=float)
        finite = np.all(np.isfinite(points) & (np.abs(points) < WILD_TRIAL), axis=1)
        if not np.all(finite):
            # a line search's wild trial: NaN distances make its residual non-finite, so the search backs off
            out = [np.full(points.shape[0], np.nan), np.full(points.shape, np.nan), None, None]
            if derivatives:
                out[2], out[3] = np.full(points.shape, np.nan), np.full(points.shape + (3,), np.nan)
            if np.any(finite):
                part = self.distance(points[finite], derivatives)
                for o, p in zip(out, part):
                    if o is not None:
                        o[finite] = p
            return tuple(out)
        sample = self.surface.evaluate(points, hessian=derivatives)
        grad, zeta = sample.gradient, sample.zeta
        norm = np.maximum(np.sqrt(np.einsum("ki,ki->k", grad, grad)), 1e-300)
        w = -grad / norm[:, None]
        phi = zeta / norm
        if derivatives:
            H = sample.hessian
            Hg = (H @ grad[..., None])[..., 0]
            dphi = grad / norm[:, None] - zeta[:, None] * Hg / norm[:, None] ** 3
            dw = -H / norm[:, None, None] + grad[:, :, None] * Hg[:, None, :] / norm[:, None, None] ** 3
            return phi, w, dphi, dw
        if self.distance_estimate == "iterative":
            phi = ray_distance(self.surface, points, sample)                            # (4.32)-(4.34)
        return phi, w, None, None


@dataclass(frozen=True)
class PenaltyContact:
    """Penalty contact with Coulomb friction (4.35)-(4.39) on ``nodes`` equidistant contact nodes (4.44).

    Args:
        wall: a :class:`PlaneWall` or :class:`BlobWall` (anything with ``distance(points, derivatives)``).
        stiffness: penalty lambda (N/m), > 0.
        friction: Coulomb coefficient mu, >= 0.
        nodes: m_c >= 2: the ends carry concentrated forces, the m_c - 1 segments one force each at their centre.
        mode: ``"thesis"`` (Algorithm 2) or ``"implicit"`` (see the module docstring).
        friction_law: ``"sliding"`` (the thesis' (4.37)-(4.39): mu |n| against the slip velocity) or
            ``"stick_slip"`` (the quasi-static path's elastic-plastic law of :mod:`catheter_sim_ros.contact`: the
            node sticks to an anchor on a stiff spring up to ``slip_length`` of tangential displacement, then
            slides at exactly mu |n|; the anchors travel in :class:`FreeFreeState`). The sliding law cannot hold a
            node: below :data:`FRICTION_SLIP_SPEED` its force falls to zero, so a rod resting on a slope creeps.
        slip_length: the stick-slip law's elastic slip (m), > 0.
        damping: Hunt-Crossley's alpha (s/m), >= 0: the normal force becomes ``lambda depth max(1 + alpha
            depth_rate, 0)``, larger while the node goes in than while it comes out, so a contact loses energy (a
            restitution below 1, about ``1 - 2/3 alpha v_in`` for small ``alpha v_in``) yet stays continuous where
            it begins and never pulls. Friction's bound stays mu lambda depth. 0 (the thesis' (4.35)): elastic contact.
    """

    wall: object
    stiffness: float
    friction: float = 0.0
    nodes: int = 100
    mode: str = "thesis"
    friction_law: str = "sliding"
    slip_length: float = STICK_SLIP_LENGTH
    damping: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stiffness) and self.stiffness > 0):
            raise ValueError(f"contact.stiffness: must be a finite number > 0 N/m (got {self.stiffness!r})")
        if not (math.isfinite(self.friction) and self.friction >= 0):
            raise ValueError(f"contact.friction: must be a finite number >= 0 (got {self.friction!r})")
        if not (isinstance(self.nodes, (int, np.integer)) and self.nodes >= 2):
            raise ValueError(f"contact.nodes: must be an integer >= 2 (got {self.nodes!r})")
        if self.mode not in ("thesis", "implicit"):
            raise ValueError(f"contact.mode: must be 'thesis' or 'implicit' (got {self.mode!r})")
        if self.friction_law not in FRICTION_LAWS:
            raise ValueError(f"contact.friction_law: must be one of {', '.join(FRICTION_LAWS)} "
                             f"(got {self.friction_law!r})")
        if not (isinstance(self.slip_length, (int, float)) and math.isfinite(self.slip_length)
                and self.slip_length > 0):
            raise ValueError(f"contact.slip_length: must be a finite number > 0 m (got {self.slip_length!r})")
        if not (isinstance(self.damping, (int, float)) and math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"contact.damping: must be a finite number >= 0 s/m (got {self.damping!r})")

    @property
    def anchored(self) -> bool:
        """Whether friction needs anchors (the stick-slip law with mu > 0)."""
        return self.friction_law == "stick_slip" and self.friction > 0.0

    def forces(self, points: np.ndarray, velocities: np.ndarray, derivatives: bool = False,
               anchors: np.ndarray | None = None):
        """The world contact force on each of the points (k, 3) moving at the velocities (k, 3): (k, 3) in N; with
        ``derivatives`` also d f / d r and d f / d r_dot (k, 3, 3). The sliding law: the thesis mode uses the exact
        Coulomb direction (zero force along a zero slip), the implicit one the regularised one. The stick-slip law
        measures the slip from ``anchors`` (k, 3) m (None: no friction, as at a node's first touch)."""
        if self.friction_law == "stick_slip":
            return self._stick_slip_forces(points, velocities, derivatives, anchors)
        phi, w, dphi, dw = self.wall.distance(points, derivatives)
        lam, mu = self.stiffness, self.friction
        depth = np.maximum(phi, 0.0)
        rd = np.asarray(velocities, dtype=float)
        normal, d_normal, d_normal_drdot = self._normal(phi, w, dphi, dw, rd, derivatives)
        wr = np.einsum("ki,ki->k", w, rd)
        slip = rd - wr[:, None] * w                                                         # (4.38)
        speed = np.sqrt(np.einsum("ki,ki->k", slip, slip))
        if self.mode == "implicit" or derivatives:
            s = np.sqrt(speed * speed + FRICTION_SLIP_SPEED ** 2)
        else:
            s = np.where(speed > 0, speed, 1.0)
        u = slip / s[:, None]
        force = normal - mu * lam * depth[:, None] * u                                      # (4.37), (4.39)
        if not derivatives:
            return force, None, None
        on = (phi > 0).astype(float)
        d_depth = on[:, None] * dphi                                                        # (k, 3)
        I3 = np.eye(3)
        P = I3 - w[:, :, None] * w[:, None, :]
        # d slip = P d r_dot - (w r_dot^T + (w . r_dot) I) dw dr
        d_slip_dr = -(w[:, :, None] * rd[:, None, :] + wr[:, None, None] * I3) @ dw
        du = I3 / s[:, None, None] - slip[:, :, None] * slip[:, None, :] / s[:, None, None] ** 3
        d_force_dr = d_normal - mu * lam * (u[:, :, None] * d_depth[:, None, :]
                                            + depth[:, None, None] * (du @ d_slip_dr))
        d_force_drdot = d_normal_drdot - mu * lam * depth[:, None, None] * (du @ P)
        return force, d_force_dr, d_force_drdot

    def _normal(self, phi, w, dphi, dw, velocities, derivatives):
        """The normal force (4.35), with Hunt-Crossley's factor ``h = max(1 - alpha w . r_dot, 0)`` (w points into
        the lumen, so -w . r_dot is the depth's rate): (k, 3), and with ``derivatives`` d/dr and d/dr_dot (k, 3, 3)."""
        lam, alpha = self.stiffness, self.damping
        depth = np.maximum(phi, 0.0)
        h = on_h = None
        if alpha > 0.0:
            wr = np.einsum("ki,ki->k", w, velocities)
            h = np.maximum(1.0 - alpha * wr, 0.0)
            on_h = (h > 0).astype(float)
            scale = depth * h
        else:
            scale = depth
        normal = lam * scale[:, None] * w
        if not derivatives:
            return normal, None, None
        d_scale = (phi > 0).astype(float)[:, None] * dphi                                  # d depth / dr
        d_scale_drdot = np.zeros_like(d_scale)
        if h is not None:
            # d (w . r_dot) / dr = r_dot^T dw
            d_h_dr = -alpha * on_h[:, None] * np.einsum("ki,kij->kj", velocities, dw)
            d_scale = h[:, None] * d_scale + depth[:, None] * d_h_dr
            d_scale_drdot = -alpha * (depth * on_h)[:, None] * w
        d_normal = lam * (w[:, :, None] * d_scale[:, None, :] + scale[:, None, None] * dw)
        d_normal_drdot = lam * w[:, :, None] * d_scale_drdot[:, None, :]
        return normal, d_normal, d_normal_drdot

    def _stick_slip_forces(self, points, velocities, derivatives, anchors):
        """The normal force (4.35) and the elastic-plastic friction of
        :func:`catheter_sim_ros.contact.anchored_friction` on the activation ``max(phi, 0)``, with the slip from the
        anchors: friction depends on the positions only; only the normal force's damping, if any, on the
        velocities."""
        from .contact import anchored_friction

        phi, w, dphi, dw = self.wall.distance(points, derivatives)
        lam, mu = self.stiffness, self.friction
        depth = np.maximum(phi, 0.0)
        force, d_force_dr, d_force_drdot = self._normal(phi, w, dphi, dw, np.asarray(velocities, dtype=float),
                                                        derivatives)
        use_friction = mu > 0.0 and anchors is not None
        if use_friction:
            delta = np.asarray(points, dtype=float) - np.asarray(anchors, dtype=float)
            chain = (dw, (phi > 0).astype(float), dphi, np.eye(3)) if derivatives else ()
            friction, d_friction, _ = anchored_friction(delta, w, depth, mu * lam, self.slip_length, *chain)
            force = force + friction
            if derivatives:
                d_force_dr = d_force_dr + d_friction
        if not derivatives:
            return force, None, None
        return force, d_force_dr, d_force_drdot

    def next_anchors(self, points: np.ndarray, anchors: np.ndarray | None) -> np.ndarray | None:
        """Anchors for the next step from a converged step's contact points (k, 3): the return mapping of
        :func:`catheter_sim_ros.contact.return_map` (the elastic slip kept, the plastic part forgotten, a node off
        the wall anchored where it is). None where friction needs no anchors."""
        from .contact import return_map

        if not self.anchored:
            return None
        points = np.asarray(points, dtype=float)
        if anchors is None:
            return points.copy()
        phi, w, _, _ = self.wall.distance(points, False)
        return return_map(points, np.asarray(anchors, dtype=float), w, phi, self.slip_length)


@dataclass(frozen=True)
class SheathedWall:
    """An introducer sheath joined to a vessel at the insertion point: a point behind the insertion plane
    (``(r - point) . axis < 0``) is in a straight sheath about the insertion axis in which the centreline can
    move ``radius`` off the axis, one ahead of
    it is against ``vessel`` (a :class:`BlobWall` or :class:`PlaneWall`, or None: no wall ahead). The free-free
    catheter is whole, hub to tip, and the part not yet inserted lies in the sheath. ``offset`` (m) is added to
    the vessel's distance: the catheter's outer radius puts the contact on its surface (``contact.surface:
    catheter``), not on its centreline; the sheath's ``radius`` already is the centreline's clearance."""

    vessel: object
    point: np.ndarray
    axis: np.ndarray
    radius: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        a = _vector(self.axis, 3, "sheath axis")
        object.__setattr__(self, "axis", a / np.linalg.norm(a))
        object.__setattr__(self, "point", _vector(self.point, 3, "sheath point"))
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"sheath radius: must be a finite number > 0 m (got {self.radius!r})")
        if not (math.isfinite(self.offset) and self.offset >= 0):
            raise ValueError(f"contact offset: must be a finite number >= 0 m (got {self.offset!r})")

    def distance(self, points: np.ndarray, derivatives: bool = False):
        points = np.asarray(points, dtype=float)
        rel = points - self.point
        along = rel @ self.axis
        radial = rel - along[:, None] * self.axis
        rho = np.sqrt(np.einsum("ki,ki->k", radial, radial))
        safe = np.where(rho > 1e-300, rho, 1.0)
        u = np.where((rho > 1e-300)[:, None], radial / safe[:, None], 0.0)
        phi = rho - self.radius
        w = -u
        dphi = u.copy() if derivatives else None
        dw = None
        if derivatives:
            P = np.eye(3) - self.axis[:, None] * self.axis[None, :]
            dw = -(P - u[:, :, None] * u[:, None, :]) / safe[:, None, None]
        ahead = along >= 0.0
        if self.vessel is None:
            phi[ahead] = -1.0                                   # nothing to touch ahead of the sheath
        elif np.any(ahead):
            vp, vw, vdp, vdw = self.vessel.distance(points[ahead], derivatives)
            phi[ahead], w[ahead] = vp + self.offset, vw
            if derivatives:
                dphi[ahead], dw[ahead] = vdp, vdw
        return phi, w, dphi, dw


@dataclass(frozen=True)
class ProximalHand:
    """A hand holding the catheter's hub: a spring-damper between the base section and a commanded pose, whose
    wrench on the rod (world frame, about the base point) is

        n = K (p - r_0) + D (v - r_dot_0),   c = K_r e + D_r (w - R_0 Omega_0),   e = vee(A - A^T) / 2,
        A = R_cmd R_0^T

    (e is the rotation from the base to the command, sin(angle) times its axis). It is a function of the step's
    base unknowns, with its derivative, so a stiff hand needs no small time step.

    Args:
        pose: the commanded hub pose (4, 4).
        velocity: its world linear velocity (m/s); angular_velocity: its world angular velocity (rad/s).
        stiffness / damping: K (N/m) and D (N s/m), >= 0.
        rotational_stiffness / rotational_damping: K_r (N m/rad) and D_r (N m s/rad), >= 0.
    """

    pose: np.ndarray
    stiffness: float
    damping: float
    rotational_stiffness: float
    rotational_damping: float
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for key in ("stiffness", "damping", "rotational_stiffness", "rotational_damping"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"hand {key}: must be a finite number >= 0 (got {value!r})")

    def wrench(self, base: BaseMotion, T: np.ndarray, c_v: float, derivatives: bool = True):
        """The hand's pull on the hub in a trial base motion: world moment and force (6,) and, with
        ``derivatives``, their derivative (6, 6) in nu_0 = (Theta_0, r_0) (``T`` = T(Theta_0), ``c_v`` =
        d r_dot / d r)."""
        g = np.asarray(self.pose, dtype=float)
        R0, Rc = base.R, g[:3, :3]
        A = Rc @ R0.T
        e = 0.5 * vee3(A - A.T)
        omega_s = R0 @ base.omega
        force = self.stiffness * (g[:3, 3] - base.r) + self.damping * (np.asarray(self.velocity) - base.r_dot)
        moment = self.rotational_stiffness * e + self.rotational_damping * (np.asarray(self.angular_velocity)
                                                                            - omega_s)
        if not derivatives:
            return np.concatenate((moment, force)), None
        # delta A = -A hat(R_0 T dTheta): e's derivative column by column in the spatial rotation
        E = np.stack([0.5 * vee3(-A @ hat3(col) + (A @ hat3(col)).T) for col in np.eye(3)], axis=1)
        d = np.zeros((6, 6))
        d[:3, :3] = self.rotational_stiffness * E @ R0 @ T - \
            self.rotational_damping * R0 @ (c_v * np.eye(3) - hat3(base.omega) @ T)
        d[3:, 3:] = -(self.stiffness + self.damping * c_v) * np.eye(3)
        return np.concatenate((moment, force)), d


# -- the solver -------------------------------------------------------------------------------------------------

@dataclass
class FreeFreeEvaluation(CollocationEvaluation):
    """A free-free residual: also the stress unknowns x (with Lambda(tau_1)), the base motion of the trial and the
    spatial velocities at the kinematic nodes (n+1, 6)."""

    stress_x: np.ndarray = None
    base: BaseMotion = None
    velocities: np.ndarray = None
    contact_forces: np.ndarray | None = None
    hand_wrench: np.ndarray | None = None


@dataclass
class FreeFreeStep:
    """One time step: the new state (the old one if it failed), the Newton outcome of the (last) solve, the world
    contact forces at the contact points (k, 3) (N) and where they are (k, 3), and the iterations of both stages."""

    state: FreeFreeState
    result: CollocationResult
    contact_forces: np.ndarray
    contact_points: np.ndarray
    iterations: int

    @property
    def converged(self) -> bool:
        return self.result.converged

    @property
    def tip_force(self) -> np.ndarray:
        """The contact force on the tip (N, world)."""
        return self.contact_forces[-1]


@dataclass(frozen=True)
class FreeFreeCollocation(DynamicCollocation):
    """The dynamic free-free rod of thesis §4.1-4.2 (see the module docstring), optionally in contact (§4.4-4.6).

    Args (beyond :class:`DynamicCollocation`'s; ``base`` is only the pose of :meth:`rest_state`):
        proximal: the wrench applied at X = 0 (the hand), constant within a step.
        contact: a :class:`PenaltyContact` or None.
    """

    proximal: ProximalWrench = field(default_factory=ProximalWrench)
    contact: PenaltyContact | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        # the same strain basis with six leading zero columns: the base unknowns drive no strain
        eb = self._end_basis
        pad = np.zeros(eb.shapes.shape[:2] + (1,))                   # a node whose shape function is zero
        object.__setattr__(self, "_end_basis_ext", EndBasis.factored(
            eb.h, np.concatenate((pad, eb.shapes), axis=2), np.concatenate((pad, eb.shape_slopes), axis=2),
            eb.weights, np.arange(6), True, eb.xi_o))
        s0, l = self.grid.s, self.rod.length
        pts = self._kinematic_points()
        object.__setattr__(self, "_contact_X", pts)
        object.__setattr__(self, "_contact_index", np.searchsorted(self.grid.X, pts))
        if self.contact is not None:
            m_c = int(self.contact.nodes)
            dX = (l - s0) / (m_c - 1)
            seg = np.clip(np.floor((self.nodes - s0) / dX).astype(int), 0, m_c - 2)
            # (4.45): the distributed force at a collocation node is its segment's centre force over dX (point
            # 1 + segment: the points are the base, the m_c - 1 centres, the tip); none at the rod's ends
            weight = np.full(self.nodes.size, 1.0 / dX)
            weight[0] = weight[-1] = 0.0
            object.__setattr__(self, "_node_segment", 1 + seg)
            object.__setattr__(self, "_node_weight", weight)

    def _kinematic_points(self) -> np.ndarray:
        if self.contact is None:
            return np.zeros(0)
        s0, l = float(self.start), self.rod.length
        m_c = int(self.contact.nodes)
        X = s0 + (l - s0) * np.arange(m_c) / (m_c - 1)                                     # (4.44)
        return np.concatenate(([s0], 0.5 * (X[:-1] + X[1:]), [l]))

    # -- states ---------------------------------------------------------------------------------------------------

    def rest_state(self, x: np.ndarray | None = None, velocity=(0.0, 0.0, 0.0),
                   angular_velocity=(0.0, 0.0, 0.0)) -> FreeFreeState:
        """A state with stress x (default none; Lambda(tau_1) is set from the proximal wrench) at ``self.base``,
        moving as a rigid body at world ``velocity`` (m/s) about the base with body ``angular_velocity`` (rad/s):
        the strain rates are zero, so every section moves with the base (the impact's initial condition)."""
        x = np.zeros(self.size) if x is None else np.array(x, dtype=float)
        x[:6] = self.proximal.stress(self.base[:3, :3])
        return FreeFreeState(NewmarkState(x, np.zeros_like(x), np.zeros_like(x)),
                             BaseMotion.at(self.base, velocity, angular_velocity))

    def unknowns(self, state: FreeFreeState) -> np.ndarray:
        """Sigma (4.12) of a state as a step's start: Theta_0 = 0 (no rotation from its own frame)."""
        return np.concatenate((np.zeros(3), state.base.r, state.stress.x[6:]))

    # -- the residual ---------------------------------------------------------------------------------------------

    def _base_trial(self, y: np.ndarray, state: FreeFreeState):
        """Base pose and motion of the trial nu_0 = y[:6] ((4.4)-(4.8)) and, for the Jacobian, T(Theta)."""
        nm = self.newmark
        theta, r0 = y[:3], y[3:6]
        b = state.base
        R0 = b.R @ exp_so3(theta)                                                           # (4.5)
        p, v = nm.history(NewmarkState(b.r, b.r_dot, b.r_ddot))
        r_dot, r_ddot = nm.rates(r0, p, v)                                                  # (4.4)
        k, lj = nm.history(NewmarkState(np.zeros(3), b.omega, b.omega_dot))                # (4.8)
        omega, omega_dot = nm.rates(theta, k, lj)                                           # (4.7)
        return BaseMotion(R0, r0.copy(), omega, omega_dot, r_dot, r_ddot), right_jacobian_so3(theta)

    def evaluate_free(self, y: np.ndarray, state: FreeFreeState, loads: CollocationLoads | None = None,
                      fixed_forces: np.ndarray | None = None, implicit_contact: bool = False,
                      jacobian: bool = True, proximal: ProximalWrench | None = None,
                      hand: "ProximalHand | None" = None) -> FreeFreeEvaluation:
        """The residual R(Sigma) (3.20) of the step from ``state`` and, if asked, its Jacobian dR/dSigma ((3.21)
        with (4.13)-(4.19)).

        Args:
            y: Sigma = (Theta_0, r_0, Lambda(tau_2), ..., Lambda(tau_m)) (6 m,).
            state: the state at the step's start (step j).
            loads: distributed and tip loads (default ``self.loads``).
            fixed_forces: world contact forces (k, 3) at the contact points, held (the thesis' constrained stage).
            implicit_contact: the contact forces as functions of y instead.
            jacobian: also compute dR/dSigma.
            proximal: the wrench at X = 0 for this step (default ``self.proximal``): a hand that sets it per step.
            hand: a :class:`ProximalHand` whose spring-damper wrench on the base (a function of nu_0) adds to it.
        """
        loads = loads or self.loads
        prox = proximal or self.proximal
        y = np.asarray(y, dtype=float)
        n = self.nodes.size
        N = 6 * n
        nm = self.newmark
        base, T = self._base_trial(y, state)
        R0, r0 = base.R, base.r
        use_contact = self.contact is not None and (implicit_contact or fixed_forces is not None)
        base_force = fixed_forces[0] if fixed_forces is not None else None
        # the base contact (4.41) depends on r_0 and its rate only: known before the kinematics
        d_base_force = None
        if implicit_contact and self.contact is not None:
            f0, dfr, dfv = self.contact.forces(r0[None], base.r_dot[None], derivatives=jacobian,
                                               anchors=None if state.anchors is None else state.anchors[:1])
            base_force = f0[0]
            if jacobian:
                d_base_force = np.zeros((3, 6))
                d_base_force[:, 3:] = dfr[0] + (nm.b / nm.a) * dfv[0]
        hand_wrench = d_hand = None
        if hand is not None:
            hand_wrench, d_hand = hand.wrench(base, T, nm.b / nm.a, jacobian)
            prox = ProximalWrench(prox.follower, prox.world + hand_wrench)
        lam1 = prox.stress(R0, base_force)
        x = np.concatenate((lam1, y[6:]))
        lam = x.reshape(n, 6)
        f_hist, h_hist = nm.history(state.stress)
        x_dot, x_ddot = nm.rates(x, f_hist, h_hist)
        g0 = base.pose
        world = loads.world or use_contact or np.any(prox.world != 0) or base_force is not None
        kin = forward(x, self.grid, g0, derivatives=jacobian)
        eta0 = base.twist()
        V, om = eta0[3:], base.omega
        eta0_dot = base.twist_rate()                                                       # (4.3)
        A0 = Ad(g0)
        v0, a0 = A0 @ eta0, A0 @ eta0_dot
        c_v, c_a = nm.b / nm.a, 1.0 / nm.a
        ext = np.zeros(6)
        x_ext, xd_ext, xdd_ext = (np.concatenate((ext, u)) for u in (x, x_dot, x_ddot))
        Jext = S = None
        motion_base = (v0, a0, None, None)
        if jacobian:
            Rt = R0 @ T
            S = np.zeros((6, 6))                                # d nu_0 -> spatial twist of the base
            S[:3, :3] = Rt
            S[3:, :3] = hat3(r0) @ Rt
            S[3:, 3:] = np.eye(3)
            d_eta0 = np.zeros((6, 6))                                                       # (4.18)
            d_eta0[:3, :3] = c_v * np.eye(3)
            d_eta0[3:, :3] = hat3(V) @ T
            d_eta0[3:, 3:] = c_v * R0.T
            d_eta0_dot = np.zeros((6, 6))                                                   # (4.19)
            d_eta0_dot[:3, :3] = c_a * np.eye(3)
            d_eta0_dot[3:, :3] = (hat3(R0.T @ base.r_ddot) - hat3(om) @ hat3(V)) @ T + c_v * hat3(V)
            d_eta0_dot[3:, 3:] = (c_a * np.eye(3) - c_v * hat3(om)) @ R0.T
            dv0 = np.zeros((6, 6 + N))
            da0 = np.zeros((6, 6 + N))
            dv0[:, :6] = -ad(v0) @ S + A0 @ d_eta0
            da0[:, :6] = -ad(a0) @ S + A0 @ d_eta0_dot
            motion_base = (v0, a0, dv0, da0)
            Jext = np.concatenate((np.broadcast_to(S, (kin.J.shape[0], 6, 6)), kin.J), axis=2)
        mo = rod_motion(kin.g, Jext, self._end_basis_ext, x_ext, xd_ext, xdd_ext, c_v, c_a,
                        derivatives=jacobian, base=motion_base)
        idx = self.grid.contact
        R = kin.g[idx, :3, :3]
        Hinv = self._node_compliance
        xi = lam * Hinv + self._node_reference
        dist = np.asarray(loads.distributed_wrench, dtype=float)
        world_force = self._node_density[:, None] * np.asarray(loads.gravity, dtype=float)[None, :] + dist[3:]
        world_force = np.broadcast_to(world_force, (n, 3)).copy()
        tip_world = np.concatenate((np.asarray(loads.tip_moment, dtype=float), np.asarray(loads.tip_force, float)))
        forces = d_forces = None
        if use_contact:
            ci = self._contact_index
            pts = kin.g[ci, :3, 3]
            vel = mo.velocity[ci]
            if implicit_contact:
                rdot = _point_velocities(vel, pts)
                forces, dfr, dfv = self.contact.forces(pts, rdot, derivatives=jacobian, anchors=state.anchors)
                if jacobian:
                    Jc = Jext[ci]
                    dr = Jc[:, 3:] - hat3(pts) @ Jc[:, :3]                     # delta r = zeta_v + zeta_w x r
                    dV = mo.d_velocity[ci]
                    drdot = dV[:, 3:] - hat3(pts) @ dV[:, :3] + hat3(vel[:, :3]) @ dr
                    d_forces = dfr @ dr + dfv @ drdot                                      # (k, 3, 6 + N)
                forces[0] = base_force
            else:
                forces = np.asarray(fixed_forces, dtype=float)
            world_force += self._node_weight[:, None] * forces[self._node_segment]         # (4.45)
            tip_world[3:] += forces[-1]                                                    # (4.41)
        Fbar = np.tile(np.asarray(loads.follower_distributed_wrench, dtype=float), (n, 1))
        Fbar[:, 3:] += np.einsum("kji,kj->ki", R, world_force)
        Fbar[:, :3] += np.einsum("kji,j->ki", R, dist[:3])
        res = np.einsum("kji,kj->ki", ad(xi), lam) - Fbar - (lam.T @ self._differentiation).T
        inertial, d_inertial = mo.inertial(kin.g[idx], None if Jext is None else Jext[idx], idx, self._node_inertia,
                                           self._node_drag)
        res += inertial
        Rl = R[-1]
        F_plus = np.asarray(loads.follower_tip_wrench, dtype=float) + np.concatenate(
            (Rl.T @ tip_world[:3], Rl.T @ tip_world[3:]))
        i = self._interface
        res[i] = lam[i] - lam[i + 1]
        res[-1] = lam[-1] - F_plus
        jac = None
        if jacobian:
            cols = 6 + N
            jac = np.zeros((n, 6, cols))
            local = np.swapaxes(ad(xi), 1, 2) + coad_matrix(lam) * Hinv[:, None, :]
            block = jac[:, :, 6:].reshape(n, 6, n, 6)
            k = np.arange(n)
            block[k, :, k, :] = local
            block -= np.einsum("jk,ab->kajb", self._differentiation, np.eye(6))
            if world:
                Jw = Jext[idx, :3, :]
                jac[:, 3:, :] -= np.swapaxes(R, 1, 2) @ hat3(world_force) @ Jw
                if np.any(dist[:3] != 0):
                    jac[:, :3, :] -= np.swapaxes(R, 1, 2) @ hat3(dist[:3]) @ Jw
            if d_forces is not None:
                jac[:, 3:, :] -= np.swapaxes(R, 1, 2) @ (self._node_weight[:, None, None]
                                                         * d_forces[self._node_segment])
            jac += d_inertial
            jac[i] = 0.0
            blk = jac[:, :, 6:].reshape(n, 6, n, 6)
            blk[i, :, i, :] = np.eye(6)
            blk[i, :, i + 1, :] = -np.eye(6)
            jac[-1] = 0.0
            jac[-1, :, 6 + N - 6:] = np.eye(6)
            Jl = Jext[idx[-1], :3, :]
            jac[-1, :3] -= Rl.T @ hat3(tip_world[:3]) @ Jl
            jac[-1, 3:] -= Rl.T @ hat3(tip_world[3:]) @ Jl
            if d_forces is not None:
                jac[-1, 3:] -= Rl.T @ d_forces[-1]
            jac = jac.reshape(N, cols)
            # back to Sigma: the nu_0 columns collect the base's own and those through Lambda(tau_1) (4.13)-(4.14)
            f = prox.world.copy()
            if base_force is not None:
                f[3:] += base_force
            d_lam1 = np.zeros((6, 6))
            d_lam1[:3, :3] = -hat3(R0.T @ f[:3]) @ T
            d_lam1[3:, :3] = -hat3(R0.T @ f[3:]) @ T
            if d_base_force is not None:
                d_lam1[3:] -= R0.T @ d_base_force
            if d_hand is not None:
                d_lam1[:3] -= R0.T @ d_hand[:3]
                d_lam1[3:] -= R0.T @ d_hand[3:]
            out = jac[:, 6:].copy()
            out[:, :6] = jac[:, :6] + jac[:, 6:12] @ d_lam1
            jac = out
        ev = FreeFreeEvaluation(y, res.ravel(), jac, lam.T.copy(), kin.g, idx)
        ev.stress_x, ev.base, ev.velocities = x, base, mo.velocity
        ev.contact_forces = forces
        ev.hand_wrench = hand_wrench
        return ev

    # -- time stepping --------------------------------------------------------------------------------------------

    def _force_scale(self, state: FreeFreeState, loads: CollocationLoads, forces, prox: ProximalWrench,
                     hand=None) -> float:
        """Force scale (N) of the convergence test: the loads, the proximal wrench, the hand's pull towards its
        command, the contact forces, the stress of the state, or the momentum the rod would lose in one step,
        whichever is largest, and at least :data:`FORCE_FLOOR` of the force that bends the rod by a radian and the
        rod's weight (:data:`WEIGHT_FLOOR`)."""
        l = self.rod.length - self.grid.s
        mass = float(np.sum(self._node_density) * l / self.nodes.size)
        speed = float(np.linalg.norm(state.base.r_dot) + np.linalg.norm(state.base.omega) * l)
        scales = [self._scale(loads), self._stress_scale(state.stress.x), mass * speed / self.time_step,
                  float(np.abs(prox.follower[3:]).max()), float(np.abs(prox.world[3:]).max()),
                  float(np.abs(prox.follower[:3]).max()) / l, float(np.abs(prox.world[:3]).max()) / l]
        if forces is not None:
            scales.append(float(np.abs(forces).max(initial=0.0)))
        if hand is not None:
            b = state.base
            g = np.asarray(hand.pose, dtype=float)
            scales.append(hand.stiffness * float(np.linalg.norm(g[:3, 3] - b.r))
                          + hand.damping * float(np.linalg.norm(np.asarray(hand.velocity) - b.r_dot)))
            scales.append((hand.rotational_stiffness * float(np.linalg.norm(g[:3, :3] - b.R))
                           + hand.rotational_damping * float(np.linalg.norm(hand.angular_velocity))) / l)
        scales.append(FORCE_FLOOR * float(self.rod.hookean(np.array([self.grid.s]))[0, 1]) / l ** 2)
        scales.append(WEIGHT_FLOOR * mass)
        return max(scales)

    def _solve_stage(self, state, y0, loads, fixed_forces, implicit, tolerance, max_iterations, reuse, prox,
                     hand=None):
        """Newton on one stage; with ``reuse`` first the simplified Newton on the kept factorisation (as
        :meth:`DynamicCollocation.step`), then the full one if that fails."""
        row_scale = self._row_scale / self._force_scale(state, loads, fixed_forces, prox, hand)

        def evaluate(y, jacobian=True):
            return self.evaluate_free(y, state, loads, fixed_forces, implicit, jacobian, prox, hand)
        result = None
        if reuse is not None:
            result = simplified_newton(evaluate, y0.copy(), row_scale, tolerance, max_iterations, reuse,
                                       CollocationResult)
        if result is None or not result.converged:
            result = newton(evaluate, y0.copy(), row_scale, tolerance, max_iterations, CollocationResult)
            if reuse is not None:
                reuse.lu = None
        return result

    def contact_state(self, ev: FreeFreeEvaluation, anchors: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (k, 3), velocities (k, 3) and contact forces (k, 3) (world; N) at the contact points of an
        evaluated state (forces zero without contact); ``anchors``: the stick-slip law's (k, 3)."""
        ci = self._contact_index
        pts = ev.poses[ci, :3, 3]
        vel = ev.velocities[ci]
        rdot = _point_velocities(vel, pts)
        if self.contact is None:
            return pts, rdot, np.zeros_like(pts)
        return pts, rdot, self.contact.forces(pts, rdot, anchors=anchors)[0]

    def advance(self, state: FreeFreeState, loads: CollocationLoads | None = None, tolerance: float = 1e-10,
                max_iterations: int = 50, guesses: dict | None = None, reuse: bool = False,
                proximal: ProximalWrench | None = None, hand: "ProximalHand | None" = None,
                split: int = 0) -> FreeFreeStep:
        """One time step of Algorithm 2 (or one implicit solve). ``guesses`` (a dict the caller keeps between
        steps) holds each stage's last solution, the thesis' warm starts, and with ``reuse`` each stage's kept
        Jacobian factorisation (a simplified Newton, refreshed when it stops contracting: at m = 300 a Jacobian
        costs about twenty residuals); without it every stage starts from the state with a fresh Jacobian. Never
        raises: a failed solve returns the old state and ``converged = False``. ``proximal``: the wrench at X = 0
        during this step (default ``self.proximal``); ``hand``: a spring-damper holding the base (its wrench is
        implicit in the step). ``split``: a step that fails is tried again as two half steps, up to ``split``
        halvings (the Newmark state carries over between step sizes; a hand keeps its end-of-step command in both
        halves, a lead of at most one step's motion)."""
        step = self._advance_once(state, loads, tolerance, max_iterations, guesses, reuse, proximal, hand)
        if step.converged or split <= 0:
            return step
        half = self._halved()
        inner = {} if guesses is None else guesses.setdefault("half_step", {})
        # Warm starts travel with the solution, in both directions: the half steps start from this step's latest
        # solution, not from the previous halving's, which can be hundreds of steps old, and the next full step
        # starts from the second half's, not from the step before the failure. Kept per step size, in the carotid
        # push at m = 300 8 of 10 half steps failed and were halved again (the worst step 177 s); carried, none.
        _carry_solutions(guesses, inner)
        first = half.advance(state, loads, tolerance, max_iterations, inner, reuse, proximal, hand, split - 1)
        if not first.converged:
            return first
        second = half.advance(first.state, loads, tolerance, max_iterations, inner, reuse, proximal, hand, split - 1)
        second.iterations += first.iterations + step.iterations
        if second.converged:
            _carry_solutions(inner, guesses)
        return second

    def _halved(self) -> "FreeFreeCollocation":
        """The same rod with half the time step (built once)."""
        half = getattr(self, "_half", None)
        if half is None:
            half = replace(self, time_step=0.5 * self.time_step)
            object.__setattr__(self, "_half", half)
        return half

    def _advance_once(self, state, loads, tolerance, max_iterations, guesses, reuse, proximal, hand) -> FreeFreeStep:
        loads = loads or self.loads
        prox = proximal or self.proximal
        guesses = {} if guesses is None else guesses

        def kept(stage):
            return guesses.setdefault(f"{stage}_jacobian", JacobianReuse()) if reuse else None
        start = self.unknowns(state)
        mode = None if self.contact is None else self.contact.mode
        if self.contact is not None and self.contact.anchored and state.anchors is None:
            # the first step of the stick-slip law: anchored where the contact points start
            state = replace(state, anchors=self.poses(state)[self._contact_index, :3, 3].copy())
        iterations = 0
        forces = None
        if mode == "implicit":
            result = self._solve_stage(state, _warm_start(guesses, "implicit", start), loads, None, True, tolerance,
                                       max_iterations, kept("implicit"), prox, hand)
            iterations = result.iterations
            if result.converged:
                _remember(guesses, "implicit", result.x)
                forces = result.evaluation.contact_forces
        else:
            result = self._solve_stage(state, _warm_start(guesses, "free", start), loads, None, False, tolerance,
                                       max_iterations, kept("free"), prox, hand)
            iterations = result.iterations
            if result.converged:
                _remember(guesses, "free", result.x)
                if mode == "thesis":
                    _, _, forces = self.contact_state(result.evaluation, state.anchors)
                    if np.any(forces != 0):
                        result = self._solve_stage(state, _warm_start(guesses, "constrained", result.x), loads,
                                                   forces, False, tolerance, max_iterations, kept("constrained"),
                                                   prox, hand)
                        iterations += result.iterations
                        if result.converged:
                            _remember(guesses, "constrained", result.x)
                    else:
                        _remember(guesses, "constrained", None)
        pts = result.evaluation.poses[self._contact_index, :3, 3]
        if forces is None:
            forces = np.zeros_like(pts)
        if not result.converged:
            return FreeFreeStep(state, result, forces, pts, iterations)
        ev = result.evaluation
        anchors = None if self.contact is None else self.contact.next_anchors(pts, state.anchors)
        new = FreeFreeState(self.newmark.advance(state.stress, ev.stress_x), ev.base, state.time + self.time_step,
                            anchors)
        return FreeFreeStep(new, result, forces, pts, iterations)

    # -- observables ----------------------------------------------------------------------------------------------

    def _motion(self, state: FreeFreeState):
        x = state.stress.x
        kin = forward(x, self.grid, state.base.pose, derivatives=False)
        b = state.base
        A0 = Ad(b.pose)
        ext = np.zeros(6)
        mo = rod_motion(kin.g, None, self._end_basis_ext, np.concatenate((ext, x)),
                        np.concatenate((ext, state.stress.xdot)), np.concatenate((ext, state.stress.xddot)),
                        derivatives=False, base=(A0 @ b.twist(), A0 @ b.twist_rate(), None, None))
        return kin, mo

    def poses(self, state: FreeFreeState) -> np.ndarray:
        """Poses (n+1, 4, 4) at the kinematic nodes (material coordinates ``self.grid.X``)."""
        return self._motion(state)[0].g

    def momentum(self, state: FreeFreeState) -> np.ndarray:
        """Spatial momentum of a state, (6,): angular about the world origin (kg m^2/s), linear (kg m/s),
        ``int Ad_g^-T M eta dX`` (trapezoid rule on the kinematic grid, each segment with its own inertia)."""
        kin, mo = self._motion(state)
        Ai = Ad_inv(kin.g)
        eta = (Ai @ mo.velocity[..., None])[..., 0]
        X, h = self.grid.X, self.grid.h
        inertia = self.rod.inertia(0.5 * (X[:-1] + X[1:]))
        q = np.swapaxes(Ai[1:], 1, 2) @ (inertia * eta[1:])[..., None]
        p = np.swapaxes(Ai[:-1], 1, 2) @ (inertia * eta[:-1])[..., None]
        return 0.5 * np.sum(h[:, None] * (p[..., 0] + q[..., 0]), axis=0)

    def energy(self, state: FreeFreeState) -> tuple[float, float]:
        """Kinetic and elastic energies (J), as :meth:`DynamicCollocation.energy` with the base moving."""
        kin, mo = self._motion(state)
        eta = (Ad_inv(kin.g) @ mo.velocity[..., None])[..., 0]
        X, h = self.grid.X, self.grid.h
        inertia = self.rod.inertia(0.5 * (X[:-1] + X[1:]))
        kinetic = 0.25 * float(np.sum(h[:, None] * inertia * (eta[:-1] ** 2 + eta[1:] ** 2)))
        _, elastic = super().energy(replace(state.stress, xdot=np.zeros_like(state.stress.x),
                                            xddot=np.zeros_like(state.stress.x)))
        return kinetic, elastic


# -- the stepper (solver.name: dynamic) ------------------------------------------------------------------------

#: Newmark gamma of the node's dynamic solver: the collocation's spurious modes (Re s up to ~1e4 1/s for the
#: thesis' rubber rod at m = 12-24, growing 1-9 % per step undamped at Delta t <= 1 ms) are damped from gamma ~ 0.55;
#: 0.6 (beta = 0.3025) damps them everywhere we looked, at the price of first-order accuracy in time. The thesis'
#: 1/2 (undamped) stays available.
NODE_GAMMA = 0.6
#: The introducer sheath's default play, as a fraction of the catheter's radius: a close fit. The quasi-static
#: solvers clamp the catheter on the axis at the insertion point; with a sheath of twice its radius the dynamic
#: one leaned 0.78 mm off it there (6.5 % of a 12 mm insertion) while the tips agreed to 1 um.
SHEATH_CLEARANCE = 0.1
#: Halvings of a Newmark step that fails before the tick is reported as failed (a contact that switches on
#: between two steps is the usual cause).
STEP_SPLITS = 3
#: The largest ``solver.fluid_viscosity`` accepted (Pa s): glycerol's 1.4 Pa s is a thousand times blood's; a
#: larger value is a unit error (mPa s given as Pa s).
MAX_FLUID_VISCOSITY = 2.0
#: The largest ``solver.contact_damping`` accepted (s/m): at 1e3 s/m a node meeting the wall at 1 mm/s already loses
#: all its rebound; more only stiffens the step.
MAX_CONTACT_DAMPING = 1e3
#: The node's contact damping (Hunt-Crossley alpha, s/m): an elastic penalty lets the catheter rattle in the introducer
#: sheath and bounce between walls (in ``catheter_tube``, pressed into the wall, its tip crossed the 4 mm tube in a
#: tick); 1 s/m stops it, with a restitution of about 0.93 at 0.1 m/s and 0.99 or more at insertion speeds.
NODE_CONTACT_DAMPING = 1.0


@dataclass(frozen=True)
class DynamicSettings:
    """``solver:`` settings of ``solver.name: dynamic`` (SI units).

    Attributes:
        points: Chebyshev nodes per smooth piece of the catheter.
        time_step: largest Newmark step (s); a tick is ceil(tick / time_step) equal steps.
        gamma: Newmark gamma in [1/2, 1] (beta = (gamma + 1/2)^2 / 4): see :data:`NODE_GAMMA`.
        contact: ``implicit`` (default) or ``thesis`` (Algorithm 2).
        distance: ``taubin`` or ``iterative`` (only with the thesis' contact).
        friction_law: ``sliding`` (default, the thesis' Coulomb law against the slip velocity) or ``stick_slip``
            (the quasi-static solvers' law, with the scene's ``contact.slip_length``): see :class:`PenaltyContact`.
        hand_stiffness / hand_damping: the hand on the hub (N/m, N s/m); damping None: critical for the
            catheter's mass.
        hand_rotational_stiffness / hand_rotational_damping: N m/rad, N m s/rad; damping None: critical for the
            catheter's axial moment of inertia.
        sheath_clearance: how far (m) the catheter's centreline can move off the insertion axis in the introducer
            sheath (the sheath's inner radius less the catheter's); None: :data:`SHEATH_CLEARANCE` of the
            catheter's outer radius.
        contact_damping: Hunt-Crossley's alpha (s/m) on the normal contact force (:class:`PenaltyContact`'s
            ``damping``); default :data:`NODE_CONTACT_DAMPING`, 0: the thesis' elastic penalty.
        fluid_viscosity: viscosity (Pa s) of the still blood round the catheter, whose slender-body drag damps its
            motion (:func:`catheter_sim_ros.rod_motion.fluid_drag`); default blood's
            (:data:`catheter_sim_ros.rod_motion.BLOOD_VISCOSITY`), 0: none, the thesis' rod in vacuo.
        tolerance / max_iterations: Newton's, on the dimensionless residual.
    """

    name: str = "dynamic"
    points: int = 16
    time_step: float = 1e-3
    gamma: float = NODE_GAMMA
    contact: str = "implicit"
    distance: str = "taubin"
    friction_law: str = "sliding"
    hand_stiffness: float = 1000.0
    hand_damping: float | None = None
    hand_rotational_stiffness: float = 1e-3
    hand_rotational_damping: float | None = None
    sheath_clearance: float | None = None
    contact_damping: float = NODE_CONTACT_DAMPING
    fluid_viscosity: float = BLOOD_VISCOSITY
    tolerance: float = 1e-8
    max_iterations: int = 30


def parse_settings(name: str, raw: dict) -> DynamicSettings:
    """The scene's ``solver:`` mapping for ``dynamic``, validated (errors name the key and the range)."""
    from .collocation import MAX_POINTS
    from .config_checks import check_keys, choice, number

    keys = ("name", "points", "time_step", "gamma", "contact", "distance", "friction_law", "hand_stiffness",
            "hand_damping", "hand_rotational_stiffness", "hand_rotational_damping", "sheath_clearance",
            "contact_damping", "fluid_viscosity", "tolerance", "max_iterations")
    check_keys(raw, keys, "solver")
    contact = choice(raw, "contact", "solver", ("implicit", "thesis"), "implicit")
    distance = choice(raw, "distance", "solver", ("taubin", "iterative"), "taubin")
    friction_law = choice(raw, "friction_law", "solver", FRICTION_LAWS, "sliding")
    if contact == "implicit" and distance != "taubin":
        raise ValueError("solver.distance: the implicit contact needs 'taubin' (the iterative distance of (4.32) has "
                         "no derivative)")

    def optional(key, low):
        return number(raw, key, "solver", low=low, low_open=False) if raw.get(key) is not None else None
    return DynamicSettings(
        name=name, contact=contact, distance=distance, friction_law=friction_law,
        points=number(raw, "points", "solver", default=16, low=2, high=MAX_POINTS, low_open=False, integer=True),
        time_step=number(raw, "time_step", "solver", default=1e-3, low=0.0, high=0.1),
        gamma=number(raw, "gamma", "solver", default=NODE_GAMMA, low=0.5, high=1.0, low_open=False),
        hand_stiffness=number(raw, "hand_stiffness", "solver", default=1000.0, low=0.0),
        hand_damping=optional("hand_damping", 0.0),
        hand_rotational_stiffness=number(raw, "hand_rotational_stiffness", "solver", default=1e-3, low=0.0),
        hand_rotational_damping=optional("hand_rotational_damping", 0.0),
        sheath_clearance=number(raw, "sheath_clearance", "solver", low=0.0) if raw.get("sheath_clearance") is not None
        else None,
        contact_damping=number(raw, "contact_damping", "solver", default=NODE_CONTACT_DAMPING, low=0.0,
                               high=MAX_CONTACT_DAMPING, low_open=False),
        fluid_viscosity=number(raw, "fluid_viscosity", "solver", default=BLOOD_VISCOSITY, low=0.0,
                               high=MAX_FLUID_VISCOSITY, low_open=False),
        tolerance=number(raw, "tolerance", "solver", default=1e-8, low=0.0, high=1e-2),
        max_iterations=number(raw, "max_iterations", "solver", default=30, low=1, high=1000, low_open=False,
                              integer=True))


class FreeFreeStepper:
    """``solver.name: dynamic``: the free-free catheter of ch. 4 behind the stepper interface, pushed and turned by a
    hand on its hub.

    The whole catheter is simulated, hub to tip. For a device pose (inserted length L, rotation theta) the hub's
    commanded pose lies on the insertion axis ``l - L`` behind the insertion point, turned by theta
    (:func:`catheter_sim_ros.kinematics.base_pose`): the tip would be L ahead of it if the catheter were straight.
    A :class:`ProximalHand` pulls the hub there; the part behind the insertion point lies in an introducer sheath
    (:class:`SheathedWall`), the part ahead meets the vessel. A tick of dt seconds is ceil(dt / time_step) Newmark
    steps with the command interpolated linearly between the tick's start and end. ``base_wrench`` is what the
    catheter applies on the hand (minus the hand's wrench), ``arc_length`` is measured from the insertion point
    along the catheter (negative in the sheath).
    """

    name = "dynamic"
    _CACHE = 4

    def __init__(self, scene):
        from .collocation import CollocationLoads
        from .kinematics import base_pose

        if getattr(scene, "instruments", ()):
            raise ValueError("solver.name: dynamic runs one catheter; coaxial instruments need newton")
        self._scene = scene
        self.settings = scene.solver
        self._base_pose = base_pose
        self._loads = CollocationLoads.from_scene(scene.loads)
        rod = scene.rod
        self._length = rod.length
        radius = max(sec.contact_radius for sec in rod.sections)
        s = self.settings
        sheath = s.sheath_clearance if s.sheath_clearance is not None else SHEATH_CLEARANCE * radius
        ins = scene.insertion
        vessel = None if scene.wall is None else BlobWall(scene.wall, s.distance)
        # contact at the catheter's surface where the scene asks for it (the anatomy scenes do): the largest outer
        # radius along the catheter, as the nodes carry no section
        offset = radius if scene.contact.surface == "catheter" else 0.0
        self._wall = SheathedWall(vessel, ins.point, ins.direction, sheath, offset)
        self._contact = PenaltyContact(self._wall, scene.contact.stiffness, scene.contact.friction,
                                       nodes=int(scene.contact.nodes), mode=s.contact, friction_law=s.friction_law,
                                       slip_length=scene.contact.slip_length, damping=s.contact_damping)
        edges = np.unique(np.concatenate(([0.0], rod.breakpoints(), [rod.length])))
        mids, widths = 0.5 * (edges[:-1] + edges[1:]), np.diff(edges)
        mass = float(np.sum(rod.linear_density(mids) * widths))
        spin = float(np.sum(rod.inertia(mids)[:, 0] * widths))
        # critical damping of the hub spring with the whole catheter as its mass (axially it is; sideways the
        # hub's share is smaller and the spring overdamped, which a hand is)
        self._damping = s.hand_damping if s.hand_damping is not None else 2.0 * math.sqrt(s.hand_stiffness * mass)
        self._rot_damping = s.hand_rotational_damping if s.hand_rotational_damping is not None else \
            2.0 * math.sqrt(s.hand_rotational_stiffness * spin)
        self._solvers: dict = {}
        self._state: FreeFreeState | None = None
        self._guesses: dict = {}
        self._pose = None
        self._last = None
        self.time = 0.0

    def hub_pose(self, pose) -> np.ndarray:
        """The commanded hub pose (4, 4) for a device pose."""
        ins = self._scene.insertion
        point = np.asarray(ins.point, dtype=float) + (float(pose.inserted_length) - self._length) * ins.direction
        return self._base_pose(point, ins.frame, float(pose.rotation))

    def _solver(self, h: float, base=None) -> FreeFreeCollocation:
        key = round(h, 15)
        solver = self._solvers.get(key)
        if solver is None:
            s = self.settings
            solver = FreeFreeCollocation(self._scene.rod, s.points, self._loads,
                                         np.eye(4) if base is None else base, self._scene.max_segment_length,
                                         time_step=h, gamma=s.gamma, beta=(s.gamma + 0.5) ** 2 / 4,
                                         fluid_viscosity=s.fluid_viscosity, contact=self._contact)
            if len(self._solvers) >= self._CACHE:
                self._solvers.pop(next(iter(self._solvers)))
            self._solvers[key] = solver
        return solver

    def _hand(self, pose, velocity: float, spin: float) -> ProximalHand:
        g = self.hub_pose(pose)
        ins = self._scene.insertion
        s = self.settings
        return ProximalHand(g, s.hand_stiffness, self._damping, s.hand_rotational_stiffness, self._rot_damping,
                            velocity * ins.direction, spin * ins.direction)

    def _outcome(self, converged: bool, message: str = "", iterations: int = 0, residual: float = 0.0):
        from .steppers import StepOutcome

        solver, ev, forces, pose = self._last
        g = ev.poses
        inserted = float(pose.inserted_length)
        arc = solver.grid.X - (self._length - inserted)
        pts = g[solver._contact_index, :3, 3]
        gaps = self._wall.distance(pts)[0]
        touching = np.linalg.norm(forces, axis=1) > 0
        hand = ev.hand_wrench if ev.hand_wrench is not None else np.zeros(6)
        return StepOutcome(converged=converged, pose=pose, iterations=iterations, residual=residual,
                           message=message, q=self._state.stress.x.copy(), arc_length=arc,
                           positions=g[:, :3, 3].copy(), rotations=g[:, :3, :3].copy(),
                           contact_points=pts[touching], contact_forces=forces[touching],
                           contact_gaps=gaps[touching], base_wrench=-np.concatenate((hand[3:], hand[:3])),
                           tip_wrench=np.zeros(6))

    def reset(self, pose) -> "StepOutcome":
        """At rest and stress-free at the hub pose of ``pose``, held there by the hand."""
        self._solvers.clear()
        self._guesses = {}
        self.time = 0.0
        try:
            solver = self._solver(float(self.settings.time_step), self.hub_pose(pose))
            state = solver.rest_state()
            hand = self._hand(pose, 0.0, 0.0)
            ev = solver.evaluate_free(solver.unknowns(state), state, implicit_contact=self._contact.mode == "implicit",
                                      jacobian=False, hand=hand)
        except Exception as exc:  # noqa: BLE001 - reported as a bad scene, never a traceback
            raise ValueError(f"dynamic: the initial state could not be built: {exc}") from exc
        forces = ev.contact_forces if ev.contact_forces is not None else np.zeros((len(solver._contact_X), 3))
        self._state, self._pose = state, pose
        self._last = (solver, ev, forces, pose)
        return self._outcome(True)

    def advance(self, start, end, dt: float) -> "StepOutcome":
        from .clamped_steppers import tick_steps
        from .steppers import DevicePose

        try:
            n, h = tick_steps(dt, self.settings.time_step)
            solver = self._solver(h)
            speed = (end.inserted_length - start.inserted_length) / dt
            spin = (end.rotation - start.rotation) / dt
            state, iterations, step = self._state, 0, None
            for k in range(n):
                a = (k + 1) / n
                target = DevicePose(start.inserted_length + a * (end.inserted_length - start.inserted_length),
                                    start.rotation + a * (end.rotation - start.rotation))
                step = solver.advance(state, tolerance=self.settings.tolerance,
                                      max_iterations=self.settings.max_iterations, guesses=self._guesses,
                                      reuse=True, hand=self._hand(target, speed, spin), split=STEP_SPLITS)
                iterations += step.iterations
                if not step.converged:
                    self._guesses = {}
                    return self._outcome(False, f"step {k + 1}/{n} at t = {self.time + (k + 1) * h:.6g} s: "
                                         f"{step.result.message}", iterations, step.result.residual)
                state = step.state
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape a tick
            return self._outcome(False, f"solver error: {type(exc).__name__}: {exc}")
        self._state, self.time, self._pose = state, self.time + dt, end
        self._last = (solver, step.result.evaluation, step.contact_forces, end)
        return self._outcome(True, "", iterations, step.result.residual)


def make_stepper(scene) -> FreeFreeStepper:
    """The ``dynamic`` stepper of a scene."""
    return FreeFreeStepper(scene)
