"""Thesis §3.5.2, a rod bent and released: l = 0.4 m, square 2 mm, E = 20.7 GPa, nu = 0.2, rho = 8000 kg/m^3, bent
by a tip force of -5 N (z), then released for 0.3 s at Delta t = 0.25 ms (thesis: shooting fails, collocation needs
m >= 100, e_r3 = 0.857 % against its Lagrangian model, 11.9 s per step). Collocation for several m against the
dynamic Lagrangian model (8 and 12 Legendre modes), on the default Lobatto nodes and on the thesis' (the roots of T_m,
(3.8)), and the shooting method tried for two minutes. First the linear stability of both node sets: the largest
per-step growth of a mode of the rod linearised at rest."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros.collocation import CollocationLoads
from catheter_sim_ros.rod import RodModel

from .common import collocation_entry, collocation_vs_lagrangian, rest_amplification

LENGTH, SIDE, E, NU, RHO, FORCE, DT, DURATION = 0.4, 0.002, 207e8, 0.2, 8000.0, -5.0, 2.5e-4, 0.3
THESIS = {100: 11.9}


def run(quick: bool = False) -> dict:
    """Rod bent and released: collocation for several m against the dynamic Lagrangian model (e_r3)."""
    rod = RodModel.uniform(LENGTH, shape="square", side=SIDE, youngs_modulus=E, poissons_ratio=NU, density=RHO)
    points, modes, duration = ([20, 30, 40, 60, 100, 120, (60, "roots"), (100, "roots")], (8, 12), DURATION)
    if quick:
        points, modes, duration = [30, (60, "roots")], (8,), 0.05
    stability = rest_amplification(rod, DT, sorted({collocation_entry(p)[0] for p in points}))
    runs, metrics, reference = collocation_vs_lagrangian(
        "bent and released", rod, CollocationLoads(tip_force=(0.0, 0.0, FORCE)), CollocationLoads(), DT, duration,
        points, modes, thesis=THESIS, shooting_budget_s=10.0 if quick else 120.0)
    metrics.update(stability)
    print("thesis: collocation needs m >= 100; e_r3 = 0.857 % (collocation vs its Lagrangian model, 8 modes); "
          "3.96 h at 11.9 s per step; Lagrangian 22 min")
    ok = reference is not None and metrics.get("e_r3_percent_lagrangian8", 100.0) <= 1.0
    wall = sum(r["wall_s"] for _, _, r in runs.values())
    t = DT * np.arange(1, (len(reference["positions"]) if reference else 0) + 1)
    return {"scenario": "ch3_bent_release", "solver": "collocation",
            "params": {"length": LENGTH, "side": SIDE, "E": E, "poissons_ratio": NU, "density": RHO,
                       "initial_tip_force_N": FORCE, "dt": DT, "duration_s": duration,
                       "points": [collocation_entry(p)[3] for p in points],
                       "lagrangian_modes": list(modes)},
            "wall_time_s": wall, "sim_time_s": duration, "steps": len(t),
            "samples": {"t": t.tolist(), "tip": reference["positions"][:, -1].tolist() if reference else []},
            "metrics": metrics, "passed": bool(ok)}
