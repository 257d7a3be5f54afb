"""Scene validation: every bad value is a ValueError that names the key and the allowed range."""
import copy

import pytest
import yaml

from catheter_sim_ros import Simulation
from catheter_sim_ros.scene import builtin_scenes, load_scene, scene_data, scene_from_dict

BASE = scene_data("catheter_tube")


def _with(path, value):
    data = copy.deepcopy(BASE)
    d = data
    *head, last = path
    for p in head:
        d = d.setdefault(p, {}) if isinstance(p, str) else d[p]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value
    return data


@pytest.mark.parametrize("path,value,match", [
    (("catheter", "sections", 0, "length"), -0.1, r"catheter\.sections\[0\]\.length: must be in \(0"),
    (("catheter", "sections", 0, "youngs_modulus"), 0.0, r"youngs_modulus: must be in \(0"),
    (("catheter", "sections", 0, "poissons_ratio"), 0.7, r"poissons_ratio: must be in \(-1.0, 0.5\]"),
    (("catheter", "sections", 0, "poissons_ratio"), -1.0, r"poissons_ratio: must be in \(-1.0, 0.5\]"),
    (("catheter", "sections", 0, "outer_radius"), "thick", r"outer_radius: must be a number"),
    (("catheter", "sections", 0, "inner_radius"), 1e-3, r"inner_radius: must be in \[0.0, 0.00028\)"),
    (("catheter", "sections", 0, "stiffness"), [1.0, 2.0], r"catheter\.sections\[0\]\.stiffness: must be 6 finite"),
    (("catheter", "sections", 0, "colour"), "red", r"catheter\.sections\[0\]\.colour: unknown key"),
    (("catheter", "tip"), {"shape": "j", "radius": 0.01, "angle": 7.0}, r"catheter\.tip\.angle: must be in"),
    (("catheter", "tip"), {"shape": "pigtail"},
     r"catheter\.tip\.shape: must be one of straight, j, hockey_stick, simmons"),
    (("catheter", "tip"), {"shape": "j", "radius": 0.01, "angle": 1.0, "tip_length": 0.01},
     r"catheter\.tip\.tip_length: unknown key"),
    (("catheter", "tip"), {"shape": "simmons", "radius": 0.01, "angle": 3.0},
     r"catheter\.tip\.reverse_radius: is required"),
    (("model", "modes"), 0, r"model\.modes: must be in \[1"),
    (("model", "max_segment_length"), 0.0, r"model\.max_segment_length: must be in \(0.0, 10.0\]"),
    (("model", "strains"), "timoshenko", r"model\.strains: must be one of cosserat, kirchhoff"),
    (("vessel", "type"), "aorta9", r"vessel\.type: must be one of"),
    (("vessel", "radius"), -2e-3, r"vessel\.radius: must be > 0"),
    (("vessel", "wobble"), 1.0, r"vessel\.wobble: unknown key"),
    (("contact", "stiffness"), float("nan"), r"contact\.stiffness: must be finite"),
    (("contact", "friction"), -0.1, r"contact\.friction: must be in \[0.0, 10.0\]"),
    (("contact", "nodes"), 1, r"contact\.nodes: must be in \[2, 2000\]"),
    (("solver", "name"), "magic", r"solver\.name: must be one of newton, bdf, radau, rk45"),
    (("solver", "jacobian"), "guess", r"solver\.jacobian: must be one of analytic, numerical"),
    (("insertion", "direction"), [0, 0, 0], r"insertion\.direction: must be a non-zero vector"),
    (("insertion", "initial_length"), 5.0, r"insertion\.initial_length: must be in \[0.0, 0.1\]"),
    (("loads", "gravity"), [0, 0], r"loads\.gravity: must be a list of 3 finite numbers"),
    (("catheter", "sections"), KeyError, r"catheter\.sections: is required"),
    (("surprise",), 1, r"surprise: unknown key"),
])
def test_invalid_values_name_key_and_range(path, value, match):
    with pytest.raises(ValueError, match=match):
        scene_from_dict(_with(path, value))


def test_malformed_yaml_and_missing_files_are_value_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("catheter: [unclosed\n")
    with pytest.raises(ValueError, match="bad.yaml.*malformed YAML"):
        load_scene(str(bad))
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("42\n")
    with pytest.raises(ValueError, match="top level must be a mapping"):
        load_scene(str(scalar))
    with pytest.raises(ValueError, match="does not exist"):
        load_scene(str(tmp_path / "nope.yaml"))
    with pytest.raises(ValueError, match="unknown built-in scene 'nope'"):
        load_scene("nope")


def test_builtin_scenes_load_and_yaml11_exponents_are_numbers():
    names = builtin_scenes()
    assert {"sphere", "helix_tube", "catheter_tube"} <= set(names)
    for name in names:
        sim = Simulation.from_yaml(name)
        assert sim.state.converged
    s = scene_from_dict(_with(("catheter", "sections", 0, "youngs_modulus"), "3.0e8"))
    assert s.rod.sections[0].youngs_modulus == 3e8


def test_blob_file_vessel_resolves_relative_to_the_scene(tmp_path):
    from catheter_sim_ros import surfaces
    surfaces.save_blobs(surfaces.curved_tube(), tmp_path / "tube.blobs")
    data = copy.deepcopy(BASE)
    data["vessel"] = {"type": "blobs", "path": "tube.blobs"}
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(data))
    sim = Simulation.from_yaml(str(tmp_path / "scene.yaml"))
    st = sim.move_to(insertion=0.03)
    assert st.converged and sim.scene.wall.n_blobs == surfaces.curved_tube().n_blobs
    data["vessel"] = {"type": "blobs", "path": "missing.blobs"}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=r"bad.yaml.*vessel: blob file .*missing.blobs.*cannot be read"):
        load_scene(str(tmp_path / "bad.yaml"))


def test_centerline_vessel_from_csv(tmp_path):
    import numpy as np
    from catheter_sim_ros import surfaces
    x = np.linspace(-0.005, 0.1, 50)
    surfaces.save_centerline_csv(tmp_path / "v.csv", np.stack([x, 0 * x, 0 * x], axis=1), 2e-3)
    data = copy.deepcopy(BASE)
    data["vessel"] = {"type": "centerline", "path": "v.csv"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(data))
    st = Simulation.from_yaml(str(tmp_path / "s.yaml")).move_to(insertion=0.05)
    assert st.converged and len(st.contact_points) == 0        # straight rod in a straight vessel
    data["vessel"]["width_ratio"] = 5.0
    with pytest.raises(ValueError, match=r"vessel\.width_ratio: must be in \(0.03, 1.0\]"):
        scene_from_dict(data, base_dir=tmp_path)


def test_device_presets_build_and_validate():
    from catheter_sim_ros.devices import DEVICE_PRESETS
    from catheter_sim_ros.scene import scene_from_dict
    for name, (_, parts, default) in DEVICE_PRESETS.items():
        sc = scene_from_dict({"catheter": {"preset": name, "length": 0.3}})
        assert sc.rod.length == pytest.approx(0.3)
        assert len(sc.rod.sections) == len(parts)
    gw = scene_from_dict({"catheter": {"preset": "guidewire_0014"}}).rod
    assert gw.length == pytest.approx(DEVICE_PRESETS["guidewire_0014"][2])
    assert gw.sections[0].outer_radius == pytest.approx(0.014 * 25.4e-3 / 2)
    with pytest.raises(ValueError, match="catheter.preset"):
        scene_from_dict({"catheter": {"preset": "nope"}})
    with pytest.raises(ValueError, match="catheter.length"):
        scene_from_dict({"catheter": {"preset": "diagnostic_5fr", "length": 0.01}})
    with pytest.raises(ValueError, match="not both"):
        scene_from_dict({"catheter": {"preset": "diagnostic_5fr", "sections": []}})


def test_the_default_scene_is_the_carotid_with_a_j_tip_and_steps():
    """Issue 4: the node, the demo and ``python -m catheter_sim_ros`` default to the carotid
    bifurcation with the (pre-shaped) thesis catheter; one second of advance converges every tick."""
    from catheter_sim_ros.scene import DEFAULT_SCENE
    from catheter_sim_ros.sim_node import PARAMETERS

    assert DEFAULT_SCENE == "carotid" and PARAMETERS["scene"][0] == DEFAULT_SCENE
    sim = Simulation.from_yaml(DEFAULT_SCENE)
    assert sim.scene.rod.tip.kind == "j" and sim.scene.rod.tip.arc_length > 0 and sim.scene.wall.n_blobs > 100
    sim.command(insertion_rate=0.01)
    states = [sim.step(0.01) for _ in range(100)]
    assert all(s.converged for s in states)
    assert states[-1].inserted_length == pytest.approx(0.015)


def test_contact_stiffness_follows_the_device_tip_where_a_scene_leaves_it_out():
    """scene.default_contact_stiffness: 1,000 N/m per node for the thesis catheter and softer tips, in proportion
    to the tip's bending stiffness above it (the 5 Fr preset's soft tip: 18.6 times); a scene's own value stands."""
    import numpy as np

    from catheter_sim_ros.scene import DEFAULT_CONTACT_STIFFNESS
    base = scene_data("catheter_tube")
    del base["contact"]["stiffness"]
    got = {}
    for preset in ("thesis_catheter", "diagnostic_5fr", "guidewire_0014"):
        data = copy.deepcopy(base)
        data["catheter"] = {"preset": preset}
        scene = scene_from_dict(data)
        got[preset] = scene.contact.stiffness
        tip = scene.rod.hookean(np.array([scene.rod.length]))[0, 1]
        assert got[preset] == pytest.approx(DEFAULT_CONTACT_STIFFNESS * max(1.0, tip / 1.45e-6), rel=1e-12)
    assert got["thesis_catheter"] == DEFAULT_CONTACT_STIFFNESS == got["guidewire_0014"]
    assert 18_000 < got["diagnostic_5fr"] < 19_000
    data = copy.deepcopy(base)
    data["catheter"] = {"preset": "diagnostic_5fr"}
    data["contact"]["stiffness"] = 1234.0
    assert scene_from_dict(data).contact.stiffness == 1234.0
