"""Export a run's preference labels to JSON Lines or CSV, one record per pair, with their metadata.

Usage::

    python -m moprl_recipes.export_labels run_dir=PATH                      # JSON Lines to stdout
    python -m moprl_recipes.export_labels run_dir=PATH --format csv --out labels.csv
    python -m moprl_recipes.export_labels run_dir=PATH --answered-only --sources human
    python -m moprl_recipes.export_labels run_dir=PATH --with-trajectories --out pairs.jsonl

It reads the run's :class:`~moprl.preferences.PreferenceDataset` (``<run_dir>/preferences``)
and, if present, its audit record (``<run_dir>/audit``,
:class:`~moprl.preferences.audit.AuditLog`: the synthetic labeler's ground truth, which no
training code reads), joined on each pair's position. Each record, as labeling tools export
their annotations:

* ``pair_index`` (the pair's position in the dataset, append order), ``query_id`` (the id the
  labeling page shows, ``<run>-e<episode>-q<index>``; ``null`` for a D-REX pair), ``episode``
  and ``query_rank`` (the loop's episode that asked it and its rank there);
* ``label`` (1.0 the first trajectory, 0.0 the second, 0.5 a tie), ``preferred``
  (``"first"``, ``"second"``, ``"tie"``, ``null`` when skipped), ``answered`` (the mask);
* ``source`` (the labeler's kind: ``synthetic``, ``human`` or ``drex``), ``labeler`` (its id),
  ``time`` (unix seconds) and ``time_iso`` (UTC), ``shown_time`` when a page recorded it;
* the pair's other per-pair numbers (the query score, the information gain, ...);
* ``segments``: the two trajectories' metadata: ``length`` (steps), ``start_obs``, and their
  per-trajectory numbers (``episode_id``, ``step_id``, ``start_id``, ``cem_iter``,
  ``is_elite``, ``model_return``, ...); with ``--with-trajectories`` also every per-step entry
  (``observation``, ``action``, ``reward_hat``, ...), JSON Lines only;
* ``audit``: the ground truth of the pair (``true_return``, ``perceived_return``, each
  ``{"first", "second"}``), ``null`` where the audit record has no row (D-REX, a person).

CSV flattens a record into columns: ``first_start_obs_0``, ``second_episode_id``,
``audit_true_return_first``, ... A folder that is not a finished run exits with status 2 and
one line (``--allow-unfinished`` exports a run still under way: its labels are written as
they arrive, so what is on disk is complete).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import io
import json
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from moprl import keys
from moprl_recipes.run_folder import RunFolderError, cli_main, open_run

__all__ = ["FORMATS", "flatten_record", "label_records", "main", "write_records"]

FORMATS = ("jsonl", "csv")
SIDES = ("first", "second")
_PREFERRED = {1.0: "first", 0.0: "second", 0.5: "tie"}


def _name(key) -> str:
    return key if isinstance(key, str) else ".".join(key)


def _plain(value: torch.Tensor) -> Any:
    """A tensor as JSON values (NaN becomes ``None``)."""
    out = value.tolist()

    def clean(v):
        if isinstance(v, list):
            return [clean(x) for x in v]
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    return clean(out)


def _iso(t: float) -> str:
    return datetime.datetime.fromtimestamp(t, tz=datetime.timezone.utc).isoformat(timespec="milliseconds")


def _audit_rows(run_path: Path, pairs: TensorDictBase) -> TensorDictBase | None:
    from moprl.preferences.audit import AuditLog

    folder = run_path / "audit"
    if not folder.is_dir() or len(pairs) == 0:
        return None
    return AuditLog(folder).align(pairs)


def label_records(run_dir: str | Path, answered_only: bool = False, sources: Sequence[str] | None = None,
                  with_trajectories: bool = False, allow_unfinished: bool = False) -> list[dict[str, Any]]:
    """The run's labels as records (see the module docstring), in the dataset's order.

    Args:
        run_dir: the run folder.
        answered_only: only the answered pairs (mask true).
        sources: only these sources (``None``: all).
        with_trajectories: also each trajectory's per-step entries.
        allow_unfinished: read a run that has not finished.

    Returns:
        One dict per pair.

    Raises:
        RunFolderError: not a finished run, no preference dataset, or an unknown source.
    """
    from moprl.labeling.queue import format_query_id, run_tag
    from moprl.preferences.dataset import SOURCES, PreferenceDataset

    run = open_run(run_dir, need_checkpoint=False, allow_unfinished=allow_unfinished)
    folder = run.path / "preferences"
    if not folder.is_dir():
        raise RunFolderError(f"{run.path} holds no preference dataset (preferences/ is missing)")
    unknown = sorted(set(sources or ()) - set(SOURCES))
    if unknown:
        raise RunFolderError(f"unknown sources {unknown}; the sources are {list(SOURCES)}")
    dataset = PreferenceDataset(folder)
    labelers = dataset.labeler_ids
    pairs = dataset.as_tensordict(sources=list(sources) if sources else None, answered_only=answered_only)
    audit = _audit_rows(run.path, pairs)
    if len(pairs) == 0:
        return []
    horizon = pairs.get(keys.OBS).shape[2]
    done = {keys.OBS, keys.ACTION, keys.PREF_LABEL, keys.PREF_MASK, keys.PREF_SOURCE, keys.PREF_TIME,
            keys.PREF_LABELER, keys.PREF_INDEX, keys.QUERY_ID, keys.PREF_SHOWN_TIME, keys.START_OBS}
    names = pairs.keys(include_nested=True, leaves_only=True)
    per_pair = [k for k in names if k not in done and pairs.get(k).ndim == 1]
    per_segment = [k for k in names if k not in done and pairs.get(k).ndim >= 2 and pairs.get(k).shape[1] == 2
                   and not (pairs.get(k).ndim >= 3 and pairs.get(k).shape[2] == horizon)]
    per_step = [k for k in (keys.OBS, keys.ACTION, *names) if k in names and pairs.get(k).ndim >= 3
                and pairs.get(k).shape[1] == 2 and pairs.get(k).shape[2] == horizon]
    per_step = list(dict.fromkeys(per_step))
    tag = run_tag(run.path.name)
    records = []
    for i in range(len(pairs)):
        row = pairs[i]
        label, answered = float(row.get(keys.PREF_LABEL)), bool(row.get(keys.PREF_MASK))
        qid = row.get(keys.QUERY_ID).tolist() if keys.QUERY_ID in names else None
        t = float(row.get(keys.PREF_TIME))
        rec: dict[str, Any] = {
            "pair_index": int(row.get(keys.PREF_INDEX)),
            "query_id": format_query_id(tag, *qid) if qid is not None and min(qid) >= 0 else None,
            "episode": qid[0] if qid is not None and min(qid) >= 0 else None,
            "query_rank": qid[1] if qid is not None and min(qid) >= 0 else None,
            "label": label,
            "preferred": _PREFERRED.get(label) if answered else None,
            "answered": answered,
            "source": SOURCES[int(row.get(keys.PREF_SOURCE))],
            "labeler": labelers[int(row.get(keys.PREF_LABELER))],
            "time": t,
            "time_iso": _iso(t),
        }
        if keys.PREF_SHOWN_TIME in names:
            shown = float(row.get(keys.PREF_SHOWN_TIME))
            rec["shown_time"] = shown if math.isfinite(shown) else None
        for k in per_pair:
            rec[_name(k)] = _plain(row.get(k))
        segments = []
        for j in range(2):
            seg: dict[str, Any] = {"length": horizon}
            if keys.START_OBS in names:
                start = row.get(keys.START_OBS)[j]
                seg["start_obs"] = _plain(start[0] if start.ndim == row.get(keys.OBS).ndim - 1 else start)
            for k in per_segment:
                seg[_name(k)] = _plain(row.get(k)[j])
            if with_trajectories:
                for k in per_step:
                    seg[_name(k)] = _plain(row.get(k)[j])
            segments.append(seg)
        rec["segments"] = segments
        rec["audit"] = None
        if audit is not None and int(audit[i].get(keys.PREF_INDEX)) >= 0:
            entry = {}
            for k in audit.keys(include_nested=True, leaves_only=True):
                if k == keys.PREF_INDEX:
                    continue
                v = audit[i].get(k)
                entry[_name(k)] = dict(zip(SIDES, _plain(v), strict=True)) if v.shape[:1] == (2,) else _plain(v)
            rec["audit"] = entry
        records.append(rec)
    return records


def flatten_record(record: dict[str, Any]) -> dict[str, Any]:
    """One record as CSV columns: nested names joined by ``_``, the segments as ``first_``/``second_``,
    vectors as ``_0``, ``_1``, ... (``None`` stays empty).

    Examples:
        >>> flatten_record({"label": 1.0, "segments": [{"start_obs": [0.1, 0.2]}, {"start_obs": [0.3, 0.4]}],
        ...                 "audit": {"true_return": {"first": -1.0, "second": -2.0}}})
        {'label': 1.0, 'first_start_obs_0': 0.1, 'first_start_obs_1': 0.2, 'second_start_obs_0': 0.3, \
'second_start_obs_1': 0.4, 'audit_true_return_first': -1.0, 'audit_true_return_second': -2.0}
    """
    out: dict[str, Any] = {}

    def put(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                put(f"{prefix}_{k}" if prefix else str(k), v)
        elif isinstance(value, list):
            if value and any(isinstance(v, list) for v in value):
                raise ValueError(f"{prefix} holds a per-step array: CSV takes per-pair values only (use jsonl)")
            for n, v in enumerate(value):
                out[f"{prefix}_{n}"] = v
        else:
            out[prefix] = value

    for key, value in record.items():
        if key == "segments":
            for side, seg in zip(SIDES, value, strict=True):
                put(side, seg)
        else:
            put(key, value)
    return out


def write_records(records: Iterable[dict[str, Any]], fmt: str, stream: io.TextIOBase) -> int:
    """Writes the records as ``jsonl`` (one JSON object a line) or ``csv`` (a header, then one row each).

    Returns:
        The number of records written.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    records = list(records)
    if fmt == "jsonl":
        for rec in records:
            stream.write(json.dumps(rec, allow_nan=False) + "\n")
        return len(records)
    rows = [flatten_record(r) for r in records]
    columns = list(dict.fromkeys(c for r in rows for c in r))
    writer = csv.DictWriter(stream, fieldnames=columns, restval="", lineterminator="\n")
    if columns:
        writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if v is None else v for k, v in r.items()})
    return len(rows)


def _run(args: argparse.Namespace) -> int:
    if args.with_trajectories and args.format == "csv":
        raise RunFolderError("--with-trajectories exports per-step arrays: use --format jsonl")
    sources = [s for s in args.sources.split(",") if s] if args.sources else None
    records = label_records(args.run_dir, args.answered_only, sources, args.with_trajectories,
                            args.allow_unfinished)
    if args.out in ("-", ""):
        try:
            n = write_records(records, args.format, sys.stdout)
            sys.stdout.flush()
        except BrokenPipeError:  # `| head`: the reader has what it wanted
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keeps Python's exit flush quiet
            return 0
        where = "stdout"
    else:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        with open(tmp, "w", newline="") as f:
            n = write_records(records, args.format, f)
        tmp.replace(out)
        where = str(out)
    answered = sum(r["answered"] for r in records)
    print(f"exported {n} labels ({answered} answered) from {Path(args.run_dir).absolute()} to {where}",
          file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m moprl_recipes.export_labels",
                                description="Export a run's preference labels with their metadata.")
    p.add_argument("--run-dir", required=True, help="the run folder (run_dir=PATH works too)")
    p.add_argument("--format", choices=FORMATS, default="jsonl", help="jsonl (default) or csv")
    p.add_argument("--out", default="-", help="the file to write (default -: stdout)")
    p.add_argument("--answered-only", action="store_true", help="only answered pairs (not the skipped ones)")
    p.add_argument("--sources", default="", help="comma-separated sources to keep (synthetic,human,drex)")
    p.add_argument("--with-trajectories", action="store_true", help="also the per-step arrays (jsonl only)")
    p.add_argument("--allow-unfinished", action="store_true", help="export a run that has not finished")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    return cli_main(_run, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
