"""Compiled per-segment kernels of the Lagrangian kinematics and of the blob field (numba).

The NumPy code of :mod:`kinematics` and :mod:`surfaces` is vectorised over segments and blob pairs, but a
catheter has only ~50 segments and ~50 contact nodes, so each of its ~600 array operations per residual
costs its call overhead more than its arithmetic (0.7 ms of a 2 ms Newton iteration on the default scene
went to forward kinematics and 0.8 ms to the wrench Hessian). These kernels compute the same quantities
with explicit loops over segments, 3-vectors and pairs, using the cross-product structure of ``ad`` and
``Ad`` instead of 6x6 products, and leave the k x k Gram products to BLAS.

They are the default when numba imports; :data:`AVAILABLE` is False otherwise and the callers use their
NumPy code, which stays the reference: ``test/test_kernels.py`` checks both against each other to
rounding. No ``fastmath``: the kernels keep IEEE semantics, so a run is bit-for-bit repeatable
(``catheter_log verify``). ``cache=True`` stores the machine code beside the module (or in numba's user
cache where that is read-only); the first use in a fresh install compiles for a few seconds.
"""
from __future__ import annotations

import functools
import math
import time

import numpy as np

try:                                   # numba is an install requirement, but keep a system ROS build working
    from numba import njit
    AVAILABLE = True
except ImportError:                    # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

    def njit(*args, **kwargs):
        def wrap(f):
            return f
        return wrap

__all__ = ["AVAILABLE", "forward_poses", "poses_from_strains", "forward_tangents", "factored_tangents",
           "generalized_force", "wrench_hessian_factors", "blob_field", "contact_law", "peak_search", "ray_march",
           "warm_up"]

_FACTORIALS = np.array([float(math.factorial(j)) for j in range(80)])


@njit(cache=True, nogil=True)
def _ad_apply(u, X, out):
    """out = ad_u X for a twist u (6,) and X (6, c): per column (a, b) -> (w x a, v x a + w x b)."""
    w0, w1, w2, v0, v1, v2 = u[0], u[1], u[2], u[3], u[4], u[5]
    for c in range(X.shape[1]):
        a0, a1, a2, b0, b1, b2 = X[0, c], X[1, c], X[2, c], X[3, c], X[4, c], X[5, c]
        out[0, c] = w1 * a2 - w2 * a1
        out[1, c] = w2 * a0 - w0 * a2
        out[2, c] = w0 * a1 - w1 * a0
        out[3, c] = (v1 * a2 - v2 * a1) + (w1 * b2 - w2 * b1)
        out[4, c] = (v2 * a0 - v0 * a2) + (w2 * b0 - w0 * b2)
        out[5, c] = (v0 * a1 - v1 * a0) + (w0 * b1 - w1 * b0)


@njit(cache=True, nogil=True)
def _coad_apply(wr, Y, out, scale):
    """out = scale * M(wr) Y with ``M(wr) y = ad_y^T wr`` (lie.coad_matrix): :func:`_coad_vector` of the wrench wr
    with each column y of Y."""
    for c in range(Y.shape[1]):
        column = out[:, c]
        _coad_vector(wr, Y[:, c], column)
        for a in range(6):
            column[a] *= scale


@njit(cache=True, nogil=True)
def _rodrigues(theta):
    """sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3 with lie._rodrigues_coefficients' Taylor branch."""
    t2 = theta * theta
    if theta < 1e-3:
        return (1.0 - t2 / 6.0 + t2 * t2 / 120.0, 0.5 - t2 / 24.0 + t2 * t2 / 720.0,
                1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0)
    s, c = math.sin(theta), math.cos(theta)
    return s / theta, (1.0 - c) / (theta * theta), (theta - s) / (theta ** 3)


@njit(cache=True, nogil=True)
def forward_poses(q, Phi_g, xi_o, h, g0, magnus_c):
    """Strains at the Gauss points xi_g (n, 2, 6), Magnus twists Omega (n, 6) and node poses g (n+1, 4, 4)
    of :func:`kinematics.forward` (the two-point Magnus step and the exact SE(3) exponential), and
    ``max(|w| + |v|)`` over the twists (the bound :func:`lie.series_terms` takes)."""
    n = h.shape[0]
    k = q.shape[0]
    xi_g = np.empty((n, 2, 6))
    for i in range(n):
        for p in range(2):
            for a in range(6):
                s = 0.0
                for b in range(k):
                    s += Phi_g[i, p, a, b] * q[b]
                xi_g[i, p, a] = s + xi_o[i, a]
    Omega, g, bound = poses_from_strains(xi_g, h, g0, magnus_c)
    return xi_g, Omega, g, bound


@njit(cache=True, nogil=True)
def poses_from_strains(xi_g, h, g0, magnus_c):
    """:func:`forward_poses` from the strains at the Gauss points (n, 2, 6): ``(Omega, g, bound)``."""
    n = h.shape[0]
    Omega = np.empty((n, 6))
    g = np.zeros((n + 1, 4, 4))
    g[0] = g0
    bound = 0.0
    for i in range(n):
        x1 = xi_g[i, 0]
        x2 = xi_g[i, 1]
        hh = 0.5 * h[i]
        ch = magnus_c * h[i] * h[i]
        # ad_{x1} x2 = (w1 x w2, v1 x w2 + w1 x v2)
        c0 = x1[1] * x2[2] - x1[2] * x2[1]
        c1 = x1[2] * x2[0] - x1[0] * x2[2]
        c2 = x1[0] * x2[1] - x1[1] * x2[0]
        d0 = (x1[4] * x2[2] - x1[5] * x2[1]) + (x1[1] * x2[5] - x1[2] * x2[4])
        d1 = (x1[5] * x2[0] - x1[3] * x2[2]) + (x1[2] * x2[3] - x1[0] * x2[5])
        d2 = (x1[3] * x2[1] - x1[4] * x2[0]) + (x1[0] * x2[4] - x1[1] * x2[3])
        O = Omega[i]
        O[0] = hh * (x1[0] + x2[0]) + ch * c0
        O[1] = hh * (x1[1] + x2[1]) + ch * c1
        O[2] = hh * (x1[2] + x2[2]) + ch * c2
        O[3] = hh * (x1[3] + x2[3]) + ch * d0
        O[4] = hh * (x1[4] + x2[4]) + ch * d1
        O[5] = hh * (x1[5] + x2[5]) + ch * d2
        # E = exp(Omega^): R = I + a W + b W^2, p = (I + b W + c W^2) v, W^2 = w w^T - t^2 I
        w0, w1, w2 = O[0], O[1], O[2]
        t2 = w0 * w0 + w1 * w1 + w2 * w2
        bound = max(bound, math.sqrt(t2) + math.sqrt(O[3] * O[3] + O[4] * O[4] + O[5] * O[5]))
        ca, cb, cc = _rodrigues(math.sqrt(t2))
        E = np.empty((3, 3))
        W = ((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0))
        ww = (w0, w1, w2)
        for r in range(3):
            for c in range(3):
                W2 = ww[r] * ww[c] - (t2 if r == c else 0.0)
                E[r, c] = (1.0 if r == c else 0.0) + ca * W[r][c] + cb * W2
        v = (O[3], O[4], O[5])
        wv = ww[0] * v[0] + ww[1] * v[1] + ww[2] * v[2]
        wxv = (w1 * v[2] - w2 * v[1], w2 * v[0] - w0 * v[2], w0 * v[1] - w1 * v[0])
        pe = np.empty(3)
        for r in range(3):
            pe[r] = v[r] + cb * wxv[r] + cc * (ww[r] * wv - t2 * v[r])
        # g_{i+1} = g_i E_i
        Rg = g[i, :3, :3]
        for r in range(3):
            for c in range(3):
                g[i + 1, r, c] = Rg[r, 0] * E[0, c] + Rg[r, 1] * E[1, c] + Rg[r, 2] * E[2, c]
            g[i + 1, r, 3] = g[i, r, 3] + Rg[r, 0] * pe[0] + Rg[r, 1] * pe[1] + Rg[r, 2] * pe[2]
        g[i + 1, 3, 3] = 1.0
    return Omega, g, bound


@njit(cache=True, nogil=True)
def _dexp_horner(u, terms, out, tmp6):
    """out = dexp_u (6, 6) by Horner's rule on the series with ``terms`` terms (lie.dexp_series); tmp6 (6, 6)
    scratch."""
    out[:, :] = 0.0
    for a in range(6):
        out[a, a] = 1.0 / _FACTORIALS[terms + 1]
    for j in range(terms - 1, -1, -1):
        _ad_apply(u, out, tmp6)
        out[:, :] = tmp6
        for a in range(6):
            out[a, a] += 1.0 / _FACTORIALS[j + 1]


@njit(cache=True, nogil=True)
def _Ad_apply(g, X, out):
    """out = Ad_g X = [R X_top; r x (R X_top) + R X_bot] for a pose g (4, 4) and X (6, c)."""
    R = g[:3, :3]
    r0, r1, r2 = g[0, 3], g[1, 3], g[2, 3]
    for b in range(X.shape[1]):
        t0 = R[0, 0] * X[0, b] + R[0, 1] * X[1, b] + R[0, 2] * X[2, b]
        t1 = R[1, 0] * X[0, b] + R[1, 1] * X[1, b] + R[1, 2] * X[2, b]
        t2 = R[2, 0] * X[0, b] + R[2, 1] * X[1, b] + R[2, 2] * X[2, b]
        out[0, b], out[1, b], out[2, b] = t0, t1, t2
        out[3, b] = (r1 * t2 - r2 * t1) + R[0, 0] * X[3, b] + R[0, 1] * X[4, b] + R[0, 2] * X[5, b]
        out[4, b] = (r2 * t0 - r0 * t2) + R[1, 0] * X[3, b] + R[1, 1] * X[4, b] + R[1, 2] * X[5, b]
        out[5, b] = (r0 * t1 - r1 * t0) + R[2, 0] * X[3, b] + R[2, 1] * X[4, b] + R[2, 2] * X[5, b]


@njit(cache=True, nogil=True)
def _matmul6(M, X, out):
    """out = M X for M (6, 6) and X (6, c), summed in the order of the loops it replaces (bit-for-bit runs)."""
    for a in range(6):
        for b in range(X.shape[1]):
            s = 0.0
            for c in range(6):
                s += M[a, c] * X[c, b]
            out[a, b] = s


@njit(cache=True, nogil=True)
def forward_tangents(Omega, xi_g, Phi_g, h, g, terms, magnus_c):
    """dexp S (n, 6, 6) by Horner's rule on the series with ``terms`` terms (lie.dexp_series), dOmega/dq
    B (n, 6, k), the spatial increments C_i = Ad_{g_i} S_i B_i (n, 6, k) and their cumulative sums J
    (n+1, 6, k) of :func:`kinematics.forward`."""
    n = h.shape[0]
    k = Phi_g.shape[3]
    S = np.empty((n, 6, 6))
    B = np.empty((n, 6, k))
    C = np.empty((n, 6, k))
    J = np.zeros((n + 1, 6, k))
    tmp6 = np.empty((6, 6))
    tmpk = np.empty((6, k))
    SB = np.empty((6, k))
    for i in range(n):
        Si = S[i]
        _dexp_horner(Omega[i], terms, Si, tmp6)
        # B = h/2 (Phi1 + Phi2) + c h^2 (ad_{x1} Phi2 - ad_{x2} Phi1)
        Bi = B[i]
        ch = magnus_c * h[i] * h[i]
        _ad_apply(xi_g[i, 0], Phi_g[i, 1], Bi)
        _ad_apply(xi_g[i, 1], Phi_g[i, 0], tmpk)
        hh = 0.5 * h[i]
        for a in range(6):
            for b in range(k):
                Bi[a, b] = hh * (Phi_g[i, 0, a, b] + Phi_g[i, 1, a, b]) + ch * (Bi[a, b] - tmpk[a, b])
        # C = Ad_g (S B)
        _matmul6(Si, Bi, SB)
        Ci = C[i]
        _Ad_apply(g[i], SB, Ci)
        for a in range(6):
            for b in range(k):
                J[i + 1, a, b] = J[i, a, b] + Ci[a, b]
    return S, B, C, J


@njit(cache=True, nogil=True)
def factored_tangents(Omega, xi_g, P, w, h, g, terms, magnus_c):
    """dexp S (n, 6, 6) and the spatial Jacobians J (n+1, 6, 6 K) of :func:`forward_tangents` for a strain basis
    kept factored (``kinematics.Grid.strain_shapes``): unknown ``j * 6 + c`` drives strain c by ``P[i, p, j] *
    w[i, c]``, so the increment's column is ``w_c (h/2 (P_0j + P_1j) A_c + c h^2 (P_1j (A ad_x1)_c - P_0j (A
    ad_x2)_c))`` with ``A = Ad_g S``: three 6 x 6 factors per segment instead of products with the dense basis."""
    n = h.shape[0]
    K = P.shape[2]
    S = np.empty((n, 6, 6))
    J = np.zeros((n + 1, 6, 6 * K))
    tmp6 = np.empty((6, 6))
    SI = np.empty((6, 6))
    A = np.empty((6, 6))
    A1 = np.empty((6, 6))
    A2 = np.empty((6, 6))
    eye = np.eye(6)
    for i in range(n):
        Si = S[i]
        _dexp_horner(Omega[i], terms, Si, tmp6)
        _Ad_apply(g[i], Si, A)                                # A = Ad_g S
        _ad_apply(xi_g[i, 0], eye, SI)                        # A1 = A ad_x1, A2 = A ad_x2
        _matmul6(A, SI, A1)
        _ad_apply(xi_g[i, 1], eye, SI)
        _matmul6(A, SI, A2)
        hh = 0.5 * h[i]
        ch = magnus_c * h[i] * h[i]
        for a in range(6):
            prev, row = J[i, a], J[i + 1, a]
            for k in range(K):
                p0, p1 = P[i, 0, k], P[i, 1, k]
                f0, f1, f2 = hh * (p0 + p1), ch * p1, ch * p0
                for c in range(6):
                    row[6 * k + c] = prev[6 * k + c] + w[i, c] * (f0 * A[a, c] + f1 * A1[a, c] - f2 * A2[a, c])
    return S, J


@njit(cache=True, nogil=True)
def _body_wrench(g, w, out):
    """out = Ad_g^T w = (R^T (m - r x f), R^T f) for a pose g (4, 4) and a spatial wrench w = (m, f)."""
    r0, r1, r2 = g[0, 3], g[1, 3], g[2, 3]
    m0, m1, m2, f0, f1, f2 = w[0], w[1], w[2], w[3], w[4], w[5]
    e0 = m0 - (r1 * f2 - r2 * f1)
    e1 = m1 - (r2 * f0 - r0 * f2)
    e2 = m2 - (r0 * f1 - r1 * f0)
    for a in range(3):
        out[a] = g[0, a] * e0 + g[1, a] * e1 + g[2, a] * e2
        out[3 + a] = g[0, a] * f0 + g[1, a] * f1 + g[2, a] * f2


@njit(cache=True, nogil=True)
def generalized_force(W, g, Omega, xi_g, Phi_g, h, terms, magnus_c):
    """``sum_i C_i^T W_i`` (k,) = ``sum_i B_i^T V_i`` with ``V_i = dexp_i^T Ad_{g_i}^T W_i`` (Horner's rule on
    6-vectors with the series' ``terms``) and ``B_i^T V = Phi1^T (h/2 V - c h^2 ad_{x2}^T V) + Phi2^T (h/2 V +
    c h^2 ad_{x1}^T V)``: the generalised force without forming dexp, B or C."""
    n = h.shape[0]
    k = Phi_g.shape[3]
    out = np.zeros(k)
    L0 = np.empty(6)
    V = np.empty(6)
    nxt = np.empty(6)
    a1 = np.empty(6)
    a2 = np.empty(6)
    for i in range(n):
        _body_wrench(g[i], W[i], L0)
        # V = sum_j (ad_Omega^T)^j L0 / (j+1)!  (dexp^T L0), by Horner
        u = Omega[i]
        for a in range(6):
            V[a] = L0[a] / _FACTORIALS[terms + 1]
        for j in range(terms - 1, -1, -1):
            _coad_vector(V, u, nxt)
            for a in range(6):
                V[a] = L0[a] / _FACTORIALS[j + 1] + nxt[a]
        _coad_vector(V, xi_g[i, 0], a1)
        _coad_vector(V, xi_g[i, 1], a2)
        hh = 0.5 * h[i]
        ch = magnus_c * h[i] * h[i]
        for a in range(6):
            c1 = hh * V[a] - ch * a2[a]
            c2 = hh * V[a] + ch * a1[a]
            for b in range(k):
                out[b] += Phi_g[i, 0, a, b] * c1 + Phi_g[i, 1, a, b] * c2
    return out


@njit(cache=True, nogil=True)
def _coad_vector(y, u, out):
    """out = ad_u^T y = (m x a + f x b, f x a) for a twist u = (a, b) and a wrench y = (m, f)."""
    out[0] = (y[1] * u[2] - y[2] * u[1]) + (y[4] * u[5] - y[5] * u[4])
    out[1] = (y[2] * u[0] - y[0] * u[2]) + (y[5] * u[3] - y[3] * u[5])
    out[2] = (y[0] * u[1] - y[1] * u[0]) + (y[3] * u[4] - y[4] * u[3])
    out[3] = y[4] * u[2] - y[5] * u[1]
    out[4] = y[5] * u[0] - y[3] * u[2]
    out[5] = y[3] * u[1] - y[4] * u[0]


@njit(cache=True, nogil=True)
def _add_hat(M, r0, c0, v0, v1, v2):
    """M[r0:r0+3, c0:c0+3] += hat(v)."""
    M[r0, c0 + 1] -= v2
    M[r0, c0 + 2] += v1
    M[r0 + 1, c0] += v2
    M[r0 + 1, c0 + 2] -= v0
    M[r0 + 2, c0] -= v1
    M[r0 + 2, c0 + 1] += v0


@njit(cache=True, nogil=True)
def wrench_hessian_factors(W, C, g, Omega, S, B, Phi_g, h, hankel, terms, magnus_c):
    """The stacks whose Gram products make :func:`kinematics.transmitted_wrench_hessian`:

        T = -A1^T J[:-1] - A2^T B + M3 + M3^T,   M3 = A3^T Phi2

    with A1_i = M(W_i) C_i (variation of Ad), A2_i = (sum_r M(Lbar_r) ad_Omega^r) B_i (variation of dexp,
    through the series with the Hankel coefficients) and A3_i = c h_i^2 M(S_i^T L0_i) Phi1_i (Magnus term);
    each (n, 6, k)."""
    n = h.shape[0]
    k = B.shape[2]
    A1 = np.empty((n, 6, k))
    A2 = np.empty((n, 6, k))
    A3 = np.empty((n, 6, k))
    Lp = np.empty((terms, 6))
    Lbar = np.empty((terms, 6))
    Mtot = np.empty((6, 6))
    nxt = np.empty((6, 6))
    V = np.empty(6)
    for i in range(n):
        _coad_apply(W[i], C[i], A1[i], 1.0)
        _body_wrench(g[i], W[i], Lp[0])
        # Lp[p] = ad_Omega^T Lp[p-1]
        u = Omega[i]
        for p in range(1, terms):
            _coad_vector(Lp[p - 1], u, Lp[p])
        for r in range(terms):
            for a in range(6):
                s = 0.0
                for p in range(terms):
                    s += hankel[r, p] * Lp[p, a]
                Lbar[r, a] = s
        # Mtot = Gam[K-1]; Mtot = Gam[r] + Mtot ad_Omega, with Gam[r] = M(Lbar[r]) = [[m^, f^], [f^, 0]].
        # A row x of X times ad_Omega is (ad_Omega^T x)^T.
        Mtot[:, :] = 0.0
        for r in range(terms - 1, -1, -1):
            if r < terms - 1:
                for a in range(6):
                    _coad_vector(Mtot[a], u, nxt[a])
                Mtot[:, :] = nxt
            _add_hat(Mtot, 0, 0, Lbar[r, 0], Lbar[r, 1], Lbar[r, 2])
            _add_hat(Mtot, 0, 3, Lbar[r, 3], Lbar[r, 4], Lbar[r, 5])
            _add_hat(Mtot, 3, 0, Lbar[r, 3], Lbar[r, 4], Lbar[r, 5])
        Bi = B[i]
        for a in range(6):
            for b in range(k):
                s = 0.0
                for c in range(6):
                    s += Mtot[a, c] * Bi[c, b]
                A2[i, a, b] = s
        # V = S^T L0; A3 = c h^2 M(V) Phi1
        for a in range(6):
            s = 0.0
            for c in range(6):
                s += S[i, c, a] * Lp[0, c]
            V[a] = s
        _coad_apply(V, Phi_g[i, 0], A3[i], magnus_c * h[i] * h[i])
    return A1, A2, A3


@njit(cache=True, nogil=True)
def _blob_term(r2, rho, taper2, cutoff2):
    """One blob's term g(t) = rho Psi(t / rho^2) w(t) of zeta at t = r^2 < cut-off, and its first three
    t-derivatives, with the C2 smootherstep window w that takes it from 1 at the taper start to 0 at the
    cut-off."""
    inv = 1.0 / (r2 / (rho * rho) + 5.0)
    inv2 = inv * inv
    f = rho * (25.0 * inv2)
    g1 = (-50.0 * inv2 * inv) / rho
    g2 = (150.0 * inv2 * inv2) / (rho * rho * rho)
    g3 = (-600.0 * inv2 * inv2 * inv) / (rho * rho * rho * rho * rho)
    if r2 > taper2:
        span = cutoff2 - taper2
        s = min(max((r2 - taper2) / span, 0.0), 1.0)
        w = 1.0 - s * s * s * (s * (6.0 * s - 15.0) + 10.0)
        dw = -30.0 * s * s * (s - 1.0) ** 2 / span
        d2w = -60.0 * s * (s - 1.0) * (2.0 * s - 1.0) / (span * span)
        d3w = -60.0 * (6.0 * s * s - 6.0 * s + 1.0) / (span * span * span)
        g3 = g3 * w + 3.0 * g2 * dw + 3.0 * g1 * d2w + f * d3w
        g2 = g2 * w + 2.0 * g1 * dw + f * d2w
        g1 = g1 * w + f * dw
        f = f * w
    return f, g1, g2, g3


@njit(cache=True, nogil=True)
def blob_field(points, pi, bj, centers, widths, taper2, cutoff2, threshold):
    """zeta (M,), grad zeta (M, 3) and the Hessian (M, 3, 3) of the culled blob field over the candidate
    pairs (pi, bj), sorted by point (:meth:`surfaces.BlobSurface.evaluate`): pairs beyond their blob's
    cut-off are skipped, terms beyond its taper start are windowed (C2 smootherstep in r^2)."""
    M = points.shape[0]
    zeta = np.full(M, threshold)
    grad = np.zeros((M, 3))
    H = np.zeros((M, 3, 3))
    for t in range(pi.shape[0]):
        i = pi[t]
        j = bj[t]
        d0 = points[i, 0] - centers[j, 0]
        d1 = points[i, 1] - centers[j, 1]
        d2 = points[i, 2] - centers[j, 2]
        r2 = d0 * d0 + d1 * d1 + d2 * d2
        if not (r2 < cutoff2[j]):
            continue
        f, g1, g2, _ = _blob_term(r2, widths[j], taper2[j], cutoff2[j])
        c1 = 2.0 * g1
        c2 = 4.0 * g2
        zeta[i] -= f
        grad[i, 0] -= c1 * d0
        grad[i, 1] -= c1 * d1
        grad[i, 2] -= c1 * d2
        dd = (d0, d1, d2)
        for r in range(3):
            for c in range(3):
                H[i, r, c] -= c2 * dd[r] * dd[c]
            H[i, r, r] -= c1
    return zeta, grad, H


@njit(cache=True, nogil=True)
def _mm3(A, B, out):
    """out = A @ B for 3x3 arrays (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True, nogil=True)
def _hat_into(v, out):
    out[0, 0] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 1] = 0.0
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]
    out[2, 2] = 0.0


@njit(cache=True, nogil=True)
def contact_law(r, zeta, grad, hessian, offset, ray_gap, ray_grad, ray_use, stiffness, activation, friction,
                slip_length, law, anchors, ARt, lever, use_friction, twist, derivatives):
    """The penalty and friction law of :func:`contact.contact_response` at M nodes, node by node: returns force,
    moment, gap (M,), D = d force/d r, D_rot, M_r, M_rot (M, 3, 3) and dgap/dr (M, 3); the derivative arrays are
    zeros when not asked for (the caller returns None for them). ``anchors``, ``ARt`` (A R^T) and ``lever`` are
    read only with ``use_friction`` / ``twist``; ``law`` is 0 for SiLU (5.16), 1 for softplus. Where ``ray_use``
    (M,) is set the distance is the thesis' (4.32)-(4.34), ``ray_gap`` (M,) m, landed where zeta has the gradient
    ``ray_grad`` (M, 3) (:func:`contact.ray_gradient`), instead of the Taubin estimate (5.14)."""
    M = r.shape[0]
    force = np.zeros((M, 3))
    moment = np.zeros((M, 3))
    gap = np.empty(M)
    nd = M if derivatives else 0
    D = np.zeros((nd, 3, 3))
    D_rot = np.zeros((nd if twist else 0, 3, 3))
    M_r = np.zeros((nd if twist else 0, 3, 3))
    M_rot = np.zeros((nd if twist else 0, 3, 3))
    dgap = np.zeros((nd, 3))
    lam, z, mu, eps = stiffness, activation, friction, slip_length
    w = np.empty(3)
    u = np.empty(3)
    t = np.empty(3)
    delta = np.empty(3)
    fr = np.empty(3)
    Hn = np.empty((3, 3))
    dw = np.empty((3, 3))
    P = np.empty((3, 3))
    ddelta = np.empty((3, 3))
    du = np.empty((3, 3))
    dT = np.empty((3, 3))
    tmp = np.empty((3, 3))
    tmp2 = np.empty((3, 3))
    hw = np.empty((3, 3))
    hf = np.empty((3, 3))
    Df = np.empty((3, 3))
    dphi = np.empty(3)
    dwd = np.empty(3)
    for m in range(M):
        gn = max(math.sqrt(grad[m, 0] ** 2 + grad[m, 1] ** 2 + grad[m, 2] ** 2), 1e-300)
        for i in range(3):
            w[i] = -grad[m, i] / gn
        taubin = zeta[m] / gn
        ray = ray_use[m]
        phi = (ray_gap[m] if ray else taubin) + offset[m]
        gap[m] = phi
        x = z * phi                                      # the logistic, stable
        if x >= 0.0:
            sig = 1.0 / (1.0 + math.exp(-x))
        else:
            ex = math.exp(x)
            sig = ex / (1.0 + ex)
        if law == 1:                                     # softplus
            a = (max(x, 0.0) + math.log1p(math.exp(-abs(x)))) / z
            da = sig
            shift = math.log(2.0) / z
        else:                                            # SiLU (5.16)
            a = phi * sig
            da = sig + z * phi * sig * (1.0 - sig)
            shift = 0.0
        for i in range(3):
            force[m, i] = lam * a * w[i]
        pressing = phi > 0.0                             # friction only on the wall, from 0 there
        a_plus = a - shift if pressing else 0.0
        rho = 0.0
        ratio = 0.0
        dratio = 0.0
        wd = 0.0
        if use_friction:
            for i in range(3):
                delta[i] = r[m, i] - anchors[m, i]
            if twist:
                for i in range(3):
                    delta[i] -= lever[m] * (w[i] - (ARt[m, i, 0] * w[0] + ARt[m, i, 1] * w[1] + ARt[m, i, 2] * w[2]))
            wd = w[0] * delta[0] + w[1] * delta[1] + w[2] * delta[2]
            for i in range(3):
                u[i] = delta[i] - wd * w[i]
            rho = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
            if rho < eps:
                ratio = 2.0 / eps - rho / (eps * eps)
                dratio = -1.0 / (eps * eps)
            else:
                ratio = 1.0 / rho
                dratio = -1.0 / (rho * rho)
            for i in range(3):
                t[i] = ratio * u[i]
                fr[i] = -(mu * lam) * a_plus * t[i]
                force[m, i] += fr[i]
            if twist:
                moment[m, 0] = -lever[m] * (w[1] * fr[2] - w[2] * fr[1])
                moment[m, 1] = -lever[m] * (w[2] * fr[0] - w[0] * fr[2])
                moment[m, 2] = -lever[m] * (w[0] * fr[1] - w[1] * fr[0])
        if not derivatives:
            continue
        for i in range(3):
            for j in range(3):
                Hn[i, j] = hessian[m, i, j] / gn
        for i in range(3):                               # (5.31): dw = (w w^T - I) Hn
            for j in range(3):
                P[i, j] = w[i] * w[j] - (1.0 if i == j else 0.0)
        _mm3(P, Hn, dw)
        if ray:                                          # zeta(r + o w(r)) = 0, differentiated
            o = ray_gap[m]
            gw = ray_grad[m, 0] * w[0] + ray_grad[m, 1] * w[1] + ray_grad[m, 2] * w[2]
            for j in range(3):
                dphi[j] = -(ray_grad[m, j] + o * (ray_grad[m, 0] * dw[0, j] + ray_grad[m, 1] * dw[1, j]
                                                  + ray_grad[m, 2] * dw[2, j])) / gw
                dgap[m, j] = dphi[j]
        else:
            for i in range(3):                           # (5.30)
                dphi[i] = taubin * (Hn[i, 0] * w[0] + Hn[i, 1] * w[1] + Hn[i, 2] * w[2]) - w[i]
                dgap[m, i] = dphi[i]
        for i in range(3):
            for j in range(3):
                D[m, i, j] = lam * (da * w[i] * dphi[j] + a * dw[i, j])
        if not use_friction:
            continue
        for i in range(3):
            for j in range(3):
                P[i, j] = (1.0 if i == j else 0.0) - w[i] * w[j]
        if twist:
            for i in range(3):
                for j in range(3):
                    tmp[i, j] = (1.0 if i == j else 0.0) - ARt[m, i, j]
            _mm3(tmp, dw, tmp2)
            for i in range(3):
                for j in range(3):
                    ddelta[i, j] = (1.0 if i == j else 0.0) - lever[m] * tmp2[i, j]
        else:
            for i in range(3):
                for j in range(3):
                    ddelta[i, j] = 1.0 if i == j else 0.0
        _mm3(P, ddelta, du)
        for j in range(3):
            dwd[j] = dw[0, j] * delta[0] + dw[1, j] * delta[1] + dw[2, j] * delta[2]
        for i in range(3):
            for j in range(3):
                du[i, j] -= wd * dw[i, j] + w[i] * dwd[j]
        rinv = 1.0 / max(rho, 1e-300)
        for i in range(3):
            for j in range(3):
                dT[i, j] = (ratio if i == j else 0.0) + dratio * u[i] * u[j] * rinv
        da_plus = da if pressing else 0.0
        _mm3(dT, du, tmp)
        for i in range(3):
            for j in range(3):
                Df[i, j] = -(mu * lam) * (da_plus * t[i] * dphi[j] + a_plus * tmp[i, j])
                D[m, i, j] += Df[i, j]
        if twist:
            _hat_into(w, hw)
            for i in range(3):                           # du_rot = P (lever A R^T hat(w))
                for j in range(3):
                    tmp[i, j] = lever[m] * (ARt[m, i, 0] * hw[0, j] + ARt[m, i, 1] * hw[1, j] + ARt[m, i, 2] * hw[2, j])
            _mm3(P, tmp, tmp2)
            _mm3(dT, tmp2, tmp)
            for i in range(3):
                for j in range(3):
                    D_rot[m, i, j] = -(mu * lam) * a_plus * tmp[i, j]
            _hat_into(fr, hf)
            _mm3(hw, Df, tmp)
            _mm3(hf, dw, tmp2)
            for i in range(3):
                for j in range(3):
                    M_r[m, i, j] = -lever[m] * tmp[i, j] + lever[m] * tmp2[i, j]
            _mm3(hw, D_rot[m], tmp)
            for i in range(3):
                for j in range(3):
                    M_rot[m, i, j] = -lever[m] * tmp[i, j]
    return force, moment, gap, D, D_rot, M_r, M_rot, dgap


@njit(cache=True, nogil=True)
def _hermite_point(ends, s, L, sigma, p, ps, pss):
    """The cubic Hermite curve of segment s and its first two sigma derivatives at ``sigma`` (into p, ps, pss)."""
    s1 = sigma
    s2 = s1 * s1
    s3 = s2 * s1
    c0 = (2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s1) * L, 3 * s2 - 2 * s3, (s3 - s2) * L)
    c1 = (6 * s2 - 6 * s1, (3 * s2 - 4 * s1 + 1) * L, 6 * s1 - 6 * s2, (3 * s2 - 2 * s1) * L)
    c2 = (12 * s1 - 6, (6 * s1 - 4) * L, 6 - 12 * s1, (6 * s1 - 2) * L)
    for i in range(3):
        p[i] = c0[0] * ends[s, 0, i] + c0[1] * ends[s, 1, i] + c0[2] * ends[s, 2, i] + c0[3] * ends[s, 3, i]
        ps[i] = c1[0] * ends[s, 0, i] + c1[1] * ends[s, 1, i] + c1[2] * ends[s, 2, i] + c1[3] * ends[s, 3, i]
        pss[i] = c2[0] * ends[s, 0, i] + c2[1] * ends[s, 1, i] + c2[2] * ends[s, 2, i] + c2[3] * ends[s, 3, i]


@njit(cache=True, nogil=True)
def _field3(p, lo, hi, bj, centers, widths, taper2, cutoff2, threshold, grad, H, T, third):
    """zeta at p, its gradient, Hessian and (``third``) third derivatives over the blobs bj[lo:hi] (into grad,
    H, T), with the cut-off window of :func:`blob_field`; returns zeta."""
    zeta = threshold
    grad[:] = 0.0
    H[:, :] = 0.0
    if third:
        T[:, :, :] = 0.0
    for t in range(lo, hi):
        j = bj[t]
        d0 = p[0] - centers[j, 0]
        d1 = p[1] - centers[j, 1]
        d2 = p[2] - centers[j, 2]
        r2 = d0 * d0 + d1 * d1 + d2 * d2
        if not (r2 < cutoff2[j]):
            continue
        f, g1, g2, g3 = _blob_term(r2, widths[j], taper2[j], cutoff2[j])
        dd = (d0, d1, d2)
        zeta -= f
        for i in range(3):
            grad[i] -= 2.0 * g1 * dd[i]
            H[i, i] -= 2.0 * g1
            for k in range(3):
                H[i, k] -= 4.0 * g2 * dd[i] * dd[k]
        if third:
            for i in range(3):
                for k in range(3):
                    for m in range(3):
                        T[i, k, m] -= 8.0 * g3 * dd[i] * dd[k] * dd[m]
                    # 4 g2 (delta_ik d_m + delta_im d_k + delta_km d_i)
                    T[i, i, k] -= 4.0 * g2 * dd[k]
                    T[i, k, i] -= 4.0 * g2 * dd[k]
                    T[k, i, i] -= 4.0 * g2 * dd[k]
    return zeta


@njit(cache=True, nogil=True)
def ray_march(points, w, offset0, ptr, bj, centers, widths, taper2, cutoff2, threshold, floor, reach, iterations,
              converged):
    """Newton on the offset o of (4.33), ``zeta(r + o w) = 0``, point by point from ``offset0`` (k,) over the blobs
    ``bj[ptr[i]:ptr[i+1]]`` of each point (:func:`surfaces.ray_landing`, whose NumPy loop is its reference):
    returns the offsets (k,), zeta (k,) and grad zeta (k, 3) at the last point tried, and where a point in the lumen
    stopped below its ``floor`` (k,) with its ray still in the lumen, or left ``reach`` on the lumen side (zeta NaN
    there, as wherever |o| left ``reach``). Stops a point once |zeta| <= ``converged`` S or after ``iterations``
    steps. One-sided, as the reference: a step that points away from the root's side is a Taubin step instead, and
    once the ray has crossed the wall a step that leaves the bracket is a bisection."""
    k = points.shape[0]
    o = offset0.copy()
    end = np.empty(k)
    grad = np.zeros((k, 3))
    below = np.zeros(k, dtype=np.bool_)
    p = np.empty(3)
    g = np.empty(3)
    H = np.empty((3, 3))            # scratch: the Hessian _field3 also sums (the march needs zeta and its gradient)
    T = np.empty((3, 3, 3))
    for i in range(k):
        oi = o[i]
        inside = offset0[i] < 0.0                      # the start, the Taubin estimate, has zeta's sign
        near, far = 0.0, np.nan                        # the bracket, as in the reference
        for it in range(iterations + 1):
            if abs(oi) > reach:
                end[i] = np.nan
                below[i] = inside and oi < 0.0 and floor[i] > -np.inf
                break
            for c in range(3):
                p[c] = points[i, c] + oi * w[i, c]
            zeta = _field3(p, ptr[i], ptr[i + 1], bj, centers, widths, taper2, cutoff2, threshold, g, H, T, False)
            end[i] = zeta
            for c in range(3):
                grad[i, c] = g[c]
            if (zeta < 0.0) == inside:
                near = oi
            else:
                far = oi
            if it == iterations:
                break
            slope = g[0] * w[i, 0] + g[1] * w[i, 1] + g[2] * w[i, 2]                 # (4.34)
            newton = abs(slope) > 1e-300
            if not (abs(zeta) > converged * threshold and (newton or not math.isnan(far))):
                break
            if inside and oi < floor[i] and zeta < 0.0:  # still in the lumen below the floor
                below[i] = True
                end[i] = np.nan
                break
            delta = -zeta / slope if newton else np.inf   # flat: the bracket below bisects
            if (delta > 0.0) != (zeta > 0.0):            # one-sided: a Taubin step from the projection instead
                delta = zeta / max(math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]), 1e-300)
            proposed = oi + delta
            if not math.isnan(far) and not (min(near, far) < proposed < max(near, far)):
                proposed = 0.5 * (near + far)        # the ray has crossed the wall: bisect the bracket
            oi = proposed
        o[i] = oi
    return o, end, grad, below


@njit(cache=True, nogil=True)
def peak_search(ends, length, dr, radius0, sigma0, ptr, bj, centers, widths, taper2, cutoff2, threshold, tol,
                max_iterations, screen):
    """Newton for the deepest point of each segment between contact nodes (:func:`contact.segment_peaks`, whose
    NumPy loop is its reference): on the cubic Hermite curve of ``ends`` (S, 4, 3) from ``sigma0``, ``g = d gap /
    d sigma = 0`` with the Taubin gap's Hessian (the field to third order over the blobs ``bj[ptr[s]:ptr[s+1]]``).
    Returns per segment: status 1 converged, 0 dropped (left the segment, not concave, or screened off the wall
    below ``screen``); sigma after the last step; the gap's gradient and Hessian and g_sigma one step back; the
    curve's point and d/d sigma at sigma, and the field there (zeta, gradient, Hessian)."""
    S = ends.shape[0]
    status = np.zeros(S, dtype=np.int8)
    sigma_out = np.zeros(S)
    slope_out = np.zeros((S, 3))
    hess_out = np.zeros((S, 3, 3))
    gs_out = np.zeros(S)
    point_out = np.zeros((S, 3))
    tangent_out = np.zeros((S, 3))
    zeta_out = np.zeros(S)
    grad_out = np.zeros((S, 3))
    H_out = np.zeros((S, 3, 3))
    p = np.zeros(3)
    ps = np.zeros(3)
    pss = np.zeros(3)
    grad = np.zeros(3)
    H = np.zeros((3, 3))
    T = np.zeros((3, 3, 3))
    Ht = np.zeros((3, 3))
    slope = np.zeros(3)
    Hg = np.zeros(3)
    for s in range(S):
        L = length[s]
        sigma = sigma0[s]
        for _ in range(max_iterations):
            _hermite_point(ends, s, L, sigma, p, ps, pss)
            zeta = _field3(p, ptr[s], ptr[s + 1], bj, centers, widths, taper2, cutoff2, threshold, grad, H, T, True)
            n2 = grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2]
            n = math.sqrt(n2)
            for i in range(3):
                Hg[i] = H[i, 0] * grad[0] + H[i, 1] * grad[1] + H[i, 2] * grad[2]
            for i in range(3):
                slope[i] = grad[i] / n - zeta * Hg[i] / (n2 * n)
            for i in range(3):
                for k in range(3):
                    Tg = T[i, k, 0] * grad[0] + T[i, k, 1] * grad[1] + T[i, k, 2] * grad[2]
                    HH = H[i, 0] * H[0, k] + H[i, 1] * H[1, k] + H[i, 2] * H[2, k]
                    Ht[i, k] = (H[i, k] / n - (grad[i] * Hg[k] + Hg[i] * grad[k]) / (n2 * n)
                                - zeta * (Tg + HH) / (n2 * n) + 3.0 * zeta * Hg[i] * Hg[k] / (n2 * n2 * n))
            g = dr[s]
            gs = 0.0
            for i in range(3):
                g += slope[i] * ps[i]
                gs += slope[i] * pss[i]
                for k in range(3):
                    gs += ps[i] * Ht[i, k] * ps[k]
            if not (gs < 0.0):
                break
            step = -g / gs
            gap = zeta / n + radius0[s] + sigma * dr[s]
            if gap + 0.5 * g * step < screen:
                break
            sigma = sigma + step
            if abs(step) <= tol:
                status[s] = 1
                sigma_out[s] = sigma
                slope_out[s, :] = slope
                hess_out[s, :, :] = Ht
                gs_out[s] = gs
                _hermite_point(ends, s, L, sigma, p, ps, pss)
                zeta_out[s] = _field3(p, ptr[s], ptr[s + 1], bj, centers, widths, taper2, cutoff2, threshold, grad,
                                      H, T, False)
                point_out[s, :] = p
                tangent_out[s, :] = ps
                grad_out[s, :] = grad
                H_out[s, :, :] = H
                break
            if not (0.0 < sigma < 1.0):
                break
    return status, sigma_out, slope_out, hess_out, gs_out, point_out, tangent_out, zeta_out, grad_out, H_out


@functools.cache
def warm_up() -> float:
    """Compile (first use of an install, ~30 s) or load from numba's cache (~1 s) every kernel, with the
    argument types the solvers pass, so that no tick pays for it: a kernel is otherwise loaded at its first
    call, which on the demo fell on a tick in the middle of the run (30 ms). Once per process; returns the
    seconds it took."""
    if not AVAILABLE:
        return 0.0
    start = time.perf_counter()
    n, k = 2, 3
    q = np.zeros(k)
    Phi_g = np.zeros((n, 2, 6, k))
    h = np.full(n, 1e-3)
    xi_g, Omega, g, _ = forward_poses(q, Phi_g, np.zeros((n, 6)), h, np.eye(4), 0.1)
    poses_from_strains(xi_g, h, np.eye(4), 0.1)
    factored_tangents(Omega, xi_g, np.zeros((n, 2, 1)), np.ones((n, 6)), h, g, 2, 0.1)
    S, B, C, J = forward_tangents(Omega, xi_g, Phi_g, h, g, 2, 0.1)
    hankel = np.zeros((2, 2))
    hankel.setflags(write=False)             # kinematics caches the coefficients read-only
    wrench_hessian_factors(np.zeros((n, 6)), C, g, Omega, S, B, Phi_g, h, hankel, 2, 0.1)
    generalized_force(np.zeros((n, 6)), g, Omega, xi_g, Phi_g, h, 2, 0.1)
    index = np.zeros(1, dtype=np.intp)
    blob_field(np.zeros((1, 3)), index, index, np.zeros((1, 3)), np.ones(1), np.ones(1), np.ones(1), 1.0)
    one, frames = np.ones((1, 3)), np.ones((1, 3, 3))
    contact_law(one, np.ones(1), one, frames, np.ones(1), np.ones(1), one, np.ones(1, dtype=np.bool_), 1.0, 1.0, 0.1,
                1.0, 0, one, frames, np.ones(1), True, True, True)
    ray_march(np.zeros((1, 3)), one, np.zeros(1), np.array([0, 1], dtype=np.intp), index, np.zeros((1, 3)),
              np.ones(1), np.ones(1), np.ones(1), 1.0, np.full(1, -1.0), 1.0, 2, 1e-12)
    ends = np.zeros((1, 4, 3))
    ends[0, 2, 0] = ends[0, 1, 0] = ends[0, 3, 0] = 1.0
    peak_search(ends, np.ones(1), np.zeros(1), np.zeros(1), np.full(1, 0.5), np.array([0, 1], dtype=np.intp), index,
                np.zeros((1, 3)), np.ones(1), np.ones(1), np.ones(1), 1.0, 1e-8, 2, -1.0)
    return time.perf_counter() - start
