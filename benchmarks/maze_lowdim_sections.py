"""Parts of the Table I page beyond the table: the evaluation objective and success against real env steps.

Both are written from ``docs/results/maze_lowdim.json`` alone, like the rest of the page
(``benchmarks/maze_lowdim_table.py`` calls them):

* :func:`objective_section`: every row whose runs were evaluated with both planning objectives
  (``eval.compare_rnd_bonus=true``), success with and without the RND bonus per checkpoint,
  on the same starts;
* :func:`plot_env_steps`: mean success against mean real env steps (exploration or unsupervised
  steps plus training rollouts) for every row of one split, MoP-RL and PEBBLE alike, saved next to
  the page.

Examples:
    >>> runs = [{"success": {"18": 1.0}, "success_rnd_bonus": {"18": 0.5}, "eval_rnd_bonus": False,
    ...          "env_steps": {"18": 4740}}]
    >>> objective_pairs(runs)
    {'18': ([0.5], [1.0])}
    >>> curve(runs)
    [(4740, 1.0)]
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

PLOT_NAME = "maze_lowdim_env_steps.png"
ENV_STEPS = {"mop_rl": "exploration + training", "pebble": "unsupervised + training"}


_pct = rio.pct


def _spread(values: list) -> str:
    vals = sorted({int(v) for v in values if v is not None})
    if not vals:
        return "–"
    return f"{vals[0]:,}" if len(vals) == 1 else f"{vals[0]:,}–{vals[-1]:,}"


def _physics(runs: list[dict]) -> str:
    """The maze physics the runs ran on (``MazeEnv.physics_version``; records made before it existed: v1)."""
    return " / ".join(f"v{v}" for v in sorted({int(r.get("physics_version") or 1) for r in runs}))


def table_header() -> list[str]:
    return ["| method | training rollouts | queries asked | success: mean ± std | 95 % bootstrap interval | "
            "per seed | paper | real env steps | maze physics | seeds |",
            "|---|---|---|---|---|---|---|---|---|---|"]


def table_rows(method: str, row: dict, result: dict, runs: list[dict], paper: dict, stats: dict) -> list[str]:
    """Lines of one row's split (``runs``: one record per seed; ``result``: the split's record, for the
    fields runs made before a field existed lack)."""
    cks = sorted({int(c) for r in runs for c in r["success"]})
    out = []
    for ck in cks:
        have = [r for r in runs if str(ck) in r["success"]]
        vals = [r["success"][str(ck)] for r in have]
        s = rio.summarize(vals, stats["resamples"], stats["seed"])
        mean_std = f"{_pct(s['mean'])} %" if s["std"] is None else f"{_pct(s['mean'])} ± {_pct(s['std'])} %"
        ci = "– (one seed)" if s["ci95"] is None else f"[{_pct(s['ci95'][0])}, {_pct(s['ci95'][1])}] %"
        steps = [r.get("env_steps", {}).get(str(ck)) for r in have]
        if all(v is None for v in steps):
            steps = [result.get("env_steps", {}).get(str(ck))]
        queries = [r.get("queries", {}).get(str(ck)) for r in have]
        if all(q is None for q in queries):  # runs that did not record it: the config's schedule, or the budget
            per, budget = result.get("queries_per_episode"), result.get("queries_budget")
            queries_cell = (f"{min(budget, per * ck)} (schedule)" if per is not None else f"≤ {budget} (budget)")
        else:
            queries_cell = _spread(queries)
        p = paper.get(str(ck))
        label = f"{ck} (pre-training only)" if ck == 0 else str(ck)
        out.append(f"| {method} | {label} | {queries_cell} | {mean_std} | {ci} | "
                   f"{' / '.join(_pct(v) for v in vals)} | {'–' if p is None else f'{_pct(p)} %'} | "
                   f"{_spread(steps)} ({ENV_STEPS[row['kind']]}) | {_physics(have)} | "
                   f"{', '.join(str(r['seed']) for r in have)} |")
    return out




def split_runs(table: dict, method: str, split: str) -> list[dict]:
    """The row's per-seed records of ``split`` (held-out: the reported attempts)."""
    row = table["rows"].get(method) or {}
    if split == "heldout":
        return [a["result"] for a in rio.reported_attempts(row.get("heldout")).values()]
    return (row.get("tuning") or {}).get("runs", [])


def extras(table: dict, method: str, split: str, demo_method: str | None = None) -> str:
    """`` env_steps=...`` (the mean real env steps at checkpoint 18, or the row's first) and, beside a
    no-demo row, its demo row's `` demo_success_10=...`` on the same split (where it has one). The demo
    row is ``demo_method``, else the no-demo row's name with ``w/ 2 demos`` for ``w/o demos``."""
    runs = split_runs(table, method, split)
    cks = sorted({int(c) for r in runs for c in r.get("env_steps", {})})
    out = ""
    if cks:
        ck = str(18 if 18 in cks else cks[0])
        steps = [r["env_steps"][ck] for r in runs if ck in r.get("env_steps", {})]
        out += f" env_steps={statistics.mean(steps):.0f}" + ("" if ck == "18" else f" env_steps_at={ck}")
    demo_method = demo_method or method.replace("w/o demos", "w/ 2 demos")
    if demo_method != method:
        demo = [r["success"]["10"] for r in split_runs(table, demo_method, split) if "10" in r["success"]]
        if demo:
            out += f" demo_success_10={statistics.mean(demo):.3f}"
    return out


def objective_pairs(runs: list[dict]) -> dict[str, tuple[list[float], list[float]]]:
    """Per checkpoint, ``(success with the bonus, success without)`` over the runs that have both."""
    out: dict[str, tuple[list[float], list[float]]] = {}
    for r in runs:
        headline_bonus = r.get("eval_rnd_bonus", True)
        other = r.get("success_no_rnd_bonus" if headline_bonus else "success_rnd_bonus") or {}
        for ck, v in other.items():
            if ck not in r["success"]:
                continue
            with_b, without = (r["success"][ck], v) if headline_bonus else (v, r["success"][ck])
            pair = out.setdefault(ck, ([], []))
            pair[0].append(with_b)
            pair[1].append(without)
    return dict(sorted(out.items(), key=lambda kv: int(kv[0])))


def objective_section(table: dict) -> list[str]:
    """Lines of the page's "evaluation objective" section (empty when no row compared the objectives)."""
    body = []
    for m in table["rows"]:
        for split in ("heldout", "tuning"):
            runs = split_runs(table, m, split)
            pairs = objective_pairs(runs)
            if not pairs:
                continue
            seeds = ", ".join(str(r["seed"]) for r in runs if objective_pairs([r]))
            headline = {bool(r.get("eval_rnd_bonus", True)) for r in runs}
            head = "with the bonus" if headline == {True} else "without" if headline == {False} else "mixed"
            for ck, (with_b, without) in pairs.items():
                name = "held-out" if split == "heldout" else split
                body.append(f"| {m} | {name} ({seeds}) | {ck} | {_pct(statistics.mean(with_b))} % "
                            f"({' / '.join(_pct(v) for v in with_b)}) | {_pct(statistics.mean(without))} % "
                            f"({' / '.join(_pct(v) for v in without)}) | {head} |")
    if not body:
        return []
    return ["## Evaluation objective: with and without the RND bonus", "",
            "The same trained reward and dynamics, evaluated on the same starts twice: planning on reward mean + "
            "λ·RND (the training objective) and on the reward mean alone (`eval.compare_rnd_bonus=true`). "
            "Mean success over the seeds, per seed in brackets; the last column names the objective the row's "
            "table figures use (`eval.rnd_bonus`).", "",
            "| method | split (seeds) | training rollouts | with the bonus | without the bonus | table figures |",
            "|---|---|---|---|---|---|", *body, ""]


def curve(runs: list[dict]) -> list[tuple[float, float]]:
    """``[(mean real env steps, mean success)]`` per checkpoint (checkpoint 0, before training, left out)."""
    cks = sorted({int(c) for r in runs for c in r["success"] if int(c) > 0})
    out = []
    for ck in cks:
        have = [r for r in runs if str(ck) in r["success"] and str(ck) in r.get("env_steps", {})]
        if have:
            out.append((statistics.mean(r["env_steps"][str(ck)] for r in have),
                        statistics.mean(r["success"][str(ck)] for r in have)))
    return out


def plot_lines(table: dict) -> tuple[str, dict[str, list[tuple[float, float]]]]:
    """The split plotted (held-out when any row has a held-out seed, else tuning) and each row's curve."""
    split = "heldout" if any(split_runs(table, m, "heldout") for m in table["rows"]) else "tuning"
    lines = {m: curve(split_runs(table, m, split)) for m in table["rows"]}
    return split, {m: c for m, c in lines.items() if c}


def plot_env_steps(table: dict, path: Path) -> str | None:
    """Saves success against real env steps (:func:`plot_lines`); returns the split plotted, or ``None``
    when there is nothing to plot."""
    split, lines = plot_lines(table)
    if not lines:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for m, c in lines.items():
        kind = table["rows"][m]["kind"]
        ax.plot([x for x, _ in c], [100 * y for _, y in c], marker="o" if kind == "mop_rl" else "s",
                linestyle="-" if kind == "mop_rl" else "--", label=m)
    ax.set_xscale("log")
    ax.set_xlabel("real env steps (exploration or unsupervised + training; log scale)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-3, 103)
    ax.set_title(f"Maze-LowDim, {'held-out' if split == 'heldout' else split} seeds: success against real interaction")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return split


def plot_section(table: dict) -> list[str]:
    """Lines of the page's plot section (the figure itself: :func:`plot_env_steps`)."""
    split, lines = plot_lines(table)
    if not lines:
        return []
    return ["## Success against real env steps", "",
            f"Every row's mean success on the {'held-out' if split == 'heldout' else split} seeds at each checkpoint, against its mean real env steps "
            "(MoP-RL: exploration + training rollouts; PEBBLE: unsupervised + training rollouts; demonstration and "
            "evaluation steps not counted), drawn from the JSON by the page's script.", "",
            f"![success against real env steps]({PLOT_NAME})", ""]
