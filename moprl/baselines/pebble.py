"""PEBBLE (Lee et al. 2021): SAC with unsupervised pre-training and preference-based reward learning.

Built on moprl's public API (the reward ensemble, the Bradley-Terry trainer,
the labelers, the query scores) and TorchRL (``SACLoss``, ``Collector``,
``TensorDictReplayBuffer`` with ``SliceSampler``). The reference code is
rll-research/BPref; the facts used here are its defaults:

1. **Unsupervised pre-training.** ``random_episodes`` rollouts of uniform
   random actions, then SAC maximising the state entropy: the intrinsic
   reward of a sampled transition is the distance of its state to its
   ``k``-th nearest neighbour (k = 5) among all the states in the buffer
   (:func:`~moprl.baselines.pebble_reward.knn_state_entropy`), divided by a running std
   (:class:`RunningMeanStd`). ``unsup_episodes`` rollouts in all.
2. **Reward learning.** Query pairs are segments of ``segment_len`` steps
   drawn from the *real* replay buffer by a TorchRL
   :class:`~torchrl.data.SliceSampler` (:func:`sample_segment_pairs`). The
   first feedback session draws them uniformly; later ones draw
   ``large_batch × queries`` pairs and keep the ``queries`` with the highest
   ensemble disagreement (std of the members' Bradley-Terry probabilities) or
   entropy (the members' mean binary entropy) (:func:`select_queries`). The
   labeler answers them, and the :class:`~moprl.preferences.trainer.RewardTrainer`
   fits the ensemble (3 members, 3 × 256 LeakyReLU, tanh output:
   :class:`TanhRewardEnsemble`) for up to ``max_reward_epochs`` epochs,
   stopping once its training accuracy exceeds ``reward_accuracy_stop``
   (0.97).
3. **Relabelling.** After every reward update the rewards of every
   transition in the buffer are recomputed (:func:`relabel_rewards`).
4. **Critic reset.** After pre-training the critics are re-initialised and
   the agent takes ``reset_updates`` (100) gradient steps on the relabelled
   buffer before collecting with the learned reward.
5. **Checkpoints.** With a ``checkpoint_dir``, every ``checkpoint_every``
   episodes; :meth:`resume` goes on exactly as the uninterrupted run
   (:mod:`moprl.baselines.pebble_resume`).

Keys. Per moprl's key convention, a segment's ``OBS[t]`` is the state
*reached* after ``ACTION[t]``, so a transition's learned reward is
``r(NEXT_OBS, ACTION)`` and query segments carry ``NEXT_OBS`` under ``OBS``.
The learned reward is stored under ``("next", REWARD_HAT)``; the env's hidden
reward ``("next", "reward")`` is dropped before data reaches the buffer, so
no learning code can read it. Only the labeler (which scores states with the
domain's ground truth) and :meth:`PEBBLE.evaluate` see the ground truth.

The reward pieces (state entropy, the tanh ensemble, relabelling, query
selection) live in :mod:`moprl.baselines.pebble_reward`; they are re-exported
here.

Examples:
    >>> from moprl.baselines.pebble import PEBBLE, knn_state_entropy
    >>> PEBBLE.__name__, knn_state_entropy.__module__
    ('PEBBLE', 'moprl.baselines.pebble_reward')
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from moprl import keys
from moprl.agents import SACAgent
from moprl.algorithms.checkpoint import CheckpointDir
from moprl.algorithms.evaluation import evaluate_policy
from moprl.baselines.pebble_resume import ResumablePEBBLE
from moprl.baselines.pebble_reward import (
    _STRATEGIES,
    LEARNED_REWARD,
    QueryStrategy,
    RunningMeanStd,
    TanhRewardEnsemble,
    _check_pos_int,
    knn_state_entropy,
    predict_rewards,
    relabel_rewards,
    sample_segment_pairs,
    select_queries,
)
from moprl.models import RewardEnsemble
from moprl.preferences.audit import AuditLog
from moprl.preferences.dataset import PreferenceDataset
from moprl.preferences.labelers import Labeler
from moprl.preferences.trainer import RewardTrainer
from moprl.pretrain.warmup import HeldRandomWarmup

__all__ = [  # the reward pieces are re-exported from moprl.baselines.pebble_reward
    "LEARNED_REWARD",
    "PEBBLE",
    "QueryStrategy",
    "RunningMeanStd",
    "TanhRewardEnsemble",
    "knn_state_entropy",
    "predict_rewards",
    "relabel_rewards",
    "sample_segment_pairs",
    "select_queries",
]

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------- the loop
class PEBBLE(ResumablePEBBLE):
    """The PEBBLE loop: unsupervised pre-training, then SAC on a learned, relabelled reward.

    One call of :meth:`train_episode` collects one real episode. The first
    ``unsup_episodes`` are pre-training (of which the first ``random_episodes``
    take uniform random actions); the rest are *training episodes*, counted by
    :attr:`train_episodes`. Feedback sessions happen at the start of training
    episodes ``0, feed_every, 2 feed_every, ...`` until ``max_queries`` queries
    have been asked; each asks ``queries_per_feed``. Agent updates follow each
    episode: ``updates_per_step`` gradient steps per env step, on minibatches
    of ``batch_size`` transitions.

    Args:
        make_env: ``make_env(seed=...)`` returns the real env (batch ``[]``).
        agent: the SAC agent (its reward key must be ``REWARD_HAT``).
        reward_model: the reward ensemble.
        reward_trainer: its trainer; each of its ``train`` calls is one epoch here
            (build it with ``epochs=1``).
        labeler: answers the queries (the synthetic labeler scores the states).
        episode_length: ``T``.
        dataset: persists every labelled pair (optional).
        unsup_episodes: pre-training episodes, random ones included (the paper: 150).
        random_episodes: uniform-random episodes at the very start (BPref: 1000 steps).
        random_action_repeat: steps each random draw of those episodes is held for (1: one draw per
            step, TorchRL's ``init_random_frames``; more: :class:`~moprl.pretrain.warmup.HeldRandomWarmup`).
        buffer_capacity: replay capacity in transitions (default: everything).
        max_train_episodes: the training episodes the default capacity must hold.
        batch_size: SAC minibatch size.
        updates_per_step: gradient steps per env step.
        knn_k: the ``k`` of the state-entropy estimate.
        segment_len: query segment length ``H <= T`` (BPref: 50; the maze: the whole 30-step episode).
        queries_per_feed: queries per feedback session.
        feed_every: training episodes between feedback sessions.
        max_queries: the total query budget.
        query_strategy: ``"disagreement"`` or ``"entropy"`` (or ``"uniform"``)
            for every session after the first, which is uniform (BPref).
        large_batch: candidate pairs drawn per query kept (BPref: 10).
        pool_episodes: draw query segments from the last this-many episodes only
            (BPref: 100); ``None``: from the whole buffer.
        normalize_reward_inputs: z-score the reward's inputs on the buffer (the
            unsupervised data) right before the first reward fit (BPref: no).
        max_reward_epochs: the cap on reward epochs per session (BPref: 200).
        min_reward_epochs: reward epochs per session before the accuracy stop
            applies (BPref: 0). With a few dozen labels one epoch is one Adam
            step, so BPref's stop ends a session after 2 or 3 steps; a floor
            lets the reward fit small label sets.
        reward_accuracy_stop: stop reward training above this training accuracy (BPref: 0.97).
        reset_updates: gradient steps right after the critic reset (BPref: 100).
        success_fn: per-rollout success of an eval rollout ``[B, T]``.
        env_seed: the training env's seed.
        generator: seeds the segment sampler and the SAC replay sampler.
        audit: an :class:`~moprl.preferences.audit.AuditLog` for the labeler's
            ground-truth record of each feedback session (``None``: dropped; nothing here reads it).
        checkpoint_dir: where checkpoints go (``None``: none).
        checkpoint_every: write one after every this-many episodes (unsupervised ones included).

    Examples:
        >>> import torch
        >>> from moprl.baselines.pebble import PEBBLE, TanhRewardEnsemble
        >>> from moprl.agents import SACAgent
        >>> from moprl.envs import MazeEnv
        >>> from moprl.envs.ground_truth import maze_reward
        >>> from moprl.preferences import RewardTrainer, SyntheticLabeler
        >>> _ = torch.manual_seed(0)
        >>> make_env = lambda seed=None: MazeEnv(seed=seed, stepping="coarse", horizon=5)
        >>> env = make_env()
        >>> agent = SACAgent(2, env.action_spec_unbatched, num_cells=16, depth=1)
        >>> reward = TanhRewardEnsemble(2, 2, num_cells=16, depth=1)
        >>> algo = PEBBLE(make_env, agent, reward, RewardTrainer(reward, epochs=1), SyntheticLabeler(maze_reward),
        ...               episode_length=5, unsup_episodes=3, random_episodes=1, batch_size=8, segment_len=5,
        ...               queries_per_feed=2, feed_every=1, max_queries=3, max_reward_epochs=2, reset_updates=2)
        >>> for _ in range(5):
        ...     _ = algo.train_episode()
        >>> algo.train_episodes, algo.num_queries, algo.env_steps
        (2, 3, 25)
        >>> algo.close()
    """

    def __init__(
        self,
        make_env: Callable[..., EnvBase],
        agent: SACAgent,
        reward_model: RewardEnsemble,
        reward_trainer: RewardTrainer,
        labeler: Labeler,
        episode_length: int,
        *,
        dataset: PreferenceDataset | None = None,
        unsup_episodes: int = 150,
        random_episodes: int = 10,
        random_action_repeat: int = 1,
        buffer_capacity: int | None = None,
        max_train_episodes: int = 200,
        batch_size: int = 256,
        updates_per_step: int = 1,
        knn_k: int = 5,
        segment_len: int = 30,
        queries_per_feed: int = 10,
        feed_every: int = 5,
        max_queries: int = 60,
        query_strategy: QueryStrategy = "disagreement",
        large_batch: int = 10,
        pool_episodes: int | None = None,
        normalize_reward_inputs: bool = False,
        max_reward_epochs: int = 200,
        min_reward_epochs: int = 0,
        reward_accuracy_stop: float = 0.97,
        reset_updates: int = 100,
        success_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
        env_seed: int = 0,
        generator: torch.Generator | None = None,
        audit: AuditLog | None = None,
        checkpoint_dir: str | os.PathLike | None = None,
        checkpoint_every: int = 10,
    ) -> None:
        if not isinstance(agent, SACAgent):
            raise ValueError(f"agent must be a SACAgent, got {type(agent).__name__}")
        if agent.reward_key != keys.REWARD_HAT:
            raise ValueError(f"agent.reward_key must be {keys.REWARD_HAT!r} (the learned reward), got {agent.reward_key!r}")
        if not isinstance(reward_model, RewardEnsemble):
            raise ValueError(f"reward_model must be a RewardEnsemble, got {type(reward_model).__name__}")
        if not isinstance(labeler, Labeler):
            raise ValueError(f"labeler must be a Labeler, got {type(labeler).__name__}")
        _check_pos_int(episode_length, "episode_length")
        _check_pos_int(unsup_episodes, "unsup_episodes", 0)
        _check_pos_int(random_episodes, "random_episodes", 0)
        if random_episodes > unsup_episodes:
            raise ValueError(f"random_episodes ({random_episodes}) must be <= unsup_episodes ({unsup_episodes})")
        _check_pos_int(random_action_repeat, "random_action_repeat")
        _check_pos_int(max_train_episodes, "max_train_episodes", 0)
        _check_pos_int(batch_size, "batch_size")
        _check_pos_int(updates_per_step, "updates_per_step", 0)
        _check_pos_int(knn_k, "knn_k")
        _check_pos_int(segment_len, "segment_len")
        if segment_len > episode_length:
            raise ValueError(f"segment_len ({segment_len}) must be <= episode_length ({episode_length})")
        _check_pos_int(queries_per_feed, "queries_per_feed")
        _check_pos_int(feed_every, "feed_every")
        _check_pos_int(max_queries, "max_queries", 0)
        if query_strategy not in _STRATEGIES:
            raise ValueError(f"query_strategy must be one of {_STRATEGIES}, got {query_strategy!r}")
        _check_pos_int(large_batch, "large_batch")
        if pool_episodes is not None:
            _check_pos_int(pool_episodes, "pool_episodes")
        if not isinstance(normalize_reward_inputs, bool):
            raise ValueError(f"normalize_reward_inputs must be a bool, got {normalize_reward_inputs!r}")
        _check_pos_int(checkpoint_every, "checkpoint_every")
        _check_pos_int(max_reward_epochs, "max_reward_epochs")
        _check_pos_int(min_reward_epochs, "min_reward_epochs", 0)
        if min_reward_epochs > max_reward_epochs:
            raise ValueError(f"min_reward_epochs ({min_reward_epochs}) must be <= max_reward_epochs ({max_reward_epochs})")
        if not 0.0 < reward_accuracy_stop <= 1.0:
            raise ValueError(f"reward_accuracy_stop must be in (0, 1], got {reward_accuracy_stop!r}")
        _check_pos_int(reset_updates, "reset_updates", 0)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        self.make_env = make_env
        self.agent = agent
        self.reward_model = reward_model
        self.reward_trainer = reward_trainer
        self.labeler = labeler
        self.dataset = dataset
        self.audit = audit
        self.episode_length = episode_length
        self.unsup_episodes, self.random_episodes, self.random_action_repeat = (unsup_episodes, random_episodes,
                                                                                random_action_repeat)
        self.batch_size, self.updates_per_step, self.knn_k = batch_size, updates_per_step, knn_k
        self.segment_len = segment_len
        self.queries_per_feed, self.feed_every, self.max_queries = queries_per_feed, feed_every, max_queries
        self.query_strategy: QueryStrategy = query_strategy
        self.large_batch = large_batch
        self.pool_episodes, self.normalize_reward_inputs = pool_episodes, normalize_reward_inputs
        self.env_seed = env_seed
        self.checkpoints = CheckpointDir(checkpoint_dir) if checkpoint_dir is not None else None
        self.checkpoint_every = checkpoint_every
        self.resumed_from = None
        self._host_rng_to_restore: dict[str, Any] | None = None
        self.max_reward_epochs, self.reward_accuracy_stop = max_reward_epochs, float(reward_accuracy_stop)
        self.min_reward_epochs = min_reward_epochs
        self.reset_updates = reset_updates
        self.success_fn = success_fn
        gen = generator if generator is not None else torch.Generator().manual_seed(env_seed)
        seeds = torch.randint(0, 2**62, (2,), generator=gen).tolist()
        capacity = buffer_capacity or (unsup_episodes + max_train_episodes + 1) * episode_length
        _check_pos_int(capacity, "buffer_capacity")
        storage = LazyTensorStorage(capacity)
        self._sampler_rngs = {"buffer": torch.Generator().manual_seed(seeds[0]),
                              "segments": torch.Generator().manual_seed(seeds[1])}
        self.buffer = TensorDictReplayBuffer(storage=storage, batch_size=batch_size,
                                             generator=self._sampler_rngs["buffer"])
        # queries come from the whole buffer, or from a circular storage of the last pool_episodes episodes
        pool = storage if pool_episodes is None else LazyTensorStorage(pool_episodes * episode_length)
        self.segments = TensorDictReplayBuffer(
            storage=pool,
            sampler=SliceSampler(slice_len=segment_len, traj_key=keys.TRAJ_IDS, strict_length=True),
            generator=self._sampler_rngs["segments"],
        )
        self.collector: Collector | None = None  # made at the first episode (after a resume, if any)
        self._iter = None
        self.entropy_stats = RunningMeanStd()
        self._states = torch.empty(0, reward_model.obs_dim)
        self._pairs: list[TensorDictBase] = []
        self.episode = 0
        self.env_steps = 0
        self.num_queries = 0
        self.num_labels = 0
        self.num_reward_updates = 0
        self.last_eval_rollout: TensorDictBase | None = None

    # ------------------------------------------------------------ counters
    @property
    def phase(self) -> Literal["unsupervised", "training"]:
        """``"unsupervised"`` during pre-training, then ``"training"``."""
        return "unsupervised" if self.episode < self.unsup_episodes else "training"

    @property
    def train_episodes(self) -> int:
        """Training episodes (after pre-training) collected so far."""
        return max(0, self.episode - self.unsup_episodes)

    def counters(self) -> dict[str, float]:
        """The budgets, for logging: env steps per phase, queries, labels, updates."""
        unsup_steps = min(self.episode, self.unsup_episodes) * self.episode_length
        return {
            "budget/env_steps": float(self.env_steps),
            "budget/env_steps_unsup": float(unsup_steps),
            "budget/env_steps_train": float(self.env_steps - unsup_steps),
            "budget/queries": float(self.num_queries),
            "budget/labels": float(self.num_labels),
            "budget/sac_updates": float(self.agent.num_updates),
            "budget/reward_updates": float(self.num_reward_updates),
            "train/episode": float(self.episode),
            "train/train_episodes": float(self.train_episodes),
        }

    # -------------------------------------------------------------- pieces
    def _ensure_collector(self) -> None:
        if self.collector is not None:
            return
        # a resumed run's env starts where the uninterrupted run's episode ``self.episode`` started
        # (per-episode seeds), and its random warm-up is what the uninterrupted run had left
        random_left = max(0, self.random_episodes * self.episode_length - self.env_steps)
        env, policy = self.make_env(seed=self.env_seed + self.episode), self.agent.actor
        if self.random_action_repeat > 1:  # held random draws, through the policy instead of the collector
            policy = HeldRandomWarmup(policy, env.action_spec_unbatched, random_left, self.random_action_repeat,
                                      self.episode_length)
            random_left = 0
        self.collector = Collector(
            env, policy,
            frames_per_batch=self.episode_length,
            total_frames=-1,
            init_random_frames=random_left,
            exploration_type=ExplorationType.RANDOM,
            auto_register_policy_transforms=False,
        )
        if isinstance(policy, HeldRandomWarmup):
            policy.restart()  # the collector's construction called the policy once
        self._iter = iter(self.collector)
        self._restore_host_rng()

    def _collect(self) -> TensorDictBase:
        self._ensure_collector()
        data = next(self._iter)
        data = data.exclude(keys.NEXT_REWARD)  # the hidden true reward never reaches the buffer
        # one env, one episode per batch: the episode count is the trajectory id (also across a resume)
        data.set(keys.TRAJ_IDS, torch.full_like(data.get(keys.TRAJ_IDS), self.episode))
        if self.phase == "training" and self.num_reward_updates > 0:
            r = predict_rewards(self.reward_model, data)
        else:
            r = torch.zeros(*data.batch_size, 1)
        data.set(LEARNED_REWARD, r)
        self.buffer.extend(data)
        if self.segments.storage is not self.buffer.storage:
            self.segments.extend(data)
        self._states = torch.cat([self._states, data.get(keys.NEXT_OBS).float()], 0)
        self.env_steps += data.numel()
        self.episode += 1
        return data

    def _sac_updates(self, num: int, intrinsic: bool) -> dict[str, float]:
        if len(self.buffer) < self.batch_size or num == 0:
            return {}
        totals: dict[str, float] = {}
        for _ in range(num):
            batch = self.buffer.sample()
            if intrinsic:
                ent = knn_state_entropy(batch.get(keys.NEXT_OBS), self._states, k=self.knn_k)
                self.entropy_stats.update(ent)
                batch.set(LEARNED_REWARD, (ent / self.entropy_stats.std).unsqueeze(-1))
                totals["train/state_entropy"] = totals.get("train/state_entropy", 0.0) + float(ent.mean())
            for k, v in self.agent.update(batch).items():
                totals[f"sac/{k}"] = totals.get(f"sac/{k}", 0.0) + v
        if self.collector is not None:
            self.collector.update_policy_weights_()
        return {k: v / num for k, v in totals.items()}

    def feed(self, strategy: QueryStrategy) -> dict[str, float]:
        """One feedback session: sample segments, select queries, label them, fit the reward, relabel."""
        n = min(self.queries_per_feed, self.max_queries - self.num_queries)
        if n <= 0:
            return {}
        t0 = time.perf_counter()
        if self.normalize_reward_inputs and self.num_reward_updates == 0:  # on the unsupervised data
            data = self.buffer[: len(self.buffer)]
            self.reward_model.fit_input_normalizer(
                data.get(keys.NEXT_OBS), data.get(keys.ACTION) if self.reward_model.uses_action else None)
        pool = n if strategy == "uniform" else n * self.large_batch
        pairs = sample_segment_pairs(self.segments, pool, self.segment_len)
        pairs = select_queries(self.reward_model, pairs, n, strategy)
        labelled = self.labeler.label(pairs)
        record = self.labeler.pop_audit()  # the ground truth: to the audit record only, never to the learner
        if self.audit is not None and record is not None:
            self.audit.append(record, first_index=len(self.dataset) if self.dataset is not None else self.num_queries)
        self.num_queries += n
        answered = labelled.get(keys.PREF_MASK)
        self.num_labels += int(answered.sum())
        if self.dataset is not None:
            self.dataset.append(labelled, source=self.labeler.source, labeler_id=self.labeler.labeler_id)
        self._pairs.append(labelled.select(keys.OBS, keys.ACTION, keys.PREF_LABEL, keys.PREF_MASK))
        out: dict[str, float] = {"reward/queries_this_feed": float(n), "reward/answered_this_feed": float(answered.sum())}
        out.update(self.learn_reward())
        out["time/feed_s"] = time.perf_counter() - t0
        return out

    def learn_reward(self) -> dict[str, float]:
        """Fits the reward on every label so far (early stop above the accuracy threshold after
        ``min_reward_epochs``), then relabels."""
        pairs = torch.cat(self._pairs, 0)
        if not bool(pairs.get(keys.PREF_MASK).any()):
            return {"reward/epochs": 0.0}
        metrics: dict[str, float] = {}
        epochs = 0
        for epochs in range(1, self.max_reward_epochs + 1):
            metrics = self.reward_trainer.train(pairs)
            if epochs >= self.min_reward_epochs and metrics["train/accuracy"] > self.reward_accuracy_stop:
                break
        self.num_reward_updates += 1
        relabel_rewards(self.buffer, self.reward_model)
        out = {f"reward/{k.split('/', 1)[-1]}": v for k, v in metrics.items()}
        out["reward/epochs"] = float(epochs)
        return out

    # ----------------------------------------------------------- one episode
    def train_episode(self) -> dict[str, float]:
        """Collects one real episode and runs the updates that follow it (see the class docstring)."""
        t0 = time.perf_counter()
        metrics: dict[str, float] = {}
        if self.phase == "unsupervised":
            self._collect()
            if self.episode > self.random_episodes:
                metrics.update(self._sac_updates(self.episode_length * self.updates_per_step, intrinsic=True))
        else:
            e = self.train_episodes
            if e % self.feed_every == 0 and self.num_queries < self.max_queries:
                first = self.num_reward_updates == 0
                metrics.update(self.feed("uniform" if first else self.query_strategy))
                if first:  # BPref: reset the critics after pre-training, then a burst of updates
                    self.agent.reset_critic()
                    metrics.update(self._sac_updates(self.reset_updates, intrinsic=False))
            self._collect()
            metrics.update(self._sac_updates(self.episode_length * self.updates_per_step, intrinsic=False))
        if self.checkpoints is not None and self.episode % self.checkpoint_every == 0:
            t1 = time.perf_counter()
            self.save_checkpoint()
            metrics["time/checkpoint_s"] = time.perf_counter() - t1
        metrics.update(self.counters())
        metrics["time/episode_s"] = time.perf_counter() - t0
        return metrics

    # ------------------------------------------------------------ evaluation
    @torch.no_grad()
    def evaluate(self, num_rollouts: int = 16, seed: int = 10_000) -> dict[str, float]:
        """Deterministic-policy rollouts in fresh real envs seeded ``seed, seed + 1, ...``.

        Returns:
            ``eval/return`` (mean true return), ``eval/return_std`` and, with a
            ``success_fn``, ``eval/success_rate``.
        """
        _check_pos_int(num_rollouts, "num_rollouts")
        # a forked host RNG: an evaluation draws nothing from the training's streams
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.random.fork_rng(devices=[]):
            out, td = evaluate_policy(self.make_env, self.agent.actor, num_rollouts, self.episode_length, seed,
                                      self.success_fn)
        self.last_eval_rollout = td
        return out

    def close(self) -> None:
        """Shuts the collector down."""
        if self.collector is not None:
            self.collector.shutdown()
            self.collector, self._iter = None, None
