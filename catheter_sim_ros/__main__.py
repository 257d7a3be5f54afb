"""``python -m catheter_sim_ros``: run a scripted insertion on a scene without ROS and summarise it.

Usage:

    python -m catheter_sim_ros                      # default scene, ~20 s advance-and-twist profile
    python -m catheter_sim_ros --scene helix_tube --duration 10 --output run.npz
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from .scene import DEFAULT_SCENE, builtin_scenes
from .simulation import Simulation


def scripted_commands(t: float, duration: float) -> tuple[float, float]:
    """Advance at 4 mm/s; twist at +0.5 rad/s during the second quarter and -0.5 rad/s during the
    third (a trainee's advance-and-twist)."""
    a = t / duration
    rot = 0.5 if 0.25 <= a < 0.5 else (-0.5 if 0.5 <= a < 0.75 else 0.0)
    return 0.004, rot


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m catheter_sim_ros", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default=DEFAULT_SCENE,
                        help=f"built-in scene name or YAML path (built-in: {', '.join(builtin_scenes())})")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    parser.add_argument("--rate", type=float, default=100.0, help="steps per second (default 100)")
    parser.add_argument("--output", default="", help="write the tip path and base wrench to this .npz")
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.rate > 0):
        parser.error("--duration and --rate must be > 0")
    try:
        sim = Simulation.from_yaml(args.scene)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    dt = 1.0 / args.rate
    n = int(round(args.duration * args.rate))
    t_hist, tip, wrench, ins, rot = [], [], [], [], []
    failed, iters, step_times = 0, 0, []
    start = time.perf_counter()
    state = sim.state
    for i in range(n):
        v, w = scripted_commands(i * dt, args.duration)
        sim.command(insertion_rate=v, rotation_rate=w)
        state = sim.step(dt)
        failed += not (state.converged or state.relaxing)
        iters += state.iterations
        step_times.append(state.wall_time)
        t_hist.append(state.time)
        tip.append(state.tip_position)
        wrench.append(state.base_wrench)
        ins.append(state.inserted_length)
        rot.append(state.base_rotation)
    wall = time.perf_counter() - start
    tip = np.array(tip)
    wrench = np.array(wrench)
    travel = float(np.sum(np.linalg.norm(np.diff(tip, axis=0), axis=1))) if n > 1 else 0.0
    st = np.array(step_times) * 1e3
    print(f"scene            {sim.scene.name} ({sim.scene.solver.name} solver, {sim.stepper.size} strain "
          f"coordinates, {sim.scene.contact.nodes} contact nodes)")
    print(f"simulated        {state.time:.2f} s in {n} steps, wall {wall:.2f} s, real-time factor "
          f"{state.time / wall:.2f}")
    print(f"inserted length  {state.inserted_length * 1e3:.1f} mm, base rotation {state.base_rotation:.2f} rad")
    print(f"tip              {np.array2string(state.tip_position * 1e3, precision=2)} mm, travel "
          f"{travel * 1e3:.1f} mm")
    print(f"peak base force  {np.max(np.linalg.norm(wrench[:, :3], axis=1)) * 1e3:.3f} mN")
    print(f"step time        median {np.median(st):.2f} ms, p99 {np.percentile(st, 99):.2f} ms")
    print(f"convergence      {n - failed}/{n} steps converged, {iters / max(n, 1):.2f} iterations/step")
    if args.output:
        np.savez(args.output, t=np.array(t_hist), tip=tip, base_wrench=wrench,
                 inserted_length=np.array(ins), base_rotation=np.array(rot))
        print(f"wrote            {args.output}")
    return 0 if failed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
