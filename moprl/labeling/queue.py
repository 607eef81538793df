"""The query queue behind a labeling page: pending queries, persisted, and each answer written once.

:class:`QueryQueue` holds the queries a person has not answered yet, one file
per query in ``<directory>/pending/`` (written atomically), so a restarted
process shows the same queries under the same ids. An answer goes straight to
the :class:`~moprl.preferences.dataset.PreferenceDataset` (which persists it
crash-safely) before :meth:`QueryQueue.answer` returns, so an answer that the
page saw acknowledged is on disk. A query id is answered once: a second answer
(a second tab, a double click, a retried request) returns the stored one and
writes nothing. The dataset is the record of what was answered: on start the
queue reads the answered ids from it, and a pending file whose id the dataset
holds (a crash between the dataset write and the file's removal) is dropped.

Query ids are ``<run>-e<episode>-q<index>``: the run's tag and the loop's
``QUERY_ID = (episode, index)``. They never name a file that a request chose:
a request's id is looked up among the queue's own.

Examples:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.labeling.queue import QueryQueue
    >>> from moprl.preferences.dataset import PreferenceDataset
    >>> pairs = TensorDict({keys.OBS: torch.zeros(2, 2, 3, 2),
    ...                     keys.QUERY_ID: torch.tensor([[0, 0], [0, 1]])}, [2])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     queue = QueryQueue(f"{d}/labeling", PreferenceDataset(f"{d}/preferences"), run="demo")
    ...     ids = queue.submit(pairs)
    ...     first, new = queue.answer(ids[0], "left", "alice", shown_at=100.0, answered_at=101.5)
    ...     again, new_again = queue.answer(ids[0], "right", "bob", shown_at=100.0, answered_at=102.0)
    ...     restarted = QueryQueue(f"{d}/labeling", PreferenceDataset(f"{d}/preferences"), run="demo")
    ...     ids, (first.label, new), (again.choice, new_again), restarted.pending_ids()
    (['demo-e0-q0', 'demo-e0-q1'], (1.0, True), ('left', False), ['demo-e0-q1'])
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import threading
import time
import uuid
from pathlib import Path
from typing import Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from moprl import keys
from moprl.files import fsync_dir as _fsync_dir
from moprl.preferences.dataset import PreferenceDataset

__all__ = [
    "CHOICES",
    "Answer",
    "Choice",
    "QueryQueue",
    "format_query_id",
    "parse_query_id",
    "run_tag",
]

#: An answer: the left (first) trajectory is better, the right one, equally good, or skipped.
Choice = Literal["left", "right", "tie", "skip"]
#: Each choice's label (``None``: skipped, stored with mask False).
CHOICES: dict[str, float | None] = {"left": 1.0, "right": 0.0, "tie": 0.5, "skip": None}
#: The labeler id of the skips that a waiting loop's timeout records.
TIMEOUT_LABELER = "timeout"
PENDING_FORMAT = "moprl.pending_query/1"

_ID_RE = re.compile(r"^(?P<run>[A-Za-z0-9_]{1,48})-e(?P<episode>\d{1,9})-q(?P<index>\d{1,6})$")


def run_tag(name: str) -> str:
    """A run's name as the id prefix: letters, digits and ``_`` (others become ``_``), at most 48 characters.

    Examples:
        >>> from moprl.labeling.queue import run_tag
        >>> run_tag("seed0-9d7a774861")
        'seed0_9d7a774861'
    """
    tag = re.sub(r"[^A-Za-z0-9_]", "_", str(name))[-48:]
    return tag or "run"


def format_query_id(run: str, episode: int, index: int) -> str:
    """``<run>-e<episode>-q<index>``."""
    return f"{run}-e{int(episode)}-q{int(index)}"


def parse_query_id(query_id: str, run: str) -> tuple[int, int] | None:
    """``(episode, index)`` of a well-formed id of run ``run``, else ``None``.

    Examples:
        >>> from moprl.labeling.queue import parse_query_id
        >>> parse_query_id("demo-e3-q1", "demo"), parse_query_id("../etc/passwd", "demo")
        ((3, 1), None)
    """
    m = _ID_RE.match(query_id) if isinstance(query_id, str) else None
    if m is None or m.group("run") != run:
        return None
    return int(m.group("episode")), int(m.group("index"))


@dataclasses.dataclass(frozen=True)
class Answer:
    """One stored answer.

    Attributes:
        query_id: the query's id.
        choice: ``"left"``, ``"right"``, ``"tie"`` or ``"skip"``.
        labeler_id: who answered (the name the page asked for; ``"timeout"`` for a timeout's skip).
        shown_at: unix time the page showed the query (``None``: never shown, a timeout).
        answered_at: unix time of the answer (the click or key press).
        recorded_at: unix time the dataset held it (``None``: read back from the dataset after a restart).
        position: the pair's position in the dataset (``PREF_INDEX``).
    """

    query_id: str
    choice: Choice
    labeler_id: str
    shown_at: float | None
    answered_at: float
    recorded_at: float | None
    position: int

    @property
    def label(self) -> float | None:
        """1.0 left, 0.0 right, 0.5 tie, ``None`` skipped."""
        return CHOICES[self.choice]

    @property
    def answered(self) -> bool:
        """Whether it carries a label (not skipped)."""
        return self.choice != "skip"


def _choice_of(label: float, mask: bool) -> Choice:
    if not mask:
        return "skip"
    return "left" if label == 1.0 else ("right" if label == 0.0 else "tie")


class QueryQueue:
    """Pending queries of one run, persisted; answers go to the dataset exactly once.

    Thread-safe: a labeling server answers from its threads while the loop submits and waits.

    Args:
        directory: the queue's folder (created); pending queries live in ``directory/pending``.
        dataset: the run's preference dataset, which receives every answer.
        run: the run's tag (letters, digits, ``_``; see :func:`run_tag`), the ids' prefix.
        source: the dataset source of the answers (``"human"``).
        query_key: the pairs' query-id key (``[N, 2]``: episode, index).
    """

    def __init__(self, directory: str | os.PathLike, dataset: PreferenceDataset, run: str = "run",
                 source: str = "human", query_key: NestedKey = keys.QUERY_ID) -> None:
        if run_tag(run) != run:
            raise ValueError(f"run must hold only letters, digits and '_' (at most 48), got {run!r}; see run_tag")
        self.directory = Path(directory)
        self.pending_dir = self.directory / "pending"
        self.pending_dir.mkdir(parents=True, exist_ok=True)
        self.dataset = dataset
        self.run = run
        self.source = source
        self.query_key = query_key
        self._cond = threading.Condition(threading.RLock())
        self._pending: dict[str, TensorDictBase] = {}
        self._submitted_at: dict[str, float] = {}
        self._answers: dict[str, Answer] = {}
        self._events: list[str] = []  # ids answered by this process, in answer order
        self._rows: dict[str, TensorDictBase] = {}  # the labelled pairs answered by this process
        self._loop_state: Literal["planning", "waiting"] = "planning"
        self._version = 0  # counts the changes a page shows (queries queued or answered, the loop's state)
        self._listeners: list = []
        self._load()

    @property
    def loop_state(self) -> Literal["planning", "waiting"]:
        """What the loop does now, for the page: ``"planning"``, or ``"waiting"`` for this episode's answers."""
        return self._loop_state

    @loop_state.setter
    def loop_state(self, value: Literal["planning", "waiting"]) -> None:
        with self._cond:
            self._loop_state = value
            self._changed()

    @property
    def version(self) -> int:
        """A counter of the changes a page shows (see :meth:`wait_for_change`)."""
        with self._cond:
            return self._version

    def _changed(self) -> None:
        self._version += 1
        self._cond.notify_all()

    def wait_for_change(self, version: int, timeout_s: float) -> int:
        """Blocks until :attr:`version` differs from ``version`` (or ``timeout_s`` passes); the version then.

        A page long-polls with it, so that new queries show at once.
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._version == version:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            return self._version

    def on_submit(self, listener) -> None:
        """Calls ``listener(qid, pair)`` for every query queued from now on, and now for those pending.

        A labeling server renders a query's frames as soon as it is queued (``QueryRenderer.prepare``).
        The listener runs in the submitting thread: it must return quickly.
        """
        with self._cond:
            self._listeners.append(listener)
            pending = list(self._pending.items())
        for qid, pair in sorted(pending, key=lambda item: parse_query_id(item[0], self.run)):
            listener(qid, pair)

    def wake(self) -> None:
        """Ends every :meth:`wait_for_change` now (a server that stops)."""
        with self._cond:
            self._changed()

    # ------------------------------------------------------------------ loading
    def _load(self) -> None:
        held = self.dataset.query_ids()
        if held:
            stored = self.dataset.as_tensordict(sources=[self.source])
            if self.query_key in stored.keys(include_nested=True):
                names = self.dataset.labeler_ids
                shown = stored.get(keys.PREF_SHOWN_TIME) if keys.PREF_SHOWN_TIME in stored.keys() else None
                for row, (ep, idx) in enumerate(stored.get(self.query_key).tolist()):
                    qid = format_query_id(self.run, ep, idx)
                    s = float(shown[row]) if shown is not None else float("nan")
                    self._answers[qid] = Answer(
                        qid, _choice_of(float(stored.get(keys.PREF_LABEL)[row]), bool(stored.get(keys.PREF_MASK)[row])),
                        names[int(stored.get(keys.PREF_LABELER)[row])], None if math.isnan(s) else s,
                        float(stored.get(keys.PREF_TIME)[row]), None, int(stored.get(keys.PREF_INDEX)[row]))
        for path in sorted(self.pending_dir.glob("*.pt")):
            qid = path.stem
            if parse_query_id(qid, self.run) is None:
                continue  # another run's file, or not ours: left alone
            if qid in self._answers:
                path.unlink(missing_ok=True)  # answered, then killed before the file went
                continue
            blob = torch.load(path, weights_only=True, map_location="cpu")
            if not isinstance(blob, dict) or blob.get("format") != PENDING_FORMAT or blob.get("query_id") != qid:
                raise RuntimeError(f"{str(path)!r} is not a {PENDING_FORMAT} file of query {qid!r}")
            self._pending[qid] = TensorDict(blob["data"], batch_size=[])
            self._submitted_at[qid] = float(blob["submitted_at"])

    def _write_pending(self, qid: str, pair: TensorDictBase, submitted_at: float) -> None:
        final = self.pending_dir / f"{qid}.pt"  # qid is one of ours (format_query_id), never a request's
        tmp = self.pending_dir / f".{qid}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
        with open(tmp, "wb") as f:
            torch.save({"format": PENDING_FORMAT, "query_id": qid, "submitted_at": submitted_at,
                        "data": pair.to_dict()}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
        _fsync_dir(self.pending_dir)

    # ------------------------------------------------------------------ the loop's side
    def ids_of(self, pairs: TensorDictBase) -> list[str]:
        """The query ids of ``pairs`` (their ``QUERY_ID`` rows)."""
        if self.query_key not in pairs.keys(include_nested=True):
            raise KeyError(f"pairs lack the query-id key {self.query_key!r} (the loop sets it: (episode, index))")
        return [format_query_id(self.run, e, i) for e, i in pairs.get(self.query_key).tolist()]

    def submit(self, pairs: TensorDictBase) -> list[str]:
        """Queues the pairs that are neither pending nor answered (a pending query keeps what was shown).

        Args:
            pairs: a pairs TensorDict ``[N]`` with ``QUERY_ID``.

        Returns:
            The ``N`` query ids, in order.
        """
        qids = self.ids_of(pairs)
        now = time.time()
        added = []
        with self._cond:
            for row, qid in enumerate(qids):
                if qid in self._answers or qid in self._pending:
                    continue
                pair = pairs[row].detach().to("cpu").clone()
                self._write_pending(qid, pair, now)
                self._pending[qid] = pair
                self._submitted_at[qid] = now
                added.append((qid, pair))
            self._changed()
            listeners = list(self._listeners)
        for qid, pair in added:
            for listener in listeners:
                listener(qid, pair)
        return qids

    def wait(self, qids: list[str], timeout_s: float | None = None, slice_s: float = 0.25) -> bool:
        """Blocks until every one of ``qids`` is answered (or skipped), or ``timeout_s`` passes.

        Returns:
            Whether all were answered.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while not all(q in self._answers for q in qids):
                left = slice_s if deadline is None else min(slice_s, deadline - time.monotonic())
                if left <= 0:
                    return False
                self._cond.wait(left)  # in slices, so that Ctrl-C gets through
        return True

    def expire(self, qids: list[str]) -> list[Answer]:
        """Records the pending ones of ``qids`` as skipped by :data:`TIMEOUT_LABELER` (a waiting loop's timeout)."""
        out = []
        with self._cond:
            for qid in qids:
                if qid in self._pending:
                    out.append(self._record(qid, "skip", TIMEOUT_LABELER, None, time.time()))
        return out

    def answered_since(self, cursor: int) -> tuple[list[str], int]:
        """The ids answered by this process after event ``cursor``, and the new cursor."""
        with self._cond:
            return list(self._events[cursor:]), len(self._events)

    def labelled_rows(self, qids: list[str]) -> TensorDictBase:
        """The labelled pairs ``[K]`` of ``qids`` answered by this process (``PREF_LABEL``, ``PREF_MASK``, times)."""
        with self._cond:
            return torch.stack([self._rows[q] for q in qids], 0)

    # ------------------------------------------------------------------ the page's side
    def pending_ids(self) -> list[str]:
        """The unanswered query ids, oldest episode first, then by index."""
        with self._cond:
            return sorted(self._pending, key=lambda q: parse_query_id(q, self.run))

    @property
    def num_pending(self) -> int:
        with self._cond:
            return len(self._pending)

    @property
    def num_answered(self) -> int:
        """Answers stored (skips included), this process's and those read back from the dataset."""
        with self._cond:
            return len(self._answers)

    def pair(self, qid: str) -> TensorDictBase | None:
        """The pending pair of ``qid`` (batch ``[]``), else the pair this process saw answered, else ``None``."""
        with self._cond:
            return self._pending.get(qid, self._rows.get(qid))

    def get_answer(self, qid: str) -> Answer | None:
        with self._cond:
            return self._answers.get(qid)

    def answer(self, qid: str, choice: Choice, labeler_id: str, shown_at: float | None,
               answered_at: float) -> tuple[Answer, bool]:
        """Stores an answer once: the dataset holds it before this returns.

        Args:
            qid: the query id.
            choice: ``"left"``, ``"right"``, ``"tie"`` or ``"skip"``.
            labeler_id: who answered.
            shown_at: unix time the query was shown (``None``: unknown).
            answered_at: unix time of the answer.

        Returns:
            ``(answer, new)``: the stored answer, and whether this call stored it (``False``: the
            query was answered before, and nothing was written).

        Raises:
            KeyError: ``qid`` is neither pending nor answered.
            ValueError: an unknown choice or an empty labeler id.
        """
        if choice not in CHOICES:
            raise ValueError(f"choice must be one of {sorted(CHOICES)}, got {choice!r}")
        if not isinstance(labeler_id, str) or not labeler_id:
            raise ValueError("labeler_id must be a non-empty str")
        with self._cond:
            held = self._answers.get(qid)
            if held is not None:
                return held, False
            if qid not in self._pending:
                raise KeyError(qid)
            return self._record(qid, choice, labeler_id, shown_at, answered_at), True

    def _record(self, qid: str, choice: Choice, labeler_id: str, shown_at: float | None,
                answered_at: float) -> Answer:
        pair = self._pending[qid]
        label = CHOICES[choice]
        row = pair.clone()
        row.set(keys.PREF_LABEL, torch.tensor(0.5 if label is None else label, dtype=torch.float32))
        row.set(keys.PREF_MASK, torch.tensor(label is not None))
        row.set(keys.PREF_TIME, torch.tensor(float(answered_at), dtype=torch.float64))
        row.set(keys.PREF_SHOWN_TIME, torch.tensor(float("nan") if shown_at is None else float(shown_at),
                                                   dtype=torch.float64))
        self.dataset.append(row.unsqueeze(0), source=self.source, labeler_id=labeler_id)
        position = self.dataset.query_ids()[parse_query_id(qid, self.run)]
        ans = Answer(qid, choice, labeler_id, shown_at, float(answered_at), time.time(), position)
        self._answers[qid] = ans
        self._rows[qid] = row
        self._events.append(qid)
        del self._pending[qid]
        self._submitted_at.pop(qid, None)
        (self.pending_dir / f"{qid}.pt").unlink(missing_ok=True)
        self._changed()
        return ans
