#!/usr/bin/env bash
# Run the test suite:  bash launch_scripts/run_tests.sh [--under-load] [extra pytest args]
# e.g.                 bash launch_scripts/run_tests.sh -k packaging -x
#                      bash launch_scripts/run_tests.sh --under-load test/test_stack_lockstep.py
# Sets up .venv + colcon build if needed (setup_env.sh), sources the
# environment and runs `python -m pytest` from the repo root (testpaths=test
# from pytest.ini). Exits non-zero on any failure, including "no tests ran".
#
# --under-load (first argument): for the whole pytest run, one busy loop per
# core (`nproc` processes of `python3 -c 'while True: pass'`, nice 0, i.e. the
# same priority as the tests) competes for the CPU, as on a machine shared with
# other jobs; the loops are killed (by their pids) when the run ends, also on
# Ctrl-C or an error.  R2R_LOAD_PROCS overrides the number of loops.
set -euo pipefail

UNDER_LOAD=0
if [ "${1:-}" = "--under-load" ]; then
    UNDER_LOAD=1
    shift
fi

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

LOAD_PIDS=()
stop_load() {
    local pid
    for pid in ${LOAD_PIDS[@]+"${LOAD_PIDS[@]}"}; do
        kill "$pid" 2>/dev/null || true
    done
    for pid in ${LOAD_PIDS[@]+"${LOAD_PIDS[@]}"}; do
        wait "$pid" 2>/dev/null || true
    done
    LOAD_PIDS=()
}
if [ "$UNDER_LOAD" -eq 1 ]; then
    n_load="${R2R_LOAD_PROCS:-$(nproc)}"
    trap stop_load EXIT
    trap 'stop_load; exit 130' INT
    trap 'stop_load; exit 143' TERM
    for _ in $(seq 1 "$n_load"); do
        nice -n 0 python3 -c 'while True: pass' &
        LOAD_PIDS+=("$!")
    done
    echo "[run_tests] under load: $n_load busy loop(s) (pids ${LOAD_PIDS[*]}), one per core"
fi

echo "[run_tests] python -m pytest $*"
rc=0
python -m pytest "$@" || rc=$?
if [ "$UNDER_LOAD" -eq 1 ]; then
    stop_load
    echo "[run_tests] load stopped"
fi
if [ "$rc" -eq 5 ]; then
    echo "[run_tests] ERROR: pytest collected no tests (exit code 5): treating as failure" >&2
    exit 1
fi
if [ "$rc" -ne 0 ]; then
    echo "[run_tests] FAILED: pytest exit code $rc" >&2
fi
exit "$rc"
