"""Friction in twist and rate independence: a J tip turned on the tube wall, and withdrawals at 100 Hz vs 1 kHz."""
from __future__ import annotations

import copy

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.scene import scene_data

MUS = (0.0, 0.1, 0.2)


def _jtip(mu: float) -> Simulation:
    data = scene_data("catheter_tube")
    data["catheter"]["tip"] = {"shape": "j", "radius": 0.006, "angle": 1.2}
    data["contact"]["friction"] = mu
    return Simulation.from_dict(data)


def _turn(mu: float, seconds: float):
    """The J tip resting on the wall at 30 mm inserted, the base turned at 1 rad/s: axial base torque and the
    tip frames per tick."""
    sim = _jtip(mu)
    sim.move_to(insertion=0.03)
    sim.command(rotation_rate=1.0)
    torque, frames, conv = [], [], []
    for _ in range(int(round(seconds / 0.01))):
        st = sim.step(0.01)
        torque.append(float(st.base_wrench[3:] @ sim.scene.insertion.direction))
        frames.append(st.rotations[-1].copy())
        conv.append(st.converged)
    return np.array(torque), frames, np.array(conv)


def _withdraw(dt: float, seconds: float):
    data = scene_data("catheter_tube")
    data["contact"]["friction"] = 0.3
    sim = Simulation.from_dict(copy.deepcopy(data))
    sim.move_to(insertion=0.06)
    sim.command(insertion_rate=-0.01)
    depth, force = [], []
    for _ in range(int(round(seconds / dt))):
        st = sim.step(dt)
        depth.append(st.inserted_length)
        force.append(float(st.base_wrench[:3] @ sim.scene.insertion.direction))
    return np.array(depth[::-1]), np.array(force[::-1])


def run(quick: bool = False) -> dict:
    """(a) J tip turned at 1 rad/s on the wall of catheter_tube, mu = 0 / 0.1 / 0.2: the wall's friction torque
    on the device and the tip's twist lag against mu = 0; (b) withdrawal at 10 mm/s, mu = 0.3, 100 Hz vs 1 kHz."""
    seconds = 0.3 if quick else 1.0
    runs = {mu: _turn(mu, seconds) for mu in MUS}
    settle = len(runs[0.0][0]) // 3
    metrics, ok = {}, True
    print(f"J tip turned at 1 rad/s for {seconds} s on the tube wall (median over the last two thirds)")
    print(f"{'mu':>5} {'axial base torque (N m)':>24} {'friction part (N m)':>20} {'tip twist lag (rad)':>20} "
          f"{'converged':>10}")
    for mu in MUS:
        torque, frames, conv = runs[mu]
        med = float(np.median(torque[settle:]))
        friction = med - float(np.median(runs[0.0][0][settle:]))
        rel = [a.T @ b for a, b in zip(runs[0.0][1], frames)]
        lag = float(np.median([np.arctan2(m[2, 1], m[1, 1]) for m in rel[settle:]]))
        print(f"{mu:5.1f} {med:24.4e} {friction:20.4e} {lag:20.4f} {int(conv.sum()):>5}/{len(conv)}")
        metrics.update({f"axial_base_torque_mu{mu:g}_Nm": med, f"friction_torque_mu{mu:g}_Nm": friction,
                        f"tip_twist_lag_mu{mu:g}_rad": lag, f"converged_mu{mu:g}": int(conv.sum())})
        ok = ok and bool(conv.all())
    ok = ok and metrics["friction_torque_mu0.2_Nm"] < metrics["friction_torque_mu0.1_Nm"] < 0.0
    ok = ok and metrics["tip_twist_lag_mu0.2_rad"] < metrics["tip_twist_lag_mu0.1_rad"] < 0.0
    print("(negative torque: the wall resists the rotation; negative lag: the tip turns less than without friction)")
    depth, coarse = _withdraw(0.01, 0.2)
    fine = np.interp(depth, *_withdraw(0.001, 0.2))
    settled = depth < depth[-1] - 0.0005
    diff = float(np.abs(fine[settled] - coarse[settled]).max() / np.abs(coarse[settled]).mean())
    print(f"withdrawal at 10 mm/s, mu = 0.3: 100 Hz vs 1 kHz axial base force, largest difference {diff:.2e} "
          f"of the mean (goal <= 1e-2)")
    metrics["withdrawal_100Hz_vs_1kHz_max_relative_difference"] = diff
    ok = ok and diff <= 0.01
    return {"scenario": "friction_twist", "solver": "newton",
            "params": {"rotation_rate_rad_s": 1.0, "seconds": seconds, "mu": list(MUS), "insertion_m": 0.03},
            "sim_time_s": seconds * len(MUS), "steps": sum(len(r[0]) for r in runs.values()),
            "samples": {"t": (np.arange(1, len(runs[0.2][0]) + 1) * 0.01).tolist(),
                        "axial_torque_mu0.2": runs[0.2][0].tolist()},
            "metrics": metrics, "passed": bool(ok)}
