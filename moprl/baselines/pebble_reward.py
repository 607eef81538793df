"""PEBBLE's rewards: the state-entropy bonus of pre-training and the learned preference reward.

The pieces :class:`~moprl.baselines.pebble.PEBBLE` composes (rll-research/BPref's
defaults):

* :func:`knn_state_entropy` and :class:`RunningMeanStd`: the intrinsic reward
  of unsupervised pre-training (the distance of a state to its ``k``-th
  nearest neighbour, divided by a running std);
* :class:`TanhRewardEnsemble`, :func:`predict_rewards`, :func:`relabel_rewards`:
  the learned reward ``r(NEXT_OBS, ACTION)`` and the relabelling of the buffer;
* :func:`sample_segment_pairs`, :func:`select_queries`: query pairs drawn from
  the real buffer by a :class:`~torchrl.data.SliceSampler`, kept by ensemble
  disagreement or entropy.

Examples:
    >>> import torch
    >>> from moprl.baselines.pebble_reward import knn_state_entropy
    >>> clustered = torch.zeros(20, 2) + 0.01 * torch.arange(20.0).unsqueeze(-1)
    >>> spread = torch.arange(20.0).unsqueeze(-1).expand(20, 2) * 0.1
    >>> bool(knn_state_entropy(spread, spread).mean() > knn_state_entropy(clustered, clustered).mean())
    True
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs.transforms import RunningMeanStd as TorchRLRunningMeanStd

from moprl import keys
from moprl.models import RewardEnsemble
from moprl.preferences.scores import binary_entropy, disagreement_scores, preference_probabilities

__all__ = [
    "LEARNED_REWARD",
    "QueryStrategy",
    "RunningMeanStd",
    "TanhRewardEnsemble",
    "knn_state_entropy",
    "predict_rewards",
    "relabel_rewards",
    "sample_segment_pairs",
    "select_queries",
]

QueryStrategy = Literal["uniform", "disagreement", "entropy"]
_STRATEGIES = ("uniform", "disagreement", "entropy")
#: Where the learned reward lives in the replay buffer (never the env's hidden reward).
LEARNED_REWARD = (keys.NEXT, keys.REWARD_HAT)


def _check_pos_int(value: Any, name: str, minimum: int = 1) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


# ------------------------------------------------------------- state entropy
@torch.no_grad()
def knn_state_entropy(
    states: torch.Tensor, reference: torch.Tensor, k: int = 5, exclude_self: bool = True, chunk_size: int = 2048
) -> torch.Tensor:
    """The k-NN particle estimate of state entropy: each state's distance to its k-th neighbour.

    The distance is Euclidean, to the ``k``-th nearest state of ``reference``.
    With ``exclude_self`` (the states are drawn from ``reference``, as in
    BPref), the nearest match (the state itself, at distance 0) is skipped:
    the ``(k+1)``-th smallest distance is taken.

    Args:
        states: ``[B, D]``.
        reference: ``[M, D]``, with ``M > k`` (``M > k + 1`` with ``exclude_self``).
        k: the neighbour rank (PEBBLE: 5).
        exclude_self: skip the closest match.
        chunk_size: reference rows per distance block (bounds memory).

    Returns:
        ``[B]`` distances (higher: the state lies in a sparser region).

    Examples:
        >>> import torch
        >>> ref = torch.tensor([[0.0], [1.0], [3.0]])
        >>> knn_state_entropy(torch.tensor([[0.0]]), ref, k=1)
        tensor([1.])
    """
    if states.ndim != 2 or reference.ndim != 2 or states.shape[-1] != reference.shape[-1]:
        raise ValueError(
            f"states and reference must be [B, D] and [M, D], got {tuple(states.shape)} and {tuple(reference.shape)}"
        )
    _check_pos_int(k, "k")
    rank = k + 1 if exclude_self else k
    if reference.shape[0] < rank:
        raise ValueError(f"reference needs at least {rank} states for k={k}, got {reference.shape[0]}")
    states, reference = states.float(), reference.float()
    dists = torch.cat([torch.cdist(states, reference[i : i + chunk_size]) for i in range(0, reference.shape[0], chunk_size)], -1)
    return torch.kthvalue(dists, rank, dim=-1).values


class RunningMeanStd(TorchRLRunningMeanStd):
    """TorchRL's scalar running mean and variance, with the std PEBBLE divides the entropy by.

    The update is :class:`torchrl.envs.transforms.RunningMeanStd`'s (Welford's
    parallel algorithm, float32 buffers, as BPref normalises the entropy); this
    subclass only skips empty batches and adds :attr:`std`.

    Args:
        epsilon: the initial pseudo-count (keeps the first std finite).

    Examples:
        >>> import torch
        >>> rms = RunningMeanStd()
        >>> rms.update(torch.tensor([1.0, 3.0]))
        >>> round(float(rms.mean), 3), round(float(rms.std), 3)
        (2.0, 1.0)
    """

    def __init__(self, epsilon: float = 1e-4) -> None:
        super().__init__(shape=(), epsilon=epsilon)

    def update(self, x: torch.Tensor) -> None:
        """Fold a batch of values into the statistics (an empty batch changes nothing)."""
        if x.numel() > 0:
            super().update(x.detach())

    @property
    def std(self) -> torch.Tensor:
        """The running standard deviation (a 0-d tensor)."""
        return self.var.clamp_min(1e-12).sqrt()


# ---------------------------------------------------------------- the reward
class TanhRewardEnsemble(RewardEnsemble):
    """A :class:`~moprl.models.RewardEnsemble` whose members' outputs pass through ``tanh``.

    BPref's reward nets end in ``tanh`` (rewards in ``(-1, 1)``). Every
    constructor argument is :class:`~moprl.models.RewardEnsemble`'s.

    Examples:
        >>> import torch
        >>> r = TanhRewardEnsemble(2, action_dim=2, num_cells=8, depth=1)
        >>> out = r.members(100 * torch.randn(5, 2), 100 * torch.randn(5, 2))
        >>> out.shape, bool((out.abs() <= 1).all())
        (torch.Size([5, 3]), True)
    """

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Per-member per-step rewards ``[..., E]`` in ``(-1, 1)``."""
        return torch.tanh(super().members(obs, action))

    def members_each(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Member ``k`` on its own batch ``obs[k]``, squashed by ``tanh``."""
        return torch.tanh(super().members_each(obs, action))


def _reward_inputs(reward_model: RewardEnsemble, td: TensorDictBase, obs_key: NestedKey, action_key: NestedKey):
    obs = td.get(obs_key, None)
    if obs is None:
        raise KeyError(f"the transitions have no key {obs_key!r}")
    action = None
    if reward_model.uses_action:
        action = td.get(action_key, None)
        if action is None:
            raise KeyError(f"the transitions have no key {action_key!r}")
    return obs, action


@torch.no_grad()
def predict_rewards(
    reward_model: RewardEnsemble,
    transitions: TensorDictBase,
    obs_key: NestedKey = keys.NEXT_OBS,
    action_key: NestedKey = keys.ACTION,
) -> torch.Tensor:
    """The ensemble-mean learned reward ``r(NEXT_OBS, ACTION)`` of each transition, ``[B, 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> r = TanhRewardEnsemble(2, num_cells=8, depth=1)
        >>> predict_rewards(r, TensorDict({keys.NEXT_OBS: torch.zeros(4, 2)}, [4])).shape
        torch.Size([4, 1])
    """
    obs, action = _reward_inputs(reward_model, transitions, obs_key, action_key)
    return reward_model.members(obs, action).mean(-1, keepdim=True)


@torch.no_grad()
def relabel_rewards(
    buffer: TensorDictReplayBuffer,
    reward_model: RewardEnsemble,
    obs_key: NestedKey = keys.NEXT_OBS,
    action_key: NestedKey = keys.ACTION,
    out_key: NestedKey = LEARNED_REWARD,
    chunk_size: int = 4096,
) -> int:
    """Rewrites every stored transition's learned reward with the current reward model.

    Reads only ``obs_key`` and ``action_key`` (never the env reward) and writes
    ``out_key`` ``[N, 1]`` in place (the buffer's length and cursor are untouched).

    Args:
        buffer: a replay buffer whose items already hold ``out_key``.
        reward_model: the reward ensemble (its members' mean is written).
        obs_key: the state the reward reads (the state reached: ``NEXT_OBS``).
        action_key: the action key.
        out_key: where the learned reward is stored.
        chunk_size: transitions per forward pass.

    Returns:
        The number of transitions relabelled.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from moprl import keys
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
        >>> _ = rb.extend(TensorDict({keys.NEXT_OBS: torch.ones(3, 2), ("next", keys.REWARD_HAT): torch.zeros(3, 1)}, [3]))
        >>> relabel_rewards(rb, TanhRewardEnsemble(2, num_cells=8, depth=1)), len(rb)
        (3, 3)
        >>> bool((rb[:][("next", keys.REWARD_HAT)] != 0).all())
        True
    """
    n = len(buffer)
    for start in range(0, n, chunk_size):
        idx = torch.arange(start, min(n, start + chunk_size))
        chunk = buffer.storage.get(idx)
        if out_key not in chunk.keys(include_nested=True):
            raise KeyError(f"the buffer's items have no {out_key!r} to relabel")
        chunk.set(out_key, predict_rewards(reward_model, chunk, obs_key, action_key).to(chunk.get(out_key).dtype))
        buffer.storage[idx] = chunk  # set_cursor=False: length and cursor unchanged
    return n


# ----------------------------------------------------------------- queries
def sample_segment_pairs(
    segments: TensorDictReplayBuffer,
    num_pairs: int,
    segment_len: int,
    obs_key: NestedKey = keys.NEXT_OBS,
    action_key: NestedKey = keys.ACTION,
) -> TensorDict:
    """Draws ``num_pairs`` pairs of real segments from a buffer with a :class:`~torchrl.data.SliceSampler`.

    Args:
        segments: a replay buffer whose sampler is ``SliceSampler(slice_len=segment_len, ...)``.
        num_pairs: ``N``.
        segment_len: ``H`` (the sampler's ``slice_len``).
        obs_key: the state stored as the segment's ``OBS`` (the state reached
            after each action, per the key convention).
        action_key: the action key.

    Returns:
        Pairs ``[N]`` with ``OBS [N, 2, H, D]`` and ``ACTION [N, 2, H, A]``.
    """
    _check_pos_int(num_pairs, "num_pairs")
    _check_pos_int(segment_len, "segment_len")
    flat = segments.sample(2 * num_pairs * segment_len)
    out = {keys.OBS: flat.get(obs_key).reshape(num_pairs, 2, segment_len, -1),
           keys.ACTION: flat.get(action_key).reshape(num_pairs, 2, segment_len, -1)}
    return TensorDict(out, batch_size=[num_pairs])


@torch.no_grad()
def select_queries(
    reward_model: RewardEnsemble, pairs: TensorDictBase, num_queries: int, strategy: QueryStrategy = "disagreement"
) -> TensorDictBase:
    """Keeps the ``num_queries`` pairs with the highest score (BPref's query sampling).

    * ``uniform``: the first ``num_queries`` pairs (they are drawn at random);
    * ``disagreement``: the std over members of ``σ(R_k(a) − R_k(b))``;
    * ``entropy``: the members' mean binary entropy of that probability.

    Args:
        reward_model: the ensemble.
        pairs: ``[N]`` pairs with ``OBS [N, 2, H, D]`` (and ``ACTION``).
        num_queries: how many to keep (``<= N``).
        strategy: the score.

    Returns:
        The kept pairs, with ``QUERY_SCORE [n]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> pairs = TensorDict({keys.OBS: torch.randn(8, 2, 4, 2)}, [8])
        >>> select_queries(TanhRewardEnsemble(2, num_cells=8, depth=1), pairs, 3, "entropy").batch_size
        torch.Size([3])
    """
    if strategy not in _STRATEGIES:
        raise ValueError(f"strategy must be one of {_STRATEGIES}, got {strategy!r}")
    n = pairs.batch_size[0]
    if not 1 <= num_queries <= n:
        raise ValueError(f"num_queries must be in [1, {n}], got {num_queries}")
    obs, action = _reward_inputs(reward_model, pairs, keys.OBS, keys.ACTION)
    returns = reward_model.members(obs, action).sum(-2)  # [N, 2, E]
    ra, rb = returns[:, 0], returns[:, 1]
    if strategy == "uniform":
        score = torch.zeros(n)
        idx = torch.arange(num_queries)
    else:
        if strategy == "disagreement":
            score = disagreement_scores(ra, rb)
        else:
            score = binary_entropy(preference_probabilities(ra, rb)).mean(-1)
        idx = torch.argsort(score, descending=True)[:num_queries]
    out = pairs[idx]
    out.set(keys.QUERY_SCORE, score[idx].float())
    return out
