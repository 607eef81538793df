"""Did PEBBLE ever reach the goal? Goal-state coverage of PEBBLE runs' replay buffers (Maze-LowDim).

A diagnostic for the PEBBLE rows of Table I: for each run folder, the number of real
transitions whose next state satisfies the domain's success rule (the maze layout's
``success``: RMS distance to the goal below its success distance), counted separately for
the unsupervised phase and for the training rollouts, beside the run's success at each
evaluation. A SAC whose buffer never holds a goal state cannot learn that the goal is worth
reaching, whatever the reward it reads, so a failing seed with no goal states is an
exploration failure, not a reward failure.

Reads the transitions saved with the run's last checkpoint (``checkpoints/ckpt-*/transitions``)
and its ``config.yaml`` and ``results.json``; runs nothing.

Usage:
    python benchmarks/pebble_coverage.py --runs RUN_DIR [RUN_DIR ...] [--write PATH]

``--write`` stores the table with its provenance (default path
``docs/results/pebble_coverage.json``). One line per run, then
``runs=N failing=F failing_without_unsup_goal_states=K`` (failing: below 100 % at the last
evaluation; K of them never reached the goal in the unsupervised phase).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402
from moprl import keys  # noqa: E402
from moprl.algorithms.checkpoint import CheckpointDir  # noqa: E402
from moprl.domains import make_domain  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "pebble_coverage.json"


def last_transitions(run_dir: Path) -> TensorDict:
    """The real transitions saved with the run's latest valid checkpoint, in the order they were collected."""
    _, path = CheckpointDir(run_dir / "checkpoints").load_latest()
    steps = int(json.loads((run_dir / "results.json").read_text())["env_steps"])
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(steps))
    if not CheckpointDir.load_buffer(path, "transitions", rb):
        raise SystemExit(f"{run_dir}: its checkpoint {path.name} holds no transitions")
    return rb[: len(rb)]


def coverage(run_dir: Path) -> dict:
    """Goal states in the unsupervised phase and in training, and the run's success per evaluation."""
    cfg = OmegaConf.load(run_dir / "config.yaml")
    res = json.loads((run_dir / "results.json").read_text())
    layout = make_domain(cfg.domain.name, **OmegaConf.to_container(cfg.domain.env)).layout
    steps = int(res["env_steps"])
    unsup = int(res["env_steps_unsup"])
    states = last_transitions(run_dir).get(keys.NEXT_OBS)[:steps]
    at_goal = layout.success(states)
    return {
        "run_dir": str(run_dir), "seed": int(res["seed"]), "config_hash": res.get("config_hash"),
        "physics_version": OmegaConf.select(cfg, "domain.env.physics_version", default=1),
        "env_steps_unsup": unsup, "env_steps_training": steps - unsup,
        "goal_states_unsup": int(at_goal[:unsup].sum()), "goal_states_training": int(at_goal[unsup:].sum()),
        "success": {str(h["episode"]): h["eval/success_rate"] for h in res.get("history", [])
                    if "eval/success_rate" in h},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", type=Path, required=True, help="PEBBLE run folders")
    parser.add_argument("--write", nargs="?", type=Path, const=RESULTS, default=None,
                        help=f"store the table (default {RESULTS.relative_to(ROOT)})")
    args = parser.parse_args()
    rows = [coverage(d) for d in args.runs]
    failing = blind = 0
    for r in rows:
        last = r["success"][max(r["success"], key=int)] if r["success"] else float("nan")
        failing += int(last < 1.0)
        blind += int(last < 1.0 and r["goal_states_unsup"] == 0)
        print(f"seed={r['seed']} goal_states_unsup={r['goal_states_unsup']} "
              f"goal_states_training={r['goal_states_training']} success="
              + "/".join(f"{v:.3f}" for _, v in sorted(r["success"].items(), key=lambda kv: int(kv[0]))))
    if args.write is not None:
        rio.write_json(args.write, {"provenance": rio.provenance(), "what": __doc__.splitlines()[0],
                                    "rows": rows})
    print(f"runs={len(rows)} failing={failing} failing_without_unsup_goal_states={blind}")


if __name__ == "__main__":
    main()
