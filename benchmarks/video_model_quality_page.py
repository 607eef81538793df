"""The page of ``benchmarks/video_model_quality.py`` (Maze-Image world-model quality), rendered from its results file.

Split from the script so that each file keeps one role: the script collects, fits, evaluates and logs the
attempts; this module turns the results file into ``docs/results/video_model_quality.md``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from benchmarks import results_io as rio

SCRIPT = "benchmarks/video_model_quality.py"
HORIZONS = (1, 10, 30)
PREDICTORS = ("model", "model_sampled", "copy_last", "true_frames")
PREDICTOR_TEXT = {"model": "the video model (prior means)", "model_sampled": "the video model (one prior sample)",
                  "copy_last": "copy the last seen frame", "true_frames": "the true frames (the finder's own error)"}


#: What a record made before a setting existed ran with (the model's behaviour at the time).
SETTINGS_BEFORE = {"kl_weight": 1.0, "foreground_weight": 0.0}


def settings_of(record: dict) -> dict:
    """A record's settings, with :data:`SETTINGS_BEFORE` for the ones it predates."""
    return {**SETTINGS_BEFORE, **record["settings"]}


def changed_settings(record: dict, defaults: dict) -> dict:
    """The settings in which a record differs from ``defaults`` (the script's current ``Settings``)."""
    return {k: v for k, v in settings_of(record).items() if defaults.get(k) != v}


def _m(v: float) -> str:
    return f"{v:.4f}"


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %"


def _spread(vals: Sequence[float | None], fmt, stats: dict) -> tuple[str, str]:
    """``(mean ± std, per-seed values)`` of one figure over seeds."""
    have = [v for v in vals if v is not None]
    if not have:
        return "–", "–"
    s = rio.summarize(have, stats["resamples"], stats["seed"])
    mean = fmt(s["mean"]) + ("" if s["std"] is None else f" ± {fmt(s['std'])}")
    return mean, " / ".join(fmt(v) for v in have)


def quality_lines(records: Sequence[dict], stats: dict) -> list[str]:
    """The position and pixel errors at each horizon, one line per predictor."""
    lines = ["| steps open loop | predictor | position error (world units): mean ± std | per seed | in pixels | "
             "agent found | error over found frames | pixel RMSE (grey levels) |",
             "|---|---|---|---|---|---|---|---|"]
    for k in map(str, HORIZONS):
        for name in PREDICTORS:
            pos = [r["position"][name].get(k) for r in records]
            err, per = _spread([p["err"] for p in pos if p], _m, stats)
            px, _ = _spread([p["err_px"] for p in pos if p], lambda v: f"{v:.2f}", stats)
            found, _ = _spread([p["found"] for p in pos if p], _pct, stats)
            ef, _ = _spread([p["err_found"] for p in pos if p], _m, stats)
            rmse = "–" if name == "true_frames" else _spread([r["pixel_rmse"][name].get(k) for r in records],
                                                               lambda v: f"{v:.2f}", stats)[0]
            lines.append(f"| {k} | {PREDICTOR_TEXT[name]} | {err} | {per} | {px} | {found} | {ef} | {rmse} |")
    return lines


def cost_lines(records: Sequence[dict], stats: dict) -> list[str]:
    first = records[0]["costs"]
    lines = ["| cost | mean ± std | per seed |", "|---|---|---|"]
    rows = [("decode: ms for one frame alone", "decode_ms_one_frame", lambda v: f"{v:.2f}"),
            (f"decode: ms per frame in a batch of {first['decode_batch']}", "decode_ms_per_frame_in_batch",
             lambda v: f"{v:.3f}"),
            (f"imagine: ms per call, population {first['imagine_population']}, horizon {first['imagine_horizon']} "
             "(sampled)", "imagine_ms_sampled", lambda v: f"{v:.1f}"),
            ("imagine: the same with the prior means", "imagine_ms_mean", lambda v: f"{v:.1f}"),
            ("fit: s per training step", "fit_s_per_step", lambda v: f"{v:.3f}")]
    for text, key, fmt in rows:
        mean, per = _spread([r["costs"].get(key) for r in records], fmt, stats)
        lines.append(f"| {text} | {mean} | {per} |")
    phases = list(records[0]["phases_s"])
    lines += ["", "| phase | wall clock (s): mean ± std | per seed |", "|---|---|---|"]
    for ph in phases:
        mean, per = _spread([r["phases_s"].get(ph) for r in records], lambda v: f"{v:.0f}", stats)
        lines.append(f"| {ph.replace('_', ' ')} | {mean} | {per} |")
    return lines


def settings_text(st: dict) -> str:
    return ", ".join(f"`{k}={v}`" for k, v in st.items())


def records_section(records: Sequence[dict], stats: dict) -> list[str]:
    r0 = records[0]
    lines = [f"Each seed: {r0['env_steps']['train']:,} training env steps "
             f"({r0['settings']['train_trajectories']} trajectories), {r0['settings']['test_trajectories']} held-out "
             f"trajectories (test seeds {', '.join(str(r['test_seed']) for r in records)}), "
             f"{r0['fit']['steps']} fit steps; one pixel is {r0['metres_per_pixel']:.5f} world units.", ""]
    lines += quality_lines(records, stats)
    lines += ["", "Fit loss (negative ELBO per sequence window), first and last epoch per seed: "
              + "; ".join(f"seed {r['seed']}: {r['fit']['loss_per_epoch'][0]:.1f} → {r['fit']['loss_per_epoch'][-1]:.1f}"
                          for r in records) + ".", "", "### Planning costs and wall clock", ""]
    lines += cost_lines(records, stats)
    return lines


def render(table: dict, analysis: str | None, defaults: dict) -> str:
    """The page, from the results file alone (and the dated analysis, appended as it is); ``defaults``: the
    current settings, against which each tuning run's changes are named."""
    about, split, stats = table["about"], table["split"], table["stats"]
    lines = [
        "# Maze-Image: video model quality",
        "",
        f"Written by `{SCRIPT}` from [`video_model_quality.json`](video_model_quality.json), committed beside this "
        f"page: every figure below is in that file. Task: {about['task']}. Each held-out trajectory's first frame "
        f"is filtered, then the model predicts the next frames from the actions alone, and the labeler's agent "
        f"finder reads the agent's position in each predicted frame. Position error: {about['position_error']}; "
        f"{about['missing']}. Pixel error: {about['pixel_error']}. The baseline copies the last seen frame.",
        "",
        f"**Seeds.** Held-out seeds {', '.join(map(str, split['heldout']['seeds']))} run once each with the frozen "
        f"settings, every attempt logged; their test trajectories are seeded {split['heldout']['eval_seed']} + "
        f"seed (tuning seeds: {split['tuning']['eval_seed']} + seed). **Statistics over seeds:** mean ± "
        f"{stats['std']}.",
        "",
    ]
    choice = table.get("choice")
    if choice:
        lines += [f"**Settings** (frozen): {settings_text(choice['settings'])}. Why: {choice['why']}", ""]
    lines += ["## Held-out seeds (frozen settings)", ""]
    held = rio.reported_attempts(table.get("heldout"))
    if held:
        lines += records_section([a["result"] for a in held.values()], stats)
    else:
        lines.append("No held-out seed has finished yet.")
    lines.append("")
    attempts = (table.get("heldout") or {}).get("attempts", [])
    if attempts:
        lines += ["### Held-out attempts", "", "Every attempt, in the order made; the tables above report each "
                  "seed's first finished one.", "",
                  "| seed | attempt | status | started | wall clock | commit | command | run folder |",
                  "|---|---|---|---|---|---|---|---|"]
        for a in attempts:
            commit = "unknown" if not a.get("commit") else f"`{a['commit'][:10]}`" + (" (dirty)" if a.get("dirty") else "")
            status = a["status"] + (f" ({a['error'].splitlines()[0]})" if a.get("error") else "")
            wall = "–" if a.get("wall_clock_s") is None else f"{a['wall_clock_s']:.0f} s"
            lines.append(f"| {a['seed']} | {a['attempt']} | {status} | {a.get('started') or 'unknown'} | {wall} | "
                         f"{commit} | `{a.get('command')}` | `{a['run_dir']}` |")
        first = attempts[0]
        lines += ["", f"Machine of the first attempt: {rio.provenance_text({**first, 'date': first.get('started')})}.",
                  ""]
    runs = sorted(table.get("tuning", {}).get("runs", []), key=lambda r: (r["seed"], json.dumps(r["settings"])))
    if runs:
        lines += ["## Tuning seeds (not held out)", ""]
        for r in runs:
            changed = changed_settings(r, defaults)
            lines += [f"### Seed {r['seed']}, " + (f"with {settings_text(changed)}" if changed else "current settings")
                      + f" ({rio.split_label('tuning', [r['seed']], split['tuning']['eval_seed'])})",
                      "", f"Settings: {settings_text(settings_of(r))}. Command: `{r.get('command')}`; "
                      f"{rio.provenance_text(r.get('provenance'))}.", ""]
            lines += records_section([r], stats)
            lines.append("")
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text
