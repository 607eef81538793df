"""Is a failing Maze-LowDim run's reward a fit of its labels, or its labels? Offline reward refits.

For each finished run folder (a ``moprl_recipes.mop_rl`` run on a vector world), the run's own answered
preference pairs are fit again, offline, by a fresh reward ensemble, once per variant and per draw (the
generator of the initial weights, the bootstrap resamples and the minibatch order), and each refit reward
is planned with on the run's final dynamics, from the run's own evaluation starts, with its evaluation
planner. The labels, the dynamics and the planner are the run's; only the fit changes. Variants:

* ``replay``: the run's own fit, replayed: one refit per training episode on the labels in by then (the
  run's ``train.queries_per_episode`` pairs per episode, in the order they arrived), each fine-tuning the
  last, with the run's ``reward.*`` settings. Its draws give the spread of the run's own fit.
* ``replay_<name>``: the same replay with ``reward.*`` overrides (:data:`OVERRIDES`), e.g. five members.
* ``fresh``: one fit of all the run's labels from fresh weights, with the run's settings.

A reward variant that lifts the runs here is a candidate lever for the online loop only: online, the reward
also picks the next queries and the states they visit. Nothing here is a Table I figure.

Usage:
    python benchmarks/reward_refits.py RUN_DIR [RUN_DIR ...] [--draws 3] [--variant replay ...] [--add] [--no-write]
    python benchmarks/reward_refits.py --render   # the page from the committed JSON only

Writes ``docs/results/maze_reward_refits.json`` and ``docs/results/maze_reward_refits.md`` (the dated
analysis in ``benchmarks/analysis/maze_reward_refits.md`` appended). One torch thread; about 25 s per
(run, variant, draw).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "maze_reward_refits.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_reward_refits.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_reward_refits.md"
#: ``reward.*`` overrides of the ``replay_<name>`` variants
OVERRIDES: dict[str, dict] = {
    "noboot": {"bootstrap": False},
    "members5": {"num_members": 5},
    "members10": {"num_members": 10},
    "normalize": {"normalize_inputs": True},
    "label_noise": {"label_noise": 0.1},
    "epochs200": {"epochs": 200},
    "wd": {"weight_decay": 1e-3},
    "l2": {"l2_penalty": 0.01},
}
VARIANTS = ("replay", "fresh", *(f"replay_{k}" for k in OVERRIDES))


def refit_reward(cfg, run_dir: Path, variant: str, draw: int):
    """A fresh reward ensemble fit on the run's answered labels as ``variant`` says, in eval mode."""
    import torch
    from omegaconf import OmegaConf

    from moprl.algorithms.checkpoint import load_replay_buffer
    from moprl_recipes import factories as F

    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    if variant.startswith("replay_"):
        for k, v in OVERRIDES[variant.removeprefix("replay_")].items():
            OmegaConf.update(cfg, f"reward.{k}", v, force_add=True)
    torch.manual_seed(draw)
    reward = F.make_reward(cfg)
    if OmegaConf.select(cfg, "reward.normalize_inputs", default=False):
        explored = F.make_transitions_buffer(F.transitions_capacity(cfg))
        load_replay_buffer(run_dir / "world" / "exploration_buffer", explored)
        F.fit_reward_inputs(cfg, reward, explored[: len(explored)])
    trainer = F.make_reward_trainer(cfg, reward, torch.Generator().manual_seed(draw))
    pairs = F.make_dataset(run_dir, int(cfg.planner.horizon)).as_tensordict(answered_only=True)
    per = int(cfg.train.queries_per_episode)
    ends = [len(pairs)] if variant == "fresh" else list(range(per, len(pairs), per)) + [len(pairs)]
    for end in ends:
        trainer.train(pairs[:end])
    return reward.eval()


def run_one(run_dir: Path, variants: list[str], draws: int) -> dict:
    """The success rates of one run folder's refit rewards (see the module docstring)."""
    from omegaconf import OmegaConf

    from moprl.algorithms.evaluation import evaluate_policy
    from moprl_recipes import evaluation_tools as E
    from moprl_recipes import factories as F

    t0 = time.perf_counter()
    cfg = OmegaConf.load(run_dir / "config.yaml")
    domain, make_env = F.make_domain(cfg), F.eval_env_fn(cfg)
    n, T, eval_seed = int(cfg.eval.num_rollouts), int(cfg.domain.episode_length), int(cfg.eval.seed)
    dynamics = E.trained_dynamics(cfg, run_dir)

    def success(reward=None) -> float:
        planner = E.rebuild_planner(cfg, run_dir, reward, dynamics, eval_seed=eval_seed)
        return evaluate_policy(make_env, planner, n, T, eval_seed, success_fn=domain.success_fn)[0]["eval/success_rate"]

    out = {"as_run": success(), "oracle": success(E.oracle_reward(cfg))}
    refits = {v: [success(refit_reward(cfg, run_dir, v, d)) for d in range(draws)] for v in variants}
    res = rio.read_results(run_dir)
    return {
        "run_dir": str(run_dir), "seed": int(cfg.seed), "loop_draw": int(res.get("loop_draw") or 0),
        "config_hash": res.get("config_hash"), "commit": res.get("commit"), "eval_seed": eval_seed,
        "eval_rollouts": n, "draws": draws, **out, "refits": refits, "wall_clock_s": time.perf_counter() - t0,
    }


def _name(r: dict) -> str:
    return f"{r['seed']}" + (f":{r['loop_draw']}" if r.get("loop_draw") else "")


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from its results file alone (the dated ``analysis`` appended as it is)."""
    prov, runs = record["provenance"], record["runs"]
    variants = [v for v in VARIANTS if any(v in r["refits"] for r in runs)]
    lines = [
        "# Maze-LowDim: offline reward refits of the defaults' runs",
        "",
        f"Written by `benchmarks/reward_refits.py` on {prov['date'][:10]} into `maze_reward_refits.json`, committed "
        "beside this page; every figure below is in that file.",
        "",
        f"Provenance (the latest invocation): {rio.provenance_text(prov)}.",
        "",
        "Success rates (%) over each run's own evaluation starts (its `eval.seed`, 16 rollouts), planned on the "
        "run's final dynamics with its evaluation planner. *as run*: the run's own reward; *oracle*: the ground "
        "truth; each variant: the run's own labels fit again offline, one cell per draw (`/`-separated). Runs are "
        "named seed:loop draw. Variants (the module docstring): "
        + "; ".join(f"`replay_{k}` = " + ", ".join(f"`reward.{a}={json.dumps(b)}`" for a, b in o.items())
                    for k, o in OVERRIDES.items() if f"replay_{k}" in variants) + ".",
        "",
        "| run | as run | oracle | " + " | ".join(f"`{v}`" for v in variants) + " |",
        "|---|---|---|" + "---|" * len(variants),
    ]
    for r in runs:
        cells = ["/".join(rio.pct(x) for x in r["refits"][v]) if v in r["refits"] else "" for v in variants]
        lines.append(f"| {_name(r)} | {rio.pct(r['as_run'])} | {rio.pct(r['oracle'])} | " + " | ".join(cells) + " |")
    lines += ["", "Summary over the runs that have the variant: the mean success and the share of (run, draw) "
              "cells at 100 %.", "", "| variant | runs | mean | cells at 100 % |", "|---|---|---|---|"]
    for v in ("as_run", *variants):
        vals = [r[v] for r in runs] if v == "as_run" else [x for r in runs if v in r["refits"] for x in r["refits"][v]]
        k = len(runs) if v == "as_run" else sum(v in r["refits"] for r in runs)
        full = sum(x >= 1.0 for x in vals)
        lines.append(f"| `{v}` | {k} | {rio.pct(statistics.mean(vals))} | {full} of {len(vals)} |")
    if analysis:
        lines += ["", analysis.rstrip()]
    return "\n".join(lines) + "\n"


def write_page(record: dict, out: Path = RESULTS_JSON) -> None:
    rio.write_page(record, out, RESULTS_JSON, render)


def main(argv: list[str] | None = None) -> None:
    parser = rio.run_folders_parser(__doc__, "refit", draws=3, draws_help="refits per variant and run")
    parser.add_argument("--variant", action="append", choices=VARIANTS, help="default: all")
    args = rio.parse_run_folders(parser, argv, RESULTS_JSON, write_page)
    if args is None:
        return
    runs = []
    for run in args.runs:
        r = run_one(run.resolve(), args.variant or list(VARIANTS), args.draws)
        runs.append(r)
        print(f"run={_name(r)} as_run={r['as_run']:.3f} oracle={r['oracle']:.3f} " + " ".join(
            f"{v}={'/'.join(f'{x:.3f}' for x in xs)}" for v, xs in r["refits"].items()), flush=True)
    if args.no_write:
        return
    prov = rio.provenance()
    # under the file's lock: invocations on other runs may finish at the same time
    with rio.locked_json(RESULTS_JSON, {"schema": 1, "runs": []}) as record:
        old = {r["run_dir"]: r for r in record["runs"]} if args.add else {}
        for r in runs:  # a run refit again keeps its other variants' figures
            r["provenance"] = prov
            if r["run_dir"] in old:
                r["refits"] = {**old.pop(r["run_dir"])["refits"], **r["refits"]}
        record["runs"] = sorted([*old.values(), *runs], key=lambda r: (r["seed"], r["loop_draw"]))
        record["provenance"] = prov
        write_page(record)


if __name__ == "__main__":
    main()
