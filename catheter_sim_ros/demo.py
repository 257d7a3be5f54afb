"""The README demo: sim_node on the default scene, a scripted ~20 s advance-and-twist, a run log, a plot.

    python -m catheter_sim_ros.demo [--scene carotid] [--profile advance_twist | PATH]
                                    [--output runs/]

Starts ``sim_node`` and ``teleop_script`` as separate processes (as a user would with ``ros2 run``),
stops the node with SIGINT when the profile is over, then summarises the run from its log, checks it
with ``catheter_log verify`` and writes ``run.png`` beside it. DDS is kept on loopback.
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .profile import DEMO_PROFILE, find_profile
from .scene import DEFAULT_SCENE

__all__ = ["main"]

#: The demo scores its run against the external carotid: the profile's twist (+0.5 rad/s, then back) turns the
#: default scene's J tip there at the fork (the tip reaches the target 14 s in).
DEMO_TARGET = "ECA"


def summarise(log_path: Path) -> dict:
    from msg_tools.catheter_log import RunLog, log_tables
    log = RunLog(log_path)
    t = log_tables(log)
    tip = t["tip"][1]
    joints = t["joints"][1]
    wrench = t["base_wrench"][1]
    diags = log.decoded("diagnostics") if "diagnostics" in log.topics else []
    rtf, step = [], []
    for _, d in diags:
        for s in d.status:
            if s.name.endswith("solver"):
                v = {kv.key: kv.value for kv in s.values}
                if int(v.get("steps", 0)) > 0:
                    rtf.append(float(v["real_time_factor"]))
                    step.append(float(v["step_time_median_ms"]))
    return dict(
        ticks=int(tip.shape[0]),
        sim_time=float(tip[-1, 0] - tip[0, 0]) if tip.shape[0] > 1 else 0.0,
        inserted_length=float(joints[-1, 1]) if joints.size else float("nan"),
        base_rotation=float(joints[-1, 2]) if joints.size else float("nan"),
        tip_travel=float(np.sum(np.linalg.norm(np.diff(tip[:, 1:], axis=0), axis=1))) if tip.shape[0] > 1 else 0.0,
        peak_base_force=float(np.max(np.linalg.norm(wrench[:, 1:4], axis=1))) if wrench.size else 0.0,
        real_time_factor=float(np.median(rtf)) if rtf else float("nan"),
        step_time_ms=float(np.median(step)) if step else float("nan"),
        commands=int(t["commands"][1].shape[0]), rate=float(log.parameters.get("rate", float("nan"))))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m catheter_sim_ros.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default=DEFAULT_SCENE)
    parser.add_argument("--profile", default=DEMO_PROFILE, help="profile path or built-in name (default "
                        f"{DEMO_PROFILE})")
    parser.add_argument("--output", default="runs", help="folder for the run log (default runs/)")
    args = parser.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(110, 209)))
    try:
        profile = find_profile(args.profile)
    except ValueError as exc:
        parser.error(str(exc))
    log_path = Path(args.output) / time.strftime("demo_%Y%m%d_%H%M%S")
    py = sys.executable
    print(f"sim_node: scene {args.scene}, run log {log_path} (DDS on loopback, domain {os.environ['ROS_DOMAIN_ID']})")
    node = subprocess.Popen([py, "-m", "catheter_sim_ros.sim_node", "--ros-args", "-p", f"scene:={args.scene}",
                             "-p", f"log_path:={log_path}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        print(f"teleop_script: {profile}")
        script = subprocess.run([py, "-m", "catheter_sim_ros.teleop_script", str(profile), "--wait", "60"],
                                capture_output=True, text=True)
        if script.returncode != 0:
            print(script.stdout + script.stderr, file=sys.stderr)
        time.sleep(0.5)
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGINT)
        try:
            out, _ = node.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
            out, _ = node.communicate()
    if node.returncode != 0 or script.returncode != 0:
        print(out, file=sys.stderr)
        print(f"demo: sim_node exited {node.returncode}, teleop_script {script.returncode}", file=sys.stderr)
        return 1
    from msg_tools.catheter_log import plot_log, score_log, verify_log
    s = summarise(log_path)
    png = plot_log(log_path, log_path / "run.png")
    check = verify_log(log_path)
    try:                   # the default scene's branch the demo's twist takes; other scenes: no target
        score, target = score_log(log_path, target=DEMO_TARGET), DEMO_TARGET
    except ValueError:
        score, target = score_log(log_path), None
    print(f"simulated        {s['sim_time']:.2f} s, {s['ticks']} ticks, {s['commands']} commands received")
    print(f"inserted length  {s['inserted_length'] * 1e3:.1f} mm, base rotation {s['base_rotation']:.2f} rad")
    print(f"tip travel       {s['tip_travel'] * 1e3:.1f} mm")
    print(f"peak base force  {s['peak_base_force'] * 1e3:.2f} mN")
    print(f"real-time factor {s['real_time_factor']:.2f} (paced by the wall clock); solver step median "
          f"{s['step_time_ms']:.2f} ms of a {1e3 / s['rate']:.0f} ms tick")
    print(f"verify           {'OK' if check['ok'] else 'FAILED'}: {check['message']}")
    print(f"score            target {target or 'none'}: {'reached' if score.success else 'not reached'}, tip "
          f"path {score.tip_path_length * 1e3:.1f} mm, wall force max {score.max_wall_force * 1e3:.1f} mN, "
          f"{score.wall_contacts} wall contacts (catheter_log score {log_path} --target {target or ''})")
    print(f"run log          {log_path}  (catheter_log info {log_path})")
    print(f"plot             {png}")
    return 0 if check["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
