"""Strain bases (thesis §5.1.1, eq. 5.2): Legendre modes on the inserted part of the rod.

``epsilon(X) = Phi(X) q`` with ``Phi (6, k)``: for every active strain component ``a`` and mode
``m < n_modes`` one column holding ``sqrt(2m + 1) P_m(2 u - 1)`` in row ``a``, where
``u = (X - s) / (l - s)`` is the normalised coordinate on the inserted part ``[s, l]``. The
normalisation makes the modes orthonormal on ``[0, 1]`` so the stiffness matrix is well conditioned at
every insertion depth (the columns of a basis fixed on ``[0, l]`` become nearly dependent when only a
short part is inserted).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre

__all__ = ["StrainBasis", "ACTIVE_STRAIN_SETS"]

ACTIVE_STRAIN_SETS = {
    "cosserat": (0, 1, 2, 3, 4, 5),   # torsion, two bendings, extension, two shears
    "kirchhoff": (0, 1, 2),           # torsion and two bendings (inextensible, unshearable)
}


@dataclass(frozen=True)
class StrainBasis:
    """Legendre strain modes.

    Attributes:
        n_modes: modes per active strain (k_j in the thesis), >= 1.
        active: indices (0..5) of the strain components that are free; the others stay at xi_o.
    """

    n_modes: int = 8
    active: tuple[int, ...] = ACTIVE_STRAIN_SETS["cosserat"]

    def __post_init__(self) -> None:
        if not (isinstance(self.n_modes, int) and 1 <= self.n_modes <= 30):
            raise ValueError(f"model.modes: must be an integer in [1, 30] (got {self.n_modes!r})")
        if len(self.active) == 0 or len(set(self.active)) != len(self.active) or \
                not all(0 <= a <= 5 for a in self.active):
            raise ValueError(f"model.strains: active strain indices must be distinct values in 0..5 "
                             f"(got {self.active!r})")

    @property
    def size(self) -> int:
        """k, the number of generalised coordinates."""
        return self.n_modes * len(self.active)

    def legendre_values(self, u: np.ndarray) -> np.ndarray:
        """Orthonormal shifted Legendre values at u in [0, 1]: ``(n,) -> (n, n_modes)``."""
        u = np.asarray(u, dtype=float)
        V = legendre.legvander(2.0 * u - 1.0, self.n_modes - 1)
        return V * np.sqrt(2.0 * np.arange(self.n_modes) + 1.0)

    def matrix(self, u: np.ndarray) -> np.ndarray:
        """Phi at normalised coordinates u: ``(n,) -> (n, 6, k)``; column ``j * n_modes + m`` is
        mode m of the j-th active strain."""
        P = self.legendre_values(u)
        n = P.shape[0]
        out = np.zeros((n, 6, self.size))
        for j, a in enumerate(self.active):
            out[:, a, j * self.n_modes:(j + 1) * self.n_modes] = P
        return out

    def strain_of(self, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """epsilon = Phi(u) q: ``(k,), (n,) -> (n, 6)``."""
        return self.matrix(u) @ q
