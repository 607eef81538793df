#!/usr/bin/env bash
# The main job: sets up the environment, then runs the Maze reference run.
# Extra arguments are passed on.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup_env.sh
set -euo pipefail
exec python benchmarks/maze_reference.py "$@"
