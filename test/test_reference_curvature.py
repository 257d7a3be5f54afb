"""§6.2.1: recover the reference curvature of a pre-shaped catheter from its centreline under
gravity. The synthetic 'measurement' is the Lagrangian solver's equilibrium; the estimator
(parallel transport + backward statics) shares no code with it."""
import numpy as np
import pytest

from catheter_sim_ros.bases import ACTIVE_STRAIN_SETS, StrainBasis
from catheter_sim_ros.contact import ContactParams
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod, SolverSettings
from catheter_sim_ros.reference_curvature import estimate_reference_curvature, parallel_transport_frames
from catheter_sim_ros.rod import RodModel, Section, TipShape


def _hanging_centerline(rod, gravity=(0.0, 0.0, -9.81)):
    q = np.zeros(3 * 12)
    for f in np.linspace(0.25, 1.0, 4):                  # gravity in load steps
        solver = QuasiStaticRod(rod, StrainBasis(12, ACTIVE_STRAIN_SETS["kirchhoff"]), None,
                                ContactParams(nodes=401), Loads(gravity=tuple(f * np.asarray(gravity))))
        res = solver.equilibrium(q, rod.length, np.eye(4), settings=SolverSettings(tolerance=1e-12, max_iterations=60))
        assert res.converged
        q = res.q
    return res.evaluation.kin.positions


def test_known_j_tip_curvature_is_recovered_within_2_percent():
    rod = RodModel((Section(0.07, 3e8, outer_radius=2.8e-4, poissons_ratio=0.49, density=1998.0),
                    Section(0.03, 1e8, outer_radius=2.8e-4, poissons_ratio=0.49, density=1998.0)),
                   TipShape("j", 0.02, 1.0))
    points = _hanging_centerline(rod)[::2]               # a coarser 'measurement'
    assert points[-1, 2] < -0.02                        # gravity bends it a lot (> 20 mm)
    Xm, K_o, K = estimate_reference_curvature(points, rod)
    kappa = 1.0 / 0.02
    shaft = (Xm > 0.005) & (Xm < 0.078)
    tip = (Xm > 0.083) & (Xm < 0.097)
    assert np.abs(K_o[shaft, 1]).max() < 0.02 * kappa
    assert np.allclose(K_o[tip, 1], kappa, rtol=0.02)
    assert np.abs(K_o[:, [0, 2]]).max() < 1e-6 * kappa    # planar: no torsion, no out-of-plane bend
    # the measured curvature itself is far from K_o on the shaft: gravity matters
    assert K[shaft, 1].max() > 0.2 * kappa


def test_parallel_transport_rejects_bad_centerlines():
    with pytest.raises(ValueError, match="at least 3 points"):
        parallel_transport_frames(np.zeros((2, 3)), np.eye(3))
    with pytest.raises(ValueError, match="must differ"):
        parallel_transport_frames(np.zeros((4, 3)), np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        parallel_transport_frames(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0]]), np.eye(3))
