"""One learned world, many users: every user's reward learnt on one seed's world, against each learnt from scratch.

For each seed and each synthetic user (``moprl.domains.maze.MAZE_USERS``: A, the paper's
goal; B, a goal in the same right room; C, a goal in the start room), two MoP-RL runs
of the ``moprl_recipes.mop_rl`` recipe with the same settings:

* **from scratch**: the user's own exploration and dynamics fit (its own worlds folder),
  then the online loop; its real env steps are exploration plus training rollouts;
* **shared world**: ``world=`` the world that user A's from-scratch run made for that
  seed; no exploration, no fit; its real env steps are its training rollouts only.

Each run's success is over 16 evaluation rollouts after ``--episodes`` training rollouts
(60 queries), with its own user's success rule. Both variants explore with the same seed,
so a user's from-scratch world holds the same data as the shared one; the comparison
measures what reuse costs (nothing, if the world phase is deterministic) and what it saves
(the exploration steps).

Results go into ``docs/results/many_users.json``; the page ``docs/results/many_users.md``
is rendered from it (:func:`render`), with the dated analysis in
``benchmarks/analysis/many_users.md`` appended. A held-out seed's runs are made once: a
second invocation on a seed that has results is refused unless ``--reattempt`` (every
attempt is logged in the JSON).

Usage:
    python benchmarks/many_users.py --seeds 100 101 102 103 104 --out ~/runs/many_users --jobs 2
    python benchmarks/many_users.py --seeds 0 --no-write --override train.num_episodes=6
    python benchmarks/many_users.py --render

Final line: ``users=3 shared_world_success=… scratch_success=… env_steps_per_extra_user=…``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402
from benchmarks.maze_lowdim_sections import _pct as pct  # noqa: E402  (Table I's rounding: half up)
from benchmarks.superseded import analysis_for, page_head, results_name  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "many_users.json"
RESULTS_MD = ROOT / "docs" / "results" / "many_users.md"
SCRIPT = "benchmarks/many_users.py"
USERS = ("A", "B", "C")
VARIANTS = ("scratch", "shared")


def _users() -> dict[str, tuple[float, float]]:
    from moprl.domains.maze import MAZE_USERS

    return {k: tuple(v["goal"]) for k, v in MAZE_USERS.items()}


def run_dir_of(out: Path, variant: str, user: str, seed: int, attempt: int) -> Path:
    suffix = "" if attempt == 1 else f"-attempt{attempt}"
    return out / variant / f"user{user}" / f"seed{seed}{suffix}"


def command(seed: int, user: str, run_dir: Path, *, world: Path | None, worlds_dir: Path, episodes: int,
            threads: int, overrides: list[str]) -> list[str]:
    """The recipe command of one run."""
    cmd = [sys.executable, "-m", "moprl_recipes.mop_rl", f"seed={seed}", f"+domain.user={user}",
           f"run_dir={run_dir}", f"worlds_dir={worlds_dir}", f"train.num_episodes={episodes}",
           f"eval.seed={rio.eval_seed_for(seed)}", f"threads={threads}", "logger=csv", "progress=false"]
    if world is not None:
        cmd.append(f"world={world}")
    return cmd + list(overrides)


def _run(cmd: list[str], log: Path) -> int:
    log.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": os.environ.get("WANDB_MODE", "offline")}
    with open(log, "a") as fh:
        return subprocess.run(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, env=env).returncode


def record(res: dict, run_dir: Path) -> dict:
    """One run's figures from its ``results.json``."""
    return {"run_dir": str(run_dir), "success": res["eval/success_rate"], "env_steps": res["env_steps"],
            "env_steps_exploration": res["env_steps_exploration"], "env_steps_training": res["env_steps_training"],
            "queries": res["num_queries"], "episodes": res["episodes"], "world": res["world"],
            "world_hash": res.get("world_hash"), "config_hash": res["config_hash"], "commit": res.get("commit"),
            "wall_clock_s": res["wall_clock_s"],
            "queries_budget": (res.get("config") or {}).get("train", {}).get("max_queries")}


def run_seeds(seeds: list[int], users: list[str], out: Path, attempts: dict[int, int], args) -> dict[int, dict]:
    """Both variants of every user on each seed; returns ``{seed: {variant: {user: record}}}`` (failed seeds: an error).

    First the first user's from-scratch run of every seed (each makes its seed's world), then every
    other run, ``args.jobs`` at a time.
    """
    first, logs = users[0], out / "logs"

    def one(variant: str, user: str, seed: int, world: Path | None) -> int:
        rd = run_dir_of(out, variant, user, seed, attempts[seed])
        cmd = command(seed, user, rd, world=world, worlds_dir=out / "scratch_worlds" / f"user{user}",
                      episodes=args.episodes, threads=args.threads, overrides=args.override)
        return _run(cmd, logs / f"{variant}_{user}_seed{seed}.log")

    results: dict[int, dict] = {}
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        makers = {s: pool.submit(one, "scratch", first, s, None) for s in seeds}
        worlds = {}
        for s, fut in makers.items():
            if fut.result() != 0:
                results[s] = {"error": f"user {first}'s from-scratch run failed; see {logs}"}
            else:
                worlds[s] = Path(rio.read_results(run_dir_of(out, "scratch", first, s, attempts[s]))["world"])
        jobs = {(v, u, s): pool.submit(one, v, u, s, worlds[s] if v == "shared" else None)
                for s in worlds for v in VARIANTS for u in users if (v, u) != ("scratch", first)}
        codes = {k: f.result() for k, f in jobs.items()}
    for s in worlds:
        failed = [(v, u) for (v, u, s2), c in codes.items() if s2 == s and c != 0]
        if failed:
            results[s] = {"error": f"runs {failed} failed; see {logs}"}
            continue
        results[s] = {v: {u: record(rio.read_results(d := run_dir_of(out, v, u, s, attempts[s])), d) for u in users}
                      for v in VARIANTS}
    return results


# ------------------------------------------------------------------------------------------- summary + page
def summary(seeds: dict[str, dict], users: list[str]) -> dict:
    """Per user and variant: success and env steps over the seeds (mean, std, 95 % interval)."""
    out: dict = {"users": {}}
    for u in users:
        row = {}
        for v in VARIANTS:
            recs = [s[v][u] for s in seeds.values() if u in s.get(v, {})]
            row[v] = {"success": rio.summarize([r["success"] for r in recs]),
                      "env_steps": rio.summarize([r["env_steps"] for r in recs]), "n": len(recs)}
        row["within_noise"] = rio.within_noise(row["shared"]["success"], row["scratch"]["success"])
        out["users"][u] = row
    flat = {v: [s[v][u]["success"] for s in seeds.values() for u in users if u in s.get(v, {})] for v in VARIANTS}
    extra = [s["shared"][u]["env_steps"] for s in seeds.values() for u in users if u in s.get("shared", {})]
    out["shared_world_success"] = rio.summarize(flat["shared"])
    out["scratch_success"] = rio.summarize(flat["scratch"])
    out["env_steps_per_extra_user"] = rio.summarize(extra)
    return out


def final_line(table: dict) -> str:
    s = table.get("summary") or {}

    def mean(k: str) -> str:
        m = (s.get(k) or {}).get("mean")
        return "nan" if m is None else f"{m:.3f}" if k.endswith("success") else f"{m:.0f}"

    return (f"users={len(table.get('users', {}))} shared_world_success={mean('shared_world_success')} "
            f"scratch_success={mean('scratch_success')} env_steps_per_extra_user={mean('env_steps_per_extra_user')}")


#: the issue's goals: every user's shared-world success, and what an extra user may spend
GOAL_SUCCESS = 0.9
GOAL_EXTRA_STEPS = 600


def _users_text(users: list[str]) -> str:
    return ("user " if len(users) == 1 else "users ") + ", ".join(users)


def goals(table: dict) -> dict:
    """The issue's three goals, checked on the summary: ``{name: (met, detail)}`` (``met`` ``None``: no data)."""
    summ = (table.get("summary") or {}).get("users", {})
    users = [u for u in table.get("users", {}) if u in summ]
    if not users:
        return {}
    short = [u for u in users if (summ[u]["shared"]["success"].get("mean") or 0.0) < GOAL_SUCCESS]
    noisy = [u for u in users if summ[u].get("within_noise") is False
             and summ[u]["shared"]["success"]["mean"] < summ[u]["scratch"]["success"]["mean"]]
    steps = [r["env_steps"] for rec in table.get("seeds", {}).values() for r in rec.get("shared", {}).values()]
    most = max(steps) if steps else None
    return {
        "success": (not short, "every user" if not short else "short: " + _users_text(short)),
        "within_noise": (not noisy, "every user" if not noisy else "worse than from scratch: " + _users_text(noisy)),
        "extra_user_steps": (None if most is None else most <= GOAL_EXTRA_STEPS,
                             "no extra user's run" if most is None else f"at most {most:,} per extra user's run"),
    }


def goal_lines(table: dict) -> list[str]:
    """The goals as page lines."""
    names = {"success": f"every user's shared-world success ≥ {100 * GOAL_SUCCESS:.0f} % (mean over the seeds)",
             "within_noise": "shared world within noise of (or better than) from scratch",
             "extra_user_steps": f"an extra user spends ≤ {GOAL_EXTRA_STEPS} real env steps"}
    word = {True: "**met**", False: "**not met**", None: "not measured"}
    return [f"- {names[k]}: {word[met]} ({detail})." for k, (met, detail) in goals(table).items()]


def _pct(summ: dict) -> str:
    if summ.get("mean") is None:
        return "–"
    ci = summ.get("ci95")
    return f"{pct(summ['mean'])} %" + ("" if ci is None else f" [{pct(ci[0])}, {pct(ci[1])}]")


def _steps(summ: dict) -> str:
    return "–" if summ.get("mean") is None else f"{summ['mean']:,.0f}"


def render(table: dict, analysis: str | None = None) -> str:
    """The page, from the results file alone (and the dated analysis, appended as it is)."""
    seeds = sorted(table.get("seeds", {}), key=int)
    split = rio.split_of(int(seeds[0])) if seeds else "heldout"
    label = rio.split_label(split, [int(s) for s in seeds], rio.eval_seed_for(int(seeds[0])) if seeds else None)
    name = results_name(table, RESULTS_JSON.name)  # an earlier config's page keeps its own results file
    lines = page_head(table, "One world, many users (Maze-LowDim)") + [f"Generated by `{SCRIPT}` from `docs/results/{name}`; do not edit by hand.", "",
             f"- Seeds: {label}.",
             f"- Command (the last invocation; every seed's attempt is listed below): "
             f"`{(table.get('provenance') or {}).get('command') or 'unknown'}`",
             f"- Source: {rio.provenance_text(table.get('provenance'))}.",
             f"- Budget per user: {table.get('episodes')} training rollouts, {table.get('queries_budget')} queries; "
             "success over 16 evaluation rollouts with the user's own success rule.",
             f"- Wall clock of the last invocation: {table.get('wall_clock_s', 0) / 60:.1f} min.", "",
             "| user | goal | shared world: success (95 % interval) | real env steps | from scratch: success "
             "(95 % interval) | real env steps | within noise |",
             "|---|---|---|---|---|---|---|"]
    summ = table.get("summary") or {"users": {}}
    for u, goal in table.get("users", {}).items():
        row = summ["users"].get(u)
        if row is None:
            continue
        wn = {True: "yes", False: "no", None: "–"}[row.get("within_noise")]
        lines.append(f"| {u} | ({goal[0]:g}, {goal[1]:g}) | {_pct(row['shared']['success'])} | "
                     f"{_steps(row['shared']['env_steps'])} | {_pct(row['scratch']['success'])} | "
                     f"{_steps(row['scratch']['env_steps'])} | {wn} |")
    lines += ["", "Per seed (success; real env steps):", "",
              "| seed | " + " | ".join(f"{u} {v}" for u in table.get("users", {}) for v in VARIANTS) + " |",
              "|---|" + "---|---|" * len(table.get("users", {}))]
    for s in seeds:
        rec = table["seeds"][s]
        cells = []
        for u in table.get("users", {}):
            for v in VARIANTS:
                r = rec.get(v, {}).get(u)
                cells.append("–" if r is None else f"{pct(r['success'])} %; {r['env_steps']:,}")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines += ["", "## Goals", "", *goal_lines(table), "", "## Attempts", "",
              "Every invocation on a held-out seed is logged here, finished or not.", "",
              "| seed | attempt | status | started | ended |", "|---|---|---|---|---|"]
    for a in table.get("attempts", []):
        lines.append(f"| {a['seed']} | {a['attempt']} | {a['status']} | {a.get('started', '–')} | {a.get('ended', '–')} |")
    lines += ["", f"Final line: `{final_line(table)}`", ""]
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def write_page(table: dict, results_md: Path = RESULTS_MD) -> None:
    """Writes the page of ``table``, with the analysis named after the table's results file appended
    (``benchmarks/analysis/<file>.md``: a superseded table keeps its own)."""
    results_md.write_text(render(table, analysis_for(table, RESULTS_JSON.name)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(rio.HELDOUT_SEEDS))
    p.add_argument("--users", nargs="+", default=list(USERS))
    p.add_argument("--episodes", type=int, default=18)
    p.add_argument("--out", type=Path, default=Path.home() / "runs" / "many_users")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--jobs", type=int, default=2, help="runs at once (each with --threads threads)")
    p.add_argument("--override", nargs="*", default=[], help="extra hydra overrides for every run")
    p.add_argument("--reattempt", action="store_true", help="run a held-out seed that already has results")
    p.add_argument("--no-write", action="store_true", help="print, but leave the JSON and the page as they are")
    p.add_argument("--render", action="store_true", help="only rewrite the page from the committed JSON")
    p.add_argument("--json", type=Path, default=RESULTS_JSON, help="with --render: the results file")
    p.add_argument("--page", type=Path, default=RESULTS_MD, help="with --render: the page written from it")
    args = p.parse_args()
    if args.render:
        table = json.loads(args.json.read_text())
        write_page(table, args.page)
        print(final_line(table))
        return
    split = rio.check_split(args.seeds)
    users = _users()
    unknown = [u for u in args.users if u not in users]
    if unknown:
        raise SystemExit(f"unknown users {unknown}; known: {sorted(users)}")
    old = json.loads(RESULTS_JSON.read_text()) if RESULTS_JSON.exists() and not args.no_write else {}
    attempts = old.get("attempts", [])
    if split == "heldout" and not args.reattempt:
        done = [s for s in args.seeds if str(s) in old.get("seeds", {})]
        if done:
            raise rio.Refused(f"held-out seeds {done} have results already (run once); pass --reattempt to run "
                              "them again (the attempt is logged)")
    t0 = time.perf_counter()
    prov = rio.provenance()
    seeds = {} if old.get("split") != split else dict(old.get("seeds", {}))
    numbers = {s: 1 + sum(1 for a in attempts if a["seed"] == s) for s in args.seeds}
    for s in args.seeds:
        attempts.append({"seed": s, "attempt": numbers[s], "started": rio.now(), "status": "running"})
    for s, res in run_seeds(args.seeds, args.users, args.out, numbers, args).items():
        rec = next(a for a in attempts if a["seed"] == s and a["attempt"] == numbers[s])
        rec["ended"] = rio.now()
        if "error" in res:
            rec.update(status="failed", error=res["error"])
        else:
            rec["status"] = "finished"
            seeds[str(s)] = res
    budgets = {r["queries_budget"] for rec in seeds.values() for v in VARIANTS for r in rec[v].values()}
    table = {"split": split, "episodes": args.episodes, "queries_budget": budgets.pop() if len(budgets) == 1 else sorted(budgets), "overrides": args.override,
             "users": {u: list(users[u]) for u in args.users}, "seeds": seeds, "attempts": attempts,
             "provenance": prov, "wall_clock_s": time.perf_counter() - t0, "threads": args.threads}
    table["summary"] = summary(seeds, args.users)
    if not args.no_write:
        rio.write_json(RESULTS_JSON, table)
        write_page(table)
    print(final_line(table))


if __name__ == "__main__":
    main()
