"""Chebyshev interpolation of the stress on the arc length (thesis §3.2-3.3), for the collocation solvers.

The m interpolation nodes are the roots of T_m (3.8), ascending, ``tau*_1 < ... < tau*_m``. The map
``varsigma: [0, l] -> [tau*_1, tau*_m]`` is affine (§3.3), so the first and last nodes in arc length are the
base and the tip, ``tau_1 = 0`` and ``tau_m = l``, and nothing is extrapolated. A stress field is represented by
its values at the nodes, ``Lambda_m`` (6, m) (3.14):

* interpolation ``Lambda(X) = Lambda_m Phi(X)`` (3.16) with ``Phi(X)`` (m,) of (3.15), the discrete Chebyshev
  transform (3.7) followed by the Chebyshev sum (3.6);
* differentiation at the nodes ``Lambda'_m = Lambda_m D_m`` (3.18) with the differentiation matrix (3.19),
  ``D_m[i, j] = d Phi_i / dX (tau_j)``.

Both are exact for polynomials of degree <= m - 1 (tested). Plain functions on arrays, shapes in the docstrings;
the matrices depend only on (m, l) and are cached by :class:`ChebyshevGrid`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import chebyshev as _cheb

__all__ = ["chebyshev_roots", "ChebyshevGrid"]


def chebyshev_roots(m: int) -> np.ndarray:
    """Roots of T_m in ascending order (3.8): ``tau*_{m+1-i} = cos((i - 1/2) pi / m)``, (m,)."""
    if not (isinstance(m, (int, np.integer)) and m >= 2):
        raise ValueError(f"chebyshev points m: must be an integer >= 2 (got {m!r})")
    i = np.arange(1, m + 1)
    return np.cos((i - 0.5) * np.pi / m)[::-1].copy()


def _vander(x: np.ndarray, m: int) -> np.ndarray:
    """``[T_0(x), ..., T_{m-1}(x)]`` for every x: (n,) -> (n, m)."""
    return _cheb.chebvander(np.asarray(x, dtype=float), m - 1)


def _vander_derivative(x: np.ndarray, m: int) -> np.ndarray:
    """``[T_0'(x), ..., T_{m-1}'(x)]``: (n,) -> (n, m)."""
    out = np.zeros((np.size(x), m))
    V = _vander(x, max(m - 1, 1))
    for k in range(1, m):
        coeffs = _cheb.chebder(np.eye(m)[k])                # T_k' as a Chebyshev series of degree k - 1
        out[:, k] = V[:, :coeffs.size] @ coeffs
    return out


@dataclass(frozen=True)
class ChebyshevGrid:
    """m Chebyshev nodes on a rod of length ``length`` (m) and the matrices of (3.15) and (3.19).

    Attributes:
        m: number of interpolation nodes (polynomial degree m - 1), >= 2.
        length: arc length l of the rod (m), > 0.
    """

    m: int
    length: float
    roots: np.ndarray = field(init=False, repr=False)
    nodes: np.ndarray = field(init=False, repr=False)
    differentiation: np.ndarray = field(init=False, repr=False)
    _transform: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        roots = chebyshev_roots(self.m)
        if not (np.isfinite(self.length) and self.length > 0):
            raise ValueError(f"chebyshev length: must be a finite number > 0 m (got {self.length!r})")
        object.__setattr__(self, "roots", roots)
        nodes = (roots - roots[0]) / (roots[-1] - roots[0]) * self.length
        nodes[0], nodes[-1] = 0.0, float(self.length)       # exactly the base and the tip
        object.__setattr__(self, "nodes", nodes)
        # (3.15): Phi(X) = (2/m) T(tau*) c(varsigma(X)) with c = (T_0 / 2, T_1, ..., T_{m-1})
        transform = (2.0 / self.m) * _vander(roots, self.m)
        object.__setattr__(self, "_transform", transform)
        # (3.19) as the derivative of the interpolant at the nodes: D[i, j] = Phi_i'(tau_j)
        object.__setattr__(self, "differentiation", np.ascontiguousarray(self.basis_derivative(nodes).T))
        for name in ("roots", "nodes", "differentiation", "_transform"):
            getattr(self, name).setflags(write=False)

    @property
    def scale(self) -> float:
        """d varsigma / dX (1/m): the map from arc length to the Chebyshev variable."""
        return float((self.roots[-1] - self.roots[0]) / self.length)

    def to_chebyshev(self, X) -> np.ndarray:
        """varsigma(X): arc length (m) -> Chebyshev variable in [tau*_1, tau*_m] on [0, l]."""
        return self.roots[0] + np.asarray(X, dtype=float) * self.scale

    def basis(self, X) -> np.ndarray:
        """Phi(X) (3.15) at arc lengths X (n,) -> (n, m): ``Lambda(X) = Lambda_m @ Phi(X).T``. Phi(tau_j) is the
        j-th unit vector (the interpolant goes through the node values)."""
        c = _vander(self.to_chebyshev(np.atleast_1d(X)), self.m)
        c[:, 0] *= 0.5
        return c @ self._transform.T

    def basis_derivative(self, X) -> np.ndarray:
        """d Phi / dX at X (n,) -> (n, m) (1/m), the derivative of (3.16) used by (3.25)."""
        c = _vander_derivative(self.to_chebyshev(np.atleast_1d(X)), self.m)
        return (c @ self._transform.T) * self.scale

    def interpolate(self, values: np.ndarray, X) -> np.ndarray:
        """Lambda(X) = Lambda_m Phi(X) (3.16): node values (..., m) at X (n,) -> (..., n)."""
        return np.asarray(values, dtype=float) @ self.basis(X).T

    def derivative_at_nodes(self, values: np.ndarray) -> np.ndarray:
        """Lambda'_m = Lambda_m D_m (3.18): node values (..., m) -> derivatives at the nodes (..., m)."""
        return np.asarray(values, dtype=float) @ self.differentiation
