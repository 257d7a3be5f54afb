"""Virtual C-arm: the cone-beam projection of world points onto a detector, and fluoroscopy images.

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

from .polylines import arc_length, project_polyline

__all__ = ["CArm", "catheter_radii", "Fluoroscope", "FluoroscopySettings", "SOURCE_TO_IMAGE", "SOURCE_TO_ISOCENTRE",
           "FIELD_MARGIN",
           "VESSEL_SAMPLES", "VESSEL_REACH", "MIN_SINE"]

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

    @property
    def intrinsics(self) -> np.ndarray:
        """The pinhole matrix K (3, 3) of the cone beam, in pixels: focal length source-to-image / pixel pitch,
        principal point at the image centre, with (0, 0) at the top-left pixel's centre as in :meth:`project`
        (and sensor_msgs/CameraInfo). ``K @ x / x[2]`` for a point x in the :attr:`source_pose` frame is its
        (column, row)."""
        rows, cols = self.image_size
        f = self.source_to_image / self.pixel_size
        return np.array([[f, 0.0, 0.5 * (cols - 1)], [0.0, f, 0.5 * (rows - 1)], [0.0, 0.0, 1.0]])

    @property
    def source_pose(self) -> np.ndarray:
        """Pose (4, 4) in the world of the C-arm's optical frame: origin at the X-ray source, z along the beam,
        x along the image's columns and y down its rows (ROS's camera optical-frame convention)."""
        g = np.eye(4)
        g[:3, :3] = self.axes
        g[:3, 3] = self.source
        return g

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


# -- rendering --------------------------------------------------------------------------------------------
#: Samples along each ray's stretch through the vessel. With the anti-aliased occupancy (the sample's signed
#: distance to the wall over the sample spacing) 24 samples across a lumen diameter and its margin give the
#: chord within about 1 % (checked against the straight tube's analytic chord in the tests).
VESSEL_SAMPLES = 24
#: The stretch sampled about each centreline point, in lumen radii either side: the blobby wall swells at
#: junctions and tight bends by up to ~25 %; 1.6 leaves room for that.
VESSEL_REACH = 1.6
#: Points per chunk of the blob field's dense evaluation (chunk x blobs x 3 doubles stay under ~10 MB).
FIELD_CHUNK = 2048
#: The catheter's chord through a ray is 2 sqrt(r^2 - d^2) / sin(theta), theta the angle between the ray and
#: the catheter; below this sine (a catheter seen nearly end-on) the chord is capped there.
MIN_SINE = 0.2


@dataclass(frozen=True)
class FluoroscopySettings:
    """What the virtual C-arm renders. Attenuations in 1/m (the image is 1 - exp(-sum of attenuation x path
    length) over ``background``); ``noise`` is the standard deviation of Gaussian noise as a fraction of full
    scale; ``blur`` a Gaussian blur's sigma in pixels; ``invert`` gives the conventional look (dark contrast
    and catheter on a bright field) instead of the attenuation display (bright on dark).

    Our choices: the contrast (130 /m) makes a 6.8 mm common carotid 59 % grey, the catheter (1,500 /m) makes a
    0.56 mm thesis catheter 57 % grey, the tip's platinum marker band (``marker_length`` 1 mm) is opaque."""

    image_size: tuple[int, int] = (256, 256)
    primary_angle: float = 0.0
    secondary_angle: float = 0.0
    contrast_attenuation: float = 130.0
    catheter_attenuation: float = 1500.0
    marker_attenuation: float = 20000.0
    marker_length: float = 1e-3
    background: float = 0.05
    noise: float = 0.0
    blur: float = 0.0
    invert: bool = False

    def __post_init__(self):
        for key in ("contrast_attenuation", "catheter_attenuation", "marker_attenuation", "marker_length",
                    "noise", "blur"):
            v = getattr(self, key)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"fluoroscopy.{key}: must be a finite number >= 0 (got {v!r})")
        if not (isinstance(self.background, (int, float)) and 0 <= self.background < 1):
            raise ValueError(f"fluoroscopy.background: must be in [0, 1) (got {self.background!r})")
        size = tuple(self.image_size)
        if len(size) != 2:
            raise ValueError(f"fluoroscopy.image_size: must be (rows, columns) (got {self.image_size!r})")
        object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))


def _field_distance(wall, points: np.ndarray) -> np.ndarray:
    """Taubin signed distance (m, > 0 outside the lumen) of the blob field at ``points`` (n, 3), summed densely
    over every blob within reach of each chunk (the field without the solver's truncation)."""
    from .surfaces import cauchy_profile
    out = np.empty(points.shape[0])
    reach = 8.0 * float(wall.widths.max())
    for start in range(0, points.shape[0], FIELD_CHUNK):
        p = points[start:start + FIELD_CHUNK]
        lo, hi = p.min(axis=0) - reach, p.max(axis=0) + reach
        near = np.all((wall.centers >= lo) & (wall.centers <= hi), axis=1)
        if not near.any():
            out[start:start + FIELD_CHUNK] = np.inf
            continue
        c, rho = wall.centers[near], wall.widths[near]
        d = p[:, None, :] - c[None]
        x = np.einsum("mbi,mbi->mb", d, d) / (rho * rho)
        Psi, psi, _ = cauchy_profile(x)
        zeta = wall.threshold - (Psi * rho).sum(axis=1)
        grad = -np.einsum("mb,mbi->mi", 2.0 * psi / rho, d)
        out[start:start + FIELD_CHUNK] = zeta / np.maximum(np.linalg.norm(grad, axis=1), 1e-300)
    return out


def catheter_radii(rod, state) -> np.ndarray:
    """Outer radius (m) of the catheter ``rod`` at each node (N,) of a simulation ``state`` (nodes are at arc lengths
    from the insertion point; the rod's sections from its proximal end)."""
    return rod.contact_radius_at(state.arc_length + rod.length - state.inserted_length)


class Fluoroscope:
    """A virtual C-arm over a vessel: the contrast-filled lumen as the line integral of the blob field's inside
    along each ray (cached: the vessel does not move), the radio-opaque catheter and its tip marker as the
    line integrals through tubes along its centreline, noise and blur.

    Args:
        wall: the vessel's :class:`~catheter_sim_ros.surfaces.BlobSurface` (or None: catheter only).
        centerlines: the vessel's branches (they frame the view and bound the rays to sample; without them
            every ray through the wall's bounding box is sampled).
        settings: a :class:`FluoroscopySettings`.
        frame_points: points (n, 3) to frame instead of the centrelines' (and the wall's box).
    """

    def __init__(self, wall, centerlines=(), settings: FluoroscopySettings = FluoroscopySettings(),
                 frame_points=None):
        self.wall = wall
        self.centerlines = tuple(centerlines)
        self.settings = settings
        if frame_points is None:
            if self.centerlines:
                frame_points = np.concatenate([b.points for b in self.centerlines])
            elif wall is not None:
                lo, hi = wall.bounds()
                frame_points = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                         for z in (lo[2], hi[2])])
            else:
                raise ValueError("fluoroscopy: nothing to frame (no vessel): give frame_points")
        self.camera = CArm.looking_at(frame_points, settings.primary_angle, settings.secondary_angle,
                                      settings.image_size)
        self._vessel = None

    @classmethod
    def for_scene(cls, scene, settings: FluoroscopySettings = FluoroscopySettings(), extra_points=()) -> "Fluoroscope":
        """The C-arm over a :class:`~catheter_sim_ros.scene.Scene`'s vessel; a scene with neither a wall nor
        centrelines frames the catheter's reach (its length along the insertion direction, a fifth of it to the
        side) and ``extra_points`` (n, 3), e.g. a target."""
        frame = None
        if scene.wall is None and not scene.centerlines:
            ins = scene.insertion
            frame = np.vstack([ins.point, ins.point + scene.rod.length * ins.direction,
                               ins.point + 0.2 * scene.rod.length * ins.frame[:, 1],
                               np.asarray(extra_points, dtype=float).reshape(-1, 3)])
        return cls(scene.wall, scene.centerlines, settings, frame_points=frame)

    # -- geometry --------------------------------------------------------------------------------------
    def _rays(self):
        """Unit ray directions (rows, cols, 3) from the source through each pixel's centre."""
        cam = self.camera
        rows, cols = cam.image_size
        u = (np.arange(cols) - 0.5 * (cols - 1)) * cam.pixel_size
        v = (np.arange(rows) - 0.5 * (rows - 1)) * cam.pixel_size
        d = (cam.source_to_image * cam.axes[:, 2][None, None, :] + u[None, :, None] * cam.axes[:, 0]
             + v[:, None, None] * cam.axes[:, 1])
        return d / np.linalg.norm(d, axis=2, keepdims=True)

    def _pixel_radius(self, points: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Radius in pixels of a sphere of radius ``radii`` (m) at ``points``, by the magnification there."""
        cam = self.camera
        depth = (points - cam.source) @ cam.axes[:, 2]
        return radii * cam.source_to_image / depth / cam.pixel_size

    def vessel_path_length(self) -> np.ndarray:
        """Contrast path length (rows, cols) in m along each pixel's ray: the line integral of the lumen's
        inside (zeta < 0), computed once."""
        if self._vessel is not None:
            return self._vessel
        rows, cols = self.camera.image_size
        out = np.zeros((rows, cols))
        if self.wall is None:
            self._vessel = out
            return out
        rays = self._rays()
        source = self.camera.source
        t_lo = np.full((rows, cols), np.inf)
        t_hi = np.full((rows, cols), -np.inf)
        if self.centerlines:
            # the rays that pass near a centreline point, over the depths about it
            for b in self.centerlines:
                p, _, r = b.sample(0.5 * float(b.radii.min()))
                px = self.camera.project(p)
                rad = self._pixel_radius(p, VESSEL_REACH * r) + 1.0
                t = np.linalg.norm(p - source, axis=1)
                for (c, rr_), R, ti, ri in zip(px, rad, t, r):
                    c0, c1 = int(max(math.floor(c - R), 0)), int(min(math.ceil(c + R) + 1, cols))
                    r0, r1 = int(max(math.floor(rr_ - R), 0)), int(min(math.ceil(rr_ + R) + 1, rows))
                    if c0 >= c1 or r0 >= r1:
                        continue
                    cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
                    disc = (cc - c) ** 2 + (rr - rr_) ** 2 <= R * R
                    lo, hi = t_lo[r0:r1, c0:c1], t_hi[r0:r1, c0:c1]
                    lo[disc] = np.minimum(lo[disc], ti - VESSEL_REACH * ri)
                    hi[disc] = np.maximum(hi[disc], ti + VESSEL_REACH * ri)
        else:
            # every ray through the wall's box (slab method)
            lo_b, hi_b = self.wall.bounds()
            with np.errstate(divide="ignore", invalid="ignore"):
                a = (lo_b - source) / rays
                b = (hi_b - source) / rays
            t_lo = np.nanmax(np.minimum(a, b), axis=2)
            t_hi = np.nanmin(np.maximum(a, b), axis=2)
        hit = np.isfinite(t_lo) & (t_hi > t_lo)
        idx = np.flatnonzero(hit)
        if idx.size:
            t0, t1 = t_lo.ravel()[idx], t_hi.ravel()[idx]
            h = (t1 - t0) / VESSEL_SAMPLES
            k = np.arange(VESSEL_SAMPLES) + 0.5
            t = t0[:, None] + h[:, None] * k[None]                       # (n, K)
            pts = source + rays.reshape(-1, 3)[idx][:, None, :] * t[..., None]
            dist = _field_distance(self.wall, pts.reshape(-1, 3)).reshape(t.shape)
            # the fraction of each sample's interval inside the lumen, from its signed distance
            inside = np.clip(0.5 - dist / h[:, None], 0.0, 1.0)
            out.ravel()[idx] = (inside * h[:, None]).sum(axis=1)
        self._vessel = out
        return out

    def catheter_attenuation(self, positions, radii) -> np.ndarray:
        """Attenuation (rows, cols), dimensionless (attenuation x path length), of the catheter whose centreline
        is ``positions`` (N, 3) in m, base to tip, with outer ``radii`` (N,) in m; the last
        ``marker_length`` m carry the marker's attenuation."""
        s = self.settings
        cam = self.camera
        rows, cols = cam.image_size
        P = np.asarray(positions, dtype=float)
        r = np.broadcast_to(np.asarray(radii, dtype=float), (P.shape[0],))
        out = np.zeros((rows, cols))
        if P.shape[0] < 2:
            return out
        arc = arc_length(P)
        mid = 0.5 * (arc[1:] + arc[:-1])
        mu = np.where(arc[-1] - mid <= s.marker_length, s.marker_attenuation, s.catheter_attenuation)
        seg_r = 0.5 * (r[1:] + r[:-1])
        px = cam.project(P)
        rad = self._pixel_radius(0.5 * (P[1:] + P[:-1]), seg_r) + 1.0
        mask = np.zeros((rows, cols), dtype=bool)
        for a, b, R in zip(px[:-1], px[1:], rad):
            c0, c1 = int(max(math.floor(min(a[0], b[0]) - R), 0)), int(min(math.ceil(max(a[0], b[0]) + R) + 1, cols))
            r0, r1 = int(max(math.floor(min(a[1], b[1]) - R), 0)), int(min(math.ceil(max(a[1], b[1]) + R) + 1, rows))
            if c0 < c1 and r0 < r1:
                mask[r0:r1, c0:c1] = True
        rr, cc = np.nonzero(mask)
        if rr.size == 0:
            return out
        q = np.stack([cc, rr], axis=1).astype(float)                       # (n, 2) pixel centres
        seg, ts, _, d_px = project_polyline(px, q)
        # the foot's 3D point: its depth sets the pixel size in the object; the ray's angle to the segment
        # sets the chord's stretch
        p3 = P[seg] + ts[:, None] * (P[seg + 1] - P[seg])
        depth = (p3 - cam.source) @ cam.axes[:, 2]
        d_obj = d_px * cam.pixel_size * depth / cam.source_to_image
        ray = p3 - cam.source
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        axis = P[seg + 1] - P[seg]
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
        sine = np.maximum(np.linalg.norm(np.cross(ray, axis), axis=1), MIN_SINE)
        chord = 2.0 * np.sqrt(np.maximum(seg_r[seg] ** 2 - d_obj ** 2, 0.0)) / sine
        out[rr, cc] = mu[seg] * chord
        return out

    def render_state(self, state, rod, rng=None) -> np.ndarray:
        """The image of a simulation ``state`` of the catheter ``rod`` (:class:`~catheter_sim_ros.rod.RodModel`)."""
        return self.render(state.positions, catheter_radii(rod, state), rng)

    def render(self, positions=None, radii=None, rng=None) -> np.ndarray:
        """The image (rows, cols) uint8 of the vessel and, when ``positions`` are given, the catheter (see
        :meth:`catheter_attenuation`); ``rng`` (a numpy Generator) draws the noise (default: seeded 0)."""
        s = self.settings
        A = s.contrast_attenuation * self.vessel_path_length()
        if positions is not None:
            A = A + self.catheter_attenuation(positions, radii)
        img = s.background + (1.0 - s.background) * (1.0 - np.exp(-A))
        if s.blur > 0:
            from scipy.ndimage import gaussian_filter
            img = gaussian_filter(img, s.blur, mode="nearest")
        if s.noise > 0:
            img = img + s.noise * (rng if rng is not None else np.random.default_rng(0)).standard_normal(img.shape)
        if s.invert:
            img = 1.0 - img
        return np.round(255.0 * np.clip(img, 0.0, 1.0)).astype(np.uint8)


def main(argv=None) -> int:
    """``python -m catheter_sim_ros.fluoroscopy SCENE [--insertion M] [--rotation RAD] [--size PX] -o FILE.png``:
    drive the scene's catheter to a device pose and write its fluoroscopy image."""
    import argparse

    from .simulation import Simulation
    parser = argparse.ArgumentParser(prog="python -m catheter_sim_ros.fluoroscopy", description=main.__doc__)
    parser.add_argument("scene", help="built-in scene name or scene file")
    parser.add_argument("--insertion", type=float, default=None, help="inserted length (m) to drive to")
    parser.add_argument("--rotation", type=float, default=0.0, help="base rotation (rad) to turn to first")
    parser.add_argument("--size", type=int, default=512, help="image rows and columns (px)")
    parser.add_argument("--primary-angle", type=float, default=0.0)
    parser.add_argument("--secondary-angle", type=float, default=0.0)
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--blur", type=float, default=0.0)
    parser.add_argument("--invert", action="store_true", help="dark contrast on a bright field")
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args(argv)
    try:
        settings = FluoroscopySettings(image_size=(args.size, args.size), primary_angle=args.primary_angle,
                                       secondary_angle=args.secondary_angle, noise=args.noise, blur=args.blur,
                                       invert=args.invert)
        sim = Simulation.from_yaml(args.scene)
        sim.move_to(rotation=args.rotation)
        state = sim.move_to(insertion=args.insertion) if args.insertion is not None else sim.state
        image = Fluoroscope.for_scene(sim.scene, settings).render_state(state, sim.scene.rod)
    except ValueError as exc:
        print(f"fluoroscopy: error: {exc}")
        return 2
    from PIL import Image
    Image.fromarray(image).save(args.output, optimize=True)
    print(f"wrote {args.output}: {args.size} px, inserted {state.inserted_length * 1e3:.1f} mm, rotation "
          f"{state.base_rotation:.2f} rad")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
