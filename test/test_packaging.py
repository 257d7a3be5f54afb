"""Packaging contract, checked without installing: dependencies declared where ROS and pip users look, data
files installed, the launch file and RViz config consistent with the node, data found through every install
layout (the installs themselves are exercised in test_install.py)."""
from __future__ import annotations

import ast
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

from catheter_sim_ros import resources
from catheter_sim_ros.scene import DEFAULT_SCENE, builtin_scenes

ROOT = Path(__file__).resolve().parents[1]
#: pip name -> rosdep key, for install_requires entries that have one
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "PyYAML": "python3-yaml",
               "matplotlib": "python3-matplotlib", "rosbags": "python3-rosbags-pip"}
#: python packages of the ROS message/client libraries the code may import -> their package.xml key
ROS_PACKAGES = ("rclpy", "std_msgs", "std_srvs", "geometry_msgs", "sensor_msgs", "visualization_msgs",
                "diagnostic_msgs", "rosgraph_msgs", "rcl_interfaces", "builtin_interfaces", "nav_msgs")
#: packages that come with rclpy's own wheel dependencies (no ros-jazzy-* wheel of their own needed)
WITH_RCLPY = ("rcl_interfaces", "builtin_interfaces")


def _setup_call() -> dict:
    """The keyword arguments of setup() in setup.py, evaluated where they are literals."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    consts = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            try:
                consts[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    out = {}
    for kw in call.keywords:
        try:
            out[kw.arg] = ast.literal_eval(kw.value)
        except ValueError:
            if kw.arg == "extras_require":
                out[kw.arg] = {ast.literal_eval(k): consts.get(getattr(v, "id", ""), None)
                               if isinstance(v, ast.Name) else ast.literal_eval(v)
                               for k, v in zip(kw.value.keys, kw.value.values)}
            elif kw.arg == "data_files":
                # (destination evaluated with setup.py's constants, source globs as written)
                out[kw.arg] = [(eval(compile(ast.Expression(e.elts[0]), "setup.py", "eval"), {}, consts),
                                ast.unparse(e.elts[1])) for e in kw.value.elts]
    return out


def _requirement_name(req: str) -> str:
    return re.split(r"[<>=!\[; ]", req, maxsplit=1)[0]


def _package_xml() -> dict[str, set[str]]:
    root = ET.parse(ROOT / "package.xml").getroot()
    deps = {}
    for tag in ("exec_depend", "test_depend", "depend", "build_depend"):
        deps[tag] = {e.text.strip() for e in root.findall(tag)}
    deps["comments"] = (ROOT / "package.xml").read_text()
    return deps


def _imported_top_level(paths) -> set[str]:
    names = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


def _code_files():
    return [p for d in ("catheter_sim_ros", "msg_tools") for p in (ROOT / d).glob("*.py")]


def _readme_pip_line() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^pip install (.+?)\s+#", text, flags=re.M)
    assert m, "README: the system-ROS section must have a `pip install ...  # ...` line"
    return m.group(1)


def test_every_install_requires_entry_has_a_rosdep_key_or_is_in_the_readme_pip_line():
    setup = _setup_call()
    deps = _package_xml()
    pip_line = _readme_pip_line()
    for req in setup["install_requires"]:
        name = _requirement_name(req)
        if name == "setuptools":
            continue
        key = ROSDEP_KEYS.get(name)
        if key:
            assert key in deps["exec_depend"], f"package.xml: {name} needs <exec_depend>{key}</exec_depend>"
        else:
            assert re.search(rf"\b{re.escape(name)}\b", pip_line), f"README pip line lacks {name}: {pip_line}"
            assert name in deps["comments"], f"package.xml: say why {name} has no rosdep key"
    for req in setup["extras_require"]["test"]:
        name = _requirement_name(req)
        if name.startswith("ros-jazzy-"):
            assert name[len("ros-jazzy-"):].replace("-", "_") in deps["test_depend"], name
    assert "mcap-ros2-support" in pip_line and "mcap-ros2-support" in deps["comments"]


def test_ros_imports_are_declared_and_the_standalone_extra_holds_only_what_is_imported():
    imported = _imported_top_level(_code_files()) & set(ROS_PACKAGES)
    deps = _package_xml()
    for pkg in imported:
        assert pkg in deps["exec_depend"], f"package.xml lacks <exec_depend>{pkg}</exec_depend>"
    wheels = {_requirement_name(r)[len("ros-jazzy-"):].replace("-", "_")
              for r in _setup_call()["extras_require"]["standalone"]}
    assert wheels == imported - set(WITH_RCLPY), (wheels, imported)


def test_data_files_install_everything_the_scenes_launch_file_and_demo_need():
    installed = {dest: pattern for dest, pattern in _setup_call()["data_files"]}
    share = "share/catheter_sim_ros"
    for folder, pattern in (("launch", "launch/*.launch.py"), ("config/scenes", "config/scenes/*.yaml"),
                            ("config/vessels", "config/vessels/*.blobs"),
                            ("config/profiles", "config/profiles/*.yaml")):
        assert f"{share}/{folder}" in installed and pattern in installed[f"{share}/{folder}"], folder
    assert "config/*.rviz" in installed[f"{share}/config"] and "config/*.yaml" in installed[f"{share}/config"]
    # every file a built-in scene refers to lies in an installed folder, relative to the scene's own
    for scene in (ROOT / "config" / "scenes").glob("*.yaml"):
        vessel = (yaml.safe_load(scene.read_text()) or {}).get("vessel") or {}
        if "path" in vessel:
            target = (scene.parent / vessel["path"]).resolve()
            assert target.is_file(), (scene.name, vessel["path"])
            rel = target.relative_to(ROOT.resolve()).as_posix()
            folder = rel.rsplit("/", 1)[0]
            assert f"{share}/{folder}" in installed, f"{scene.name}: {rel} is not installed"


def test_share_dirs_follow_the_module_prefix_and_the_ament_index(tmp_path, monkeypatch):
    """A pip or colcon install puts data in <prefix>/share next to <prefix>/lib/pythonX.Y/site-packages; a
    module imported from elsewhere still finds it through AMENT_PREFIX_PATH (as ament_index_python would)."""
    prefix = tmp_path / "prefix"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / "catheter_sim_ros"
    marker.parent.mkdir(parents=True)
    marker.touch()
    scenes = prefix / "share" / "catheter_sim_ros" / "config" / "scenes"
    scenes.mkdir(parents=True)
    (scenes / "only_here.yaml").write_text("name: only_here\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'no_such_prefix'}{os.pathsep}{prefix}")
    assert prefix / "share" / "catheter_sim_ros" in resources.share_dirs()
    assert resources.builtin_files("scenes")["only_here"] == scenes / "only_here.yaml"
    assert builtin_scenes()["only_here"] == scenes / "only_here.yaml"
    # the package's own share directory still wins for the shipped names
    shipped = ROOT / "config" / "scenes" / f"{DEFAULT_SCENE}.yaml"
    assert builtin_scenes()[DEFAULT_SCENE].read_bytes() == shipped.read_bytes()
    assert builtin_scenes()[DEFAULT_SCENE] != scenes / f"{DEFAULT_SCENE}.yaml"


def test_launch_file_parses_and_refers_to_installed_files_and_executables():
    path = ROOT / "launch" / "sim.launch.py"
    tree = ast.parse(path.read_text())
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    scripts = {e.split("=")[0].strip() for e in _setup_call()["entry_points"]["console_scripts"]}
    for exe in ("sim_node", "teleop_script", "teleop_keyboard", "haptic_bridge", "haptic_sim_device"):
        assert exe in strings and exe in scripts, exe
    for rel in ("sim_node.yaml", "catheter_sim.rviz"):
        assert rel in strings and (ROOT / "config" / rel).is_file(), rel
    assert "catheter_sim" in strings                      # the node name the topics and params file use
    assert DEFAULT_SCENE in strings
    imported = _imported_top_level([path])
    assert imported <= {"launch", "launch_ros"}, imported
    try:                                                  # the real thing where a ROS 2 install provides it
        import launch  # noqa: F401
        import launch_ros  # noqa: F401
    except ImportError:
        return
    import importlib.util
    spec = importlib.util.spec_from_file_location("sim_launch", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    names = {a.name for a in description.get_launch_arguments()}
    assert {"scene", "params_file", "log_path", "rviz", "teleop", "profile"} <= names


def test_rviz_config_shows_the_node_topics_with_their_qos():
    cfg = yaml.safe_load((ROOT / "config" / "catheter_sim.rviz").read_text())
    manager = cfg["Visualization Manager"]
    params = yaml.safe_load((ROOT / "config" / "sim_node.yaml").read_text())["/catheter_sim"]["ros__parameters"]
    assert manager["Global Options"]["Fixed Frame"] == params["world_frame"]
    topics = {d["Topic"]["Value"]: d for d in manager["Displays"] if "Topic" in d}
    expected = {"/catheter_sim/vessel_markers": "rviz_default_plugins/MarkerArray",
                "/catheter_sim/markers": "rviz_default_plugins/MarkerArray",
                "/catheter_sim/poses": "rviz_default_plugins/PoseArray",
                "/catheter_sim/contacts": "rviz_default_plugins/PointCloud2",
                "/catheter_sim/base_wrench": "rviz_default_plugins/Wrench"}
    for topic, cls in expected.items():
        assert topics[topic]["Class"] == cls, topic
        assert topics[topic]["Topic"]["Reliability Policy"] == "Reliable", topic
    # the vessel is published once, latched: a volatile subscriber would never see it
    assert topics["/catheter_sim/vessel_markers"]["Topic"]["Durability Policy"] == "Transient Local"
    assert all(t["Topic"]["Durability Policy"] == "Volatile" for k, t in topics.items()
               if k != "/catheter_sim/vessel_markers")


def test_tests_live_in_test_and_lint_tests_are_there():
    assert not (ROOT / "tests").exists()
    cfg = (ROOT / "setup.cfg").read_text()
    assert re.search(r"^testpaths = test$", cfg, flags=re.M)
    for name in ("test_flake8.py", "test_pep257.py"):
        assert (ROOT / "test" / name).is_file()
    deps = _package_xml()
    assert {"ament_flake8", "ament_pep257", "python3-pytest"} <= deps["test_depend"]


def test_every_benchmark_scenario_imports_and_lists():
    """Benchmarks are not tests, but they must still run: a renamed helper broke one before."""
    import subprocess
    import sys
    res = subprocess.run([sys.executable, "-m", "bench", "list"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    listed = {line.split()[0] for line in res.stdout.splitlines() if line.strip()}
    registry = (ROOT / "bench" / "scenarios" / "__init__.py").read_text()
    registered = set(re.findall(r'^    "(\w+)": \w+\.run\w*,$', registry, flags=re.M))
    assert listed == registered and {"realtime_step", "lumen", "node_latency"} <= listed
