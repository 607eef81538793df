"""The runs of ``benchmarks/state_domains.py``: one saved outcome per seed, and every held-out attempt logged.

A seed's outcome is saved in its run folder (``benchmark_result.json``, beside the config that made it), so that
seeds run as separate processes and a later ``--reuse`` assembles the page from them (:func:`run_seeds`).

A ``--runs`` folder keeps one log, ``heldout_attempts.json``, with one row per kind of run (its run
folders' prefix: ``itch_seed``, ``itch_pebble_seed``, ``hopper_seed``) in the format of
:mod:`benchmarks.results_io` (``{"frozen": ..., "attempts": [...]}``). A held-out seed's run is logged
``running`` before it starts and ``finished`` or ``failed`` after; a second attempt of a seed is refused
unless ``--reattempt``, and goes into its own folder (``<prefix><seed>-attempt<n>``). The page reports a
seed's first finished attempt and lists every attempt. Runs made before the log existed are registered
from their folders (``logged_by: "collect"``), their start and end read from the folder.

Tuning seeds are not logged: they may be rerun at will.

Example:
    >>> from pathlib import Path
    >>> import tempfile
    >>> runs = Path(tempfile.mkdtemp())
    >>> attempt_dir(runs, "itch_seed", 100, 1).name, attempt_dir(runs, "itch_seed", 100, 2).name
    ('itch_seed100', 'itch_seed100-attempt2')
"""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from omegaconf import OmegaConf

from benchmarks import results_io as rio

LOG = "heldout_attempts.json"


def attempt_dir(runs: Path, prefix: str, seed: int, attempt: int) -> Path:
    """``runs/<prefix><seed>`` for a seed's first attempt, ``runs/<prefix><seed>-attempt<n>`` for the n-th."""
    return Path(runs) / (f"{prefix}{seed}" if attempt == 1 else f"{prefix}{seed}-attempt{attempt}")


def read_log(runs: Path) -> dict:
    """The folder's attempt log (``{prefix: {"frozen": ..., "attempts": [...]}}``), empty when there is none."""
    path = Path(runs) / LOG
    return json.loads(path.read_text()) if path.exists() else {}


def _outcome_of(run_dir: Path) -> dict | None:
    path = Path(run_dir) / "benchmark_result.json"
    return json.loads(path.read_text())["result"] if path.exists() else None


def _config_hash(run_dir: Path) -> str | None:
    path = Path(run_dir) / "results.json"
    return json.loads(path.read_text()).get("config_hash") if path.exists() else None


def register_unlogged(runs: Path, prefix: str, seed: int, frozen: dict) -> None:
    """Logs a held-out seed's finished run folder that no attempt names (made before the log existed) as
    attempt 1 through :func:`results_io.collect_attempt` (``logged_by: "collect"``, with the run's own
    commit and no command); a no-op when the seed has an attempt or no finished folder."""
    run_dir = attempt_dir(runs, prefix, seed, 1).absolute()
    if _outcome_of(run_dir) is None:
        return
    with rio.locked_json(Path(runs) / LOG) as log:
        row = log.setdefault(prefix, {"frozen": None, "attempts": []})
        if rio.attempts_of(row, seed):
            return
        res = rio.read_results(run_dir)
        prov = dict(rio.provenance(), command=None, commit=res.get("commit"), dirty=None, machine=None)
        rio.collect_attempt(row, run_dir, lambda r, d: {"outcome": _outcome_of(d), "config_hash": r.get("config_hash")},
                            [], frozen, prov, reattempt=False)


def run_logged(runs: Path, prefix: str, seed: int, frozen: dict, compute: Callable[[Path], dict],
               reattempt: bool) -> tuple[Path, dict]:
    """Runs held-out ``seed`` as a logged attempt: ``compute(run_dir)`` in the attempt's fresh folder.

    Args:
        runs: the ``--runs`` folder (its log is ``runs/heldout_attempts.json``).
        prefix: the row (the run folders' prefix).
        seed: a held-out seed.
        frozen: what fixes the row's config (``{"overrides": [...]}``); every attempt must match it.
        compute: runs the seed in the given folder and returns its outcome (saved there too).
        reattempt: allow an attempt on a seed that has one.

    Returns:
        ``(run_dir, outcome)``.

    Raises:
        results_io.Refused: the seed has an attempt and ``reattempt`` is off, the config differs from the
            row's frozen one, or the attempt's folder already holds a run no attempt names.
    """
    log_path = Path(runs) / LOG
    register_unlogged(runs, prefix, seed, frozen)
    with rio.locked_json(log_path) as log:
        row = log.setdefault(prefix, {"frozen": None, "attempts": []})
        n = len(rio.attempts_of(row, seed)) + 1
        run_dir = attempt_dir(runs, prefix, seed, n).absolute()
        rio.check_fresh(run_dir)
        rio.begin_attempt(row, seed, run_dir, frozen, rio.provenance(), reattempt=reattempt)

    def end(status: rio.Status, **kw) -> None:
        with rio.locked_json(log_path) as log:
            rio.end_attempt(rio.find_attempt(log[prefix], seed, n), status, **kw)

    previous = signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a kill is logged as a failed attempt
    try:
        outcome = compute(run_dir)
    except BaseException as e:
        end("failed", error=f"{type(e).__name__}: {e}")
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    end("finished", result={"outcome": outcome, "config_hash": _config_hash(run_dir)})
    return run_dir, outcome


def _first_finished(runs: Path, prefix: str, seed: int) -> dict | None:
    return rio.reported_attempts(read_log(runs).get(prefix)).get(int(seed))


def seed_dir(runs: Path, prefix: str, seed: int) -> Path:
    """The folder of the seed's first finished logged attempt, else ``runs/<prefix><seed>``."""
    rec = _first_finished(runs, prefix, seed)
    return Path(rec["run_dir"]) if rec else attempt_dir(runs, prefix, seed, 1)


def reported(runs: Path, prefix: str, seed: int, frozen: dict) -> tuple[Path, dict] | None:
    """The seed's first finished attempt in ``runs`` (registering an unlogged finished folder first), as
    ``(run_dir, outcome)``; ``None`` when it has none."""
    register_unlogged(runs, prefix, seed, frozen)
    rec = _first_finished(runs, prefix, seed)
    return None if rec is None else (Path(rec["run_dir"]), rec["result"]["outcome"])


def attempts_table(rows: dict[str, Path]) -> list[dict]:
    """Every logged attempt of the named ``--runs`` folders (``{row name: runs}``), in the order made, each
    with its row's name, its run folders' prefix and whether the page reports it."""
    out = []
    for name, runs in rows.items():
        for prefix, row in read_log(runs).items():
            rep = rio.reported_attempts(row)
            for a in row.get("attempts", []):
                is_rep = int(rep.get(int(a["seed"]), {}).get("attempt", -1)) == int(a["attempt"])
                out.append({"row": name, "prefix": prefix, "reported": is_rep,
                            **{k: a.get(k) for k in ("seed", "attempt", "status", "started", "wall_clock_s",
                                                     "commit", "dirty", "config_hash", "logged_by", "run_dir",
                                                     "command", "error")}})
    return sorted(out, key=lambda a: (a["started"] or "", a["row"], a["prefix"], a["seed"]))


#: Config keys added after runs were saved, with the value that reproduces what those runs did.
#: A saved config without the key is read as having this value.
#: (The itch domain file sets the dynamics ensemble since 2026-12-24; PEBBLE's itch runs saved before had
#: no such keys and read as a single model.)
ADDED_KEYS = {("train", "keep_steps"): 1, ("planner", "to_episode_end"): False, ("train", "dynamics_update_every"): 0,
              ("dynamics", "ensemble_size"): 1, ("dynamics", "propagation"): "mean"}


def read_cached(run_dir: Path, cfg) -> dict | None:
    """The saved outcome of a finished run of the same config (``run_dir`` aside), or ``None``."""
    path = run_dir / "benchmark_result.json"
    if not path.exists():
        return None
    saved = json.loads(path.read_text())
    then, now = saved.get("config") or {}, OmegaConf.to_container(cfg, resolve=True)
    for c in (then, now):  # the same run, moved or linked into another --runs folder, still counts
        c.pop("run_dir", None)
    for (group, key), value in ADDED_KEYS.items():  # only where this config has the key (not PEBBLE's)
        if isinstance(then.get(group), dict) and key in (now.get(group) or {}):
            then[group].setdefault(key, value)
    return saved["result"] if then == now else None


def cached_run(run_dir: Path, cfg, reuse: bool, compute) -> dict:
    """``compute()``'s outcome for this run, saved in ``run_dir``; with ``reuse``, a saved one of the same config."""
    cached = read_cached(run_dir, cfg) if reuse else None
    if cached is None:
        cached = compute()
        write_cached(run_dir, cfg, cached)
    return cached


def run_seeds(seeds, runs: Path, prefix: str, make_cfg, compute, reuse: bool, describe, frozen=None,
              reattempt: bool = False) -> dict:
    """One run per seed in ``runs/<prefix><seed>``, through :func:`cached_run`, each outcome printed.

    A held-out seed runs as a logged attempt (:func:`run_logged`): once, unless
    ``reattempt``; with ``reuse`` its first finished attempt is the one taken.

    Args:
        make_cfg: ``(seed, run_dir) -> cfg``.
        compute: ``(cfg, run_dir, seed) -> outcome`` (a JSON-able dict).
        describe: ``outcome -> str``, the line printed per seed.
        frozen: what fixes a held-out row's config (``{"overrides": [...]}``), checked on every attempt.

    Returns:
        ``{seed: (cfg, run_dir, outcome)}`` in the order of ``seeds``.
    """
    out = {}
    for seed in seeds:
        run_dir = runs / f"{prefix}{seed}"
        if rio.split_of(seed) == "heldout":
            found = reported(runs, prefix, seed, frozen) if reuse else None
            cfg = make_cfg(seed, found[0] if found else run_dir)
            if found is not None and read_cached(found[0], cfg) is not None:
                run_dir, outcome = found
            else:
                def attempt(d: Path, seed=seed) -> dict:
                    c = make_cfg(seed, d)
                    result = compute(c, d, seed)
                    write_cached(d, c, result)
                    return result

                run_dir, outcome = run_logged(runs, prefix, seed, frozen, attempt, reattempt)
                cfg = make_cfg(seed, run_dir)
        else:
            cfg = make_cfg(seed, run_dir)
            outcome = cached_run(run_dir, cfg, reuse,
                                 lambda cfg=cfg, run_dir=run_dir, seed=seed: compute(cfg, run_dir, seed))
        print(describe(outcome), flush=True)
        out[seed] = (cfg, run_dir, outcome)
    return out


def write_cached(run_dir: Path, cfg, result: dict) -> None:
    from moprl_recipes.common import write_json

    write_json(run_dir / "benchmark_result.json", {"config": OmegaConf.to_container(cfg, resolve=True),
                                                   "result": result})
