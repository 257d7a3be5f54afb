"""Chebyshev interpolation of the stress on the arc length (thesis §3.2-3.3), for the collocation solvers.

The m interpolation nodes ``tau*_1 < ... < tau*_m`` in [-1, 1] are one of two sets:

* ``"lobatto"`` (the default): the extrema of T_{m-1}, ``tau*_k = -cos((k - 1) pi / (m - 1))``, the
  Chebyshev-Gauss-Lobatto points of spectral collocation, which contain -1 and 1;
* ``"roots"``: the roots of T_m (3.8), the thesis' choice.

The map ``varsigma: [0, l] -> [tau*_1, tau*_m]`` is affine (§3.3), so the first and last nodes in arc length are
the base and the tip, ``tau_1 = 0`` and ``tau_m = l``, and nothing is extrapolated. Why the default departs from
the thesis: the dynamic collocation of (2.8) on the stretched roots has spurious modes that grow. Linearised at
rest, the rubber rod of thesis §3.5.2 has eigenvalues with Re s up to 1.3e4 1/s at m = 40 (an axial-force mode),
so an undamped Newmark step amplifies them by up to 1.23; on the Lobatto points the axial modes are neutral, and
the worst step amplification at m = 40 / 120 / 200 is 1.019 / 1.0015 / 1.0004 against 1.23 / 1.024 / 1.009 (see
``bench ch3_rubber_gravity``). Both sets interpolate equally well. A stress field is represented by its values at
the nodes, ``Lambda_m`` (6, m) (3.14):

* interpolation ``Lambda(X) = Lambda_m Phi(X)`` (3.16) with ``Phi(X)`` (m,) of (3.15): the Chebyshev coefficients
  of the node values (the inverse of the Vandermonde matrix ``T_j(tau*_k)``; on the roots it is the discrete
  Chebyshev transform (3.7)) followed by the Chebyshev sum (3.6);
* differentiation at the nodes ``Lambda'_m = Lambda_m D_m`` (3.18) with the differentiation matrix (3.19),
  ``D_m[i, j] = d Phi_i / dX (tau_j)``.

Both are exact for polynomials of degree <= m - 1 (tested). Plain functions on arrays, shapes in the docstrings;
the matrices depend only on (m, l) and are cached by :class:`ChebyshevGrid`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import chebyshev as _cheb

__all__ = ["NODE_SETS", "chebyshev_extrema", "chebyshev_roots", "ChebyshevGrid"]

#: the node sets a grid can use (see the module docstring for why "lobatto" is the default)
NODE_SETS = ("lobatto", "roots")


def chebyshev_roots(m: int) -> np.ndarray:
    """Roots of T_m in ascending order (3.8): ``tau*_{m+1-i} = cos((i - 1/2) pi / m)``, (m,)."""
    if not (isinstance(m, (int, np.integer)) and m >= 2):
        raise ValueError(f"chebyshev points m: must be an integer >= 2 (got {m!r})")
    i = np.arange(1, m + 1)
    return np.cos((i - 0.5) * np.pi / m)[::-1].copy()


def chebyshev_extrema(m: int) -> np.ndarray:
    """The m Chebyshev-Gauss-Lobatto points, extrema of T_{m-1} with -1 and 1, ascending:
    ``-cos((k - 1) pi / (m - 1))``, (m,)."""
    if not (isinstance(m, (int, np.integer)) and m >= 2):
        raise ValueError(f"chebyshev points m: must be an integer >= 2 (got {m!r})")
    out = -np.cos(np.arange(m) * np.pi / (m - 1))
    out[0], out[-1] = -1.0, 1.0
    if m % 2:
        out[m // 2] = 0.0                                   # cos(pi / 2) rounds to 6e-17
    return out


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
        node_set: ``"lobatto"`` (default) or ``"roots"`` (3.8), see the module docstring.
        reference_nodes: tau*_1 .. tau*_m in [-1, 1] (m,).
        nodes: tau_1 = 0 .. tau_m = l in arc length (m,) (m).
        differentiation: D_m (m, m) of (3.19) (1/m).
    """

    m: int
    length: float
    node_set: str = "lobatto"
    reference_nodes: np.ndarray = field(init=False, repr=False)
    nodes: np.ndarray = field(init=False, repr=False)
    differentiation: np.ndarray = field(init=False, repr=False)
    _transform: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.node_set not in NODE_SETS:
            raise ValueError(f"chebyshev nodes: must be one of {', '.join(NODE_SETS)} (got {self.node_set!r})")
        ref = chebyshev_roots(self.m) if self.node_set == "roots" else chebyshev_extrema(self.m)
        if not (np.isfinite(self.length) and self.length > 0):
            raise ValueError(f"chebyshev length: must be a finite number > 0 m (got {self.length!r})")
        object.__setattr__(self, "reference_nodes", ref)
        nodes = (ref - ref[0]) / (ref[-1] - ref[0]) * self.length
        nodes[0], nodes[-1] = 0.0, float(self.length)       # exactly the base and the tip
        object.__setattr__(self, "nodes", nodes)
        # (3.15): Phi(X) = T(varsigma(X)) V^-1 with V[k, j] = T_j(tau*_k). V / sqrt(m) is near orthogonal on both
        # node sets (on the roots V^-1 = (2/m) diag(1/2, 1, ..., 1) V^T, the discrete transform (3.7)), so the
        # inverse is as accurate as the closed form.
        transform = np.linalg.inv(_vander(ref, self.m))
        object.__setattr__(self, "_transform", transform)
        # (3.19) as the derivative of the interpolant at the nodes: D[i, j] = Phi_i'(tau_j)
        object.__setattr__(self, "differentiation", np.ascontiguousarray(self.basis_derivative(nodes).T))
        for name in ("reference_nodes", "nodes", "differentiation", "_transform"):
            getattr(self, name).setflags(write=False)

    @property
    def scale(self) -> float:
        """d varsigma / dX (1/m): the map from arc length to the Chebyshev variable."""
        return float((self.reference_nodes[-1] - self.reference_nodes[0]) / self.length)

    def to_chebyshev(self, X) -> np.ndarray:
        """varsigma(X): arc length (m) -> Chebyshev variable in [tau*_1, tau*_m] on [0, l]."""
        return self.reference_nodes[0] + np.asarray(X, dtype=float) * self.scale

    def basis(self, X) -> np.ndarray:
        """Phi(X) (3.15) at arc lengths X (n,) -> (n, m): ``Lambda(X) = Lambda_m @ Phi(X).T``. Phi(tau_j) is the
        j-th unit vector (the interpolant goes through the node values)."""
        return _vander(self.to_chebyshev(np.atleast_1d(X)), self.m) @ self._transform

    def basis_derivative(self, X) -> np.ndarray:
        """d Phi / dX at X (n,) -> (n, m) (1/m), the derivative of (3.16) used by (3.25)."""
        c = _vander_derivative(self.to_chebyshev(np.atleast_1d(X)), self.m)
        return (c @ self._transform) * self.scale

    def interpolate(self, values: np.ndarray, X) -> np.ndarray:
        """Lambda(X) = Lambda_m Phi(X) (3.16): node values (..., m) at X (n,) -> (..., n)."""
        return np.asarray(values, dtype=float) @ self.basis(X).T

    def derivative_at_nodes(self, values: np.ndarray) -> np.ndarray:
        """Lambda'_m = Lambda_m D_m (3.18): node values (..., m) -> derivatives at the nodes (..., m)."""
        return np.asarray(values, dtype=float) @ self.differentiation
