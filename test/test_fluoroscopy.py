"""The virtual C-arm's images: the vessel's line integral against a tube's analytic chord, the catheter drawn where
the projection puts it, contrast inside the lumen."""

import numpy as np
import pytest
from scipy.optimize import brentq

from catheter_sim_ros import Simulation, surfaces
from catheter_sim_ros.fluoroscopy import CArm, Fluoroscope, FluoroscopySettings, catheter_radii
from catheter_sim_ros.vessels import Branch

PLANE = np.array([[-0.01, -0.005, 0.0], [0.01, 0.005, 0.0], [0.01, -0.005, 0.0], [-0.01, 0.005, 0.0]])


def test_vessel_path_length_is_the_tube_chord():
    radius = 2e-3
    wall = surfaces.straight_tube(start=(-0.02, 0, 0), direction=(1, 0, 0), length=0.04, radius=radius)
    tube = (Branch("tube", np.array([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]]), radius),)
    scope = Fluoroscope(wall, tube, FluoroscopySettings(image_size=(256, 256)), frame_points=PLANE)
    cam = scope.camera
    assert abs(cam.axes[2, 2]) == pytest.approx(1.0)                 # the beam along z, across the tube
    L = scope.vessel_path_length()
    for offset in (0.0, 0.4e-3, 0.8e-3, 1.2e-3, 1.5e-3):
        col, row = cam.project(np.array([[0.0, offset, 0.0]]))[0]
        c, r = int(round(col)), int(round(row))
        # where that pixel centre's ray crosses the tube's axial plane (the isocentre is the origin), and the
        # wall along the beam there by root finding: half the chord (the blobby tube is not exactly `radius`)
        y = abs(r - 127.5) * cam.pixel_size / cam.magnification
        half = brentq(lambda z: wall.zeta(np.array([[0.0, y, z]]))[0], 0.0, 3 * radius)
        # measured: 0.4-1.5 % short (the anti-aliased samples, and the ray's 0.1 degree tilt)
        assert L[r, c] == pytest.approx(2.0 * half, rel=0.02), offset
    # outside the tube: nothing
    col, row = cam.project(np.array([[0.0, 2.5 * radius, 0.0]]))[0]
    assert L[int(round(row)), int(round(col))] == 0.0


@pytest.fixture(scope="module")
def carotid_run():
    sim = Simulation.from_yaml("carotid")
    sim.command(insertion_rate=0.03)
    for _ in range(200):                                   # 60 mm: past the fork into the ICA
        state = sim.step(0.01)
    return sim.scene, state, catheter_radii(sim.scene.rod, state)


def _segment_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    a, ab = polyline[:-1], np.diff(polyline, axis=0)
    t = np.clip(np.einsum("nsi,si->ns", points[:, None] - a[None], ab) / np.einsum("si,si->s", ab, ab), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(foot - points[:, None], axis=2).min(axis=1)


def test_catheter_is_drawn_on_its_projected_centreline(carotid_run):
    scene, state, radii = carotid_run
    scope = Fluoroscope(scene.wall, scene.centerlines, FluoroscopySettings(image_size=(512, 512)))
    A = scope.catheter_attenuation(state.positions, radii)
    projected = scope.camera.project(state.positions)
    rows, cols = np.nonzero(A > 0.5 * np.percentile(A[A > 0], 90))
    drawn = np.stack([cols, rows], axis=1).astype(float)
    assert drawn.shape[0] > 100
    # every strongly drawn pixel within 2 px of the projected centreline ...
    assert _segment_distance(drawn, projected).max() <= 2.0
    # ... and the projected centreline covered: every interior node has a drawn pixel within 2 px
    d = np.linalg.norm(projected[5:-5, None, :] - drawn[None], axis=2).min(axis=1)
    assert d.max() <= 2.0
    # the drawn catheter lies inside the drawn vessel
    L = scope.vessel_path_length()
    assert np.mean(L[rows, cols] > 0) > 0.99
    # the marker band at the tip is the most opaque part
    tip_px = np.round(projected[-1]).astype(int)
    assert A[tip_px[1] - 2:tip_px[1] + 3, tip_px[0] - 2:tip_px[0] + 3].max() > 5 * np.median(A[A > 0])


def test_contrast_is_brighter_inside_the_vessel(carotid_run):
    scene, state, radii = carotid_run
    settings = FluoroscopySettings(image_size=(512, 512), noise=0.02, blur=0.7)
    scope = Fluoroscope(scene.wall, scene.centerlines, settings)
    img = scope.render(state.positions, radii, rng=np.random.default_rng(3)).astype(float)
    cam = scope.camera
    inside, outside = [], []
    every = cam.project(np.concatenate([b.sample(2e-4)[0] for b in scene.centerlines]))
    wide = scope._pixel_radius(scope.camera.isocentre[None], np.array([3.4e-3]))[0]   # the widest lumen, px
    for b in scene.centerlines:
        p, _, r = b.sample(1e-3)
        inside.append(cam.project(p[3:-3]))
        # points 3 radii to the side, kept where their pixel is 3 of the widest lumen's radii from every
        # projected centreline (the out-of-plane ICA loop crosses other branches in projection)
        side = np.cross(np.diff(p, axis=0, append=p[-1:] + (p[-1] - p[-2])), cam.axes[:, 2])
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
        q = cam.project(p + 3.0 * r[:, None] * side)
        far = np.linalg.norm(q[:, None] - every[None], axis=2).min(axis=1) > 3.0 * wide
        outside.append(q[far])
    sample = (lambda px: img[np.clip(np.round(px[:, 1]).astype(int), 0, 511),
                             np.clip(np.round(px[:, 0]).astype(int), 0, 511)])
    lumen, tissue = sample(np.concatenate(inside)), sample(np.concatenate(outside))
    assert lumen.min() > tissue.max()
    assert np.median(lumen) - np.median(tissue) > 100           # of 255
    # inverted: the conventional look, dark contrast on a bright field
    dark = Fluoroscope(scene.wall, scene.centerlines, FluoroscopySettings(image_size=(512, 512), invert=True))
    img = dark.render().astype(float)
    assert img[0, 0] > 230 and np.median(sample(np.concatenate(inside))) < np.median(sample(np.concatenate(outside)))


def test_settings_are_validated():
    with pytest.raises(ValueError, match="fluoroscopy.noise"):
        FluoroscopySettings(noise=-1.0)
    with pytest.raises(ValueError, match="fluoroscopy.background"):
        FluoroscopySettings(background=1.0)
    with pytest.raises(ValueError, match="image_size"):
        Fluoroscope(None, (), FluoroscopySettings(image_size=(4, 4)), frame_points=PLANE)
    with pytest.raises(ValueError, match="nothing to frame"):
        Fluoroscope(None, ())


def test_pinhole_intrinsics_and_source_pose_reproduce_the_projection(rng):
    from msg_tools.convert import camera_info, pose_stamped
    points = rng.uniform(-0.03, 0.03, size=(50, 3))
    cam = CArm.looking_at(points, primary_angle=0.4, secondary_angle=-0.2, image_size=(200, 300))
    g = cam.source_pose
    assert np.allclose(g[:3, :3].T @ g[:3, :3], np.eye(3), atol=1e-12) and np.linalg.det(g[:3, :3]) > 0
    local = (points - g[:3, 3]) @ g[:3, :3]                  # world -> optical frame (z along the beam)
    assert np.all(local[:, 2] > 0)
    pix = local @ cam.intrinsics.T
    assert np.allclose(pix[:, :2] / pix[:, 2:], cam.project(points), rtol=0, atol=1e-9)
    # the same pinhole as sensor_msgs/CameraInfo and the pose as a PoseStamped carry it
    info = camera_info(cam, "c_arm", 123)
    assert (info.height, info.width) == (200, 300) and info.header.frame_id == "c_arm"
    P = np.array(info.p).reshape(3, 4)
    assert np.array_equal(P[:, :3], cam.intrinsics) and np.array_equal(np.array(info.k).reshape(3, 3), cam.intrinsics)
    msg = pose_stamped(g, "world", 123)
    q = np.array([msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w])
    x, y, z, w = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(R, g[:3, :3], atol=1e-12)
    assert np.allclose([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z], cam.source, atol=1e-15)
