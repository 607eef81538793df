"""Pendulum-v1 from preferences: stock TorchRL SAC through LearnedRewardTransform against the same SAC on the true reward.

Runs ``docs/examples/sac_pendulum_preferences.py`` twice per seed (``--reward preferences`` and
``--reward true``, the same budget, seed and evaluation starts) and scores random actions on the
same evaluation starts. Pendulum's returns are negative (a cost), so the fraction of the
true-reward return is taken above random actions::

    fraction = (return_preferences - return_random) / (return_true - return_random)

1 means as good as SAC on the true reward, 0 no better than random actions. The goal (issue #26)
is a fraction of at least 0.8 on each of 3 seeds.

Seeds follow ``benchmarks/results_io.py``: tuning seeds (0, 1, 2; evaluation from env seed 10000)
are recorded under ``tuning`` and may be rerun; held-out seeds (100-104; evaluation from 20000) run
once each with the frozen budget, every attempt logged (``--reattempt`` for another), and the page
reports each seed's first finished attempt.

Usage::

    python benchmarks/pendulum_preferences.py --seeds 100 101 102     # ~10-15 min per seed on 2 CPU cores
    python benchmarks/pendulum_preferences.py --seeds 0 1 2             # the tuning seeds
    python benchmarks/pendulum_preferences.py --render                  # rewrite the page from the JSON

Writes ``docs/results/pendulum_preferences.json`` and the page ``docs/results/pendulum_preferences.md``
(with the hand-written ``benchmarks/analysis/pendulum_preferences.md`` appended, if present).
Final line: ``pendulum_fraction_min=F seeds=...``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402

EXAMPLE = ROOT / "docs" / "examples" / "sac_pendulum_preferences.py"
RESULTS_JSON = ROOT / "docs" / "results" / "pendulum_preferences.json"
PAGE = ROOT / "docs" / "results" / "pendulum_preferences.md"
ANALYSIS = ROOT / "benchmarks" / "analysis" / "pendulum_preferences.md"
GOAL = 0.8
EPISODE = 200  # Pendulum-v1's time limit


def random_return(eval_seed: int, episodes: int, seed: int) -> float:
    """The mean true return of uniform random actions on the evaluation starts ``eval_seed + k``."""
    import torch
    from torchrl.envs import GymEnv

    torch.manual_seed(seed)
    env = GymEnv("Pendulum-v1")
    total = 0.0
    for k in range(episodes):
        env.set_seed(eval_seed + k)
        total += float(env.rollout(EPISODE)["next", "reward"].sum())
    env.close()
    return total / episodes


def run_example(out: Path, reward: str, seed: int, eval_seed: int, budget: dict, threads: int) -> dict:
    """One run of the example; its JSON result (the log beside it)."""
    out.mkdir(parents=True, exist_ok=True)
    args = [sys.executable, str(EXAMPLE), "--reward", reward, "--seed", str(seed), "--eval-seed", str(eval_seed),
            "--threads", str(threads), "--json", str(out / f"{reward}.json"), "--run-dir", str(out / "preferences"),
            *[f"--{k.replace('_', '-')}={v}" for k, v in budget.items()]]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), PYTHONPATH=str(ROOT))
    with open(out / f"{reward}.log", "w") as log:
        proc = subprocess.run(args, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"{EXAMPLE.name} --reward {reward} --seed {seed} failed ({proc.returncode}): see {out}")
    return json.loads((out / f"{reward}.json").read_text())


def seed_result(out: Path, seed: int, budget: dict, threads: int) -> dict:
    """Both runs of one seed, random actions on the same starts, and the fraction."""
    eval_seed = rio.eval_seed_for(seed)
    t0 = time.time()
    pref = run_example(out, "preferences", seed, eval_seed, budget, threads)
    true = run_example(out, "true", seed, eval_seed, budget, threads)
    rand = random_return(eval_seed, budget["eval_episodes"], seed)
    fraction = (pref["eval/return"] - rand) / (true["eval/return"] - rand)
    return {"seed": seed, "eval_seed": eval_seed, "return_preferences": pref["eval/return"],
            "return_true": true["eval/return"], "return_random": rand, "fraction": fraction,
            "queries": pref["num_queries"], "env_steps": pref["env_steps"], "env_steps_true": true["env_steps"],
            "reward_train_accuracy": pref["reward/train_accuracy"], "wall_clock_s": round(time.time() - t0, 1),
            "run_dir": str(out)}


def frozen_config(args: argparse.Namespace) -> dict:
    budget = {k: getattr(args, k) for k in ("frames", "queries", "init_frames", "query_every", "queries_per_round",
                                            "segment", "eval_episodes")}
    return {"example": str(EXAMPLE.relative_to(ROOT)), "threads": args.threads, **budget}


def record_default() -> dict:
    return {"page": "pendulum_preferences", "goal": {"fraction": GOAL, "seeds": 3},
            "score": "(return_preferences - return_random) / (return_true - return_random)",
            "split": rio.SPLIT_RECORD, "stats": rio.STATS_RECORD, "tuning": {"runs": []},
            "heldout": {"frozen": None, "attempts": []}}


# ------------------------------------------------------------------------------------------- the page


def _row(r: dict) -> str:
    return (f"| {r['seed']} | {r['return_preferences']:.1f} | {r['return_true']:.1f} | {r['return_random']:.1f} | "
            f"{r['fraction']:.3f} | {r['queries']} | {r['env_steps']} | {r['wall_clock_s'] / 60:.1f} |")


def _table(rows: list[dict]) -> list[str]:
    head = ["| seed | return, preferences | return, true reward | return, random | fraction | queries | "
            "env steps | minutes (both runs) |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    return head + [_row(r) for r in rows]


def _summary(rows: list[dict]) -> str:
    s = rio.summarize([r["fraction"] for r in rows])
    ci = "" if s["ci95"] is None else f", 95 % interval {s['ci95'][0]:.3f} to {s['ci95'][1]:.3f}"
    met = sum(r["fraction"] >= GOAL for r in rows)
    return (f"Mean fraction {s['mean']:.3f}{ci} over {s['n']} seeds; {met} of {len(rows)} seeds reach "
            f"{GOAL}.")


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from the results JSON (and the hand-written analysis)."""
    frozen = record["heldout"].get("frozen") or {}
    lines = ["# Pendulum-v1 from preferences: stock TorchRL SAC through `LearnedRewardTransform`", "",
             "Generated by `benchmarks/pendulum_preferences.py` from `docs/results/pendulum_preferences.json`; "
             "do not edit by hand.", "",
             "The example `docs/examples/sac_pendulum_preferences.py` (the code of "
             "[A preference loop for any TorchRL algorithm](../preference_loop.md)) trains torchrl's SAC on "
             "gymnasium's Pendulum-v1 from a synthetic labeler's answers on pairs of segments of its own "
             "replay buffer, judged by the true reward, and never reads the env's reward. The reference is "
             "the same script with `--reward true`: the same SAC, budget, seed and evaluation starts, on the "
             "true reward. Returns are the mean true return of deterministic-policy episodes of 200 steps.", "",
             f"Score: `fraction = {record['score']}` (Pendulum's returns are a negative cost, so the share of "
             "the true-reward return is measured above random actions on the same starts). Goal: at least "
             f"{GOAL} on each of {record['goal']['seeds']} seeds.", ""]
    reported = list(rio.reported_attempts(record["heldout"]).values())
    lines += ["## Held-out seeds (frozen budget)", "",
              f"Run once each with the budget below, evaluation from env seed {rio.HELDOUT_EVAL_SEED}; every "
              "attempt is logged in the JSON and the first finished one of each seed is shown.", ""]
    if reported:
        rows = [a["result"] for a in reported]
        lines += _table(rows) + ["", _summary(rows), ""]
        lines += [f"Budget (each run): {frozen.get('frames')} env steps ({frozen.get('init_frames')} of random "
                  f"actions first), {frozen.get('queries')} queries of {frozen.get('segment')}-step segments, "
                  f"{frozen.get('queries_per_round')} every {frozen.get('query_every')} env steps; "
                  f"{frozen.get('eval_episodes')} evaluation episodes; {frozen.get('threads')} thread.", ""]
        cmds = sorted({a["command"] for a in reported if a.get("command")})
        lines += ["Made by: " + "; ".join(f"`{c}`" for c in cmds) + ".", ""]
        lines += [f"- seed {a['seed']}, attempt {a['attempt']}: {rio.provenance_text({**a, 'date': a.get('started')})}"
                  for a in reported]
        failed = [a for a in record["heldout"].get("attempts", []) if a["status"] != "finished"]
        if failed:
            lines += [f"- not reported: seed {a['seed']} attempt {a['attempt']} ({a['status']}: {a.get('error')})"
                      for a in failed]
        lines.append("")
    else:
        lines += ["No held-out seed has been run yet.", ""]
    tuning = sorted(record["tuning"]["runs"], key=lambda r: r["seed"])
    if tuning:
        lines += ["## Tuning seeds (not held out)", "",
                  "The defaults were chosen on these seeds (evaluation from env seed "
                  f"{rio.TUNING_EVAL_SEED}); the last run of each seed is shown.", ""]
        lines += _table(tuning) + ["", _summary(tuning), ""]
        cmds = sorted({r["command"] for r in tuning if r.get("command")})
        lines += ["Made by: " + "; ".join(f"`{c}`" for c in cmds) + ".", ""]
    text = "\n".join(lines).rstrip() + "\n"
    return text + ("\n" + analysis.rstrip() + "\n" if analysis else "")


def write_page(record: dict, page: Path = PAGE) -> None:
    analysis = ANALYSIS.read_text() if ANALYSIS.exists() else None
    page.write_text(render(record, analysis))


# ------------------------------------------------------------------------------------------- main


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102])
    p.add_argument("--frames", type=int, default=10_000)
    p.add_argument("--queries", type=int, default=200)
    p.add_argument("--init-frames", type=int, default=1000)
    p.add_argument("--query-every", type=int, default=1000)
    p.add_argument("--queries-per-round", type=int, default=20)
    p.add_argument("--segment", type=int, default=50)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "pendulum_preferences")
    p.add_argument("--json", type=Path, default=RESULTS_JSON)
    p.add_argument("--reattempt", action="store_true", help="run a held-out seed again (every attempt is kept)")
    p.add_argument("--render", action="store_true", help="only rewrite the page from the JSON")
    args = p.parse_args()
    if args.render:
        write_page(json.loads(args.json.read_text()), args.json.with_suffix(".md"))
        return
    split = rio.check_split(args.seeds)
    frozen = frozen_config(args)
    budget = {k: v for k, v in frozen.items() if k not in ("example", "threads")}
    prov = rio.provenance()
    for seed in args.seeds:
        if split == "heldout":
            with rio.locked_json(args.json, record_default()) as record:
                held = record["heldout"]
                attempt = len(rio.attempts_of(held, seed)) + 1
                out = rio.attempt_run_dir(args.out, seed, attempt)
                rec = rio.begin_attempt(held, seed, out, frozen, dict(prov, date=rio.now()), reattempt=args.reattempt)
            try:
                result = seed_result(out, seed, budget, args.threads)
            except Exception as err:  # recorded, then raised: a failed attempt stays in the log
                with rio.locked_json(args.json, record_default()) as record:
                    rio.end_attempt(rio.find_attempt(record["heldout"], seed, rec["attempt"]), "failed",
                                    error=str(err)[:500])
                raise
            with rio.locked_json(args.json, record_default()) as record:
                rio.end_attempt(rio.find_attempt(record["heldout"], seed, rec["attempt"]), "finished", result=result)
        else:
            result = seed_result(args.out / f"seed{seed}", seed, budget, args.threads)
            with rio.locked_json(args.json, record_default()) as record:
                runs = [r for r in record["tuning"]["runs"] if r["seed"] != seed]
                record["tuning"]["runs"] = [*runs, {**result, "config": frozen, **prov}]
        print(f"seed={seed} fraction={result['fraction']:.3f} preferences={result['return_preferences']:.1f} "
              f"true={result['return_true']:.1f} random={result['return_random']:.1f} queries={result['queries']} "
              f"env_steps={result['env_steps']}", flush=True)
    record = json.loads(args.json.read_text())
    write_page(record, args.json.with_suffix(".md"))
    rows = ([a["result"] for a in rio.reported_attempts(record["heldout"]).values()] if split == "heldout"
            else record["tuning"]["runs"])
    print(f"pendulum_fraction_min={min(r['fraction'] for r in rows):.3f} seeds={sorted(r['seed'] for r in rows)}")


if __name__ == "__main__":
    main()
