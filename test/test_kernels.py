"""The compiled kernels (numba) against the NumPy code they replace in the hot path, which stays the reference.

Kinematics, the generalised force, the wrench Hessian, the blob field and the contact law must agree to rounding
on a rod with sections and a pre-shaped tip (so the reference strain, the compliance weights and large segment
twists are exercised), on a straight rod (the Taylor branch of the exponential), at points in every regime of
the blob culling (inside the taper, in the window, beyond the cut-off) and at nodes in every regime of the
contact law."""
from dataclasses import replace

import numpy as np
import pytest

from catheter_sim_ros import Simulation, _kernels, surfaces
from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.collocation import DynamicCollocation
from catheter_sim_ros.kinematics import base_pose, build_grid, forward, generalized_force, transmitted_wrench_hessian
from catheter_sim_ros.rod import RodModel


def test_numba_kernels_are_installed_and_used_by_default():
    """numba is an install requirement: without it the solver silently runs 3-5.6x slower per Newton iteration
    (``python -m bench run evaluation_cost``)."""
    assert _kernels.AVAILABLE


def _cases(rng):
    sim = Simulation.from_yaml("carotid")            # sections and a J tip, the default catheter
    rod, basis = sim.stepper.rod.rod, sim.stepper.rod.basis
    straight = RodModel.uniform(0.5, outer_radius=1e-3, youngs_modulus=1e9)
    out = []
    for model, b, L, scale in ((rod, basis, 0.06, 20.0), (rod, basis, 0.011, 60.0),
                               (straight, StrainBasis(5), 0.43, 1e-5), (straight, StrainBasis(5), 0.43, 2.0)):
        grid = build_grid(model, b, L, 30, fixed=True)
        q = rng.normal(size=b.size) * scale
        g0 = base_pose(rng.normal(size=3) * 0.01, np.eye(3), rng.uniform(-np.pi, np.pi))
        out.append((grid, q, g0))
    return out


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def test_compiled_kinematics_and_wrench_hessian_equal_the_numpy_reference(rng):
    for grid, q, g0 in _cases(rng):
        fast = forward(q, grid, g0, compiled=True)
        ref = forward(q, grid, g0, compiled=False)
        assert fast.terms == ref.terms
        for name in ("g", "Omega", "xi_g", "S", "B", "C", "J"):
            assert _rel(getattr(fast, name), getattr(ref, name)) < 1e-13, name
        poses = forward(q, grid, g0, derivatives=False, compiled=True)
        assert _rel(poses.g, ref.g) < 1e-13 and poses.J is None
        W = rng.normal(size=(grid.n_segments, 6)) * np.array([1e-3] * 3 + [1.0] * 3)
        # the residual's generalised force without the Jacobians, against sum_i C_i^T W_i
        Q_ref = np.einsum("iak,ia->k", ref.C, W)
        assert _rel(generalized_force(forward(q, grid, g0, derivatives=False), grid, W, compiled=True), Q_ref) < 1e-13
        assert _rel(generalized_force(ref, grid, W, compiled=False), Q_ref) == 0.0
        T_fast = transmitted_wrench_hessian(ref, grid, W, compiled=True)
        T_ref = transmitted_wrench_hessian(ref, grid, W, compiled=False)
        assert _rel(T_fast, T_ref) < 1e-12


@pytest.mark.parametrize("wall_of", [surfaces.curved_tube, lambda: Simulation.from_yaml("carotid").stepper.rod.wall])
def test_compiled_blob_field_equals_the_numpy_reference(wall_of, rng):
    wall = wall_of()
    assert not wall.dense                            # the culled field (a dense one is not compiled)
    centre = wall.centers[rng.integers(0, wall.n_blobs, 60)]
    # on the centreline, near the wall, and far enough out that pairs fall in the window or beyond the cut-off
    spread = np.repeat([1e-4, 2e-3, 0.3 * wall.cutoff], 20)[:, None]
    pts = centre + rng.normal(size=(60, 3)) * spread
    pi, bj = wall._pairs(pts)
    r2 = np.sum((pts[pi] - wall.centers[bj]) ** 2, axis=1)
    in_window = (r2 > wall._blob_taper2[bj]) & (r2 < wall._blob_cutoff2[bj])
    assert in_window.any() and (r2 >= wall._blob_cutoff2[bj]).any()    # every regime is exercised
    for hessian in (True, False, rng.random(60) < 0.5, lambda z, g: z > -1e-3):
        fast = wall.evaluate(pts, hessian=hessian, compiled=True)
        ref = wall.evaluate(pts, hessian=hessian, compiled=False)
        assert _rel(fast.zeta, ref.zeta) < 1e-13
        assert _rel(fast.gradient, ref.gradient) < 1e-12
        if ref.hessian is None:
            assert fast.hessian is None
        else:
            assert _rel(fast.hessian, ref.hessian) < 1e-12
            np.testing.assert_array_equal(fast.hessian == 0.0, ref.hessian == 0.0)   # the same rows masked


@pytest.mark.parametrize("compiled", [True, False])
def test_a_factored_strain_basis_gives_the_dense_kinematics(compiled, rng):
    """The collocation's grid keeps Phi_g factored (strain_shapes): its strains, poses and Jacobians are those of
    the dense Phi_g, by both the kernels and the NumPy reference."""
    rod = RodModel.uniform(0.2, outer_radius=1e-3, youngs_modulus=1e7, density=1000.0)
    grid = DynamicCollocation(rod, points=7, time_step=1e-3).grid
    P, w = grid.strain_shapes
    dense = replace(grid, strain_shapes=None)
    expected = np.zeros((P.shape[0], 2, 6, P.shape[2], 6))
    for c in range(6):                              # unknown j * 6 + c drives strain c only
        expected[:, :, c, :, c] = w[:, None, c, None] * P
    np.testing.assert_array_equal(expected.reshape(grid.Phi_g.shape), grid.Phi_g)
    q = rng.normal(size=grid.Phi_g.shape[3]) * 2e-5         # stresses (N m, N): bending strains ~ 5 /m
    np.testing.assert_allclose(grid.strains(q), dense.strains(q), rtol=1e-13, atol=1e-12)
    g0 = base_pose(np.array([0.01, 0.0, 0.0]), np.eye(3), 0.3)
    fast, ref = forward(q, grid, g0, compiled=compiled), forward(q, dense, g0, compiled=compiled)
    assert _rel(fast.g, ref.g) < 1e-13 and _rel(fast.J, ref.J) < 1e-13 and _rel(fast.Omega, ref.Omega) < 1e-13
    assert _rel(fast.S, ref.S) < 1e-13
    assert (fast.C is None) == compiled


def test_warm_up_leaves_no_kernel_to_load_during_a_run():
    """Every kernel has the one specialisation warm_up made before the first tick (a later one would be compiled or
    loaded inside a tick: 30 ms on the demo)."""
    sim = Simulation.from_yaml("carotid")            # QuasiStaticRod warms the kernels up
    kernels = (_kernels.forward_poses, _kernels.poses_from_strains, _kernels.forward_tangents,
               _kernels.factored_tangents, _kernels.generalized_force, _kernels.wrench_hessian_factors,
               _kernels.blob_field, _kernels.contact_law)
    before = [list(k.signatures) for k in kernels]
    assert all(len(s) == 1 for s in before)
    for _ in range(30):
        sim.command(insertion_rate=0.02, rotation_rate=1.0)
        assert sim.step(0.01).converged
    assert [list(k.signatures) for k in kernels] == before


@pytest.mark.parametrize("law, distance", [("silu", "taubin"), ("softplus", "taubin"), ("softplus", "ray")])
@pytest.mark.parametrize("friction, twist", [(0.0, False), (0.2, False), (0.2, True)])
def test_compiled_contact_law_equals_the_numpy_reference(friction, twist, law, distance, rng):
    """Penalty, friction and friction in twist with all their derivatives, at nodes spread across the wall (deep
    in, grazing, in the attraction well, far inside) and anchors from sticking to sliding; with the Taubin gap
    and the thesis' distance."""
    from dataclasses import replace

    from catheter_sim_ros.contact import contact_response
    from catheter_sim_ros.lie import exp_so3

    sim = Simulation.from_yaml("carotid")
    wall = sim.stepper.rod.wall
    params = replace(sim.stepper.rod.contact, friction=friction, law=law, distance=distance)
    M = 80
    centre = wall.centers[rng.integers(0, wall.n_blobs, M)]
    sample = wall.evaluate(centre)
    # walk from each centre along -grad (towards the wall) by a spread of distances
    step = -sample.gradient / np.linalg.norm(sample.gradient, axis=1)[:, None]
    r = centre - step * rng.uniform(0.0, 4e-3, M)[:, None]
    anchors = r + rng.normal(size=(M, 3)) * np.repeat([1e-7, 1e-5, 1e-3, 0.0], M // 4)[:, None]
    rotations = exp_so3(rng.normal(size=(M, 3)))
    kwargs = dict(offset=rng.uniform(0.0, 5e-4, M))
    if twist:
        kwargs.update(rotations=rotations, anchor_rotations=exp_so3(rng.normal(size=(M, 3)) * 0.05) @ rotations,
                      lever=np.full(M, 4e-4))
    gaps = None
    for derivatives in (True, False):
        fast = contact_response(r, wall, params, anchors, derivatives=derivatives, compiled=True, **kwargs)
        ref = contact_response(r, wall, params, anchors, derivatives=derivatives, compiled=False, **kwargs)
        gaps = ref.gap
        for name in ("force", "moment", "gap", "D", "D_rot", "M_r", "M_rot", "dgap"):
            a, b = getattr(fast, name), getattr(ref, name)
            assert (a is None) == (b is None), name
            if b is not None and np.any(b != 0.0):
                assert _rel(a, b) < 1e-12, name
            elif b is not None:
                assert np.all(a == 0.0), name
    z = params.activation
    assert np.any(gaps * z > 1) and np.any(gaps * z < -40)
    # nodes in the soft layer (SiLU's attraction well) too; the ray's gaps, farther from the wall, put none there
    assert distance == "ray" or np.any((gaps * z < -1.28) & (gaps * z > -40))
