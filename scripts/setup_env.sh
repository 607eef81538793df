#!/usr/bin/env bash
# Creates (or reuses) the virtual environment and installs moprl with the pinned CPU set.
# Source it: `. scripts/setup_env.sh`. MOPRL_VENV picks the folder (default .venv);
# MOPRL_EXTRAS picks the extras (default recipes,test,docs,ray,web: ray runs the Ray collector test, web the
# labeling page's tests; its browser tests also need Debian's chromium, which .ci/run installs).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
venv="${MOPRL_VENV:-.venv}"
extras="${MOPRL_EXTRAS:-recipes,test,docs,ray,web}"
if [ ! -x "$venv/bin/python" ]; then
  echo "[setup] creating $venv"
  python3 -m venv "$venv"
fi
# shellcheck disable=SC1091
. "$venv/bin/activate"
stamp="$venv/.moprl-installed"
want="$(cat constraints.txt pyproject.toml | sha256sum | cut -d' ' -f1) $extras"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[setup] installing moprl[$extras] with constraints.txt (CPU torch 2.13.0)"
  python -m pip install -q --upgrade "pip>=24" >/dev/null
  # torch first, pinned, so that nothing else can pull a CUDA build
  python -m pip install -q -c constraints.txt "torch==2.13.0"
  python -m pip install -q -c constraints.txt -e ".[$extras]"
  echo "$want" > "$stamp"
fi
export MUJOCO_GL="${MUJOCO_GL:-egl}"
export WANDB_MODE="${WANDB_MODE:-offline}"
set +euo pipefail
