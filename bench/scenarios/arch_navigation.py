"""Coaxial navigation in the type II arch: the straight catheter alone against wire-then-catheter, into the LSA."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.vessel_graph import VesselGraph

SCENE = "aortic_arch_wire_catheter"
TARGET = "left_subclavian"
DT = 0.01                 # s, one 100 Hz tick
SPEED = 0.015             # m/s, each instrument
REACH = 0.15              # m inserted: past the great vessels' ostia (the LSA is 0.125 m along the centreline)
#: The wire's hub rotation (rad) that points its angled tip at the LSA ostium (found by a sweep; +0.8 takes the
#: wire into the LCCA).
WIRE_ROTATION = -0.8
#: How far behind the wire's tip the catheter stops (m).
CATHETER_BEHIND = 0.005


def _ticks(sim, seconds, commands, record):
    for name, (v, w) in commands.items():
        sim.command(insertion_rate=v, rotation_rate=w, instrument=name)
    st = sim.state
    for _ in range(int(round(seconds / DT))):
        st = sim.step(DT)
        record.append((st.wall_time, st.converged, st.relaxing))
    return st


def _sequences():
    """name -> list of (seconds, {instrument: (insertion m/s, rotation rad/s)})."""
    rot_time = abs(WIRE_ROTATION) / 1.0
    wire_time = (REACH - 0.005) / SPEED
    return {
        "catheter_alone": [((REACH - 0.01) / SPEED, {"catheter": (SPEED, 0.0)})],
        "wire_then_catheter": [(rot_time, {"guidewire": (0.0, np.sign(WIRE_ROTATION) * 1.0)}),
                               (wire_time, {"guidewire": (SPEED, 0.0)}),
                               ((REACH - CATHETER_BEHIND - 0.01) / SPEED, {"guidewire": (0.0, 0.0),
                                                                           "catheter": (SPEED, 0.0)})],
    }


def run(quick: bool = False) -> dict:
    """Each sequence at 100 Hz ticks on ``aortic_arch_wire_catheter``: the branch each instrument's tip ends in, and
    the tick times. Passes when the wire-then-catheter sequence puts the catheter's tip in the LSA and the catheter
    alone does not (the test in test_coaxial checks the same with ``move_to``)."""
    metrics, ok = {}, True
    print(f"{'sequence':20} {'catheter tip':22} {'wire tip':22} {'ticks':>6} {'served':>7} {'median':>8} {'p99':>8} "
          f"{'max':>8} {'RTF':>6}")
    for key, sequence in _sequences().items():
        sim = Simulation.from_yaml(SCENE)
        graph = VesselGraph(sim.scene.centerlines)
        record = []
        wall0 = time.perf_counter()
        st = sim.state
        for seconds, commands in sequence:
            st = _ticks(sim, seconds, commands, record)
        wall = time.perf_counter() - wall0
        ms = np.array([r[0] for r in record]) * 1e3
        served = float(np.mean([r[1] or r[2] for r in record]))
        branches = {n: graph.branch_at(i.tip_position) or "outside" for n, i in st.instruments.items()}
        rtf = len(record) * DT / wall
        print(f"{key:20} {branches['catheter']:22} {branches['guidewire']:22} {len(record):6d} {served:7.3f} "
              f"{np.median(ms):7.2f}ms {np.percentile(ms, 99):7.2f}ms {ms.max():7.1f}ms {rtf:6.2f}")
        metrics.update({f"{key}_catheter_branch": branches["catheter"], f"{key}_wire_branch": branches["guidewire"],
                        f"{key}_catheter_inserted_m": st.instruments["catheter"].inserted_length,
                        f"{key}_wire_inserted_m": st.instruments["guidewire"].inserted_length,
                        f"{key}_ticks": len(record), f"{key}_served_fraction": served,
                        f"{key}_median_ms": float(np.median(ms)), f"{key}_p99_ms": float(np.percentile(ms, 99)),
                        f"{key}_max_ms": float(ms.max()), f"{key}_real_time_factor": rtf})
    ok = (metrics["wire_then_catheter_catheter_branch"] == TARGET
          and metrics["catheter_alone_catheter_branch"] != TARGET)
    return {"scenario": "arch_navigation", "solver": "newton",
            "params": {"scene": SCENE, "target": TARGET, "speed_m_s": SPEED, "reach_m": REACH,
                       "wire_rotation_rad": WIRE_ROTATION, "rate_hz": 1.0 / DT},
            "sim_time_s": sum(metrics[f"{k}_ticks"] for k in _sequences()) * DT,
            "steps": sum(metrics[f"{k}_ticks"] for k in _sequences()), "samples": {}, "metrics": metrics,
            "passed": bool(ok)}
