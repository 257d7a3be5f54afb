"""Physics validation against solutions that share no code with the solver.

* Large-deflection cantilever under a dead tip load (the Euler elastica): an independent planar
  boundary-value solution (scipy's solve_bvp on EI theta'' = -P cos theta) against the Lagrangian
  rod; the error must fall with the number of modes (spectral convergence).
"""
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, solve_bvp

from catheter_sim_ros.bases import ACTIVE_STRAIN_SETS, StrainBasis
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod, SolverSettings
from catheter_sim_ros.rod import RodModel

LENGTH, RADIUS, E = 0.5, 1e-3, 2e9


def elastica_tip(P: float, EI: float, l: float) -> np.ndarray:
    """Tip position of an inextensible cantilever along +x loaded by (0, 0, -P) at its tip."""
    s = np.linspace(0.0, l, 2001)

    def f(x, y):
        return np.vstack((y[1], -P / EI * np.cos(y[0])))

    def bc(ya, yb):
        return np.array([ya[0], yb[1]])

    sol = solve_bvp(f, bc, s, np.zeros((2, s.size)), tol=1e-10, max_nodes=200000)
    assert sol.success
    th = sol.sol(s)[0]
    return np.array([cumulative_trapezoid(np.cos(th), s)[-1], 0.0, -cumulative_trapezoid(np.sin(th), s)[-1]])


@pytest.mark.parametrize("strains", ["kirchhoff", "cosserat"])
def test_cantilever_elastica_matches_independent_bvp_and_converges_with_modes(strains):
    rod = RodModel.uniform(LENGTH, outer_radius=RADIUS, youngs_modulus=E, poissons_ratio=0.3)
    EI = rod.sections[0].hookean_diagonal()[1]
    P = 4.0 * EI / LENGTH ** 2                           # tip rotation ~ 60 degrees
    exact = elastica_tip(P, EI, LENGTH)
    assert exact[2] < -0.4 * LENGTH                      # a large deflection indeed
    errors = []
    for modes in (2, 4, 8):
        solver = QuasiStaticRod(rod, StrainBasis(modes, ACTIVE_STRAIN_SETS[strains]), None,
                                loads=Loads(tip_force=(0.0, 0.0, -P)))
        solver.contact = solver.contact.__class__(nodes=101)
        q = np.zeros(solver.size)
        for frac in np.linspace(0.25, 1.0, 4):           # load steps
            solver.loads = Loads(tip_force=(0.0, 0.0, -P * frac))
            solver._grid_cache.clear()
            res = solver.equilibrium(q, LENGTH, np.eye(4), settings=SolverSettings(tolerance=1e-12, max_iterations=60))
            assert res.converged, res.message
            q = res.q
        errors.append(np.linalg.norm(res.evaluation.kin.positions[-1] - exact) / LENGTH)
    # spectral convergence to the independent solution; Cosserat differs by shear/extension, O((r/l)^2)
    # (measured: Kirchhoff 4.9e-3, 1.1e-5, 5.6e-8 of l; Cosserat 4.9e-3, 8.8e-6, 6.4e-6, the last
    # being the shear and extension the elastica leaves out, P / EA ~ (r / l)^2 = 4e-6)
    floor = 2e-7 if strains == "kirchhoff" else 1e-5
    assert errors[0] > 100 * errors[1], errors
    assert errors[2] <= errors[1], errors
    assert errors[2] < floor, errors
