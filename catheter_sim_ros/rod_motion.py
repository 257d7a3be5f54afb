"""Velocity and acceleration of a rod's cross-sections, and their exact derivatives (thesis (2.11)-(2.12), (3.29)).

Shared by the dynamic solvers whose strain is affine in their unknowns x (Chebyshev stress collocation, ch. 3;
strain modes, (2.27)): ``xi(X) = P(X) x + xi_o(X)``, so ``xi_dot = P x_dot`` and ``xi_ddot = P x_ddot``.

Instead of the body-frame ODEs (2.11)-(2.12), which must be integrated one after the other, the motion is written in
the spatial (world) frame, where it is a quadrature. With ``eta_s = Ad_g eta`` the spatial velocity of a section and
``a_s = d eta_s / dt = Ad_g eta_dot`` (the body acceleration of (2.8) seen in the world frame),

    eta_s' = Ad_g xi_dot                                   ((2.11) times Ad_g)
    a_s'   = ad_{eta_s} Ad_g xi_dot + Ad_g xi_ddot         ((2.12) times Ad_g)

from ``eta_s(0) = a_s(0) = 0`` at a clamped base, or from the spatial velocity and acceleration of a moving base
(the free-free rod of ch. 4, where they come from the Newmark scheme on the base pose, (4.2)-(4.8)). Both
integrands are smooth within a segment of the kinematic grid
(the grid has a node at every breakpoint), and their X-derivatives are known in closed form,

    (Ad_g u)' = Ad_g (ad_xi u + u'),    (ad_{eta_s} Ad_g u)' = ad_{eta_s} (Ad_g u)'   (ad_f f = 0),

so each segment uses the end-corrected trapezoid rule ``h/2 (f_0 + f_1) + h^2/12 (f_0' - f_1')``, fourth order
like the Magnus step of :mod:`catheter_sim_ros.kinematics` that gives the poses.

Derivatives with respect to x need only the first derivative of the poses, the spatial Jacobian
``zeta = J_s dx`` (``delta Ad_g = ad_zeta Ad_g``): this is (3.29) in the world frame, and every column is one
vectorised cumulative sum instead of the m x 3 x 6 separate integrations of §3.6. Time derivatives enter through
the Newmark factors, ``d x_dot / dx = c_v`` and ``d x_ddot / dx = c_a`` ((3.30): b/a and 1/a).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kinematics import node_major_strains
from .lie import Ad, Ad_inv, ad, coad_matrix

__all__ = ["EndBasis", "Motion", "rod_motion", "inertial_wrench", "fluid_drag", "MOTION_BLOCK_BYTES",
           "BLOOD_VISCOSITY"]

#: The derivatives are built a few segments at a time, so that the largest intermediate, (segments, 12, N) floats,
#: is about this many bytes and stays in cache: at m = 300 (N = 1806) the whole-rod products were 275 MB each and a
#: free-free Jacobian took 1.7 s, most of it moving memory.
MOTION_BLOCK_BYTES = 4 << 20


@dataclass(frozen=True)
class EndBasis:
    """The strain basis at both ends of every segment of a kinematic grid, in the form both dynamic solvers share:
    every unknown drives one strain component with a scalar shape function (a Chebyshev node's stress times the
    compliance, or a Legendre mode), ``P[i, e, c, k] = value[i, e, k]`` if ``c == component[k]`` else 0.

    Attributes:
        h: segment lengths (n,) (m).
        component: the strain component (0..5) of every unknown, (N,).
        value: the shape functions at the segment's start and end, (n, 2, N), each end with the segment's own
            material (at a breakpoint the two sides differ).
        slope: their X-derivatives there, (n, 2, N) (1/m).
        xi_o: reference strain per segment, (n, 6) (constant on a segment).
        shapes, shape_slopes, weights: optional, the same basis factored as both solvers build it (see
            :meth:`factored`): K scalar shape functions (n, 2, K) and their slopes shared by the strain components,
            times a weight per segment and component (n, c). :meth:`apply` then reads the K shapes instead of the N
            columns (a sixth of the memory for the collocation's stresses).
    """

    h: np.ndarray
    component: np.ndarray
    value: np.ndarray
    slope: np.ndarray
    xi_o: np.ndarray
    shapes: np.ndarray | None = None
    shape_slopes: np.ndarray | None = None
    weights: np.ndarray | None = None

    @classmethod
    def factored(cls, h: np.ndarray, shapes: np.ndarray, shape_slopes: np.ndarray, weights: np.ndarray,
                 components, by_node: bool, xi_o: np.ndarray) -> "EndBasis":
        """The basis whose unknown for shape k and component ``components[c]`` has the shape function
        ``shapes[..., k] * weights[:, c]``: numbered node after node with the 6 components each (``by_node``, the
        collocation's stresses: ``components`` must be 0..5) or component after component with K modes each (the
        Lagrangian rod's strain modes)."""
        components = np.asarray(components, dtype=int)
        n, K, c = shapes.shape[0], shapes.shape[2], components.size
        if weights.shape != (n, c) or shape_slopes.shape != shapes.shape:
            raise ValueError(f"end basis: weights must be ({n}, {c}) and shape slopes {shapes.shape}")
        if by_node and not np.array_equal(components, np.arange(6)):
            raise ValueError("end basis: a basis numbered node after node needs all six components")
        order = "iek,ic->iekc" if by_node else "iek,ic->ieck"
        component = np.tile(components, K) if by_node else np.repeat(components, K)
        return cls(h, component, np.einsum(order, shapes, weights).reshape(n, 2, K * c),
                   np.einsum(order, shape_slopes, weights).reshape(n, 2, K * c), xi_o, shapes, shape_slopes, weights)

    def __post_init__(self) -> None:
        comp = np.asarray(self.component)
        object.__setattr__(self, "_one_hot", np.eye(6)[comp])                             # (N, 6)
        # the two layouts of the solvers, for a product by broadcasting instead of a gather: unknowns node after
        # node with the 6 components each (collocation), or component after component with k modes each
        layout = None
        if comp.size % 6 == 0 and np.array_equal(comp, np.tile(np.arange(6), comp.size // 6)):
            layout = ("node", comp.size // 6)
        else:
            active, counts = np.unique(comp, return_counts=True)
            if np.all(counts == counts[0]) and np.array_equal(comp, np.repeat(active, counts[0])):
                layout = ("component", active, int(counts[0]))
        object.__setattr__(self, "_layout", layout)
        if self.shapes is not None and layout is None:
            raise ValueError("end basis: a factored basis must be numbered node after node or component after "
                             "component")

    def apply(self, y: np.ndarray, slope: bool = False) -> np.ndarray:
        """``P @ y`` (or ``P' @ y``) at both ends of every segment: (N,) -> (n, 2, 6)."""
        if self.shapes is None:
            return ((self.slope if slope else self.value) * y) @ self._one_hot
        # factored: five of these per residual at m = 300 read the dense (n, 2, N) basis in 4.6 ms each, the
        # shapes in a sixth of that (the carotid push spent about 60 % of a residual here)
        f = self.shape_slopes if slope else self.shapes
        if self._layout[0] == "node":
            return node_major_strains(f, self.weights, y)
        n, K = f.shape[0], f.shape[2]
        out = np.zeros((n, 2, 6))
        out[..., self._layout[1]] = (f.reshape(2 * n, K) @ y.reshape(-1, K).T).reshape(n, 2, -1) \
            * self.weights[:, None, :]
        return out

    def times(self, M: np.ndarray, slope: bool = False, segments: slice = slice(None)) -> np.ndarray:
        """``M @ P`` (or ``M @ P'``) for matrices M (n, 2, r, 6) at the segment ends: (n, 2, r, N), by a gather
        (P has one non-zero per column); with ``segments``, M holds those segments only and so does the result."""
        w = (self.slope if slope else self.value)[segments]
        n, r = w.shape[0], M.shape[2]
        layout = self._layout
        if layout is None:
            return M[..., :, self.component] * w[:, :, None, :]
        if layout[0] == "node":
            out = M[:, :, :, None, :] * w.reshape(n, 2, 1, layout[1], 6)
        else:
            out = M[:, :, :, layout[1], None] * w.reshape(n, 2, 1, layout[1].size, layout[2])
        return out.reshape(n, 2, r, -1)

    def segment_products(self, G: np.ndarray, segments: slice = slice(None)) -> np.ndarray:
        """``sum over e, s of G[:, e, s] @ P_es`` for matrices G (b, 2, 2, r, 6) on the ``segments`` (b of them):
        (b, r, N), with P_e0 = P and P_e1 = P' at the segment's start (e = 0) and end (e = 1). A segment's
        end-corrected trapezoid integral of ``M @ P`` is one such sum, so it is formed without the (b, 2, r, N)
        products of each end."""
        if self.shapes is None:
            return sum(self.times(G[:, :, s], slope=bool(s), segments=segments).sum(axis=1) for s in (0, 1))
        b, r = G.shape[0], G.shape[3]
        F = np.stack((self.shapes[segments], self.shape_slopes[segments]), axis=2).reshape(b, 4, -1)   # (b, q, K)
        w = self.weights[segments][:, None, None, None, :]
        if self._layout[0] == "node":                        # unknown k * 6 + c
            Gw = (G * w).reshape(b, 4, r, 6)                                                       # q = (e, s)
            out = np.matmul(np.swapaxes(F, 1, 2)[:, None], np.swapaxes(Gw, 1, 2))                  # (b, r, K, 6)
        else:                                                # unknown a * K + k, a over the active components
            Gw = (G[..., self._layout[1]] * w).reshape(b, 4, r, -1)
            out = np.matmul(np.moveaxis(Gw, 1, 3), F[:, None])                                     # (b, r, A, K)
        return out.reshape(b, r, -1)


@dataclass
class Motion:
    """Spatial velocity ``eta_s`` and acceleration ``a_s = d eta_s/dt`` at the kinematic nodes, (n+1, 6) each
    (rad/s, m/s; rad/s^2, m/s^2), and, when asked, their derivatives with respect to x, (n+1, 6, N)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    d_velocity: np.ndarray | None = None
    d_acceleration: np.ndarray | None = None

    def body(self, g: np.ndarray, J: np.ndarray | None, nodes) -> tuple:
        """Body velocity eta and acceleration eta_dot (2.8) at the nodes ``nodes`` with poses ``g`` (k, 4, 4) and
        spatial Jacobians ``J`` (k, 6, N): ``(eta, eta_dot, d eta/dx, d eta_dot/dx)``, the last two None without
        derivatives. ``delta(Ad_g^-1 u) = Ad_g^-1 (delta u + ad_u zeta)``."""
        Ai = Ad_inv(g)
        v, a = self.velocity[nodes], self.acceleration[nodes]
        eta = (Ai @ v[..., None])[..., 0]
        eta_dot = (Ai @ a[..., None])[..., 0]
        if self.d_velocity is None or J is None:
            return eta, eta_dot, None, None
        d_eta = Ai @ (self.d_velocity[nodes] + ad(v) @ J)
        d_eta_dot = Ai @ (self.d_acceleration[nodes] + ad(a) @ J)
        return eta, eta_dot, d_eta, d_eta_dot

    def inertial(self, g: np.ndarray, J: np.ndarray | None, nodes, inertia: np.ndarray,
                 drag: np.ndarray | None = None) -> tuple:
        """:func:`inertial_wrench` of the body velocity and acceleration at ``nodes`` (see :meth:`body`), and its
        derivative (k, 6, N) or None, with the 6 x 6 factors multiplied first: ``dw = (M Ad^-1) delta a_s + (K
        Ad^-1) delta eta_s + (M Ad^-1 ad_a + K Ad^-1 ad_eta_s) zeta`` (K = dw/d eta), three (6, N) products per
        node where :meth:`body` followed by :func:`inertial_wrench` took six."""
        eta, eta_dot, _, _ = self.body(g, None, nodes)
        w, _ = inertial_wrench(inertia, eta, eta_dot, drag=drag)
        if self.d_velocity is None or J is None:
            return w, None
        Ai = Ad_inv(g)
        MA = inertia[..., None] * Ai
        KA = _inertial_rate_factor(inertia, eta, drag) @ Ai
        v, a = self.velocity[nodes], self.acceleration[nodes]
        dw = MA @ self.d_acceleration[nodes]
        dw += KA @ self.d_velocity[nodes]
        dw += (MA @ ad(a) + KA @ ad(v)) @ J
        return w, dw


def _segment_integrals(h: np.ndarray, f: np.ndarray, df: np.ndarray) -> np.ndarray:
    """Each segment's integral (n, ...) by the end-corrected trapezoid rule, from values f (n, 2, ...) and
    X-derivatives df at both ends."""
    hh = h.reshape((-1,) + (1,) * (f.ndim - 2))
    return 0.5 * hh * (f[:, 0] + f[:, 1]) + (hh * hh / 12.0) * (df[:, 0] - df[:, 1])


def _corrected_trapezoid(h: np.ndarray, f: np.ndarray, df: np.ndarray) -> np.ndarray:
    """Cumulative integral over the segments from values f (n, 2, ...) and X-derivatives df at both ends:
    (n+1, ...), starting at 0."""
    inc = _segment_integrals(h, f, df)
    out = np.zeros((inc.shape[0] + 1,) + inc.shape[1:])
    np.cumsum(inc, axis=0, out=out[1:])
    return out


def rod_motion(g: np.ndarray, J: np.ndarray | None, basis: EndBasis, x: np.ndarray, x_dot: np.ndarray,
               x_ddot: np.ndarray, c_v: float = 0.0, c_a: float = 0.0, derivatives: bool = True,
               base: tuple | None = None) -> Motion:
    """Spatial velocity and acceleration along a rod from node 0, clamped there (at rest) unless ``base`` says
    how node 0 moves.

    Args:
        g: node poses (n+1, 4, 4) for x (from :func:`catheter_sim_ros.kinematics.forward`).
        J: spatial Jacobians at the nodes (n+1, 6, N), needed with ``derivatives``.
        basis: the strain basis at the segment ends.
        x: the unknowns (N,).
        x_dot: their time rate (N,) (1/s).
        x_ddot: their second time rate (N,) (1/s^2).
        c_v: d x_dot / dx (Newmark: b/a, 1/s).
        c_a: d x_ddot / dx (Newmark: 1/a, 1/s^2).
        derivatives: also return d/dx of both fields.
        base: ``(velocity, acceleration, d_velocity, d_acceleration)`` of node 0: its spatial velocity
            ``Ad_g0 eta_0`` and acceleration ``Ad_g0 eta_dot_0`` (6,) and their derivatives (6, N) with respect to
            the unknowns (None without ``derivatives``); every node's velocity and acceleration start from them.
    """
    h = basis.h
    ends = np.stack((np.arange(h.size), np.arange(1, h.size + 1)), axis=1)     # node index of each segment end
    A = Ad(g)[ends]                                                            # (n, 2, 6, 6)
    xi = basis.apply(x) + basis.xi_o[:, None, :]
    xi_d, xi_dd = basis.apply(x_dot), basis.apply(x_ddot)
    ad_xi = ad(xi)
    f = (A @ xi_d[..., None])[..., 0]                                          # Ad_g xi_dot
    df = (A @ ((ad_xi @ xi_d[..., None])[..., 0] + basis.apply(x_dot, slope=True))[..., None])[..., 0]
    v = _corrected_trapezoid(h, f, df)
    if base is not None:
        v += base[0]
    ve = v[ends]
    ad_v = ad(ve)
    u = (A @ xi_dd[..., None])[..., 0]                                         # Ad_g xi_ddot
    du = (A @ ((ad_xi @ xi_dd[..., None])[..., 0] + basis.apply(x_ddot, slope=True))[..., None])[..., 0]
    a_int = (ad_v @ f[..., None])[..., 0] + u
    da_int = (ad_v @ df[..., None])[..., 0] + du
    acc = _corrected_trapezoid(h, a_int, da_int)
    if base is not None:
        acc += base[1]
    if not derivatives:
        return Motion(v, acc)
    ad_f, ad_df = ad(f), ad(df)
    # delta f  = -ad_f zeta + c_v Ad_g P
    # delta f' = -ad_f' zeta + Ad_g (-ad_{xi_dot} + c_v ad_xi) P + c_v Ad_g P'
    # delta a  = -ad_f delta v + ad_v delta f - ad_u zeta + c_a Ad_g P
    #          = -(ad_v ad_f + ad_u) zeta - ad_f delta v + (c_v ad_v + c_a) Ad_g P
    # delta a' = -(ad_v ad_f' + ad_u') zeta - ad_f' delta v + [ad_v Ad_g (-ad_{xi_dot} + c_v ad_xi)
    #            + Ad_g (-ad_{xi_ddot} + c_a ad_xi)] P + (c_v ad_v + c_a) Ad_g P'
    # (the 6 x 6 factors first, then one stacked product with zeta and one with delta v)
    Bv = A @ (c_v * ad_xi - ad(xi_d))
    VA = c_v * (ad_v @ A) + c_a * A
    Ca = ad_v @ Bv + A @ (c_a * ad_xi - ad(xi_dd))
    # Each segment's increment is the end-corrected trapezoid sum_e (alpha_e g_e + beta_e g_e') of the integrands
    # above, linear in zeta, delta v and P: the 6 x 6 factors take the rule's weights first, so that a segment
    # needs one product with its two ends' zeta, one with their delta v and one with the basis, each (6, N), and
    # no (2, 24, N) product per end (at m = 300 those took half of a Jacobian's section motion).
    hh = h[:, None, None, None]
    alpha = 0.5 * hh                                                            # f_0 and f_1
    beta = (hh * hh / 12.0) * np.array([1.0, -1.0])[None, :, None, None]        # f'_0 - f'_1
    Fw = alpha * ad_f + beta * ad_df                                            # on zeta in v, on delta v in a
    Lz = np.concatenate((Fw, alpha * (ad_v @ ad_f + ad(u)) + beta * (ad_v @ ad_df + ad(du))), axis=2)
    Lz = np.swapaxes(Lz, 1, 2).reshape(h.size, 12, 12)                         # rows (v, a), columns (end, zeta)
    Rv = np.swapaxes(Fw, 1, 2).reshape(h.size, 6, 12)
    Gv = np.stack((alpha * (c_v * A) + beta * Bv, beta * (c_v * A)), axis=2)   # (n, 2, 2, 6, 6): P, then P'
    Ga = np.stack((alpha * VA + beta * Ca, beta * VA), axis=2)
    N = J.shape[2]
    d_v = np.empty((h.size + 1, 6, N))
    d_acc = np.empty((h.size + 1, 6, N))
    d_v[0] = 0.0 if base is None else base[2]
    d_acc[0] = 0.0 if base is None else base[3]
    block = max(1, MOTION_BLOCK_BYTES // (12 * max(N, 1) * 8))
    for first in range(0, h.size, block):
        # a few segments at a time, so that the (segments, 12, N) products stay in cache; the integrals carry
        # over from the block before
        seg = slice(first, min(first + block, h.size))
        b = seg.stop - seg.start
        LZ = Lz[seg] @ J[ends[seg]].reshape(b, 12, N)                          # (b, 12, N)
        inc = basis.segment_products(Gv[seg], seg)
        inc -= LZ[:, :6]
        _accumulate(d_v, seg, inc)
        inc = basis.segment_products(Ga[seg], seg)
        inc -= LZ[:, 6:]
        inc -= Rv[seg] @ d_v[ends[seg]].reshape(b, 12, N)
        _accumulate(d_acc, seg, inc)
    return Motion(v, acc, d_v, d_acc)


def _accumulate(out: np.ndarray, segments: slice, inc: np.ndarray) -> None:
    """Fill ``out`` (n+1, ...) at the nodes after each of the ``segments`` from ``out`` at their first node and the
    segments' increments ``inc`` (modified)."""
    inc[0] += out[segments.start]
    np.cumsum(inc, axis=0, out=out[segments.start + 1:segments.stop + 1])


#: Dynamic viscosity of whole blood at the high shear rates round a moving catheter (Pa s): 3-4 mPa s
#: (Newtonian above ~100 /s; plasma alone is 1.2 mPa s).
BLOOD_VISCOSITY = 3.5e-3


def fluid_drag(radius, length: float, viscosity: float) -> np.ndarray:
    """Viscous drag of a still fluid on a slender rod, per unit length: the diagonal ``C`` (k, 6) such that the
    fluid's wrench on a section is ``-C eta`` in the section's frame (eta = (omega, v), the body twist).

    Resistive-force theory for a cylinder of radius a (k,) m and length L m (Gray & Hancock 1955, the slender-body
    limit ln(L/a) >> 1): sideways c_n = 4 pi mu / (ln(L/a) + 1/2), along the axis c_t = 2 pi mu / (ln(L/a) - 1/2)
    (N s/m^2), and the exact Stokes torque on a spinning cylinder, 4 pi mu a^2 (N s) about the axis; turning a
    section about a lateral axis meets drag through the translation of its neighbours only. Linear in the velocity,
    so valid at small Reynolds numbers (a 0.6 mm catheter moving sideways at 0.1 m/s in blood: Re ~ 17, where
    the true drag is somewhat larger). ``viscosity`` mu (Pa s) >= 0; 0 gives no drag (the thesis' rod)."""
    a = np.atleast_1d(np.asarray(radius, dtype=float))
    drag = np.zeros(a.shape + (6,))
    if viscosity == 0.0:
        return drag
    log = np.log(float(length) / a)
    if np.any(log <= 1.0):
        raise ValueError(f"fluid drag needs a slender rod, ln(length / radius) > 1 (got {log.min():.2f})")
    drag[:, 0] = 4.0 * math.pi * viscosity * a * a
    drag[:, 3] = 2.0 * math.pi * viscosity / (log - 0.5)
    drag[:, 4:] = (4.0 * math.pi * viscosity / (log + 0.5))[:, None]
    return drag


def inertial_wrench(inertia: np.ndarray, eta: np.ndarray, eta_dot: np.ndarray, d_eta=None, d_eta_dot=None,
                    drag: np.ndarray | None = None):
    """The inertial term of (2.8), ``M eta_dot - ad_eta^T M eta`` (k, 6) per unit length, for the diagonal
    inertia ``inertia`` (k, 6); with the derivatives of eta and eta_dot (k, 6, N) also its derivative (k, 6, N)
    (``delta(ad_eta^T p) = M(p) delta eta + ad_eta^T delta p``, :func:`catheter_sim_ros.lie.coad_matrix`).
    ``drag``: the diagonal of :func:`fluid_drag` (k, 6), whose ``C eta`` joins the term (the fluid's wrench moved
    to the inertial side of (2.8))."""
    p = inertia * eta
    w = inertia * eta_dot - (np.swapaxes(ad(eta), -1, -2) @ p[..., None])[..., 0]
    if drag is not None:
        w = w + drag * eta
    if d_eta is None:
        return w, None
    return w, inertia[..., None] * d_eta_dot + _inertial_rate_factor(inertia, eta, drag) @ d_eta


def _inertial_rate_factor(inertia: np.ndarray, eta: np.ndarray, drag: np.ndarray | None) -> np.ndarray:
    """d w / d eta (k, 6, 6) of :func:`inertial_wrench`: ``-M(M eta) - ad_eta^T M + C``."""
    K = -coad_matrix(inertia * eta) - np.swapaxes(ad(eta), -1, -2) * inertia[..., None, :]
    if drag is not None:
        K[..., np.arange(6), np.arange(6)] += drag
    return K
