"""Lie-group algebra on SO(3) and SE(3) (thesis §2.3).

Twists and wrenches are 6-vectors ordered angular part first, ``u = (omega, v)``, as in the thesis.
Every function accepts a leading batch shape: ``hat3(w)`` takes ``(..., 3)`` and returns ``(..., 3, 3)``.

Conventions used by the solvers:

* ``exp_se3(u)`` is the exact group exponential (Rodrigues), so products of steps never leave SE(3).
* ``dexp_series(u, terms)`` is the *left-trivialised* tangent map ``dexp_u = sum_k ad_u^k / (k+1)!``:
  ``d/de exp(u + e d) exp(-u) = (dexp_u d)^``. The series is truncated adaptively at machine precision
  (see :func:`series_terms`), which makes it, and its derivative, exact for our purposes.
* ``coad_T(y, w) = ad_y^T w`` is the co-adjoint action used to contract second derivatives with wrenches.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = [
    "hat3", "vee3", "hat6", "vee6", "ad", "coad_T", "coad_matrix", "Ad", "Ad_inv", "exp_so3", "exp_se3",
    "dexp_series", "series_terms", "series_terms_for_bound", "inverse_se3", "cross",
]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis, broadcasting; faster than ``np.cross`` for small batches."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def hat3(w: np.ndarray) -> np.ndarray:
    """so(3) hat: ``(..., 3) -> (..., 3, 3)``, the matrix of ``x -> w x x``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee3(W: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat3` (takes the skew part)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack((W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0],
                           W[..., 1, 0] - W[..., 0, 1]), axis=-1)


def hat6(u: np.ndarray) -> np.ndarray:
    """se(3) hat: ``(..., 6) -> (..., 4, 4)``."""
    u = np.asarray(u, dtype=float)
    out = np.zeros(u.shape[:-1] + (4, 4))
    out[..., :3, :3] = hat3(u[..., :3])
    out[..., :3, 3] = u[..., 3:]
    return out


def vee6(U: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat6`."""
    U = np.asarray(U, dtype=float)
    return np.concatenate((vee3(U[..., :3, :3]), U[..., :3, 3]), axis=-1)


def ad(u: np.ndarray) -> np.ndarray:
    """Adjoint map of se(3), ``ad_u = [[w^, 0], [v^, w^]]``: ``(..., 6) -> (..., 6, 6)``."""
    u = np.asarray(u, dtype=float)
    out = np.zeros(u.shape[:-1] + (6, 6))
    wh = hat3(u[..., :3])
    out[..., :3, :3] = wh
    out[..., 3:, 3:] = wh
    out[..., 3:, :3] = hat3(u[..., 3:])
    return out


def coad_T(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``ad_y^T w`` for twists ``y`` and wrenches ``w`` (6 on the last axis, broadcasting).

    With ``y = (a, b)`` and ``w = (m, f)``: ``ad_y^T w = (m x a + f x b, f x a)``.
    """
    a, b = y[..., :3], y[..., 3:]
    m, f = w[..., :3], w[..., 3:]
    return np.concatenate((cross(m, a) + cross(f, b), cross(f, a)), axis=-1)


def coad_matrix(w: np.ndarray) -> np.ndarray:
    """The 6x6 matrix ``M(w)`` with ``M(w) @ y == ad_y^T w`` (= :func:`coad_T`), batched; it lets a
    wrench contract many twists with one matrix product: ``M(w) = [[m^, f^], [f^, 0]]``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (6, 6))
    mh = hat3(w[..., :3])
    fh = hat3(w[..., 3:])
    out[..., :3, :3] = mh
    out[..., :3, 3:] = fh
    out[..., 3:, :3] = fh
    return out


def Ad(g: np.ndarray) -> np.ndarray:
    """Adjoint of a homogeneous transform (5.11): ``Ad_g = [[R, 0], [r^ R, R]]``."""
    R = g[..., :3, :3]
    r = g[..., :3, 3]
    out = np.zeros(g.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = hat3(r) @ R
    return out


def Ad_inv(g: np.ndarray) -> np.ndarray:
    """``Ad_g^{-1} = Ad_{g^{-1}} = [[R^T, 0], [-R^T r^, R^T]]``."""
    R = g[..., :3, :3]
    r = g[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros(g.shape[:-2] + (6, 6))
    out[..., :3, :3] = Rt
    out[..., 3:, 3:] = Rt
    out[..., 3:, :3] = -Rt @ hat3(r)
    return out


def inverse_se3(g: np.ndarray) -> np.ndarray:
    """Inverse of a homogeneous transform without a general matrix inverse."""
    R = g[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(g)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ g[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def _rodrigues_coefficients(theta: np.ndarray):
    """Return ``a = sin t / t``, ``b = (1 - cos t) / t^2``, ``c = (t - sin t) / t^3`` with Taylor
    expansions below ``t = 1e-3`` (relative error < 1e-16 there)."""
    t2 = theta * theta
    small = theta < 1e-3
    ts = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(ts)) / (ts * ts))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - np.sin(ts)) / (ts ** 3))
    return a, b, c


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix ``exp(w^)`` by Rodrigues' formula, batched."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)
    a, b, _ = _rodrigues_coefficients(theta)
    W = hat3(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def exp_se3(u: np.ndarray) -> np.ndarray:
    """Exact exponential of a twist ``u = (w, v)``: ``(..., 6) -> (..., 4, 4)``.

    ``R = exp(w^)`` and ``p = V(w) v`` with ``V = I + b w^ + c w^2`` (the SO(3) left Jacobian).
    """
    u = np.asarray(u, dtype=float)
    w, v = u[..., :3], u[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    a, b, c = _rodrigues_coefficients(theta)
    W = hat3(w)
    W2 = W @ W
    eye = np.eye(3)
    out = np.zeros(u.shape[:-1] + (4, 4))
    out[..., :3, :3] = eye + a[..., None, None] * W + b[..., None, None] * W2
    V = eye + b[..., None, None] * W + c[..., None, None] * W2
    out[..., :3, 3] = (V @ v[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def series_terms(u: np.ndarray, tol: float = 1e-17) -> int:
    """Number of terms ``K`` so that ``sum_{k>K} ||ad_u||^k / (k+1)!`` is below ``tol`` for every
    twist in the batch (``||ad_u|| <= |w| + |v|`` bounds the operator norm)."""
    u = np.asarray(u, dtype=float)
    rho = float(np.max(np.linalg.norm(u[..., :3], axis=-1) + np.linalg.norm(u[..., 3:], axis=-1),
                       initial=0.0))
    return series_terms_for_bound(rho, tol)


def series_terms_for_bound(rho: float, tol: float = 1e-17) -> int:
    """:func:`series_terms` for a known bound ``rho`` of ``max(|w| + |v|)`` over the batch."""
    k, term = 0, 1.0
    while term > tol and k < 60:
        k += 1
        term *= rho / (k + 1)
    return max(k, 2)


def dexp_series(u: np.ndarray, terms: int | None = None) -> np.ndarray:
    """Left-trivialised tangent of exp, ``dexp_u = sum_{k=0}^{K} ad_u^k / (k+1)!``, batched.

    Evaluated by Horner's rule with the same ``K`` that the second-derivative code uses
    (:func:`series_terms`), so the derivative of this map is consistent with it.
    """
    u = np.asarray(u, dtype=float)
    K = series_terms(u) if terms is None else terms
    A = ad(u)
    eye = np.broadcast_to(np.eye(6), A.shape)
    S = eye / math.factorial(K + 1)
    for k in range(K - 1, -1, -1):
        S = eye / math.factorial(k + 1) + A @ S
    return S
