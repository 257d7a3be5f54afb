import numpy as np
import pytest
from scipy.optimize import brentq

from catheter_sim_ros import surfaces


def _fd_check(wall, pts):
    s = wall.evaluate(pts)
    eps = 1e-7
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        zp, zm = wall.evaluate(pts + e), wall.evaluate(pts - e)
        g_fd = (zp.zeta - zm.zeta) / (2 * eps)
        h_fd = (zp.gradient - zm.gradient) / (2 * eps)
        assert np.allclose(s.gradient[:, i], g_fd, rtol=1e-6, atol=1e-9 * np.abs(s.gradient).max())
        assert np.allclose(s.hessian[:, :, i], h_fd, rtol=1e-5, atol=1e-6 * np.abs(s.hessian).max())


def test_gradient_and_hessian_match_finite_differences(helix_wall, rng):
    pts = surfaces.helix_centerline()[::400] + rng.normal(size=(1, 3)) * 0.01
    _fd_check(helix_wall, pts)
    tube = surfaces.curved_tube()            # culled (many blobs)
    assert not tube.dense
    _fd_check(tube, np.array([[0.01, 0.0, 0.001], [0.03, 0.001, 0.004], [0.04, 0.0, 0.02]]))


def test_sphere_zero_level_set_is_exact():
    w = surfaces.sphere(radius=0.75)
    d = np.array([[0.75, 0, 0], [0, 0.75, 0], [0.3, 0.4, np.sqrt(0.75 ** 2 - 0.25)]])
    assert np.allclose(w.zeta(d), 0.0, atol=1e-15)
    assert w.zeta(np.zeros((1, 3)))[0] < 0 and w.zeta(np.array([[1.0, 0, 0]]))[0] > 0
    s = w.evaluate(np.array([[0.8, 0.0, 0.0]]))
    assert np.allclose(s.normal, [[-1.0, 0.0, 0.0]])
    assert s.distance[0] == pytest.approx(0.05, rel=0.05)     # Taubin ~ true distance near the wall


def _wall_radius(wall, p, t, up):
    n = np.cross(t, up)
    n /= np.linalg.norm(n)
    return brentq(lambda a: wall.zeta((p + a * n)[None])[0], 1e-5, 0.05)


def test_tube_radius_and_inside_along_the_centerline(helix_wall):
    # helix lead-in: straight, radius as built (the thesis helix swells on the inner side of its
    # tight bends, kappa * radius = 0.42, which the blobby model does not compensate)
    line = surfaces.helix_centerline()
    assert np.all(helix_wall.zeta(line[line[:, 0] < 0.7]) < 0)
    for p in line[(line[:, 0] > 0.02) & (line[:, 0] < 0.2)][::100]:
        assert _wall_radius(helix_wall, p, np.array([1.0, 0, 0]), [0, 0, 1.0]) == pytest.approx(0.016, rel=0.05)
    # curved tube: both sides of the bend (in-plane normal) and out of plane
    tube = surfaces.curved_tube(radius=2e-3, bend_radius=0.02)
    a = np.linspace(0.0, np.pi / 2, 7)
    pts = np.stack([0.02 + 0.02 * np.sin(a), 0 * a, 0.02 * (1 - np.cos(a))], axis=1)
    tang = np.stack([np.cos(a), 0 * a, np.sin(a)], axis=1)
    assert np.all(tube.zeta(pts) < 0)
    for p, t in zip(pts, tang):
        for up in ([0, 1.0, 0], [0, 0, 1.0] if abs(t[2]) < 0.9 else [1.0, 0, 0]):
            assert _wall_radius(tube, p, t, up) == pytest.approx(2e-3, rel=0.05)
            assert _wall_radius(tube, p, -t, up) == pytest.approx(2e-3, rel=0.05)


def test_culling_truncation_is_within_its_stated_bound(rng):
    tube = surfaces.curved_tube()
    pts = np.array([[0.03, 0.0, 0.003]]) + rng.normal(size=(200, 3)) * 0.01
    err = np.abs(tube.zeta(pts) - tube.zeta_exact(pts))
    assert err.max() <= tube.truncation_bound


def test_bad_surface_input_is_rejected():
    with pytest.raises(ValueError, match="widths"):
        surfaces.BlobSurface([[0, 0, 0]], [-1.0], 1e-3)
    with pytest.raises(ValueError, match="threshold"):
        surfaces.BlobSurface([[0, 0, 0]], [1.0], 0.0)
    with pytest.raises(ValueError, match="centre"):
        surfaces.tube_from_centerline([[0, 0, 0]], 1e-3)


def test_isosurface_of_a_sphere_is_watertight_outward_and_accurate():
    wall = surfaces.sphere(radius=0.75)
    V, T = surfaces.isosurface(wall, [-0.8] * 3, [0.8] * 3, spacing=0.04)
    assert np.abs(np.linalg.norm(V, axis=1) - 0.75).max() < 1e-9
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    volume = np.einsum("ti,ti->t", a, np.cross(b, c)).sum() / 6.0      # > 0 only if wound outwards
    assert area == pytest.approx(4 * np.pi * 0.75 ** 2, rel=5e-3)
    assert volume == pytest.approx(4 / 3 * np.pi * 0.75 ** 3, rel=5e-3)
    edges = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert np.all(count == 2)                                            # closed, manifold


def test_marching_cubes_table_cuts_every_crossed_edge_once_per_loop():
    """The derived case table: for every corner pattern the triangles use exactly the cube edges whose
    corners differ, no triangle repeats an edge, and there are at most 5 triangles (as in the classic
    table); the all-inside and all-outside cases are empty."""
    from catheter_sim_ros.surfaces import _EDGES, _mc_cases

    cases = _mc_cases()
    for case, table in enumerate(cases):
        ins = np.array([(case >> c) & 1 for c in range(8)])
        cut = set(np.flatnonzero(ins[_EDGES[:, 0]] != ins[_EDGES[:, 1]]).tolist())
        assert set(table.ravel().tolist()) == cut, case
        assert all(len(set(t)) == 3 for t in table.tolist()) and len(table) <= 5, case
    assert len(cases[0]) == 0 and len(cases[255]) == 0


def test_isosurface_is_closed_through_saddles(rng):
    """Random overlapping blobs (merging and splitting lumps, ambiguous cube faces): every mesh edge is
    shared by exactly two triangles, and the enclosed volume matches a Monte Carlo estimate."""
    centers = rng.uniform(-0.5, 0.5, size=(25, 3))
    wall = surfaces.BlobSurface(centers, rng.uniform(0.08, 0.15, size=25), 0.1)
    V, T = surfaces.isosurface(wall, [-1.0] * 3, [1.0] * 3, spacing=0.03)
    edges = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert len(T) > 1000 and np.all(count == 2)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    volume = np.einsum("ti,ti->t", a, np.cross(b, c)).sum() / 6.0          # > 0: wound out of zeta < 0
    samples = rng.uniform(-1.0, 1.0, size=(200_000, 3))
    inside = (wall.zeta(samples) < 0).mean() * 8.0                        # +-0.5 % (1 sigma)
    assert volume == pytest.approx(inside, rel=0.02)


def test_isosurface_vertices_lie_on_the_tube_wall():
    tube = surfaces.curved_tube()
    V, T = surfaces.isosurface(tube, [0.0, -3e-3, -3e-3], [0.03, 3e-3, 6e-3], spacing=2.5e-4)
    assert len(T) > 1000
    s = tube.evaluate(V, hessian=False)
    assert np.abs(s.distance).max() < 1e-4 * 2e-3                        # projected onto zeta = 0
    with pytest.raises(ValueError, match="upper > lower"):
        surfaces.isosurface(tube, [0, 0, 0], [0, 0, 0])


def test_blob_files_round_trip_and_bad_files_are_named(tmp_path, rng):
    tube = surfaces.curved_tube()
    path = tmp_path / "tube.blobs"
    surfaces.save_blobs(tube, path)
    back = surfaces.load_blobs(path)
    assert np.array_equal(back.centers, tube.centers) and np.array_equal(back.widths, tube.widths)
    assert back.threshold == tube.threshold
    pts = rng.normal(size=(20, 3)) * 0.01
    assert np.array_equal(back.zeta(pts), tube.zeta(pts))
    bad = tmp_path / "bad.csv"
    bad.write_text("0 0 0 0.001\n1 2 3\n")
    with pytest.raises(ValueError, match=r"bad.csv.*line 2: 3 columns, expected 4"):
        surfaces.load_blobs(bad, threshold=1e-3)
    bad.write_text("0 0 0 -0.001\n")
    with pytest.raises(ValueError, match=r"line 1: values must be finite and the width > 0"):
        surfaces.load_blobs(bad, threshold=1e-3)
    bad.write_text("0 0 0 0.001\n")
    with pytest.raises(ValueError, match="no '# threshold:' line"):
        surfaces.load_blobs(bad)
    bad.write_text("# only a comment\n")
    with pytest.raises(ValueError, match="no blob rows"):
        surfaces.load_blobs(bad, threshold=1e-3)
    with pytest.raises(ValueError, match="cannot be read"):
        surfaces.load_blobs(tmp_path / "missing.blobs")


def test_tapered_vessel_from_centerline_csv_matches_its_radius_profile(tmp_path):
    x = np.linspace(0.0, 0.06, 61)
    pts = np.stack([x, 0.01 * np.sin(20 * x), 0 * x], axis=1)          # gently curved, kappa*a <= 0.012
    radii = 3e-3 - 1.5e-3 * x / 0.06
    path = tmp_path / "line.csv"
    surfaces.save_centerline_csv(path, pts, radii)
    P, R = surfaces.load_centerline_csv(path)
    assert np.array_equal(P, pts) and np.array_equal(R, radii)         # round trip
    wall = surfaces.vessel_from_centerline(P, R)
    assert np.all(wall.zeta(pts[2:-2]) < 0)
    tang = np.gradient(pts, axis=0)
    for i in range(5, 56, 10):
        r = _wall_radius(wall, pts[i], tang[i], [0.0, 0.0, 1.0])
        assert r == pytest.approx(radii[i], rel=0.05)


@pytest.mark.parametrize("text,match", [
    ("x,y,z,radius\n0,0,0,0.001\n", "at least two points"),
    ("0,0,0,0.001\n1,0,0\n", r"line 2: 3 columns, expected 4"),
    ("0,0,0,0.001\n1,0,0,nan\n", r"line 2: values must be finite and the radius > 0"),
    ("0,0,0,0.001\n1,0,0,-1\n", r"line 2: values must be finite and the radius > 0"),
    ("0,0,0,0.001\n1,0,zero,1\n", r"line 2: non-numeric"),
])
def test_bad_centerline_files_name_file_and_line(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match="bad.csv.*" + match):
        surfaces.load_centerline_csv(path)


@pytest.mark.parametrize("builder", [surfaces.helix_tube, surfaces.curved_tube])
def test_masked_hessian_equals_full_hessian_where_asked(builder, rng):
    wall = builder()
    pts = wall.centers[rng.integers(0, wall.n_blobs, 40)] + rng.normal(size=(40, 3)) * 1e-3
    full = wall.evaluate(pts, hessian=True)
    mask = rng.random(40) < 0.5
    part = wall.evaluate(pts, hessian=mask)
    assert np.allclose(part.hessian[mask], full.hessian[mask], rtol=1e-12, atol=0)
    assert np.all(part.hessian[~mask] == 0.0)
    fn = wall.evaluate(pts, hessian=lambda z, g: z > 0)
    assert np.allclose(fn.hessian[full.zeta > 0], full.hessian[full.zeta > 0], rtol=1e-12, atol=0)


def test_ray_distance_is_the_depth_several_blob_widths_from_a_thin_wall():
    """The thesis' distance (4.32)-(4.34) in a 0.5 mm tube: to 10 nm at 0.05-0.34 mm inside and 0.1 mm outside,
    where Taubin's estimate reads 61 % short at 0.34 mm (it needs more than the three iterations of a point within
    a blob width); a point whose ray misses the wall keeps the Taubin estimate."""
    from catheter_sim_ros.surfaces import ray_distance, straight_tube
    tube = straight_tube((-0.01, 0.0, 0.0), (1.0, 0.0, 0.0), 0.02, radius=0.5e-3)
    pts = np.array([[0.0, 0.16e-3, 0.0], [0.0, 0.0, 0.3e-3], [0.0, 0.45e-3, 0.0], [0.0, 0.0, 0.6e-3]])
    depth = np.array([-0.34e-3, -0.2e-3, -0.05e-3, 0.1e-3])
    np.testing.assert_allclose(ray_distance(tube, pts), depth, atol=1e-8)
    sample = tube.evaluate(pts, hessian=False)
    assert sample.distance[0] > 0.5 * depth[0]                      # Taubin: the wall at less than half the distance
    # near the axis, where the field has its dip, the one-sided march still lands on the near wall
    near_axis = np.array([[0.0, 0.03e-3, 0.0], [0.0, 0.0, 0.06e-3], [0.0, -0.1e-3, 0.0]])
    np.testing.assert_allclose(ray_distance(tube, near_axis), [-0.47e-3, -0.44e-3, -0.40e-3], atol=1e-7)
    # on the axis the normal is undefined (zero gradient) and along it there is no wall: the estimate is kept
    axis = np.array([[0.0, 0.0, 0.0]])
    got = ray_distance(tube, axis)
    s = tube.evaluate(axis, hessian=False)
    assert got[0] == s.zeta[0] / max(s.grad_norm[0], 1e-300)


def test_ray_distance_brackets_a_ray_that_crosses_the_wall_where_the_field_is_flat():
    """A lumen point near the axis of the AneuRisk65 C0007 internal carotid (fitted from its published
    centreline), where the field is nearly flat along the normal: Newton's second step overshoots the wall by
    10 cm, and from there the march went on to overflow ("overflow encountered in divide" in one real-anatomy
    bench run). Bracketed once it has crossed, the ray lands, the NumPy loop and the kernel alike, on a root of
    zeta between the point and the overshoot; a point far from every blob still misses and keeps the Taubin
    estimate, with no overflow."""
    import warnings
    from catheter_sim_ros.real_anatomy import fit_real_case
    from catheter_sim_ros.surfaces import ray_distance, ray_landing, straight_tube
    wall = fit_real_case("C0007")[0]
    point = np.array([[0.050753307, 0.006436933, 0.046757287]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sample = wall.evaluate(point, hessian=False)
        assert sample.zeta[0] < 0.0                                   # in the lumen
        got = ray_distance(wall, point, sample)
        w = -sample.gradient / sample.grad_norm[:, None]
        # the contact law's march (the kernel, over the blobs within their cut-offs; this small wall's NumPy
        # evaluation sums every blob in full): the landing moves by the cut-offs' truncation, < 1 um
        marched = [ray_landing(wall, point, sample, pairs=wall.pairs_near(point, 0.2), reach=0.2, compiled=compiled)
                   for compiled in (False, True)]
    assert all(m.landed[0] and m.offset[0] == pytest.approx(got[0], abs=1e-6) for m in marched)
    assert -0.11 < got[0] < 0.0 and got[0] != sample.zeta[0] / sample.grad_norm[0]
    assert abs(wall.evaluate(point + got[0] * w, hessian=False).zeta[0]) <= 1e-9 * wall.threshold
    tube = straight_tube((-0.01, 0.0, 0.0), (1.0, 0.0, 0.0), 0.02, radius=0.5e-3)
    far = np.array([[0.0, 0.3, 0.0], [0.5, 0.0, 0.2]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = ray_distance(tube, far)
    s = tube.evaluate(far, hessian=False)
    np.testing.assert_array_equal(got, s.zeta / np.maximum(s.grad_norm, 1e-300))


def test_ray_landing_kernel_equals_the_numpy_loop_and_the_reach_cache_does_not_show(rng):
    """The compiled ray march (contact.distance: ray) lands where the NumPy loop does, stops below a floor and
    outside its reach as that does, and pairs from the reach cache after a small move give the field of a fresh
    search bit for bit."""
    from catheter_sim_ros.surfaces import ray_landing, select_pairs, straight_tube
    tube = straight_tube((-0.05, 0.0, 0.0), (1.0, 0.0, 0.0), 0.1, radius=0.5e-3)
    assert not tube.dense                      # a neighbour search, not all pairs
    M = 40
    angle = rng.uniform(0, 2 * np.pi, M)
    radial = rng.uniform(0.1e-3, 0.65e-3, M)
    pts = np.column_stack([rng.uniform(-2e-3, 2e-3, M), radial * np.cos(angle), radial * np.sin(angle)])
    sample = tube.evaluate(pts, hessian=False)
    floor = np.full(M, -0.3e-3)
    reach = 0.4e-3
    pairs = tube.ray_pairs(pts, reach)
    fast = ray_landing(tube, pts, sample, pairs=pairs, floor=floor, reach=reach, compiled=True)
    ref = ray_landing(tube, pts, sample, pairs=pairs, floor=floor, reach=reach, compiled=False)
    assert np.array_equal(fast.landed, ref.landed) and np.array_equal(fast.below, ref.below)
    assert fast.landed.sum() > 10 and fast.below.sum() > 3
    # a point in the wall is never called below its floor, whatever its Newton iterates cross on the way (a
    # floor above every offset: the points in the lumen stop there, those in the wall land)
    for compiled in (True, False):
        high = ray_landing(tube, pts, sample, pairs=pairs, floor=1.0, reach=reach, compiled=compiled)
        wall_side = sample.zeta > 0
        assert wall_side.sum() >= 3 and np.all(high.landed[wall_side]) and not np.any(high.below[wall_side])
        assert np.all(high.below[~wall_side])
    # a ray that leaves a smaller reach stops, not landed, in both
    short = [ray_landing(tube, pts, sample, pairs=pairs, reach=0.1e-3, compiled=c) for c in (True, False)]
    assert np.array_equal(short[0].landed, short[1].landed) and 3 <= short[0].landed.sum() <= M - 3
    np.testing.assert_allclose(fast.offset[fast.landed], ref.offset[ref.landed], rtol=0, atol=1e-15)
    np.testing.assert_allclose(fast.gradient[fast.landed], ref.gradient[ref.landed], rtol=1e-12, atol=0)
    # landed on the tube: |r + o w| is the radius
    w = sample.normal
    np.testing.assert_allclose(np.linalg.norm((pts + fast.offset[:, None] * w)[fast.landed, 1:], axis=1), 0.5e-3,
                               rtol=2e-3)
    moved = pts + rng.normal(size=pts.shape) * 1e-5
    cached = tube.ray_pairs(moved, reach)
    assert cached is pairs                     # the move is well inside the margin
    fresh = tube.pairs_near(moved, reach)
    rows = np.arange(M)
    a = tube.evaluate(moved, hessian=False, pairs=select_pairs(cached, rows))
    b = tube.evaluate(moved, hessian=False, pairs=fresh)
    assert np.array_equal(a.zeta, b.zeta) and np.array_equal(a.gradient, b.gradient)
