#!/usr/bin/env bash
# The test command: sets up the environment, then runs the fast suite and the doc examples.
# Extra arguments go to pytest (e.g. `bash scripts/test.sh -m slow`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup_env.sh
set -euo pipefail
export WANDB_MODE=offline
if [ "$#" -eq 0 ]; then
  set -- -m "not slow"
fi
exec python -m pytest -q --doctest-modules moprl tests "$@"
