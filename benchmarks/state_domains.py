"""Itch and Hopper results: MoP-RL beside random actions and an oracle, and a Hopper backflip video.

Itch: for each seed the ``moprl_recipes.mop_rl`` recipe runs on ``domain=itch``
(RND-SAC exploration, dynamics fit, ``--itch-episodes`` training rollouts
with ``--itch-queries`` queries, evaluation on the true env). Two references
use the same eval starts: uniform random actions, and an *oracle*: the same
CEM planner on the same learned dynamics with the ground-truth reward
(:class:`moprl.models.OracleReward` around
:func:`moprl.envs.ground_truth.itch_reward`). The score is
``(ours - random) / (oracle - random)`` of the average true return per episode.
With ``--pebble-seeds`` the PEBBLE recipe (``moprl_recipes.pebble``) runs on the same
task, episode length, label budget and eval starts, scored the same way.

Hopper: one recipe run per seed on ``domain=hopper``; the backflip rate is
the fraction of eval episodes with at least one full backward rotation,
averaged over seeds. One eval episode of the first seed's trained planner is
rendered (headless EGL) to a GIF.

A state-coverage table compares RND-SAC with random actions at the
exploration budget used (per-dimension std, 1-99 percentile range and
occupied cells of a 10-bin grid per dimension, on a grid shared by both).

The script only runs seeds, collects their outcomes as JSON and writes the page:
the references, the task ceiling, the coverage and the video are computed by
:mod:`moprl_recipes.evaluation_tools` from each run folder, asking the domain object.

The paper's budgets (2500 / 5000 RND-SAC trajectories, 200-step itch
episodes, the whole remaining episode as the planning horizon) are the
defaults of the domain configs; they take many hours on a 2-core CPU. The
options below shrink them, and the written page says which were used.

Usage:
    python benchmarks/state_domains.py                       # the reduced budget (about 1.5 h here in one process)
    python benchmarks/state_domains.py --paper-budget        # the paper's budgets (hours)
    python benchmarks/state_domains.py --seeds 0 1 2 3 4 --itch-explore 100
    # seeds as parallel processes, then the page from their saved outcomes:
    python benchmarks/state_domains.py --seeds 1 --hopper-seeds 1 --no-write &
    python benchmarks/state_domains.py --seeds 0 --hopper-seeds 0 --no-write; wait
    python benchmarks/state_domains.py --seeds 0 1 --hopper-seeds 0 1 --reuse
    # only the page from its JSON (a superseded page: --out docs/results/itch_hopper_<date>.md)
    python benchmarks/state_domains.py --render
    # the page in docs/results/itch_hopper.md (see its command line)

The itch headline is normalised against the task, not only against our oracle:
``(ours - random) / (ceiling - random)``, where the ceiling is the better of the scripted
controller and CEM with the true reward on the true simulator on the same eval starts
(``benchmarks/itch_ceiling.py``, ``docs/results/itch_ceiling.json``); the oracle is scored the same way.
With ``--keep-hopper`` the Hopper rows are taken from the committed JSON as they are (not rerun).

Seeds: every domain's seeds are of one split (``benchmarks/results_io.py``); a seed's evaluation
starts from its split's ``eval.seed`` (10000 for tuning seeds, 20000 for the held-out seeds
100-104) unless an override sets it, and a mix of splits or the wrong eval seed is refused before
anything runs. The held-out itch page is written with ``--out docs/results/itch_heldout.md``
(its ceiling: ``benchmarks/itch_ceiling.py --eval-seed 20000``).

Final line: ``itch_task_normalized=A itch_oracle_task_normalized=B itch_normalized=C hopper_backflip_rate=D``
(and ``hopper_oracle_rate=E`` when the Hopper seeds ran here).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "offline")

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.state_domains_page import analysis_path, render, write_md  # noqa: E402,F401  (the page)
from benchmarks.state_domains_runs import (  # noqa: E402,F401  (the runs and their attempt log)
    ADDED_KEYS,
    attempts_table,
    read_cached,
    register_unlogged,
    run_seeds,
    seed_dir,
    write_cached,
)

CONF = str(ROOT / "moprl_recipes" / "conf")
RESULTS_MD = ROOT / "docs" / "results" / "itch_hopper.md"
VIDEO = ROOT / "docs" / "assets" / "hopper_backflip.gif"
#: The paper's itch figure (the average true return per episode of MoP-RL on the authors' pybullet task).
PAPER = {"itch_return": -26.9, "source": "the MoP-RL paper (itch, the authors' pybullet task)"}


def compose_cfg(domain: str, seed: int, run_dir: Path, overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[f"domain={domain}", f"seed={seed}", f"run_dir={run_dir}",
                                            "logger=csv", "progress=false", "threads=1", *overrides])


def compose_pebble_cfg(seed: int, run_dir: Path, overrides: list[str]):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("pebble", overrides=["domain=itch", f"seed={seed}", f"run_dir={run_dir}", "logger=csv",
                                            "progress=false", "threads=1", *overrides])


def apply_overrides(cfg, group: str, spec: str, flag: str) -> None:
    """Sets ``group.KEY`` to each ``KEY=VALUE`` of the comma-separated ``spec`` (values read as YAML)."""
    import yaml

    for item in filter(None, spec.split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"{flag} takes KEY=VALUE items separated by commas, got {item!r}")
        OmegaConf.update(cfg, f"{group}.{key}", yaml.safe_load(value))


def record_video(cfg, run_dir: Path, path: Path) -> dict:
    """One eval episode of the run's trained planner as a GIF (:func:`~moprl_recipes.evaluation_tools.record_episode`),
    with its path shown relative to the checkout."""
    from moprl_recipes.evaluation_tools import record_episode

    shot = record_episode(cfg, run_dir, path)
    shown = path.resolve().relative_to(ROOT) if path.resolve().is_relative_to(ROOT) else path
    return {"video": str(shown), **shot}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _flat(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


#: per domain: the run folders' prefix and the outcome fields a lever is compared on (the first decides
#: "better"), as the page's rows record them
LEVER_FIELDS = {"itch": ("itch_seed", ("ours", "oracle", "random")),
                "hopper": ("hopper_seed", ("backflip_rate", "oracle_rate", "return"))}


def lever_record(name: str, runs: Path, base: dict, domain: str = "itch") -> dict:
    """A lever's finished runs (``runs/<domain>_seed<seed>``, made by this script with other overrides)
    beside the page's own rows ``base`` (``{seed: (cfg, run_dir, outcome)}``).

    The lever's config difference is read from its saved configs, so the page says what changed without
    trusting a label. Only the page's seeds count; a seed the lever has not finished is left out. The
    record holds, per seed and as means, each of the domain's fields (:data:`LEVER_FIELDS`) for the lever
    and (``default_<field>``) for the page, and ``seeds_better``: the seeds where the lever's first field
    beats the page's.
    """
    prefix, fields = LEVER_FIELDS[domain]
    seeds, diff = [], None
    for seed, (cfg, _, mine) in base.items():
        path = seed_dir(runs, prefix, seed) / "benchmark_result.json"
        if not path.exists():
            continue
        saved = json.loads(path.read_text())
        then, now = _flat(saved["config"]), _flat(OmegaConf.to_container(cfg, resolve=True))
        d = {k: then.get(k) for k in sorted(set(then) | set(now))
             if k not in ("run_dir", "worlds_dir") and then.get(k) != now.get(k)}
        if diff is not None and d != diff:
            raise SystemExit(f"--lever {name}: seed {seed}'s run differs from the page's in {d}, "
                             f"the earlier seeds' in {diff}")
        diff = d
        if rio.split_of(seed) == "heldout":  # a held-out lever run made before its folder kept a log
            register_unlogged(runs, prefix, seed, {"difference": d})
        r = saved["result"]
        seeds.append({"seed": seed, **{k: r[k] for k in fields}, **{f"default_{k}": mine[k] for k in fields}})
    if not seeds:
        raise SystemExit(f"--lever {name}: no finished {domain} run of the page's seeds under {runs}")
    means = {f"{p}{k}_mean": statistics.mean(x[f"{p}{k}"] for x in seeds)
             for k in fields for p in ("", "default_") if all(x[f"{p}{k}"] is not None for x in seeds)}
    return {"name": name, "runs": str(runs), "difference": diff, "seeds": seeds, **means,
            "seeds_better": sum(x[fields[0]] > x[f"default_{fields[0]}"] for x in seeds)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="*", default=list(range(8)), help="itch seeds (none: skip itch)")
    p.add_argument("--hopper-seeds", type=int, nargs="*", default=list(range(5)), help="Hopper seeds (none: skip)")
    p.add_argument("--reuse", action="store_true",
                   help="take a seed's outcome from its run folder when a run of the same config finished there "
                        "(run seeds as separate processes, then once with --reuse to write the page)")
    p.add_argument("--no-write", action="store_true", help="run and print, but write no results page")
    p.add_argument("--paper-budget", action="store_true", help="the domain configs' full budgets (hours)")
    p.add_argument("--itch-explore", type=int, default=12, help="RND-SAC trajectories (paper: 2500)")
    p.add_argument("--itch-horizon", type=int, default=40, help="itch episode length (paper: 200)")
    p.add_argument("--itch-episodes", type=int, default=8)
    p.add_argument("--itch-queries", type=int, default=80)
    p.add_argument("--hopper-explore", type=int, default=300, help="RND-SAC trajectories (paper: 5000)")
    p.add_argument("--hopper-episodes", type=int, default=8)
    p.add_argument("--hopper-queries", type=int, default=40)
    p.add_argument("--updates-per-step", type=float, default=0.25,
                   help="RND-SAC updates per env step (authors: 1); not set when an override picks another explorer")
    p.add_argument("--planner", default="horizon=8",
                   help="itch CEM overrides (default: the config's 5 iterations, 200 / 20, with a horizon of 8; "
                        "paper: the whole remaining episode)")
    p.add_argument("--hopper-planner", default="",
                   help="Hopper CEM overrides (default: none, the config's 5 x 200 / 20 to the episode end)")
    p.add_argument("--dynamics-epochs", type=int, default=20, help="itch dynamics epochs (authors: 50)")
    p.add_argument("--hopper-dynamics-epochs", type=int, default=100, help="Hopper dynamics epochs (authors: 100)")
    p.add_argument("--eval-rollouts", type=int, default=8)
    p.add_argument("--pebble-seeds", type=int, nargs="*", default=[0, 1, 2],
                   help="itch seeds to run the PEBBLE baseline on (none: no PEBBLE column)")
    p.add_argument("--pebble-rollouts", type=int, default=100, help="PEBBLE training rollouts (the paper: 100)")
    p.add_argument("--pebble-unsup", type=int, default=20, help="PEBBLE unsupervised pre-training rollouts")
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                   help="a recipe config override for both domains (repeatable), e.g. reward.normalize_inputs=false")
    p.add_argument("--itch-override", action="append", default=[], metavar="KEY=VALUE",
                   help="a recipe config override for the itch runs only (repeatable)")
    p.add_argument("--pebble-override", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override for the itch PEBBLE runs only (repeatable); e.g. the old itch values, to "
                        "reassemble a page made before the itch defaults changed")
    p.add_argument("--hopper-override", action="append", default=[], metavar="KEY=VALUE",
                   help="a recipe config override for the Hopper runs only (repeatable), e.g. dynamics.epochs=40")
    p.add_argument("--lever", action="append", default=[], metavar="NAME=RUNS",
                   help="a lever's finished itch runs (this script's --runs folder of another config), shown beside "
                        "the page's rows for the seeds it has (repeatable)")
    p.add_argument("--hopper-lever", action="append", default=[], metavar="NAME=RUNS",
                   help="as --lever, for the Hopper rows (compared on the backflip rate)")
    p.add_argument("--keep-hopper", action="store_true",
                   help="take the Hopper rows (and coverage) from --out's committed JSON (itch_hopper.json when "
                        "--out is a new page) instead of running them")
    p.add_argument("--reattempt", action="store_true",
                   help="run a held-out seed that has an attempt in --runs again (every attempt stays logged; the "
                        "page reports the first finished one)")
    p.add_argument("--out", type=Path, default=RESULTS_MD)
    p.add_argument("--render", action="store_true", help="only rewrite --out from its JSON (runs nothing)")
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "state_domains")
    p.add_argument("--video", type=Path, default=VIDEO, help="the GIF of one Hopper eval episode (under docs/)")
    args = p.parse_args()
    if args.render:  # only the page, from its committed JSON
        write_md(json.loads(args.out.with_suffix(".json").read_text()), args.out)
        return
    if args.keep_hopper:
        if args.hopper_lever:
            p.error("--hopper-lever needs the Hopper rows run here, not --keep-hopper")
        args.hopper_seeds = []
    if not args.no_write and not (args.seeds and (args.hopper_seeds or args.keep_hopper)):
        p.error("the results page needs itch and Hopper seeds (or --keep-hopper); pass --no-write to run only one domain")
    torch.set_num_threads(1)
    t_start = time.perf_counter()

    from moprl_recipes import evaluation_tools as ET
    from moprl_recipes.mop_rl.main import run

    common: list[str] = [f"eval.num_rollouts={args.eval_rollouts}", "resume=false"]
    itch_budget: list[str] = []
    hop_budget: list[str] = []
    def rnd_sac(overrides: list[str]) -> bool:  # the domain files' explorer, unless an override picks another
        return not any(o.startswith("exploration=") and o != "exploration=rnd_sac" for o in overrides)

    if not args.paper_budget:
        if rnd_sac(args.override + args.itch_override):
            itch_budget += [f"exploration.updates_per_step={args.updates_per_step}"]
        if rnd_sac(args.override + args.hopper_override):
            hop_budget += [f"exploration.updates_per_step={args.updates_per_step}"]
        itch_budget += [f"planner.{kv}" for kv in args.planner.split(",") if kv]
        itch_budget += [f"dynamics.epochs={args.dynamics_epochs}"]
        hop_budget += [f"planner.{kv}" for kv in args.hopper_planner.split(",") if kv]
        hop_budget += [f"dynamics.epochs={args.hopper_dynamics_epochs}"]
    itch_ov = [*common, *itch_budget, f"train.num_episodes={args.itch_episodes}", f"train.max_queries={args.itch_queries}",
               f"train.queries_per_episode={max(1, args.itch_queries // max(1, args.itch_episodes))}",
               f"eval.every={args.itch_episodes}"]
    hop_ov = [*common, *hop_budget, f"train.num_episodes={args.hopper_episodes}", f"train.max_queries={args.hopper_queries}",
              f"train.queries_per_episode={max(1, args.hopper_queries // max(1, args.hopper_episodes))}",
              f"eval.every={args.hopper_episodes}"]
    if not args.paper_budget:
        itch_ov += [f"exploration.num_trajectories={args.itch_explore}", f"domain.env.horizon={args.itch_horizon}"]
        hop_ov += [f"exploration.num_trajectories={args.hopper_explore}"]
    itch_ov += args.override + args.itch_override
    hop_ov += args.override + args.hopper_override

    # ---- itch, per seed: ours, random, oracle ----------------------------------------------
    def itch_run(cfg, run_dir: Path, seed: int) -> dict:
        ours = run(cfg)["eval/return"]
        out = {"seed": seed, "ours": ours, **ET.references(cfg, run_dir)}
        return out | {"normalized": (ours - out["random"]) / (out["oracle"] - out["random"])}

    def split_ov(seed: int, ov: list[str]) -> list[str]:  # evaluation starts from the seed's split's eval seed
        return ov if any(o.startswith("eval.seed=") for o in ov) else [*ov, f"eval.seed={rio.eval_seed_for(seed)}"]

    for domain, dseeds, ov in (("itch", args.seeds, itch_ov), ("hopper", args.hopper_seeds, hop_ov)):
        for seed in dseeds:  # one split per domain, from its split's eval starts (refused before anything runs)
            rio.check_split(dseeds, compose_cfg(domain, seed, args.runs / "check", split_ov(seed, ov)).eval.seed)
    if args.pebble_seeds:
        rio.check_split(args.pebble_seeds)

    def frozen(ov: list[str]) -> dict:  # what fixes a held-out row (where worlds are cached does not)
        return {"overrides": [o for o in split_ov(rio.HELDOUT_SEEDS[0], ov) if not o.startswith("worlds_dir=")]}

    itch_runs = run_seeds(
        args.seeds, args.runs, "itch_seed", lambda seed, d: compose_cfg("itch", seed, d, split_ov(seed, itch_ov)),
        itch_run,
        args.reuse, lambda r: (f"itch seed {r['seed']}: ours={r['ours']:.2f} random={r['random']:.2f} "
                               f"oracle={r['oracle']:.2f} normalized={r['normalized']:.3f}"),
        frozen(itch_ov), args.reattempt)
    seeds = [r for _, _, r in itch_runs.values()]

    # ---- PEBBLE on itch, per seed: the same eval starts, episode length and label budget --------
    itch_horizon = compose_cfg("itch", 0, args.runs / "itch_seed0", itch_ov).domain.env.horizon
    pebble_ov = [f"domain.env.horizon={itch_horizon}",
                 f"train.num_episodes={args.pebble_rollouts}", f"unsup.num_episodes={args.pebble_unsup}",
                 f"feedback.max_queries={args.itch_queries}", f"feedback.feed_every={max(1, args.pebble_rollouts // 10)}",
                 f"eval.episodes=[{args.pebble_rollouts}]", f"eval.num_rollouts={args.eval_rollouts}",
                 *args.pebble_override]

    def pebble_run(pcfg, _run_dir: Path, seed: int) -> dict:
        from moprl_recipes.pebble.main import run as run_pebble

        res = run_pebble(pcfg)
        return {"seed": seed, "pebble": res["eval/return"], "queries": res["num_queries"], "env_steps": res["env_steps"]}

    pebble = [r for _, _, r in run_seeds(
        args.pebble_seeds, args.runs, "itch_pebble_seed", lambda seed, d: compose_pebble_cfg(seed, d, split_ov(seed, pebble_ov)),
        pebble_run, args.reuse,
        lambda r: f"itch PEBBLE seed {r['seed']}: return={r['pebble']:.2f} queries={r['queries']} "
                  f"env_steps={r['env_steps']}", frozen(pebble_ov), args.reattempt).values()]

    # ---- hopper, per seed: backflip rate; a video of the seed that flipped most --------------
    def hopper_run(hcfg, run_dir: Path, seed: int) -> dict:
        res = run(hcfg)
        return {"seed": seed, "backflip_rate": res["eval/success_rate"], "return": res["eval/return"],
                "queries": res["num_queries"], "oracle_rate": ET.references(hcfg, run_dir).get("oracle_success")}

    hopper_runs = run_seeds(
        args.hopper_seeds, args.runs, "hopper_seed", lambda seed, d: compose_cfg("hopper", seed, d, split_ov(seed, hop_ov)),
        hopper_run, args.reuse,
        lambda r: f"hopper seed {r['seed']}: backflip_rate={r['backflip_rate']:.3f} return={r['return']:.2f}",
        frozen(hop_ov), args.reattempt)
    hseeds = [r for _, _, r in hopper_runs.values()]
    if args.no_write:
        return
    cfg, itch0, _ = itch_runs[args.seeds[0]]
    ours_m = statistics.mean(s["ours"] for s in seeds)
    rand_m = statistics.mean(s["random"] for s in seeds)
    orc_m = statistics.mean(s["oracle"] for s in seeds)
    itch = {"seeds": seeds, "ours_mean": ours_m, "random_mean": rand_m, "oracle_mean": orc_m,
            "ours_std": statistics.pstdev(s["ours"] for s in seeds),
            "normalized": (ours_m - rand_m) / (orc_m - rand_m), "episodes": cfg.train.num_episodes,
            "queries": cfg.train.max_queries, "eval_rollouts": cfg.eval.num_rollouts,
            "horizon": cfg.domain.episode_length, "reference": ET.scripted_reference(cfg)}

    from benchmarks.itch_ceiling import ceiling_for

    ceil = ceiling_for(int(cfg.eval.seed), int(cfg.domain.episode_length), int(cfg.eval.num_rollouts))
    if ceil is not None:
        itch["ceiling"] = ceil
        itch["task_normalized"] = (ours_m - rand_m) / (ceil["return"] - rand_m)
        itch["oracle_task_normalized"] = (orc_m - rand_m) / (ceil["return"] - rand_m)
        for key, col in (("task_summary", "ours"), ("oracle_task_summary", "oracle")):  # per seed, over seeds
            itch[key] = rio.summarize([(s[col] - s["random"]) / (ceil["return"] - s["random"]) for s in seeds])
    if pebble:
        by_seed = {x["seed"]: x for x in seeds}
        for r in pebble:
            ref = by_seed.get(r["seed"])
            r["normalized"] = ((r["pebble"] - ref["random"]) / (ref["oracle"] - ref["random"])) if ref else float("nan")
        ref_seeds = [by_seed[r["seed"]] for r in pebble if r["seed"] in by_seed]
        p_rand = statistics.mean(x["random"] for x in ref_seeds)
        p_orc = statistics.mean(x["oracle"] for x in ref_seeds)
        p_mean = statistics.mean(r["pebble"] for r in pebble)
        itch["pebble"] = {"seeds": pebble, "mean": p_mean, "std": statistics.pstdev(r["pebble"] for r in pebble),
                          "normalized": (p_mean - p_rand) / (p_orc - p_rand), "rollouts": args.pebble_rollouts,
                          "unsup": args.pebble_unsup, "queries": pebble[0]["queries"]}
    itch["env_steps"] = json.loads((itch0 / "results.json").read_text())["env_steps"]
    def levers(specs: list[str], base: dict, domain: str) -> list[dict]:
        out = []
        for spec in specs:
            name, sep, path = spec.rpartition("=")
            if not sep or not name:
                p.error(f"--lever / --hopper-lever take NAME=RUNS, got {spec!r}")
            out.append(lever_record(name, Path(path), base, domain))
        return out

    if args.lever:
        itch["levers"] = levers(args.lever, itch_runs, "itch")

    if args.keep_hopper:  # the committed Hopper rows, as they are
        source = args.out if args.out.with_suffix(".json").exists() else RESULTS_MD  # a new page: the main page's
        kept = json.loads(source.with_suffix(".json").read_text())
        hopper = dict(kept["hopper"])  # rows kept before keep where they were first measured
        hopper.setdefault("kept_from", {"date": kept["date"], "command": kept["command"],
                                        "provenance": kept.get("provenance")})
        hop_cov = kept["coverage"]["hopper"]
    else:
        hcfg, first, _ = hopper_runs[args.hopper_seeds[0]]
        video_seed = max(hseeds, key=lambda h: h["backflip_rate"])["seed"]  # the seed that flipped most often
        video_cfg, video_dir, _ = hopper_runs[video_seed]
        hopper = {"seeds": hseeds, "backflip_rate": statistics.mean(h["backflip_rate"] for h in hseeds),
                  "return": statistics.mean(h["return"] for h in hseeds), "episodes": hcfg.train.num_episodes,
                  "queries": hseeds[0]["queries"], "eval_rollouts": hcfg.eval.num_rollouts,
                  "video": {**record_video(video_cfg, video_dir, args.video), "seed": video_seed}}
        hopper["rate_summary"] = rio.summarize([h["backflip_rate"] for h in hseeds])
        rates = [h["oracle_rate"] for h in hseeds if h.get("oracle_rate") is not None]
        if rates:
            hopper["oracle_rate"] = statistics.mean(rates)
            hopper["oracle_rate_summary"] = rio.summarize(rates)
        if args.hopper_lever:
            hopper["levers"] = levers(args.hopper_lever, hopper_runs, "hopper")
        print(f"hopper: backflip_rate={hopper['backflip_rate']:.3f} video={hopper['video']}", flush=True)
        hop_cov = {"trajectories": hcfg.exploration.num_trajectories, "seed": args.hopper_seeds[0],
                   **ET.coverage(hcfg, first)}

    # ---- coverage ----------------------------------------------------------------------------
    cov = {"itch": {"trajectories": cfg.exploration.num_trajectories, "seed": args.seeds[0],
                    **ET.coverage(cfg, itch0)}, "hopper": hop_cov}
    final = (" ".join(f"{k}={itch[v]:.3f}" for k, v in (("itch_task_normalized", "task_normalized"),
                                                         ("itch_oracle_task_normalized", "oracle_task_normalized"))
                      if v in itch)
             + f" itch_normalized={itch['normalized']:.3f} hopper_backflip_rate={hopper['backflip_rate']:.3f}"
             + (f" hopper_oracle_rate={hopper['oracle_rate']:.3f}" if "oracle_rate" in hopper else "")).strip()

    note = ("The paper's budgets are the domain configs' defaults (`python benchmarks/state_domains.py "
            "--paper-budget`); this run used: " +
            (" ".join(itch_ov[2:]) + " (itch); " + (" ".join(hop_ov[2:]) + " (hopper)." if not args.keep_hopper else
                                                    "the Hopper rows are the committed ones (see below).")
             if not args.paper_budget else "the full budgets."))
    res = {"itch": itch, "hopper": hopper, "coverage": cov, "final_line": final, "budget_note": note,
           "date": time.strftime("%Y-%m-%d"), "wall_clock_min": (time.perf_counter() - t_start) / 60,
           "command": rio.command_line(), "eval_seed": int(cfg.eval.seed), "provenance": rio.provenance(),
           "paper": PAPER, "file": args.out.with_suffix(".json").name}
    if any(rio.split_of(x) == "heldout" for x in [*args.seeds, *args.hopper_seeds, *args.pebble_seeds]):
        named = [spec.rpartition("=") for spec in [*args.lever, *args.hopper_lever]]
        res["attempts"] = attempts_table({"page": args.runs, **{n: Path(d) for n, _, d in named}})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(res, indent=2, default=str) + "\n"
    args.out.with_suffix(".json").write_text(text)
    write_md(json.loads(text), args.out)  # the page is what its JSON gives
    if itch.get("pebble"):
        print(f"itch_pebble_normalized={itch['pebble']['normalized']:.3f}")
    print(final)


if __name__ == "__main__":
    main()
