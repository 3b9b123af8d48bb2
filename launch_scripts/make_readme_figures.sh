#!/usr/bin/env bash
# Regenerate the comparison figure and metrics table shown in the README:
#   bash launch_scripts/make_readme_figures.sh
# Runs the paper comparison in process (the same numbers as the node stack, see the
# README) into a temporary folder and copies comparison.png, metrics.md and
# comparison.md to docs/figures/.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
REPO_ROOT="$(cd "$HERE/.." && pwd -P)"
bash "$HERE/setup_env.sh" >&2
# shellcheck source=launch_scripts/env.sh
source "$HERE/env.sh"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
cd "$REPO_ROOT"
# the figure: the paper's runs and the PI baseline (the chattering sgn runs would hide them)
python -m r2r_control.compare --backend inprocess --output "$TMP/paper"
# the table: the same plus the sgn runs
python -m r2r_control.compare --backend inprocess --with-sign --no-figures --output "$TMP/sign"
mkdir -p docs/figures
cp "$TMP/paper/comparison.png" docs/figures/
cp "$TMP/sign/comparison.md" docs/figures/comparison.md
# bag paths are temporary: print them relative to the comparison folder
sed "s|$TMP/paper/|bags/paper_<time>/|g" "$TMP/paper/metrics.md" > docs/figures/metrics.md
echo "wrote docs/figures/comparison.png, metrics.md, comparison.md"
