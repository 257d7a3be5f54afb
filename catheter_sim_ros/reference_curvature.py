"""Reference-curvature estimation from a centreline measured under gravity (thesis §6.2.1).

A clamped catheter hangs under its own weight; its centreline r(X) is measured. Assuming a planar
reference shape and Kirchhoff's inextensible, unshearable rod (Gamma = (1, 0, 0)):

1. frames R(X) by parallel transport of the clamp frame along the measured tangents;
2. curvature K = (R^T R')^v (6.3), from the exact relative rotation between neighbouring frames;
3. internal force and moment by integrating the statics (6.4) backwards from the free end,
   n' = -rho A g, c' = -d_1 x n, with n(l) = c(l) = 0;
4. K_o = K - H_a^{-1} R^T c (6.2), H_a = diag(G J, E I_y, E I_z).

Units: metres, kg, N; curvatures in 1/m.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.spatial.transform import Rotation

from .rod import RodModel

__all__ = ["parallel_transport_frames", "estimate_reference_curvature"]


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal rotations taking unit vectors a to b, batched (n, 3) -> (n, 3, 3)."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1)
    c = np.einsum("ni,ni->n", a, b)
    angle = np.arctan2(s, c)
    unit = np.where(s[:, None] > 1e-15, axis / np.maximum(s, 1e-300)[:, None], 0.0)
    return Rotation.from_rotvec(unit * angle[:, None]).as_matrix()


def parallel_transport_frames(points: np.ndarray, R0: np.ndarray):
    """Arc length X (n,), frames R (n, 3, 3) with first column along the tangent, transported
    without twist from ``R0`` (whose first column is re-aligned with the first tangent)."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 3:
        raise ValueError(f"centerline: needs at least 3 points of shape (n, 3) (got {points.shape})")
    if not np.all(np.isfinite(points)):
        raise ValueError("centerline: points must be finite")
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    if np.any(seg <= 0):
        raise ValueError("centerline: consecutive points must differ")
    X = np.concatenate(([0.0], np.cumsum(seg)))
    t = np.gradient(points, X, axis=0, edge_order=2)
    t /= np.linalg.norm(t, axis=1)[:, None]
    R = np.empty((points.shape[0], 3, 3))
    R[0] = _rotation_between(np.asarray(R0, float)[None, :, 0], t[:1])[0] @ np.asarray(R0, float)
    steps = _rotation_between(t[:-1], t[1:])
    for i in range(1, points.shape[0]):
        R[i] = steps[i - 1] @ R[i - 1]
    return X, R


def estimate_reference_curvature(points, rod: RodModel, gravity=(0.0, 0.0, -9.81), R0=None):
    """K_o along a centreline measured under gravity, clamped at ``points[0]``.

    Args:
        points: (n, 3) centreline from the clamp to the free end (m), densely sampled.
        rod: its sections give E, G, I and rho A along the arc length.
        gravity: (3,) m/s^2 in the measurement frame.
        R0: clamp frame (3, 3), first column along the rod; default from the first tangent.

    Returns:
        X_mid (n-1,) arc length of the segment midpoints, K_o (n-1, 3) in the local frames, and
        K (n-1, 3) the measured curvature.
    """
    points = np.asarray(points, dtype=float)
    if R0 is None:
        d = points[1] - points[0]
        d /= np.linalg.norm(d)
        helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        y = np.cross(helper, d)
        y /= np.linalg.norm(y)
        R0 = np.stack([d, y, np.cross(d, y)], axis=1)
    X, R = parallel_transport_frames(points, R0)
    h = np.diff(X)
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])                     # R_i^T R_{i+1}
    K = Rotation.from_matrix(rel).as_rotvec() / h[:, None]             # (6.3) at the midpoints
    g = np.asarray(gravity, dtype=float)
    rhoA = rod.linear_density(X)
    # n(X) = int_X^l rho A g dY ;  c(X) = int_X^l d_1 x n dY            (6.4) with n(l) = c(l) = 0
    w = cumulative_trapezoid(rhoA, X, initial=0.0)
    n = (w[-1] - w)[:, None] * g[None, :]
    d1 = R[:, :, 0]
    integrand = np.cross(d1, n)
    cum = cumulative_trapezoid(integrand, X, axis=0, initial=0.0)
    c = cum[-1] - cum
    Xm = 0.5 * (X[:-1] + X[1:])
    Rm = Rotation.from_matrix(R[:-1]) * Rotation.from_rotvec(0.5 * Rotation.from_matrix(rel).as_rotvec())
    cm = 0.5 * (c[:-1] + c[1:])
    Ha = rod.hookean(Xm)[:, :3]
    local_moment = np.einsum("nji,nj->ni", Rm.as_matrix(), cm)          # R^T c
    K_o = K - local_moment / Ha                                         # (6.2)
    return Xm, K_o, K
