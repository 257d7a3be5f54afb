"""Rod model: cross-sections and materials along the arc length, reference strain (thesis §2.4, ch. 6).

The rod is parameterised by its material arc length ``X`` in ``[0, length]``, ``X = 0`` at the proximal
end (held by the insertion device) and ``X = length`` at the distal tip. It is made of consecutive
:class:`Section` s whose properties are constant within a section, so the Hookean matrix
``H(X) = diag(G J, E I_y, E I_z, E A, G A, G A)`` (2.6) is piecewise constant.

Reference (stress-free) strain ``xi_o(X)`` is piecewise constant too: ``(0, 0, 0, 1, 0, 0)`` on a
straight part and ``(0, k cos(psi), k sin(psi), 1, 0, 0)`` with ``k = 1/tip_radius`` on a constant-
curvature pre-shaped tip (J / hook tip). ``breakpoints()`` lists every ``X`` where either changes so that
quadrature and kinematic grids can place nodes there and stay exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Section", "TipShape", "RodModel", "STRAIN_NAMES"]

STRAIN_NAMES = ("torsion", "bending_y", "bending_z", "extension", "shear_y", "shear_z")


def _require(cond: bool, key: str, message: str) -> None:
    if not cond:
        raise ValueError(f"{key}: {message}")


@dataclass(frozen=True)
class Section:
    """One stretch of rod with uniform cross-section and material.

    Attributes (SI units):
        length: section length (m), > 0.
        shape: ``"circular"`` (solid when ``inner_radius == 0``, else tubular) or ``"square"``.
        outer_radius / inner_radius: circular sections (m); ``0 <= inner < outer``.
        side: square sections, side length (m).
        youngs_modulus: E (Pa), > 0.
        poissons_ratio: nu in (-1, 0.5]; used for G = E / (2 (1 + nu)) unless ``shear_modulus`` is set.
        shear_modulus: G (Pa), > 0, optional.
        density: rho (kg/m^3), > 0 (only used for weight / inertia).
        stiffness: optional Hookean diagonal (GJ, EI, EI, EA, GA, GA) (N m^2, N) that replaces the one of the
            material and shape, for benchmark rods given by their stiffness (thesis §3.5.1's helix); the shape
            still gives the contact radius, the weight and the inertia.
    """

    length: float
    youngs_modulus: float
    shape: str = "circular"
    outer_radius: float = 0.0
    inner_radius: float = 0.0
    side: float = 0.0
    poissons_ratio: float | None = 0.5
    shear_modulus: float | None = None
    density: float = 1000.0
    name: str = "section"
    stiffness: tuple | None = None

    def __post_init__(self) -> None:
        key = self.name
        for attr in ("length", "youngs_modulus", "density"):
            v = getattr(self, attr)
            _require(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, f"{key}.{attr}",
                     f"must be a finite number > 0 (got {v!r})")
        _require(self.shape in ("circular", "square"), f"{key}.shape",
                 f"must be 'circular' or 'square' (got {self.shape!r})")
        if self.shape == "circular":
            _require(math.isfinite(self.outer_radius) and self.outer_radius > 0, f"{key}.outer_radius",
                     f"must be > 0 (got {self.outer_radius!r})")
            _require(math.isfinite(self.inner_radius) and 0 <= self.inner_radius < self.outer_radius,
                     f"{key}.inner_radius", f"must be in [0, outer_radius={self.outer_radius}) "
                     f"(got {self.inner_radius!r})")
        else:
            _require(math.isfinite(self.side) and self.side > 0, f"{key}.side",
                     f"must be > 0 (got {self.side!r})")
        if self.stiffness is not None:
            try:
                H = np.asarray(self.stiffness, dtype=float)
            except (TypeError, ValueError):
                H = np.zeros(0)
            _require(H.shape == (6,) and bool(np.all(np.isfinite(H))) and bool(np.all(H > 0)), f"{key}.stiffness",
                     f"must be 6 finite numbers > 0 (GJ, EI, EI, EA, GA, GA) (got {self.stiffness!r})")
            object.__setattr__(self, "stiffness", tuple(float(v) for v in H))
        if self.shear_modulus is not None:
            _require(math.isfinite(self.shear_modulus) and self.shear_modulus > 0, f"{key}.shear_modulus",
                     f"must be > 0 (got {self.shear_modulus!r})")
        else:
            nu = self.poissons_ratio
            _require(nu is not None and math.isfinite(nu) and -1.0 < nu <= 0.5, f"{key}.poissons_ratio",
                     f"must be in (-1, 0.5] (got {nu!r})")

    @property
    def G(self) -> float:
        """Shear modulus (Pa)."""
        if self.shear_modulus is not None:
            return float(self.shear_modulus)
        return self.youngs_modulus / (2.0 * (1.0 + self.poissons_ratio))

    @property
    def area(self) -> float:
        if self.shape == "circular":
            return math.pi * (self.outer_radius ** 2 - self.inner_radius ** 2)
        return self.side ** 2

    @property
    def second_moment(self) -> float:
        """Area moment of inertia about either bending axis (m^4)."""
        if self.shape == "circular":
            return math.pi / 4.0 * (self.outer_radius ** 4 - self.inner_radius ** 4)
        return self.side ** 4 / 12.0

    @property
    def torsion_constant(self) -> float:
        """Saint-Venant torsion constant (m^4): the polar moment for circles, 0.1406 a^4 for a square."""
        if self.shape == "circular":
            return 2.0 * self.second_moment
        return 0.140577 * self.side ** 4

    @property
    def polar_moment(self) -> float:
        """Polar area moment about the centreline (m^4), I_y + I_z: the rotary inertia of the section per unit
        density and length (not the torsion constant, which is smaller for a square)."""
        return 2.0 * self.second_moment

    def inertia_diagonal(self) -> np.ndarray:
        """Diagonal of the cross-section inertia M (2.8), per unit length: (rho J, rho I, rho I, rho A, rho A,
        rho A) in (kg m, kg m, kg m, kg/m, kg/m, kg/m), J the polar moment."""
        rho, A, I = self.density, self.area, self.second_moment
        return np.array([rho * self.polar_moment, rho * I, rho * I, rho * A, rho * A, rho * A])

    @property
    def contact_radius(self) -> float:
        return self.outer_radius if self.shape == "circular" else self.side / 2.0

    def hookean_diagonal(self) -> np.ndarray:
        """Diagonal of H (2.6): (G J, E I, E I, E A, G A, G A), or ``stiffness`` where given."""
        if self.stiffness is not None:
            return np.array(self.stiffness)
        E, G, A, I = self.youngs_modulus, self.G, self.area, self.second_moment
        return np.array([G * self.torsion_constant, E * I, E * I, E * A, G * A, G * A])


TIP_SHAPES = ("straight", "j", "hockey_stick", "simmons")


@dataclass(frozen=True)
class TipShape:
    """Pre-shaped distal tip, a chain of constant-curvature pieces ending at the tip.

    Shapes (angles in rad, lengths in m):
        ``straight``: no pre-shape.
        ``j``: one arc of ``radius`` and ``angle`` (the J / hook tip).
        ``hockey_stick``: an arc of ``radius`` and ``angle`` followed by a straight distal segment
            of ``tip_length``.
        ``simmons``: a reverse curve: an arc of ``radius`` and ``angle``, then an arc bending the
            other way of ``reverse_radius`` and ``reverse_angle``, then a straight ``tip_length``
            (a Simmons-like recurved tip).
    ``plane_angle`` turns the bending plane about the rod axis: 0 bends about the local y axis
    (towards local -z), pi/2 about the local z axis (towards local +y).
    """

    kind: str = "straight"
    radius: float = 0.0
    angle: float = 0.0
    plane_angle: float = 0.0
    tip_length: float = 0.0
    reverse_radius: float = 0.0
    reverse_angle: float = 0.0

    def __post_init__(self) -> None:
        _require(self.kind in TIP_SHAPES, "catheter.tip.shape",
                 f"must be one of {', '.join(TIP_SHAPES)} (got {self.kind!r})")
        if self.kind == "straight":
            return
        _require(math.isfinite(self.radius) and self.radius > 0, "catheter.tip.radius",
                 f"must be > 0 (got {self.radius!r})")
        _require(math.isfinite(self.angle) and 0 < self.angle <= 2 * math.pi, "catheter.tip.angle",
                 f"must be in (0, 2*pi] rad (got {self.angle!r})")
        _require(math.isfinite(self.plane_angle), "catheter.tip.plane_angle", "must be finite")
        if self.kind in ("hockey_stick", "simmons"):
            _require(math.isfinite(self.tip_length) and self.tip_length >= 0, "catheter.tip.tip_length",
                     f"must be >= 0 (got {self.tip_length!r})")
        if self.kind == "simmons":
            _require(math.isfinite(self.reverse_radius) and self.reverse_radius > 0,
                     "catheter.tip.reverse_radius", f"must be > 0 (got {self.reverse_radius!r})")
            _require(math.isfinite(self.reverse_angle) and 0 < self.reverse_angle <= 2 * math.pi,
                     "catheter.tip.reverse_angle", f"must be in (0, 2*pi] rad (got {self.reverse_angle!r})")

    def _axis(self) -> np.ndarray:
        return np.array([0.0, math.cos(self.plane_angle), math.sin(self.plane_angle)])

    def pieces(self) -> list[tuple[float, np.ndarray]]:
        """(length, K_o) of each piece from proximal to distal."""
        if self.kind == "straight":
            return []
        out = [(self.radius * self.angle, self._axis() / self.radius)]
        if self.kind == "simmons":
            out.append((self.reverse_radius * self.reverse_angle, -self._axis() / self.reverse_radius))
        if self.kind in ("hockey_stick", "simmons") and self.tip_length > 0:
            out.append((self.tip_length, np.zeros(3)))
        return out

    @property
    def arc_length(self) -> float:
        return float(sum(length for length, _ in self.pieces()))

    def curvature(self) -> np.ndarray:
        """K_o of the first (proximal) tip piece (1/m)."""
        p = self.pieces()
        return p[0][1] if p else np.zeros(3)


@dataclass(frozen=True)
class RodModel:
    """A catheter / guidewire: consecutive sections from the proximal end to the tip plus a tip shape."""

    sections: tuple[Section, ...]
    tip: TipShape = field(default_factory=TipShape)

    def __post_init__(self) -> None:
        _require(len(self.sections) > 0, "catheter.sections", "needs at least one section")
        _require(self.tip.arc_length <= self.length * (1 + 1e-12), "catheter.tip",
                 f"tip arc length {self.tip.arc_length:.6g} m exceeds the catheter length {self.length:.6g} m")

    @classmethod
    def uniform(cls, length: float, tip: TipShape | None = None, **section) -> "RodModel":
        return cls((Section(length=length, **section),), tip or TipShape())

    @property
    def length(self) -> float:
        return float(sum(s.length for s in self.sections))

    def contact_radius_at(self, X) -> np.ndarray:
        """Outer radius (m) of the section at each arc length ``X`` (m from the proximal end); a square
        section counts half its side. At a section joint the distal section's radius applies."""
        X = np.asarray(X, dtype=float)
        radii = np.array([s.contact_radius for s in self.sections])
        index = np.searchsorted(self.section_ends[:-1], X, side="right")
        return radii[index]

    @property
    def section_ends(self) -> np.ndarray:
        return np.cumsum([s.length for s in self.sections])

    @property
    def tip_start(self) -> float:
        return self.length - self.tip.arc_length

    def breakpoints(self) -> np.ndarray:
        """Material coordinates (0, l) exclusive where H or xi_o jump."""
        pts = list(self.section_ends[:-1])
        start = self.tip_start
        for length, _ in self.tip.pieces():
            pts.append(start)
            start += length
        pts = np.unique(np.asarray(pts, dtype=float))
        return pts[(pts > 0) & (pts < self.length)]

    def radius_steps(self) -> np.ndarray:
        """Material coordinates where another instrument's tip ends the rod's outside (a coaxial bundle's, see
        :meth:`~catheter_sim_ros.coaxial.BundleRod.radius_steps`): none for one device."""
        return np.empty(0)

    def reference_hookean(self) -> np.ndarray:
        """H_ref (6,) of the strain modes' compliance weights (:func:`~catheter_sim_ros.kinematics.
        compliance_weights`): the proximal section's Hookean diagonal."""
        return self.sections[0].hookean_diagonal()

    def section_index(self, X: np.ndarray) -> np.ndarray:
        """Index of the section containing each X (a point on a boundary belongs to the distal one)."""
        ends = self.section_ends
        return np.minimum(np.searchsorted(ends, X, side="right"), len(self.sections) - 1)

    def hookean(self, X: np.ndarray) -> np.ndarray:
        """Diagonal Hookean entries at X: ``(n,) -> (n, 6)``."""
        table = np.array([s.hookean_diagonal() for s in self.sections])
        return table[self.section_index(np.asarray(X, dtype=float))]

    def reference_strain(self, X: np.ndarray) -> np.ndarray:
        """xi_o(X) (2.5): ``(n,) -> (n, 6)``."""
        X = np.asarray(X, dtype=float)
        xi = np.zeros(X.shape + (6,))
        xi[..., 3] = 1.0
        start = self.tip_start
        for length, K in self.tip.pieces():
            xi[X >= start, :3] = K                    # later (more distal) pieces overwrite
            start += length
        return xi

    def inertia(self, X: np.ndarray) -> np.ndarray:
        """Diagonal cross-section inertia M at X (the dynamic solvers' (2.8)): ``(n,) -> (n, 6)``."""
        table = np.array([s.inertia_diagonal() for s in self.sections])
        return table[self.section_index(np.asarray(X, dtype=float))]

    def linear_density(self, X: np.ndarray) -> np.ndarray:
        """Mass per unit length rho A at X (kg/m)."""
        table = np.array([s.density * s.area for s in self.sections])
        return table[self.section_index(np.asarray(X, dtype=float))]

    def reference_shape(self, X: np.ndarray) -> np.ndarray:
        """Positions of the stress-free rod at X when its base frame is the identity: ``(n,) -> (n, 3)``.

        Composed piece by piece from closed-form circular arcs (Rodrigues), independent of any
        solver, used to check the kinematics.
        """
        X = np.asarray(X, dtype=float)
        out = np.zeros(X.shape + (3,))
        R, p, start = np.eye(3), np.zeros(3), 0.0
        pieces = [(self.tip_start, np.zeros(3))] + list(self.tip.pieces())
        for length, K in pieces:
            t = np.clip(X - start, 0.0, length)
            k = float(np.linalg.norm(K))
            inside = (X >= start) | (start == 0.0)
            if k == 0.0:
                local = t[..., None] * np.array([1.0, 0.0, 0.0])
            else:
                axis = K / k
                normal = np.cross(axis, [1.0, 0.0, 0.0])
                local = (np.sin(k * t) / k)[..., None] * np.array([1.0, 0.0, 0.0]) + \
                    ((1.0 - np.cos(k * t)) / k)[..., None] * normal
            out = np.where(inside[..., None], p + local @ R.T, out)
            # advance the frame to the end of the piece
            if k == 0.0:
                p = p + R @ np.array([length, 0.0, 0.0])
            else:
                axis = K / k
                normal = np.cross(axis, [1.0, 0.0, 0.0])
                p = p + R @ (np.sin(k * length) / k * np.array([1.0, 0.0, 0.0]) + (1 - np.cos(k * length)) / k * normal)
                W = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
                R = R @ (np.eye(3) + np.sin(k * length) * W + (1 - np.cos(k * length)) * (W @ W))
            start += length
        return out
