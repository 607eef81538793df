"""A TorchRL collector that gathers real transitions *and* CEM candidates.

:class:`PlanningCollector` subclasses :class:`torchrl.collectors.Collector`. Its
policy is a :class:`~moprl.planning.CEMPlanner`, wrapped in a
:class:`CandidateRecorder` that, in each episode of each env, draws
``t_keep ~ U{1..T}`` and asks the planner to record its candidates at that step
(the paper's Algorithm 1; ``keep_steps > 1`` draws that many distinct steps per
episode, an extension that spreads the queries over more start states). Each
batch the collector returns is handed on as usual (and, if given, written to
the transitions buffer); the candidates recorded during the batch go to the
candidates buffer.

The candidates buffer holds *candidate items* (``../DESIGN.md``): batch ``[]``
per item, with ``OBS [H, D]``, ``ACTION [H, A]``, ``REWARD_HAT [H]``,
``CEM_ITER``, ``IS_ELITE``, ``MODEL_RETURN``, ``START_OBS [D]`` from the planner,
plus ``EPISODE_ID`` (the collector's trajectory id, offset by the checkpointed
episode counter so that it stays unique across resumes), ``STEP_ID`` (0-based
step of the episode), ``START_ID`` (one id per env and planning call: candidates
with the same ``START_ID`` share their start state) and ``POLICY_VERSION``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase

from moprl import keys

__all__ = ["CandidateRecorder", "PlanningCollector"]


def check_keep_steps(keep_steps: int, episode_length: int) -> None:
    """Raises ``ValueError`` unless ``keep_steps`` is an int in ``[1, episode_length]``."""
    if isinstance(keep_steps, bool) or not isinstance(keep_steps, int) or not 1 <= keep_steps <= episode_length:
        raise ValueError(f"keep_steps must be an int in [1, episode_length={episode_length}], got {keep_steps!r}")


class CandidateRecorder(TensorDictModuleBase):
    """Wraps a recording planner: picks ``t_keep`` per episode and keeps the candidates.

    It tracks each env's episode through the collector's trajectory ids: a new id
    starts a new episode, resets the step counter and the planner's warm start,
    and draws a new ``t_keep``. At ``t_keep`` it arms the planner's recording for
    that call and stores what the planner kept for the envs at their ``t_keep``.

    Args:
        planner: a planner with ``record_next_call(m_keep)`` and
            ``pop_candidates()`` (:class:`~moprl.planning.CEMPlanner`).
        m_keep: trajectories kept per CEM iteration.
        episode_length: ``T``; ``t_keep`` is drawn uniformly in ``{1..T}``.
        generator: the generator for ``t_keep``.
        traj_key: the collector's trajectory-id key.
        keep_steps: distinct ``t_keep`` steps drawn per episode (the paper: 1).
            Each recorded step gets its own ``START_ID``; the query selector
            pairs candidates within a start and ranks the pairs of all starts.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.planning import CEMPlanner
        >>> from moprl.testing import make_toy_model_env
        >>> planner = CEMPlanner(make_toy_model_env(), 4, 2, 16, 4)
        >>> rec = CandidateRecorder(planner, m_keep=2, episode_length=1)
        >>> td = TensorDict({keys.OBS: torch.zeros(3, 2), keys.TRAJ_IDS: torch.arange(3)}, [3])
        >>> _ = rec(td)
        >>> rec.pop_pending().shape  # 3 envs x 2 iterations x m_keep 2
        torch.Size([12])
    """

    def __init__(
        self,
        planner: TensorDictModuleBase,
        m_keep: int,
        episode_length: int,
        generator: torch.Generator | None = None,
        traj_key: NestedKey = keys.TRAJ_IDS,
        keep_steps: int = 1,
    ) -> None:
        super().__init__()
        if not isinstance(m_keep, int) or m_keep < 1:
            raise ValueError(f"m_keep must be an int >= 1, got {m_keep!r}")
        if not isinstance(episode_length, int) or episode_length < 1:
            raise ValueError(f"episode_length must be an int >= 1, got {episode_length!r}")
        check_keep_steps(keep_steps, episode_length)
        for attr in ("record_next_call", "pop_candidates"):
            if not hasattr(planner, attr):
                raise TypeError(f"planner must define {attr}() to record candidates")
        self.planner = planner
        self.in_keys = list(planner.in_keys)
        self.out_keys = list(planner.out_keys)
        self.m_keep = m_keep
        self.episode_length = episode_length
        self.generator = generator
        self.traj_key = traj_key
        self.keep_steps = keep_steps
        self.policy_version = 0
        self.reset_state()

    def reset_state(self) -> None:
        """Forgets the episodes in progress and any pending candidates."""
        self._last_traj: torch.Tensor | None = None
        self._step: torch.Tensor | None = None
        self._t_keep: torch.Tensor | None = None
        self._pending: list[TensorDictBase] = []
        self._next_start_id = 0
        self.episode_offset = 0
        self._next_episode_id = 0
        self.num_recorded_calls = 0

    def state_dict_counters(self) -> dict[str, int]:
        """Counters to checkpoint (the next start id, the next episode id and the policy version)."""
        return {"next_start_id": self._next_start_id, "policy_version": self.policy_version,
                "next_episode_id": self._next_episode_id}

    def load_counters(self, counters: dict[str, int]) -> None:
        """Restores :meth:`state_dict_counters` into a fresh collector's recorder.

        ``EPISODE_ID`` is the collector's trajectory id plus ``next_episode_id``,
        so the ids of a resumed run's episodes continue after the stored ones
        (a new collector's trajectory ids start again at 0).
        """
        self._next_start_id = int(counters["next_start_id"])
        self.policy_version = int(counters["policy_version"])
        self.episode_offset = self._next_episode_id = int(counters.get("next_episode_id", 0))

    def episode_ids(self, traj_ids: torch.Tensor) -> torch.Tensor:
        """The global episode ids (``EPISODE_ID``) of the collector's trajectory ids."""
        return traj_ids + self.episode_offset

    def _track(self, traj: torch.Tensor) -> torch.Tensor:
        if self._last_traj is None or self._last_traj.shape != traj.shape:
            new = torch.ones_like(traj, dtype=torch.bool)
            self._step = torch.zeros_like(traj)
            self._t_keep = torch.zeros(*traj.shape, self.keep_steps, dtype=traj.dtype)
        else:
            new = traj != self._last_traj
        self._step = torch.where(new, torch.zeros_like(self._step), self._step + 1)
        self._t_keep = torch.where(new.unsqueeze(-1), self._draw_t_keep(traj.shape), self._t_keep)
        self._last_traj = traj.clone()
        return new

    def _draw_t_keep(self, shape: torch.Size) -> torch.Tensor:
        """``keep_steps`` distinct steps in ``{0..T-1}`` per env, ``[*shape, keep_steps]``."""
        if self.keep_steps == 1:  # the paper's single draw (and the generator stream of earlier runs)
            return torch.randint(0, self.episode_length, shape, generator=self.generator).unsqueeze(-1)
        scores = torch.rand(*shape, self.episode_length, generator=self.generator)
        return scores.argsort(-1)[..., : self.keep_steps]

    def _recording(self) -> torch.Tensor:
        """True for the envs whose current step is one of their ``t_keep`` steps."""
        return (self._step.unsqueeze(-1) == self._t_keep).any(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        traj = tensordict.get(self.traj_key, None)
        if traj is None:
            traj = torch.zeros(batch, dtype=torch.int64)
        traj = traj.reshape(-1)
        new = self._track(traj)
        if traj.numel():
            self._next_episode_id = max(self._next_episode_id, int(self.episode_ids(traj).max()) + 1)
        if new.any() and hasattr(self.planner, "reset_warm_start"):
            self.planner.reset_warm_start()
        record = self._recording()
        if record.any():
            self.planner.record_next_call(self.m_keep)
        out = self.planner(tensordict)
        if record.any():
            cands = self.planner.pop_candidates()
            if cands is None:
                raise RuntimeError("the planner was asked to record but returned no candidates")
            per_env = cands.reshape(traj.numel(), -1)[record]  # [b, M]
            b, m = per_env.shape
            start_ids = torch.arange(self._next_start_id, self._next_start_id + b)
            self._next_start_id += b
            per_env.set(keys.EPISODE_ID, self.episode_ids(traj[record]).unsqueeze(-1).expand(b, m).clone())
            per_env.set(keys.STEP_ID, self._step[record].unsqueeze(-1).expand(b, m).clone())
            per_env.set(keys.START_ID, start_ids.unsqueeze(-1).expand(b, m).clone())
            per_env.set(
                keys.POLICY_VERSION, torch.full((b, m), self.policy_version, dtype=torch.int64)
            )
            self._pending.append(per_env.reshape(-1).contiguous())
            self.num_recorded_calls += 1
        return out

    def pop_pending(self) -> TensorDictBase | None:
        """The candidates recorded since the last pop, as items of batch ``[M]``."""
        if not self._pending:
            return None
        out = torch.cat(self._pending, 0) if len(self._pending) > 1 else self._pending[0]
        self._pending = []
        return out


class PlanningCollector(Collector):
    """A TorchRL collector whose policy is a recording planner.

    Each batch (``frames_per_batch`` real steps, e.g. one episode of every env)
    goes to ``transitions`` if given, and is returned as usual. The candidates
    recorded during the batch go to ``candidates``.

    Args:
        create_env_fn: the real env, or a callable that makes it (batched envs
            such as ``SerialEnv`` work: the planner plans all envs in one call).
        planner: a :class:`~moprl.planning.CEMPlanner` (or any planner with
            ``record_next_call`` / ``pop_candidates``).

    Keyword Args:
        frames_per_batch: real env steps per batch.
        total_frames: the total real env steps (``-1``: endless).
        candidates: the replay buffer for candidate items.
        transitions: the replay buffer for real transitions (optional).
        m_keep: trajectories kept per CEM iteration at ``t_keep``.
        episode_length: ``T``, the range of ``t_keep``.
        generator: the generator for ``t_keep``.
        keep_steps: ``t_keep`` steps per episode (see :class:`CandidateRecorder`).
        **kwargs: passed to :class:`torchrl.collectors.Collector`.

    Examples:
        >>> import torch
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from moprl.envs import MazeEnv
        >>> from moprl.planning import CEMPlanner
        >>> from moprl.testing import make_toy_model_env
        >>> planner = CEMPlanner(make_toy_model_env(), 3, 2, 16, 4)
        >>> cands = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
        >>> col = PlanningCollector(MazeEnv(seed=0, stepping="coarse", horizon=4), planner,
        ...     frames_per_batch=4, total_frames=8, candidates=cands, m_keep=2, episode_length=4)
        >>> for batch in col:
        ...     pass
        >>> col.env_steps, len(cands)  # 2 episodes, 1 planning call recorded in each
        (8, 8)
        >>> col.shutdown()
    """

    def __init__(
        self,
        create_env_fn: EnvBase | Callable[[], EnvBase],
        planner: TensorDictModuleBase,
        *,
        frames_per_batch: int,
        total_frames: int = -1,
        candidates: ReplayBuffer,
        transitions: ReplayBuffer | None = None,
        m_keep: int = 10,
        episode_length: int,
        generator: torch.Generator | None = None,
        keep_steps: int = 1,
        **kwargs: Any,
    ) -> None:
        if candidates is None:
            raise ValueError("candidates must be a replay buffer for the planner's candidates")
        recorder = CandidateRecorder(planner, m_keep, episode_length, generator, keep_steps=keep_steps)
        kwargs.setdefault("auto_register_policy_transforms", False)
        kwargs.setdefault("trust_policy", True)
        super().__init__(
            create_env_fn,
            recorder,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            **kwargs,
        )
        self.recorder = recorder
        self.candidates = candidates
        self.transitions = transitions
        # the collector runs the policy once at init as a dry run: forget it
        recorder.reset_state()
        self._env_steps = 0

    @property
    def env_steps(self) -> int:
        """Real env steps taken by this collector (not counting the init dry run)."""
        return self._env_steps

    def rollout(self) -> TensorDictBase:
        batch = super().rollout()
        if batch is None:
            raise RuntimeError("PlanningCollector needs the batch back: do not pass replay_buffer=")
        self._env_steps += batch.numel()
        if self.transitions is not None:
            self.transitions.extend(batch.reshape(-1).exclude(keys.COLLECTOR).clone())
        cands = self.recorder.pop_pending()
        if cands is not None:
            self.candidates.extend(cands)
        # the global episode ids, as in the candidates (they survive a resume)
        batch.set(keys.EPISODE_ID, self.recorder.episode_ids(batch.get(keys.TRAJ_IDS)))
        return batch
