"""Why a Maze-LowDim MoP-RL run with online dynamics refits fails: the reward or the refit dynamics.

For each finished run folder (a ``moprl_recipes.mop_rl`` run with ``train.dynamics_update_every``),
on the run's own evaluation starts and with its evaluation planner:

* **swap**: the success rate of the learned reward and of the ground-truth reward (the oracle), each
  planned on the run's final dynamics (after its refits) and on its exploration fit (the world's);
* **redraws**: the run's refit procedure replayed offline on the run's own real transitions (the
  exploration data plus each training episode up to ``train.dynamics_update_until``, one refit per
  episode as the run did, with its ``train.dynamics_refit_*`` options), from the exploration fit,
  with ``--draws`` other generator seeds, and the success rate on each refit model. Variants: ``as_run`` (the run's settings),
  ``lr_div10`` (a tenth of the run's refit learning rate) and ``one_refit`` (one refit, on the data of
  the last refit episode), each scored with the oracle and with the run's learned reward. The data
  is fixed (the run's), so a spread between draws is the fit's own variance, not the loop's.

Usage:
    python benchmarks/refit_diagnostics.py RUN_DIR [RUN_DIR ...] [--draws 5]
    python benchmarks/refit_diagnostics.py RUN_DIR --draws 2 --add   # beside the runs already in the JSON
    python benchmarks/refit_diagnostics.py --render     # the page from the committed JSON only

Writes ``docs/results/maze_refits.json`` and the page ``docs/results/maze_refits.md`` (the dated
analysis in ``benchmarks/analysis/maze_refits.md`` appended). Runs on one torch thread; about
5 minutes per run folder at 5 draws.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

if TYPE_CHECKING:
    from tensordict import TensorDictBase

RESULTS_JSON = ROOT / "docs" / "results" / "maze_refits.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_refits.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_refits.md"
VARIANTS = ("as_run", "lr_div10", "one_refit")
SWAPS = (("learned", "final"), ("learned", "exploration"), ("oracle", "final"), ("oracle", "exploration"))


def diagnose(run_dir: Path, draws: int) -> dict:
    """The swap and redraw figures of one run folder (see the module docstring)."""
    import torch
    from omegaconf import OmegaConf

    from moprl.algorithms.checkpoint import CheckpointDir, load_replay_buffer
    from moprl.algorithms.evaluation import evaluate_policy
    from moprl_recipes import evaluation_tools as E
    from moprl_recipes import factories as F

    t0 = time.perf_counter()
    cfg = OmegaConf.load(run_dir / "config.yaml")
    every = int(cfg.train.dynamics_update_every)
    if not every:
        raise SystemExit(f"{run_dir}: no online dynamics refits (train.dynamics_update_every=0): nothing to diagnose")
    until = OmegaConf.select(cfg, "train.dynamics_update_until", default=None)
    until = int(until) if until is not None else int(cfg.train.num_episodes)
    domain, make_env = F.make_domain(cfg), F.eval_env_fn(cfg)
    n, T, eval_seed = int(cfg.eval.num_rollouts), int(cfg.domain.episode_length), int(cfg.eval.seed)

    learned_reward = E.trained_reward(cfg, run_dir)[0]

    def evaluate(reward_override=None, dynamics=None) -> tuple[dict[str, float], TensorDictBase]:
        planner = E.rebuild_planner(cfg, run_dir, reward_override, dynamics, eval_seed=eval_seed)
        return evaluate_policy(make_env, planner, n, T, eval_seed, success_fn=domain.success_fn)

    def success(reward_override=None, dynamics=None) -> float:
        return evaluate(reward_override, dynamics)[0]["eval/success_rate"]

    swap, swap_return, swap_learned_return = {}, {}, {}
    for reward, dyn in SWAPS:
        out, rollouts = evaluate(E.oracle_reward(cfg) if reward == "oracle" else None,
                                 E.trained_dynamics(cfg, run_dir, final=dyn == "final"))
        swap[f"{reward}_reward_{dyn}_dynamics"] = out["eval/success_rate"]
        swap_return[f"{reward}_reward_{dyn}_dynamics"] = out["eval/return"]
        swap_learned_return[f"{reward}_reward_{dyn}_dynamics"] = learned_return(learned_reward, rollouts)

    explored = F.make_transitions_buffer(F.transitions_capacity(cfg))
    load_replay_buffer(run_dir / "world" / "exploration_buffer", explored)
    n0 = len(explored)
    _, path = CheckpointDir(run_dir / "checkpoints").load_latest()
    buf = F.make_transitions_buffer(F.transitions_capacity(cfg))
    load_replay_buffer(Path(path) / "transitions", buf)
    data = buf[: len(buf)]
    refit_episodes = [k for k in range(1, until + 1) if k % every == 0]
    if n0 + T * refit_episodes[-1] > len(buf):
        raise SystemExit(f"{run_dir}: its latest checkpoint holds {len(buf)} transitions, fewer than the refits read")
    redraws: dict[str, list[float]] = {}
    learned_redraws: dict[str, list[float]] = {}
    for variant in VARIANTS:
        redraws[variant], learned_redraws[variant] = [], []
        for draw in range(draws):
            dyn = E.trained_dynamics(cfg, run_dir, final=False)
            trainer = F.make_refit_trainer(cfg, dyn, torch.Generator().manual_seed(draw),
                                           lr_divisor=10.0 if variant == "lr_div10" else 1.0)  # as the recipe refits
            for k in (refit_episodes[-1:] if variant == "one_refit" else refit_episodes):
                trainer.train(data[: n0 + T * k])
            dyn.eval()
            redraws[variant].append(success(E.oracle_reward(cfg), dyn))
            learned_redraws[variant].append(success(None, dyn))
    res = rio.read_results(run_dir)
    return {
        "run_dir": str(run_dir), "seed": int(cfg.seed), "config_hash": res.get("config_hash"),
        "commit": res.get("commit"), "eval_seed": eval_seed, "eval_rollouts": n,
        "loop_draw": int(res.get("loop_draw") or 0), "refit_episodes": refit_episodes, "exploration_transitions": n0, "draws": draws,
        "run_success": res.get("eval/success_rate"), "run_return": res.get("eval/return"), "swap": swap,
        "swap_return": swap_return, "swap_learned_return": swap_learned_return, "redraws": redraws, "learned_redraws": learned_redraws,
        "wall_clock_s": time.perf_counter() - t0,
    }


def learned_return(reward, rollouts: TensorDictBase) -> float:
    """The learned reward's (ensemble mean) return of real rollouts ``[n, T]``, averaged over the rollouts: what
    the run's own reward says of what a planner did in the real env, no ground truth needed."""
    import torch

    from moprl import keys

    action = rollouts.get(keys.ACTION) if getattr(reward, "action_dim", None) is not None else None
    with torch.no_grad():
        members = reward.members(rollouts.get(keys.NEXT_OBS).float(), action)
    return float(members.float().mean(-1).sum(-1).mean())


_pct = rio.pct  # Table I's rounding (halves up), so that a figure reads the same on both pages


def _earlier_commits(record: dict) -> str:
    """The other commits the diagnostic ran at, for runs kept from earlier invocations (``--add``)."""
    latest = (record["provenance"] or {}).get("commit")
    other = sorted({c for r in record["runs"] if (c := (r.get("diagnostic_provenance") or {}).get("commit"))
                    and c != latest})
    return (" Runs kept from earlier invocations were diagnosed at " + ", ".join(f"`{c[:10]}`" for c in other)
            + " (each run's `diagnostic_provenance` in the JSON).") if other else ""


def _run_name(r: dict) -> str:
    draw = f", loop draw {r['loop_draw']}" if r.get("loop_draw") else ""
    return f"`{Path(r['run_dir']).parent.name}/{Path(r['run_dir']).name}` ({r['seed']}{draw})"


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from its results file alone (the dated ``analysis`` appended as it is)."""
    prov = record["provenance"]
    lines = [
        "# Maze-LowDim: the reward or the refit dynamics?",
        "",
        f"Written by `benchmarks/refit_diagnostics.py` on {prov['date'][:10]} into `maze_refits.json`, committed "
        "beside this page; every figure below is in that file.",
        "",
        f"Provenance (the latest invocation): {rio.provenance_text(prov)}."
        + _earlier_commits(record),
        "",
        "Success rates (%) over each run's own evaluation starts (its `eval.seed`, 16 rollouts), with its "
        "evaluation planner. *Swap*: the run's learned reward or the ground-truth reward (oracle), planned on "
        "the run's final dynamics (after its online refits) or on its exploration fit. *Redraws*: the run's "
        "refits replayed offline on the run's own transitions from the exploration fit, with other generator "
        "seeds (draws 0, 1, ...), scored with the oracle and with the run's learned reward: the data is the run's, so "
        "the spread is the fit's own variance.",
        "",
        "### Swap",
        "",
        "| run (seed) | run's success | learned, final dyn. | learned, exploration fit | oracle, final dyn. "
        "| oracle, exploration fit |",
        "|---|---|---|---|---|---|",
    ]
    for r in record["runs"]:
        cells = [_pct(r["swap"][f"{a}_reward_{b}_dynamics"]) for a, b in SWAPS]
        lines.append(f"| {_run_name(r)} | {_pct(r['run_success'])} | " + " | ".join(cells) + " |")
    picked = [r for r in record["runs"] if r.get("swap_learned_return")]
    if picked:
        lines += [
            "",
            "### The learned reward's own verdict on the real rollouts",
            "",
            "The learned reward's return (its ensemble mean, summed over the episode, averaged over the rollouts) "
            "of the real rollouts that the learned reward's planner made on each model: no ground truth goes "
            "into it. *Picks*: the model of the higher return, and its success.",
            "",
            "| run (seed) | learned return, final dyn. | learned return, exploration fit | success, final dyn. "
            "| success, exploration fit | picks |",
            "|---|---|---|---|---|---|",
        ]
        for r in picked:
            ret = [r["swap_learned_return"][f"learned_reward_{d}_dynamics"] for d in ("final", "exploration")]
            suc = [r["swap"][f"learned_reward_{d}_dynamics"] for d in ("final", "exploration")]
            k = 0 if ret[0] >= ret[1] else 1
            lines.append(f"| {_run_name(r)} | {ret[0]:.1f} | {ret[1]:.1f} | {_pct(suc[0])} | {_pct(suc[1])} | "
                         f"{('final dynamics', 'exploration fit')[k]} ({_pct(suc[k])}) |")
    lines += [
        "",
        "### Redraws of the refits",
        "",
        "Per draw (generator seeds 0, 1, ...), then the mean.",
        "",
        "| run (seed) | scored with | as run | lr / 10 | one refit |",
        "|---|---|---|---|---|",
    ]
    for r in record["runs"]:
        for label, d in (("oracle", r["redraws"]), ("learned reward", r["learned_redraws"])):
            red = [" / ".join(_pct(x) for x in d[v]) + f" (mean {_pct(statistics.fmean(d[v]))})" for v in VARIANTS]
            lines.append(f"| {_run_name(r)} | {label} | " + " | ".join(red) + " |")
    lines += ["", "Each run's refit episodes, exploration transitions, commit and config hash are in the JSON.", ""]
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def write_page(record: dict) -> None:
    RESULTS_MD.write_text(render(record, ANALYSIS_MD.read_text() if ANALYSIS_MD.exists() else None))


def main(argv: list[str] | None = None) -> None:
    parser = rio.run_folders_parser(__doc__, "diagnosed", draws=5, draws_help="generator seeds per redraw variant")
    args = rio.parse_run_folders(parser, argv, RESULTS_JSON, write_page)
    if args is None:
        return
    t0 = time.perf_counter()
    runs = []
    for run in args.runs:
        r = diagnose(run.resolve(), args.draws)
        runs.append(r)
        print(f"seed={r['seed']} " + " ".join(f"{k}={v:.3f}" for k, v in r["swap"].items()) + " "
              + " ".join(f"redraw_{k}={statistics.fmean(v):.3f}" for k, v in r["redraws"].items()) + " "
              + " ".join(f"learned_redraw_{k}={statistics.fmean(v):.3f}" for k, v in r["learned_redraws"].items()),
              flush=True)
    prov = rio.provenance()
    for r in runs:
        r["diagnostic_provenance"] = prov
    if args.add and RESULTS_JSON.exists():
        again = {r["run_dir"] for r in runs}
        before = json.loads(RESULTS_JSON.read_text())
        kept = [{"diagnostic_provenance": before.get("provenance"), **r} for r in before["runs"]
                if r["run_dir"] not in again]
        runs = kept + runs
    record = {"schema": 1, "runs": runs, "wall_clock_s": time.perf_counter() - t0, "provenance": prov}
    if not args.no_write:
        rio.write_json(RESULTS_JSON, record)
        write_page(record)


if __name__ == "__main__":
    main()
