"""Penalty contact with a blobby wall (thesis §5.2.2) and regularised Coulomb friction.

Normal force on a contact node at r (5.15): ``n_n = lambda a(phi) w`` with the Taubin distance phi
(5.14), the normal w (4.31) and the SiLU activation ``a(phi) = phi / (1 + exp(-z phi))`` (5.16).

Friction (beyond the thesis, which leaves it as future work, §5.7). The quasi-static model has no
velocity, so slip is measured as the tangential displacement of the node's material point since the
previous equilibrium ``a`` (its *anchor*): ``u = P_t (r - a)`` with ``P_t = I - w w^T``, and

    n_f = -mu lambda a+(phi) h(|u|) u / |u|,    a+ = max(a, 0),
    h(s) = 2 s / eps - s^2 / eps^2  (s <= eps),    h(s) = 1  (s >= eps),

an elastic-perfectly-plastic Coulomb law: below the slip length eps the node sticks on a stiff spring
(tangent ``2 mu |n_n| / eps`` at rest, softening to 0 at eps so that the law is C^1 and Newton sees no
kink), beyond it the force is exactly ``mu |n_n|`` against the slip. Only the compressive part of the
activation carries friction: in the SiLU's attraction well (phi < 0, a < 0) the signed activation would
make friction push along the slip. Between equilibria the anchor keeps the elastic part of the slip and
drops the rest (the return mapping :func:`return_map`): a node that sticks keeps its force from tick to
tick, a sliding one restarts at exactly the Coulomb limit, so the force does not depend on the tick rate,
and a node out of contact forgets its slip. With ``mu = 0`` every friction term is an exact zero, so the
frictionless result is reproduced bit for bit.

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

from .surfaces import BlobSurface

__all__ = ["ContactParams", "SURFACES", "silu", "contact_forces", "friction_profile", "return_map"]

#: ``contact.surface`` values: the gap at the centreline (thesis 5.14) or at the catheter's outer surface.
SURFACES = ("centerline", "catheter")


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
    """

    nodes: int = 100
    stiffness: float = 1000.0
    activation: float = 1e6
    friction: float = 0.0
    slip_length: float = 1e-5
    surface: str = "centerline"

    def __post_init__(self) -> None:
        if self.surface not in SURFACES:
            raise ValueError(f"contact.surface: must be one of {', '.join(SURFACES)} (got {self.surface!r})")
        if not (isinstance(self.nodes, int) and 2 <= self.nodes <= 2000):
            raise ValueError(f"contact.nodes: must be an integer in [2, 2000] (got {self.nodes!r})")
        for key, low in (("stiffness", 0.0), ("activation", 0.0), ("slip_length", 0.0)):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > low):
                raise ValueError(f"contact.{key}: must be a finite number > 0 (got {v!r})")
        if not (isinstance(self.friction, (int, float)) and math.isfinite(self.friction)
                and 0.0 <= self.friction <= 10.0):
            raise ValueError(f"contact.friction: must be in [0, 10] (got {self.friction!r})")


def silu(phi: np.ndarray, z: float):
    """SiLU activation (5.16) and its derivative."""
    sig = expit(z * phi)
    a = phi * sig
    da = sig + z * phi * sig * (1.0 - sig)
    return a, da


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
               slip_length: float) -> np.ndarray:
    """Anchors for the next solve from an equilibrium's node positions ``r`` (M, 3), the anchors it was solved
    with, the wall normals (M, 3) and gaps (M,) there.

    The anchor trails its node by the elastic part of the tangential slip, at most one slip length (where
    the law reaches the Coulomb limit): the rest of the slip is plastic and forgotten, so a sliding node
    starts its next tick at exactly ``mu |n_n|``. Nodes out of contact (gap <= 0) forget all their slip:
    landing again, they must not push against a motion made in the air."""
    u = r - anchors
    u -= np.einsum("mi,mi->m", u, normal)[:, None] * normal
    norm = np.linalg.norm(u, axis=1)
    scale = np.where(norm > slip_length, slip_length / np.maximum(norm, 1e-300), 1.0)
    scale[gap <= 0.0] = 0.0
    return r - u * scale[:, None]


def contact_forces(r: np.ndarray, wall: BlobSurface, params: ContactParams,
                   anchors: np.ndarray | None = None, derivatives: bool = True, offset=None):
    """Wall force on each node and its derivative.

    Args:
        r: node positions (M, 3).
        anchors: friction anchors (M, 3) (node positions at the previous equilibrium), or None.
        offset: (M,) m added to the Taubin distance: the outer radius of each node's section for contact at
            the catheter's surface; None (zeros) for contact at the centreline.

    Returns:
        force (M, 3), D (M, 3, 3) or None, gap (M,) (Taubin distance plus offset, > 0 is penetration),
        dgap/dr (M, 3) or None.
    """
    # below z gap = -40 the activation and its slope are < 1e-16 of their contact values: those
    # nodes contribute nothing to D, so their Hessian is not computed
    z = params.activation
    off = np.zeros(r.shape[0]) if offset is None else np.asarray(offset, dtype=float)

    def near(zeta, grad):
        return z * zeta > (-40.0 - z * off) * np.sqrt(np.einsum("mi,mi->m", grad, grad))

    sample = wall.evaluate(r, hessian=near if derivatives else False)
    gnorm = np.maximum(sample.grad_norm, 1e-300)
    w = -sample.gradient / gnorm[:, None]
    taubin = sample.zeta / gnorm
    phi = taubin + off
    lam = params.stiffness
    a, da = silu(phi, params.activation)
    force = lam * a[:, None] * w
    mu = params.friction
    use_friction = mu > 0.0 and anchors is not None
    if use_friction:
        pressing = a > 0.0                   # a > 0 exactly where phi > 0
        a_plus = np.where(pressing, a, 0.0)
        delta = r - anchors
        wd = np.einsum("mi,mi->m", w, delta)
        u = delta - wd[:, None] * w
        rho = np.sqrt(np.einsum("mi,mi->m", u, u))
        ratio, dratio = friction_profile(rho, params.slip_length)
        t = ratio[:, None] * u                      # h(|u|) u/|u|: |t| <= 1
        force -= (mu * lam) * a_plus[:, None] * t
    if not derivatives:
        return force, None, phi, None
    Hn = sample.hessian / gnorm[:, None, None]                        # Hessian / |grad|
    eye = np.eye(3)
    dphi = np.einsum("mij,mj->mi", taubin[:, None, None] * Hn, w) - w   # (5.30); the offset is constant
    ww = w[:, :, None] * w[:, None, :]
    dw = (ww - eye) @ Hn                                              # (5.31), row i = d w_i / dr
    D = lam * (da[:, None, None] * w[:, :, None] * dphi[:, None, :] + a[:, None, None] * dw)
    if use_friction:
        du = eye - ww - wd[:, None, None] * dw - w[:, :, None] * np.einsum("mji,mj->mi", dw, delta)[:, None, :]
        # d(ratio u)/du = ratio I + ratio'(|u|) u u^T / |u|  (-> ratio I at u = 0)
        uu = (u[:, :, None] * u[:, None, :]) / np.maximum(rho, 1e-300)[:, None, None]
        dt = (ratio[:, None, None] * eye + dratio[:, None, None] * uu) @ du
        da_plus = np.where(pressing, da, 0.0)
        D -= (mu * lam) * (da_plus[:, None, None] * t[:, :, None] * dphi[:, None, :] + a_plus[:, None, None] * dt)
    return force, D, phi, dphi
