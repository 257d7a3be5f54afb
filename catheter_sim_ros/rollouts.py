"""Rollouts and parameter sweeps of ``CatheterNav-v0`` episodes, on Ray or on local processes.

    specs = sweep(EpisodeSpec(scene="carotid", policy="follower"),
                  {"target": ["ICA", "ECA"], "seed": range(8), "policy_options.rotation_offset": [0.0, 3.1416]})
    results = run_episodes(specs, backend="ray")          # or "processes" / "serial"; "auto": Ray if installed
    write_results(results, "sweep.jsonl")                 # or .parquet (needs pyarrow)

    python -m catheter_sim_ros.rollouts --target ICA ECA --seeds 8 --sweep policy_options.rotation_offset=0,3.1416 \
        --backend ray -o sweep.jsonl

An :class:`EpisodeSpec` names a scene (and overrides of its YAML keys, for device or contact sweeps), the target,
a policy (``follower``: :class:`~catheter_sim_ros.nav_policies.CentrelineFollower`; ``constant``: a fixed action;
``random``: seeded uniform actions) with its options, the environment's options and a seed. Each episode runs
in a worker and returns an :class:`EpisodeResult` (steps, return, how it ended, the skill metrics, wall time);
an episode that fails (a bad scene key, a solver error) is reported in its result, never raised.

Ray is optional (``pip install .[ray]``). A local Ray (no ``address``) is started on this machine's loopback
only (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` before Ray is imported, and checked after start-up) without the
dashboard and usage statistics; with ``address`` the episodes go to that cluster.
"""
from __future__ import annotations

import copy
import itertools
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

__all__ = ["EpisodeSpec", "EpisodeResult", "run_episode", "run_episodes", "sweep", "write_results", "stop_ray",
           "POLICIES", "BACKENDS"]

POLICIES = ("follower", "constant", "random")
BACKENDS = ("auto", "ray", "processes", "serial")


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: ``scene`` (name or file) with ``scene_overrides`` (dotted YAML keys -> values, e.g.
    ``{"catheter.tip.angle": 1.2}``), ``target``, ``policy`` (one of :data:`POLICIES`) with ``policy_options``
    (follower: ``speed``, ``gain``, ``rotation_offset``; constant: ``action`` [[m/s, rad/s]]), ``env_options``
    (keyword arguments of :class:`~catheter_sim_ros.nav_env.CatheterNavEnv`) and ``seed``."""

    scene: str = "carotid"
    target: object = "ICA"
    policy: str = "follower"
    seed: int = 0
    policy_options: dict = field(default_factory=dict)
    env_options: dict = field(default_factory=dict)
    scene_overrides: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.policy not in POLICIES:
            raise ValueError(f"policy: must be one of {', '.join(POLICIES)} (got {self.policy!r})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed: must be an integer >= 0 (got {self.seed!r})")


@dataclass(frozen=True)
class EpisodeResult:
    """What one episode gave: its ``spec`` (as a mapping), ``steps``, the summed reward ``episode_return``,
    ``terminated`` / ``truncated``, the ``reason`` it ended (``target``, ``wrong_branch``, ``solver_failure``,
    ``max_steps`` or ``error``), the skill ``metrics`` (a mapping; empty on an error), the episode's ``wall_time_s``,
    the ``worker`` (pid) and an ``error`` message ("" when it ran)."""

    spec: dict
    steps: int
    episode_return: float
    terminated: bool
    truncated: bool
    reason: str
    metrics: dict
    wall_time_s: float
    worker: int
    error: str = ""

    def flat(self) -> dict:
        """One flat record (``spec.*``, ``metrics.*`` columns) for a table; NaN as None."""
        row = {f"spec.{k}": (json.dumps(v) if isinstance(v, (dict, list, tuple)) else v)
               for k, v in self.spec.items()}
        row.update({k: v for k, v in asdict(self).items() if k not in ("spec", "metrics")})
        row.update({f"metrics.{k}": v for k, v in self.metrics.items()})
        return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()}


def _set_dotted(data: dict, key: str, value) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ValueError(f"scene_overrides: {key!r} goes through a value that is not a mapping")
    node[parts[-1]] = value


def _scene(spec: EpisodeSpec):
    """The spec's scene: a name or path, or a Scene with the overrides applied to its YAML."""
    if not spec.scene_overrides:
        return spec.scene
    import yaml

    from .scene import find_scene, scene_from_dict
    path = find_scene(spec.scene)
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    data = copy.deepcopy(data)
    for k, v in spec.scene_overrides.items():
        _set_dotted(data, k, v)
    return scene_from_dict(data, name=path.stem, base_dir=path.resolve().parent)


def _policy(spec: EpisodeSpec, env):
    from .nav_policies import CentrelineFollower
    opts = dict(spec.policy_options)
    if spec.policy == "follower":
        if env.path is None:
            raise ValueError("policy follower: needs a vessel graph (a scene with centrelines)")
        return CentrelineFollower(env, **opts)
    if spec.policy == "constant":
        action = np.asarray(opts.pop("action", [[0.02, 0.0]]), dtype=np.float32).reshape(env.action_space.shape)
        if opts:
            raise ValueError(f"policy_options: unknown keys {sorted(opts)} for constant (keys: action)")
        return lambda obs: action
    if opts:
        raise ValueError(f"policy_options: random takes none (got {sorted(opts)})")
    env.action_space.seed(spec.seed)
    return lambda obs: env.action_space.sample()


def run_episode(spec: EpisodeSpec) -> EpisodeResult:
    """Run one episode in this process. Never raises for a bad spec or a failing solver: the result says."""
    from .nav_env import CatheterNavEnv
    start = time.perf_counter()
    steps, total, terminated, truncated, info = 0, 0.0, False, False, {}
    try:
        env = CatheterNavEnv(scene=_scene(spec), target=spec.target, **spec.env_options)
        obs, info = env.reset(seed=int(spec.seed))
        policy = _policy(spec, env)
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            steps += 1
            total += reward
    except (ValueError, TypeError) as exc:
        return EpisodeResult(_spec_dict(spec), steps, total, False, False, "error", {},
                             time.perf_counter() - start, os.getpid(), f"{type(exc).__name__}: {exc}")
    if terminated:
        reason = "target"
    elif info.get("solver_failure"):
        reason = "solver_failure"
    elif info.get("wrong_branch"):
        reason = "wrong_branch"
    else:
        reason = "max_steps"
    return EpisodeResult(_spec_dict(spec), steps, float(total), bool(terminated), bool(truncated), reason,
                         info["metrics"].as_dict(), time.perf_counter() - start, os.getpid(),
                         info.get("solver_failure", ""))


def _spec_dict(spec: EpisodeSpec) -> dict:
    d = asdict(spec)
    if isinstance(d["target"], np.ndarray):
        d["target"] = d["target"].tolist()
    return d


def sweep(base: EpisodeSpec, grid: dict) -> list[EpisodeSpec]:
    """Every combination of ``grid``'s values (key -> list) over ``base``; keys are EpisodeSpec fields or dotted
    ``policy_options.X``, ``env_options.X`` or ``scene_overrides.X`` (``scene_overrides.catheter.tip.angle``)."""
    keys = list(grid)
    for k in keys:
        head = k.split(".", 1)[0]
        if head not in EpisodeSpec.__dataclass_fields__ or ("." in k and head not in
                                                            ("policy_options", "env_options", "scene_overrides")):
            raise ValueError(f"sweep: unknown key {k!r} (fields: {', '.join(EpisodeSpec.__dataclass_fields__)}; "
                             "dotted: policy_options.X, env_options.X, scene_overrides.X)")
    specs = []
    for values in itertools.product(*(list(grid[k]) for k in keys)):
        fields = {}
        nested = {"policy_options": dict(base.policy_options), "env_options": dict(base.env_options),
                  "scene_overrides": dict(base.scene_overrides)}
        for k, v in zip(keys, values):
            head, _, rest = k.partition(".")
            if rest:
                nested[head][rest] = v
            else:
                fields[k] = v
        specs.append(replace(base, **fields, **nested))
    return specs


# -- backends -----------------------------------------------------------------------------------------------
def _local_ray(workers: int | None):
    """(ray, whether this call started it): a Ray on this machine's loopback only."""
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")    # node IP: loopback (read at import)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ip = ray.nodes()[0]["NodeManagerAddress"]
    if ip not in ("127.0.0.1", "::1", "localhost"):
        ray.shutdown()
        raise RuntimeError(f"rollouts: the local Ray bound to {ip}, not loopback (was ray imported before "
                           "catheter_sim_ros.rollouts set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0?)")
    return ray, started


def stop_ray() -> None:
    """Shut down a Ray that ``run_episodes(..., shutdown=False)`` left running (nothing if none)."""
    import sys
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


def _ray_available() -> bool:
    try:
        import importlib.util
        return importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):
        return False


def run_episodes(specs, backend: str = "auto", workers: int | None = None, address: str | None = None,
                 shutdown: bool = True, pool=None) -> list[EpisodeResult]:
    """Run ``specs`` and return their results in the same order.

    Args:
        specs: EpisodeSpecs.
        backend: ``ray``, ``processes`` (a spawn-started process pool on this machine), ``serial`` (this
            process), or ``auto`` (Ray if installed, else processes).
        workers: processes (or Ray CPUs for a local Ray); default: the machine's cores.
        address: a Ray cluster's address (``ray``/``auto`` only); default: a local Ray on loopback.
        shutdown: stop a Ray this call started when it is done.
        pool: an existing ``concurrent.futures`` executor for ``processes`` (its workers stay warm between calls).
    """
    specs = list(specs)
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {', '.join(BACKENDS)} (got {backend!r})")
    if backend == "auto":
        backend = "ray" if (address or _ray_available()) else "processes"
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers: must be an integer >= 1 (got {workers!r})")
    if backend == "serial" or not specs:
        return [run_episode(s) for s in specs]
    if backend == "processes" and pool is not None:
        return list(pool.map(run_episode, specs))
    if backend == "processes":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        # spawn: fresh interpreters, no locks or threads inherited from a caller that has a ROS node or numba
        # threads running
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            return list(pool.map(run_episode, specs))
    if address:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        import ray
        started = not ray.is_initialized()
        if started:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    else:
        ray, started = _local_ray(workers)
    try:
        remote = ray.remote(run_episode)
        return ray.get([remote.remote(s) for s in specs])
    finally:
        if started and shutdown:
            ray.shutdown()


def write_results(results, path) -> Path:
    """Write results as JSON lines (``.jsonl``; one flat record per episode) or Parquet (``.parquet``; needs
    pyarrow)."""
    path = Path(path)
    rows = [r.flat() for r in results]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ValueError("output: Parquet needs pyarrow (pip install pyarrow); or write .jsonl") from None
        pq.write_table(pa.Table.from_pylist(rows), path)
    elif path.suffix in (".jsonl", ".json"):
        with open(path, "w", encoding="utf-8") as fh:
            for row in rows:
                fh.write(json.dumps(row) + "\n")
    else:
        raise ValueError(f"output: must end in .jsonl or .parquet (got {str(path)!r})")
    return path


def _value(text: str):
    """A sweep value from the command line: a number, true/false, JSON, or the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main(argv=None) -> int:
    """Command line of the rollout runner (``--help``)."""
    import argparse
    parser = argparse.ArgumentParser(prog="python -m catheter_sim_ros.rollouts",
                                     description="Run CatheterNav-v0 episodes or sweeps on Ray or local processes.")
    parser.add_argument("--scene", nargs="+", default=["carotid"])
    parser.add_argument("--target", nargs="+", default=["ICA"])
    parser.add_argument("--policy", choices=POLICIES, default="follower")
    parser.add_argument("--seeds", type=int, default=1, help="seeds 0 .. N-1 per combination")
    parser.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2",
                        help="a swept key (policy_options.X, env_options.X, scene_overrides.a.b) and its values")
    parser.add_argument("--backend", choices=BACKENDS, default="auto")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--address", default=None, help="a Ray cluster's address (default: local Ray)")
    parser.add_argument("-o", "--output", default="rollouts.jsonl", help=".jsonl or .parquet")
    args = parser.parse_args(argv)
    try:
        grid = {"scene": args.scene, "target": args.target, "seed": list(range(args.seeds))}
        for item in args.sweep:
            key, sep, values = item.partition("=")
            if not sep or not values:
                raise ValueError(f"--sweep: must be KEY=V1,V2,... (got {item!r})")
            grid[key] = [_value(v) for v in values.split(",")]
        specs = sweep(EpisodeSpec(policy=args.policy), grid)
        start = time.perf_counter()
        results = run_episodes(specs, args.backend, args.workers, args.address)
        out = write_results(results, args.output)
    except (ValueError, RuntimeError) as exc:
        print(f"rollouts: error: {exc}")
        return 2
    wall = time.perf_counter() - start
    ok = sum(r.reason == "target" for r in results)
    print(f"{len(results)} episodes in {wall:.1f} s ({ok} reached the target); wrote {out}")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
