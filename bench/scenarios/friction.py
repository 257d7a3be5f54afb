"""Friction: withdrawing the rod from the helical tube, mu = 0 vs mu = 0.2."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.scene import scene_data


def _scene(mu: float | None) -> dict:
    data = scene_data("helix_tube")
    if mu is None:
        data["contact"].pop("friction", None)
    else:
        data["contact"]["friction"] = mu
        data["contact"]["slip_length"] = 1e-4
    return data


def _withdraw(data: dict, depth: float, seconds: float):
    sim = Simulation.from_dict(data)
    sim.move_to(insertion=depth)
    sim.command(insertion_rate=-0.01)
    axial, pos, conv = [], [], []
    d = sim.scene.insertion.direction
    for _ in range(int(round(seconds / 0.01))):
        st = sim.step(0.01)
        axial.append(float(st.base_wrench[:3] @ d))
        pos.append(st.positions.copy())
        conv.append(st.converged)
    return np.array(axial), pos, np.array(conv)


def run(quick: bool = False) -> dict:
    """Axial base force while withdrawing at 10 mm/s, mu = 0 / 0.2; mu = 0 vs the frictionless model."""
    depth, seconds = (0.5, 2.0) if quick else (0.6, 5.0)
    a0, p0, c0 = _withdraw(_scene(0.0), depth, seconds)
    a2, _, c2 = _withdraw(_scene(0.2), depth, seconds)
    af, pf, cf = _withdraw(_scene(None), depth, seconds)
    same = max(float(np.abs(x - y).max()) for x, y in zip(p0, pf))
    # the device pulls towards -x; the catheter pulls the device back along +x, so the resisting
    # force is the component along the insertion direction
    m0, m2 = float(np.median(a0)), float(np.median(a2))
    print(f"withdrawal from {depth} m at 10 mm/s for {seconds} s")
    print(f"{'mu':>5} {'median axial force (N)':>24} {'max (N)':>10} {'converged':>10}")
    print(f"{0.0:5.1f} {m0:24.5f} {a0.max():10.5f} {int(c0.sum()):>5}/{len(c0)}")
    print(f"{0.2:5.1f} {m2:24.5f} {a2.max():10.5f} {int(c2.sum()):>5}/{len(c2)}")
    print(f"friction adds {m2 - m0:.5f} N of axial force on the device while withdrawing "
          "(positive: the catheter pulls the device inwards)")
    print(f"mu = 0 vs frictionless scene: max node position difference {same:.3g} m (goal <= 1e-12)")
    return {"scenario": "friction_withdrawal", "solver": "newton",
            "params": {"depth": depth, "speed": -0.01, "seconds": seconds, "mu": [0.0, 0.2]},
            "sim_time_s": seconds, "steps": len(a0),
            "samples": {"t": (np.arange(1, len(a0) + 1) * 0.01).tolist(), "tip": [p[-1].tolist() for p in p0]},
            "metrics": {"median_axial_force_mu0_N": m0, "median_axial_force_mu0.2_N": m2,
                        "withdrawal_force_increase_N": m2 - m0,
                        "mu0_vs_frictionless_max_position_difference_m": same,
                        "converged_mu0": int(c0.sum()), "converged_mu0.2": int(c2.sum()), "ticks": len(a0)},
            "passed": bool(m2 > m0 and same <= 1e-12)}
