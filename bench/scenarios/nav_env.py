"""CatheterNav-v0 throughput: env steps per second, one env and vectorised, beside CathSim's and stEVE's figures."""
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
    many = gymnasium.vector.AsyncVectorEnv([lambda: _make("ICA")] * workers)
    try:
        _random(many, 5, 1)                                  # workers import and compile first
        vector = _random(many, steps, 1)
    finally:
        many.close()
    med = {t: float(np.median(s["steps_per_s"])) for t, s in scripted.items()}
    metrics = {
        "scripted_ica_steps_per_s_median": med["ICA"], "scripted_eca_steps_per_s_median": med["ECA"],
        "scripted_ica_success": all(scripted["ICA"]["success"]),
        "scripted_eca_success": all(scripted["ECA"]["success"]),
        "scripted_ica_steps": int(np.median(scripted["ICA"]["steps"])),
        "scripted_eca_steps": int(np.median(scripted["ECA"]["steps"])),
        "random_single_steps_per_s": single, "random_vector_steps_per_s": vector, "vector_workers": workers,
        "vector_speedup": vector / single,
        "cathsim_published_steps_per_s": CATHSIM_STEPS_PER_S, "steve_published_control_hz": STEVE_CONTROL_HZ,
        "steve_published_workers": STEVE_WORKERS,
    }
    return {"scenario": "nav_env", "solver": "newton",
            "params": {"scene": "carotid", "control_period_s": 0.1, "tick_s": 0.01, "episodes": episodes,
                       "random_steps": steps},
            "samples": {t: {"steps_per_s": s["steps_per_s"], "steps": s["steps"]} for t, s in scripted.items()},
            "episode_metrics": {t: s["metrics"] for t, s in scripted.items()},
            "metrics": metrics,
            "passed": bool(metrics["scripted_ica_success"] and metrics["scripted_eca_success"])}
