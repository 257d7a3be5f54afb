"""Convergence of the contact solution with strain modes and contact nodes (helix, 0.5 m inserted)."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.scene import scene_data


def _tip(modes: int, nodes: int, depth: float) -> tuple[np.ndarray, float, float]:
    data = scene_data("helix_tube")
    data["model"]["modes"] = modes
    data["contact"]["nodes"] = nodes
    sim = Simulation.from_dict(data)
    start = time.perf_counter()
    st = sim.move_to(insertion=depth, dt=0.02)
    if not st.converged:
        raise RuntimeError(f"modes={modes}, nodes={nodes}: {st.message}")
    return st.tip_position, float(np.linalg.norm(st.base_wrench[:3])), time.perf_counter() - start


def run(quick: bool = False) -> dict:
    """Tip position and base force vs modes (nodes = 100) and vs contact nodes (modes = 8)."""
    depth = 0.5
    modes_list = [4, 6, 8] if quick else [4, 6, 8, 10, 12]
    nodes_list = [50, 100] if quick else [50, 100, 200]
    rows, metrics = [], {}
    ref_m = _tip(modes_list[-1] + 2, 100, depth)
    print(f"helix tube, {depth} m inserted along the quasi-static (Newton) path; reference: "
          f"{modes_list[-1] + 2} modes, 100 nodes")
    print(f"{'modes':>6} {'nodes':>6} {'|tip - ref| / l':>16} {'|F_base| (N)':>13} {'wall (s)':>9}")
    for m in modes_list:
        tip, f, w = _tip(m, 100, depth)
        e = float(np.linalg.norm(tip - ref_m[0]) / 0.7)
        rows.append({"modes": m, "nodes": 100, "tip_error_over_l": e, "base_force_N": f})
        metrics[f"modes{m}_tip_error_over_l"] = e
        print(f"{m:6d} {100:6d} {e:16.3e} {f:13.5f} {w:9.2f}")
    ref_n = _tip(8, 2 * nodes_list[-1], depth)
    for n in nodes_list:
        tip, f, w = _tip(8, n, depth)
        e = float(np.linalg.norm(tip - ref_n[0]) / 0.7)
        rows.append({"modes": 8, "nodes": n, "tip_error_vs_finest_over_l": e, "base_force_N": f})
        metrics[f"nodes{n}_tip_error_over_l"] = e
        print(f"{8:6d} {n:6d} {e:16.3e} {f:13.5f} {w:9.2f}   (vs {2 * nodes_list[-1]} nodes)")
    return {"scenario": "convergence", "solver": "newton", "params": {"depth": depth},
            "sim_time_s": 0.0, "steps": len(rows), "samples": {"t": [], "tip": []}, "table": rows,
            "metrics": metrics}
