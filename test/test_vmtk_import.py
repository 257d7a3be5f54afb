"""VMTK files as VMTK writes them: VTP in every VTK XML encoding (appended, base64 or raw, zlib-compressed,
UInt32/UInt64 headers), centreline networks split into a tree, CSV networks, and unit warnings.

The fixtures in test/data were written by VTK 9.7.2 itself (test/data/make_vmtk_fixtures.py), so the reader
is checked against an independent writer; the CSV holds the same lines as text.
"""
import warnings
from pathlib import Path

import numpy as np
import pytest

from catheter_sim_ros import Simulation, surfaces, vessels
from catheter_sim_ros.meshes import check_mesh, load_centerline_vtp, load_mesh
from catheter_sim_ros.vtk_xml import read_polydata

DATA = Path(__file__).resolve().parent / "data"
ENCODINGS = ["vmtk_network_mm.vtp", "vmtk_network_mm_raw.vtp", "vmtk_network_mm_binary.vtp",
             "vmtk_network_mm_uint64.vtp"]


def _csv_lines():
    p, r = surfaces.load_centerline_csv(DATA / "vmtk_network_mm.csv")
    return vessels.split_concatenated(p, r)


@pytest.mark.parametrize("name", ENCODINGS)
def test_every_vtk_encoding_reads_the_values_vtk_wrote(name):
    """Appended base64 + zlib (VMTK's default), raw appended, inline uncompressed, UInt64 headers with many
    compression blocks: the same points and radii, equal to the CSV's to its 4 decimals."""
    poly = read_polydata(DATA / name)
    assert len(poly.lines) == 3 and poly.points.shape == (270, 3)
    radius = poly.point_data["MaximumInscribedSphereRadius"]
    for idx, (p, r) in zip(poly.lines, _csv_lines()):
        np.testing.assert_allclose(poly.points[idx], p, atol=6e-5)
        np.testing.assert_allclose(radius[idx], r, atol=6e-5)
    reference = read_polydata(DATA / ENCODINGS[0])
    assert np.array_equal(poly.points, reference.points)


def test_network_splits_into_a_tree_at_its_bifurcations():
    """Three inlet-to-outlet lines overlapping from the inlet become the trunk (kept whole) and two side
    branches that start where they leave it (the synthetic network bifurcates at x = 30 mm and 15 mm), not
    three tubes back to the inlet."""
    branches = load_centerline_vtp(DATA / "vmtk_network_mm.vtp", scale=1e-3)
    assert [b.name for b in branches] == ["line_0", "line_1", "line_2"]
    trunk = branches[0]
    assert trunk.points.shape[0] == 105
    for branch, fork in zip(branches[1:], ([0.030, 0, 0], [0.015, 0, 0])):
        start = branch.points[0]
        assert np.linalg.norm(start - fork) <= 2 * branch.radii[0], (branch.name, start)
        # beyond its first point the side branch stays off the trunk's centreline
        d = np.min(np.linalg.norm(branch.points[1:, None, :] - trunk.points[None, :, :], axis=2), axis=1)
        assert np.all(d > vessels.SHARED_TRUNK_FRACTION * branch.radii[1:])
    # the CSV export of the same network (lines one after the other, each from the inlet) gives the same tree
    from_csv = vessels.centerline_tree([(p * 1e-3, r * 1e-3) for p, r in _csv_lines()])
    assert [b.points.shape[0] for b in from_csv] == [b.points.shape[0] for b in branches]
    for a, b in zip(from_csv, branches):
        np.testing.assert_allclose(a.points, b.points, atol=1e-7)


def test_branch_extracted_centrelines_use_their_group_ids():
    branches = load_centerline_vtp(DATA / "vmtk_branches_mm.vtp", scale=1e-3)
    assert [b.name for b in branches] == ["group_0", "group_1", "group_2", "group_3", "group_4"]


def test_data_in_mm_without_scale_is_warned_about():
    with pytest.warns(UserWarning, match=r"outside the 0\.1-20 mm .*scale: 0\.001"):
        load_centerline_vtp(DATA / "vmtk_network_mm.vtp")
    with pytest.warns(UserWarning, match="across after scale 1.*scale: 0.001"):
        load_mesh(DATA / "vmtk_tube_surface_mm.vtp")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_centerline_vtp(DATA / "vmtk_network_mm.vtp", scale=1e-3)
        load_mesh(DATA / "vmtk_tube_surface_mm.vtp", scale=1e-3)


def test_compressed_surface_vtp_is_a_closed_tube():
    v, t = load_mesh(DATA / "vmtk_tube_surface_mm.vtp", scale=1e-3)
    assert t.shape == (1484, 3)
    check_mesh(v, t)                                              # closed and manifold
    side = (v[:, 0] > 1e-4) & (v[:, 0] < 0.0299)
    np.testing.assert_allclose(np.linalg.norm(v[side, 1:], axis=1), 2e-3, rtol=1e-6)


def test_broken_files_name_the_file_and_the_problem(tmp_path):
    good = (DATA / "vmtk_network_mm.vtp").read_bytes()
    cut = tmp_path / "cut.vtp"
    cut.write_bytes(good[:len(good) - 2000] + b"\n</AppendedData></VTKFile>\n")
    with pytest.raises(ValueError, match=r"centreline '.*cut\.vtp': DataArray '.*': cannot decode"):
        load_centerline_vtp(cut)
    with pytest.raises(ValueError, match=r"centreline '.*surface_mm\.vtp': no Lines \(a surface mesh\?"):
        load_centerline_vtp(DATA / "vmtk_tube_surface_mm.vtp")
    bad = tmp_path / "bad.vtp"
    bad.write_text('<VTKFile type="PolyData" compressor="vtkLZ4DataCompressor"><PolyData/></VTKFile>')
    with pytest.raises(ValueError, match="bad.vtp.*vtkLZ4DataCompressor"):
        load_mesh(bad)


def test_a_scene_on_the_vmtk_network_runs(tmp_path):
    """The network as a scene's vessel (VTP in mm, ``scale: 0.001``): fitted, the wall within 5 % of the radius
    on every branch, and a catheter advanced along the trunk converges."""
    sim = Simulation.from_dict({
        "catheter": {"sections": [{"length": 0.06, "outer_radius": 2.8e-4, "youngs_modulus": 3e8}]},
        "model": {"strains": "kirchhoff", "modes": 6},
        "vessel": {"type": "centerline", "path": str(DATA / "vmtk_network_mm.vtp"), "scale": 0.001},
        "insertion": {"point": [0.001, 0, 0], "direction": [1, 0, 0], "initial_length": 0.005}})
    branches = load_centerline_vtp(DATA / "vmtk_network_mm.vtp", scale=1e-3)
    checks = vessels.check_vessel(sim.scene.wall, branches)
    assert all(c["inside"] and c["max_radius_error"] <= 0.05 for c in checks.values()), checks
    sim.command(insertion_rate=0.02)
    for _ in range(100):
        st = sim.step(0.01)
        assert st.converged
    assert st.inserted_length == pytest.approx(0.025)
