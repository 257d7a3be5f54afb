"""The rollout and sweep runner: specs, the serial, process-pool and Ray backends agree, results as JSON lines and
Parquet, errors in results instead of exceptions."""
import json
import math

import pytest

pytest.importorskip("gymnasium")

from catheter_sim_ros.rollouts import EpisodeSpec, main, run_episode, run_episodes, sweep, write_results  # noqa: E402

GRID = {"target": ["ICA", "ECA"], "policy_options.rotation_offset": [0.0, math.pi]}


def _same(a, b):
    assert (a.steps, a.reason, a.terminated, a.truncated) == (b.steps, b.reason, b.terminated, b.truncated)
    assert a.episode_return == b.episode_return                 # bit for bit: seeded, deterministic solver
    assert json.dumps(a.metrics) == json.dumps(b.metrics)


@pytest.fixture(scope="module")
def serial():
    specs = sweep(EpisodeSpec(scene="carotid", policy="follower"), GRID)
    return specs, run_episodes(specs, backend="serial")


def test_sweep_is_the_grid_and_names_bad_keys():
    specs = sweep(EpisodeSpec(policy_options={"speed": 0.02}), {**GRID, "seed": [0, 1, 2]})
    assert len(specs) == 12
    assert {(s.target, s.policy_options["rotation_offset"], s.seed) for s in specs} == {
        (t, o, k) for t in GRID["target"] for o in GRID["policy_options.rotation_offset"] for k in (0, 1, 2)}
    assert all(s.policy_options["speed"] == 0.02 for s in specs)      # the base's options are kept
    with pytest.raises(ValueError, match="sweep: unknown key 'colour'"):
        sweep(EpisodeSpec(), {"colour": [1]})
    with pytest.raises(ValueError, match="policy: must be one of"):
        EpisodeSpec(policy="expert")


def test_serial_runs_reach_or_miss_as_the_rotation_says(serial):
    specs, results = serial
    for spec, res in zip(specs, results):
        steered = spec.policy_options["rotation_offset"] == 0.0
        assert res.reason == ("target" if steered else "wrong_branch"), spec
        assert res.metrics["success"] == steered and res.steps > 5
    # a bad spec is a result with the reason, not an exception
    bad = run_episode(EpisodeSpec(scene_overrides={"catheter.tip.angle": "steep"}))
    assert bad.reason == "error" and "catheter.tip.angle" in bad.error and bad.metrics == {}
    bad = run_episode(EpisodeSpec(target="SFA"))
    assert bad.reason == "error" and "unknown branch 'SFA'" in bad.error


def test_process_pool_and_local_ray_give_the_serial_results(serial):
    specs, results = serial
    for backend in ("processes", "ray"):
        other = run_episodes(specs, backend=backend, workers=2)
        assert len(other) == len(results)
        for a, b in zip(results, other):
            _same(a, b)
        assert len({r.worker for r in other}) >= 1


def test_results_as_json_lines_and_parquet(serial, tmp_path):
    _, results = serial
    path = write_results(results, tmp_path / "sweep.jsonl")
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(rows) == len(results) and rows[0]["spec.target"] == "ICA"
    assert rows[0]["metrics.success"] is True and rows[1]["metrics.time_to_target"] is None     # NaN as null
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(write_results(results, tmp_path / "sweep.parquet"))
    assert table.num_rows == len(results) and table.column("reason").to_pylist() == [r.reason for r in results]
    with pytest.raises(ValueError, match="jsonl or .parquet"):
        write_results(results, tmp_path / "sweep.csv")


def test_command_line(tmp_path, capsys):
    out = tmp_path / "cli.jsonl"
    assert main(["--target", "ECA", "--seeds", "2", "--backend", "serial", "-o", str(out),
                 "--sweep", "policy_options.speed=0.02,0.03"]) == 0
    assert "4 episodes" in capsys.readouterr().out and len(out.read_text().splitlines()) == 4
    assert main(["--sweep", "nonsense", "-o", str(out)]) == 2
