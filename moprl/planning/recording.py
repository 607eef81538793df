"""Candidate recording for :class:`~moprl.planning.CEMPlanner`: what is kept of each iteration.

The planner calls :func:`keep_items` once per CEM iteration of an armed call
and :func:`assemble_items` at the end. Populations may differ between
iterations (population decay, carried-over elites); the picks follow the
population each iteration actually ranked.

Examples:
    >>> import torch
    >>> returns = torch.tensor([[0.0, 3.0, 1.0, 2.0]])
    >>> elite_idx = returns.topk(2, dim=1).indices
    >>> actions = torch.arange(4.0).reshape(1, 4, 1, 1)
    >>> item = keep_items(0, False, 5, elite_idx, None, actions, returns[..., None], None, returns)
    >>> sorted(item["action"].flatten().tolist())  # the two non-elites, capped at what there is
    [0.0, 2.0]
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from moprl import keys

__all__ = ["assemble_items", "keep_items"]


def keep_items(
    it: int,
    last: bool,
    m_keep: int,
    elite_idx: torch.Tensor,
    obs: torch.Tensor | None,
    actions: torch.Tensor,
    reward: torch.Tensor,
    members: torch.Tensor | None,
    returns: torch.Tensor,
    *,
    generator: torch.Generator | None = None,
    obs_key: NestedKey = keys.OBS,
    members_key: NestedKey = keys.REWARD_MEMBERS,
) -> dict[NestedKey, torch.Tensor]:
    """Picks distinct items of one iteration: non-elites before the last, elites in it.

    From a population of ``k`` with ``e`` elites, each start state keeps
    ``min(m_keep, k - e)`` non-elites (``min(m_keep, e)`` elites in the last
    iteration), drawn uniformly without replacement. An iteration with fewer
    non-elites than ``m_keep`` keeps all it has (possibly none).

    Args:
        it: the iteration index (written as ``CEM_ITER``).
        last: whether this is the last iteration (elites are kept).
        m_keep: the items wanted per start state.
        elite_idx: ``[n, e]`` the elites' rows in the population.
        obs: ``[n, k, H, D]`` the states reached, or ``None``.
        actions: ``[n, k, H, A]``.
        reward: ``[n, k, H]`` the planning reward per step.
        members: ``[n, k, H, E]`` the per-member rewards, or ``None``.
        returns: ``[n, k]`` the ranked returns.
        generator: the generator of the draws.
        obs_key: the key the states are written to.
        members_key: the key the per-member rewards are written to.

    Returns:
        A dict of ``[n, m, ...]`` tensors (``ACTION``, ``REWARD_HAT``,
        ``MODEL_RETURN``, ``CEM_ITER``, ``IS_ELITE``, and ``obs_key`` /
        ``members_key`` when given).
    """
    n, k = returns.shape
    e = elite_idx.shape[1]
    if last:
        m = min(m_keep, e)
        scores = torch.rand((n, e), generator=generator, device=returns.device)
        pick = elite_idx.gather(1, scores.argsort(dim=1)[:, :m])
    else:
        m = min(m_keep, k - e)
        scores = torch.rand((n, k), generator=generator, device=returns.device)
        scores.scatter_(1, elite_idx, float("inf"))  # never pick an elite
        pick = scores.argsort(dim=1)[:, :m]

    def take(x: torch.Tensor) -> torch.Tensor:
        idx = pick.reshape(n, m, *([1] * (x.ndim - 2))).expand(n, m, *x.shape[2:])
        return x.gather(1, idx)

    item = {
        keys.ACTION: take(actions),
        keys.REWARD_HAT: take(reward),
        keys.MODEL_RETURN: take(returns),
        keys.CEM_ITER: torch.full((n, m), it, dtype=torch.int64, device=returns.device),
        keys.IS_ELITE: torch.full((n, m), last, dtype=torch.bool, device=returns.device),
    }
    if obs is not None:
        item[obs_key] = take(obs.float())
    if members is not None:
        item[members_key] = take(members.float())
    return item


def assemble_items(
    kept: list[dict[NestedKey, torch.Tensor]],
    batch: torch.Size,
    obs0: torch.Tensor | None,
    action_key: NestedKey = keys.ACTION,
) -> TensorDictBase:
    """Concatenates the iterations' items into a ``[*batch, M]`` TensorDict.

    Args:
        kept: one :func:`keep_items` dict per iteration.
        batch: the planner's input batch.
        obs0: ``[n, D]`` the start states (written as ``START_OBS``), or ``None``.
        action_key: the key the actions are written to.
    """
    n = batch.numel()
    fields = {key: torch.cat([k[key] for k in kept], 1) for key in kept[0]}
    fields[action_key] = fields.pop(keys.ACTION)
    m = fields[keys.CEM_ITER].shape[1]
    if obs0 is not None:
        fields[keys.START_OBS] = obs0.unsqueeze(1).expand(n, m, obs0.shape[-1]).clone()
    td = TensorDict(fields, batch_size=[n, m])
    return td.reshape(*batch, m)
