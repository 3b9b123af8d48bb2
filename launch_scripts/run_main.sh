#!/usr/bin/env bash
# Run the closed-loop comparison:  bash launch_scripts/run_main.sh [args]
# Sets up .venv + colcon build if needed (setup_env.sh), sources the
# environment and runs `python -m r2r_control.compare "$@"` from the repo
# root (`--help` lists the options).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
REPO_ROOT="$(cd "$HERE/.." && pwd -P)"

bash "$HERE/setup_env.sh" >&2
# shellcheck source=launch_scripts/env.sh
source "$HERE/env.sh"

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$REPO_ROOT/log/ros}"
export PYTHONUNBUFFERED=1

cd "$REPO_ROOT"
exec python -m r2r_control.compare "$@"
