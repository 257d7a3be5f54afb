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

Which distance (``distance``). The thesis' quasi-static law uses the Taubin estimate zeta / |grad zeta| (5.14). Inside
a lumen it reads the wall nearer than it is (13-58 % short at 0.28-0.83 mm from it), so with ``surface: catheter`` a
thick device feels the wall early. ``distance: ray`` uses the thesis' signed distance (4.32)-(4.34) instead: the
offset o with ``zeta(r + o w(r)) = 0``, found by a one-sided Newton march along w, and its exact slope by the
implicit function theorem (:func:`ray_gradient`). The friction and the force's direction are unchanged (w at the
node).

Contact between the nodes (``closest_point``, beyond the thesis). A rod wrapping a wall feature narrower than the
node spacing touches it between two nodes; at the nodes the gap is then negative, and the contact is carried by
whichever node comes nearest, with that node's normal: on the default demo the fork's edge turns the wall normal
by 15 degrees over 0.26 mm, so the small axial part of the force followed the node placement (its mean changed
sign between 50, 100 and 200 nodes). :func:`segment_peaks` finds the point of each segment that is deepest in the
wall (Newton on the Taubin gap along the segment's cubic Hermite curve, with the gap's Hessian from the wall
field's third derivatives), and the quadrature weight of the segment's two nodes moves there continuously
(``quasi_static.ClosestPoints``); its derivatives, through the point's place, are exact.

All functions are vectorised over the M contact nodes and return the force and its exact derivative
with respect to the node position, ``D = dn/dr`` (M, 3, 3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from . import _kernels
from .kinematics import fixed_node_spacing
from .lie import cross, hat3
from .surfaces import BlobSurface, WallSample, ray_distance, ray_landing, select_pairs

__all__ = ["ContactParams", "ContactResponse", "SegmentPeaks", "segment_peaks", "hermite_basis", "taubin_gradient",
           "taubin_hessian", "SURFACES", "GRIDS", "LAWS", "node_spacing", "activation", "silu", "softplus",
           "contact_forces", "contact_response", "anchored_friction", "friction_profile", "return_map",
           "surface_penetration", "DISTANCES", "ray_gradient"]

#: A (1, 3, 3) placeholder for the kernel's frame argument when there is no friction in twist.
_IDENTITY_FRAMES = np.eye(3)[None]
#: ``contact.surface`` values: the gap at the centreline (thesis 5.14) or at the catheter's outer surface.
SURFACES = ("centerline", "catheter")
#: ``contact.grid`` values: nodes at fixed fractions of the inserted length (thesis 5.36) or at fixed distances
#: from the insertion point.
GRIDS = ("fractional", "fixed")
#: ``contact.law`` values, the activation a(phi): the thesis' SiLU (5.16) or softplus (no attraction well).
LAWS = ("silu", "softplus")
#: ``contact.distance`` values, the wall distance in the gap: the Taubin estimate (5.14) or the thesis' signed
#: distance along the normal (4.32)-(4.34).
DISTANCES = ("taubin", "ray")
#: With ``distance: ray``, a ray from the lumen stops once its gap falls below -(this / z): the activation there is
#: below 1e-17 of its contact value (the wall Hessian's own cut). Every node is marched: the Taubin estimate is no
#: screen, as near a lumen's axis or a fork's saddle, where the field's gradient vanishes, it reads the wall
#: farther than it is (-1.45 mm at 10 um off the axis of a 0.5 mm tube; a 5 Fr crossing the carotid scene's fork
#: sank 10 % of the radius into the carina with a Taubin screen).
RAY_FLOOR_ACTIVATIONS = 40.0
#: The ball (m) round each node in which its ray's blobs are gathered: the deepest offset a ray may need (the floor
#: above, or the Taubin depth in the wall) times ``RAY_REACH``, plus the margin. A ray that leaves it on the lumen
#: side is out of contact, as below the floor; one that leaves it on the wall side keeps the Taubin estimate.
RAY_REACH, RAY_REACH_MARGIN = 1.5, 1e-4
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
        closest_point: on the ``fixed`` grid, also press at the point of each segment between contact nodes that
            is deepest in the wall (:func:`segment_peaks`), so a rod wrapping a corner between two nodes is held
            where it touches, not at the nearer node; needs ``friction`` 0.
        distance: the wall distance in the gap, one of ``DISTANCES``: ``taubin`` (the thesis' quasi-static
            estimate (5.14), zeta / |grad zeta|) or ``ray`` (the thesis' signed distance (4.32)-(4.34), the node
            moved along its normal until zeta vanishes; module docstring). Inside a lumen the Taubin estimate
            reads the wall nearer than it is (13-58 % short at 0.28-0.83 mm from it), so a thick catheter's
            surface gap engages early; ``ray`` does not, at a few field evaluations per node (compiled).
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
    closest_point: bool = False
    distance: str = "taubin"

    def __post_init__(self) -> None:
        if self.surface not in SURFACES:
            raise ValueError(f"contact.surface: must be one of {', '.join(SURFACES)} (got {self.surface!r})")
        if self.grid not in GRIDS:
            raise ValueError(f"contact.grid: must be one of {', '.join(GRIDS)} (got {self.grid!r})")
        if self.law not in LAWS:
            raise ValueError(f"contact.law: must be one of {', '.join(LAWS)} (got {self.law!r})")
        if self.distance not in DISTANCES:
            raise ValueError(f"contact.distance: must be one of {', '.join(DISTANCES)} (got {self.distance!r})")
        if self.closest_point and self.distance != "taubin":
            raise ValueError("contact.closest_point: needs distance: taubin (the search between the nodes uses the "
                             f"gap's Hessian, built for the Taubin estimate; got distance {self.distance!r})")
        if self.spacing is not None:
            if not (isinstance(self.spacing, (int, float)) and math.isfinite(self.spacing) and self.spacing > 0.0):
                raise ValueError(f"contact.spacing: must be a finite number > 0 m (got {self.spacing!r})")
            if self.grid != "fixed":
                raise ValueError("contact.spacing: applies to grid: fixed only (the fractional grid's spacing is the "
                                 "inserted length / (nodes - 1))")
        if not isinstance(self.closest_point, bool):
            raise ValueError(f"contact.closest_point: must be true or false (got {self.closest_point!r})")
        if self.closest_point and self.grid != "fixed":
            raise ValueError("contact.closest_point: needs grid: fixed (its nodes carry per-length weights)")
        if self.closest_point and self.friction != 0.0:
            raise ValueError("contact.closest_point: needs friction: 0 (friction at a contact point that moves along "
                             f"the rod is not built; got friction {self.friction!r})")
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
        return fixed_node_spacing(catheter_length, params.nodes, params.spacing)
    return inserted_length / max(params.nodes - 1, 1)


def surface_penetration(wall: BlobSurface, rod, arc_length: np.ndarray, positions: np.ndarray,
                        inserted_length: float, sample_spacing: float | None = None,
                        estimate: str = "taubin") -> tuple[np.ndarray, np.ndarray]:
    """How deep the catheter's surface is in the wall, whichever gap the contact law used: the centreline's
    distance plus the section's outer radius there.

    arc_length (N,) m from the insertion point and positions (N, 3) m: a state's nodes; inserted_length: m;
    rod: the :class:`~catheter_sim_ros.rod.RodModel`. With ``sample_spacing`` (m, > 0) the rod is sampled that
    densely along a cubic spline through the nodes instead, which sees a wall feature poking between two nodes.
    ``estimate``: ``"taubin"`` (5.14), the contact's own gap, or ``"thesis"``, the signed distance (4.32)-(4.34)
    (:func:`~catheter_sim_ros.surfaces.ray_distance`), which reads the depth where Taubin's overstates it
    outside the wall. Returns the sample's arc lengths (K,) m and penetrations (K,) m (> 0 inside the wall)."""
    if estimate not in ("taubin", "thesis"):
        raise ValueError(f"estimate: must be 'taubin' or 'thesis' (got {estimate!r})")
    s = np.asarray(arc_length, dtype=float)
    x = np.asarray(positions, dtype=float)
    if sample_spacing is not None:
        if not (sample_spacing > 0 and math.isfinite(sample_spacing)):
            raise ValueError(f"sample_spacing: must be a finite length > 0 m (got {sample_spacing!r})")
        from scipy.interpolate import CubicSpline
        dense = np.linspace(0.0, s[-1], int(s[-1] / sample_spacing) + 1)
        s, x = dense, CubicSpline(s, x)(dense)
    sample = wall.evaluate(x, hessian=False)
    centre = sample.zeta / sample.grad_norm if estimate == "taubin" else ray_distance(wall, x, sample)
    return s, centre + rod.contact_radius_at(rod.length - float(inserted_length) + s)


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
                     lever: np.ndarray | None = None, compiled: bool | None = None,
                     sample: WallSample | None = None, hessian_within: float | None = None) -> ContactResponse:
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
        sample: the wall field at ``r`` with its Hessian, where the caller has it (no query then).
        hessian_within: also use the wall's Hessian where the gap is above ``-hessian_within`` (m), so that
            ``dgap`` is exact there too (:func:`segment_peaks` starts from the nodes' gap slopes); None: only
            where the activation is not negligible.
    """
    ARt = _relative_frames(rotations, anchor_rotations)
    twist = lever is not None and ARt is not None and params.friction > 0.0 and anchors is not None

    # below z gap = -40 the activation and its slope are < 1e-16 of their contact values: those
    # nodes contribute nothing to D, so their Hessian is not computed
    z = params.activation
    off = np.zeros(r.shape[0]) if offset is None else np.asarray(offset, dtype=float)

    def near(zeta, grad):
        norm = np.sqrt(np.einsum("mi,mi->m", grad, grad))
        close = z * zeta > (-40.0 - z * off) * norm
        if hessian_within is not None:
            close |= zeta > (-hessian_within - off) * norm
        return close

    if sample is None:
        # the thesis' distance can put a node in contact where the Taubin screen does not: every Hessian then
        # (the compiled field computes them all anyway)
        want = (True if params.distance == "ray" else near) if derivatives else False
        sample = wall.evaluate(r, hessian=want, compiled=compiled)
    M = r.shape[0]
    if params.distance == "ray":
        ray_gap, ray_grad, ray_use = _ray_gaps(wall, r, sample, off, z, compiled)
    else:
        ray_gap, ray_grad, ray_use = np.zeros(M), np.zeros((M, 3)), np.zeros(M, dtype=bool)
    if compiled or (compiled is None and _kernels.AVAILABLE):
        use_friction = params.friction > 0.0 and anchors is not None
        empty = np.zeros((r.shape[0], 3, 3)) if not derivatives or sample.hessian is None else None
        force, moment, gap, D, D_rot, M_r, M_rot, dgap = _kernels.contact_law(
            np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(sample.zeta),
            np.ascontiguousarray(sample.gradient), np.ascontiguousarray(sample.hessian) if empty is None else empty,
            np.ascontiguousarray(off), ray_gap, ray_grad, ray_use, float(params.stiffness), float(z),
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
    phi = np.where(ray_use, ray_gap, taubin) + off
    lam = params.stiffness
    a, da = activation(phi, params.activation, params.law)
    force = lam * a[:, None] * w
    moment = np.zeros_like(force)
    mu = params.friction
    use_friction = mu > 0.0 and anchors is not None
    eye = np.eye(3)
    if derivatives:
        Hn = sample.hessian / gnorm[:, None, None]                    # Hessian / |grad|
        dphi = taubin_gradient(sample.zeta, sample.gradient, sample.hessian)   # the offset is constant
        ww = w[:, :, None] * w[:, None, :]
        dw = (ww - eye) @ Hn                                          # (5.31), row i = d w_i / dr
        if ray_use.any():
            dphi[ray_use] = ray_gradient(ray_gap[ray_use], ray_grad[ray_use], w[ray_use], dw[ray_use])
    if use_friction:
        a_plus, da_plus = _friction_activation(phi, a, da, params.activation, params.law)
        delta = _slip(r, anchors, w, ARt, lever if twist else None)
        ddelta = None
        if derivatives:
            ddelta = eye - lever[:, None, None] * ((eye - ARt) @ dw) if twist else eye
        friction, Df, dT = anchored_friction(delta, w, a_plus, mu * lam, params.slip_length,
                                             *((dw, da_plus, dphi, ddelta) if derivatives else ()))
        force += friction
        if twist:
            moment = -lever[:, None] * cross(w, friction)      # at c = r - lever w
    if not derivatives:
        return ContactResponse(force, moment, phi)
    D = lam * (da[:, None, None] * w[:, :, None] * dphi[:, None, :] + a[:, None, None] * dw)
    out = ContactResponse(force, moment, phi, D=D, dgap=dphi)
    if use_friction:
        out.D = D + Df
        if twist:
            # a section rotation theta slips the surface point: d delta / d theta = lever A R^T hat(w)
            hw = hat3(w)
            du_rot = (eye - ww) @ (lever[:, None, None] * (ARt @ hw))
            out.D_rot = -(mu * lam) * a_plus[:, None, None] * (dT @ du_rot)
            lw = lever[:, None, None] * hw
            out.M_r = -lw @ Df + lever[:, None, None] * (hat3(friction) @ dw)
            out.M_rot = -lw @ out.D_rot
    return out


def _ray_gaps(wall: BlobSurface, r: np.ndarray, sample: WallSample, offset: np.ndarray, z: float,
              compiled: bool | None = None):
    """``distance: ray``: the thesis' distance (4.32)-(4.34) of the nodes at ``r`` (M, 3): (gap (M,) m, grad zeta
    at the landing (M, 3), where it applies (M,) bool). Every node is marched, the ones in the lumen from the
    Taubin estimate or from the floor ``-(offset + RAY_FLOOR_ACTIVATIONS / z)`` if that is nearer, and stop once
    below the floor (out of contact); where a ray does not land the Taubin estimate stays."""
    M = r.shape[0]
    gap, grad, use = np.zeros(M), np.zeros((M, 3)), np.zeros(M, dtype=bool)
    if M == 0:
        return gap, grad, use
    taubin = sample.zeta / np.maximum(sample.grad_norm, 1e-300)
    floor = -offset - RAY_FLOOR_ACTIVATIONS / z
    # near a lumen's axis or a fork's saddle |grad zeta| is small and the Taubin estimate reads the wall much
    # farther than it is: a ray starting there would pass the floor at once and miss a wall within reach
    start = np.where(sample.zeta < 0.0, np.maximum(taubin, floor), taubin)
    reach = RAY_REACH * max(float(np.max(-floor)), float(np.max(taubin))) + RAY_REACH_MARGIN
    landing = ray_landing(wall, r, sample, pairs=wall.ray_pairs(r, reach), floor=floor, reach=reach,
                          compiled=compiled, start=start)
    # a ray stopped below the floor has a gap out of contact (the activation < 1e-17): exact enough there
    use = landing.landed | landing.below
    gap[use], grad[use] = landing.offset[use], landing.gradient[use]
    return gap, grad, use


def ray_gradient(offset: np.ndarray, landing_gradient: np.ndarray, w: np.ndarray, dw: np.ndarray) -> np.ndarray:
    """d o / d r (k, 3) of the thesis' distance o (k,) m, defined by ``zeta(r + o w(r)) = 0`` (4.33): by the
    implicit function theorem ``-(g + o dw^T g) / (g . w)``, with g = grad zeta at the landing (k, 3), the normal
    w (k, 3) and its derivative dw (k, 3, 3), row i = d w_i / d r (5.31). At the wall (o = 0) it is -w, the
    Taubin gap's slope there."""
    g = landing_gradient
    return -(g + offset[:, None] * np.einsum("ki,kij->kj", g, dw)) / np.einsum("ki,ki->k", g, w)[:, None]


def anchored_friction(delta: np.ndarray, w: np.ndarray, a_plus: np.ndarray, mu_lambda: float, slip_length: float,
                      dw: np.ndarray | None = None, da_plus: np.ndarray | None = None, dphi: np.ndarray | None = None,
                      ddelta: np.ndarray | None = None):
    """The elastic-plastic friction ``-mu lambda a+ h(|u|) u / |u|`` (module docstring) of M contacts.

    delta (M, 3) m: the material point's displacement since its anchor, before the tangential projection
    ``u = P_t delta``; w (M, 3): the wall normals; a_plus (M,) m: the activation that carries friction;
    mu_lambda: mu times the penalty (N/m). With the derivatives of w, a+ and the gap with respect to the node
    position, dw (M, 3, 3), da_plus (M,), dphi (M, 3), and of delta, ddelta ((M, 3, 3) or the identity), also
    d friction / d r. Returns (friction (M, 3) N, its derivative (M, 3, 3) or None, ``d(h u/|u|)/du`` (M, 3, 3) or
    None: the chain for any other variable delta depends on)."""
    wd = np.einsum("mi,mi->m", w, delta)
    u = delta - wd[:, None] * w
    rho = np.sqrt(np.einsum("mi,mi->m", u, u))
    ratio, dratio = friction_profile(rho, slip_length)
    t = ratio[:, None] * u                      # h(|u|) u/|u|: |t| <= 1
    friction = -mu_lambda * a_plus[:, None] * t
    if dw is None:
        return friction, None, None
    eye = np.eye(3)
    P = eye - w[:, :, None] * w[:, None, :]
    du = P @ ddelta - wd[:, None, None] * dw - w[:, :, None] * np.einsum("mji,mj->mi", dw, delta)[:, None, :]
    # d(ratio u)/du = ratio I + ratio'(|u|) u u^T / |u|  (-> ratio I at u = 0)
    uu = (u[:, :, None] * u[:, None, :]) / np.maximum(rho, 1e-300)[:, None, None]
    dT = ratio[:, None, None] * eye + dratio[:, None, None] * uu
    Df = -mu_lambda * (da_plus[:, None, None] * t[:, :, None] * dphi[:, None, :] + a_plus[:, None, None] * (dT @ du))
    return friction, Df, dT


#: Segments with an end closer than this to the wall (m) are searched for a deeper point between their nodes: a
#: segment 2 mm long wrapped round a corner of 1 mm radius sags 0.5 mm towards it. Their nodes' gap slopes are
#: exact (with the wall Hessian): the search starts from them.
CANDIDATE_GAP = 5e-4
#: Newton iterations on the deepest point, and the step (fraction of the segment) at which it has converged:
#: Newton's next step would be ~its square, and the point's derivatives assume a stationary point.
PEAK_ITERATIONS = 8
PEAK_TOLERANCE = 1e-8
#: A segment whose deepest point, by Newton's quadratic model, stays below -(this / z + margin) is not searched on:
#: the activation there is below 1e-17 of its contact value (the wall Hessian's own cut, ``contact_response``);
#: the margin (m) covers the model's error on a gap profile that is not quadratic.
PEAK_SCREEN_ACTIVATIONS = 40.0
PEAK_SCREEN_MARGIN = 2e-5
#: The same screen on the cubic model from the nodes, before any search, with a margin (m) for its error: on the
#: carotid's fork (a gap rising 150 um along a 2 mm segment) it was 7 um short of the deepest point.
CUBIC_SCREEN_MARGIN = 1e-4
#: A peak deeper than the deeper end of its segment by this many activation lengths 1/z takes its full share, a
#: shallower one a smooth part of it (none where it is not deeper), so a rod lying along the wall stays with its
#: nodes, and no weight jumps as a peak forms or reaches a node.
PEAK_RAMP = 4.0


@dataclass
class SegmentPeaks:
    """The deepest points between contact nodes (:func:`segment_peaks`), for the S segments that have one.

    Attributes:
        index: (S,) into the segments given.
        sigma: (S,) each point's place, as a fraction of its segment.
        point, slope: (S, 3) m, the point on the segment's cubic Hermite curve and the curve's d/d sigma there.
        gap: (S,) m, > 0 in the wall.
        response: the unit-weight contact response at the points (force, D = d force / d point, dgap).
        dforce_dradius: (S, 3) N/m, the force's change with the catheter radius there.
        dsigma: (S, 4, 3), d sigma / d (r_a, t_a, r_b, t_b).
        depth: (S,) m, the point's gap above the deeper end's.
        ramp, dramp: (S,), the share factor of ``PEAK_RAMP`` in [0, 1] and its slope in depth (1/m).
        basis: (S, 3, 4), the Hermite coefficients of (r_a, t_a, r_b, t_b) and their first and second sigma
            derivatives at sigma; the tangents' already multiplied by the segment length.
    """

    index: np.ndarray
    sigma: np.ndarray
    point: np.ndarray
    slope: np.ndarray
    gap: np.ndarray
    response: ContactResponse
    dforce_dradius: np.ndarray
    dsigma: np.ndarray
    depth: np.ndarray
    ramp: np.ndarray
    dramp: np.ndarray
    basis: np.ndarray


def hermite_basis(sigma: np.ndarray, length: np.ndarray) -> np.ndarray:
    """(S, 3, 4) coefficients of (r_a, t_a, r_b, t_b) in the cubic Hermite curve of a segment of ``length`` (S,) m
    with end points r and unit tangents t, at fractions ``sigma`` (S,): the point, d/d sigma and d2/d sigma2."""
    s = np.asarray(sigma, dtype=float)
    s2 = s * s
    s3 = s2 * s
    out = np.empty((s.size, 3, 4))
    out[:, 0, 0] = 2 * s3 - 3 * s2 + 1
    out[:, 0, 1] = s3 - 2 * s2 + s
    out[:, 0, 2] = 3 * s2 - 2 * s3
    out[:, 0, 3] = s3 - s2
    out[:, 1, 0] = 6 * s2 - 6 * s
    out[:, 1, 1] = 3 * s2 - 4 * s + 1
    out[:, 1, 2] = -out[:, 1, 0]
    out[:, 1, 3] = 3 * s2 - 2 * s
    out[:, 2, 0] = 12 * s - 6
    out[:, 2, 1] = 6 * s - 4
    out[:, 2, 2] = -out[:, 2, 0]
    out[:, 2, 3] = 6 * s - 2
    out[:, :, 1::2] *= np.asarray(length, dtype=float)[:, None, None]
    return out


def _smoothstep(x: np.ndarray):
    """C1 ramp from 0 (x <= 0) to 1 (x >= 1) and its slope."""
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t)


def _no_peaks() -> SegmentPeaks:
    e1, e3, e33 = np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3))
    response = ContactResponse(e3, e3, e1, D=e33, dgap=e3)
    return SegmentPeaks(np.zeros(0, dtype=int), e1, e3, e3, e1, response, e3, np.zeros((0, 4, 3)), e1, e1, e1,
                        np.zeros((0, 3, 4)))


def taubin_gradient(zeta: np.ndarray, grad: np.ndarray, hess: np.ndarray) -> np.ndarray:
    """Gradient (M, 3) of the Taubin distance ``zeta / |grad zeta|`` (5.30) from the field's value (M,), gradient
    g (M, 3) and Hessian H (M, 3, 3): ``g/n - zeta H g/n^3`` with ``n = |g|``."""
    n = np.maximum(np.linalg.norm(grad, axis=1), 1e-300)[:, None]
    return grad / n - zeta[:, None] * np.einsum("mij,mj->mi", hess, grad) / n ** 3


def taubin_hessian(zeta: np.ndarray, grad: np.ndarray, hess: np.ndarray, third_along_grad: np.ndarray) -> np.ndarray:
    """Hessian (M, 3, 3) of the Taubin distance ``zeta / |grad zeta|`` (5.14) from the field's value (M,), gradient
    g (M, 3), Hessian H (M, 3, 3) and third derivatives contracted with g, ``T.g`` (M, 3, 3)
    (:meth:`~catheter_sim_ros.surfaces.BlobSurface.third_derivative_along`); with ``n = |g|``, ``Hg = H g``:
    ``H/n - (g Hg^T + Hg g^T)/n^3 - zeta (T.g + H H)/n^3 + 3 zeta Hg Hg^T/n^5``."""
    n = np.linalg.norm(grad, axis=1)[:, None, None]
    Hg = np.einsum("mij,mj->mi", hess, grad)
    outer = np.einsum("mi,mj->mij", grad, Hg)
    z = zeta[:, None, None]
    return (hess / n - (outer + np.swapaxes(outer, 1, 2)) / n ** 3 - z * (third_along_grad + hess @ hess) / n ** 3
            + 3.0 * z * np.einsum("mi,mj->mij", Hg, Hg) / n ** 5)


def _peak_newton(wall, ends, length, dr, radius0, sigma, pairs, screen, compiled):
    """The NumPy reference of :func:`._kernels.peak_search` (``compiled=False``): Newton on the gap's slope along
    each segment's Hermite curve, vectorised over the segments still searching. Returns the converged segments'
    rows, sigma, gap gradient and Hessian, and g_sigma."""
    active = np.arange(sigma.size)
    found = []
    for _ in range(PEAK_ITERATIONS):
        if active.size == 0:
            break
        basis = hermite_basis(sigma, length[active])
        curve = np.einsum("sdk,ski->sdi", basis, ends[active])
        point = np.ascontiguousarray(curve[:, 0])
        sub = select_pairs(pairs, active)
        field = wall.evaluate(point, hessian=True, compiled=compiled, pairs=sub)
        n = np.linalg.norm(field.gradient, axis=1)[:, None]
        slope = taubin_gradient(field.zeta, field.gradient, field.hessian)
        hess = taubin_hessian(field.zeta, field.gradient, field.hessian,
                              wall.third_derivative_along(point, field.gradient, sub))
        ps, pss = curve[:, 1], curve[:, 2]
        g = np.einsum("si,si->s", slope, ps) + dr[active]
        gs = np.einsum("si,sij,sj->s", ps, hess, ps) + np.einsum("si,si->s", slope, pss)
        step = np.where(gs < 0.0, -g / np.where(gs < 0.0, gs, -1.0), np.inf)
        gap = field.zeta / n[:, 0] + radius0[active] + sigma * dr[active]
        # the quadratic model's maximum, gap - g^2 / (2 g_sigma): a segment whose deepest point stays this far
        # off the wall presses with a negligible force (as its nodes do, being further off), and is left to them
        off_wall = gap + 0.5 * g * step < screen
        sigma = sigma + step
        # converged: the updated point is the root to ~ the step squared (smooth in the nodes, as the derivatives
        # assume), while the slope and Hessian taken one step back are exact to ~ the step
        done = (np.abs(step) <= PEAK_TOLERANCE) & ~off_wall
        if np.any(done):
            found.append((active[done], sigma[done], slope[done], hess[done], gs[done]))
        go = ~done & ~off_wall & (sigma > 0.0) & (sigma < 1.0)   # a maximum leaving the segment is its node's
        active, sigma = active[go], sigma[go]
    if not found:
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)
    rows, sigma, g, H, gs = (np.concatenate(x) for x in zip(*found))
    order = np.argsort(rows)
    return rows[order], sigma[order], g[order], H[order], gs[order]


def segment_peaks(ends: np.ndarray, length: np.ndarray, radius: np.ndarray, end_gap: np.ndarray,
                  end_slope: np.ndarray, wall: BlobSurface, params: ContactParams,
                  compiled: bool | None = None) -> SegmentPeaks:
    """The point of each segment between neighbouring contact nodes where it is deepest in the wall.

    Between its nodes a segment is the cubic Hermite curve through its end points with its end tangents,
    ``p(sigma) = h00 r_a + h10 Delta t_a + h01 r_b + h11 Delta t_b``, within O(Delta^4) of the rod where its strain
    is smooth. Its deepest point is the maximum of the gap (Taubin distance plus the radius) along it: a segment
    has one where the gap rises from its left node and falls towards its right one. The cubic Hermite model of
    the gap from the nodes' gaps and slopes gives the start, Newton on ``g = d gap/d sigma = 0`` (with the gap's
    Hessian, :func:`taubin_hessian`) the point, to ``PEAK_TOLERANCE``. A maximum that Newton takes out of the
    segment is at its node, and is left to it. The point's derivatives follow from g = 0 (implicit function),
    exactly: ``d sigma = -(c_k H p_sigma + c'_k grad(gap)) . d y_k / g_sigma``.

    Args:
        ends: (S, 4, 3) r_a, t_a, r_b, t_b: the segment's end positions (m) and unit tangents.
        length: (S,) material length Delta of each segment (m).
        radius: (S, 2) m, the gap's offset at the two ends (the catheter's outer radius for contact at its
            surface, else zeros); linear in sigma between them.
        end_gap: (S, 2) m, the gap at the two ends.
        end_slope: (S, 2, 3), the gap's gradient at the two ends.
        wall: the vessel wall.
        params: contact settings (the law, its stiffness and sharpness).
        compiled: search with the numba kernel :func:`._kernels.peak_search` (None: where numba is installed) or
            with the NumPy loop, its tested reference.
    """
    length = np.asarray(length, dtype=float)
    grad = end_slope
    ta, tb = ends[:, 1], ends[:, 3]
    dr = radius[:, 1] - radius[:, 0]
    sa = length * np.einsum("si,si->s", grad[:, 0], ta) + dr      # f'(0), f'(1): the model's end slopes
    sb = length * np.einsum("si,si->s", grad[:, 1], tb) + dr
    za, zb = end_gap[:, 0], end_gap[:, 1]
    A = 6.0 * (za - zb) + 3.0 * (sa + sb)                         # f'(sigma) = A sigma^2 + B sigma + C
    B = 6.0 * (zb - za) - 4.0 * sa - 2.0 * sb
    disc = B * B - 4.0 * A * sa
    peaked = ((sa > 0.0) & (sb < 0.0) & (np.max(end_gap, axis=1) > -CANDIDATE_GAP) & (length > 0.0)
              & (disc > 0.0))
    index = np.flatnonzero(peaked)
    if index.size == 0:
        return _no_peaks()
    B, sa = B[index], sa[index]
    sigma = 2.0 * sa / (np.sqrt(disc[index]) - B)     # the root with f'' < 0, without cancellation
    s2 = sigma * sigma
    s3 = s2 * sigma
    model = (2 * s3 - 3 * s2 + 1) * za[index] + (s3 - 2 * s2 + sigma) * sa + (3 * s2 - 2 * s3) * zb[index] \
        + (s3 - s2) * sb[index]
    near = model > -PEAK_SCREEN_ACTIVATIONS / params.activation - CUBIC_SCREEN_MARGIN
    if not np.any(near):
        return _no_peaks()
    index, sigma = index[near], sigma[near]
    # Newton on the gap's slope along the curve, g = grad(gap) . p_sigma + rho_b - rho_a = 0, from the model's root;
    # one neighbour list for each segment's reach
    e_all = ends[index]
    mid = 0.5 * (e_all[:, 0] + e_all[:, 2])
    pairs = wall.pairs_near(mid, float(np.max(length[index])))
    screen = -PEAK_SCREEN_ACTIVATIONS / params.activation - PEAK_SCREEN_MARGIN
    if compiled or (compiled is None and _kernels.AVAILABLE):
        ptr = np.searchsorted(pairs[0], np.arange(index.size + 1))
        # a dense wall sums every blob without the cut-off window (BlobSurface.evaluate)
        taper2, cutoff2 = ((np.full(wall.n_blobs, np.inf),) * 2 if wall.dense
                           else (wall._blob_taper2, wall._blob_cutoff2))
        out = _kernels.peak_search(
            np.ascontiguousarray(e_all), np.ascontiguousarray(length[index]), np.ascontiguousarray(dr[index]),
            np.ascontiguousarray(radius[index, 0]), np.ascontiguousarray(sigma), ptr, pairs[1], wall.centers,
            np.ascontiguousarray(wall.widths, dtype=float), taper2, cutoff2, float(wall.threshold), PEAK_TOLERANCE,
            PEAK_ITERATIONS, screen)
        rows = np.flatnonzero(out[0] == 1)
        if rows.size == 0:
            return _no_peaks()
        sigma, g, H, gs, point, tangent, zeta, gradient, hessian = (x[rows] for x in out[1:])
        sample = WallSample(zeta, gradient, hessian)
        index = index[rows]
        basis = hermite_basis(sigma, length[index])
    else:
        rows, sigma, g, H, gs = _peak_newton(wall, e_all, length[index], dr[index], radius[index, 0], sigma, pairs,
                                             screen, compiled)
        if rows.size == 0:
            return _no_peaks()
        index = index[rows]
        basis = hermite_basis(sigma, length[index])
        curve = np.einsum("sdk,ski->sdi", basis, ends[index])
        point, tangent = np.ascontiguousarray(curve[:, 0]), curve[:, 1]
        sample = wall.evaluate(point, hessian=True, compiled=compiled, pairs=select_pairs(pairs, rows))
    rad = radius[index, 0] + sigma * dr[index]
    res = contact_response(point, wall, params, derivatives=True, offset=rad, compiled=compiled, sample=sample)
    a, da = activation(res.gap, params.activation, params.law)
    normal = res.force / np.where(np.abs(a) > 1e-300, params.stiffness * a, np.inf)[:, None]
    dforce_dradius = params.stiffness * da[:, None] * normal
    # d sigma / d y from g(sigma, y) = 0: -(c_k H p_sigma + c'_k grad(gap)) / g_sigma for each end quantity y_k
    Hps = np.einsum("sij,sj->si", H, tangent)
    dsigma = -(basis[:, 0, :, None] * Hps[:, None, :] + basis[:, 1, :, None] * g[:, None, :])
    dsigma /= gs[:, None, None]
    depth = res.gap - np.max(end_gap[index], axis=1)
    ramp, dramp = _smoothstep(depth * params.activation / PEAK_RAMP)
    dramp = dramp * params.activation / PEAK_RAMP
    return SegmentPeaks(index, sigma, point, tangent, res.gap, res, dforce_dradius, dsigma, depth, ramp,
                        dramp, basis)
