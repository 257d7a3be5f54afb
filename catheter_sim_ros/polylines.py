"""Polylines (n, d) with their cumulative arc length: points at given arc lengths and nearest points.

The centrelines, the catheter's node chains and the blob placement all walk polylines; these three functions
are the one implementation of each, vectorised over the query points.
"""
from __future__ import annotations

import numpy as np

__all__ = ["polyline_at", "project_polyline", "arc_length"]


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (n,) m of the polyline ``points`` (n, d) from its first point."""
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))))


def project_polyline(points: np.ndarray, query: np.ndarray):
    """Nearest points of the polyline ``points`` (n, d) to each of ``query`` (k, d), in any dimension d.

    Returns (segment index (k,), fraction along it (k,) in [0, 1], point (k, d), distance (k,))."""
    a, b = points[:-1], points[1:]
    ab = b - a                                                   # (s, d)
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    t = np.einsum("kij,ij->ki", query[:, None, :] - a[None], ab) / den   # (k, s)
    t = np.clip(t, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]                     # (k, s, 3)
    d2 = np.einsum("ksj,ksj->ks", foot - query[:, None, :], foot - query[:, None, :])
    seg = np.argmin(d2, axis=1)
    rows = np.arange(query.shape[0])
    return seg, t[rows, seg], foot[rows, seg], np.sqrt(d2[rows, seg])


def polyline_at(arc: np.ndarray, points: np.ndarray, s) -> np.ndarray:
    """Points (k, d) at arc lengths ``s`` (k,) m of the polyline ``points`` (n, d) with cumulative arc length
    ``arc`` (n,), linearly interpolated and clamped to its ends; a scalar ``s`` gives one point (d,)."""
    s = np.asarray(s, dtype=float)
    out = np.stack([np.interp(s.ravel(), arc, points[:, i]) for i in range(points.shape[1])], axis=-1)
    return out[0] if s.ndim == 0 else out
