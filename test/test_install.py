"""The package installed the ways users install it, used from outside the source tree.

A copy of the tracked files (what a fresh clone has) goes into a colcon workspace ``ws/src/catheter_sim_ros``;
a fresh virtual environment gets it with ``pip install`` (not editable) plus colcon from the package index,
and ``colcon build`` (no symlink install) builds it there. Every built-in scene then runs from a folder that is
not the source tree, and the colcon-installed ``lib/catheter_sim_ros/sim_node`` starts on the default scene and
publishes. Marked ``install`` (a minute or two: a venv and two installs) and selected by scripts/test.sh (the
README's test command) through ``CATHETER_SIM_INSTALL_TESTS=1`` (see conftest.py); ``colcon test`` leaves them out.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.install

ROOT = Path(__file__).resolve().parents[1]
PIP_TIMEOUT = 900          # s: a cold pip cache downloads the ROS 2 wheels (~150 MB)
#: what a scene, the demo, ros2 launch or RViz needs under share/catheter_sim_ros/
SHARE_FILES = ["package.xml", "launch/sim.launch.py", "config/sim_node.yaml", "config/catheter_sim.rviz",
               "config/profiles/advance_twist.yaml", "config/scenes/carotid.yaml",
               "config/vessels/carotid_bifurcation.blobs", "config/vessels/aortic_arch_II.blobs"]


def _tracked_files(root: Path) -> list[Path]:
    """The files a fresh clone has (git's index) plus new ones git does not ignore, or every file outside
    build/venv folders without git."""
    try:
        out = subprocess.run(["git", "-C", str(root), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             capture_output=True, check=True, timeout=60).stdout
        return [Path(p) for p in out.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired):
        skip = {".git", ".venv", "build", "install", "log", "runs", "__pycache__", ".pytest_cache"}
        return [p.relative_to(root) for p in root.rglob("*")
                if p.is_file() and not skip.intersection(p.relative_to(root).parts)]


def _run(cmd, timeout, **kw):
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    assert res.returncode == 0, f"{cmd} exited {res.returncode}:\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    return res


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "catheter_sim_ros"
    for rel in _tracked_files(ROOT):
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    venv = ws / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], 300)
    (venv / "COLCON_IGNORE").touch()
    py = venv / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "-q", "--progress-bar", "off", f"{src}[standalone]",
          "colcon-common-extensions"], PIP_TIMEOUT)
    return {"ws": ws, "src": src, "venv": venv, "python": py}


def test_pip_install_runs_every_builtin_scene_outside_the_source_tree(workspace, tmp_path):
    script = textwrap.dedent("""
        import json, sys
        import catheter_sim_ros
        from catheter_sim_ros import Simulation
        from catheter_sim_ros.profile import DEMO_PROFILE, find_profile, load_profile
        from catheter_sim_ros.scene import DEFAULT_SCENE, builtin_scenes
        out = {"module": catheter_sim_ros.__file__, "scenes": {}, "default": DEFAULT_SCENE,
               "profile": str(find_profile(DEMO_PROFILE)), "segments": len(load_profile(DEMO_PROFILE).segments)}
        for name, path in builtin_scenes().items():
            sim = Simulation.from_yaml(name)
            sim.command(insertion_rate=0.005)
            states = [sim.step(0.01) for _ in range(20)]
            out["scenes"][name] = {"path": str(path), "converged": all(s.converged for s in states),
                                   "inserted": states[-1].inserted_length - states[0].inserted_length,
                                   "room": sim.scene.rod.length - states[0].inserted_length}
        from catheter_sim_ros.real_anatomy import real_cases
        out["real_cases"] = {k: str(v) for k, v in real_cases().items()}
        print(json.dumps(out))
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "CATHETER_SIM_SCENE_PATH")}
    res = _run([str(workspace["python"]), "-c", script], 600, cwd=tmp_path, env=env)
    out = json.loads(res.stdout.strip().splitlines()[-1])
    venv = workspace["venv"].resolve()
    assert Path(out["module"]).resolve().is_relative_to(venv), out["module"]
    share = venv / "share" / "catheter_sim_ros"
    expected = sorted(p.stem for p in (ROOT / "config" / "scenes").glob("*.yaml"))
    assert sorted(out["scenes"]) == expected
    for name, scene in out["scenes"].items():
        assert Path(scene["path"]).resolve().is_relative_to(share), (name, scene["path"])
        assert scene["converged"], name
        if scene["room"] > 1e-3:             # it advanced, unless the scene starts fully inserted (sphere)
            assert scene["inserted"] > 0.5 * 19 * 0.01 * 0.005, name
    assert out["default"] in out["scenes"]
    expected_cases = sorted(p.name[:-len("_centerline.csv")]
                            for p in (ROOT / "config" / "anatomy" / "aneurisk").glob("*_centerline.csv"))
    assert sorted(out["real_cases"]) == expected_cases and expected_cases
    for path in out["real_cases"].values():
        assert Path(path).resolve().is_relative_to(share), path
        assert (Path(path).parent / "SOURCES.md").is_file()
    assert Path(out["profile"]).resolve().is_relative_to(share) and out["segments"] > 0
    for rel in SHARE_FILES:
        assert (share / rel).is_file(), rel


def test_colcon_build_installs_a_sim_node_that_starts_on_the_default_scene(workspace, tmp_path):
    from ros_harness import Observer, stop_node

    ws, venv = workspace["ws"], workspace["venv"]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    _run([str(venv / "bin" / "colcon"), "build", "--base-paths", "src", "--packages-select", "catheter_sim_ros",
          "--event-handlers", "console_cohesion+"], 600, cwd=ws, env=env)
    prefix = ws / "install" / "catheter_sim_ros"
    exe = prefix / "lib" / "catheter_sim_ros" / "sim_node"
    assert exe.is_file() and os.access(exe, os.X_OK)
    for name in ("teleop_script", "teleop_keyboard", "catheter_log", "haptic_bridge", "haptic_sim_device"):
        assert (prefix / "lib" / "catheter_sim_ros" / name).is_file(), name
    share = prefix / "share" / "catheter_sim_ros"
    for rel in SHARE_FILES:
        assert (share / rel).is_file(), rel
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "catheter_sim_ros").is_file()

    # as a user would: source the workspace, then run the executable from somewhere else
    log = open(tmp_path / "sim_node.log", "w")
    proc = subprocess.Popen(["bash", "-c", f"source {ws / 'install' / 'setup.bash'} && exec {exe} --ros-args "
                             f"-p rate:=50"], cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
    obs = Observer("catheter_install_observer")
    try:
        obs.wait_for(lambda: len(obs.joints) >= 20, timeout=90, what="20 joint states from the colcon sim_node")
    finally:
        obs.close()
        code = stop_node(proc, signal.SIGINT)
        log.close()
    text = (tmp_path / "sim_node.log").read_text()
    assert code == 0, text
    # the scene came from the colcon install's share directory, found through the module's own prefix
    assert f"({share.resolve() / 'config' / 'scenes' / 'carotid.yaml'})" in text or \
        f"({share / 'config' / 'scenes' / 'carotid.yaml'})" in text, text
    assert "scene 'carotid'" in text and "50 Hz" in text, text
