"""Thesis §3.5.2, a rubber rod released in gravity: l = 0.3 m, square 5 mm, E = 5 MPa, nu = 0.5, rho = 1100 kg/m^3,
clamped horizontally and released under gravity (-z) for 0.85 s at Delta t = 0.25 ms (thesis: shooting fails,
collocation needs m of about 200, e_r3 = 0.574 %, 15.6 s per step). Undamped collocation for several m on the
default Lobatto nodes and at m = 200 on the thesis' nodes (the roots of T_m, (3.8)), against the dynamic Lagrangian
model, and the shooting method tried for two minutes. First the linear stability of each node set: the largest
per-step growth of a mode of the rod linearised at rest, the spurious growth that ends a run before 0.85 s.
``samples`` hold the finest converged collocation's tip path; ``wall_time_s`` is its run's."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.collocation import CollocationLoads
from catheter_sim_ros.rod import RodModel

from .common import collocation_entry, collocation_vs_lagrangian, rest_amplification

LENGTH, SIDE, E, NU, RHO, DT, DURATION = 0.3, 0.005, 5e6, 0.5, 1100.0, 2.5e-4, 0.85
THESIS = {200: 15.6}


def run(quick: bool = False) -> dict:
    """Rubber rod released in gravity: collocation for several m against the dynamic Lagrangian model (e_r3)."""
    rod = RodModel.uniform(LENGTH, shape="square", side=SIDE, youngs_modulus=E, poissons_ratio=NU, density=RHO)
    points, modes, duration, spectra = ([60, 120, 200, (200, "roots")], (8, 12), DURATION, [10, 40, 120, 200])
    if quick:
        points, modes, duration, spectra = [60], (8,), 0.05, [10, 40]
    stability = rest_amplification(rod, DT, spectra)
    runs, metrics, reference = collocation_vs_lagrangian(
        "rubber rod in gravity", rod, None, CollocationLoads(gravity=(0.0, 0.0, -9.81)), DT, duration, points, modes,
        thesis=THESIS, shooting_budget_s=10.0 if quick else 120.0)
    metrics.update(stability)
    print("thesis: collocation needs m of about 200; e_r3 = 0.574 % (vs its Lagrangian model, 8 modes); 14.7 h at "
          "15.6 s per step; Lagrangian 5.1 h")
    ok = any(metrics.get(f"converged_m{m}", False) for m in points if isinstance(m, int)) and \
        metrics.get("e_r3_percent_lagrangian8", 100.0) <= 1.0
    t = DT * np.arange(1, (len(reference["positions"]) if reference else 0) + 1)
    return {"scenario": "ch3_rubber_gravity", "solver": "collocation",
            "params": {"length": LENGTH, "side": SIDE, "E": E, "poissons_ratio": NU, "density": RHO, "dt": DT,
                       "duration_s": duration,
                       "points": [collocation_entry(p)[3] for p in points],
                       "lagrangian_modes": list(modes)},
            "wall_time_s": reference["wall_s"] if reference else 0.0, "sim_time_s": duration, "steps": len(t),
            "samples": {"t": t.tolist(), "tip": reference["positions"][:, -1].tolist() if reference else []},
            "metrics": metrics, "passed": bool(ok)}
