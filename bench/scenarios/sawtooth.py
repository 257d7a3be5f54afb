"""Force sawtooth: the high-pass part of the axial base force on the default demo, and its convergence."""
from __future__ import annotations

import numpy as np
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.profile import DEMO_PROFILE, load_profile
from catheter_sim_ros.scene import find_scene

DT = 0.01
#: Periods up to this insertion length (m) count as sawtooth (the issue's definition), longer ones as the force.
HIGH_PASS_PERIOD = 0.005
#: The force is compared on this insertion grid (m).
GRID = 5e-5


def _demo(nodes: int, grid: str):
    """The README demo profile on the default scene with ``nodes`` contact nodes placed by ``grid``: insertion
    and axial base force per tick."""
    data = yaml.safe_load(open(find_scene("carotid")))
    data["contact"]["nodes"] = nodes
    data["contact"]["grid"] = grid
    sim = Simulation.from_dict(data, base_dir=find_scene("carotid").parent)
    profile = load_profile(DEMO_PROFILE)
    L, F = [], []
    for k in range(int(round(profile.duration / DT))):
        seg = profile.at((k + 0.5) * DT)[1]
        sim.command(insertion_rate=seg.insertion_rate or 0.0, rotation_rate=seg.rotation_rate or 0.0)
        st = sim.step(DT)
        L.append(st.inserted_length)
        F.append(float(st.base_wrench[:3] @ sim.scene.insertion.direction))
    return np.array(L), np.array(F)


def _split(L, F):
    """The force on a uniform insertion grid, its low-pass part (a moving mean over ``HIGH_PASS_PERIOD``) and
    the high-pass rest, away from the ends."""
    grid = np.arange(L[0], L[-1], GRID)
    f = np.interp(grid, L, F)
    w = int(round(HIGH_PASS_PERIOD / GRID))
    kernel = np.ones(w) / w
    low = np.convolve(f, kernel, mode="same")
    inner = slice(w, len(f) - w)
    return grid[inner], f[inner], low[inner], (f - low)[inner]


def run(quick: bool = False) -> dict:
    """The axial base force of the README demo (20 s, 4 mm/s with twists) on the default scene, contact nodes at
    fixed fractions of the inserted length (the thesis, the default) and at fixed distances from the insertion
    point (``contact.grid: fixed``), at 50 nodes (the scene's) and 100: the peak-to-peak of the force's high-pass
    part (periods <= 5 mm of insertion) and the change of the mean force when the nodes are doubled."""
    counts = (50,) if quick else (50, 100)
    metrics, split = {}, {}
    print(f"{'grid':>11} {'nodes':>6} {'mean force (mN)':>16} {'sawtooth p-p (mN)':>18} {'sawtooth rms (mN)':>18}")
    for grid_kind in ("fractional", "fixed"):
        for n in counts:
            grid, f, low, high = _split(*_demo(n, grid_kind))
            split[grid_kind, n] = (grid, f)
            pp, rms = float(high.max() - high.min()), float(np.sqrt(np.mean(high ** 2)))
            print(f"{grid_kind:>11} {n:6d} {1e3 * f.mean():16.3f} {1e3 * pp:18.4f} {1e3 * rms:18.4f}")
            key = f"{grid_kind}_nodes{n}"
            metrics.update({f"mean_axial_force_{key}_N": float(f.mean()), f"sawtooth_peak_to_peak_{key}_N": pp,
                            f"sawtooth_rms_{key}_N": rms})
        if len(counts) > 1:
            (ga, fa), (gb, fb) = split[grid_kind, counts[0]], split[grid_kind, counts[1]]
            change = abs(np.mean(np.interp(ga, gb, fb)) - fa.mean()) / abs(fa.mean())
            metrics[f"mean_force_change_doubling_nodes_{grid_kind}"] = float(change)
            print(f"{grid_kind}: doubling the contact nodes changes the mean force by {100 * change:.2f} % "
                  f"(goal <= 2 %)")
    ratio = metrics["sawtooth_peak_to_peak_fractional_nodes50_N"] / metrics["sawtooth_peak_to_peak_fixed_nodes50_N"]
    metrics["sawtooth_reduction_fixed_vs_fractional_nodes50"] = ratio
    print(f"fixed vs fractional nodes at 50: sawtooth {ratio:.1f}x smaller (goal >= 10x)")
    g0, f0 = split["fractional", counts[0]]
    return {"scenario": "sawtooth", "solver": "newton", "params": {"profile": DEMO_PROFILE, "nodes": list(counts),
                                                                   "high_pass_period_m": HIGH_PASS_PERIOD},
            "sim_time_s": load_profile(DEMO_PROFILE).duration * len(counts) * 2, "steps": None,
            "samples": {"insertion": g0[::10].tolist(), "force_fractional": f0[::10].tolist(),
                        "force_fixed": np.interp(g0, *split["fixed", counts[0]])[::10].tolist()},
            "metrics": metrics, "passed": bool(ratio >= 10.0)}
