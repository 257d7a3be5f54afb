"""Force sawtooth: the high-pass part of the axial base force on the default demo, and its convergence."""
from __future__ import annotations

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.profile import DEMO_PROFILE, load_profile
from catheter_sim_ros.scene import find_scene, scene_data

DT = 0.01
#: Periods up to this insertion length (m) count as sawtooth (the issue's definition), longer ones as the force.
HIGH_PASS_PERIOD = 0.005
#: The force is compared on this insertion grid (m).
GRID = 5e-5
#: The demo's last segment (from 15 s) advances straight with the J tip resting on the wall; one second after the
#: last twist the tip has settled, so the ripple from then on is the contact nodes' alone (before it, the tip
#: changes its path at 53-60 mm inserted, a physical event whose force step has short periods too).
STEADY_FROM_S = 16.0


#: The contact variants compared: nodes at fixed fractions of the inserted length (the thesis), at fixed
#: distances from the insertion point, and the latter with contact at the deepest point between the nodes.
VARIANTS = {"fractional": dict(grid="fractional"), "fixed": dict(grid="fixed"),
            "closest_point": dict(grid="fixed", closest_point=True)}


def _demo(nodes: int, variant: str):
    """The README demo profile on the default scene with ``nodes`` contact nodes of ``variant`` (``VARIANTS``):
    insertion and axial base force per tick."""
    data = scene_data("carotid")
    data["contact"]["nodes"] = nodes
    data["contact"]["closest_point"] = False
    data["contact"].update(VARIANTS[variant])
    data["contact"].pop("spacing", None)          # the node count sets the spacing on every variant here
    sim = Simulation.from_dict(data, base_dir=find_scene("carotid").parent)
    profile = load_profile(DEMO_PROFILE)
    L, F, steady = [], [], None
    for k in range(int(round(profile.duration / DT))):
        seg = profile.at((k + 0.5) * DT)[1]
        sim.command(insertion_rate=seg.insertion_rate or 0.0, rotation_rate=seg.rotation_rate or 0.0)
        st = sim.step(DT)
        L.append(st.inserted_length)
        F.append(float(st.base_wrench[:3] @ sim.scene.insertion.direction))
        if steady is None and (k + 1) * DT >= STEADY_FROM_S:
            steady = st.inserted_length
    return np.array(L), np.array(F), steady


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
    fixed fractions of the inserted length (the thesis), at fixed distances from the insertion point
    (``contact.grid: fixed``, the scene's) and the latter with contact at the deepest point between the nodes
    (``contact.closest_point``), at 50, 100 and 200 nodes: the peak-to-peak of the force's high-pass part
    (periods <= 5 mm of insertion) and the change of the mean force when the nodes are doubled, over the whole
    demo and from ``STEADY_FROM_S`` on, where the J tip rests on the wall."""
    counts = (50,) if quick else (50, 100, 200)
    metrics, split = {}, {}
    print(f"{'contact':>13} {'nodes':>6} {'mean force (mN)':>16} {'sawtooth p-p (mN)':>18} {'sawtooth rms (mN)':>18} "
          f"{'on wall p-p (mN)':>16} {'on wall mean':>12}")
    for grid_kind in VARIANTS:
        for n in counts:
            L, F, steady_from = _demo(n, grid_kind)
            grid, f, low, high = _split(L, F)
            split[grid_kind, n] = (grid, f)
            pp, rms = float(high.max() - high.min()), float(np.sqrt(np.mean(high ** 2)))
            on_wall = grid >= steady_from
            pp_wall = float(np.ptp(high[on_wall]))
            print(f"{grid_kind:>13} {n:6d} {1e3 * f.mean():16.3f} {1e3 * pp:18.4f} {1e3 * rms:18.4f} "
                  f"{1e3 * pp_wall:16.4f} {1e3 * f[on_wall].mean():12.4f}")
            key = f"{grid_kind}_nodes{n}"
            metrics.update({f"mean_axial_force_{key}_N": float(f.mean()), f"sawtooth_peak_to_peak_{key}_N": pp,
                            f"sawtooth_rms_{key}_N": rms, f"sawtooth_peak_to_peak_on_wall_{key}_N": pp_wall,
                            f"mean_axial_force_on_wall_{key}_N": float(f[on_wall].mean())})
        for a, b in zip(counts, counts[1:]):
            (ga, fa), (gb, fb) = split[grid_kind, a], split[grid_kind, b]
            change = abs(np.mean(np.interp(ga, gb, fb)) - fa.mean()) / abs(fa.mean())
            wall_a = metrics[f"mean_axial_force_on_wall_{grid_kind}_nodes{a}_N"]
            wall_b = metrics[f"mean_axial_force_on_wall_{grid_kind}_nodes{b}_N"]
            on_wall = abs(wall_b - wall_a) / abs(wall_b)
            suffix = "" if a == counts[0] else f"_from{a}"
            metrics[f"mean_force_change_doubling_nodes_{grid_kind}{suffix}"] = float(change)
            metrics[f"mean_force_change_on_wall_doubling_nodes_{grid_kind}{suffix}"] = float(on_wall)
            print(f"{grid_kind}: {a} -> {b} contact nodes change the mean force by {100 * change:.1f} % over the "
                  f"demo, {100 * on_wall:.1f} % on the wall (goal <= 2 %)")
    ratio = metrics["sawtooth_peak_to_peak_fractional_nodes50_N"] / metrics["sawtooth_peak_to_peak_fixed_nodes50_N"]
    metrics["sawtooth_reduction_fixed_vs_fractional_nodes50"] = ratio
    print(f"fixed vs fractional nodes at 50: sawtooth {ratio:.1f}x smaller over the whole demo (goal >= 10x)")
    closest = (metrics["sawtooth_peak_to_peak_fractional_nodes50_N"]
               / metrics["sawtooth_peak_to_peak_closest_point_nodes50_N"])
    metrics["sawtooth_reduction_closest_point_vs_fractional_nodes50"] = closest
    print(f"closest point vs fractional nodes at 50: sawtooth {closest:.1f}x smaller over the whole demo")
    for n in counts:
        on_wall = (metrics[f"sawtooth_peak_to_peak_on_wall_fractional_nodes{n}_N"]
                   / metrics[f"sawtooth_peak_to_peak_on_wall_fixed_nodes{n}_N"])
        metrics[f"sawtooth_reduction_on_wall_fixed_vs_fractional_nodes{n}"] = on_wall
        print(f"fixed vs fractional nodes at {n}: {on_wall:.1f}x smaller from {STEADY_FROM_S:g} s on (tip on the wall)")
    g0, f0 = split["fractional", counts[0]]
    return {"scenario": "sawtooth", "solver": "newton", "params": {"profile": DEMO_PROFILE, "nodes": list(counts),
                                                                   "high_pass_period_m": HIGH_PASS_PERIOD,
                                                                   "steady_from_s": STEADY_FROM_S},
            "sim_time_s": load_profile(DEMO_PROFILE).duration * len(counts) * len(VARIANTS), "steps": None,
            "samples": {"insertion": g0[::10].tolist(), "force_fractional": f0[::10].tolist(),
                        "force_fixed": np.interp(g0, *split["fixed", counts[0]])[::10].tolist(),
                        "force_closest_point": np.interp(g0, *split["closest_point", counts[0]])[::10].tolist()},
            "metrics": metrics, "passed": bool(ratio >= 10.0)}
