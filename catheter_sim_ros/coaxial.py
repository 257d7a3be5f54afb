"""Coaxial instruments: a guidewire inside a catheter (and a microcatheter inside both), each pushed and twisted
from its own hub, sharing one centreline where they overlap.

The model. All instruments enter at the insertion point; instrument i is inserted by ``L_i`` (m, its tip's
distance from the insertion point; <= 0 while it is parked behind it) and turned by ``theta_i`` (rad) at its hub.
Along the inserted part, at a distance s from the insertion point, the instruments with ``s < L_i`` are present.
They share the centreline and the cross-section frame, so the bundle is one Cosserat rod whose elastic energy is
the sum of theirs (Hookean diagonals H_i, reference strains xi*_i, thesis (2.5)-(2.7)):

    sum_i 1/2 (xi - R_i xi*_i)^T H_i (xi - R_i xi*_i) = 1/2 (xi - xi*)^T H (xi - xi*) + const,
    H = sum_i H_i,   xi* = H^-1 sum_i H_i R_i xi*_i,

with ``R_i`` the rotation of instrument i's rest curvature by its twist relative to the bundle's frame,
``theta_i - theta_0`` (the outermost instrument, 0, carries the bundle's frame and is the solver's base
rotation). Exact for sections that are isotropic in bending and shear (every circular and square section),
which makes ``R_i H_i R_i^T = H_i``. So where a stiff wire is inside a J-tipped catheter the bundle's rest
curvature is the stiffness-weighted mean of the two, and pulling the wire back restores the J.

Our approximation, beyond the thesis: the relative twist of an inner instrument is uniform along its length (its
hub's), i.e. the instruments slide and turn inside each other without friction, and torsion is carried by the
outermost instrument present (an inner one turns freely inside it: it adds no torsional stiffness and carries no
axial torque there); an inner instrument's own torsion field (a wire twisting inside a catheter against the
rest-curvature coupling, its whip) is not modelled. So in H_i above an inner instrument's torsional stiffness is
zero where an outer one surrounds it. Rotating only the wire turns the wire's tip and not the catheter; rotating
only the catheter leaves the wire's tip where it was.

Material coordinate. The bundle is a rod of length ``l_v`` (the longest instrument's length) whose tip is the tip
of the instrument inserted furthest (the reach, ``L = max L_i``): its material coordinate is
``X = l_v - L + s``, and instrument i's own is ``X_i = X + c_i`` with the offset
``c_i = l_i - l_v + (L - L_i)``, which does not change while the instruments move together. The solver sees a
:class:`BundleRod` like a :class:`~catheter_sim_ros.rod.RodModel` (the same methods), one per configuration.

Contact. The wall meets the outermost instrument present. Where an outer instrument ends with a thinner one
continuing (a catheter's tip with the wire out of it), the outside steps down; :meth:`BundleRod.radius_steps`
gives those points and the fixed contact grid keeps a node there with a tip's weight, so when a wire emerges the
catheter's tip goes on pressing where it pressed as the rod's tip (the rod's true tip ramps in over a spacing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rod import RodModel

__all__ = ["Instrument", "BundleRod", "bundle_rod", "instrument_wrenches", "coaxial_limits"]


@dataclass(frozen=True)
class Instrument:
    """One device of a coaxial set, outermost first in a scene's ``instruments`` list.

    name: unique, used by commands (``Simulation.command(instrument=...)``) and the node's topics.
    rod: its sections and pre-shaped tip.
    initial_length / initial_rotation: m, rad at reset.
    max_speed (m/s) / max_rotation_speed (rad/s): its command limits.
    allow_removal: an inner instrument may be pulled back out of the proximal hub of the one around it (default:
        its tip stops at that hub).
    """

    name: str
    rod: RodModel
    initial_length: float
    initial_rotation: float
    max_speed: float
    max_rotation_speed: float
    allow_removal: bool = False


def _rotate_rest_curvature(xi: np.ndarray, angle: float) -> np.ndarray:
    """The reference strains (n, 6) of a section turned by ``angle`` (rad) about its axis: the curvature
    (components 1, 2) rotates, torsion and the linear strains do not."""
    c, s = math.cos(angle), math.sin(angle)
    out = xi.copy()
    out[:, 1] = c * xi[:, 1] - s * xi[:, 2]
    out[:, 2] = s * xi[:, 1] + c * xi[:, 2]
    return out


class BundleRod:
    """The overlapping instruments as one rod for one configuration, with the methods the quasi-static solver
    calls on a :class:`~catheter_sim_ros.rod.RodModel` (material coordinate X as in the module docstring).

    Args:
        rods: the instruments' rods, outermost first.
        lengths: inserted lengths L_i (m).
        rotations: hub rotations theta_i (rad); the rest curvature of instrument i is turned by
            ``theta_i - theta_0``.
    """

    def __init__(self, rods, lengths, rotations):
        self.rods = tuple(rods)
        self.inserted = np.asarray(lengths, dtype=float).copy()
        self.rotations = np.asarray(rotations, dtype=float).copy()
        n = len(self.rods)
        if self.inserted.shape != (n,) or self.rotations.shape != (n,):
            raise ValueError("BundleRod: one inserted length and one rotation per instrument")
        self._length = max(r.length for r in self.rods)
        self._ends = np.array([r.length for r in self.rods])[:, None]     # each instrument's tip, its own X_i
        reach = float(self.inserted.max())
        self.offsets = np.array([r.length - self._length + (reach - L) for r, L in zip(self.rods, self.inserted)])
        # the constant H_ref of the strain modes' compliance weights: the same for every configuration, so a
        # solver's unknowns (stress-like, H_ref P q) keep their meaning when the bundle changes; the outermost's,
        # so that with the inner instruments parked the unknowns are those of the outer instrument alone (a sum
        # over instruments would scale them by the stiffness ratio, 17 for a 0.035 in wire in a 5 Fr catheter,
        # which Newton's line search and tolerances feel)
        self._reference_hookean = self.rods[0].reference_hookean()
        self.key = (tuple(self.offsets.round(15)), tuple((self.rotations - self.rotations[0]).round(15)))
        # what the solver asks for again and again (every grid build, every stiffness lookup): fixed per bundle
        self._changes_cache = None
        self._steps_cache = None

    # -- what the solvers use -------------------------------------------------------------------------------
    @property
    def length(self) -> float:
        return self._length

    @property
    def sections(self):
        """The outermost instrument's cross-sections: what a caller reads for the outer radius."""
        return self.rods[0].sections

    def reference_hookean(self) -> np.ndarray:
        return self._reference_hookean

    def _present(self, X):
        """(n_instruments, n) masks of which instruments exist at X, and their own coordinates X_i."""
        X = np.atleast_1d(np.asarray(X, dtype=float)).ravel()
        Xi = X[None, :] + self.offsets[:, None]
        ends = self._ends
        # a tip point belongs to what continues distally (RodModel's rule at a boundary), so an instrument is
        # present up to but not at its own tip; the reach's tip, where nothing continues, is the reach's material
        present = (Xi < ends) & (Xi >= 0.0)
        present[int(np.argmax(self.inserted)), ~present.any(axis=0)] = True
        return present, np.clip(Xi, 0.0, ends)

    def instrument_hookeans(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Each instrument's share of the bundle's stiffness at X, (n_instruments, n, 6), and its own coordinates
        X_i: its Hookean diagonal where present, except torsion (component 0), which only the outermost present
        instrument carries: an inner one turns inside it freely, at its hub's twist (the module's approximation),
        so it neither stiffens nor loads the bundle in torsion."""
        present, Xi = self._present(X)
        H = np.stack([present[i][:, None] * rod.hookean(Xi[i]) for i, rod in enumerate(self.rods)])
        outermost = np.argmax(present, axis=0)                     # the first present instrument
        inner = np.arange(len(self.rods))[:, None] != outermost[None, :]
        H[..., 0] = np.where(inner, 0.0, H[..., 0])
        return H, Xi

    def hookean(self, X) -> np.ndarray:
        """The bundle's Hookean diagonal (n, 6): the instruments' summed, torsion the outermost's
        (:meth:`instrument_hookeans`)."""
        X = np.asarray(X, dtype=float)
        return self.instrument_hookeans(X)[0].sum(axis=0).reshape(X.shape + (6,))

    def reference_strain(self, X) -> np.ndarray:
        """The stiffness-weighted mean (n, 6) of the present instruments' reference strains, each instrument's
        rest curvature turned by its twist relative to the bundle's frame."""
        X = np.asarray(X, dtype=float)
        Hs, Xi = self.instrument_hookeans(X)
        num = (Hs * self.instrument_rest_strains(Xi)).sum(axis=0)
        den = Hs.sum(axis=0)
        out = np.zeros((X.size, 6))
        out[:, 3] = 1.0
        np.divide(num, den, out=out, where=den > 0)
        return out.reshape(X.shape + (6,))

    def instrument_rest_strains(self, Xi) -> np.ndarray:
        """Each instrument's reference strains (n_instruments, n, 6) at its own coordinates ``Xi`` (n_instruments,
        n), its rest curvature turned by its twist relative to the bundle's frame."""
        return np.stack([_rotate_rest_curvature(rod.reference_strain(Xi[i]).reshape(-1, 6),
                                                float(self.rotations[i] - self.rotations[0]))
                         for i, rod in enumerate(self.rods)])

    def _sum(self, X, prop: str, width: int | None = None) -> np.ndarray:
        """The present instruments' ``prop`` summed at X: (n,) or, with ``width``, (n, width)."""
        X = np.asarray(X, dtype=float)
        present, Xi = self._present(X)
        total = np.zeros((X.size,) if width is None else (X.size, width))
        for i, rod in enumerate(self.rods):
            mask = present[i] if width is None else present[i][:, None]
            total += mask * getattr(rod, prop)(Xi[i]).reshape(total.shape)
        return total.reshape(X.shape + total.shape[1:])

    def linear_density(self, X) -> np.ndarray:
        return self._sum(X, "linear_density")

    def inertia(self, X) -> np.ndarray:
        return self._sum(X, "inertia", width=6)

    def radius_steps(self) -> np.ndarray:
        """Material coordinates (0, l_v) where the bundle's outside steps down distally: the tips of instruments
        short of the reach with a thinner one continuing. The fixed contact grid puts a node with a tip's weight
        there (:func:`~catheter_sim_ros.kinematics.build_grid`)."""
        if self._steps_cache is None:
            self._steps_cache = self._radius_steps()
        return self._steps_cache

    def _radius_steps(self) -> np.ndarray:
        reach = float(self.inserted.max())
        out = []
        for i, (rod, L) in enumerate(zip(self.rods, self.inserted)):
            if L < reach - 1e-12 and L > reach - self._length:
                X = self._length - reach + L
                if self.contact_radius_at(np.array([X]))[0] > self.contact_radius_at(np.array([X + 1e-9]))[0]:
                    out.append(X)
        return np.array(sorted(out))

    def contact_radius_at(self, X) -> np.ndarray:
        """The outermost present instrument's outer radius at X: the wall meets the bundle's outside. An
        instrument's tip point has its radius (its end face meets the wall: the radius step's contact node)."""
        X = np.asarray(X, dtype=float)
        present, Xi = self._present(X)
        at_tip = np.abs(np.atleast_1d(X).ravel()[None, :] + self.offsets[:, None] - self._ends) <= 1e-12 * self._length
        present = present | at_tip
        out = np.zeros(X.size)
        for i, rod in enumerate(self.rods):
            out = np.maximum(out, np.where(present[i], rod.contact_radius_at(Xi[i]), 0.0))
        return out.reshape(X.shape)

    def _changes(self) -> np.ndarray:
        """Material coordinates in (0, l_v) where H or xi* jump: every instrument's own breakpoints and section
        ends, and the tips of the instruments short of the reach."""
        if self._changes_cache is not None:
            return self._changes_cache
        pts = []
        for rod, c in zip(self.rods, self.offsets):
            own = np.concatenate((rod.breakpoints(), rod.section_ends[:-1], [rod.length]))
            pts.append(own - c)
        pts = np.unique(np.concatenate(pts))
        self._changes_cache = pts[(pts > 0.0) & (pts < self._length * (1.0 - 1e-12))]
        return self._changes_cache

    def breakpoints(self) -> np.ndarray:
        return self._changes()

    @property
    def section_ends(self) -> np.ndarray:
        """Ends of the stretches of constant H (the last one is l_v), as RodModel.section_ends."""
        return np.append(self._changes(), self._length)


def bundle_rod(instruments, lengths, rotations) -> BundleRod:
    """The :class:`BundleRod` of ``instruments`` (:class:`Instrument`, outermost first) at a configuration."""
    return BundleRod([ins.rod for ins in instruments], lengths, rotations)


def coaxial_limits(instruments, lengths, index: int, min_length: float) -> tuple[float, float]:
    """The inserted lengths (m) instrument ``index`` may take with the others at ``lengths``: the outermost
    within ``[min_length, its length]``; an inner one no further than its own length past the hub of the one
    around it (its hub cannot enter that hub) and, unless ``allow_removal``, no further back than that hub
    (its tip stays inside the outer instrument: ``L_outer - l_outer``)."""
    ins = instruments[index]
    if index == 0:
        return float(min_length), float(ins.rod.length)
    outer, L_outer = instruments[index - 1], float(lengths[index - 1])
    hub = L_outer - outer.rod.length                      # the outer's proximal end, behind the insertion point
    hi = min(ins.rod.length, hub + ins.rod.length)
    lo = -ins.rod.length if ins.allow_removal else hub
    return float(lo), float(hi)


def instrument_wrenches(bundle: BundleRod, base_wrench: np.ndarray, base_rotation: np.ndarray) -> np.ndarray:
    """Each instrument's share (n_instruments, 6) of the bundle's ``base_wrench`` (force then torque, world
    frame, the catheter on the device) at the insertion point.

    Each instrument carries ``Lambda_i = H_i (xi - R_i xi*_i)`` (thesis (2.6)) of the internal wrench
    ``Lambda = H (xi - xi*)``; with ``xi - xi* = H^-1 Lambda`` that is
    ``Lambda_i = H_i H^-1 Lambda + H_i (xi* - R_i xi*_i)``, which sums to Lambda exactly: its share of the
    transmitted wrench plus the self-equilibrated stress between instruments whose rest curvatures disagree (a
    curved wire held straight by its catheter). ``base_rotation`` (3, 3): the bundle's section frame at the
    insertion point. Instruments not inserted there carry nothing."""
    R0 = np.asarray(base_rotation, dtype=float)
    w = np.asarray(base_wrench, dtype=float)
    lam = np.concatenate((R0.T @ w[3:], R0.T @ w[:3]))     # body frame, torque first (the rod's ordering)
    X0 = np.array([bundle.length - float(bundle.inserted.max())])
    Hs, Xi = bundle.instrument_hookeans(X0)                 # zero for an instrument not present there
    Hs = Hs[:, 0]
    xi_star = bundle.reference_strain(X0)[0]
    shares = Hs / Hs.sum(axis=0) * lam + Hs * (xi_star - bundle.instrument_rest_strains(Xi)[:, 0])
    shares[bundle.inserted <= 0.0] = 0.0
    return np.concatenate((shares[:, 3:] @ R0.T, shares[:, :3] @ R0.T), axis=1)
