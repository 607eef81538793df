"""Model-based D-REX: reward pre-training from a few suboptimal demos, with no env interaction.

D-REX (Brown et al., 2020) ranks trajectories automatically by the amount of
noise injected into a behaviour-cloned policy. MoP-RL (paper section IV-C)
runs the noisy rollouts inside the *learned dynamics model*, so pre-training
never steps the real environment:

1. a behaviour-cloning policy (:class:`~moprl.pretrain.bc.BCEnsemble`) is
   fitted to the demos;
2. :func:`drex_rollouts` rolls it out in a
   :class:`~moprl.envs.model_env.LearnedModelEnv` from the demos' start
   states under ε-greedy noise (:class:`EpsilonGreedy`: a uniformly random
   action with probability ε), ``rollouts_per_level`` times for each noise
   level (default ε ∈ {0, 0.25, 0.5, 0.75}), all in one batch;
3. :func:`rank_drex_pairs` labels pairs: from the same start, the
   lower-noise rollout is preferred; every demo is preferred over every BC
   rollout (from any start);
4. :func:`pretrain_reward_drex` appends the pairs to the
   :class:`~moprl.preferences.dataset.PreferenceDataset` with source
   ``"drex"`` (kept apart from human and synthetic labels) and trains the
   reward ensemble on them.

Step 2 lives in :mod:`moprl.pretrain.drex_rollouts` (re-exported here).
:func:`ground_truth_pair_accuracy` measures, for evaluation only, how often the
pre-trained reward orders a set of pairs as the hidden true reward does.

**The authors' crash.** In the authors' release the noisy-rollout step reads an
ε that is never defined in its scope, so the D-REX path raises a
``NameError`` on its first call and was never run. Here ε is an explicit
argument: of :class:`EpsilonGreedy` (``eps``, a number or a per-sample
tensor) and of :func:`drex_rollouts` (``noise_levels``), and each rollout's ε
is stored with it under :data:`DREX_NOISE`.

**Pairs layout** (that of :mod:`moprl.preferences.query`): batch ``[P]``,
``OBS [P, 2, T, D]`` (states reached), ``ACTION [P, 2, T, A]``,
``PREF_LABEL [P]`` (1.0 when the first is preferred), ``PREF_MASK [P]``
(all True), plus :data:`DREX_NOISE` ``[P, 2]`` (each side's ε;
:data:`DEMO_NOISE` = -1 for a demo) and ``START_ID [P, 2]`` (the start index
of a rollout; -1 for a demo). Which side comes first is random, so about
half the labels are 0.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.testing import make_toy_model_env
    >>> from moprl.pretrain.bc import BCEnsemble
    >>> from moprl.pretrain.drex import drex_rollouts, rank_drex_pairs
    >>> env = make_toy_model_env()
    >>> bc = BCEnsemble(2, 2, action_low=-1.0, action_high=1.0)
    >>> g = torch.Generator().manual_seed(0)
    >>> rollouts = drex_rollouts(env, bc, torch.zeros(2, 2), rollouts_per_level=3, horizon=5, generator=g)
    >>> rollouts.batch_size  # [K starts, L levels, N rollouts, T steps]
    torch.Size([2, 4, 3, 5])
    >>> pairs = rank_drex_pairs(rollouts, generator=g)
    >>> pairs.batch_size  # 2 starts x 6 level pairs x 3 x 3 rollouts
    torch.Size([108])
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from moprl import keys
from moprl.models.dynamics import check_positive_int
from moprl.pretrain.bc import BCEnsemble, train_bc
from moprl.pretrain.demos import demo_trajectories
from moprl.pretrain.drex_rollouts import (
    DEFAULT_NOISE_LEVELS,
    DREX_NOISE,
    EpsilonGreedy,
    action_bounds,
    check_noise_levels,
    drex_rollouts,
)

__all__ = [
    "DEFAULT_NOISE_LEVELS",
    "DEMO_NOISE",
    "DREX_NOISE",
    "EpsilonGreedy",
    "drex_rollouts",
    "ground_truth_pair_accuracy",
    "pretrain_reward_drex",
    "rank_drex_pairs",
]

logger = logging.getLogger(__name__)

#: The value of :data:`DREX_NOISE` that marks a demonstration in the pairs.
DEMO_NOISE = -1.0


def rank_drex_pairs(
    rollouts: TensorDictBase,
    demos: TensorDictBase | None = None,
    generator: torch.Generator | None = None,
    max_pairs: int | None = None,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
    noise_key: NestedKey = DREX_NOISE,
) -> TensorDict:
    """Label D-REX pairs by noise order, and demos over BC rollouts.

    The rules (paper section IV-C):

    * for every start ``k`` and every two levels with ``ε_i < ε_j``, every
      rollout at ``ε_i`` is preferred to every rollout at ``ε_j`` (``N × N``
      pairs per level pair; equal levels give no pair);
    * every demo is preferred to every BC rollout, from any start.

    The pairs are then optionally subsampled to ``max_pairs`` (uniformly,
    without replacement), and each pair's sides are swapped with probability
    1/2 (label 0 then), so the labels are not all 1.

    Args:
        rollouts: batch ``[K, L, N, T]`` from :func:`drex_rollouts` (with
            ``obs_key``, ``action_key`` and ``noise_key``).
        demos: optional demos ``[K_d, T]``: either in trajectory layout
            (``obs_key`` = the states reached) or in TorchRL's rollout layout
            (with ``("next", obs_key)``, which is then used, see
            :func:`~moprl.pretrain.demos.demo_trajectories`).
        generator: the generator of the subsampling and the side swaps.
        max_pairs: keep at most this many pairs (``None``: all).
        obs_key: the observation key.
        action_key: the action key.
        noise_key: the noise-level key.

    Returns:
        The labelled pairs, batch ``[P]`` (see the module docstring).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> obs = torch.arange(2.0)[None, :, None, None, None].expand(1, 2, 1, 3, 1)  # level l: states = l
        >>> rollouts = TensorDict({"observation": obs, "action": torch.zeros(1, 2, 1, 3, 1),
        ...                        "drex_noise": torch.tensor([0.0, 0.5])[None, :, None, None].expand(1, 2, 1, 3)},
        ...                       [1, 2, 1, 3])
        >>> pairs = rank_drex_pairs(rollouts, generator=torch.Generator().manual_seed(0))
        >>> pairs["label"], pairs["drex_noise"]
        (tensor([0.]), tensor([[0.5000, 0.0000]]))
    """
    if not isinstance(rollouts, TensorDictBase) or rollouts.batch_dims != 4:
        raise ValueError(
            f"rollouts must be a TensorDict with batch [K, L, N, T], got {getattr(rollouts, 'batch_size', rollouts)}"
        )
    if max_pairs is not None:
        check_positive_int(max_pairs, "max_pairs")
    for key in (obs_key, action_key, noise_key):
        if key not in rollouts.keys(include_nested=True):
            raise KeyError(f"the rollouts have no key {key!r}")
    k, num_levels, n, horizon = rollouts.batch_size
    noise = rollouts.get(noise_key)
    level_eps = noise.reshape(k, num_levels, n, horizon)[..., 0]
    if not (level_eps == level_eps[:, :, :1]).all() or not (level_eps == level_eps[:1]).all():
        raise ValueError(f"rollouts key {noise_key!r} must be constant along starts, rollouts and time")
    eps = level_eps[0, :, 0]  # [L]
    obs = rollouts.get(obs_key).float()
    act = rollouts.get(action_key).float()
    obs_flat = obs.reshape(k * num_levels * n, horizon, *obs.shape[4:])
    act_flat = act.reshape(k * num_levels * n, horizon, *act.shape[4:])
    b = obs_flat.shape[0]

    # index of rollout (k, l, n) in the flat bank, after the demos
    num_demos = 0
    bank_obs, bank_act = [obs_flat], [act_flat]
    bank_noise = [eps[None, :, None].expand(k, num_levels, n).reshape(b)]
    bank_start = [torch.arange(k)[:, None, None].expand(k, num_levels, n).reshape(b)]
    if demos is not None:
        if not isinstance(demos, TensorDictBase) or demos.batch_dims != 2:
            raise ValueError(f"demos must be a TensorDict with batch [K_d, T], got {getattr(demos, 'batch_size', demos)}")
        if (keys.NEXT, obs_key) in demos.keys(include_nested=True):
            demos = demo_trajectories(demos, obs_key=obs_key, action_key=action_key, next_obs_key=(keys.NEXT, obs_key))
        d_obs, d_act = demos.get(obs_key, None), demos.get(action_key, None)
        if d_obs is None or d_act is None:
            raise KeyError(f"the demos need {obs_key!r} and {action_key!r}")
        if d_obs.shape[1:] != obs_flat.shape[1:]:
            raise ValueError(
                f"demos {obs_key!r} must be shaped [K_d, {horizon}, ...] like the rollouts {tuple(obs_flat.shape[1:])}, "
                f"got {tuple(d_obs.shape)}"
            )
        if d_act.shape[1:] != act_flat.shape[1:]:
            raise ValueError(
                f"demos {action_key!r} must be shaped [K_d, {tuple(act_flat.shape[1:])}], got {tuple(d_act.shape)}"
            )
        num_demos = d_obs.shape[0]
        bank_obs.insert(0, d_obs.float())
        bank_act.insert(0, d_act.float())
        bank_noise.insert(0, torch.full((num_demos,), DEMO_NOISE))
        bank_start.insert(0, torch.full((num_demos,), -1, dtype=torch.long))
    bank_obs_t, bank_act_t = torch.cat(bank_obs), torch.cat(bank_act)
    bank_noise_t, bank_start_t = torch.cat(bank_noise), torch.cat(bank_start)

    def flat(ks: torch.Tensor, ls: torch.Tensor, ns: torch.Tensor) -> torch.Tensor:
        return num_demos + (ks * num_levels + ls) * n + ns

    firsts, seconds = [], []
    for i in range(num_levels):
        for j in range(num_levels):
            if not eps[i] < eps[j]:
                continue
            kk, n1, n2 = torch.meshgrid(torch.arange(k), torch.arange(n), torch.arange(n), indexing="ij")
            firsts.append(flat(kk, torch.full_like(kk, i), n1).reshape(-1))
            seconds.append(flat(kk, torch.full_like(kk, j), n2).reshape(-1))
    num_noise_pairs = sum(f.numel() for f in firsts)
    if num_demos:
        dd, bb = torch.meshgrid(torch.arange(num_demos), torch.arange(b), indexing="ij")
        firsts.append(dd.reshape(-1))
        seconds.append((num_demos + bb).reshape(-1))
    if not firsts:
        raise ValueError("no pairs: the rollouts hold a single noise level and there are no demos")
    first, second = torch.cat(firsts), torch.cat(seconds)
    if max_pairs is not None and first.numel() > max_pairs:
        keep = torch.randperm(first.numel(), generator=generator)[:max_pairs]
        first, second = first[keep], second[keep]
    swap = torch.rand(first.shape, generator=generator) < 0.5
    a = torch.where(swap, second, first)
    c = torch.where(swap, first, second)
    idx = torch.stack([a, c], 1)  # [P, 2]
    p = idx.shape[0]
    logger.debug("D-REX: %d pairs (%d noise-order, %d demo)", p, num_noise_pairs, first.numel() - num_noise_pairs)
    return TensorDict(
        {
            obs_key: bank_obs_t[idx],
            action_key: bank_act_t[idx],
            keys.PREF_LABEL: (~swap).float(),
            keys.PREF_MASK: torch.ones(p, dtype=torch.bool),
            noise_key: bank_noise_t[idx],
            keys.START_ID: bank_start_t[idx],
        },
        batch_size=[p],
    )


@torch.no_grad()
def ground_truth_pair_accuracy(
    reward_model: Any,
    pairs: TensorDictBase,
    reward_fn: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor],
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
    tie_tol: float = 0.0,
    truth_key: NestedKey | None = None,
) -> float:
    """How often the learned reward orders pairs as the true reward does (evaluation only).

    For each pair, the learned return of a side is the ensemble mean of the
    per-step rewards (``reward_model.members``) summed over ``H``; the true
    return is ``reward_fn(obs, action)`` summed over ``H``. Pairs whose true
    returns differ by at most ``tie_tol`` are left out; a learned tie counts
    as wrong.

    Args:
        reward_model: a module with ``members(obs, action=None) -> [..., E]``
            and ``action_dim`` (``None``: state only), e.g.
            :class:`~moprl.models.RewardEnsemble`.
        pairs: batch ``[P]`` with ``obs_key [P, 2, H, D]`` (and ``action_key``).
        reward_fn: the ground-truth per-step reward, e.g.
            :func:`moprl.envs.ground_truth.maze_reward`, mapping ``[..., H, D]``
            (and actions) to ``[..., H]``.
        obs_key: the observation key.
        action_key: the action key.
        tie_tol: true-return differences at or below this are ties (skipped).
        truth_key: what ``reward_fn`` reads, if not ``obs_key`` (e.g. the decoded frames ``keys.OBS``
            beside the latents the reward reads); uint8 frames are passed as they are.

    Returns:
        The fraction of non-tied pairs ordered correctly (NaN when none).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> class Sum(torch.nn.Module):
        ...     action_dim = None
        ...     def members(self, obs, action=None):
        ...         return obs.sum(-1, keepdim=True)
        >>> obs = torch.tensor([[[[1.0]], [[0.0]]], [[[0.0]], [[2.0]]]])  # [2, 2, 1, 1]
        >>> pairs = TensorDict({"observation": obs}, [2])
        >>> ground_truth_pair_accuracy(Sum(), pairs, lambda s, a=None: s[..., 0])
        1.0
        >>> ground_truth_pair_accuracy(Sum(), pairs, lambda s, a=None: -s[..., 0])
        0.0
    """
    if not hasattr(reward_model, "members"):
        raise ValueError("reward_model must offer members(obs, action=None)")
    if not isinstance(pairs, TensorDictBase):
        raise ValueError(f"pairs must be a TensorDict, got {type(pairs).__name__}")
    obs = pairs.get(obs_key, None)
    if obs is None:
        raise KeyError(f"the pairs have no key {obs_key!r}")
    if obs.ndim < 4 or obs.shape[1] != 2:
        raise ValueError(f"pairs key {obs_key!r} must be shaped [P, 2, H, ...], got {tuple(obs.shape)}")
    action = pairs.get(action_key, None)
    uses_action = getattr(reward_model, "action_dim", None) is not None
    if uses_action and action is None:
        raise KeyError(f"the reward reads actions but the pairs have no key {action_key!r}")
    was_training = getattr(reward_model, "training", False)
    if hasattr(reward_model, "eval"):
        reward_model.eval()
    try:
        learned = reward_model.members(obs.float(), action.float() if uses_action else None).mean(-1).sum(-1)
    finally:
        if was_training:
            reward_model.train()
    seen = obs if truth_key is None else pairs.get(truth_key)
    seen = seen if seen.dtype == torch.uint8 else seen.float()
    true = reward_fn(seen, None if action is None else action.float()).sum(-1)
    if learned.shape != (obs.shape[0], 2) or true.shape != (obs.shape[0], 2):
        raise ValueError(
            f"returns must be shaped [P, 2]; got learned {tuple(learned.shape)}, true {tuple(true.shape)}"
        )
    d_true = true[:, 0] - true[:, 1]
    d_learned = learned[:, 0] - learned[:, 1]
    valid = d_true.abs() > tie_tol
    if not valid.any():
        return math.nan
    correct = torch.sign(d_learned[valid]) == torch.sign(d_true[valid])
    return float(correct.float().mean())


def pretrain_reward_drex(
    reward_trainer: Any,
    dataset: Any,
    model_env: Any,
    bc_policy: BCEnsemble | Callable[[TensorDictBase], TensorDictBase] | None,
    demos: TensorDictBase,
    noise_levels: Sequence[float] = DEFAULT_NOISE_LEVELS,
    rollouts_per_level: int = 10,
    horizon: int | None = None,
    start_obs: torch.Tensor | None = None,
    max_pairs: int | None = None,
    generator: torch.Generator | None = None,
    labeler_id: str = "drex",
    bc_kwargs: dict[str, Any] | None = None,
    bc_train_kwargs: dict[str, Any] | None = None,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
) -> dict[str, float]:
    """Model-based D-REX pre-training of the reward, end to end, with no real env step.

    Steps: (optionally) behaviour cloning on the demos; :func:`drex_rollouts`
    inside ``model_env`` from the demos' start states; :func:`rank_drex_pairs`
    (noise order, demos over BC); ``dataset.append(pairs, source="drex")``;
    ``reward_trainer.train(pairs)``.

    It reads the demos and the model env only; it has no access to a real env.

    Args:
        reward_trainer: a :class:`~moprl.preferences.trainer.RewardTrainer`
            (its reward model is pre-trained in place).
        dataset: a :class:`~moprl.preferences.dataset.PreferenceDataset`, or
            ``None`` not to store the pairs. Its horizon must be ``T``.
        model_env: the :class:`~moprl.envs.model_env.LearnedModelEnv` (a
            trained dynamics model inside).
        bc_policy: a trained BC policy, or ``None`` to build a
            :class:`~moprl.pretrain.bc.BCEnsemble` (``bc_kwargs``; the action
            bounds come from the model env's action spec) and train it on the
            demos (:func:`~moprl.pretrain.bc.train_bc` with ``bc_train_kwargs``
            and ``generator``).
        demos: the demos ``[K, T]`` in TorchRL's rollout layout (``OBS``,
            ``ACTION``, ``("next", OBS)``).
        noise_levels: the ε levels.
        rollouts_per_level: rollouts per start and level.
        horizon: the rollout length; defaults to the demos' ``T`` (it must
            equal ``T`` for the demo-vs-BC pairs).
        start_obs: the rollout starts ``[K', D]``; defaults to the demos' first
            states (the paper). Starts taken from data already collected (e.g.
            the first states of the exploration trajectories) add
            noise-order pairs at no real-env cost; on Maze-LowDim (2 demos,
            300 random trajectories) adding 30 such starts raised the
            pre-trained reward's planning success from 2/16 to 10/16 on one
            seed and left it at 2/16 on another, so it is an option, not the
            default.
        max_pairs: cap on the number of pairs (random subset).
        generator: the generator of BC training, the noise, the subsampling and the swaps.
        labeler_id: the labeler id stored with the pairs.
        bc_kwargs: constructor arguments of the BC policy built when ``bc_policy`` is ``None``.
        bc_train_kwargs: arguments of :func:`~moprl.pretrain.bc.train_bc`.
        obs_key: the observation key (demos and pairs).
        action_key: the action key.

    Returns:
        ``drex/num_pairs``, ``drex/num_noise_pairs``, ``drex/num_demo_pairs``,
        ``drex/model_steps`` (imagined steps taken), ``drex/train_loss``,
        ``drex/train_accuracy`` (and ``drex/eval_accuracy`` with a held-out
        split), ``drex/pred_return_eps_<ε>`` (the pre-trained reward's mean
        return of the rollouts at each level, and ``drex/pred_return_demo``),
        plus the ``bc/...`` metrics when BC was trained here.

    Examples:
        >>> import torch
        >>> from moprl.testing import make_toy_model_env
        >>> from moprl.models import RewardEnsemble
        >>> from moprl.preferences.trainer import RewardTrainer
        >>> env = make_toy_model_env()
        >>> demos = TensorDict({"observation": torch.zeros(1, 4, 2), "action": torch.ones(1, 4, 2),
        ...                     ("next", "observation"): torch.ones(1, 4, 2)}, [1, 4])
        >>> g = torch.Generator().manual_seed(0)
        >>> trainer = RewardTrainer(RewardEnsemble(2, num_members=1, num_cells=8, depth=1), epochs=1, generator=g)
        >>> m = pretrain_reward_drex(trainer, None, env, None, demos, rollouts_per_level=2, generator=g,
        ...                          bc_kwargs={"num_members": 1, "num_cells": 8}, bc_train_kwargs={"epochs": 1})
        >>> m["drex/num_pairs"], m["drex/model_steps"]
        (32.0, 32.0)
    """
    if not isinstance(demos, TensorDictBase) or demos.batch_dims != 2:
        raise ValueError(f"demos must be a TensorDict with batch [K, T], got {getattr(demos, 'batch_size', demos)}")
    if (keys.NEXT, obs_key) not in demos.keys(include_nested=True):
        raise KeyError(f"the demos have no key {(keys.NEXT, obs_key)!r} (the states reached)")
    t = demos.batch_size[1]
    horizon = t if horizon is None else horizon
    check_positive_int(horizon, "horizon")
    if horizon != t:
        raise ValueError(f"horizon={horizon} must equal the demos' length T={t} (demos are paired with rollouts)")
    if not isinstance(labeler_id, str) or not labeler_id:
        raise ValueError(f"labeler_id must be a non-empty str, got {labeler_id!r}")
    metrics: dict[str, float] = {}
    if bc_policy is None:
        spec = model_env.full_action_spec[getattr(model_env, "model_action_key", action_key)]
        low, high = action_bounds(spec)
        obs_dim = demos.get(obs_key).shape[-1]
        bc_policy = BCEnsemble(
            obs_dim,
            low.shape[0],
            action_low=low,
            action_high=high,
            obs_key=obs_key,
            action_key=getattr(model_env, "model_action_key", action_key),
            **(bc_kwargs or {}),
        )
        metrics.update(train_bc(bc_policy, demos, generator=generator, **(bc_train_kwargs or {})))
    if start_obs is None:
        start_obs = demos.get(obs_key)[:, 0]
    rollouts = drex_rollouts(
        model_env,
        bc_policy,
        start_obs,
        noise_levels=noise_levels,
        rollouts_per_level=rollouts_per_level,
        horizon=horizon,
        generator=generator,
        obs_key=obs_key,
        action_key=action_key,
    )
    demo_traj = demo_trajectories(demos, obs_key=obs_key, action_key=action_key, next_obs_key=(keys.NEXT, obs_key))
    pairs = rank_drex_pairs(rollouts, demo_traj, generator=generator, max_pairs=max_pairs, obs_key=obs_key, action_key=action_key)
    noise = pairs.get(DREX_NOISE)
    num_demo_pairs = int((noise == DEMO_NOISE).any(-1).sum())
    if dataset is not None:
        dataset.append(pairs, source="drex", labeler_id=labeler_id)
    train = reward_trainer.train(pairs)
    metrics.update(
        {
            "drex/num_pairs": float(pairs.batch_size[0]),
            "drex/num_noise_pairs": float(pairs.batch_size[0] - num_demo_pairs),
            "drex/num_demo_pairs": float(num_demo_pairs),
            "drex/model_steps": float(rollouts.numel()),
            "drex/train_loss": float(train["train/loss"]),
            "drex/train_accuracy": float(train["train/accuracy"]),
        }
    )
    if "eval/accuracy" in train:
        metrics["drex/eval_accuracy"] = float(train["eval/accuracy"])
    reward = reward_trainer.reward_model
    with torch.no_grad():
        uses_action = getattr(reward, "action_dim", None) is not None
        ro_obs, ro_act = rollouts.get(obs_key).float(), rollouts.get(action_key).float()
        ret = reward.members(ro_obs, ro_act if uses_action else None).mean(-1).sum(-1)  # [K, L, N]
        for i, eps in enumerate(check_noise_levels(noise_levels).tolist()):
            metrics[f"drex/pred_return_eps_{eps:g}"] = float(ret[:, i].mean())
        d_obs, d_act = demo_traj.get(obs_key), demo_traj.get(action_key)
        metrics["drex/pred_return_demo"] = float(
            reward.members(d_obs, d_act if uses_action else None).mean(-1).sum(-1).mean()
        )
    logger.info("D-REX pre-training: %s", metrics)
    return metrics
