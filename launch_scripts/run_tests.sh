#!/usr/bin/env bash
# Run the test suite:  bash launch_scripts/run_tests.sh [extra pytest args]
# e.g.                 bash launch_scripts/run_tests.sh -k packaging -x
# Sets up .venv + colcon build if needed (setup_env.sh), sources the
# environment and runs `python -m pytest` from the repo root (testpaths=test
# from pytest.ini). Exits non-zero on any failure, including "no tests ran".
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
REPO_ROOT="$(cd "$HERE/.." && pwd -P)"

bash "$HERE/setup_env.sh"
# shellcheck source=launch_scripts/env.sh
source "$HERE/env.sh"

# ROS isolation defaults (test/conftest.py also gives each pytest process its
# own ROS_DOMAIN_ID).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$REPO_ROOT/log/ros}"
export PYTHONUNBUFFERED=1
# The venv and the build are in place: tests must not skip for lack of them.
export R2R_FULL_ENV=1

cd "$REPO_ROOT"
echo "[run_tests] python -m pytest $*"
rc=0
python -m pytest "$@" || rc=$?
if [ "$rc" -eq 5 ]; then
    echo "[run_tests] ERROR: pytest collected no tests (exit code 5): treating as failure" >&2
    exit 1
fi
if [ "$rc" -ne 0 ]; then
    echo "[run_tests] FAILED: pytest exit code $rc" >&2
fi
exit "$rc"
