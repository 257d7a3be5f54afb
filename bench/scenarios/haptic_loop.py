"""Haptic feedback: the local model's prediction of the next tick's base force, and the bridge's 1 kHz loop."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.profile import DEMO_PROFILE, load_profile

DT = 0.01
#: Ticks whose base force changes by less than this (N) are not scored: off the wall the force is zero and
#: both predictions are trivially right (or the relative error is rounding over rounding).
MIN_CHANGE = 1e-7
#: The loop run's profile for the simulated hand: to the fork quickly, then the demo's advance and twists with
#: the J tip on the wall.
LOOP_PROFILE = {"description": "to 55 mm, then advance 4 mm/s twisting each way", "rate": 20.0,
                "segments": [{"duration": 3.0, "insertion": 0.055, "rotation": 1.2},
                             {"duration": 4.0, "insertion_rate": 0.004, "rotation_rate": 0.3},
                             {"duration": 4.0, "insertion_rate": 0.004, "rotation_rate": -0.3},
                             {"duration": 19.0, "insertion_rate": 0.002}]}


#: sim_node's ``marker_decimation`` in the loop runs.
MARKER_DECIMATION = 10
#: The force loop's SCHED_FIFO priority in the second loop run (haptic_bridge's ``loop_priority``).
RT_PRIORITY = 50


def _prediction(quick: bool) -> dict:
    """The README demo (advance and twist into the default scene's wall), scored tick by tick: the local model
    F_k + K_k (u_{k+1} - u_k) against the next tick's base force, and the held force F_k."""
    profile = load_profile(DEMO_PROFILE)
    sim = Simulation.from_yaml("carotid", stiffness=True)
    ticks = int(round(profile.duration / DT)) // (4 if quick else 1)
    rows = []
    previous = sim.state
    for k in range(ticks):
        seg = profile.at((k + 0.5) * DT)[1]
        sim.command(insertion_rate=seg.insertion_rate or 0.0, rotation_rate=seg.rotation_rate or 0.0)
        st = sim.step(DT)
        if st.converged and previous.converged and previous.base_stiffness is not None:
            du = np.array([st.inserted_length - previous.inserted_length, st.base_rotation - previous.base_rotation])
            change = st.base_wrench[:3] - previous.base_wrench[:3]
            predicted = previous.base_stiffness[:3] @ du
            rows.append((k * DT, np.linalg.norm(change), np.linalg.norm(predicted - change),
                         float(seg.rotation_rate or 0.0) != 0.0))
        previous = st
    r = np.array(rows)
    scored = r[r[:, 1] > MIN_CHANGE]
    rel = scored[:, 2] / scored[:, 1]
    twist = scored[:, 3] > 0
    out = {"ticks": ticks, "scored_ticks": int(scored.shape[0]),
           "model_error_median": float(np.median(rel)), "model_error_p90": float(np.percentile(rel, 90)),
           "model_error_median_advancing": float(np.median(rel[~twist])) if np.any(~twist) else float("nan"),
           "model_error_median_twisting": float(np.median(rel[twist])) if np.any(twist) else float("nan"),
           "held_error_median": 1.0}
    print(f"local model vs the next tick's base force, README demo ({ticks} ticks, {scored.shape[0]} with the force "
          f"changing by > {MIN_CHANGE:g} N):")
    print(f"  relative error of the force change: median {out['model_error_median']:.2%} "
          f"(advancing {out['model_error_median_advancing']:.2%}, twisting {out['model_error_median_twisting']:.2%}),"
          f" p90 {out['model_error_p90']:.2%}; a held force: 100 % by construction")
    return out


def _loop(seconds: float, priority: int = 0) -> dict:
    """sim_node, haptic_bridge and haptic_sim_device in three processes over loopback DDS for ``seconds`` s, the
    bridge's force loop at real-time ``priority`` (0: normal scheduling); the bridge's own statistics (JSON at
    shutdown) and the simulation's lag drops."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(110, 209)))
    tmp = Path(tempfile.mkdtemp(prefix="haptic_loop_"))
    profile = tmp / "loop.yaml"
    profile.write_text(yaml.safe_dump(LOOP_PROFILE))
    stats = tmp / "bridge.json"
    py = sys.executable
    logs = {k: open(tmp / f"{k}.log", "w") for k in ("sim", "bridge", "device")}
    procs = {
        # markers at 10 Hz, as RViz needs them beside a haptic console: at 100 Hz they cost the 2-core machine
        # the ticks' slack (lag drops, and stale spells at the bridge)
        "sim": subprocess.Popen([py, "-m", "catheter_sim_ros.sim_node", "--ros-args", "-p",
                                 "vessel_mesh_samples:=20000", "-p", f"marker_decimation:={MARKER_DECIMATION}"],
                                stdout=logs["sim"], stderr=subprocess.STDOUT, env=env),
        "bridge": subprocess.Popen([py, "-m", "catheter_sim_ros.haptic_bridge", "--ros-args", "-p",
                                    "force_scale:=100.0", "-p", f"stats_path:={stats}", "-p",
                                    f"loop_priority:={priority}"],
                                   stdout=logs["bridge"], stderr=subprocess.STDOUT, env=env),
        "device": subprocess.Popen([py, "-m", "catheter_sim_ros.haptic_sim_device", "--ros-args", "-p",
                                    f"profile:={profile}", "-p", "start_delay:=3.0"],
                                   stdout=logs["device"], stderr=subprocess.STDOUT, env=env)}
    try:
        time.sleep(seconds)
    finally:
        for key in ("device", "bridge", "sim"):
            if procs[key].poll() is None:
                procs[key].send_signal(signal.SIGINT)
            try:
                procs[key].wait(timeout=20)
            except subprocess.TimeoutExpired:
                procs[key].kill()
    result = json.loads(stats.read_text()) if stats.is_file() else {}
    result["sim_lag_drops"] = (tmp / "sim.log").read_text().count("dropping the lag")
    result["cpus"] = os.cpu_count()
    result["priority_refused"] = "not allowed here" in (tmp / "bridge.log").read_text()
    print(f"bridge loop over {seconds:g} s ({os.cpu_count()} CPUs, three processes, loop_priority {priority}"
          f"{' refused' if result['priority_refused'] else ''}): "
          f"{result.get('rate_hz', float('nan')):.1f} Hz, jitter median {result.get('jitter_median_ms', 0):.3f} ms, "
          f"p99 {result.get('jitter_p99_ms', float('nan')):.3f} ms, max {result.get('jitter_max_ms', 0):.2f} ms, "
          f"late (> 1.5 periods) {result.get('late_fraction', 0):.2%}; update work median "
          f"{result.get('work_median_ms', 0):.3f} ms, p99 {result.get('work_p99_ms', 0):.3f} ms")
    nan = float("nan")
    print(f"  force error against each new state (device N, force scale 100): local model median "
          f"{result.get('model_error_median_N', nan):.2e}, p99 {result.get('model_error_p99_N', nan):.2e};"
          f" held median {result.get('held_error_median_N', nan):.2e}, p99 "
          f"{result.get('held_error_p99_N', nan):.2e} over {result.get('scored_states', 0)} states whose force "
          f"changed; model/held median {result.get('model_error_relative_median', nan):.2%}; "
          f"{result.get('states', 0)} states, "
          f"{result.get('stale_spells', 0)} stale spells (zero force at most "
          f"{result.get('stale_zero_latency_max_ms', nan):.2f} ms after the deadline), sim lag drops "
          f"{result['sim_lag_drops']}")
    return result


def run(quick: bool = False) -> dict:
    """The local model's one-tick prediction on the README demo (ROS-free), then the bridge's loop with the
    simulated hand replaying an advance-and-twist against the wall (three ROS processes), with the force loop
    at normal scheduling and at real-time priority ``RT_PRIORITY`` (where the system allows it)."""
    prediction = _prediction(quick)
    metrics = {f"prediction_{k}": v for k, v in prediction.items()}
    rate_ok = True
    for name, priority in (("loop", 0), ("loop_rt", RT_PRIORITY)):
        loop = _loop(12.0 if quick else 30.0, priority)
        metrics.update({f"{name}_{k}": v for k, v in loop.items()})
        rate_ok &= loop.get("rate_hz", 0.0) >= 1000.0 * 0.99
        metrics[f"{name}_jitter_goal_met"] = bool(loop.get("jitter_p99_ms", float("inf")) <= 0.5)
    prediction_ok = prediction["model_error_median"] <= 0.05
    return {"scenario": "haptic_loop", "solver": "newton", "params": {"dt": DT, "loop_profile": LOOP_PROFILE},
            "metrics": metrics, "passed": bool(prediction_ok and rate_ok)}
