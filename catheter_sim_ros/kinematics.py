"""Forward kinematics of a strain-parameterised rod and its exact derivatives (thesis §5.1, §5.4).

Shared by every Lagrangian solver. The inserted part ``[s, l]`` is cut into segments at the contact
nodes (5.36) and at every breakpoint of the rod (section ends, start of a pre-shaped tip), so the
reference strain and stiffness are constant on each segment; segments longer than ``max_segment_length``
are split, so the shape's accuracy is the kinematic grid's and does not depend on the contact nodes.

Discrete kinematics (exact in SE(3), 4th order in the segment length ``h``): on segment i,
``g_{i+1} = g_i exp(Omega_i)`` with the two-point Gauss-Legendre Magnus expansion for ``g' = g xi^``

    Omega_i = h/2 (xi_1 + xi_2) + (sqrt(3)/12) h^2 ad_{xi_1} xi_2,   xi_k = Phi(X_k) q + xi_o(X_k),

with ``X_{1,2} = X_i + (1/2 -+ sqrt(3)/6) h``. For constant strain it reduces to one exact exponential.

Derivatives. The geometric Jacobian (5.10) is used in its spatial (world-frame) form
``J^s_j = Ad_{g_j} J_j``, which for the discrete map is a cumulative sum
``J^s_{j} = sum_{i<j} C_i`` with ``C_i = Ad_{g_i} dexp_{Omega_i} dOmega_i/dq``: no per-column
integration of (5.35) is needed. The solvers contract the second derivatives of this map with
wrenches directly (see :mod:`catheter_sim_ros.quasi_static`), which is what (5.24)-(5.25) compute.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from . import _kernels
from .bases import StrainBasis
from .lie import Ad, Ad_inv, ad, coad_matrix, dexp_series, exp_se3, hat3, series_terms, series_terms_for_bound
from .rod import RodModel

__all__ = ["Grid", "build_grid", "fixed_node_spacing", "Kinematics", "forward", "add_tangents", "generalized_force",
           "stiffness_matrix", "MAGNUS_C", "base_pose", "compliance_weights", "DEFAULT_MAX_SEGMENT_LENGTH",
           "split_to_length", "gram", "transmitted_wrench_hessian"]

MAGNUS_C = math.sqrt(3.0) / 12.0
#: Default largest kinematic segment (m). The Magnus step's error falls as h^4 (helix tip error 0.29 mm at
#: 55 mm segments, 15 um at 26 mm, 0.35 um at 10 mm); 10 mm keeps every shipped scene's grid as its contact
#: nodes make it (their spacing is 2-5 mm) and keeps a scene with few contact nodes from degrading the shape.
DEFAULT_MAX_SEGMENT_LENGTH = 0.01
#: The two Gauss-Legendre points of a segment, as fractions of its length (the Magnus step).
GAUSS_FRACTIONS = np.array([0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0])


def base_pose(point, frame, rotation: float) -> np.ndarray:
    """Pose g(s) of the rod at the insertion point: the insertion frame (x axis = insertion
    direction) turned by ``rotation`` (rad) about its x axis (§5.5, R(s))."""
    c, s = math.cos(rotation), math.sin(rotation)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    g = np.eye(4)
    g[:3, :3] = np.asarray(frame, dtype=float) @ Rx
    g[:3, 3] = point
    return g


@dataclass
class Grid:
    """Arc-length discretisation of the inserted part for one insertion depth.

    Attributes:
        s: material coordinate at the insertion point (m); the inserted length is ``l - s``.
        X: node material coordinates, (n+1,), ``X[0] = s``, ``X[-1] = l``.
        h: segment lengths, (n,).
        contact: indices into X of the m_c contact nodes (5.36).
        contact_weight: each contact node's share of the rod length in units of the node spacing (the
            trapezoid rule; 1 inside, 1/2 at the ends) for contact nodes at fixed distances from the insertion
            point, or None for the thesis' nodes at fixed fractions of the inserted length (one full penalty
            each).
        segment_blend: on the fixed grid, (m_c - 1,) in [0, 1]: how much of a segment's share may move to the
            point of the segment closest to the wall (``contact.closest_point``): 1 on full segments, 0 on the
            tip's, growing with the youngest node's age on the segment before it, so no weight jumps when a
            node is born at the tip; None on the fractional grid.
        Phi_g: strain basis at the two Gauss points of every segment, (n, 2, 6, k).
        xi_o: reference strain on every segment, (n, 6) (constant per segment).
        pieces: (start, end) of the sub-intervals with constant H, for the stiffness quadrature.
        strain_shapes: optional, Phi_g factored as the collocation builds it, ``(P, w)``: unknown ``j * 6 + c``
            drives strain c with ``P[i, p, j] * w[i, c]`` (P (n, 2, k / 6), w (n, 6)). :meth:`strains` then reads
            P, a 36th of Phi_g (69 MB at m = 300).
    """

    s: float
    X: np.ndarray
    h: np.ndarray
    contact: np.ndarray
    Phi_g: np.ndarray
    xi_o: np.ndarray
    length: float
    contact_weight: np.ndarray | None = None
    segment_blend: np.ndarray | None = None
    strain_shapes: tuple | None = None

    @property
    def n_segments(self) -> int:
        return self.h.shape[0]

    def strains(self, q: np.ndarray) -> np.ndarray:
        """The strains xi at the two Gauss points of every segment for unknowns q (k,): (n, 2, 6) (1/m)."""
        if self.strain_shapes is None:
            return self.Phi_g @ q + self.xi_o[:, None, :]
        return node_major_strains(*self.strain_shapes, q) + self.xi_o[:, None, :]

    @property
    def inserted_length(self) -> float:
        return self.length - self.s


def node_major_strains(shapes: np.ndarray, weights: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Strains (n, p, 6) at p points of each of n segments from a factored basis numbered node after node:
    unknown ``j * 6 + c`` of y (6 K,) drives strain c with ``shapes[i, p, j] * weights[i, c]`` (shapes (n, p, K),
    weights (n, 6)). One (n p, K) product instead of one with the dense (n, p, 6, 6 K) basis."""
    n, p, K = shapes.shape
    return (shapes.reshape(n * p, K) @ y.reshape(K, 6)).reshape(n, p, 6) * weights[:, None, :]


def fixed_node_spacing(catheter_length: float, n_contact: int, spacing: float | None = None) -> float:
    """Distance (m) between the fixed grid's contact nodes: ``spacing`` where given, else the catheter length
    spread over ``n_contact`` nodes, ``l / (m_c - 1)``, so the whole catheter inserted carries m_c nodes."""
    return catheter_length / max(n_contact - 1, 1) if spacing is None else float(spacing)


def build_grid(rod: RodModel, basis: StrainBasis, inserted_length: float, n_contact: int,
               fixed: bool = False, max_segment_length: float = DEFAULT_MAX_SEGMENT_LENGTH,
               spacing: float | None = None) -> Grid:
    """Nodes for ``inserted_length`` (m, > 0): the contact nodes plus the breakpoints, with every segment
    longer than ``max_segment_length`` (m, > 0) split into equal parts, so that the kinematic accuracy does
    not depend on the number of contact nodes.

    The contact nodes are m_c = ``n_contact`` nodes at fixed fractions of the inserted length (5.36), or with
    ``fixed`` nodes every ``spacing`` (m; None: ``l / (m_c - 1)``) from the insertion point and one at the tip:
    they do not slide along the vessel as the catheter advances (each keeps its place in the lumen while the
    catheter slides through it), and a node is born at the tip, where the last segment has grown to a full
    spacing, so the trapezoid weights (``Grid.contact_weight``) change continuously with the inserted length."""
    l = rod.length
    L = float(inserted_length)
    if not (0.0 < L <= l * (1 + 1e-12)):
        raise ValueError(f"inserted_length must be in (0, {l}] m (got {L!r})")
    L = min(L, l)
    s = l - L
    weight = None
    if fixed:
        spacing = fixed_node_spacing(l, n_contact, spacing)
        d = np.arange(0.0, L, spacing)
        if L - d[-1] <= 1e-9 * l:                         # the tip is (at) a node
            d = d[:-1]
        d = np.append(d, L)
        # trapezoid weights, except at the distal end: the tip keeps half a spacing and the youngest node
        # takes the rest, growing from 0 at its birth (at the tip) to a full spacing, so no weight jumps and
        # a tip pressing on the wall is not modulated by the node births
        weight = np.ones(d.size)
        blend = np.ones(d.size - 1)
        blend[-1] = 0.0
        if d.size == 2:
            weight[:] = 0.5 * L / spacing
        else:
            weight[0] = weight[-1] = 0.5
            weight[-2] = (L - d[-2]) / spacing
            blend[-2] = min(weight[-2], 1.0)
        # a coaxial bundle's radius steps (an outer instrument's tip with an inner one continuing): a contact node
        # there with a tip's weight, so that the outer tip keeps pressing where it did when it was the rod's tip; the
        # true tip's weight ramps in over a spacing as the inner one emerges (and out as it is covered again)
        steps = rod.radius_steps() - s
        for p in steps[(steps > 0.0) & (steps < L * (1 - 1e-12))]:
            weight[-1] *= min((L - p) / spacing, 1.0)
            near = np.flatnonzero(np.abs(d - p) <= 1e-9 * l)
            if near.size:
                weight[near[0]] += 0.5
            else:
                k = int(np.searchsorted(d, p))
                d = np.insert(d, k, p)
                weight = np.insert(weight, k, 0.5)
                blend = np.insert(blend, k, 1.0)
        uniform = s + d
    else:
        uniform = s + np.linspace(0.0, 1.0, n_contact) * L
    uniform[-1] = l
    bps = rod.breakpoints()
    bps = bps[(bps > s) & (bps < l)]
    tol = 1e-9 * L
    if bps.size:
        gap = np.min(np.abs(bps[:, None] - uniform[None, :]), axis=1)
        bps = bps[gap > tol]
    X = split_to_length(np.sort(np.concatenate((uniform, bps))), max_segment_length)
    contact = np.searchsorted(X, uniform)
    h = np.diff(X)
    Xg = X[:-1, None] + h[:, None] * GAUSS_FRACTIONS[None, :]
    u = (Xg - s) / L
    Phi_g = basis.matrix(u.ravel()).reshape(h.shape[0], 2, 6, basis.size)
    mid = 0.5 * (X[:-1] + X[1:])
    Phi_g *= compliance_weights(rod, mid)[:, None, :, None]
    xi_o = rod.reference_strain(mid)
    return Grid(s, X, h, contact, Phi_g, xi_o, l, weight, blend if fixed else None)


def split_to_length(X: np.ndarray, max_segment_length: float) -> np.ndarray:
    """Ascending nodes X (n+1,) with every segment longer than ``max_segment_length`` (m, > 0) split into equal
    parts. The new nodes lie strictly inside their segments, so the given nodes (contact or collocation nodes,
    breakpoints) keep their exact values."""
    if not (max_segment_length > 0.0):
        raise ValueError(f"model.max_segment_length: must be > 0 m (got {max_segment_length!r})")
    X = np.asarray(X, dtype=float)
    h = np.diff(X)
    parts = np.maximum(np.ceil(h / max_segment_length * (1.0 - 1e-12)), 1.0).astype(int)
    if np.all(parts == 1):
        return X
    seg = np.repeat(np.arange(h.size), parts)
    k = np.arange(seg.size) - np.repeat(np.cumsum(parts) - parts, parts)
    return np.append(X[seg] + h[seg] * (k / parts[seg]), X[-1])


def compliance_weights(rod: RodModel, X: np.ndarray) -> np.ndarray:
    """``H_ref / H(X)`` per strain component, (n, 6): the strain modes are the Legendre modes
    scaled by the local compliance, so that it is the *stress* H eps that is polynomial. Across a
    change of section the internal wrench is continuous while the strain jumps with the stiffness;
    plain polynomial strains would smear that jump over the whole rod (Gibbs oscillations), these
    represent it exactly. H_ref is ``rod.reference_hookean()`` (the proximal section's); a uniform rod has
    weights 1."""
    H = rod.hookean(np.asarray(X, dtype=float))
    return rod.reference_hookean()[None, :] / H


@functools.lru_cache(maxsize=16)
def _gauss_legendre(n: int):
    """Gauss-Legendre nodes and weights on [-1, 1] (an eigenvalue problem: cached, as the stiffness
    matrix is rebuilt for every new inserted length)."""
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def stiffness_matrix(rod: RodModel, basis: StrainBasis, inserted_length: float) -> np.ndarray:
    """K_eps = int_s^l Phi^T H Phi dX (5.7) for the compliance-weighted modes of
    :func:`compliance_weights` (Phi^T H Phi = P^T (H_ref^2 / H) P), exact: Gauss-Legendre with
    n_modes points on every piece of constant H (the integrand is a polynomial of degree
    2 n_modes - 2 there)."""
    l = rod.length
    L = min(float(inserted_length), l)
    s = l - L
    ends = np.concatenate(([s], [b for b in rod.section_ends[:-1] if s < b < l], [l]))
    xg, wg = _gauss_legendre(basis.n_modes)
    K = np.zeros((basis.size, basis.size))
    n = basis.n_modes
    # all pieces at once (a coaxial bundle has a dozen; its Hookean lookups are the cost)
    mid, half = 0.5 * (ends[:-1] + ends[1:]), 0.5 * (ends[1:] - ends[:-1])
    Xq = mid[:, None] + half[:, None] * xg[None, :]                       # (pieces, nq)
    wq = half[:, None] * wg[None, :]
    P = basis.legendre_values(((Xq - s) / L).ravel()).reshape(Xq.shape + (n,))
    M = np.einsum("pq,pqi,pqj->pij", wq, P, P)                            # (pieces, n_modes, n_modes)
    H = rod.hookean(mid)
    H = H * (rod.reference_hookean()[None, :] / H) ** 2                  # H_ref^2 / H, constant on each piece
    for j, a in enumerate(basis.active):
        K[j * n:(j + 1) * n, j * n:(j + 1) * n] = np.tensordot(H[:, a], M, axes=(0, 0))
    return K


@dataclass
class Kinematics:
    """Result of :func:`forward` for one q.

    g: node poses (n+1, 4, 4); Omega: segment twists (n, 6); S: dexp_{Omega} (n, 6, 6);
    B: dOmega/dq (n, 6, k); C: spatial Jacobian increments (n, 6, k); J: spatial Jacobians at the
    nodes (n+1, 6, k), ``delta g_j g_j^{-1} = (J_j delta q)^``; xi_g: strain at the Gauss points
    (n, 2, 6); terms: number of series terms used for dexp. B and C are None where the kernels made J on a grid
    with ``strain_shapes`` (the collocation's, which needs J only).
    """

    g: np.ndarray
    Omega: np.ndarray
    S: np.ndarray
    B: np.ndarray
    C: np.ndarray
    J: np.ndarray
    xi_g: np.ndarray
    terms: int

    @property
    def positions(self) -> np.ndarray:
        return self.g[:, :3, 3]

    @property
    def rotations(self) -> np.ndarray:
        return self.g[:, :3, :3]

    def body_jacobian(self, nodes=slice(None)) -> np.ndarray:
        """Geometric Jacobian in the cross-section frames, J(X_j) = Ad_{g_j}^{-1} J^s_j (5.10):
        ``g_j^{-1} delta g_j = (J_j delta q)^``, (m, 6, k)."""
        return Ad_inv(self.g[nodes]) @ self.J[nodes]

    def position_jacobian(self, nodes=slice(None)) -> np.ndarray:
        """dr/dq at nodes: ``delta r = v^s + omega^s x r``, (m, 3, k)."""
        J = self.J[nodes]
        return J[:, 3:, :] - hat3(self.g[nodes, :3, 3]) @ J[:, :3, :]


def _cumulative_poses(g0: np.ndarray, E: np.ndarray) -> np.ndarray:
    """g_0, g_0 E_0, g_0 E_0 E_1, ... by a log-depth prefix product (Hillis-Steele)."""
    n = E.shape[0]
    P = E.copy()
    step = 1
    while step < n:
        P[step:] = P[:-step] @ P[step:]
        step *= 2
    out = np.empty((n + 1, 4, 4))
    out[0] = g0
    out[1:] = g0 @ P
    return out


def _use_kernels(compiled: bool | None) -> bool:
    return bool(compiled) or (compiled is None and _kernels.AVAILABLE)


def forward(q: np.ndarray, grid: Grid, g0: np.ndarray, derivatives: bool = True,
            compiled: bool | None = None) -> Kinematics:
    """Node poses (and Jacobians) for generalised strains q with base pose ``g0`` (4, 4). ``compiled``: use the
    numba kernels of :mod:`._kernels` (None: where numba is installed) or this module's NumPy code, the
    reference they are tested against; both give the same result to rounding. Without ``derivatives`` the
    Jacobians can be added later by :func:`add_tangents` (a residual alone needs none:
    :func:`generalized_force`)."""
    if _use_kernels(compiled):
        q = np.ascontiguousarray(q, dtype=float)
        g0 = np.ascontiguousarray(g0, dtype=float)
        if grid.strain_shapes is None:
            xi_g, Omega, g, bound = _kernels.forward_poses(q, grid.Phi_g, grid.xi_o, grid.h, g0, MAGNUS_C)
        else:
            # the factored strains first: the kernel's dense loop read all of Phi_g, half of a free-free residual
            xi_g = grid.strains(q)
            Omega, g, bound = _kernels.poses_from_strains(xi_g, grid.h, g0, MAGNUS_C)
        K = series_terms_for_bound(bound)
    else:
        h = grid.h
        xi_g = grid.strains(q)                                               # (n, 2, 6)
        x1, x2 = xi_g[:, 0], xi_g[:, 1]
        Omega = 0.5 * h[:, None] * (x1 + x2) + MAGNUS_C * (h * h)[:, None] * (ad(x1) @ x2[..., None])[..., 0]
        g = _cumulative_poses(g0, exp_se3(Omega))
        K = series_terms(Omega)
    kin = Kinematics(g, Omega, None, None, None, None, xi_g, K)
    return add_tangents(kin, grid, compiled) if derivatives else kin


def add_tangents(kin: Kinematics, grid: Grid, compiled: bool | None = None) -> Kinematics:
    """Fill dexp S, dOmega/dq B, the increments C and the Jacobians J of ``kin`` (made by :func:`forward` on
    ``grid``) if it has none yet; returns ``kin``."""
    if kin.S is not None:
        return kin
    h, K, g, Omega = grid.h, kin.terms, kin.g, kin.Omega
    if _use_kernels(compiled):
        if grid.strain_shapes is not None:
            # the collocation needs J only: B and C stay None (C is np.diff(J, axis=0)); the dense loop read all
            # of Phi_g, a quarter of a free-free Jacobian at m = 300
            P, w = grid.strain_shapes
            kin.S, kin.J = _kernels.factored_tangents(Omega, kin.xi_g, P, w, h, g, K, MAGNUS_C)
            return kin
        kin.S, kin.B, kin.C, kin.J = _kernels.forward_tangents(Omega, kin.xi_g, grid.Phi_g, h, g, K, MAGNUS_C)
        return kin
    S = dexp_series(Omega, K)
    Phi1, Phi2 = grid.Phi_g[:, 0], grid.Phi_g[:, 1]
    ad1, ad2 = ad(kin.xi_g[:, 0]), ad(kin.xi_g[:, 1])
    B = 0.5 * h[:, None, None] * (Phi1 + Phi2) + MAGNUS_C * (h * h)[:, None, None] * (ad1 @ Phi2 - ad2 @ Phi1)
    C = Ad(g[:-1]) @ (S @ B)
    J = np.zeros((g.shape[0],) + C.shape[1:])
    np.cumsum(C, axis=0, out=J[1:])
    kin.S, kin.B, kin.C, kin.J = S, B, C, J
    return kin


def generalized_force(kin: Kinematics, grid: Grid, W: np.ndarray, compiled: bool | None = None) -> np.ndarray:
    """``sum_i C_i^T W_i`` (k,) for spatial wrenches W (n, 6) transmitted through the segments: the generalised
    force of the node wrenches (the ``-Q_e`` of (5.20)). The kernel contracts ``C_i^T W_i = B_i^T dexp^T
    Ad_{g_i}^T W_i`` from the wrench side, 6-vectors only, so a residual needs none of the Jacobians; the NumPy
    path uses them."""
    if _use_kernels(compiled):
        return _kernels.generalized_force(np.ascontiguousarray(W, dtype=float), kin.g, kin.Omega, kin.xi_g,
                                          grid.Phi_g, grid.h, kin.terms, MAGNUS_C)
    add_tangents(kin, grid, compiled=False)
    return np.einsum("iak,ia->k", kin.C, W)


def gram(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``sum_i X_i^T Y_i`` for stacks (n, 6, k) as one BLAS product."""
    kx = X.shape[-1]
    return X.reshape(-1, kx).T @ Y.reshape(-1, Y.shape[-1])


@functools.lru_cache(maxsize=64)
def _hankel_coefficients(K: int) -> np.ndarray:
    """``H[r, p] = 1/(p + r + 2)!`` for ``p + r <= K - 1`` (the dexp series coefficient c_{p+r+1})."""
    H = np.zeros((K, K))
    for r_ in range(K):
        for p_ in range(K - r_):
            H[r_, p_] = 1.0 / math.factorial(p_ + r_ + 2)
    H.setflags(write=False)
    return H


def _Ad_T_apply(g: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``Ad_g^T W`` for spatial wrenches W (n, 6): the body-frame wrench."""
    R = g[:, :3, :3]
    r = g[:, :3, 3]
    m, f = W[:, :3], W[:, 3:]
    Rt = np.swapaxes(R, 1, 2)
    # Ad^T = [[R^T, -R^T r^], [0, R^T]] -> (R^T (m - r x f), R^T f)
    return np.concatenate(((Rt @ (m - np.cross(r, f))[..., None])[..., 0], (Rt @ f[..., None])[..., 0]), axis=1)


def transmitted_wrench_hessian(kin: Kinematics, grid: Grid, W: np.ndarray,
                               compiled: bool | None = None) -> np.ndarray:
    """``d/dq sum_i C_i^T W_i`` with the spatial wrenches W (n, 6) held fixed, (k, k): the second derivative of the
    discrete map contracted with the wrench W_i transmitted through every segment (5.24)-(5.25). With node wrenches
    f_j and ``W_i = sum_{j > i} f_j`` it is ``d/dq sum_j J_j^T f_j`` at fixed f, exact for the discrete map:

        T1[a, b] = -sum_i (ad^T_{C_ia} W_i) . J_ib                 (variation of Ad_{g_i})
        T2[a, b] = sum_i L_i . d(dexp)_{Omega_i}[B_ib] B_ia         (variation of dexp, L_i = Ad_{g_i}^T W_i)
        T3[a, b] = sum_i (dexp^T L_i) . d^2 Omega_i / dq_a dq_b      (Magnus commutator term)

    T2 is contracted through the dexp series with the forward map's truncation, so it is exact to rounding.
    ``compiled`` as for :func:`forward`."""
    add_tangents(kin, grid, compiled)
    C, Jn = kin.C, kin.J
    Kt = kin.terms
    if _use_kernels(compiled):
        A1, A2, A3 = _kernels.wrench_hessian_factors(np.ascontiguousarray(W, dtype=float), C, kin.g, kin.Omega,
                                                     kin.S, kin.B, grid.Phi_g, grid.h, _hankel_coefficients(Kt),
                                                     Kt, MAGNUS_C)
        M3 = gram(A3, grid.Phi_g[:, 1])
        return M3 + M3.T - gram(A1, Jn[:-1]) - gram(A2, kin.B)
    T = -gram(coad_matrix(W) @ C, Jn[:-1])
    L0 = _Ad_T_apply(kin.g[:-1], W)
    adO = ad(kin.Omega)
    adOT = np.swapaxes(adO, 1, 2)
    Lp = np.empty((Kt, W.shape[0], 6))
    Lp[0] = L0
    for p in range(1, Kt):
        Lp[p] = (adOT @ Lp[p - 1][..., None])[..., 0]
    Lbar = (_hankel_coefficients(Kt) @ Lp.reshape(Kt, -1)).reshape(Kt, -1, 6)
    Gam = coad_matrix(Lbar)                                                # (Kt, n, 6, 6)
    Mtot = Gam[Kt - 1]
    for rr in range(Kt - 2, -1, -1):
        Mtot = Gam[rr] + Mtot @ adO
    T -= gram(Mtot @ kin.B, kin.B)
    V = (np.swapaxes(kin.S, 1, 2) @ L0[..., None])[..., 0]                 # dexp^T L_i
    Phi1, Phi2 = grid.Phi_g[:, 0], grid.Phi_g[:, 1]
    M3 = gram((MAGNUS_C * grid.h ** 2)[:, None, None] * (coad_matrix(V) @ Phi1), Phi2)
    return T + M3 + M3.T
