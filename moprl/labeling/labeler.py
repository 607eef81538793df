"""The labeler behind a labeling page: :class:`WebLabeler`.

A :class:`~moprl.preferences.labelers.Labeler` whose answers come from a
person through a :class:`~moprl.labeling.queue.QueryQueue` (which a labeling
server, :class:`~moprl.labeling.server.LabelingServer`, shows and answers).
Each answer is in the preference dataset before the page is told it was
stored, so the loop finds its pairs stored already and writes nothing more
(it stores only query ids the dataset does not hold).

* Waiting (:meth:`WebLabeler.label`): the queries are queued and the call
  blocks until each is answered or skipped; after ``timeout_s`` the rest are
  recorded as skipped (labeler id ``"timeout"``). A skip is an asked query
  without a label.
* Not waiting (:meth:`WebLabeler.submit` / :meth:`WebLabeler.poll`): the
  queries are queued and the loop goes on; ``poll`` hands over the answers
  given since the last call. Queries still waiting count as asked
  (:attr:`WebLabeler.num_outstanding`).

A person knows no ground truth: :meth:`pop_audit` returns ``None``.

Examples:
    >>> import tempfile, threading, torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.labeling import QueryQueue, WebLabeler
    >>> from moprl.preferences.dataset import PreferenceDataset
    >>> pairs = TensorDict({keys.OBS: torch.zeros(2, 2, 3, 2), keys.QUERY_ID: torch.tensor([[0, 0], [0, 1]])}, [2])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     queue = QueryQueue(f"{d}/labeling", PreferenceDataset(f"{d}/preferences"), run="demo")
    ...     lab = WebLabeler(queue)
    ...     def person():  # answers what the page would show, in order
    ...         for choice in ("right", "skip"):
    ...             while not queue.pending_ids():
    ...                 pass
    ...             queue.answer(queue.pending_ids()[0], choice, "alice", shown_at=1.0, answered_at=2.0)
    ...     threading.Thread(target=person).start()
    ...     out = lab.label(pairs)
    ...     out[keys.PREF_LABEL].tolist(), out[keys.PREF_MASK].tolist(), len(queue.dataset), lab.stats()["num_skipped"]
    ([0.0, 0.5], [True, False], 2, 1)
"""

from __future__ import annotations

import math
import time

import torch
from tensordict import TensorDictBase

from moprl import keys
from moprl.labeling.queue import QueryQueue
from moprl.preferences.labelers import Labeler

__all__ = ["WebLabeler"]


class WebLabeler(Labeler):
    """A person's labels, through a labeling page.

    Args:
        queue: the run's :class:`~moprl.labeling.queue.QueryQueue` (its dataset is the loop's).
        timeout_s: waiting mode: skip the queries still unanswered after this many seconds
            (``None``: wait as long as it takes).
        labeler_id: the id under which the loop would store a pair that the queue did not
            (it stores none in practice; each answer carries the person's name).

    Attributes:
        last_wait_s: how long the last :meth:`label` call waited.
    """

    source = "human"

    def __init__(self, queue: QueryQueue, timeout_s: float | None = None, labeler_id: str = "human") -> None:
        super().__init__(labeler_id=labeler_id)
        if not isinstance(queue, QueryQueue):
            raise TypeError(f"queue must be a QueryQueue, got {type(queue)}")
        if timeout_s is not None and not (isinstance(timeout_s, (int, float)) and timeout_s > 0
                                          and math.isfinite(timeout_s)):
            raise ValueError(f"timeout_s must be a positive number of seconds or None, got {timeout_s!r}")
        if queue.source != self.source:
            raise ValueError(f"the queue stores source {queue.source!r}, a WebLabeler's labels are {self.source!r}")
        self.queue = queue
        self.timeout_s = None if timeout_s is None else float(timeout_s)
        self.last_wait_s = 0.0
        self._cursor = queue.answered_since(0)[1]
        self._handed: set[str] = set()

    def _answers_of(self, qids: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        answers = [self.queue.get_answer(q) for q in qids]
        label = torch.tensor([0.5 if a.label is None else a.label for a in answers], dtype=torch.float32)
        mask = torch.tensor([a.answered for a in answers], dtype=torch.bool)
        return label, mask

    def label(self, pairs: TensorDictBase) -> TensorDictBase:
        """Queues the pairs and waits for their answers (or ``timeout_s``, after which the rest are skipped).

        Args:
            pairs: a pairs TensorDict ``[N]`` with ``QUERY_ID``.

        Returns:
            The pairs with ``PREF_LABEL`` and ``PREF_MASK`` (each answer is in the dataset already).
        """
        out = self._prepare(pairs)
        t0 = time.monotonic()
        qids = self.queue.submit(out)
        self.queue.loop_state = "waiting"
        try:
            if not self.queue.wait(qids, self.timeout_s):
                self.queue.expire(qids)
        finally:
            self.queue.loop_state = "planning"
            self.last_wait_s = time.monotonic() - t0
        self._handed.update(qids)
        label, mask = self._answers_of(qids)
        return self._finish(out, label, mask)

    def submit(self, pairs: TensorDictBase) -> None:
        """Queues the pairs and returns at once (the page shows them; :meth:`poll` collects the answers)."""
        self.queue.submit(self._prepare(pairs))

    def poll(self) -> TensorDictBase | None:
        """The pairs answered (or skipped) since the last call, in answer order; ``None`` if none."""
        fresh, self._cursor = self.queue.answered_since(self._cursor)
        fresh = [q for q in fresh if q not in self._handed]
        if not fresh:
            return None
        self._handed.update(fresh)
        rows = self.queue.labelled_rows(fresh)
        return self._finish(rows, rows.get(keys.PREF_LABEL), rows.get(keys.PREF_MASK))

    @property
    def num_outstanding(self) -> int:
        """Queries queued and not answered yet (the page's waiting count)."""
        return self.queue.num_pending
