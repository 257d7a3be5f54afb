"""Virtual C-arm: the cone-beam projection of world points onto a detector image.

A C-arm's X-ray source and detector face each other across the patient; a point projects where the ray from
the source through it meets the detector. :class:`CArm` holds that geometry (source-to-image and
source-to-isocentre distances, the viewing rotation and the image grid) and projects points to pixel
coordinates. :meth:`CArm.looking_at` frames a set of points (a vessel's centrelines): the isocentre at their
bounding box's centre, the beam along their thinnest principal axis (a planar vessel is seen face on), turned by
the two C-arm angles, and the detector sized so that every point is in the image with a margin.
Units: m and rad; pixel coordinates (column, row) from the top-left pixel's centre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CArm", "SOURCE_TO_IMAGE", "SOURCE_TO_ISOCENTRE", "FIELD_MARGIN"]

#: Typical interventional C-arm: 1.0 m source-to-image and 0.75 m source-to-isocentre distance (magnification
#: 1.33 at the isocentre); our choice within the 0.9-1.2 m SIDs of angiography systems.
SOURCE_TO_IMAGE = 1.0
SOURCE_TO_ISOCENTRE = 0.75
#: Fraction of the framed points' extent added on each side of the field of view.
FIELD_MARGIN = 0.1


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


@dataclass(frozen=True)
class CArm:
    """Cone-beam geometry. ``axes`` (3, 3) has the image's column direction, row direction and the beam
    direction (source to detector) as its columns; ``pixel_size`` is the detector pixel pitch (m);
    ``image_size`` is (rows, columns)."""

    isocentre: np.ndarray
    axes: np.ndarray
    pixel_size: float
    image_size: tuple[int, int] = (256, 256)
    source_to_image: float = SOURCE_TO_IMAGE
    source_to_isocentre: float = SOURCE_TO_ISOCENTRE

    def __post_init__(self):
        rows, cols = self.image_size
        if not (isinstance(rows, (int, np.integer)) and isinstance(cols, (int, np.integer))
                and 8 <= rows <= 4096 and 8 <= cols <= 4096):
            raise ValueError(f"image_size: must be two integers in [8, 4096] (got {self.image_size!r})")
        if not (0 < self.source_to_isocentre < self.source_to_image):
            raise ValueError("source_to_isocentre: must be in (0, source_to_image) "
                             f"(got {self.source_to_isocentre!r}, source_to_image {self.source_to_image!r})")
        if not (math.isfinite(self.pixel_size) and self.pixel_size > 0):
            raise ValueError(f"pixel_size: must be a finite number > 0 m (got {self.pixel_size!r})")

    @classmethod
    def looking_at(cls, points, primary_angle: float = 0.0, secondary_angle: float = 0.0,
                   image_size: tuple[int, int] = (256, 256), source_to_image: float = SOURCE_TO_IMAGE,
                   source_to_isocentre: float = SOURCE_TO_ISOCENTRE) -> "CArm":
        """A C-arm framing ``points`` (n, 3): beam along their thinnest principal axis, turned by
        ``primary_angle`` (rad, about the image's row axis: the LAO/RAO swing) and ``secondary_angle`` (rad,
        about the image's column axis: the cranial/caudal tilt), the detector pitch chosen so that every point
        falls in the image with :data:`FIELD_MARGIN` to spare."""
        for key, v in (("primary_angle", primary_angle), ("secondary_angle", secondary_angle)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= math.pi):
                raise ValueError(f"{key}: must be a finite angle in [-pi, pi] rad (got {v!r})")
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        lo, hi = p.min(axis=0), p.max(axis=0)
        centre = 0.5 * (lo + hi)
        _, _, vt = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)
        u, v, w = vt[0], vt[1], np.cross(vt[0], vt[1])
        # deterministic signs: the image's column axis along the points' main extent from first to last point
        if (p[-1] - p[0]) @ u < 0:
            u, w = -u, -w
        axes = np.stack([u, np.cross(w, u), w], axis=1)
        turn = _rotation(axes[:, 1], primary_angle) @ _rotation(axes[:, 0], secondary_angle)
        axes = turn @ axes
        probe = cls(centre, axes, 1.0, image_size, source_to_image, source_to_isocentre)
        xy = probe._detector(p)
        half = np.abs(xy).max(axis=0) * (1.0 + 2.0 * FIELD_MARGIN) + 1e-9
        rows, cols = image_size
        pitch = float(max(2.0 * half[0] / cols, 2.0 * half[1] / rows))
        return cls(centre, axes, pitch, image_size, source_to_image, source_to_isocentre)

    @property
    def source(self) -> np.ndarray:
        return self.isocentre - self.source_to_isocentre * self.axes[:, 2]

    @property
    def magnification(self) -> float:
        return self.source_to_image / self.source_to_isocentre

    def _detector(self, points: np.ndarray) -> np.ndarray:
        """Detector coordinates (n, 2) in m of points (n, 3), from the beam's centre."""
        local = (np.asarray(points, dtype=float).reshape(-1, 3) - self.source) @ self.axes
        return self.source_to_image * local[:, :2] / local[:, 2:3]

    def project(self, points) -> np.ndarray:
        """Pixel coordinates (n, 2): (column, row) of each point (n, 3), (0, 0) at the top-left pixel's
        centre; points behind the source give non-finite values."""
        rows, cols = self.image_size
        xy = self._detector(points)
        return np.stack([xy[:, 0] / self.pixel_size + 0.5 * (cols - 1),
                         xy[:, 1] / self.pixel_size + 0.5 * (rows - 1)], axis=1)
