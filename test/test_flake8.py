"""ament_flake8 over the package, its tests, benchmarks, launch file and setup.py (as `ros2 pkg create` generates),
with the project's .flake8 (ament's settings, 120 columns; see the file)."""
from pathlib import Path

import pytest

main_with_errors = pytest.importorskip("ament_flake8.main", reason="ament_flake8 not installed "
                                       "(pip install ros-jazzy-ament-flake8 flake8, or rosdep)").main_with_errors

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ["catheter_sim_ros", "msg_tools", "test", "bench", "launch", "setup.py"]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=["--config", str(ROOT / ".flake8")] + [str(ROOT / p) for p in CHECKED])
    assert rc == 0, f"found {len(errors)} code style errors / warnings:\n" + "\n".join(errors)
