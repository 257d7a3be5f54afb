"""Thesis §3.5.2, a rubber rod released in gravity: l = 0.3 m, square 5 mm, E = 5 MPa, nu = 0.5, rho = 1100 kg/m^3,
clamped horizontally and released under gravity (-z) for 0.85 s at Delta t = 0.25 ms (thesis: shooting fails,
collocation needs m of about 200, e_r3 = 0.574 %, 15.6 s per step). Collocation for several m against the dynamic
Lagrangian model, and the shooting method tried for two minutes; m = 100 also with slight Newmark damping
(gamma = 0.55), which removes the energy growth that ends the undamped runs. ``samples`` hold the finest converged
collocation's tip path (a damped run's when no undamped one converges; ``passed`` then stays false, since the
thesis' claim is for the undamped method); ``wall_time_s`` is its run's."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.collocation import CollocationLoads
from catheter_sim_ros.rod import RodModel

from .common import collocation_vs_lagrangian

LENGTH, SIDE, E, NU, RHO, DT, DURATION = 0.3, 0.005, 5e6, 0.5, 1100.0, 2.5e-4, 0.85
THESIS = {200: 15.6}


def run(quick: bool = False) -> dict:
    """Rubber rod released in gravity: collocation for several m against the dynamic Lagrangian model (e_r3)."""
    rod = RodModel.uniform(LENGTH, shape="square", side=SIDE, youngs_modulus=E, poissons_ratio=NU, density=RHO)
    points, modes, duration = ([100, 200, 250], (8, 12), DURATION)
    if quick:
        points, modes, duration = [100], (8,), 0.05
    runs, metrics, reference = collocation_vs_lagrangian(
        "rubber rod in gravity", rod, None, CollocationLoads(gravity=(0.0, 0.0, -9.81)), DT, duration, points, modes,
        thesis=THESIS, shooting_budget_s=10.0 if quick else 120.0,
        damped=[(100, 0.55)])
    print("thesis: collocation needs m of about 200; e_r3 = 0.574 % (vs its Lagrangian model, 8 modes); 14.7 h at "
          "15.6 s per step; Lagrangian 5.1 h")
    # the thesis' claim is for undamped collocation: a damped reference does not pass it
    ok = any(metrics.get(f"converged_m{m}", False) for m in points) and \
        metrics.get("e_r3_percent_lagrangian8", 100.0) <= 1.0
    t = DT * np.arange(1, (len(reference["positions"]) if reference else 0) + 1)
    return {"scenario": "ch3_rubber_gravity", "solver": "collocation",
            "params": {"length": LENGTH, "side": SIDE, "E": E, "poissons_ratio": NU, "density": RHO, "dt": DT,
                       "duration_s": duration, "points": points, "lagrangian_modes": list(modes)},
            "wall_time_s": reference["wall_s"] if reference else 0.0, "sim_time_s": duration, "steps": len(t),
            "samples": {"t": t.tolist(), "tip": reference["positions"][:, -1].tolist() if reference else []},
            "metrics": metrics, "passed": bool(ok)}
