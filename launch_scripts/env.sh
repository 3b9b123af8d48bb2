# shellcheck shell=bash
# Environment for the .venv-based (PyPI ROS 2 Jazzy wheels) workspace.
# SOURCE it (after launch_scripts/setup_env.sh has run once):
#
#   source launch_scripts/env.sh
#
# It puts .venv/bin first on PATH (python, colcon, pytest) and then sources
# the colcon-generated install/setup.bash, which prepends the installed
# site-packages to PYTHONPATH and install/r2r_control to AMENT_PREFIX_PATH.
# If install/setup.bash is missing it exports those by hand.
# Works from any cwd; leaves the caller's shell options (set -e/-u) as they were.
# With a system ROS 2 Jazzy install use /opt/ros/jazzy/setup.bash +
# install/setup.bash instead (see README).

_r2r_env_main() {
    local root venv prefix site
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)" || return 1
    venv="$root/.venv"
    prefix="$root/install/r2r_control"
    if [ ! -x "$venv/bin/python" ]; then
        echo "[env] $venv is missing: run 'bash $root/launch_scripts/setup_env.sh' first" >&2
        return 1
    fi

    # A sourced system ROS (Python 3.12 paths, /opt/ros libraries) must not
    # leak into the Python 3.11 venv with its own Jazzy wheels.
    if [ -n "${ROS_DISTRO:-}" ]; then
        echo "[env] note: a system ROS ($ROS_DISTRO) is sourced in this shell; clearing its paths, this environment uses the Jazzy wheels in .venv" >&2
        unset ROS_DISTRO ROS_VERSION ROS_PYTHON_VERSION ROS_ETC_DIR
        unset PYTHONPATH AMENT_PREFIX_PATH COLCON_PREFIX_PATH CMAKE_PREFIX_PATH LD_LIBRARY_PATH
    fi

    export VIRTUAL_ENV="$venv"
    unset PYTHONHOME
    case ":${PATH:-}:" in
        *":$venv/bin:"*) ;;
        *) export PATH="$venv/bin${PATH:+:$PATH}" ;;
    esac

    if [ -f "$root/install/setup.bash" ]; then
        # colcon's scripts reference unset variables: source them without -u.
        case "$-" in *u*) set +u; . "$root/install/setup.bash"; set -u ;;
                     *) . "$root/install/setup.bash" ;; esac
    else
        echo "[env] warning: $root/install/setup.bash missing (colcon build not run?); using src/ directly" >&2
        site="$root/src/r2r_control"
        case ":${PYTHONPATH:-}:" in *":$site:"*) ;; *) export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}" ;; esac
        if [ -d "$prefix" ]; then
            case ":${AMENT_PREFIX_PATH:-}:" in *":$prefix:"*) ;;
                *) export AMENT_PREFIX_PATH="$prefix${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
        fi
    fi
    export R2R_REPO_ROOT="$root"
    hash -r 2>/dev/null || true
}
if _r2r_env_main; then
    unset -f _r2r_env_main
else
    unset -f _r2r_env_main
    # shellcheck disable=SC2317
    return 1 2>/dev/null || exit 1
fi
