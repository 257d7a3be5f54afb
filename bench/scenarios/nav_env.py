"""CatheterNav-v0 throughput (env steps per second, one env and vectorised), fluoroscopy frame times, and a sweep on
Ray and on processes against one process, beside CathSim's and stEVE's published figures."""
from __future__ import annotations

import os
import time

import numpy as np

#: Published figures the issue compares against: CathSim (MuJoCo, Jianu et al. 2024) reports about 83 env steps
#: per second; stEVE (SOFA, Karstensen et al. 2023) controls at 7.5 Hz and trains on 29 workers.
CATHSIM_STEPS_PER_S = 83.0
STEVE_CONTROL_HZ = 7.5
STEVE_WORKERS = 29


def _make(target):
    import gymnasium

    import catheter_sim_ros  # noqa: F401  (registers the env)
    return gymnasium.make("catheter_sim_ros:CatheterNav-v0", scene="carotid", target=target)


def _scripted(target: str, episodes: int) -> dict:
    """The centreline follower's episodes to one target: steps, wall time and success of each."""
    from catheter_sim_ros.nav_policies import CentrelineFollower
    env = _make(target).unwrapped
    policy = CentrelineFollower(env)
    rates, steps, success = [], [], []
    for k in range(episodes):
        obs, info = env.reset(seed=k)
        n, start = 0, time.perf_counter()
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            n += 1
            if terminated or truncated:
                break
        rates.append(n / (time.perf_counter() - start))
        steps.append(n)
        success.append(bool(terminated))
    return {"steps_per_s": rates, "steps": steps, "success": success,
            "metrics": info["metrics"].as_dict()}


def _random(envs, steps: int, seed: int) -> float:
    """Env steps per second (summed over the vector's envs) under seeded random actions, autoresetting."""
    envs.reset(seed=seed)
    envs.action_space.seed(seed)
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(envs.action_space.sample())
    return steps * envs.num_envs / (time.perf_counter() - start)


def _fluoroscopy(frames: int) -> dict:
    """Per-frame render time (the catheter over the cached vessel) and the view's one-off build, 256 and 512 px."""
    from catheter_sim_ros import Simulation
    from catheter_sim_ros.fluoroscopy import Fluoroscope, FluoroscopySettings, catheter_radii
    sim = Simulation.from_yaml("carotid")
    sim.command(insertion_rate=0.03)
    for _ in range(200):
        state = sim.step(0.01)
    radii = catheter_radii(sim.scene.rod, state)
    out = {}
    for n in (256, 512):
        scope = Fluoroscope(sim.scene.wall, sim.scene.centerlines,
                            FluoroscopySettings(image_size=(n, n), noise=0.02, blur=0.7))
        start = time.perf_counter()
        scope.vessel_path_length()
        out[f"fluoroscopy_view_build_s_{n}"] = time.perf_counter() - start
        times = []
        rng = np.random.default_rng(0)
        for _ in range(frames):
            start = time.perf_counter()
            scope.render(state.positions, radii, rng=rng)
            times.append(time.perf_counter() - start)
        out[f"fluoroscopy_frame_ms_{n}_median"] = 1e3 * float(np.median(times))
    return out


def _sweep(episodes_per_cell: int, workers: int) -> dict:
    """The same sweep (targets x rotation offsets x seeds) in one process, on a process pool and on a local Ray:
    cold (the pool's or Ray's start-up included) and warm (a second sweep on the running workers)."""
    import math
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from catheter_sim_ros.rollouts import EpisodeSpec, run_episodes, stop_ray, sweep
    specs = sweep(EpisodeSpec(scene="carotid", policy="follower"),
                  {"target": ["ICA", "ECA"], "policy_options.rotation_offset": [0.0, math.pi],
                   "seed": list(range(episodes_per_cell))})
    out = {"sweep_episodes": len(specs)}

    def timed(key, **kw):
        start = time.perf_counter()
        results = run_episodes(specs, workers=workers, **kw)
        out[f"sweep_{key}_s"] = time.perf_counter() - start
        out[f"sweep_{key}_reached"] = sum(r.reason == "target" for r in results)

    timed("serial", backend="serial")
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        timed("processes_cold", backend="processes", pool=pool)
        timed("processes_warm", backend="processes", pool=pool)
    try:
        timed("ray_cold", backend="ray", shutdown=False)
        timed("ray_warm", backend="ray", shutdown=False)
    finally:
        stop_ray()
    for key in ("processes_cold", "processes_warm", "ray_cold", "ray_warm"):
        out[f"sweep_{key}_speedup"] = out["sweep_serial_s"] / out[f"sweep_{key}_s"]
    return out


def _vector(steps: int, workers: int) -> dict:
    """The same work (envs seeded 1..n, the same seeded random actions) stepped one env after the other
    (SyncVectorEnv) and in parallel (AsyncVectorEnv, a process per env)."""
    import gymnasium
    out = {}
    for key, cls in (("sync", gymnasium.vector.SyncVectorEnv), ("async", gymnasium.vector.AsyncVectorEnv)):
        envs = cls([lambda: _make("ICA")] * workers)
        try:
            envs.reset(seed=1)
            envs.step(envs.action_space.sample())                  # workers import and compile first
            out[key] = _random(envs, steps, 1)
        finally:
            envs.close()
    return {"vector_sync_steps_per_s": out["sync"], "vector_async_steps_per_s": out["async"],
            "vector_speedup": out["async"] / out["sync"]}


def run(quick: bool = False) -> dict:
    """The centreline follower to the ICA and the ECA (control period 0.1 s = 10 solver ticks), then random
    actions on one env (SyncVectorEnv of 1) and on an AsyncVectorEnv with one worker per core, in this run."""
    import gymnasium
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    episodes = 2 if quick else 5
    steps = 40 if quick else 200
    scripted = {t: _scripted(t, episodes) for t in ("ICA", "ECA")}
    workers = max(1, os.cpu_count() or 1)
    one = gymnasium.vector.SyncVectorEnv([lambda: _make("ICA")])
    try:
        single = _random(one, steps, 0)
    finally:
        one.close()
    vector = _vector(steps, workers)
    fluoroscopy = _fluoroscopy(5 if quick else 30)
    swept = _sweep(1 if quick else 4, workers)
    med = {t: float(np.median(s["steps_per_s"])) for t, s in scripted.items()}
    metrics = {
        "scripted_ica_steps_per_s_median": med["ICA"], "scripted_eca_steps_per_s_median": med["ECA"],
        "scripted_ica_success": all(scripted["ICA"]["success"]),
        "scripted_eca_success": all(scripted["ECA"]["success"]),
        "scripted_ica_steps": int(np.median(scripted["ICA"]["steps"])),
        "scripted_eca_steps": int(np.median(scripted["ECA"]["steps"])),
        "random_single_steps_per_s": single, "vector_workers": workers, **vector,
        "cathsim_published_steps_per_s": CATHSIM_STEPS_PER_S, "steve_published_control_hz": STEVE_CONTROL_HZ,
        "steve_published_workers": STEVE_WORKERS,
        **fluoroscopy, **swept,
    }
    return {"scenario": "nav_env", "solver": "newton",
            "params": {"scene": "carotid", "control_period_s": 0.1, "tick_s": 0.01, "episodes": episodes,
                       "random_steps": steps},
            "samples": {t: {"steps_per_s": s["steps_per_s"], "steps": s["steps"]} for t, s in scripted.items()},
            "episode_metrics": {t: s["metrics"] for t, s in scripted.items()},
            "metrics": metrics,
            "passed": bool(metrics["scripted_ica_success"] and metrics["scripted_eca_success"])}
