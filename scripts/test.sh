#!/usr/bin/env bash
# Set up .venv and run the test suite. DDS stays on loopback (tests that start ROS use it).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 110 ))}"
exec .venv/bin/python -m pytest -q "$@"
