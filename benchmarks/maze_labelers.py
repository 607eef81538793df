"""MoP-RL on Maze-LowDim with B-Pref's imperfect teachers, each beside the perfect labeler (issue #23, goal 4).

Every teacher is the recipe's synthetic labeler (``moprl_recipes/conf/labeler/synthetic.yaml``,
:class:`moprl.preferences.labelers.SyntheticLabeler`) with one override:

* ``perfect``: none;
* ``mistake``: ``labeler.eps_mistake=0.1`` (10 % of the answers flipped);
* ``boltzmann``: ``labeler.beta=B``, with ``B`` calibrated so that the teacher agrees with the perfect one
  on 80 % of a finished run's pairs (``mean_i σ(B |ΔR_i|) = 0.8``, solved by bisection);
* ``myopic``: ``labeler.gamma=0.9``;
* ``skip``: ``labeler.threshold=T`` (``labeler.mode=skip``, the paper's threshold), with ``T`` the 10th
  percentile of the same pairs' ``|ΔR|``, so that about 10 % of the queries go unanswered.

The calibration (``--calibrate RUN_DIR``) reads the perceived returns ``R1, R2`` of every pair the
synthetic labeler was asked in a finished tuning-seed run (its ``preferences/`` joined with its
``audit/``) and writes ``B``, ``T``, the number of pairs, the agreement and the skipped share they
give into the results file's ``calibration`` record; the runs read them from there.

Everything else is the Table I machinery (``benchmarks/maze_lowdim_table.py``, ``benchmarks/results_io.py``):
the recipe's config per seed (:func:`maze_lowdim_table.compose_mop_rl`), the seed split, held-out seeds
run once each with every attempt logged, ``--collect`` for seeds run in parallel processes, and the page
``docs/results/maze_labelers.md`` rendered from ``docs/results/maze_labelers.json`` alone with the dated
analysis ``benchmarks/analysis/maze_labelers.md`` appended. Run folders: ``OUT/<teacher>/seed<k>``.

Usage:
    python benchmarks/maze_labelers.py --teachers perfect --seeds 0      # a tuning run to calibrate on
    python benchmarks/maze_labelers.py --calibrate ~/runs/labelers/perfect/seed0
    python benchmarks/maze_labelers.py --seeds 100   # every teacher on seed 100; one process per seed, the
                                                     # same --override list (the frozen config) in each
    python benchmarks/maze_labelers.py --seeds 100 101 102 --collect
    python benchmarks/maze_labelers.py --render

Final lines (mean over the split's seeds): ``perfect_success_18=… perfect_success_30=…``, one
``noisy_<teacher>_success_18=… noisy_<teacher>_success_30=…`` per other teacher, and
``max_gap_18=… worst_18=… max_gap_30=… worst_30=…`` (the perfect labeler's success minus the worst
teacher's, in points).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import maze_lowdim_table as tbl  # noqa: E402
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.maze_lowdim_sections import _pct, _spread  # noqa: E402
from benchmarks.superseded import analysis_for, page_head, results_name  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "maze_labelers.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_labelers.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_labelers.md"
SCRIPT = "benchmarks/maze_labelers.py"
TEACHERS = ("perfect", "mistake", "boltzmann", "myopic", "skip")
#: the teachers whose override needs no calibration
FIXED = {"perfect": [], "mistake": ["labeler.eps_mistake=0.1"], "myopic": ["labeler.gamma=0.9"]}
TARGET_AGREEMENT = 0.8
SKIP_QUANTILE = 0.1
DEFAULT_SEEDS = [100, 101, 102]
DEFAULT_CHECKPOINTS = [18, 30]
DEFAULT_OUT = Path.home() / "runs" / "labelers"


def empty_table() -> dict:
    """A results file with no runs: the task, the teachers, the split and the statistics."""
    return {
        "schema": 1,
        "about": {"task": "Maze-LowDim, MoP-RL (w/o demos) with imperfect teachers (B-Pref)", "eval_rollouts": 16,
                  "success": "the final state's RMS distance to the goal is below 0.05",
                  "teachers": {"perfect": "no override", "mistake": "labeler.eps_mistake=0.1",
                               "boltzmann": f"labeler.beta=B, B solves mean σ(B |ΔR|) = {TARGET_AGREEMENT}",
                               "myopic": "labeler.gamma=0.9",
                               "skip": f"labeler.threshold=T (mode skip), T the {SKIP_QUANTILE:.0%} quantile of |ΔR|"},
                  "goal": "within 10 points of the perfect labeler at 30 training rollouts"},
        "split": rio.SPLIT_RECORD,
        "stats": rio.STATS_RECORD,
        "calibration": None,
        "rows": {},
    }


# ------------------------------------------------------------------------------------------- calibration


def agreement(beta: float, diffs: np.ndarray) -> float:
    """A Boltzmann teacher's expected agreement with the perfect one, ``mean_i σ(β |ΔR_i|)``.

    Examples:
        >>> agreement(0.0, np.array([1.0, 2.0]))
        0.5
    """
    return float(np.mean(1.0 / (1.0 + np.exp(-beta * np.abs(diffs)))))


def solve_beta(diffs: np.ndarray, target: float = TARGET_AGREEMENT, iterations: int = 200) -> float:
    """The ``β`` at which :func:`agreement` is ``target`` (bisection; agreement rises with ``β``).

    Raises:
        ValueError: no pairs, or ``target`` out of reach (``β → ∞`` agrees on every pair with ``ΔR ≠ 0``
            and flips a coin on the others).
    """
    diffs = np.abs(np.asarray(diffs, dtype=np.float64))
    if diffs.size == 0:
        raise ValueError("no pairs to calibrate on")
    ceiling = 0.5 + 0.5 * float(np.mean(diffs > 0))
    if not 0.5 < target < ceiling:
        raise ValueError(f"agreement {target} is out of reach: any β gives between 0.5 and {ceiling:.3f} on these "
                         f"{diffs.size} pairs")
    lo, hi = 0.0, 1.0 / max(float(np.median(diffs[diffs > 0])), 1e-12)
    while agreement(hi, diffs) < target:
        lo, hi = hi, 2 * hi
    for _ in range(iterations):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if agreement(mid, diffs) < target else (lo, mid)
    return (lo + hi) / 2


def skip_threshold(diffs: np.ndarray, quantile: float = SKIP_QUANTILE) -> float:
    """The ``quantile`` of ``|ΔR|``: a skip teacher with this threshold leaves about that share unanswered."""
    diffs = np.abs(np.asarray(diffs, dtype=np.float64))
    if diffs.size == 0:
        raise ValueError("no pairs to calibrate on")
    return float(np.quantile(diffs, quantile))


def skipped_fraction(threshold: float, diffs: np.ndarray) -> float:
    """The share of pairs a skip teacher leaves unanswered (``|ΔR| < threshold``, as the labeler decides)."""
    return float(np.mean(np.abs(np.asarray(diffs)) < threshold))


def pair_differences(run_dir: Path) -> np.ndarray:
    """``|R1 − R2|`` of the perceived returns of every pair the synthetic labeler was asked in ``run_dir``."""
    from moprl import keys
    from moprl.preferences.audit import AuditLog
    from moprl.preferences.dataset import PreferenceDataset

    run_dir = Path(run_dir)
    for sub in ("preferences", "audit"):
        if not (run_dir / sub).is_dir():
            raise rio.Refused(f"{run_dir} has no {sub}/ folder: pass a finished MoP-RL run folder")
    pairs = PreferenceDataset(run_dir / "preferences").as_tensordict(sources=["synthetic"])
    if pairs.batch_size[0] == 0:
        raise rio.Refused(f"{run_dir} holds no pair answered by the synthetic labeler")
    perceived = AuditLog(run_dir / "audit").align(pairs).get(keys.PERCEIVED_RETURN).double().numpy()
    diffs = np.abs(perceived[:, 0] - perceived[:, 1])
    return diffs[np.isfinite(diffs)]


def calibrate(run_dir: Path) -> dict:
    """The calibration record of ``run_dir`` (a finished run of a tuning seed, best the perfect labeler's)."""
    res = rio.read_results(run_dir)
    if rio.split_of(int(res["seed"])) == "heldout":
        raise rio.Refused(f"{run_dir} is a run of held-out seed {res['seed']}: calibrate on a tuning seed")
    diffs = pair_differences(run_dir)
    beta, threshold = float(f"{solve_beta(diffs):.6g}"), float(f"{skip_threshold(diffs):.6g}")
    return {"run_dir": str(Path(run_dir).absolute()), "seed": int(res["seed"]),
            "run_labeler": (res.get("config") or {}).get("labeler"), "num_pairs": int(diffs.size),
            "abs_diff_quantiles": {q: float(np.quantile(diffs, float(q))) for q in ("0.1", "0.5", "0.9")},
            "target_agreement": TARGET_AGREEMENT, "beta": beta, "agreement": agreement(beta, diffs),
            "skip_quantile": SKIP_QUANTILE, "threshold": threshold,
            "skipped_fraction": skipped_fraction(threshold, diffs), "provenance": rio.provenance()}


def store_calibration(rec: dict, results_json: Path = RESULTS_JSON) -> dict:
    """Writes ``rec`` as the results file's calibration; refused once a calibrated teacher has a held-out attempt."""
    with rio.locked_json(results_json, empty_table()) as table:
        used = [t for t in ("boltzmann", "skip") if ((table["rows"].get(t) or {}).get("heldout") or {}).get("attempts")]
        if used:
            raise rio.Refused(f"held-out attempts of {used} ran with the calibration in {results_json}; a new one "
                              "would change their frozen config (use another results file)")
        table["calibration"] = rec
    return rec


def teacher_overrides(teacher: str, calibration: dict | None) -> list[str]:
    """The labeler overrides of ``teacher`` (the calibrated ones read from ``calibration``).

    Raises:
        Refused: an unknown teacher, or ``boltzmann``/``skip`` before a calibration.
    """
    if teacher in FIXED:
        return list(FIXED[teacher])
    if teacher not in TEACHERS:
        raise rio.Refused(f"unknown teacher {teacher!r}; known: {', '.join(TEACHERS)}")
    if not calibration:
        raise rio.Refused(f"teacher {teacher!r} needs the calibration first: python {SCRIPT} --calibrate RUN_DIR "
                          "(a finished tuning-seed run folder of the perfect labeler)")
    if teacher == "boltzmann":
        return [f"labeler.beta={calibration['beta']}"]
    return ["labeler.mode=skip", f"labeler.threshold={calibration['threshold']}"]


# ------------------------------------------------------------------------------------------- records


def run_record(res: dict, run_dir: Path) -> dict:
    """Table I's per-seed record, plus the labels received and the share of queries skipped at each evaluation."""
    rec = tbl.run_record(res, run_dir)
    hist = {str(int(h["episode"])): h for h in res["history"] if "eval/success_rate" in h}
    rec["labels"] = {e: int(h["budget/labels_received"]) for e, h in hist.items() if "budget/labels_received" in h}
    rec["skipped_fraction"] = {e: (rec["queries"][e] - n) / rec["queries"][e] for e, n in rec["labels"].items()
                               if rec["queries"].get(e)}
    rec["labeler"] = (res.get("config") or {}).get("labeler")
    return rec


# ------------------------------------------------------------------------------------------- the page


def _cell(values: Sequence[float | None], fmt) -> str:
    have = [v for v in values if v is not None]
    return "–" if not have else " / ".join(fmt(v) for v in have)


def table_lines(rows: dict, runs_of, stats: dict) -> list[str]:
    """One line per teacher and checkpoint (``runs_of(row) -> per-seed records``, empty rows left out)."""
    lines = ["| teacher | training rollouts | success: mean ± std | 95 % bootstrap interval | per seed | "
             "vs perfect (points) | queries asked | labels received | skipped share | seeds |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    perfect = {}
    for teacher in [t for t in TEACHERS if t in rows] + [t for t in rows if t not in TEACHERS]:
        runs = runs_of(rows[teacher])
        for ck in sorted({int(c) for r in runs for c in r["success"]}):
            have = [r for r in runs if str(ck) in r["success"]]
            vals = [r["success"][str(ck)] for r in have]
            s = rio.summarize(vals, stats["resamples"], stats["seed"])
            if teacher == "perfect":
                perfect[ck] = s["mean"]
            mean_std = f"{_pct(s['mean'])}" + ("" if s["std"] is None else f" ± {_pct(s['std'])}") + " %"
            ci = "– (one seed)" if s["ci95"] is None else f"[{_pct(s['ci95'][0])}, {_pct(s['ci95'][1])}] %"
            gap = "–" if teacher == "perfect" or ck not in perfect else _pct(s["mean"] - perfect[ck])
            lines.append(
                f"| {teacher} | {ck} | {mean_std} | {ci} | {' / '.join(_pct(v) for v in vals)} | {gap} | "
                f"{_spread([r.get('queries', {}).get(str(ck)) for r in have])} | "
                f"{_cell([r.get('labels', {}).get(str(ck)) for r in have], str)} | "
                f"{_cell([r.get('skipped_fraction', {}).get(str(ck)) for r in have], lambda v: _pct(v) + ' %')} | "
                f"{', '.join(str(r['seed']) for r in have)} |")
    return lines


def frozen_text(frozen: dict[str, dict]) -> str:
    """The held-out rows' frozen configs: the overrides every teacher shares once, then each teacher's own."""
    def code(overrides: list[str]) -> str:
        return ", ".join(f"`{o}`" for o in overrides)

    first = next(iter(frozen.values()))
    shared = [o for o in first.get("overrides", []) if all(o in f.get("overrides", []) for f in frozen.values())]
    own = "; ".join(f"{t}: {code([o for o in f.get('overrides', []) if o not in shared]) or 'nothing'}"
                    for t, f in frozen.items())
    return (f"Frozen configs: checkpoints {sorted({c for f in frozen.values() for c in f.get('checkpoints', [])})}, "
            f"the overrides all teachers share {code(shared) or 'none (recipe defaults)'}; each teacher adds {own}.")


def render(table: dict, analysis: str | None = None) -> str:
    """The page, from the results file alone (and the dated analysis, appended as it is)."""
    about, split, stats, cal, rows = table["about"], table["split"], table["stats"], table["calibration"], table["rows"]
    name = results_name(table, RESULTS_JSON.name)  # an earlier config's page keeps its own results file
    lines = page_head(table, "Maze-LowDim: imperfect labelers") + [
        f"Written by `{SCRIPT}` from [`{name}`]({name}), committed beside this page: every "
        f"figure below is in that file. Task: {about['task']}. Success is the share of {about['eval_rollouts']} "
        f"evaluation rollouts on the true MuJoCo env in which {about['success']}. Goal: {about['goal']}. "
        "A seed's teachers share its world (the random exploration and the dynamics fit, made by the first run "
        "of the seed): its runs start from the same data and dynamics model and differ through their teacher's labels.",
        "",
        "**Teachers** (the synthetic labeler's overrides): "
        + "; ".join(f"`{t}`: {d}" for t, d in about["teachers"].items()) + ".",
        "",
        f"**Seeds.** Held-out seeds {', '.join(map(str, split['heldout']['seeds']))} are evaluated from "
        f"`eval.seed={split['heldout']['eval_seed']}`, each run once per teacher with the frozen config, every "
        f"attempt logged; tuning seeds are evaluated from `eval.seed={split['tuning']['eval_seed']}`. "
        f"**Statistics over seeds:** mean ± {stats['std']}, and the {stats['interval']} "
        f"({stats['resamples']:,} resamples, generator seed {stats['seed']}).",
        "",
        "## Calibration",
        "",
    ]
    if not cal:
        lines += ["Not calibrated yet (`--calibrate RUN_DIR`): the boltzmann and skip teachers have not run.", ""]
    else:
        q = cal["abs_diff_quantiles"]
        lines += [f"From the {cal['num_pairs']} pairs asked in `{cal['run_dir']}` (seed {cal['seed']}): "
                  f"|ΔR| quantiles 10 / 50 / 90 % = {q['0.1']:.4g} / {q['0.5']:.4g} / {q['0.9']:.4g}. "
                  f"`labeler.beta={cal['beta']}` gives {_pct(cal['agreement'])} % expected agreement with the "
                  f"perfect labeler on them (target {_pct(cal['target_agreement'])} %); "
                  f"`labeler.threshold={cal['threshold']}` skips {_pct(cal['skipped_fraction'])} % of them. "
                  f"{rio.provenance_text(cal.get('provenance'))}.", ""]
    lines += ["## Held-out seeds (frozen config)", ""]
    held = {t: r for t, r in rows.items() if rio.reported_attempts(r.get("heldout"))}
    if held:
        lines += table_lines(held, lambda r: [a["result"] for a in rio.reported_attempts(r["heldout"]).values()],
                             stats)
    else:
        lines.append("No held-out seed has finished yet.")
    lines.append("")
    attempts = [(t, a) for t, r in rows.items() for a in (r.get("heldout") or {}).get("attempts", [])]
    if attempts:
        lines += ["### Held-out attempts", "", "Every attempt, in the order made; the table above reports each "
                  "seed's first finished one.", "",
                  "| teacher | seed | attempt | status | started | wall clock | commit | config hash | run folder |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for t, a in attempts:
            commit = "unknown" if not a.get("commit") else f"`{a['commit'][:10]}`" + (" (dirty)" if a.get("dirty") else "")
            status = a["status"] + (f" ({a['error']})" if a.get("error") else "")
            lines.append(f"| {t} | {a['seed']} | {a['attempt']} | {status} | {a.get('started') or 'unknown'} | "
                         f"{tbl._duration(a.get('wall_clock_s'))} | {commit} | {a.get('config_hash') or 'unknown'} | "
                         f"`{a['run_dir']}` |")
        lines += ["", frozen_text({t: rows[t]["heldout"].get("frozen") or {} for t, _ in attempts}), "",
                  "Commands (each ran the attempts named), with the provenance of their first attempt:", ""]
        commands: dict[str, list[tuple[str, dict]]] = {}
        for t, a in attempts:
            commands.setdefault(a.get("command") or "unknown", []).append((t, a))
        for cmd, group in commands.items():
            names = ", ".join(f"{t} seed {a['seed']} attempt {a['attempt']}" for t, a in group)
            lines.append(f"- `{cmd}` ({names}): {rio.provenance_text({**group[0][1], 'date': group[0][1].get('started')})}.")
        lines.append("")
    tuned = {t: r for t, r in rows.items() if r.get("tuning")}
    if tuned:
        lines += ["## Tuning seeds (not held out)", ""]
        lines += table_lines(tuned, lambda r: r["tuning"]["runs"], stats)
        lines += ["", "Provenance:", ""]
        for t, r in tuned.items():
            tu = r["tuning"]
            lines.append(f"- **{t}** ({tu['label']}): `{tu['command']}`; {rio.provenance_text(tu.get('provenance'))}; "
                         f"wall clock per seed {tbl._duration(tu.get('wall_clock_s_per_seed'))}. "
                         f"Settings: {tu['settings']}")
        lines.append("")
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def write_page(table: dict, results_md: Path = RESULTS_MD) -> None:
    """Writes the page of ``table`` to ``results_md``, with the analysis named after the table's results file
    appended (``benchmarks/analysis/<file>.md``: a superseded table keeps its own)."""
    results_md.write_text(render(table, analysis_for(table, RESULTS_JSON.name)))


# ------------------------------------------------------------------------------------------- running


def final_lines(table: dict, split: str, teachers: Sequence[str]) -> list[str]:
    """The figures lines: ``perfect_success_…``, ``noisy_<teacher>_success_…`` and ``max_gap_30``."""
    out, means = [], {}
    for t in teachers:
        if t not in table["rows"] or not table["rows"][t].get(split):
            continue
        m, seeds = tbl.split_means(table, t, split)
        if not seeds:
            continue
        means[t] = m
        name = "perfect" if t == "perfect" else f"noisy_{t}"
        out.append(" ".join(f"{name}_success_{c}={v:.3f}" for c, v in m.items())
                   + f" split={split} seeds={','.join(map(str, seeds))}")
    gaps = []
    for c in means.get("perfect", {}):
        noisy = {t: m[c] for t, m in means.items() if t != "perfect" and c in m}
        if noisy:
            worst = min(noisy, key=noisy.get)
            gaps.append(f"max_gap_{c}={100 * (means['perfect'][c] - noisy[worst]):.1f} worst_{c}={worst}")
    if gaps:  # in points: the perfect labeler's success minus the worst teacher's
        out.append(" ".join(gaps) + f" split={split}")
    return out


def frozen_of(teacher: str, checkpoints: list[int], overrides: list[str], calibration: dict | None) -> dict:
    return {"script": SCRIPT, "teacher": teacher, "checkpoints": checkpoints,
            "overrides": [*overrides, *teacher_overrides(teacher, calibration)]}


def run_teachers(teachers: Sequence[str], seeds: Sequence[int], checkpoints: list[int], overrides: list[str],
                 out: Path, results_json: Path = RESULTS_JSON, results_md: Path | None = RESULTS_MD,
                 reattempt: bool = False, notes: str | None = None) -> dict:
    """Runs each teacher on each seed (seed by seed, so that a seed's teachers share its world) and records them.

    Returns:
        The results file as written.
    """
    split = rio.check_split(seeds)
    bad = [o for o in overrides if o.lstrip("+~").startswith("labeler.")]
    if bad:
        raise rio.Refused(f"overrides {bad}: the labeler is what the teachers change; pass the rest of the config")
    with rio.locked_json(results_json, empty_table()) as table:
        frozen = {t: frozen_of(t, checkpoints, overrides, table["calibration"]) for t in teachers}
    write = None if results_md is None else (lambda tb: write_page(tb, results_md))
    records: dict[str, list[dict]] = {t: [] for t in teachers}
    prov, t0 = rio.provenance(), time.perf_counter()
    for seed in seeds:
        for t in teachers:
            base = Path(out) / t
            if split == "heldout":
                rec = tbl.heldout_run(t, "mop_rl", seed, base, frozen[t], reattempt,
                                      lambda s, d, t=t: tbl.compose_mop_rl(s, checkpoints, frozen[t]["overrides"], d),
                                      tbl.run_mop_rl, run_record, results_json=results_json, write=write)
                print(f"{t}: held-out seed {seed}: attempt {rec['attempt']} {rec['status']}", flush=True)
            else:
                cfg = tbl.compose_mop_rl(seed, checkpoints, frozen[t]["overrides"], base / f"seed{seed}")
                records[t].append(run_record(tbl.run_mop_rl(cfg), base / f"seed{seed}"))
                tbl.print_seed(records[t][-1], checkpoints)
    if split == "tuning":
        wall = (time.perf_counter() - t0) / (len(seeds) * len(teachers))
        store_tuning(records, checkpoints, overrides, prov, wall, results_json, write, notes)
    return json.loads(Path(results_json).read_text())


def store_tuning(records: dict[str, list[dict]], checkpoints: list[int], overrides: list[str], prov: dict,
                 wall: float | None, results_json: Path, write, notes: str | None = None) -> None:
    """Each teacher's tuning runs: this invocation's seeds replace theirs, the row's other seeds are kept when
    they ran with the same checkpoints and settings (seeds run as parallel processes)."""
    with rio.locked_json(results_json, empty_table()) as table:
        for t, recs in records.items():
            row = tbl.row_of(table, t, "mop_rl")
            settings = notes or ", ".join([*overrides, *teacher_overrides(t, table["calibration"])]) or "recipe defaults"
            old = row.get("tuning") or {}
            keep = old.get("runs", []) if (old.get("checkpoints"), old.get("settings")) == (checkpoints, settings) else []
            merged = {int(r["seed"]): r for r in [*keep, *recs]}
            row["tuning"] = tbl.tuning_set(list(merged.values()), checkpoints, rio.command_line(), settings, prov,
                                           wall)
        if write:
            write(table)


def collect(teachers: Sequence[str], seeds: Sequence[int], checkpoints: list[int], overrides: list[str], out: Path,
            results_json: Path = RESULTS_JSON, results_md: Path | None = RESULTS_MD, reattempt: bool = False) -> dict:
    """``--collect``: reads ``OUT/<teacher>/seed<k>`` (and refreshes logged attempts) without running anything."""
    split = rio.check_split(seeds)
    write = None if results_md is None else (lambda tb: write_page(tb, results_md))
    with rio.locked_json(results_json, empty_table()) as table:
        cal = table["calibration"]
        logged = {t: {int(a["seed"]) for a in ((table["rows"].get(t) or {}).get("heldout") or {}).get("attempts", [])}
                  for t in teachers}
    if split == "heldout":
        for t in teachers:
            for s in seeds:
                if s in logged[t] or (Path(out) / t / f"seed{s}" / "results.json").exists():
                    tbl.heldout_collect(t, "mop_rl", [s], None, Path(out) / t, frozen_of(t, checkpoints, overrides, cal),
                                        reattempt, run_record, results_json=results_json, write=write)
    else:
        records = {t: tbl.collect_tuning([Path(out) / t / f"seed{s}" for s in seeds
                                          if (Path(out) / t / f"seed{s}" / "results.json").exists()], run_record)
                   for t in teachers}
        walls = [r["wall_clock_s"] for recs in records.values() for r in recs if r.get("wall_clock_s") is not None]
        store_tuning({t: r for t, r in records.items() if r}, checkpoints, overrides, rio.provenance(),
                     sum(walls) / len(walls) if walls else None, results_json, write)
    return json.loads(Path(results_json).read_text())


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teachers", nargs="+", choices=TEACHERS, default=list(TEACHERS))
    parser.add_argument("--seeds", type=int, nargs="+", default=DEFAULT_SEEDS)
    parser.add_argument("--checkpoints", type=int, nargs="+", default=DEFAULT_CHECKPOINTS)
    parser.add_argument("--override", action="append", default=[], help="a hydra override (repeatable)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="run folders go to OUT/<teacher>/seed<k>")
    parser.add_argument("--json", type=Path, default=RESULTS_JSON, help="the results file")
    parser.add_argument("--page", type=Path, default=RESULTS_MD, help="the page written from it")
    parser.add_argument("--calibrate", type=Path, default=None, metavar="RUN_DIR",
                        help="only calibrate beta and the skip threshold on a finished tuning-seed run folder")
    parser.add_argument("--collect", action="store_true", help="do not run: read the run folders")
    parser.add_argument("--reattempt", action="store_true", help="held-out seeds: allow another attempt")
    parser.add_argument("--notes", default=None, help="tuning seeds: free text for the settings line")
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the results file")
    args = parser.parse_args(argv)
    os.environ.setdefault("WANDB_MODE", "offline")
    if args.calibrate is not None:
        rec = store_calibration(calibrate(args.calibrate), args.json)
        write_page(json.loads(args.json.read_text()), args.page)
        print(f"beta={rec['beta']} threshold={rec['threshold']} pairs={rec['num_pairs']} "
              f"agreement={rec['agreement']:.3f} skipped_fraction={rec['skipped_fraction']:.3f}")
        return
    if args.render:
        table = json.loads(args.json.read_text())
        write_page(table, args.page)
    elif args.collect:
        table = collect(args.teachers, args.seeds, args.checkpoints, args.override, Path(args.out), args.json,
                        args.page, args.reattempt)
    else:
        table = run_teachers(args.teachers, args.seeds, args.checkpoints, args.override, Path(args.out), args.json,
                             args.page, args.reattempt, args.notes)
    split = rio.check_split(args.seeds)
    if args.render:
        split = "heldout" if any(rio.reported_attempts(r.get("heldout")) for r in table["rows"].values()) else "tuning"
    for line in final_lines(table, split, args.teachers):
        print(line)


if __name__ == "__main__":
    main()
