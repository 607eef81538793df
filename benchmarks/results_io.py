"""What the results pages share: the seed split, run provenance, statistics over seeds and the held-out attempts log.

Seeds come in two splits (``docs/benchmarks.md``, "Seeds: tuning and held-out"):

* **tuning**: every seed outside :data:`HELDOUT_SEEDS` (the defaults were tuned on
  :data:`TUNING_SEEDS`), evaluated from ``eval.seed=`` :data:`TUNING_EVAL_SEED`;
* **held-out**: :data:`HELDOUT_SEEDS`, evaluated from ``eval.seed=`` :data:`HELDOUT_EVAL_SEED`,
  run once each with the row's frozen config. Every attempt is appended to the results JSON
  and never removed; a second attempt on a seed needs ``--reattempt``, and the page reports
  the seed's first finished attempt.

Statistics over seeds (:func:`summarize`): the mean, the sample standard deviation
(``n - 1``) and a seeded percentile bootstrap 95 % interval of the mean. Two rows differ
beyond noise only if their means differ by at least the larger of the two intervals'
half-widths (:func:`within_noise`).

Examples:
    >>> check_split([100], 20000)
    'heldout'
    >>> s = summarize([1.0, 0.9375, 0.875])
    >>> round(s["mean"], 4), s["ci95"][0] <= s["mean"] <= s["ci95"][1]
    (0.9375, True)
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import hashlib
import json
import os
import platform
import re
import shlex
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

TUNING_SEEDS: tuple[int, ...] = (0, 1, 2)
TUNING_EVAL_SEED = 10000
HELDOUT_SEEDS: tuple[int, ...] = (100, 101, 102, 103, 104)
HELDOUT_EVAL_SEED = 20000

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0

Split = Literal["tuning", "heldout"]
Status = Literal["running", "finished", "failed"]

#: The split and statistics a results JSON records (and its page is rendered with).
SPLIT_RECORD = {
    "tuning": {"seeds": list(TUNING_SEEDS), "eval_seed": TUNING_EVAL_SEED,
               "note": "the defaults were tuned on these seeds; any seed outside the held-out set counts as tuning"},
    "heldout": {"seeds": list(HELDOUT_SEEDS), "eval_seed": HELDOUT_EVAL_SEED,
                "note": "run once each with the frozen config; every attempt is logged; the first finished one is reported"},
}
STATS_RECORD = {"std": "sample standard deviation (n - 1)", "interval": "95 % percentile bootstrap interval of the mean",
                "resamples": BOOTSTRAP_RESAMPLES, "seed": BOOTSTRAP_SEED}


class Refused(SystemExit):
    """A run or a collect that would break the seed split or the one-shot rule (exits with its message)."""


# ------------------------------------------------------------------------------------------- split


def run_record(res: dict, run_dir: Path, budget_path: tuple[str, str], queries_key: str,
               env_steps_before: int = 0) -> dict:
    """One run's figures at each evaluation, from its ``results.json`` (both Table I scripts).

    Args:
        res: the run's ``results.json``.
        run_dir: its folder.
        budget_path: where the config keeps the query budget (``("train", "max_queries")``).
        queries_key: the history's cumulative query counter.
        env_steps_before: real env steps before the history's counter starts (MoP-RL's exploration).
    """
    hist = {int(h["episode"]): h for h in res["history"] if "eval/success_rate" in h}
    cfg = res.get("config") or {}
    other = {}  # eval.compare_rnd_bonus: the other planning objective's success, on the same starts
    for tag in ("no_rnd_bonus", "rnd_bonus"):
        got = {str(e): float(h[f"eval/{tag}/success_rate"]) for e, h in sorted(hist.items())
               if f"eval/{tag}/success_rate" in h}
        if got:
            other[f"success_{tag}"] = got
    return {
        "seed": int(res["seed"]),
        "eval_seed": cfg.get("eval", {}).get("seed"),
        "run_dir": str(Path(run_dir).absolute()),
        "config_hash": res.get("config_hash"),
        "commit": res.get("commit"),
        "wall_clock_s": res.get("wall_clock_s"),
        "episodes": res.get("episodes"),
        "eval_rollouts": cfg.get("eval", {}).get("num_rollouts"),
        "queries_budget": cfg.get(budget_path[0], {}).get(budget_path[1]),
        "success": {str(e): float(h["eval/success_rate"]) for e, h in sorted(hist.items())},
        "env_steps": {str(e): int(env_steps_before + h["budget/env_steps"]) for e, h in sorted(hist.items())},
        "queries": {str(e): int(h[queries_key]) for e, h in sorted(hist.items()) if queries_key in h},
        "eval_rnd_bonus": (cfg.get("eval") or {}).get("rnd_bonus", True),
        # the maze's physics (MazeEnv.physics_version); None for a run made before the option existed (the
        # Table I page reads it as version 1, the only physics there was)
        "physics_version": ((cfg.get("domain") or {}).get("env") or {}).get("physics_version"),
        **other,
    }


def split_of(seed: int) -> Split:
    """``"heldout"`` for a seed in :data:`HELDOUT_SEEDS`, else ``"tuning"``."""
    return "heldout" if int(seed) in HELDOUT_SEEDS else "tuning"


def eval_seed_for(seed: int) -> int:
    """The ``eval.seed`` (first evaluation start) that ``seed``'s split prescribes."""
    return HELDOUT_EVAL_SEED if split_of(seed) == "heldout" else TUNING_EVAL_SEED


def check_split(seeds: Sequence[int], eval_seed: int | None = None) -> Split:
    """The split of ``seeds``; refuses a mix of splits, or an ``eval_seed`` other than the split's.

    Args:
        seeds: the seeds of one invocation (one split only).
        eval_seed: the ``eval.seed`` the runs use (``None``: not checked).

    Raises:
        Refused: with a message that names the seeds, the eval seed used and the one required.
    """
    splits = {split_of(s) for s in seeds}
    if len(splits) != 1:
        held = [s for s in seeds if split_of(s) == "heldout"]
        raise Refused(f"seeds {list(seeds)} mix tuning and held-out seeds (held-out: {held}); run the two "
                      "splits as separate invocations")
    split = splits.pop()
    want = HELDOUT_EVAL_SEED if split == "heldout" else TUNING_EVAL_SEED
    if eval_seed is not None and int(eval_seed) != want:
        kind = ("held-out seeds (100-104) are evaluated from eval.seed=20000 only" if split == "heldout" else
                "tuning seeds are evaluated from eval.seed=10000; eval.seed=20000 is kept for the held-out seeds")
        raise Refused(f"seed(s) {list(seeds)} with eval.seed={eval_seed}: {kind} (required: eval.seed={want})")
    return split


def split_label(split: Split, seeds: Sequence[int], eval_seed: int | None) -> str:
    """``"held-out seeds 100, eval.seed 20000"`` / ``"tuning seeds 0, 1, 2, eval.seed 10000, not held out"``."""
    shown = ", ".join(map(str, seeds)) or "none"
    ev = "eval.seed not recorded" if eval_seed is None else f"eval.seed {eval_seed}"
    return f"held-out seeds {shown}, {ev}" if split == "heldout" else f"tuning seeds {shown}, {ev}, not held out"


# ------------------------------------------------------------------------------------------- statistics


def pct(x: float) -> str:
    """A rate in % to one decimal, halves rounded up (13/16 -> 81.3, as the paper writes it)."""
    from decimal import ROUND_HALF_UP, Decimal

    return str(Decimal(repr(100 * x)).quantize(Decimal("0.1"), rounding=ROUND_HALF_UP))


def summarize(values: Sequence[float], resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> dict:
    """Mean, sample std and the percentile bootstrap 95 % interval of the mean over seeds.

    The bootstrap draws ``resamples`` resamples of the seeds with replacement from
    ``numpy.random.default_rng(seed)``, so the interval is the same on every call.

    Args:
        values: one figure per seed.

    Returns:
        ``{"n", "mean", "std", "ci95"}``; ``std`` and ``ci95`` are ``None`` with fewer than 2 seeds.
    """
    x = np.asarray(list(values), dtype=np.float64)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None}
    mean = float(x.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "std": None, "ci95": None}
    idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    lo, hi = np.percentile(x[idx].mean(axis=1), [2.5, 97.5])
    return {"n": n, "mean": mean, "std": float(x.std(ddof=1)), "ci95": [float(lo), float(hi)]}


def half_width(summary: dict) -> float | None:
    ci = summary.get("ci95")
    return None if ci is None else (ci[1] - ci[0]) / 2


def within_noise(a: dict, b: dict) -> bool | None:
    """Whether two :func:`summarize` results differ by less than the larger interval half-width (``None``: no
    interval). Equal means are within noise, even when both intervals have zero width."""
    widths = [w for w in (half_width(a), half_width(b)) if w is not None]
    if not widths or a["mean"] is None or b["mean"] is None:
        return None
    diff = abs(a["mean"] - b["mean"])
    return diff == 0 or diff < max(widths)


# ------------------------------------------------------------------------------------------- provenance


#: What a run's result depends on: a change here (not committed) marks a record ``dirty``.
CODE_PATHS = ("moprl", "moprl_recipes", "benchmarks", "scripts", "pyproject.toml", "constraints.txt")
#: Prose under ``CODE_PATHS`` that no run reads (the pages' hand-written analyses, the plans): not dirty.
PROSE_PATHS = ("benchmarks/analysis", "benchmarks/plans")


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def cpu_model() -> str | None:
    """The ``model name`` line of ``/proc/cpuinfo`` (``None`` where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def machine() -> dict[str, Any]:
    """The machine a run set ran on: OS, host name, CPU model and count, Python and torch versions."""
    try:
        import torch

        torch_version = torch.__version__
    except ImportError:
        torch_version = None
    return {"platform": platform.platform(), "node": platform.node() or socket.gethostname(),
            "cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "torch": torch_version}


def command_line(argv: Sequence[str] | None = None) -> str:
    """``python <script relative to the checkout> <args>`` for ``argv`` (default ``sys.argv``)."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0]) if argv else Path("?")
    with contextlib.suppress(ValueError, OSError):
        script = script.resolve().relative_to(ROOT)
    return shlex.join(["python", str(script), *argv[1:]])


def now() -> str:
    """The local time, ISO 8601 to the second, with its UTC offset."""
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def provenance(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Where a run set comes from: the commit (and whether tracked files differed from it), the command,
    the machine and the date.

    ``dirty_paths`` lists up to 20 tracked files of the code (``CODE_PATHS``) that differed from the
    commit when it ran; the results files and pages that the benchmarks themselves write into the
    checkout (``docs/``) and the prose beside the benchmarks (``PROSE_PATHS``) do not make a run dirty.
    """
    status = _git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS,
                  *(f":(exclude){p}" for p in PROSE_PATHS))
    dirty_paths = None if status is None else [ln.split(maxsplit=1)[-1] for ln in status.splitlines() if ln.strip()]
    return {"commit": _git("rev-parse", "HEAD"), "dirty": None if dirty_paths is None else bool(dirty_paths),
            "dirty_paths": None if dirty_paths is None else dirty_paths[:20], "command": command_line(argv),
            "machine": machine(), "date": now()}


UNKNOWN_PROVENANCE = {"commit": None, "dirty": None, "dirty_paths": None, "command": None, "machine": None,
                      "date": None}


def provenance_text(prov: dict | None) -> str:
    """One line: commit (dirty or not), machine, date; an unrecorded field reads ``unknown``."""
    prov = prov or {}
    commit = prov.get("commit")
    dirty = prov.get("dirty")
    c = "commit unknown" if not commit else (
        f"commit `{commit[:10]}`" + ("" if dirty is None else " (tracked files modified)" if dirty else " (clean)"))
    m = prov.get("machine")
    if not m:
        mach = "machine unknown"
    else:
        mach = ", ".join([m.get("cpu_model") or "CPU model unknown",
                          *([f"{m['cpu_count']} cores"] if m.get("cpu_count") else []),
                          *([f"torch {m['torch']}"] if m.get("torch") else []),
                          *([m["platform"]] if m.get("platform") else [])])
    return f"{c}; {mach}; date {prov.get('date') or 'unknown'}"


# ------------------------------------------------------------------------------------------- results files


def _lock_path(path: Path) -> Path:
    digest = hashlib.sha1(str(Path(path).resolve()).encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / f"moprl-results-{digest}.lock"


@contextlib.contextmanager
def locked_json(path: Path, default: dict | None = None) -> Iterator[dict]:
    """Reads ``path`` (or ``default``) under an exclusive lock, yields it, and writes it back atomically
    on a clean exit, so that processes running seeds in parallel do not lose each other's records."""
    import fcntl

    path = Path(path)
    with open(_lock_path(path), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            data = json.loads(path.read_text()) if path.exists() else json.loads(json.dumps(default or {}))
            yield data
            write_json(path, data)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def committed_analysis(out: Path, committed: Path) -> str | None:
    """The dated hand-written analysis of a page (``benchmarks/analysis/<page>.md``), for the committed
    results file only (``out`` is ``committed``); a page written elsewhere (a test, a trial) gets none."""
    path = ROOT / "benchmarks" / "analysis" / f"{Path(committed).stem}.md"
    return path.read_text() if Path(out).resolve() == Path(committed).resolve() and path.exists() else None


def write_page(data: dict, out: Path, committed: Path, render) -> None:
    """Writes the page beside the results file ``out`` (``.md``): ``render(data, analysis)``, with the
    committed page's analysis only when ``out`` is ``committed`` (:func:`committed_analysis`)."""
    md = Path(out).with_suffix(".md")
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(render(data, committed_analysis(out, committed)))


def write_json(path: Path, data: dict) -> None:
    """``data`` as indented JSON (keys in insertion order), through a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def read_results(run_dir: Path) -> dict:
    """A run folder's ``results.json``; refuses a folder without one."""
    path = Path(run_dir) / "results.json"
    if not path.exists():
        raise Refused(f"{run_dir} has no results.json (not started, or started before the recipe wrote one)")
    return json.loads(path.read_text())


def run_span(run_dir: Path, res: dict) -> tuple[float | None, float | None]:
    """``(start, end)`` epoch seconds of a run that may have been resumed: from its first logger folder
    (``logs/<name>__YYYYmmdd-HHMMSS``) to the last write of ``results.json``; ``None`` where unknown."""
    run_dir = Path(run_dir)
    stamps = [time.mktime(time.strptime(p.name.rsplit("__", 1)[-1], "%Y%m%d-%H%M%S"))
              for p in (run_dir / "logs").glob("*__*") if re.search(r"\d{8}-\d{6}$", p.name)]
    path = run_dir / "results.json"
    end = path.stat().st_mtime if path.exists() else None
    if stamps:
        return min(stamps), end
    if end is not None and res.get("wall_clock_s") is not None:
        return end - float(res["wall_clock_s"]), end
    return None, end


def iso(epoch: float | None) -> str | None:
    return None if epoch is None else _dt.datetime.fromtimestamp(epoch).astimezone().isoformat(timespec="seconds")


def complete(res: dict, checkpoints: Sequence[int]) -> bool:
    """Whether a run's results hold every evaluation of ``checkpoints`` and its whole training budget."""
    episodes = {int(h["episode"]) for h in res.get("history", []) if "eval/success_rate" in h or "eval/return" in h}
    budget = (res.get("config") or {}).get("train", {}).get("num_episodes")
    return set(map(int, checkpoints)) <= episodes and (budget is None or int(res.get("episodes", 0)) >= int(budget))


# ------------------------------------------------------------------------------------------- held-out attempts


def attempt_run_dir(base: Path, seed: int, attempt: int) -> Path:
    """``base/seed<k>`` for a seed's first attempt, ``base/seed<k>-attempt<n>`` for the n-th."""
    return Path(base) / (f"seed{seed}" if attempt == 1 else f"seed{seed}-attempt{attempt}")


def attempts_of(heldout: dict, seed: int) -> list[dict]:
    return [a for a in heldout.get("attempts", []) if int(a["seed"]) == int(seed)]


def reported_attempts(heldout: dict | None) -> dict[int, dict]:
    """``{seed: the seed's first finished attempt}``, seeds in ascending order."""
    out: dict[int, dict] = {}
    for a in sorted((heldout or {}).get("attempts", []), key=lambda a: (int(a["seed"]), int(a["attempt"]))):
        if a["status"] == "finished" and int(a["seed"]) not in out:
            out[int(a["seed"])] = a
    return dict(sorted(out.items()))


def _pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def begin_attempt(heldout: dict, seed: int, run_dir: Path, frozen: dict, prov: dict, *, reattempt: bool,
                  logged_by: Literal["run", "collect"] = "run") -> dict:
    """Appends a ``running`` attempt of held-out ``seed`` to ``heldout`` (a row's ``"heldout"`` record).

    Args:
        heldout: ``{"frozen": ..., "attempts": [...]}``, changed in place.
        seed: a held-out seed.
        run_dir: the attempt's run folder (a fresh one per attempt: :func:`attempt_run_dir`).
        frozen: what fixes the row's config besides the recipe (checkpoints, overrides); the row's first
            attempt records it and every later attempt must match it.
        prov: :func:`provenance` of this invocation.
        reattempt: allow a further attempt on a seed that has one.

    Returns:
        The appended attempt record.

    Raises:
        Refused: the seed is not held out; it already has an attempt and ``reattempt`` is off; the
            config differs from the row's frozen one; or ``run_dir`` belongs to another attempt.
    """
    if split_of(seed) != "heldout":
        raise Refused(f"seed {seed} is not a held-out seed {list(HELDOUT_SEEDS)}")
    attempts = heldout.setdefault("attempts", [])
    if heldout.get("frozen") is None:
        heldout["frozen"] = frozen
    elif heldout["frozen"] != frozen:
        raise Refused(f"the held-out row's config is frozen at {heldout['frozen']}; this invocation has {frozen}. "
                      "A changed config is a new row (--method NAME)")
    prior = attempts_of(heldout, seed)
    if prior and not reattempt:
        seen = ", ".join(f"attempt {a['attempt']} {a['status']} in {a['run_dir']}" for a in prior)
        raise Refused(f"held-out seed {seed} has been run already ({seen}); a held-out seed runs once. Pass "
                      "--reattempt to run it again: every attempt stays in the JSON and the page reports the "
                      "first finished one")
    if any(a["run_dir"] == str(run_dir) for a in attempts):
        raise Refused(f"{run_dir} is the folder of an earlier attempt; a new attempt needs a new folder")
    rec = {"seed": int(seed), "attempt": len(prior) + 1, "eval_seed": HELDOUT_EVAL_SEED, "status": "running",
           "run_dir": str(run_dir), "command": prov.get("command"), "commit": prov.get("commit"),
           "dirty": prov.get("dirty"), "machine": prov.get("machine"), "config_hash": None,
           "started": prov.get("date"), "ended": None, "wall_clock_s": None, "logged_by": logged_by,
           "pid": os.getpid(), "node": platform.node(), "error": None, "result": None}
    attempts.append(rec)
    return rec


def find_attempt(heldout: dict, seed: int, attempt: int) -> dict:
    for a in heldout.get("attempts", []):
        if int(a["seed"]) == int(seed) and int(a["attempt"]) == int(attempt):
            return a
    raise KeyError(f"no attempt {attempt} of seed {seed}")


def end_attempt(rec: dict, status: Status, result: dict | None = None, error: str | None = None,
                ended: str | None = None, wall_clock_s: float | None = None) -> dict:
    """Marks an attempt ``finished`` or ``failed`` (with its per-seed ``result`` or its ``error``)."""
    rec["status"] = status
    rec["ended"] = ended or now()
    if wall_clock_s is None and rec.get("started"):
        with contextlib.suppress(ValueError):
            wall_clock_s = (_dt.datetime.fromisoformat(rec["ended"])
                            - _dt.datetime.fromisoformat(rec["started"])).total_seconds()
    rec["wall_clock_s"] = wall_clock_s
    if result is not None:
        rec["result"] = result
        rec["config_hash"] = result.get("config_hash")
    if error is not None:
        rec["error"] = error
    return rec


def refresh_attempt(rec: dict, record_fn, checkpoints: Sequence[int]) -> dict:
    """Re-reads a ``running`` attempt's run folder (``--collect``): finished when its results are complete,
    failed when its process on this machine has ended without completing them."""
    if rec["status"] != "running":
        return rec
    path = Path(rec["run_dir"]) / "results.json"
    res = json.loads(path.read_text()) if path.exists() else None
    if res is not None and complete(res, checkpoints):
        start, end = run_span(Path(rec["run_dir"]), res)
        end_attempt(rec, "finished", result=record_fn(res, Path(rec["run_dir"])), ended=iso(end))
    elif rec.get("node") == platform.node() and not _pid_alive(rec.get("pid")):
        end_attempt(rec, "failed", error="the process ended before the run finished (found by --collect)",
                    result=None if res is None else record_fn(res, Path(rec["run_dir"])))
        rec.update(ended=None, wall_clock_s=None, found=now())  # when it ended is not known: no wall clock
    return rec


def collect_attempt(heldout: dict, run_dir: Path, record_fn, checkpoints: Sequence[int], frozen: dict,
                    prov: dict, *, reattempt: bool) -> dict:
    """Registers a held-out run folder made outside the benchmark (``--collect``), or refreshes the attempt
    that already names it.

    A folder no attempt names becomes a new attempt (``logged_by: "collect"``, its start and end read
    from the folder), under the same one-shot rule as :func:`begin_attempt`.
    """
    run_dir = Path(run_dir).absolute()
    for a in heldout.get("attempts", []):
        if Path(a["run_dir"]) == run_dir:
            return refresh_attempt(a, record_fn, checkpoints)
    res = read_results(run_dir)
    seed = int(res["seed"])
    ev = (res.get("config") or {}).get("eval", {}).get("seed")
    check_split([seed], ev)
    start, end = run_span(run_dir, res)
    rec = begin_attempt(heldout, seed, run_dir, frozen, dict(prov, date=iso(start)), reattempt=reattempt,
                        logged_by="collect")
    rec.update(pid=None, node=None)
    if complete(res, checkpoints):
        end_attempt(rec, "finished", result=record_fn(res, run_dir), ended=iso(end),
                    wall_clock_s=None if start is None or end is None else end - start)
    else:
        rec["result"] = record_fn(res, run_dir)
        rec["config_hash"] = rec["result"].get("config_hash")
    return rec


def check_fresh(run_dir: Path) -> None:
    """Refuses a held-out attempt's folder that already holds a run (it would resume a run no attempt records)."""
    run_dir = Path(run_dir)
    if run_dir.exists() and any((run_dir / n).exists() for n in ("results.json", "checkpoints", "config.yaml")):
        raise Refused(f"{run_dir} already holds a run that no attempt records: register it with --collect, "
                      "or pass another --out")


def run_folders_parser(doc: str, verb: str, draws: int | None = None,
                       draws_help: str = "draws per variant and run") -> argparse.ArgumentParser:
    """The command line of a benchmark over finished MoP-RL run folders: ``RUN_DIR ...``, ``--render``,
    ``--no-write`` and ``--add`` (``verb``: what the benchmark does to a folder, for ``--add``'s help), and
    ``--draws`` (at least 1) when ``draws`` gives its default."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("runs", nargs="*", type=Path, help="finished MoP-RL run folders")
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the results file")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--add", action="store_true",
                        help=f"keep the results file's other runs (a run folder {verb} again is replaced)")
    if draws is not None:
        parser.add_argument("--draws", type=int, default=draws, help=draws_help)
    return parser


def parse_run_folders(parser: argparse.ArgumentParser, argv: list[str] | None, results_json: Path,
                      write_page) -> argparse.Namespace | None:
    """Parses a :func:`run_folders_parser` command line. With ``--render`` writes the page from
    ``results_json`` (``write_page(record)``) and returns ``None``; otherwise checks that each run
    folder is a finished run (it holds ``results.json``) and ``--draws`` (where there is one) is at least 1,
    sets one torch thread (the folders are usually worked on by parallel processes) and returns the arguments."""
    args = parser.parse_args(argv)
    if args.render:
        write_page(json.loads(Path(results_json).read_text()))
        return None
    if not args.runs:
        parser.error("name at least one run folder (or --render)")
    for run in args.runs:
        if not (run / "results.json").exists():
            parser.error(f"{run} holds no results.json: not a finished run folder")
    if getattr(args, "draws", 1) < 1:
        parser.error(f"--draws must be >= 1, got {args.draws}")
    import torch

    torch.set_num_threads(1)
    return args
