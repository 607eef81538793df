"""Diagnostic for the PEBBLE rows: PEBBLE's SAC trained on the *true* reward.

Everything runs as in ``moprl_recipes.pebble`` (the same unsupervised phase, the
same critic reset, the same queries and reward learning), except that the
replay buffer's reward column holds the ground-truth maze reward instead of
the learned one. If this also fails to reach the goal within the training
rollouts, the bottleneck is SAC's sample efficiency on 30-step episodes, not
the learned reward. This is an ablation only: the ground truth never reaches
the shipped PEBBLE.

Usage:
    python benchmarks/pebble_oracle_reward.py --seeds 0
    python benchmarks/pebble_oracle_reward.py --seeds 0 --override sac=bpref
    python benchmarks/pebble_oracle_reward.py --seeds 0 2 --collect   # tabulate seeds run in parallel

Writes ``docs/results/pebble_oracle_reward.json`` (``--results`` names another file; nothing with
``--no-write``), with the provenance (commit, command, machine) and the maze physics version.
Final line: ``oracle_sac_success_50=A oracle_sac_success_100=B oracle_sac_success_200=C``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hydra import compose, initialize_config_dir  # noqa: E402

import moprl_recipes.pebble.main as pebble_recipe  # noqa: E402
from benchmarks import results_io as rio  # noqa: E402
from moprl.baselines import PEBBLE  # noqa: E402
from moprl.baselines.pebble import relabel_rewards  # noqa: E402
from moprl.envs.ground_truth import maze_reward  # noqa: E402
from moprl.models.oracle import OracleReward  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "pebble_oracle_reward.json"


class OracleRewardPEBBLE(PEBBLE):
    """PEBBLE whose SAC reads the ground-truth reward (the learned one is still trained, never used)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._oracle = OracleReward(maze_reward)

    def _collect(self):
        learned, self.reward_model = self.reward_model, self._oracle
        try:
            return super()._collect()
        finally:
            self.reward_model = learned

    def learn_reward(self) -> dict[str, float]:
        out = super().learn_reward()  # fits and relabels with the learned reward ...
        relabel_rewards(self.buffer, self._oracle)  # ... then the true reward replaces it
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--override", action="append", default=[], help="a hydra override (repeatable)")
    parser.add_argument("--out", default=str(ROOT / "runs" / "pebble_oracle_reward"))
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/results alone")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the JSON to write")
    parser.add_argument("--collect", action="store_true",
                        help="do not run: read each seed's results.json under --out")
    args = parser.parse_args()
    os.environ.setdefault("WANDB_MODE", "offline")
    success: dict[str, list[float]] = {str(c): [] for c in args.checkpoints}
    runs = []
    for seed in args.seeds:
        run_dir = Path(args.out) / f"seed{seed}"
        if args.collect:
            res = json.loads((run_dir / "results.json").read_text())
        else:
            with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
                cfg = compose("pebble", overrides=[
                    f"seed={seed}", f"train.num_episodes={max(args.checkpoints)}",
                    f"eval.episodes=[{','.join(map(str, args.checkpoints))}]",
                    f"run_dir={run_dir}", "logger=csv", "threads=1", "progress=false", *args.override,
                ])
            res = pebble_recipe.run(cfg, pebble_cls=OracleRewardPEBBLE)
        runs.append(res)
        hist = {h["episode"]: h for h in res["history"]}
        for c in args.checkpoints:
            if c in hist:
                success[str(c)].append(hist[c]["eval/success_rate"])
        print(f"seed={seed} " + " ".join(f"success_{c}={hist[c]['eval/success_rate']:.3f} "
                                         f"return_{c}={hist[c]['eval/return']:.2f}"
                                         for c in args.checkpoints if c in hist), flush=True)
    means = {c: statistics.mean(v) if v else float("nan") for c, v in success.items()}
    if not args.no_write:
        args.results.write_text(json.dumps({
            "provenance": rio.provenance(),
            "physics_version": runs[0]["config"]["domain"]["env"].get("physics_version", 1),
            "what": "PEBBLE's SAC trained on the true maze reward (diagnostic; see the script's docstring)",
            "success": success, "seeds": args.seeds, "overrides": args.override,
            "return": {str(c): [h["eval/return"] for r in runs for h in r["history"] if h["episode"] == c]
                       for c in args.checkpoints},
            "settings": {k: runs[0]["config"][k] for k in ("sac", "reward", "feedback", "unsup")},
            "wall_clock_s_per_seed": statistics.mean(r["wall_clock_s"] for r in runs),
            "date": time.strftime("%Y-%m-%d"),
        }, indent=2) + "\n")
    print(" ".join(f"oracle_sac_success_{c}={m:.3f}" for c, m in means.items()))


if __name__ == "__main__":
    main()
