"""The itch and Hopper results page (``docs/results/itch_hopper.md``), rendered from its JSON alone.

:mod:`benchmarks.state_domains` runs the seeds and writes the JSON; this module turns a results
record into the page, so that ``tests/test_results_pages.py`` can regenerate the page without
running anything.
"""

from __future__ import annotations

from pathlib import Path

from benchmarks import results_io as rio
from benchmarks.superseded import page_head, results_name

ROOT = Path(__file__).resolve().parents[1]


LEVER_NOTE = ("**Levers measured against these rows** (the same seeds, budget and eval starts; a lever's runs "
              "differ from the page's only in the config keys listed, read from the runs' saved configs):")


def lever_table(levers: list[dict], columns: list[str], cells) -> list[str]:
    """One row per lever: its name, config difference and seeds, then ``cells(lever)`` under ``columns``."""
    lines = [LEVER_NOTE, "", "| lever | config difference | seeds | " + " | ".join(columns) + " |",
             "|---|---|---|" + "---|" * len(columns)]
    for lv in levers:
        diff = " ".join(f"`{k}={v}`" for k, v in lv["difference"].items()) or "none"
        lines.append(f"| {lv['name']} | {diff} | {', '.join(str(x['seed']) for x in lv['seeds'])} | "
                     + " | ".join(cells(lv)) + " |")
    return lines


def lever_lines(it: dict) -> list[str]:
    """The levers' table (``it["levers"]``), scored against the task ceiling where the page has one."""
    if not it.get("levers"):
        return []
    ceil = it.get("ceiling")

    def task(x: float, r: float) -> str:
        return f"{(x - r) / (ceil['return'] - r):.3f}" if ceil else "–"

    lines = lever_table(
        it["levers"], ["ours", "ours (page, same seeds)", "oracle", "oracle (page, same seeds)",
                       "seeds where ours beat the page's", "ours / ceiling", "oracle / ceiling"],
        lambda lv: [f"{lv['ours_mean']:.2f}", f"{lv['default_ours_mean']:.2f}", f"{lv['oracle_mean']:.2f}",
                    f"{lv['default_oracle_mean']:.2f}", f"{lv['seeds_better']} of {len(lv['seeds'])}",
                    task(lv["ours_mean"], lv["random_mean"]), task(lv["oracle_mean"], lv["random_mean"])])
    lines += ["", "Per seed, ours / oracle with each lever: " + "; ".join(
        f"{lv['name']}: " + ", ".join(f"{x['seed']}: {x['ours']:.2f} / {x['oracle']:.2f}" for x in lv["seeds"])
        for lv in it["levers"]) + ".", ""]
    return lines


def interval(summary: dict, nd: int = 3) -> str:
    """``mean (95 % interval lo–hi, std s)`` of a :func:`benchmarks.results_io.summarize` record."""
    if summary.get("ci95") is None:
        return f"{summary['mean']:.{nd}f}"
    lo, hi = summary["ci95"]
    return f"{summary['mean']:.{nd}f} (95 % interval {lo:.{nd}f}–{hi:.{nd}f}, std {summary['std']:.{nd}f})"


def hopper_lever_lines(hp: dict) -> list[str]:
    """The Hopper levers' table (``hp["levers"]``): backflip rates against the page's on the same seeds."""
    if not hp.get("levers"):
        return []

    def rate(lv: dict, key: str) -> str:
        return f"{lv[key]:.3f}" if key in lv else "–"

    return [*lever_table(
        hp["levers"], ["backflip rate", "backflip rate (page, same seeds)", "oracle's rate",
                       "oracle's rate (page, same seeds)", "seeds where the rate beat the page's"],
        lambda lv: [rate(lv, "backflip_rate_mean"), rate(lv, "default_backflip_rate_mean"), rate(lv, "oracle_rate_mean"),
                    rate(lv, "default_oracle_rate_mean"), f"{lv['seeds_better']} of {len(lv['seeds'])}"]), ""]


#: what each run folder prefix holds, as the attempts table names it
ROW_KIND = {"itch_seed": "itch", "itch_pebble_seed": "itch PEBBLE", "hopper_seed": "Hopper"}


def attempt_lines(attempts: list[dict] | None) -> list[str]:
    """The held-out attempts table (``res["attempts"]``, from :mod:`benchmarks.state_domains_runs`)."""
    if not attempts:
        return []
    lines = ["", "## Held-out attempts", "",
             "Every run of a held-out seed, in the order made; *reported*: the seed's first finished attempt, "
             "the one in the tables above. *collect*: a run made before its folder kept a log, registered from "
             "the folder (start and wall clock read from it, no command).", "",
             "| rows | runs | seed | attempt | status | reported | started | wall clock | commit | config hash | "
             "logged by | run folder |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for a in attempts:
        wall = "–" if a.get("wall_clock_s") is None else f"{a['wall_clock_s']:.0f} s"
        commit = f"`{a['commit'][:10]}`" + (" (dirty)" if a.get("dirty") else "") if a.get("commit") else "–"
        lines.append(f"| {a['row']} | {ROW_KIND.get(a['prefix'], a['prefix'])} | {a['seed']} | {a['attempt']} | "
                     f"{a['status']} | {'yes' if a['reported'] else 'no'} | {a.get('started') or '–'} | {wall} | "
                     f"{commit} | {a.get('config_hash') or '–'} | {a.get('logged_by')} | `{a['run_dir']}` |")
    return lines


def analysis_path(page: Path) -> Path:
    """The dated hand-written analysis appended to ``page``: ``benchmarks/analysis/<page stem>.md``."""
    return ROOT / "benchmarks" / "analysis" / f"{page.stem}.md"


def write_md(res: dict, path: Path) -> None:
    """Writes :func:`render` of ``res`` (as loaded from the page's JSON) to ``path``, with the analysis
    named after the page (:func:`analysis_path`; a superseded page keeps its own), if there is one."""
    analysis = analysis_path(path)
    path.write_text(render(res, analysis.read_text() if analysis.exists() else None))


def render(res: dict, analysis: str | None = None) -> str:
    """The itch and Hopper page, from its results JSON alone (the dated ``analysis`` appended as it is)."""
    it, hp = res["itch"], res["hopper"]
    prov = res.get("provenance")
    paper = res.get("paper", {})
    itch_seeds = [s["seed"] for s in it["seeds"]]
    hop_seeds = [h["seed"] for h in hp["seeds"]]
    eval_seed = res.get("eval_seed")
    def split_name(seeds: list[int]) -> str:
        splits = {rio.split_of(s) for s in seeds}
        return "held-out" if splits == {"heldout"} else "tuning" if splits == {"tuning"} else "mixed"

    split = split_name(itch_seeds + hop_seeds)
    if split == "mixed":  # e.g. held-out itch rows beside the kept (tuning) Hopper rows
        split = f"itch {split_name(itch_seeds)}, Hopper {split_name(hop_seeds)}"
    lines = [
        *page_head(res, "Itch scratching and Hopper backflip"
                   + (" on held-out seeds" if all(rio.split_of(s) == "heldout" for s in itch_seeds) else "")),
        f"Written by `benchmarks/state_domains.py` on {res['date']} ({res['wall_clock_min']:.1f} min) into "
        f"`{results_name(res, 'itch_hopper.json')}`, committed beside this page; every figure below is in that file. "
        "Command:",
        "",
        f"```bash\n{res['command']}\n```",
        "",
        f"Provenance: {rio.provenance_text(prov)}.",
        "",
        f"**Seeds: {split}.** Itch seeds {', '.join(map(str, itch_seeds))}, Hopper seeds "
        f"{', '.join(map(str, hop_seeds))}; evaluation starts from "
        + ("`eval.seed` (not recorded in this file)" if eval_seed is None else f"`eval.seed={eval_seed}`")
        + (". The itch and Hopper defaults were tuned on these seeds, so nothing here is held out "
           "(`docs/benchmarks.md`, \"Seeds: tuning and held-out\")." if split == "tuning" else
           " for the itch rows. The Hopper rows are tuning seeds from their own eval starts, so only the itch rows "
           "are held out." if split.startswith("itch held-out") else "."),
        "",
        "**Budget: reduced, not the paper's.** " + res["budget_note"],
        "",
        "## Itch: average true return per episode",
        "",
        f"{it['episodes']} training rollouts, {it['queries']} queries, {len(it['seeds'])} seeds, "
        f"{it['eval_rollouts']} eval rollouts of {it['horizon']} steps per seed on the true env.",
        "",
    ]
    ceil = it.get("ceiling")
    if ceil:
        lines += [
            "| seed | random actions | MoP-RL (ours) | oracle (CEM + true reward on the learned model) | normalised "
            "(ours / oracle) | ours / ceiling | oracle / ceiling |",
            "|---|---|---|---|---|---|---|",
        ]

        def task(x: float, r: float) -> float:
            return (x - r) / (ceil["return"] - r)

        for s in it["seeds"]:
            lines.append(f"| {s['seed']} | {s['random']:.2f} | {s['ours']:.2f} | {s['oracle']:.2f} | {s['normalized']:.3f} "
                         f"| {task(s['ours'], s['random']):.3f} | {task(s['oracle'], s['random']):.3f} |")
        lines += [
            f"| **mean** | {it['random_mean']:.2f} | {it['ours_mean']:.2f} ± {it['ours_std']:.2f} | "
            f"{it['oracle_mean']:.2f} | {it['normalized']:.3f} | **{it['task_normalized']:.3f}** | "
            f"**{it['oracle_task_normalized']:.3f}** |",
            "",
            f"**Against the task** (the headline): the ceiling is {ceil['return']:.2f}, the better of the scripted "
            f"controller ({ceil['scripted']:.2f}) and CEM with the true reward on the true simulator "
            f"({ceil['sim_cem']:.2f}) on the same eval starts ([itch_ceiling.md](itch_ceiling.md)). Ours reaches "
            f"{it['task_normalized']:.3f} of its gain over random actions and the oracle {it['oracle_task_normalized']:.3f} "
            "(goals: 0.7 and 0.8).",
            "",
        ]
        if it.get("task_summary"):
            lines += ["Over seeds (each seed's own random actions against the ceiling): ours "
                      f"{interval(it['task_summary'])}, the oracle {interval(it['oracle_task_summary'])}.", ""]
    else:
        lines += [
            "| seed | random actions | MoP-RL (ours) | oracle (CEM + true reward on the learned model) | normalised |",
            "|---|---|---|---|---|",
        ]
        for s in it["seeds"]:
            lines.append(f"| {s['seed']} | {s['random']:.2f} | {s['ours']:.2f} | {s['oracle']:.2f} | {s['normalized']:.3f} |")
        lines += [
            f"| **mean** | {it['random_mean']:.2f} | {it['ours_mean']:.2f} ± {it['ours_std']:.2f} | "
            f"{it['oracle_mean']:.2f} | **{it['normalized']:.3f}** |",
            "",
        ]
    if it.get("pebble"):
        pb = it["pebble"]
        lines += [
            f"**PEBBLE** ({pb['rollouts']} training rollouts after {pb['unsup']} unsupervised ones, "
            f"{pb['queries']} queries, the same eval starts), seeds {', '.join(str(r['seed']) for r in pb['seeds'])}:",
            "",
            "| seed | PEBBLE return | real env steps | normalised (with that seed's random and oracle) |",
            "|---|---|---|---|",
            *[f"| {r['seed']} | {r['pebble']:.2f} | {r['env_steps']} | {r['normalized']:.3f} |" for r in pb["seeds"]],
            f"| **mean** | {pb['mean']:.2f} ± {pb['std']:.2f} | | **{pb['normalized']:.3f}** |",
            "",
            f"MoP-RL used {it['env_steps']} real env steps per seed (exploration + training).",
            "",
        ]
    lines += lever_lines(it)
    if it.get("reference"):
        ref = it["reference"]

        def share(mean: float) -> float:  # of the ceiling's gain over random actions, in %
            return 100 * (mean - it["random_mean"]) / (ref["return"] - it["random_mean"])

        lines += [
            f"**Task ceiling**: the scripted reference controller (`moprl.envs.ItchReachController`, which reads "
            f"the true state) returns {ref['return']:.2f} on the same eval starts and earns the scratch bonus on "
            f"{100 * ref['scratch_fraction']:.0f} % of the steps. The oracle reaches "
            f"{share(it['oracle_mean']):.0f} % of its gain over random actions, and ours {share(it['ours_mean']):.0f} %.",
            "",
        ]
    refit = [s for s in it["seeds"] if "oracle_exploration_model" in s]
    if refit:  # train.dynamics_update_every > 0: the oracle column plans on the refit models
        lines += [
            "The dynamics was refit online (`train.dynamics_update_every`), so the oracle column plans on each "
            "run's final model. The oracle on the exploration fit, per seed: "
            + ", ".join(f"{s['seed']}: {s['oracle_exploration_model']:.2f}" for s in refit) + ".",
            "",
        ]
    lines += [
        "The normalised score is (ours − random) / (oracle − random) of the seed means; ± is the population",
        "standard deviation over seeds. Returns sum the",
        "per-step reward `-|d| - 0.01|a| + 10·[|d| < 0.025 and 0 < f < 10 N]` over the episode; our MuJoCo",
        "task is not the authors' pybullet one, so the paper's "
        + (f"{paper['itch_return']:g}".replace("-", "−") if "itch_return" in paper else "return")
        + " is not comparable in absolute terms.",
        "",
        "## Hopper: backflip rate",
        "",
        *([f"Not rerun with the itch rows: the Hopper rows below are those of the committed run of "
           f"{hp['kept_from']['date']} ({rio.provenance_text(hp['kept_from'].get('provenance'))}), command "
           f"`{hp['kept_from']['command']}`.", ""] if hp.get("kept_from") else []),
        f"{hp['episodes']} training rollouts, {hp['queries']} queries, {len(hp['seeds'])} seed(s), "
        f"{hp['eval_rollouts']} eval episodes per seed on the true env: backflip rate "
        f"**{hp['backflip_rate']:.3f}** (mean over seeds)"
        + (f", the oracle (CEM + true reward on the same learned models) **{hp['oracle_rate']:.3f}**"
           if "oracle_rate" in hp else "") + " (goals: 0.8, and 0.9 for the oracle).",
        "",
        *([f"Over seeds: backflip rate {interval(hp['rate_summary'])}"
           + (f", the oracle {interval(hp['oracle_rate_summary'])}" if "oracle_rate_summary" in hp else "") + ".", ""]
          if "rate_summary" in hp else []),
        *(["| seed | backflip rate | oracle's backflip rate | mean true return |", "|---|---|---|---|",
           *[f"| {h['seed']} | {h['backflip_rate']:.3f} | {h['oracle_rate']:.3f} | {h['return']:.2f} |"
             for h in hp["seeds"]]]
          if all(h.get("oracle_rate") is not None for h in hp["seeds"]) else
          ["| seed | backflip rate | mean true return |", "|---|---|---|",
           *[f"| {h['seed']} | {h['backflip_rate']:.3f} | {h['return']:.2f} |" for h in hp["seeds"]]]),
        "",
        *hopper_lever_lines(hp),
        f"Rendered episode of seed {hp['video']['seed']} (the seed with the highest backflip rate; "
        f"{hp['video']['rotations']} full backward rotation(s)):",
        "",
        f"![Hopper episode](../{Path(hp['video']['video']).relative_to('docs')})"
        if hp["video"]["video"].startswith("docs/") else f"Video: `{hp['video']['video']}`",
        "",
        "## Exploration coverage: RND-SAC against random actions",
        "",
        "The RND-SAC rows are the exploration data of the first seed's run; the random rows are the same",
        "number of uniform-action trajectories. One grid spans both data sets (10 bins per dimension).",
        "The time of a row from a run made before the recipe logged `time/exploration_s` is shown as `–`.",
        "",
        "| domain | explorer | trajectories | occupied cells | per-dim std | per-dim 1–99 % range | extra | time (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for dom in ("itch", "hopper"):
        cov = res["coverage"][dom]
        for name in ("random", "rnd_sac"):
            c = cov[name]
            extra = ", ".join(f"{k}={c[k]}" for k in ("contact_fraction", "max_rotations") if k in c)
            lines.append(f"| {dom} | {name} | {cov['trajectories']} | {c['cells']} | {c['std']} | "
                         f"{c['range_1_99']} | {extra} | {'–' if c['seconds'] is None else c['seconds']} |")
    lines += attempt_lines(res.get("attempts"))
    lines += ["", f"Final line: `{res['final_line']}`", ""]
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text
