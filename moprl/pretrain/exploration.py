"""Exploration data collection for the dynamics model.

:func:`collect_random` fills a transitions replay buffer with uniformly random
actions, through a TorchRL :class:`~torchrl.collectors.Collector`.
:func:`collect_rnd_sac` fills it with the trajectories of a SAC agent trained
online on the RND bonus alone (the authors' explorer for the itch and Hopper
domains), and :func:`state_coverage` measures how much of the state space a
buffer covers.

Examples:
    >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
    >>> from moprl.pretrain.exploration import collect_random
    >>> buffer, env_steps = collect_random(ContinuousActionVecMockEnv, num_trajectories=2, max_steps=5, seed=0)
    >>> len(buffer), env_steps
    (10, 10)
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer, TensorSpec
from torchrl.envs import EnvBase
from torchrl.envs.utils import RandomPolicy

from moprl import keys
from moprl.agents import SACAgent
from moprl.models.rnd import RNDBonus

__all__ = ["HeldRandomPolicy", "collect_random", "collect_rnd_sac", "state_coverage"]

logger = logging.getLogger(__name__)


def _open_env(
    env: EnvBase | Callable[[], EnvBase], num_trajectories: int, max_steps: int | None, seed: int | None, who: str
) -> tuple[EnvBase, bool, int | None]:
    """Checks the common arguments, makes (or takes) the env and seeds it.

    Returns ``(env, made_here, horizon)``: ``horizon`` is ``max_steps``, else
    the env's own ``max_steps``/``horizon`` attribute, else ``None``.
    """
    if isinstance(num_trajectories, bool) or not isinstance(num_trajectories, int) or num_trajectories < 1:
        raise ValueError(f"num_trajectories must be a positive int, got {num_trajectories!r}")
    if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
        raise ValueError(f"max_steps must be a positive int or None, got {max_steps!r}")
    made_here = not isinstance(env, EnvBase)
    env_obj: EnvBase = env() if made_here else env
    if not isinstance(env_obj, EnvBase):
        raise ValueError(f"env must be an EnvBase or a callable returning one, got {type(env_obj).__name__}")
    if env_obj.batch_size != torch.Size([]):
        raise ValueError(f"{who} needs an unbatched env, got batch_size={list(env_obj.batch_size)}")
    if max_steps is not None and keys.STEP_COUNT in env_obj.observation_spec.keys(True, True):
        raise ValueError(
            f"{who}: the env already counts its steps under {keys.STEP_COUNT!r} (a StepCounter), so "
            f"TorchRL's collector cannot add the max_steps={max_steps} limit; pass max_steps=None "
            "to let the env end its episodes, or an env without StepCounter"
        )
    if seed is not None:
        env_obj.set_seed(seed)
    horizon = max_steps
    if horizon is None:  # the env's own episode length, when it exposes one
        horizon = getattr(env_obj, "max_steps", None) or getattr(env_obj, "horizon", None)
        horizon = horizon if isinstance(horizon, int) and horizon > 0 else None
    return env_obj, made_here, horizon


class HeldRandomPolicy(RandomPolicy):
    """TorchRL's :class:`RandomPolicy`, holding each draw for ``repeat`` steps (sticky random actions).

    Uniform random actions make a random walk that stays near the start; holding each for a few
    steps lets the same number of steps travel further (on Maze-LowDim, ``repeat=10`` puts more than
    one and a half times as many exploration states in the goal's room as ``repeat=1``).
    :meth:`reset` starts a new hold (``collect_random`` calls it at every trajectory's start).
    ``repeat=1`` draws exactly as :class:`RandomPolicy` does.

    Args:
        action_spec: the spec to draw from.
        action_key: where the action goes.
        repeat: steps each draw is held for (>= 1).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> pi = HeldRandomPolicy(Bounded(-1.0, 1.0, shape=(2,)), repeat=3)
        >>> acts = [pi(TensorDict({}, []))["action"] for _ in range(4)]
        >>> bool((acts[0] == acts[2]).all()), bool((acts[0] == acts[3]).all())
        (True, False)
    """

    def __init__(self, action_spec: TensorSpec, action_key: str = keys.ACTION, repeat: int = 1) -> None:
        if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
            raise ValueError(f"repeat must be an int >= 1, got {repeat!r}")
        super().__init__(action_spec, action_key=action_key)
        self.repeat = repeat
        self.reset()

    def reset(self) -> None:
        """The next call draws a new action."""
        self._held = None
        self._age = 0

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.repeat == 1:
            return super().__call__(tensordict)
        if self._held is None or self._age % self.repeat == 0:
            tensordict = super().__call__(tensordict)
            self._held = tensordict.get(self.action_key).clone()
        else:
            tensordict.set(self.action_key, self._held.clone())
        self._age += 1
        return tensordict


def _random_policy(env: EnvBase, repeat: int = 1) -> RandomPolicy:
    """:class:`HeldRandomPolicy` over the env's single action key (``repeat=1``: TorchRL's
    :class:`RandomPolicy`, over the composite spec when there are several keys).

    With a single action key it draws from that leaf spec: the same uniform draws in the
    same order as from the composite ``full_action_spec``, without the tensordict the
    composite builds each step (a third of a random maze step's time).
    """
    keys_ = list(env.full_action_spec.keys(True, True))
    if len(keys_) == 1:
        return HeldRandomPolicy(env.full_action_spec[keys_[0]], action_key=keys_[0], repeat=repeat)
    if repeat != 1:
        raise ValueError(f"action_repeat={repeat} needs an env with one action key, got {keys_}")
    return RandomPolicy(env.full_action_spec)


def collect_random(
    env: EnvBase | Callable[[], EnvBase],
    num_trajectories: int,
    max_steps: int | None = None,
    storage_dir: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    action_repeat: int = 1,
) -> tuple[TensorDictReplayBuffer, int]:
    """Collect ``num_trajectories`` random-action trajectories into a memmap replay buffer.

    Actions are drawn by :class:`torchrl.envs.utils.RandomPolicy` from the
    env's action spec (uniform inside ``Bounded`` specs). With a ``seed`` both
    the env (``set_seed``) and the action draws (a forked global generator,
    so the caller's RNG state is untouched) are seeded and the data is
    reproducible.

    The collector runs one trajectory per batch, so each batch ends on a
    done/truncated step and the buffer holds whole trajectories in order
    (each with its ``("collector", "traj_ids")``); every stored item is a
    transition ``(obs, action, ("next", obs), ...)``. With fixed-length
    trajectories (the maze: 30 steps) ``buffer[:].reshape(num_trajectories, T)``
    gives them as ``[N, T]``.

    Args:
        env: an env, or a function that makes one.
        num_trajectories: the number of trajectories to collect.
        max_steps: truncate trajectories after this many steps (``None``: the
            env's own done/truncated ends them; required if the env never ends).
        storage_dir: the memmap folder (a fresh temporary folder when ``None``).
        seed: the seed of the env and of the actions.
        progress: called as ``progress(trajectories_done, env_steps)`` after each trajectory.
        action_repeat: each uniform draw is held for this many steps (:class:`HeldRandomPolicy`),
            restarting at every trajectory's start when the trajectories' length is known.

    Returns:
        ``(buffer, env_steps)``: the filled buffer and the number of real env steps taken.

    Examples:
        >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
        >>> buffer, env_steps = collect_random(ContinuousActionVecMockEnv(), num_trajectories=3, max_steps=4, seed=1)
        >>> env_steps, buffer[:]["collector", "traj_ids"].unique().numel()
        (12, 3)
    """
    env_obj, made_here, horizon = _open_env(env, num_trajectories, max_steps, seed, "collect_random")
    # one trajectory per batch when the length is known; otherwise batches of 200 frames
    frames_per_batch = int(horizon) if horizon else 200
    capacity = num_trajectories * frames_per_batch if horizon else max(num_trajectories * 200, 1000)
    storage_dir = storage_dir or tempfile.mkdtemp(prefix="moprl-random-")
    buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(capacity, scratch_dir=storage_dir))

    env_steps = 0
    done_trajs = 0
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        policy = _random_policy(env_obj, action_repeat)
        collector = Collector(
            env_obj,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=-1,
            max_frames_per_traj=max_steps,
            auto_register_policy_transforms=False,
        )
        try:
            if isinstance(policy, HeldRandomPolicy):
                policy.reset()  # the collector's dry run drew once
            for batch in collector:
                if isinstance(policy, HeldRandomPolicy) and horizon:
                    policy.reset()  # one trajectory per batch: the next batch starts a trajectory
                end = batch.get(keys.NEXT_DONE).reshape(-1)
                truncated = batch.get(("next", keys.TRUNCATED), None)
                if truncated is not None:
                    end = end | truncated.reshape(-1)
                ends = torch.nonzero(end).reshape(-1)
                remaining = num_trajectories - done_trajs
                if ends.numel() >= remaining:
                    # keep up to the end of the last trajectory needed
                    batch = batch[: int(ends[remaining - 1]) + 1]
                    n_new = remaining
                else:
                    n_new = ends.numel()
                if len(buffer) + batch.numel() > capacity:
                    raise RuntimeError(
                        "the trajectories are longer than the storage expected; pass max_steps"
                    )
                buffer.extend(batch)
                env_steps += batch.numel()
                done_trajs += n_new
                if progress is not None:
                    progress(done_trajs, env_steps)
                if done_trajs >= num_trajectories:
                    break
        finally:
            # close the env only when it was made here; a caller's env stays usable
            collector.shutdown(close_env=made_here)
    logger.info("collected %d random trajectories, %d env steps", done_trajs, env_steps)
    return buffer, env_steps


def _check_pos_number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{name} must be a number > 0, got {value!r}")
    return float(value)


def collect_rnd_sac(
    env: EnvBase | Callable[[], EnvBase],
    num_trajectories: int,
    max_steps: int | None = None,
    storage_dir: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    lr: float = 1e-4,
    batch_size: int = 64,
    gamma: float = 0.99,
    tau: float = 0.003,
    bonus_scale: float = 20.0,
    updates_per_step: float = 1.0,
    random_trajectories: int = 1,
    num_cells: int = 256,
    depth: int = 2,
    rnd_num_cells: int = 128,
    rnd_out_dim: int = 64,
    rnd_lr: float = 1e-4,
    rnd_steps_per_trajectory: int = 20,
    obs_key: str = keys.OBS,
    metrics: dict[str, float] | None = None,
) -> tuple[TensorDictReplayBuffer, int]:
    """Collect ``num_trajectories`` trajectories of SAC trained on the RND bonus alone.

    The explorer is :class:`~moprl.agents.SACAgent` (TorchRL
    ``SACLoss``, TD(0), soft target updates, learned temperature) whose
    reward is ``bonus_scale`` times the normalised bonus of
    :class:`~moprl.models.RNDBonus` at the next state, recomputed for each
    sampled batch (the bonus of a state falls as the predictor learns it).
    The defaults are the authors': lr 1e-4, batch 64, γ 0.99, τ 0.003, bonus
    ×20. Per trajectory: the actor plays one episode through a TorchRL
    :class:`~torchrl.collectors.Collector` (sampling from its tanh-Gaussian),
    the trajectory is stored, the RND predictor takes
    ``rnd_steps_per_trajectory`` steps on it (and its running statistics are
    updated with it), then SAC takes ``updates_per_step × T`` updates on
    batches from everything stored. The first ``random_trajectories``
    episodes use uniform random actions (the collector's random frames).

    Cost: one SAC update takes about 25 ms on one thread of this project's
    shared 2-core machine (256-wide networks, batch 64), and several times
    that with two threads under load: call ``torch.set_num_threads(1)``.

    The return conventions are :func:`collect_random`'s: a memmap buffer of
    whole trajectories in order, with the same keys (the actor's ``loc`` and
    ``scale`` are not stored) and ``("collector", "traj_ids")``; the
    env's own (hidden) reward is stored but never read here.

    Args:
        env: an env, or a function that makes one (unbatched, 1-D ``Bounded`` action spec).
        num_trajectories: the number of trajectories (the paper: 2500 for itch, 5000 for Hopper).
        max_steps: truncate trajectories after this many steps (``None``: the env's own length).
        storage_dir: the memmap folder (a fresh temporary folder when ``None``).
        seed: seeds the env, the networks and every draw (the caller's RNG state is untouched).
        progress: called as ``progress(trajectories_done, env_steps)`` after each trajectory.
        lr: Adam lr of the actor, the critics and the temperature.
        batch_size: SAC batch size.
        gamma: the discount.
        tau: the soft-update rate of the target critics.
        bonus_scale: the intrinsic-reward scale.
        updates_per_step: SAC updates per env step collected.
        random_trajectories: leading episodes of uniform random actions (>= 1: SAC needs data).
        num_cells: hidden width of actor and critics.
        depth: hidden layers of actor and critics.
        rnd_num_cells: hidden width of the RND networks.
        rnd_out_dim: RND embedding size.
        rnd_lr: the RND predictor's lr.
        rnd_steps_per_trajectory: RND predictor steps after each trajectory.
        obs_key: the observation key (a flat ``[D]`` vector).
        metrics: if a dict, filled with the last SAC losses, the mean bonus of
            each trajectory's states (``explore/bonus_first``, ``explore/bonus_last``)
            and the number of SAC updates.

    Returns:
        ``(buffer, env_steps)``: the filled buffer and the number of real env steps taken.

    Examples:
        >>> from moprl.envs import ItchScratchEnv
        >>> buffer, steps = collect_rnd_sac(ItchScratchEnv(horizon=5), 2, seed=0, num_cells=16, depth=1,
        ...                                 rnd_num_cells=16, rnd_out_dim=8, updates_per_step=0.2)
        >>> len(buffer), steps, buffer[:]["collector", "traj_ids"].unique().numel()
        (10, 10, 2)
    """
    for name, v in (("batch_size", batch_size), ("random_trajectories", random_trajectories),
                    ("num_cells", num_cells), ("depth", depth), ("rnd_num_cells", rnd_num_cells),
                    ("rnd_out_dim", rnd_out_dim), ("rnd_steps_per_trajectory", rnd_steps_per_trajectory)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    bonus_scale = _check_pos_number(bonus_scale, "bonus_scale")
    _check_pos_number(lr, "lr")
    _check_pos_number(rnd_lr, "rnd_lr")
    if isinstance(updates_per_step, bool) or not isinstance(updates_per_step, (int, float)) or updates_per_step < 0:
        raise ValueError(f"updates_per_step must be a number >= 0, got {updates_per_step!r}")
    env_obj, made_here, horizon = _open_env(env, num_trajectories, max_steps, seed, "collect_rnd_sac")
    obs_spec = env_obj.observation_spec.get(obs_key, None)
    if obs_spec is None or len(obs_spec.shape) != 1:
        raise ValueError(f"collect_rnd_sac needs a flat observation under {obs_key!r}, got {obs_spec}")
    obs_dim = int(obs_spec.shape[0])
    if horizon is None:
        raise ValueError("collect_rnd_sac needs max_steps, or an env with a `horizon`")
    storage_dir = storage_dir or tempfile.mkdtemp(prefix="moprl-rnd-sac-")
    capacity = num_trajectories * horizon
    buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(capacity, scratch_dir=storage_dir))

    env_steps = 0
    done_trajs = 0
    bonus_means: list[float] = []
    last_losses: dict[str, float] = {}
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        agent = SACAgent(
            obs_dim, env_obj.action_spec_unbatched, num_cells=num_cells, depth=depth,
            actor_lr=lr, critic_lr=lr, alpha_lr=lr, gamma=gamma, tau=tau,
            reward_key=keys.RND_BONUS, obs_key=obs_key,
        )
        rnd = RNDBonus(obs_dim, num_cells=rnd_num_cells, out_dim=rnd_out_dim, lr=rnd_lr, obs_key=obs_key)
        drop = [keys.LOC, keys.SCALE]
        collector = Collector(
            env_obj,
            agent.actor,
            frames_per_batch=horizon,
            total_frames=-1,
            max_frames_per_traj=max_steps,  # as collect_random: a step counter only when asked
            init_random_frames=random_trajectories * horizon,
            auto_register_policy_transforms=False,
        )
        try:
            for batch in collector:
                batch = batch.exclude(*[k for k in drop if k in batch.keys()])
                ends = torch.nonzero(batch.get(keys.NEXT_DONE).reshape(-1)).reshape(-1)
                remaining = num_trajectories - done_trajs
                if ends.numel() >= remaining:  # keep up to the end of the last trajectory needed
                    batch = batch[: int(ends[remaining - 1]) + 1]
                    n_new = remaining
                else:
                    n_new = ends.numel()
                if len(buffer) + batch.numel() > capacity:
                    raise RuntimeError("the trajectories are longer than the storage expected; pass max_steps")
                buffer.extend(batch)
                env_steps += batch.numel()
                done_trajs += n_new
                visited = batch.get((keys.NEXT, obs_key)).reshape(-1, obs_dim)
                bonus_means.append(float(rnd.eval().bonus(visited).mean()))
                rnd.update(visited, num_steps=rnd_steps_per_trajectory, batch_size=min(64, visited.shape[0]))
                rnd.eval()
                for _ in range(int(round(updates_per_step * batch.numel()))):
                    sample = buffer.sample(batch_size)
                    sample.set((keys.NEXT, keys.RND_BONUS),
                               bonus_scale * rnd.bonus(sample.get((keys.NEXT, obs_key))).unsqueeze(-1))
                    last_losses = agent.update(sample)
                if progress is not None:
                    progress(done_trajs, env_steps)
                if done_trajs >= num_trajectories:
                    break
        finally:
            collector.shutdown(close_env=made_here)
    if metrics is not None:
        metrics.update({f"explore/{k}": v for k, v in last_losses.items()})
        metrics["explore/sac_updates"] = float(agent.num_updates)
        metrics["explore/bonus_first"] = bonus_means[0]
        metrics["explore/bonus_last"] = bonus_means[-1]
    logger.info("collected %d RND-SAC trajectories, %d env steps, %d SAC updates",
                done_trajs, env_steps, agent.num_updates)
    return buffer, env_steps


def state_coverage(
    states: torch.Tensor,
    low: torch.Tensor | None = None,
    high: torch.Tensor | None = None,
    bins: int = 10,
) -> dict[str, torch.Tensor | int]:
    """How much of the state space a set of visited states covers.

    Args:
        states: visited states ``[N, D]`` (leading dims are pooled).
        low: per-dimension lower edge of the grid ``[D]`` (``None``: the states' minimum).
            Pass the same ``low``/``high`` to compare two data sets on one grid.
        high: per-dimension upper edge ``[D]`` (``None``: the states' maximum).
        bins: grid cells per dimension (states outside ``[low, high]`` go to the edge cells).

    Returns:
        ``std`` ``[D]``, ``p01``/``p99`` ``[D]`` (1st and 99th percentiles),
        ``range_1_99`` ``[D]`` (their difference) and ``cells`` (the number of
        occupied cells of the ``bins^D`` grid).

    Examples:
        >>> import torch
        >>> cov = state_coverage(torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.9, 0.1]]), bins=2)
        >>> cov["cells"], [round(v, 2) for v in cov["std"].tolist()]
        (3, [0.45, 0.45])
    """
    if isinstance(bins, bool) or not isinstance(bins, int) or bins < 1:
        raise ValueError(f"bins must be a positive int, got {bins!r}")
    if states.ndim < 2 or states.shape[0] == 0:
        raise ValueError(f"states must be [N, D] with N > 0, got {tuple(states.shape)}")
    x = states.reshape(-1, states.shape[-1]).to(torch.float64)
    lo = x.min(0).values if low is None else torch.as_tensor(low, dtype=torch.float64)
    hi = x.max(0).values if high is None else torch.as_tensor(high, dtype=torch.float64)
    if lo.shape != (x.shape[1],) or hi.shape != (x.shape[1],):
        raise ValueError(f"low and high must be [D] = [{x.shape[1]}]")
    width = (hi - lo).clamp_min(1e-12)
    cell = ((x - lo) / width * bins).floor().clamp(0, bins - 1).to(torch.long)
    q = torch.quantile(x, torch.tensor([0.01, 0.99], dtype=torch.float64), dim=0)
    return {
        "std": x.std(0, correction=0),
        "p01": q[0],
        "p99": q[1],
        "range_1_99": q[1] - q[0],
        "cells": int(torch.unique(cell, dim=0).shape[0]),
    }
