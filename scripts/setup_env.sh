#!/usr/bin/env bash
# Create (or reuse) .venv with the package (editable), the ROS 2 Jazzy wheels and the test tools.
# Used by demo.sh, test.sh and CI. Says what it does; pip's own lines show the download progress.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
say() { echo "setup_env: $*"; }
if [ ! -x .venv/bin/python ]; then
  say "creating .venv with $("$PY" --version 2>&1)"
  if ! "$PY" -m venv .venv 2>/dev/null; then
    # Debian/Ubuntu ship venv separately
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
      say "installing python3-venv (apt-get)"
      apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
    else
      echo "error: '$PY -m venv' failed; install python3-venv (sudo apt-get install python3-venv)" >&2
      exit 1
    fi
    rm -rf .venv && "$PY" -m venv .venv
  fi
fi
# a clone inside a colcon workspace (ws/src/catheter_sim_ros) must not have colcon crawl the venv's packages
touch .venv/COLCON_IGNORE
say "upgrading pip"
.venv/bin/python -m pip install -q --upgrade pip
say "installing catheter_sim_ros (editable) with numpy, scipy, matplotlib, mcap, rosbags, the ROS 2 Jazzy"
say "wheels (rclpy, Fast DDS, message packages), gymnasium, ray and pyarrow, and the test tools (pytest, ament"
say "lint, colcon); the first run downloads about 400 MB, later runs reuse pip's cache"
# pip's progress: one line per package it collects, downloads or installs (the build backend's chatter and
# already-satisfied lines are left out); its whole output is shown if it fails
log=$(mktemp)
set +e
.venv/bin/python -m pip install --progress-bar off -e ".[standalone,train,rollouts,test]" 2>&1 | tee "$log" \
  | grep --line-buffered -E "^(Collecting|Downloading|Installing collected|Successfully installed|Building)"
rc=${PIPESTATUS[0]}
set -e
if [ "$rc" != 0 ]; then
  cat "$log" >&2
  rm -f "$log"
  echo "error: installing catheter_sim_ros into .venv failed (pip's output above)" >&2
  exit 1
fi
rm -f "$log"
say "done: $(.venv/bin/python -c 'import catheter_sim_ros, rclpy; print("catheter_sim_ros", catheter_sim_ros.__version__, "and rclpy import")')"
