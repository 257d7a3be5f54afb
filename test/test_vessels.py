"""Vessel library: every builder's wall at the nominal radius and no pockets; the carotid scene's
branch is chosen by the base rotation."""
import numpy as np
import pytest

from catheter_sim_ros import Simulation, surfaces, vessels
from catheter_sim_ros.contact import surface_penetration


def _tube_branches():
    line = np.stack([np.linspace(0, 0.05, 20), np.zeros(20), np.zeros(20)], axis=1)
    a = np.linspace(0.0, np.pi / 2, 60)
    bend = np.stack([0.02 * np.sin(a), np.zeros_like(a), 0.02 * (1 - np.cos(a))], axis=1)
    helix = surfaces.helix_centerline()[::40]
    return {"straight_tube": [vessels.Branch("tube", line, 2e-3)],
            "curved_tube": [vessels.Branch("tube", bend, 2e-3)],
            "helix_tube": [vessels.Branch("tube", helix, 0.016)]}


BUILDERS = {"y_bifurcation": vessels.y_bifurcation, "carotid_bifurcation": vessels.carotid_bifurcation,
            "aortic_arch_I": lambda: vessels.aortic_arch("I"), "aortic_arch_II": lambda: vessels.aortic_arch("II"),
            "aortic_arch_III": lambda: vessels.aortic_arch("III"), "carotid_siphon": vessels.carotid_siphon,
            "carotid_siphon_tortuous": lambda: vessels.carotid_siphon(1.25),
            **{k: (lambda v=v: v) for k, v in _tube_branches().items()}}


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_fitted_wall_is_at_the_nominal_radius_and_the_centreline_inside(name):
    branches = BUILDERS[name]()
    wall, report = vessels.vessel_tree(branches, name=name)
    checks = vessels.check_vessel(wall, branches)
    for branch, c in checks.items():
        assert c["inside"], (name, branch, c)
        assert c["samples"] > 5
        assert c["max_radius_error"] <= 0.05, (name, branch, c)
    assert report.max_error < report.initial_max_error


def test_unfitted_helix_swells_and_the_fit_removes_it():
    branches = _tube_branches()["helix_tube"]
    raw, _ = vessels.vessel_tree(branches, fit=False)
    assert vessels.check_vessel(raw, branches)["tube"]["max_radius_error"] > 0.05   # the known swelling


def test_sphere_builder_is_exact():
    wall = surfaces.sphere(radius=0.02)
    pts = np.random.default_rng(1).normal(size=(50, 3))
    pts = 0.02 * pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.abs(wall.zeta(pts)).max() < 1e-12


@pytest.mark.parametrize("name, build", [
    ("carotid_bifurcation", vessels.carotid_bifurcation), ("y_bifurcation", vessels.y_bifurcation),
    ("aortic_arch_I", lambda: vessels.aortic_arch("I")), ("aortic_arch_II", lambda: vessels.aortic_arch("II")),
    ("aortic_arch_III", lambda: vessels.aortic_arch("III"))])
def test_shipped_blob_sets_match_their_builders(name, build):
    """The fitted sets the scenes load, evaluated as the solver does (per-blob cut-offs)."""
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / "config" / "vessels" / f"{name}.blobs"
    wall = surfaces.load_blobs(path)
    checks = vessels.check_vessel(wall, build())
    assert all(c["inside"] and c["max_radius_error"] <= 0.05 for c in checks.values()), checks


def test_bad_branches_are_rejected():
    with pytest.raises(ValueError, match="n >= 2"):
        vessels.Branch("b", [[0, 0, 0]], 1e-3)
    with pytest.raises(ValueError, match="radii finite and > 0"):
        vessels.Branch("b", [[0, 0, 0], [1, 0, 0]], [1e-3, -1e-3])
    with pytest.raises(ValueError, match="radii finite and > 0"):
        vessels.Branch("b", [[0, 0, 0], [1, 0, 0]], [np.nan, 1e-3])
    with pytest.raises(ValueError, match="arch_type"):
        vessels.aortic_arch("IV")


def _nearest_branch(p, branches):
    d = {b.name: np.linalg.norm(b.sample(2e-4)[0] - p, axis=1).min() for b in branches}
    return min(d, key=d.get)


@pytest.mark.parametrize("rotation, expected", [(0.0, "internal_carotid"), (np.pi, "external_carotid")])
def test_carotid_branch_is_chosen_by_base_rotation(rotation, expected):
    sim = Simulation.from_yaml("carotid")
    sim.move_to(rotation=rotation)
    rod, wall = sim.scene.rod, sim.scene.wall
    worst = relaxing = 0.0
    for _ in range(450):                               # 60 mm at 20 mm/s, and the ticks held by relaxations
        sim.command(insertion_rate=min(0.02, (0.065 - sim.state.inserted_length) / 0.01))
        st = sim.step(0.01)
        assert st.converged or st.relaxing, st.message
        # the catheter surface's penetration along the whole rod (every 50 um), not only at the contact nodes
        _, gaps = surface_penetration(wall, rod, st.arc_length, st.positions, st.inserted_length, sample_spacing=5e-5)
        depth = float(np.max(gaps))
        if st.relaxing:
            relaxing = max(relaxing, depth)
        else:
            worst = max(worst, depth)
        if st.converged and st.inserted_length >= 0.065 - 1e-12:
            break
    assert st.converged and st.inserted_length == pytest.approx(0.065)
    branches = vessels.carotid_bifurcation()
    assert _nearest_branch(st.tip_position, branches) == expected
    # stays inside: at the end every node is within 1 % of the smallest radius of the wall (penalty contact lets a
    # touching node sit a few micrometres outside zeta = 0); on the way, the surface stays within 5 %: where the
    # shaft rides the carina (a sharp convex wedge) the wedge pokes 0.09 mm (4 %) between two contact nodes on
    # either contact grid (a node-only check never saw it), and a node sitting on it carries the push with the
    # penalty's compliance (58 um at 58 mN on the fixed grid); while a fold relaxes, the damped flow starts from
    # the old shape at the new insertion and may sink deeper for a few ticks
    ev = wall.evaluate(st.positions, hessian=False)
    distance = ev.zeta / np.linalg.norm(ev.gradient, axis=1)
    assert distance.max() < 0.01 * 2.15e-3 and worst < 0.05 * 2.15e-3, (distance.max(), worst)
    assert relaxing < 0.05 * 2.15e-3


@pytest.mark.parametrize("tortuosity", [0.5, 1.0, 1.25])
def test_siphon_is_tortuous_but_does_not_touch_itself(tortuosity):
    """The anterior genu has kappa a = 0.54 x tortuosity (the petrous turn, 0.38, is the tightest below 0.7),
    while no two parts of the vessel more than 12 mm apart along it overlap."""
    (branch,) = vessels.carotid_siphon(tortuosity)
    p, r, s = branch.points, branch.radii, branch.arc
    t = np.diff(p, axis=0)
    ds = np.linalg.norm(t, axis=1)
    t /= ds[:, None]
    kappa = np.linalg.norm(np.diff(t, axis=0), axis=1) / (0.5 * (ds[1:] + ds[:-1]))
    assert (kappa * r[1:-1]).max() == pytest.approx(max(1.9e-3 * tortuosity / 3.5e-3, 0.38), rel=0.05)
    gap = np.linalg.norm(p[:, None] - p[None, :], axis=2) - (r[:, None] + r[None, :])
    far = np.abs(s[:, None] - s[None, :]) > 0.012
    assert gap[far].min() > 0.0


def test_siphon_scene_type_checks_its_tortuosity():
    from catheter_sim_ros.scene import scene_from_dict
    cat = {"sections": [{"length": 0.05, "outer_radius": 2.8e-4, "youngs_modulus": 3e8}]}
    with pytest.raises(ValueError, match=r"vessel\.tortuosity: must be"):
        scene_from_dict({"catheter": cat, "vessel": {"type": "carotid_siphon", "tortuosity": 3}})


def test_polyline_points_and_projections_on_a_bent_line():
    """polylines: points at arc lengths (clamped, scalar or array) and nearest points, on an L of legs 3 and 4."""
    from catheter_sim_ros.polylines import arc_length, polyline_at, project_polyline
    pts = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    arc = arc_length(pts)
    assert arc.tolist() == [0.0, 3.0, 7.0]
    assert polyline_at(arc, pts, 5.0).tolist() == [3.0, 2.0, 0.0]
    got = polyline_at(arc, pts, np.array([-1.0, 1.5, 9.0]))
    assert got.shape == (3, 3) and got.tolist() == [[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [3.0, 4.0, 0.0]]
    seg, t, foot, d = project_polyline(pts, np.array([[1.0, -2.0, 0.0], [5.0, 3.0, 0.0]]))
    assert seg.tolist() == [0, 1] and np.allclose(t, [1 / 3, 0.75])
    assert np.allclose(foot, [[1.0, 0.0, 0.0], [3.0, 3.0, 0.0]]) and np.allclose(d, [2.0, 2.0])


def test_wall_depth_of_a_union_of_tubes():
    """VesselGraph.wall_depth: distance to the tube wall, positive outside; a fork's tubes make one lumen."""
    from catheter_sim_ros.vessel_graph import VesselGraph
    x = np.linspace(0.0, 0.01, 11)
    trunk = vessels.Branch("trunk", np.stack([x, 0 * x, 0 * x], axis=1), 2e-3)
    side = vessels.Branch("side", np.stack([0 * x + 0.01, x, 0 * x], axis=1), np.linspace(1e-3, 0.5e-3, 11))
    graph = VesselGraph([trunk, side])
    q = np.array([[0.005, 0.003, 0.0], [0.005, 0.0, 0.0], [-0.004, 0.0, 0.0],     # trunk: 1 mm out, axis, cap
                  [0.010, 0.005, 0.0005], [0.011, 0.008, 0.0],     # the tapered side branch: inside, outside
                  [0.009, 0.001, 0.0]])                  # 0.05 mm outside the side branch, in the trunk: inside
    np.testing.assert_allclose(graph.wall_depth(q), [1e-3, -2e-3, 2e-3, -0.25e-3, 0.4e-3, -1e-3], atol=1e-12)
    # the carotid builder: on the common carotid's axis minus its radius, on its wall 0
    graph = VesselGraph(vessels.carotid_bifurcation())
    ring = np.array([[0.02, 3.4e-3 * np.cos(a), 3.4e-3 * np.sin(a)] for a in np.linspace(0, 2 * np.pi, 9)])
    np.testing.assert_allclose(graph.wall_depth(np.vstack([[0.02, 0.0, 0.0], ring])), [-3.4e-3] + [0.0] * 9,
                               atol=1e-12)
