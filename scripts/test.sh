#!/usr/bin/env bash
# Set up .venv and run the test suite. DDS stays on loopback (tests that start ROS use it).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 110 ))}"
# with the install tests (test/test_install.py: a fresh venv, pip install ., colcon build; see test/conftest.py)
export CATHETER_SIM_INSTALL_TESTS=1
exec .venv/bin/python -m pytest -q "$@"
