"""MoP-RL: the paper's Algorithm 1 as a composition of moprl's parts.

:class:`MoPRL` takes already-built components (the recipe's factories build
them from a config) and runs the online loop one episode at a time:

1. the :class:`~moprl.collectors.PlanningCollector` plays one episode in the
   real env with the CEM planner on the learned model, keeping ``m_keep``
   candidates from every CEM iteration at a random step ``t_keep``;
2. the :class:`~moprl.preferences.query.QuerySelector` pairs this episode's
   candidates and ranks the pairs by information gain;
3. the labeler answers the top ``N`` (within the query budget), and each label
   is persisted by the :class:`~moprl.preferences.dataset.PreferenceDataset`
   before anything else happens. Each query carries its id ``QUERY_ID =
   (episode, index)``; the dataset holds an id once, so an episode replayed
   after a crash asks the same queries under the same ids and stores only the
   answers it does not hold yet. With ``wait_for_labels=False`` the loop
   hands the queries over (:meth:`~moprl.preferences.labelers.Labeler.submit`)
   and goes on planning with the current reward; the answers that have
   arrived (:meth:`~moprl.preferences.labelers.Labeler.poll`) join at the
   next reward update;
4. every ``reward_update_every`` episodes the reward ensemble is retrained on
   all labels, every ``rnd_update_every`` episodes the RND bonus is updated
   on the states visited, and (off by default, as in the paper) every
   ``dynamics_update_every`` episodes the dynamics is refit on all real
   transitions so far;
5. a checkpoint is written (models, optimisers, buffers, RNG states, counters).

The ground truth never reaches this loop: the env's reward is stored in the
transitions buffer as TorchRL does, but nothing here reads it. Only the
labeler and :meth:`MoPRL.evaluate` do.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase

from moprl import keys
from moprl.algorithms.checkpoint import CheckpointDir
from moprl.algorithms.evaluation import evaluate_planner, kept_num_threads
from moprl.algorithms.resume import ResumableLoop
from moprl.collectors.distributed import BACKENDS, make_planning_collector, push_planner_weights
from moprl.collectors.model_starts import select_pairs
from moprl.collectors.planning import PlanningCollector, check_keep_steps
from moprl.preferences.dataset import SOURCES, PreferenceDataset
from moprl.preferences.labelers import Labeler
from moprl.preferences.query import QuerySelector

__all__ = ["MoPRL"]

SuccessFn = Callable[[TensorDictBase], torch.Tensor]


class MoPRL(ResumableLoop):
    """The MoP-RL online loop.

    Args:
        make_env: makes one real env (the collector's, and each eval env with a seed).
        planner: the :class:`~moprl.planning.CEMPlanner` over the learned model env.
        reward_model: the :class:`~moprl.models.RewardEnsemble` the planner uses.
        reward_trainer: trains ``reward_model`` on the preference dataset
            (``train(pairs) -> dict``; ``state_dict``/``load_state_dict``).
        query_selector: picks the pairs to ask.
        labeler: answers them (synthetic or human).
        dataset: the persisted preference dataset.
        candidates: the replay buffer of candidate items.
        transitions: the replay buffer of real transitions.
        episode_length: ``T``.

    Keyword Args:
        rnd: the :class:`~moprl.models.RNDBonus` in the planning reward, or ``None``.
        dynamics: the dynamics model (checkpointed). The paper fits it once,
            before the loop; with ``dynamics_trainer`` and
            ``dynamics_update_every`` it is also refit online.
        dynamics_trainer: fits ``dynamics`` to ``transitions`` (``train(buffer)
            -> dict``, e.g. :class:`~moprl.models.DynamicsTrainer`), which holds
            the exploration data plus every real training step so far.
        dynamics_update_every: refit the dynamics every this many episodes
            (0: never, the paper). Real contact, say, that exploration never
            reached then enters the model the planner and the queries use.
        dynamics_update_until: the last episode after which a refit happens
            (``None``: refits through the whole run). Setting it to the
            episode whose labels spend the budget freezes the dynamics with
            the reward, so that later rollouts no longer change what the
            planner plans on.
        m_keep: candidates kept per CEM iteration at ``t_keep``.
        keep_steps: ``t_keep`` steps drawn per episode and worker (the paper:
            1). More steps give the query selector pairs from more start states.
        model_starts: a :class:`~moprl.collectors.model_starts.ModelStartCandidates`
            (``None``: off, the paper). Each episode that asks queries also plans,
            inside the model, from seen states drawn from ``transitions``, and its
            candidates join the episode's before the pairs are drawn (its
            ``num_queries`` caps the pairs they give, see
            :func:`~moprl.collectors.model_starts.select_pairs`).
        queries_per_episode: ``N``, the pairs asked per episode.
        max_queries: the total query budget (labels asked of ``labeler``).
        reward_update_every: retrain the reward every this many episodes.
        retrain_on_same_labels: retrain at an update episode even when no new
            label arrived since the last fit. Off by default: once the query
            budget is spent, further passes over the same labels only
            overfit them (and cost time).
        refit_sources: the dataset sources the online refits train on
            (``None``: every source). Algorithm 1 of the paper starts the
            preference set empty after D-REX, so pre-training pairs only
            *initialise* the reward: pass ``("synthetic",)`` (the labeler's
            source) to fine-tune on the online labels alone, or ``None`` to
            keep the ``drex`` pairs in every refit.
        rnd_update_every: update the RND bonus every this many episodes.
        rnd_update_steps: gradient steps per RND update.
        rnd_obs_key: what the RND bonus is refitted on, from each episode's real steps (default the next
            observations; on frames, the filter's latents, ``keys.LATENT``).
        checkpoint_dir: where checkpoints go (``None``: no checkpoints).
        generator: the generator for ``t_keep`` (seed it).
        success_fn: maps an eval rollout ``[B, T]`` to per-rollout success
            ``[B]`` (``None``: evaluation reports returns only).
        env_seed: the training env's seed (``make_env(seed=env_seed + episode)``
            when the collector is made, so a resumed run sees fresh starts).
        backend: the collector backend, one of
            :data:`moprl.collectors.distributed.BACKENDS` (``"single"``,
            ``"multiprocess"``, ``"distributed"``, ``"ray"``).
        num_workers: envs planned at once (1 for ``"single"``). With ``N``
            workers one :meth:`train_episode` plays one *batch* of ``N`` real
            episodes (one per worker); :attr:`episode` counts batches,
            :attr:`env_steps` counts every real step.
        sync: multi-worker backends: wait for all workers each batch (``True``),
            or take the first ``N`` episodes that finish while the others go on
            collecting with the previous weights (``False``).
        collector_options: more keyword arguments for
            :func:`~moprl.collectors.distributed.make_planning_collector`
            (``ray_init_config``, ``ray_remote_config``, ``launcher``,
            ``slurm_kwargs``, ``tcp_port``).
        audit: an :class:`~moprl.preferences.audit.AuditLog` that receives the
            labeler's ground-truth record of each batch of pairs (``None``: it is
            dropped). Diagnostics only: nothing in training reads it.
        wait_for_labels: ``True`` (default): an episode waits for its queries'
            answers (:meth:`~moprl.preferences.labelers.Labeler.label`).
            ``False``: it submits them and collects whatever answers have
            arrived, from this or earlier episodes; queries still unanswered
            count against the budget as asked (:attr:`num_queries`). With a
            labeler that answers at once (synthetic) both modes give the same run.
        explore_before_fit: while the preference dataset is empty (the reward never fitted), plan the
            training episodes on the RND bonus alone. Off by default (the paper plans on the untrained
            reward). Needs ``rnd`` and the ``"single"`` backend.

    Examples:
        See ``moprl_recipes/mop_rl`` for the full set-up; ``tests/test_mop_rl.py``
        builds one on a tiny budget.
    """

    def __init__(
        self,
        make_env: Callable[..., EnvBase],
        planner: Any,
        reward_model: Any,
        reward_trainer: Any,
        query_selector: QuerySelector,
        labeler: Labeler,
        dataset: PreferenceDataset,
        candidates: ReplayBuffer,
        transitions: ReplayBuffer,
        episode_length: int,
        *,
        rnd: Any | None = None,
        dynamics: Any | None = None,
        dynamics_trainer: Any | None = None,
        dynamics_update_every: int = 0,
        dynamics_update_until: int | None = None,
        m_keep: int = 10,
        keep_steps: int = 1,
        model_starts: Any | None = None,
        queries_per_episode: int = 10,
        max_queries: int = 60,
        reward_update_every: int = 1,
        retrain_on_same_labels: bool = False,
        refit_sources: Sequence[str] | None = None,
        rnd_update_every: int = 1,
        rnd_update_steps: int = 50,
        rnd_obs_key: NestedKey = keys.NEXT_OBS,
        checkpoint_dir: str | os.PathLike | None = None,
        generator: torch.Generator | None = None,
        success_fn: SuccessFn | None = None,
        env_seed: int = 0,
        backend: str = "single",
        num_workers: int = 1,
        sync: bool = True,
        collector_options: dict[str, Any] | None = None,
        audit: Any | None = None,
        wait_for_labels: bool = True,
        explore_before_fit: bool = False,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if not isinstance(num_workers, int) or isinstance(num_workers, bool) or num_workers < 1:
            raise ValueError(f"num_workers must be an int >= 1, got {num_workers!r}")
        if backend == "single" and num_workers != 1:
            raise ValueError(f"backend 'single' runs one worker, got num_workers={num_workers}")
        for name, flag in (("sync", sync), ("wait_for_labels", wait_for_labels),
                           ("retrain_on_same_labels", retrain_on_same_labels),
                           ("explore_before_fit", explore_before_fit)):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be a bool, got {flag!r}")
        for name, value, low in (
            ("episode_length", episode_length, 1), ("m_keep", m_keep, 1), ("reward_update_every", reward_update_every, 1),
            ("rnd_update_every", rnd_update_every, 1), ("queries_per_episode", queries_per_episode, 0),
            ("max_queries", max_queries, 0), ("rnd_update_steps", rnd_update_steps, 0),
            ("dynamics_update_every", dynamics_update_every, 0),
            ("dynamics_update_until", 0 if dynamics_update_until is None else dynamics_update_until, 0)):
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        if dynamics_update_every > 0 and (dynamics is None or dynamics_trainer is None):
            raise ValueError("dynamics_update_every > 0 needs both dynamics and dynamics_trainer")
        if explore_before_fit and (rnd is None or backend != "single"
                                   or not hasattr(getattr(planner, "env", None), "planning_weights")):
            raise ValueError("explore_before_fit needs rnd, backend 'single' (the workers' model envs do not follow "
                             f"the switch; got {backend!r}) and a planner on a LearnedModelEnv or LatentModelEnv")
        self.make_env = make_env
        self.planner = planner
        self.reward_model = reward_model
        self.reward_trainer = reward_trainer
        self.query_selector = query_selector
        self.labeler = labeler
        self.dataset = dataset
        self.candidates = candidates
        self.transitions = transitions
        self.episode_length = episode_length
        self.rnd = rnd
        self.dynamics = dynamics
        self.dynamics_trainer = dynamics_trainer
        self.dynamics_update_every = dynamics_update_every
        self.dynamics_update_until = dynamics_update_until
        self.m_keep = m_keep
        check_keep_steps(keep_steps, episode_length)  # up front, before any collector is built
        self.keep_steps = keep_steps
        self.model_starts = model_starts
        self.queries_per_episode = queries_per_episode
        self.max_queries = max_queries
        self.reward_update_every = reward_update_every
        self.retrain_on_same_labels = retrain_on_same_labels
        if refit_sources is not None:
            refit_sources = tuple(refit_sources)
            unknown = [s for s in refit_sources if s not in SOURCES]
            if unknown or not refit_sources:
                raise ValueError(f"refit_sources must be a non-empty subset of {SOURCES} or None, got {refit_sources!r}")
        self.refit_sources = refit_sources
        self._pairs_at_last_fit = -1
        self.rnd_update_every = rnd_update_every
        self.rnd_update_steps = rnd_update_steps
        self.rnd_obs_key = rnd_obs_key
        self.checkpoints = CheckpointDir(checkpoint_dir) if checkpoint_dir is not None else None
        self.generator = generator if generator is not None else torch.Generator()
        self.success_fn = success_fn
        self.env_seed = env_seed
        self.backend = backend
        self.num_workers = num_workers
        self.sync = sync
        self.collector_options = dict(collector_options or {})
        self.audit = audit
        self.wait_for_labels = wait_for_labels
        self.explore_before_fit = explore_before_fit
        #: queries handed to the labeler by the episodes finished (checkpointed): the budget's count, so an
        #: episode replayed after a crash asks as many queries as it did, whatever it had stored before the crash
        self._queries_asked = 0
        self.real_episodes = 0
        self.episode = 0
        self.env_steps = 0
        self.model_steps = 0
        self._collector: PlanningCollector | None = None
        self._collector_iter = None
        self._counters: dict[str, int] = {"next_start_id": 0, "policy_version": 0}
        self._rng_to_restore: dict[str, Any] | None = None
        #: the checkpoint folder the last :meth:`resume` restored (``None``: none)
        self.resumed_from = None

    # ------------------------------------------------------------- budgets
    @property
    def num_queries(self) -> int:
        """Labels asked of the labeler so far: those persisted in the dataset (answered or skipped) plus
        those still waiting for an answer (``wait_for_labels=False``)."""
        return self.dataset.counts().get(self.labeler.source, 0) + self.labeler.num_outstanding

    @property
    def num_labels(self) -> int:
        """Labels answered by the labeler so far (not skipped)."""
        return self.dataset.counts(answered_only=True).get(self.labeler.source, 0)

    # ----------------------------------------------------------- collection
    def _make_collector(self) -> Any:
        # the workers' generator seed comes from the (checkpointed) t_keep generator
        seed = 0 if self.backend == "single" else int(torch.randint(2**31, (1,), generator=self.generator))
        return make_planning_collector(
            self.backend,
            self.make_env,
            self.planner,
            candidates=self.candidates,
            transitions=self.transitions,
            episode_length=self.episode_length,
            m_keep=self.m_keep,
            keep_steps=self.keep_steps,
            num_workers=self.num_workers,
            sync=self.sync,
            seed=seed,
            env_seed=self.env_seed + self.episode,
            generator=self.generator,
            counters=self._counters,
            **self.collector_options,
        )

    def _collector_counters(self) -> dict[str, int]:
        col = self._collector
        if isinstance(col, PlanningCollector):
            return col.recorder.state_dict_counters()
        return {**col.sink.state_dict(), "policy_version": col.recorder.policy_version}

    def _next_batch(self) -> TensorDictBase:
        """One batch: one episode per worker (async: the first ``num_workers`` to finish)."""
        batch = next(self._collector_iter)
        if self.backend == "single" or self.sync or self.num_workers == 1:
            return batch
        return torch.stack([batch, *(next(self._collector_iter) for _ in range(self.num_workers - 1))], 0)

    def _episode_candidates(self, episode_ids: torch.Tensor) -> TensorDictBase:
        stored = self.candidates[: len(self.candidates)]
        mask = torch.isin(stored.get(keys.EPISODE_ID)[:, 0] if stored.get(keys.EPISODE_ID).ndim > 1
                          else stored.get(keys.EPISODE_ID), episode_ids)
        return stored[mask]

    def train_episode(self) -> dict[str, float]:
        """Runs one episode of Algorithm 1 and returns its metrics."""
        t0 = time.perf_counter()
        if self._collector is None:
            self._collector = self._make_collector()
            self._collector_iter = iter(self._collector)
            if self._rng_to_restore is not None:  # after the collector's dry run, as in the uninterrupted run
                self._set_rng_state(self._rng_to_restore)
                self._rng_to_restore = None
        self.planner.eval()
        planned_before = getattr(self.planner, "model_steps", None)
        explore = self.explore_before_fit and len(self.dataset) == 0  # nothing fitted yet: the bonus alone
        with self.planner.env.planning_weights(reward=0.0) if explore else contextlib.nullcontext():
            batch = self._next_batch()
        t_collect = time.perf_counter() - t0
        self.env_steps += batch.numel()
        if planned_before is not None and self.backend == "single":  # counted by the planner itself
            self.model_steps += self.planner.model_steps - planned_before
        else:  # the workers' planners: the full horizon at every step (an upper bound near episode ends)
            self.model_steps += batch.numel() * self._model_steps_per_call()
        self._counters = self._collector_counters()
        episode_key = keys.EPISODE_ID if keys.EPISODE_ID in batch.keys() else keys.TRAJ_IDS
        episode_ids = batch.get(episode_key).reshape(-1).unique()
        self.real_episodes += int(episode_ids.numel())
        metrics: dict[str, float] = {"time/collect_s": t_collect,
                                     "train/real_episodes_in_batch": float(episode_ids.numel())}
        if self.explore_before_fit:
            metrics["train/explored_on_bonus"] = float(explore)
        if keys.PLAN_TIME in batch.keys():  # multi-worker backends: planning time per worker episode
            metrics["time/plan_per_worker_s"] = float(batch.get(keys.PLAN_TIME).sum()) / self.num_workers

        # queries: pairs of this episode's candidates, ranked by information gain
        t1 = time.perf_counter()
        budget = min(self.queries_per_episode, self.max_queries - self._queries_asked)
        labelled, t_label = None, None
        if budget > 0:
            if self.model_starts is not None:
                self._add_model_start_candidates(int(episode_ids.min()))
            cands = self._episode_candidates(episode_ids)
            pairs = select_pairs(self.query_selector, cands, budget, getattr(self.model_starts, "num_queries", None))
            n = pairs.batch_size[0]
            pairs.set(keys.QUERY_ID, torch.stack([torch.full((n,), self.episode, dtype=torch.int64),
                                                  torch.arange(n, dtype=torch.int64)], -1))
            metrics["train/queries_asked"] = float(n)
            if keys.INFO_GAIN in pairs.keys():
                metrics["train/info_gain_mean"] = float(pairs.get(keys.INFO_GAIN).mean())
            t_label = time.perf_counter()
            if n and self.wait_for_labels:
                labelled = self.labeler.label(pairs)
            elif n:
                self.labeler.submit(pairs)
            self._queries_asked += n
        if not self.wait_for_labels:
            t_label = time.perf_counter() if t_label is None else t_label
            labelled = self.labeler.poll()
        if t_label is not None:
            metrics["time/label_s"] = time.perf_counter() - t_label  # waiting mode: the wait for the answers
        if labelled is not None:
            self._store_labels(labelled)
            metrics["train/labels_received"] = float(labelled.get(keys.PREF_MASK).sum())
        metrics["time/query_s"] = time.perf_counter() - t1

        # reward and RND updates
        t2 = time.perf_counter()
        self.episode += 1
        if self.episode % self.reward_update_every == 0:
            pairs = self.dataset.as_tensordict(sources=self.refit_sources, answered_only=True)
            n_pairs = pairs.batch_size[0]
            if n_pairs > 0 and (self.retrain_on_same_labels or n_pairs != self._pairs_at_last_fit):
                for k, v in self.reward_trainer.train(pairs).items():
                    metrics[f"reward/{k}"] = float(v)
                self._pairs_at_last_fit = n_pairs
        if (self.dynamics_update_every and self.episode % self.dynamics_update_every == 0
                and (self.dynamics_update_until is None or self.episode <= self.dynamics_update_until)):
            for k, v in self.dynamics_trainer.train(self.transitions).items():
                metrics[f"dynamics/{k}"] = float(v)
            self.dynamics.eval()
        if self.rnd is not None and self.episode % self.rnd_update_every == 0 and self.rnd_update_steps:
            seen = batch.get(self.rnd_obs_key)
            visited = seen.reshape(-1, *seen.shape[batch.ndim:])
            for k, v in self.rnd.update(visited, num_steps=self.rnd_update_steps).items():
                metrics[f"rnd/{k}"] = float(v)
            self.rnd.eval()
        metrics["time/update_s"] = time.perf_counter() - t2
        self._collector.recorder.policy_version += 1
        push_planner_weights(self._collector)  # the workers plan with the new weights from here on
        self._counters = self._collector_counters()

        metrics.update(self.counters())
        if self.checkpoints is not None:
            t3 = time.perf_counter()
            self.save_checkpoint()
            metrics["time/checkpoint_s"] = time.perf_counter() - t3
        return metrics

    def _add_model_start_candidates(self, episode_id: int) -> None:
        """Plans from seen states in the model; their candidates join episode ``episode_id``'s."""
        before = getattr(self.planner, "model_steps", None)
        extra = self.model_starts(self.transitions[: len(self.transitions)], episode_id=episode_id,
                                  policy_version=self._collector.recorder.policy_version,
                                  call=self.episode)  # numbered by the episode: a replayed one draws the same ids
        self.model_steps += (self.planner.model_steps - before if before is not None
                             else self.model_starts.num_starts * self._model_steps_per_call())
        if self.backend != "single":  # the sink's items carry the worker; these come from no worker
            extra.set(keys.WORKER_ID, torch.full(extra.batch_size, -1, dtype=torch.int64))
        self.candidates.extend(extra)

    def _store_labels(self, labelled: TensorDictBase) -> None:
        """Persists the labelled pairs whose query ids the dataset does not hold yet (with their audit rows).

        A labeling page writes each answer itself as it arrives; a pair of an episode replayed after a
        crash may be stored already. Either way the dataset receives each query once.
        """
        record = self.labeler.pop_audit()  # the ground truth: to the audit record only, never to the dataset
        if keys.QUERY_ID in labelled.keys():
            held = self.dataset.query_ids()
            new = torch.tensor([(e, i) not in held for e, i in labelled.get(keys.QUERY_ID).tolist()],
                               dtype=torch.bool)
            if not new.any():
                return
            if not new.all():
                labelled = labelled[new]
                record = record[new] if record is not None else None
        if self.audit is not None and record is not None:
            self.audit.append(record, first_index=len(self.dataset))  # keyed to the pairs' dataset positions
        self.dataset.append(labelled, source=self.labeler.source, labeler_id=self.labeler.labeler_id)

    def _model_steps_per_call(self) -> int:
        p = self.planner
        try:
            return int(p.planning_horizon * p.optim_steps * p.num_candidates)
        except AttributeError:
            return 0

    def counters(self) -> dict[str, float]:
        """The budgets, counted separately."""
        return {
            "budget/episodes": float(self.episode),
            "budget/real_episodes": float(self.real_episodes),
            "budget/env_steps": float(self.env_steps),
            "budget/model_steps": float(self.model_steps),
            "budget/queries_asked": float(self.num_queries),
            "budget/labels_received": float(self.num_labels),
        }

    # ------------------------------------------------------------ evaluation
    @torch.no_grad()
    def evaluate(self, num_rollouts: int = 16, seed: int = 10_000,
                 progress: Callable[[int], None] | None = None, rnd_bonus: bool = True,
                 planner: Any | None = None, make_env: Callable[..., EnvBase] | None = None) -> dict[str, float]:
        """Plans ``num_rollouts`` real episodes as one batch and scores them.

        ``progress`` is called with the number of steps done after each step (the ``num_rollouts``
        episodes step together, ``episode_length`` steps in all). ``rnd_bonus=False`` plans on the
        reward ensemble's mean alone (the model env's ``rnd_weight`` is 0 during the evaluation): the
        exploration bonus serves the queries, not the person who wants the task done. ``planner``
        (default: the training planner) plans instead, e.g. one with a longer search on the same
        model env; ``make_env`` (default: the run's) makes its envs. The eval envs are seeded ``seed,
        seed + 1, ...``, so every evaluation sees the same starts; it draws nothing from the training's
        streams (:func:`~moprl.algorithms.evaluation.evaluate_planner`). Success uses ``success_fn``;
        the true return is the sum of the env's (hidden) reward.

        Returns:
            ``eval/success_rate`` (if ``success_fn``), ``eval/return`` (mean true
            return) and ``eval/return_std``.
        """
        out, td = evaluate_planner(make_env or self.make_env, self.planner if planner is None else planner,
                                   num_rollouts, self.episode_length, seed, self.success_fn, progress=progress,
                                   rnd_bonus=rnd_bonus)
        self.last_eval_rollout = td
        return out

    def close(self) -> None:
        """Shuts the collector (and its workers, if any) down."""
        if self._collector is not None:
            with kept_num_threads():  # torchrl's multi-process shutdown hands the workers' threads back
                self._collector.shutdown()
            self._collector = None
            self._collector_iter = None
