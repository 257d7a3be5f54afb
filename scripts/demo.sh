#!/usr/bin/env bash
# Set up .venv and run the main job: a scripted ~20 s insertion on the default scene.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 110 ))}"
exec .venv/bin/python -m catheter_sim_ros "$@"
