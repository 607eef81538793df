#!/usr/bin/env bash
# The main job: sets up the environment, then runs MoP-RL on Maze-LowDim with the synthetic
# labeler and prints its success rate. Extra arguments are hydra overrides, e.g. `seed=1`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup_env.sh
set -euo pipefail
exec python -m moprl_recipes.mop_rl "$@"
