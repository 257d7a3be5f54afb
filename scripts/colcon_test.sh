#!/usr/bin/env bash
# The ROS way, as a user of a colcon workspace would: copy the repository's files into a throw-away
# workspace (src/catheter_sim_ros), `colcon build` it (no symlink install) and `colcon test` it, with
# .venv's colcon and Python (scripts/setup_env.sh). Tests marked `install` are left out here, as in any
# `colcon test` (test/conftest.py): they build venvs and workspaces of their own and ran in scripts/test.sh.
# DDS stays on loopback.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/colcon ] || bash scripts/setup_env.sh
export PATH="$PWD/.venv/bin:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 110 ))}"
ws=$(mktemp -d -t catheter_colcon_ws.XXXXXX)
trap 'rm -rf "$ws"' EXIT
mkdir -p "$ws/src/catheter_sim_ros"
# the files a fresh clone has, plus new files not yet committed (not the ignored .venv, build, runs, ...)
git ls-files -z --cached --others --exclude-standard | while IFS= read -r -d '' f; do
  if [ -f "$f" ]; then cp --parents -- "$f" "$ws/src/catheter_sim_ros/"; fi
done
cd "$ws"
echo "colcon_test: colcon build in $ws"
colcon build --base-paths src --packages-select catheter_sim_ros --event-handlers console_cohesion+
echo "colcon_test: colcon test (the install tests already ran in scripts/test.sh)"
unset CATHETER_SIM_INSTALL_TESTS
colcon test --base-paths src --packages-select catheter_sim_ros --return-code-on-test-failure \
  --event-handlers console_direct+
colcon test-result --test-result-base build --verbose
