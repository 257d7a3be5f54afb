import os
import random

import numpy as np
import pytest

from catheter_sim_ros.bases import StrainBasis
from catheter_sim_ros.contact import ContactParams
from catheter_sim_ros.quasi_static import Loads, QuasiStaticRod
from catheter_sim_ros.rod import RodModel
from catheter_sim_ros import surfaces

# DDS stays on this machine whatever the caller exported (a test run never multicasts discovery onto the
# network); a domain of its own unless scripts/test.sh chose one. Set before any test module imports rclpy.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(110, 209)))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def helix_wall():
    return surfaces.helix_tube()


@pytest.fixture
def carotid_centerline():
    """A builder of the default carotid scene with the thesis' contact (centreline gap, nodes at fixed fractions,
    SiLU) instead of the scene's (lumen gap, fixed nodes, softplus): the grazing and hard-tick states some solver
    tests reproduce were found with it."""
    import yaml

    from catheter_sim_ros import Simulation
    from catheter_sim_ros.scene import find_scene

    def build():
        path = find_scene("carotid")
        data = yaml.safe_load(path.read_text())
        data["contact"].update(surface="centerline", grid="fractional", law="silu")
        data["contact"].pop("spacing")
        return Simulation.from_dict(data, base_dir=path.parent)
    return build


def rubber_rod(length=0.7):
    return RodModel.uniform(length, outer_radius=5e-3, youngs_modulus=5e6, poissons_ratio=0.5, density=1100)


def helix_solver(wall, friction=0.0, strains=(0, 1, 2, 3, 4, 5), gravity=(0.0, 0.0, 0.0)):
    return QuasiStaticRod(rubber_rod(), StrainBasis(8, tuple(strains)), wall,
                          ContactParams(nodes=100, stiffness=1000.0, activation=0.7e7, friction=friction,
                                        slip_length=1e-3), Loads(gravity=gravity))


#: Environment variable that selects the tests marked ``install`` (a fresh venv, pip install and colcon build of
#: a copy of the repository; they download from the package index on a cold cache). scripts/test.sh, the
#: README's test command and CI's, sets it; a plain ``pytest`` or ``colcon test`` on a ROS machine leaves them
#: out (deselected, as ``-m "not install"`` would), since they need the PyPI ROS wheels.
INSTALL_TESTS_ENV = "CATHETER_SIM_INSTALL_TESTS"


def pytest_collection_modifyitems(config, items):
    if os.environ.get(INSTALL_TESTS_ENV) == "1":
        return
    keep = [i for i in items if "install" not in i.keywords]
    if len(keep) != len(items):
        config.hook.pytest_deselected(items=[i for i in items if "install" in i.keywords])
        items[:] = keep
