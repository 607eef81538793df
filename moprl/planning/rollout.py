"""The planner's generic path: action sequences rolled out through ``env.rollout``.

:class:`~moprl.planning.CEMPlanner` uses it for any env without an
``imagine`` fast path (as TorchRL's stock planner does for every env), with
the ``action_key`` honoured and rewards after ``done`` masked.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.testing import make_toy_model_env
    >>> env = make_toy_model_env(num_members=2)
    >>> start = env.reset(TensorDict({keys.OBS: torch.zeros(3, 2)}, [3]))
    >>> obs, reward, members = rollout_sequences(env, start, torch.zeros(3, 4, 5, 2))
    >>> obs.shape, reward.shape, members.shape
    (torch.Size([3, 4, 5, 2]), torch.Size([3, 4, 5]), torch.Size([3, 4, 5, 2]))
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.envs import EnvBase
from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys

from moprl import keys

__all__ = ["ActionSequenceSetter", "rollout_sequences"]


class ActionSequenceSetter:
    """Writes the t-th precomputed action under ``action_key`` (stock writes ``"action"``)."""

    def __init__(self, actions: torch.Tensor, action_key: NestedKey) -> None:
        self.actions = actions
        self.action_key = action_key
        self.step = 0

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.step >= self.actions.shape[-2]:
            raise ValueError("the precomputed action sequence is too short")
        tensordict.set(self.action_key, self.actions[..., self.step, :])
        self.step += 1
        return tensordict


def rollout_sequences(
    env: EnvBase,
    start: TensorDictBase,
    actions: torch.Tensor,
    action_key: NestedKey = keys.ACTION,
    reward_key: NestedKey = keys.NEXT_REWARD,
    obs_key: NestedKey = keys.OBS,
    members_key: NestedKey = keys.REWARD_MEMBERS,
) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor | None]:
    """Rolls ``actions [n, k, H, A]`` out from ``start`` (batch ``[n]``) in ``env``.

    Returns:
        ``(obs [n, k, H, D] | None, reward [n, k, H], members [n, k, H, E] | None)``:
        the states reached, the reward (zero after ``done``) and the
        per-member rewards, read under ``("next", obs_key)`` and
        ``("next", members_key)`` when the env writes them.
    """
    n, k, h = actions.shape[:3]
    start = start.unsqueeze(-1).expand(n, k).clone()
    rollout = env.rollout(
        max_steps=h,
        policy=ActionSequenceSetter(actions, action_key),
        auto_reset=False,
        tensordict=start,
        break_when_any_done=False,
    ).contiguous()
    reward = _mask_post_done_reward(
        rollout, reward_key=reward_key, done_key=_planning_done_keys(env), time_dim=2
    )
    obs = rollout.get((keys.NEXT, obs_key), None)
    members = rollout.get((keys.NEXT, members_key), None)
    return obs, reward.reshape(n, k, h), members
