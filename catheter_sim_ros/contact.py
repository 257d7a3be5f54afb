"""Penalty contact with a blobby wall (thesis §5.2.2) and regularised Coulomb friction.

Normal force on a contact node at r (5.15): ``n_n = lambda a(phi) w`` with the Taubin distance phi
(5.14), the normal w (4.31) and the SiLU activation ``a(phi) = phi / (1 + exp(-z phi))`` (5.16).

The activation law (``law``). The thesis' SiLU has an attraction well: for ``z phi < 0`` it is negative, down
to ``-0.28 / z`` at ``z phi = -1.28``, and its slope is negative below that, so a node resting a few ``1/z``
off the wall is pulled towards it by a negative stiffness, which the Newton tangent has to fight (a grazing
J tip). ``softplus``, ``a(phi) = log(1 + exp(z phi)) / z``, has the same asymptote ``a -> phi`` in contact
and ``a -> 0`` away from the wall, but is positive and increasing everywhere (its energy is convex in phi):
no attraction, no negative stiffness. It pushes with ``lambda log(2) / z`` at ``phi = 0`` (the wall sits
``0.69 / z`` further out: 0.1 um at the scenes' z), as SiLU pulls with up to ``0.28 lambda / z``.

Friction (beyond the thesis, which leaves it as future work, §5.7). The quasi-static model has no
velocity, so slip is measured as the tangential displacement of the node's material point since the
previous equilibrium ``a`` (its *anchor*): ``u = P_t (r - a)`` with ``P_t = I - w w^T``, and

    n_f = -mu lambda a+(phi) h(|u|) u / |u|,    a+ = max(a, 0),
    h(s) = 2 s / eps - s^2 / eps^2  (s <= eps),    h(s) = 1  (s >= eps),

an elastic-perfectly-plastic Coulomb law: below the slip length eps the node sticks on a stiff spring
(tangent ``2 mu |n_n| / eps`` at rest, softening to 0 at eps so that the law is C^1 and Newton sees no
kink), beyond it the force is exactly ``mu |n_n|`` against the slip. Only the compressive part of the
activation carries friction: in the SiLU's attraction well (phi < 0, a < 0) the signed activation would
make friction push along the slip. With ``softplus``, ``a+ = a(phi) - a(0)`` for ``phi > 0`` (else 0), so that
friction starts at the wall as it does with SiLU, continuously. Between equilibria the anchor keeps the
elastic part of the slip and drops the rest (the return mapping :func:`return_map`): a node that sticks
keeps its force from tick to tick, a sliding one restarts at exactly the Coulomb limit, so the force does not
depend on the tick rate, and a node out of contact forgets its slip. With ``mu = 0`` every friction term is
an exact zero, so the frictionless result is reproduced bit for bit.

Friction in twist. The wall touches the catheter at its surface, a lever ``rho`` (the section's outer radius)
from the centreline towards the wall: ``c = r - rho w``. The slip is that of the surface material point there,
so a rotation of the section since the anchor (anchor frame ``A``, frame now ``R``) slips it too:
``u = P_t (r - a - rho (I - A R^T) w)``, and the friction force at c has a moment ``-rho w x n_f`` about the
centreline: axial rotation meets the wall's friction, and the base torque lags. The return mapping folds
the rotational slip into the anchor position and takes the current frame as the new anchor frame.

Where the gap is measured (``surface``): at the centreline, as the thesis does (5.14), or at the catheter's
outer surface, ``gap = phi + r_outer(X)`` (lumen contact: a catheter of radius r touches the wall when its
centreline is r away from it). The offset is a constant of each contact node's material point, so the exact
derivatives are those of the centreline law evaluated at the shifted gap.

All functions are vectorised over the M contact nodes and return the force and its exact derivative
with respect to the node position, ``D = dn/dr`` (M, 3, 3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from . import _kernels
from .lie import cross, hat3
from .surfaces import BlobSurface

__all__ = ["ContactParams", "ContactResponse", "SURFACES", "GRIDS", "LAWS", "node_spacing", "activation", "silu",
           "softplus", "contact_forces", "contact_response", "friction_profile", "return_map"]

#: A (1, 3, 3) placeholder for the kernel's frame argument when there is no friction in twist.
_IDENTITY_FRAMES = np.eye(3)[None]
#: ``contact.surface`` values: the gap at the centreline (thesis 5.14) or at the catheter's outer surface.
SURFACES = ("centerline", "catheter")
#: ``contact.grid`` values: nodes at fixed fractions of the inserted length (thesis 5.36) or at fixed distances
#: from the insertion point.
GRIDS = ("fractional", "fixed")
#: ``contact.law`` values, the activation a(phi): the thesis' SiLU (5.16) or softplus (no attraction well).
LAWS = ("silu", "softplus")
#: The kernel's integer code of each law.
_LAW_CODES = {"silu": 0, "softplus": 1}


@dataclass(frozen=True)
class ContactParams:
    """Contact and friction settings.

    Attributes:
        nodes: number of equidistant contact nodes m_c on the inserted part (5.36), >= 2.
        stiffness: penalty stiffness lambda (N/m per node), > 0.
        activation: SiLU sharpness z (1/m), > 0; the attraction it allows is at most 0.28 lambda / z.
        friction: Coulomb coefficient mu, >= 0.
        slip_length: friction's elastic slip eps (m), > 0: a node slides once its slip exceeds it.
        surface: where the gap is measured, one of ``SURFACES``: ``centerline`` (the thesis' (5.14)) or
            ``catheter`` (the outer surface of the section at each node: the lumen the catheter really has).
        grid: where the contact nodes are, one of ``GRIDS``: ``fractional`` (the thesis' (5.36): fixed fractions
            of the inserted length, one full penalty each) or ``fixed`` (every ``spacing`` from the insertion
            point, trapezoid-weighted: no force sawtooth as the catheter advances).
        law: the activation a(phi), one of ``LAWS``: ``silu`` (the thesis' (5.16)) or ``softplus`` (positive and
            increasing: no attraction well; module docstring).
        spacing: the ``fixed`` grid's node spacing (m), > 0, or None: catheter length / (nodes - 1). A device
            1.5 m long with 50 nodes would otherwise have them 31 mm apart, and a guidewire passes through the
            wall between two of them; with a spacing the node count follows the inserted length.
    """

    nodes: int = 50
    stiffness: float = 1000.0
    activation: float = 1e6
    friction: float = 0.0
    slip_length: float = 1e-5
    surface: str = "centerline"
    grid: str = "fractional"
    law: str = "silu"
    spacing: float | None = None

    def __post_init__(self) -> None:
        if self.surface not in SURFACES:
            raise ValueError(f"contact.surface: must be one of {', '.join(SURFACES)} (got {self.surface!r})")
        if self.grid not in GRIDS:
            raise ValueError(f"contact.grid: must be one of {', '.join(GRIDS)} (got {self.grid!r})")
        if self.law not in LAWS:
            raise ValueError(f"contact.law: must be one of {', '.join(LAWS)} (got {self.law!r})")
        if self.spacing is not None:
            if not (isinstance(self.spacing, (int, float)) and math.isfinite(self.spacing) and self.spacing > 0.0):
                raise ValueError(f"contact.spacing: must be a finite number > 0 m (got {self.spacing!r})")
            if self.grid != "fixed":
                raise ValueError("contact.spacing: applies to grid: fixed only (the fractional grid's spacing is the "
                                 "inserted length / (nodes - 1))")
        if not (isinstance(self.nodes, int) and 2 <= self.nodes <= 2000):
            raise ValueError(f"contact.nodes: must be an integer in [2, 2000] (got {self.nodes!r})")
        for key, low in (("stiffness", 0.0), ("activation", 0.0), ("slip_length", 0.0)):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > low):
                raise ValueError(f"contact.{key}: must be a finite number > 0 (got {v!r})")
        if not (isinstance(self.friction, (int, float)) and math.isfinite(self.friction)
                and 0.0 <= self.friction <= 10.0):
            raise ValueError(f"contact.friction: must be in [0, 10] (got {self.friction!r})")


def node_spacing(params: ContactParams, catheter_length: float, inserted_length: float) -> float:
    """Distance (m) between neighbouring contact nodes: ``params.spacing`` or catheter length / (nodes - 1) on
    the fixed grid, inserted length / (nodes - 1) on the fractional one (5.36)."""
    if params.grid == "fixed":
        return params.spacing if params.spacing is not None else catheter_length / max(params.nodes - 1, 1)
    return inserted_length / max(params.nodes - 1, 1)


def silu(phi: np.ndarray, z: float):
    """SiLU activation (5.16) and its derivative."""
    sig = expit(z * phi)
    a = phi * sig
    da = sig + z * phi * sig * (1.0 - sig)
    return a, da


def softplus(phi: np.ndarray, z: float):
    """Softplus activation ``log(1 + exp(z phi)) / z`` and its derivative (the logistic), without overflow."""
    x = z * np.asarray(phi, dtype=float)
    a = (np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x)))) / z
    return a, expit(x)


def activation(phi: np.ndarray, z: float, law: str = "silu"):
    """The activation ``law`` (one of ``LAWS``) at gaps ``phi`` (M,) m: a (M,) m and da/dphi (M,)."""
    return softplus(phi, z) if law == "softplus" else silu(phi, z)


def _friction_activation(phi: np.ndarray, a: np.ndarray, da: np.ndarray, z: float, law: str):
    """``a+`` and its slope: the part of the activation that carries friction, zero off the wall (phi <= 0)
    and continuous at it (SiLU: a itself, as a > 0 exactly where phi > 0; softplus: a - a(0))."""
    pressing = phi > 0.0
    at_wall = activation(np.zeros(1), z, law)[0][0]
    return np.where(pressing, a - at_wall, 0.0), np.where(pressing, da, 0.0)


def friction_profile(slip: np.ndarray, slip_length: float):
    """``h(|u|) / |u|`` and its derivative with respect to ``|u|``, for slip magnitudes ``slip`` (M,) m.

    ``h`` is the fraction of the Coulomb limit the friction force reaches at slip ``|u|`` (module docstring):
    ``h(s)/s = 2/eps - s/eps^2`` below the slip length, ``1/s`` beyond. Finite at ``s = 0``."""
    eps = slip_length
    inside = slip < eps
    safe = np.maximum(slip, eps)
    ratio = np.where(inside, 2.0 / eps - slip / eps ** 2, 1.0 / safe)
    dratio = np.where(inside, -1.0 / eps ** 2, -1.0 / safe ** 2)
    return ratio, dratio


def return_map(r: np.ndarray, anchors: np.ndarray, normal: np.ndarray, gap: np.ndarray,
               slip_length: float, rotations: np.ndarray | None = None, anchor_rotations: np.ndarray | None = None,
               lever: np.ndarray | None = None) -> np.ndarray:
    """Anchor positions for the next solve from an equilibrium's node positions ``r`` (M, 3), the anchors it was
    solved with, the wall normals ``w`` (M, 3, into the lumen) and gaps (M,) there; with ``rotations`` (M, 3, 3),
    ``anchor_rotations`` and ``lever`` (M,) m, the slip includes the section's rotation (module docstring) and
    the new anchor frames are ``rotations``.

    The anchor trails its node by the elastic part of the tangential slip, at most one slip length (where
    the law reaches the Coulomb limit): the rest of the slip is plastic and forgotten, so a sliding node
    starts its next tick at exactly ``mu |n_n|``. Nodes out of contact (gap <= 0) forget all their slip:
    landing again, they must not push against a motion made in the air."""
    ARt = _relative_frames(rotations, anchor_rotations) if lever is not None else None
    u = _slip(r, anchors, normal, ARt, lever)
    u -= np.einsum("mi,mi->m", u, normal)[:, None] * normal
    norm = np.linalg.norm(u, axis=1)
    scale = np.where(norm > slip_length, slip_length / np.maximum(norm, 1e-300), 1.0)
    scale[gap <= 0.0] = 0.0
    return r - u * scale[:, None]


def _relative_frames(rotations, anchor_rotations):
    """``A R^T`` (M, 3, 3): the section's turn back from now to its anchor, or None without frames."""
    if rotations is None or anchor_rotations is None:
        return None
    return anchor_rotations @ np.swapaxes(rotations, 1, 2)


def _slip(r, anchors, w, ARt, lever):
    """Displacement of the contact's material point since its anchor, before the tangential projection; with
    ``ARt`` (see :func:`_relative_frames`) and ``lever``, of the surface point ``lever`` out towards the wall."""
    delta = r - anchors
    if ARt is not None and lever is not None:
        delta = delta - lever[:, None] * (w - np.einsum("mij,mj->mi", ARt, w))
    return delta


@dataclass
class ContactResponse:
    """What the wall does to the M contact nodes, with the exact derivatives (None: zero).

    force (M, 3) N and moment (M, 3) N m about each node; gap (M,) m (> 0 is penetration); D = d force/d r,
    D_rot = d force/d theta, M_r = d moment/d r, M_rot = d moment/d theta (M, 3, 3), theta being the rotation
    vector of the section in the world frame (``delta R = hat(theta) R``); dgap = d gap/d r (M, 3).
    """

    force: np.ndarray
    moment: np.ndarray
    gap: np.ndarray
    D: np.ndarray | None = None
    D_rot: np.ndarray | None = None
    M_r: np.ndarray | None = None
    M_rot: np.ndarray | None = None
    dgap: np.ndarray | None = None


def contact_forces(r: np.ndarray, wall: BlobSurface, params: ContactParams,
                   anchors: np.ndarray | None = None, derivatives: bool = True, offset=None):
    """Wall force on each node at ``r`` (M, 3) and its position derivative, for contact without section
    rotations (see :func:`contact_response`). Returns force (M, 3), D (M, 3, 3) or None, gap (M,) and
    dgap/dr (M, 3) or None."""
    res = contact_response(r, wall, params, anchors, derivatives=derivatives, offset=offset)
    return res.force, res.D, res.gap, res.dgap


def contact_response(r: np.ndarray, wall: BlobSurface, params: ContactParams,
                     anchors: np.ndarray | None = None, derivatives: bool = True, offset=None,
                     rotations: np.ndarray | None = None, anchor_rotations: np.ndarray | None = None,
                     lever: np.ndarray | None = None, compiled: bool | None = None) -> ContactResponse:
    """Wall force and moment on each node and their derivatives.

    Args:
        r: node positions (M, 3).
        wall: the vessel wall.
        params: contact and friction settings.
        anchors: friction anchors (M, 3) (the contact material points at the previous equilibrium), or None.
        derivatives: compute the derivatives too (False: force, moment and gap only).
        offset: (M,) m added to the Taubin distance: the outer radius of each node's section for contact at
            the catheter's surface; None (zeros) for contact at the centreline.
        rotations: section frames (M, 3, 3) now, for friction in twist; None: no twist.
        anchor_rotations: section frames (M, 3, 3) at the anchors.
        lever: (M,) m from the centreline to the surface where the wall touches: friction acts on that surface
            point's slip and has a moment about the centreline.
        compiled: evaluate the law node by node with the numba kernel of :mod:`._kernels` (None: where numba is
            installed) or with the NumPy code below, its tested reference.
    """
    ARt = _relative_frames(rotations, anchor_rotations)
    twist = lever is not None and ARt is not None and params.friction > 0.0 and anchors is not None

    # below z gap = -40 the activation and its slope are < 1e-16 of their contact values: those
    # nodes contribute nothing to D, so their Hessian is not computed
    z = params.activation
    off = np.zeros(r.shape[0]) if offset is None else np.asarray(offset, dtype=float)

    def near(zeta, grad):
        return z * zeta > (-40.0 - z * off) * np.sqrt(np.einsum("mi,mi->m", grad, grad))

    sample = wall.evaluate(r, hessian=near if derivatives else False, compiled=compiled)
    if compiled or (compiled is None and _kernels.AVAILABLE):
        use_friction = params.friction > 0.0 and anchors is not None
        empty = np.zeros((r.shape[0], 3, 3)) if not derivatives or sample.hessian is None else None
        force, moment, gap, D, D_rot, M_r, M_rot, dgap = _kernels.contact_law(
            np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(sample.zeta),
            np.ascontiguousarray(sample.gradient), np.ascontiguousarray(sample.hessian) if empty is None else empty,
            np.ascontiguousarray(off), float(params.stiffness), float(z),
            float(params.friction), float(params.slip_length), _LAW_CODES[params.law],
            np.ascontiguousarray(anchors, dtype=float) if use_friction else r, ARt if twist else _IDENTITY_FRAMES,
            np.ascontiguousarray(lever, dtype=float) if twist else off, use_friction, twist, bool(derivatives))
        if not derivatives:
            return ContactResponse(force, moment, gap)
        return ContactResponse(force, moment, gap, D=D, D_rot=D_rot if twist else None, M_r=M_r if twist else None,
                               M_rot=M_rot if twist else None, dgap=dgap)
    gnorm = np.maximum(sample.grad_norm, 1e-300)
    w = -sample.gradient / gnorm[:, None]
    taubin = sample.zeta / gnorm
    phi = taubin + off
    lam = params.stiffness
    a, da = activation(phi, params.activation, params.law)
    force = lam * a[:, None] * w
    moment = np.zeros_like(force)
    mu = params.friction
    use_friction = mu > 0.0 and anchors is not None
    if use_friction:
        a_plus, da_plus = _friction_activation(phi, a, da, params.activation, params.law)
        delta = _slip(r, anchors, w, ARt, lever if twist else None)
        wd = np.einsum("mi,mi->m", w, delta)
        u = delta - wd[:, None] * w
        rho = np.sqrt(np.einsum("mi,mi->m", u, u))
        ratio, dratio = friction_profile(rho, params.slip_length)
        t = ratio[:, None] * u                      # h(|u|) u/|u|: |t| <= 1
        friction = -(mu * lam) * a_plus[:, None] * t
        force += friction
        if twist:
            moment = -lever[:, None] * cross(w, friction)      # at c = r - lever w
    if not derivatives:
        return ContactResponse(force, moment, phi)
    Hn = sample.hessian / gnorm[:, None, None]                        # Hessian / |grad|
    eye = np.eye(3)
    dphi = np.einsum("mij,mj->mi", taubin[:, None, None] * Hn, w) - w   # (5.30); the offset is constant
    ww = w[:, :, None] * w[:, None, :]
    dw = (ww - eye) @ Hn                                              # (5.31), row i = d w_i / dr
    D = lam * (da[:, None, None] * w[:, :, None] * dphi[:, None, :] + a[:, None, None] * dw)
    out = ContactResponse(force, moment, phi, D=D, dgap=dphi)
    if use_friction:
        P = eye - ww
        ddelta = eye
        if twist:
            ddelta = eye - lever[:, None, None] * ((eye - ARt) @ dw)
        du = P @ ddelta - wd[:, None, None] * dw - w[:, :, None] * np.einsum("mji,mj->mi", dw, delta)[:, None, :]
        # d(ratio u)/du = ratio I + ratio'(|u|) u u^T / |u|  (-> ratio I at u = 0)
        uu = (u[:, :, None] * u[:, None, :]) / np.maximum(rho, 1e-300)[:, None, None]
        dT = ratio[:, None, None] * eye + dratio[:, None, None] * uu
        Df = -(mu * lam) * (da_plus[:, None, None] * t[:, :, None] * dphi[:, None, :]
                            + a_plus[:, None, None] * (dT @ du))
        out.D = D + Df
        if twist:
            # a section rotation theta slips the surface point: d delta / d theta = lever A R^T hat(w)
            hw = hat3(w)
            du_rot = P @ (lever[:, None, None] * (ARt @ hw))
            out.D_rot = -(mu * lam) * a_plus[:, None, None] * (dT @ du_rot)
            lw = lever[:, None, None] * hw
            out.M_r = -lw @ Df + lever[:, None, None] * (hat3(friction) @ dw)
            out.M_rot = -lw @ out.D_rot
    return out
