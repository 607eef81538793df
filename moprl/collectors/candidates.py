"""The worker side of multi-worker planning collection: worker ids, candidate emission, and the sink.

Every worker runs a plain :class:`torchrl.collectors.Collector` whose policy is
an :class:`EmittingCandidateRecorder`, and whose env carries a
:class:`WorkerIdTransform`. The recorded candidates travel inside the batch (by
default only at the steps that recorded them), and in the main process a
:class:`CandidateSink` writes transitions and candidates into their replay
buffers. :func:`moprl.collectors.distributed.make_planning_collector` puts the
pieces together; see its module for the data path.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Literal

import torch
from tensordict import NestedKey, NonTensorData, NonTensorStack, TensorDictBase, is_non_tensor
from tensordict.nn import TensorDictModuleBase
from torchrl.data import ReplayBuffer, Unbounded
from torchrl.envs import EnvBase, Transform, TransformedEnv

from moprl import keys
from moprl.collectors.planning import CandidateRecorder

__all__ = ["CandidateSink", "EmittingCandidateRecorder", "WorkerIdTransform"]

CandidateLayout = Literal["sparse", "dense"]
#: seeds of worker ``w``: ``seed * _SEED_STRIDE + 2 * w`` (the env seeds use the same stride)
_SEED_STRIDE = 1_000_003


class WorkerIdTransform(Transform):
    """Writes a constant worker id into every reset and step of an env.

    Args:
        worker_id: the id (an int >= 0).
        out_key: where it goes.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from moprl import keys
        >>> from moprl.envs import MazeEnv
        >>> env = TransformedEnv(MazeEnv(seed=0, stepping="coarse", horizon=3), WorkerIdTransform(4))
        >>> env.rollout(2)[keys.WORKER_ID].tolist()
        [4, 4]
    """

    def __init__(self, worker_id: int, out_key: NestedKey = keys.WORKER_ID) -> None:
        if not isinstance(worker_id, int) or isinstance(worker_id, bool) or worker_id < 0:
            raise ValueError(f"worker_id must be an int >= 0, got {worker_id!r}")
        super().__init__(in_keys=[], out_keys=[out_key])
        self.worker_id = worker_id

    def _value(self, td: TensorDictBase) -> torch.Tensor:
        return torch.full(td.batch_size, self.worker_id, dtype=torch.int64, device=td.device)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_keys[0], self._value(next_tensordict))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=observation_spec.shape, dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec


class _WorkerEnvFactory:
    """A picklable ``make_env`` for worker ``worker_id``: its own seed and a :class:`WorkerIdTransform`."""

    def __init__(self, make_env: Callable[..., EnvBase], worker_id: int, seed: int | None) -> None:
        self.make_env = make_env
        self.worker_id = worker_id
        self.seed = seed

    def __call__(self, **kwargs: Any) -> EnvBase:
        if self.seed is not None:
            kwargs.setdefault("seed", self.seed)
        return TransformedEnv(self.make_env(**kwargs), WorkerIdTransform(self.worker_id))


class EmittingCandidateRecorder(CandidateRecorder):
    """A :class:`~moprl.collectors.CandidateRecorder` that puts its candidates into the batch.

    At every call it writes ``mask_key`` (``[*B]``, true at ``t_keep``) and
    ``candidates_key``, in one of two layouts:

    * ``"sparse"`` (the default): a non-tensor entry of batch ``[*B]`` whose
      element for an env is the planning call's kept items (a tensordict of
      batch ``[M]``) where that env recorded, and ``None`` elsewhere. A step
      without candidates carries no candidate tensors. The collector stacks
      the entries into a :class:`~tensordict.NonTensorStack`; its collector
      must run with ``use_buffers=False``.
    * ``"dense"``: a sub-tensordict of batch ``[*B, M]``, zeros where nothing
      was recorded: a fixed structure at every step, for transports that
      receive into a preallocated buffer (gloo).

    A TorchRL collector carries both keys to the main process with the rest of
    the batch, where a :class:`CandidateSink` stores them. ``M`` is fixed by
    the planner (``m_keep`` per CEM iteration). With ``dry_run`` (the default)
    the first call is taken for the collector's dry run (a TorchRL collector
    with ``use_buffers=True`` makes one): it plans once with recording on to
    learn ``M`` and the item layout, counts as no episode step and emits
    nothing. A collector with ``use_buffers=False`` makes no dry run: give it a
    sparse recorder with ``dry_run=False``, whose first call is a real step.

    It also writes ``time_key``: the wall time of the planning call, in
    seconds, for the per-step planning time of remote workers.

    The policy version is a registered buffer, so a weight sync carries it.

    Args:
        planner: a planner with ``record_next_call`` / ``pop_candidates``.
        m_keep: trajectories kept per CEM iteration at ``t_keep``.
        episode_length: ``T``; ``t_keep`` is drawn uniformly in ``{1..T}``.
        generator: the generator for ``t_keep`` (replaced once the worker id is known).

    Keyword Args:
        keep_steps: ``t_keep`` steps per episode (see :class:`~moprl.collectors.CandidateRecorder`).
        seed: the base seed of the per-worker generators: on the first call that
            carries ``worker_key``, ``t_keep`` and the planner's noise are reseeded
            from ``seed`` and the worker id.
        traj_key: the collector's trajectory-id key.
        worker_key: the worker-id key in the input (see :class:`WorkerIdTransform`).
        candidates_key: where the candidates go.
        mask_key: where the recording mask goes.
        time_key: where the planning wall time goes.
        layout: ``"sparse"`` or ``"dense"`` (see above).
        dry_run: whether the first call is the collector's dry run (the dense
            layout needs it, to learn the item layout).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.planning import CEMPlanner
        >>> from moprl.testing import make_toy_model_env
        >>> rec = EmittingCandidateRecorder(CEMPlanner(make_toy_model_env(), 3, 2, 16, 4), 2, 1)
        >>> td = TensorDict({keys.OBS: torch.zeros(3, 2), keys.TRAJ_IDS: torch.arange(3)}, [3])
        >>> _ = rec(td.clone())  # the first call is the dry run
        >>> out = rec(td)
        >>> [c.batch_size for c in out[keys.CANDIDATES]], out[keys.CANDIDATE_MASK].tolist()
        ([torch.Size([4]), torch.Size([4]), torch.Size([4])], [True, True, True])
        >>> list(rec(td)[keys.CANDIDATES])  # the next step of the same episodes records nothing
        [None, None, None]
        >>> rec.policy_version += 1  # a buffer: weight syncs carry it to the workers
        >>> td[keys.TRAJ_IDS] = torch.arange(3, 6)  # new episodes, recorded at their first step again
        >>> int(rec.version), rec(td)[keys.CANDIDATES][0][keys.POLICY_VERSION][0].item()
        (1, 1)
    """

    def __init__(
        self,
        planner: TensorDictModuleBase,
        m_keep: int,
        episode_length: int,
        generator: torch.Generator | None = None,
        *,
        keep_steps: int = 1,
        seed: int = 0,
        traj_key: NestedKey = keys.TRAJ_IDS,
        worker_key: NestedKey = keys.WORKER_ID,
        candidates_key: NestedKey = keys.CANDIDATES,
        mask_key: NestedKey = keys.CANDIDATE_MASK,
        time_key: NestedKey = keys.PLAN_TIME,
        layout: CandidateLayout = "sparse",
        dry_run: bool = True,
    ) -> None:
        if not isinstance(seed, int) or isinstance(seed, bool):
            raise TypeError(f"seed must be an int, got {seed!r}")
        if layout not in ("sparse", "dense"):
            raise ValueError(f"layout must be 'sparse' or 'dense', got {layout!r}")
        if layout == "dense" and not dry_run:
            raise ValueError("the dense layout learns its item layout from the collector's dry run: dry_run=True")
        super().__init__(planner, m_keep, episode_length, generator, traj_key, keep_steps=keep_steps)
        self.seed = seed
        self.worker_key = worker_key
        self.candidates_key = candidates_key
        self.mask_key = mask_key
        self.time_key = time_key
        self.layout: CandidateLayout = layout
        self.out_keys = [*self.out_keys, candidates_key, mask_key, time_key]
        self.worker_id: int | None = None
        self._template: TensorDictBase | None = None
        self._awaiting_dry_run = bool(dry_run)

    @property
    def policy_version(self) -> int:
        """The version of the weights this recorder plans with (the ``version`` buffer)."""
        return int(self.version)

    @policy_version.setter
    def policy_version(self, value: int) -> None:
        if "version" not in self._buffers:
            self.register_buffer("version", torch.tensor(int(value), dtype=torch.int64))
        else:
            self.version.fill_(int(value))

    def _maybe_fork(self, tensordict: TensorDictBase) -> None:
        wid = tensordict.get(self.worker_key, None)
        if wid is None:
            return
        w = int(wid.reshape(-1)[0])
        if w == self.worker_id:
            return
        self.worker_id = w
        base = self.seed * _SEED_STRIDE + 2 * w
        self.generator = torch.Generator().manual_seed(base % 2**63)
        if hasattr(self.planner, "generator"):
            self.planner.generator = torch.Generator().manual_seed((base + 1) % 2**63)

    def _probe(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The first call (the collector's dry run): plans once, recorded, to learn ``M``."""
        self.planner.record_next_call(self.m_keep)
        out = self.planner(tensordict)
        cands = self.planner.pop_candidates()
        if cands is None:
            raise RuntimeError("the planner was asked to record but returned no candidates")
        item = cands.reshape(-1, cands.shape[-1])[0].clone().zero_()
        m = item.shape[0]
        for key in (keys.EPISODE_ID, keys.STEP_ID, keys.START_ID, keys.POLICY_VERSION):
            item.set(key, torch.zeros(m, dtype=torch.int64))
        self._template = item
        self._awaiting_dry_run = False
        if hasattr(self.planner, "reset_warm_start"):
            self.planner.reset_warm_start()
        return out

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._maybe_fork(tensordict)
        batch = tensordict.batch_size
        n = batch.numel()
        t0 = time.perf_counter()
        if self._awaiting_dry_run:  # the dry run: not part of any episode, nothing recorded
            out = self._probe(tensordict)
            record = torch.zeros(n, dtype=torch.bool)
        else:
            out = super().forward(tensordict)
            record = self._recording().reshape(n)
        elapsed = time.perf_counter() - t0
        pending = self.pop_pending()
        if pending is not None:
            pending = pending.reshape(int(record.sum()), -1)  # [b, M]
        if self.layout == "sparse":
            out.set(self.candidates_key, _per_env_entry(_spread(pending, record), batch))
        else:
            m = self._template.shape[0]
            full = self._template.expand(n, m).clone()
            if pending is not None:
                full[record] = pending
            out.set(self.candidates_key, full.reshape(*batch, m))
        out.set(self.mask_key, record.reshape(batch).clone())
        out.set(self.time_key, torch.full(batch, elapsed, dtype=torch.float32))
        return out


def _spread(pending: TensorDictBase | None, record: torch.Tensor) -> list[TensorDictBase | None]:
    """One entry per env: its ``[M]`` recorded items, or ``None`` where it recorded nothing."""
    rows = iter(pending.unbind(0)) if pending is not None else iter(())
    return [next(rows) if r else None for r in record.tolist()]


def _per_env_entry(objs: list[Any], batch: torch.Size) -> TensorDictBase:
    """A non-tensor entry of batch ``batch`` whose elements are ``objs`` (row-major)."""
    if len(batch) == 0:
        return NonTensorData(objs[0])
    nested: list[Any] = objs
    for d in reversed(batch[1:]):
        nested = [nested[i : i + d] for i in range(0, len(nested), d)]
    return NonTensorStack.from_list(nested)


class CandidateSink:
    """A collector ``postproc`` that stores a batch's candidates and transitions in the main process.

    For each batch it gives each ``(worker, trajectory)`` pair a global
    ``EPISODE_ID`` (kept while the episode runs on into the next batch) and
    each recorded planning call a global ``START_ID``, then extends
    ``candidates`` with the recorded items (``WORKER_ID``, ``EPISODE_ID``,
    ``START_ID`` set) and ``transitions`` with the real steps. It returns the
    batch without the candidate keys and with ``EPISODE_ID`` per step. It
    reads either layout of :class:`EmittingCandidateRecorder`.

    Each batch is written whole by this process, so buffers only ever hold
    complete items, and their length advances only after the write.

    Args:
        candidates: the candidate buffer.
        transitions: the transitions buffer (``None``: not stored).

    Keyword Args:
        next_start_id: the first ``START_ID`` to hand out (restore it on resume).
        next_episode_id: the first ``EPISODE_ID`` to hand out.
        candidates_key: see :class:`EmittingCandidateRecorder`.
        mask_key: see :class:`EmittingCandidateRecorder`.
        worker_key: the worker-id key.
        traj_key: the collector's trajectory-id key.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from moprl import keys
        >>> cands = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
        >>> sink = CandidateSink(cands, None)
        >>> items = TensorDict({keys.MODEL_RETURN: torch.ones(2, 3, 4)}, [2, 3, 4])
        >>> batch = TensorDict({keys.CANDIDATES: items, keys.CANDIDATE_MASK: torch.tensor([[1, 0, 0], [0, 1, 0]]).bool(),
        ...     keys.WORKER_ID: torch.tensor([[0] * 3, [1] * 3]), keys.TRAJ_IDS: torch.zeros(2, 3).long()}, [2, 3])
        >>> out = sink(batch)
        >>> len(cands), cands[:][keys.START_ID].unique().tolist(), out[keys.EPISODE_ID].tolist()
        (8, [0, 1], [[0, 0, 0], [1, 1, 1]])
    """

    def __init__(
        self,
        candidates: ReplayBuffer,
        transitions: ReplayBuffer | None = None,
        *,
        next_start_id: int = 0,
        next_episode_id: int = 0,
        candidates_key: NestedKey = keys.CANDIDATES,
        mask_key: NestedKey = keys.CANDIDATE_MASK,
        worker_key: NestedKey = keys.WORKER_ID,
        traj_key: NestedKey = keys.TRAJ_IDS,
    ) -> None:
        if candidates is None:
            raise ValueError("candidates must be a replay buffer")
        self.candidates = candidates
        self.transitions = transitions
        self.next_start_id = int(next_start_id)
        self.next_episode_id = int(next_episode_id)
        self.candidates_key = candidates_key
        self.mask_key = mask_key
        self.worker_key = worker_key
        self.traj_key = traj_key
        self._episodes: dict[int, dict[int, int]] = {}  # worker -> trajectory id -> episode id
        self.num_batches = 0

    def state_dict(self) -> dict[str, int]:
        """The id counters to checkpoint."""
        return {"next_start_id": self.next_start_id, "next_episode_id": self.next_episode_id}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Restores :meth:`state_dict` (missing counters are left as they are)."""
        self.next_start_id = int(state.get("next_start_id", self.next_start_id))
        self.next_episode_id = int(state.get("next_episode_id", self.next_episode_id))

    def _episode_ids(self, worker: torch.Tensor, traj: torch.Tensor) -> torch.Tensor:
        pairs, inverse = torch.stack([worker, traj], -1).unique(dim=0, return_inverse=True)
        seen: dict[int, dict[int, int]] = {}
        ids = []
        for w, t in pairs.tolist():
            gid = self._episodes.get(w, {}).get(t)
            if gid is None:
                gid = self.next_episode_id
                self.next_episode_id += 1
            seen.setdefault(w, {})[t] = gid
            ids.append(gid)
        # an episode that goes on runs into its worker's very next batch: keep each worker's last ones
        self._episodes.update(seen)
        return torch.tensor(ids, dtype=torch.int64)[inverse]

    @staticmethod
    def _recorded(entry: Any, mask: torch.Tensor) -> TensorDictBase:
        """The items of the recorded steps, ``[b, M]``, from the sparse or the dense layout."""
        if not is_non_tensor(entry):
            return entry[mask].clone()
        objs = entry.tolist()
        picked = [objs[i] for i in mask.nonzero().squeeze(-1).tolist()]
        if any(o is None for o in picked):
            raise ValueError("a step marked as recorded carries no candidates")
        return torch.stack(picked, 0).clone()

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.candidates_key not in batch.keys(True) or self.mask_key not in batch.keys(True):
            raise KeyError(
                f"the batch has no {self.candidates_key!r} / {self.mask_key!r}: is the policy an "
                "EmittingCandidateRecorder?"
            )
        batch = batch.copy()
        batch.names = None
        shape = batch.batch_size
        flat = batch.reshape(-1)
        n = flat.batch_size[0]
        worker = flat.get(self.worker_key, None)
        worker = torch.zeros(n, dtype=torch.int64) if worker is None else worker.reshape(n).long()
        traj = flat.get(self.traj_key, None)
        traj = torch.zeros(n, dtype=torch.int64) if traj is None else traj.reshape(n).long()
        episode = self._episode_ids(worker, traj)
        mask = flat.get(self.mask_key).reshape(n).bool()
        clean = batch.exclude(self.candidates_key, self.mask_key)
        clean.set(keys.EPISODE_ID, episode.reshape(shape))
        if self.transitions is not None:
            drop = [keys.COLLECTOR, keys.EPISODE_ID, keys.PLAN_TIME, self.worker_key, (keys.NEXT, self.worker_key)]
            self.transitions.extend(clean.reshape(-1).exclude(*drop).clone())
        if mask.any():
            items = self._recorded(flat.get(self.candidates_key), mask)  # [b, M]
            b, m = items.batch_size
            start = torch.arange(self.next_start_id, self.next_start_id + b)
            items.set(keys.START_ID, start.unsqueeze(-1).expand(b, m).clone())
            items.set(keys.EPISODE_ID, episode[mask].unsqueeze(-1).expand(b, m).clone())
            items.set(keys.WORKER_ID, worker[mask].unsqueeze(-1).expand(b, m).clone())
            self.candidates.extend(items.reshape(-1))
            self.next_start_id += b
        self.num_batches += 1
        return clean


