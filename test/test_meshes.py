"""Surface-mesh import (STL, OBJ, PLY, VTP) and the blob fit of thesis 4.7.3."""
import numpy as np
import pytest

from catheter_sim_ros import meshes, vessels
from catheter_sim_ros.scene import scene_from_dict


def tube_mesh(radius=2e-3, bend_radius=0.03, n_ring=24, n_len=60):
    """A quarter-torus tube of known radius (open ends) and its centreline."""
    a = np.linspace(0, np.pi / 2, n_len)
    c = np.stack([bend_radius * np.sin(a), np.zeros_like(a), bend_radius * (1 - np.cos(a))], axis=1)
    tan = np.stack([np.cos(a), 0 * a, np.sin(a)], axis=1)
    u = np.tile([0.0, 1.0, 0.0], (n_len, 1))
    w = np.cross(tan, u)
    ang = 2 * np.pi * np.arange(n_ring) / n_ring
    v = (c[:, None, :] + radius * (np.cos(ang)[None, :, None] * u[:, None, :]
                                   + np.sin(ang)[None, :, None] * w[:, None, :])).reshape(-1, 3)
    tris = []
    for i in range(n_len - 1):
        for j in range(n_ring):
            a0, a1 = i * n_ring + j, i * n_ring + (j + 1) % n_ring
            tris += [[a0, a1, a1 + n_ring], [a0, a1 + n_ring, a0 + n_ring]]
    return v, np.array(tris), c


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "vtp"])
def test_formats_round_trip(tmp_path, ext):
    v, t, _ = tube_mesh()
    f = tmp_path / f"tube.{ext}"
    {"stl": meshes.save_stl, "obj": meshes.save_obj, "ply": meshes.save_ply, "vtp": meshes.save_vtp}[ext](f, v, t)
    vv, tt = meshes.load_mesh(f)
    assert vv.shape == v.shape and tt.shape == t.shape
    tol = 1e-8 if ext == "stl" else 0.0                       # STL stores float32
    assert np.abs(vv[tt] - v[t]).max() <= tol or np.abs(np.sort(vv, 0) - np.sort(v, 0)).max() <= tol


def test_ascii_ply_and_mm_scale(tmp_path):
    v, t, _ = tube_mesh()
    f = tmp_path / "tube.ply"
    meshes.save_ply(f, v * 1e3, t, binary=False)
    vv, _ = meshes.load_mesh(f, scale=1e-3)
    assert np.allclose(np.sort(vv, 0), np.sort(v, 0), atol=1e-15)


def test_tube_mesh_fits_within_5_percent_of_its_radius(tmp_path):
    v, t, c = tube_mesh()
    f = tmp_path / "tube.stl"
    meshes.save_stl(f, v, t)
    wall, report = meshes.fit_mesh(*meshes.load_mesh(f))
    assert report.max_error < 0.05 and report.mean_error < report.initial_mean_error
    check = vessels.check_vessel(wall, [vessels.Branch("tube", c[3:-3], 2e-3)])["tube"]   # away from the open ends
    assert check["inside"] and check["max_radius_error"] <= 0.05, check


def test_mesh_vessel_type_in_a_scene(tmp_path):
    v, t, _ = tube_mesh()
    meshes.save_obj(tmp_path / "tube.obj", v, t)
    scene = scene_from_dict({"catheter": {"sections": [{"length": 0.05, "outer_radius": 2.8e-4,
                                                        "youngs_modulus": 3e8}]},
                             "vessel": {"type": "mesh", "path": "tube.obj"}}, base_dir=tmp_path)
    assert scene.wall is not None and scene.wall.zeta(np.array([[0.0, 0.0, 0.0]]))[0] < 0


@pytest.mark.parametrize("content, match", [
    ("", "empty"), ("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0 -1 0\nf 1 2 3\nf 1 2 4\nf 1 2 5\n", "non-manifold"),
    ("v 0 0 0\nv 1 0 0\nf 1 2 7\n", "outside"), ("v 0 0 zero\n", "line 1")])
def test_bad_meshes_are_rejected_with_the_file_and_the_problem(tmp_path, content, match):
    f = tmp_path / "bad.obj"
    f.write_text(content)
    with pytest.raises(ValueError, match=match) as err:
        meshes.load_mesh(f)
    assert "bad.obj" in str(err.value)


def test_unknown_format_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="unknown format"):
        (tmp_path / "x.off").write_text("OFF")
        meshes.load_mesh(tmp_path / "x.off")
    with pytest.raises(ValueError, match="cannot read"):
        meshes.load_mesh(tmp_path / "missing.stl")


def test_vmtk_style_centreline_vtp_round_trip_and_scene(tmp_path):
    branches = vessels.y_bifurcation()
    f = tmp_path / "centerlines.vtp"
    meshes.save_centerline_vtp(f, branches)
    back = meshes.load_centerline_vtp(f)
    assert len(back) == 3
    for a, b in zip(branches, back):
        assert np.array_equal(a.points, b.points) and np.array_equal(a.radii, b.radii)
    scene = scene_from_dict({"catheter": {"sections": [{"length": 0.05, "outer_radius": 2.8e-4,
                                                        "youngs_modulus": 3e8}]},
                             "vessel": {"type": "centerline", "path": "centerlines.vtp"}}, base_dir=tmp_path)
    checks = vessels.check_vessel(scene.wall, branches)
    assert all(c["inside"] and c["max_radius_error"] <= 0.05 for c in checks.values()), checks


def test_centreline_vtp_without_radius_is_rejected(tmp_path):
    f = tmp_path / "c.vtp"
    meshes.save_centerline_vtp(f, vessels.y_bifurcation(), radius_array="Radius")
    with pytest.raises(ValueError, match="MaximumInscribedSphereRadius") as err:
        meshes.load_centerline_vtp(f)
    assert "c.vtp" in str(err.value)
