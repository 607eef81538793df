"""A learned reward inside any TorchRL env or replay buffer: :class:`LearnedRewardTransform`.

The transform writes a :class:`~moprl.models.RewardEnsemble`'s prediction into
the reward key, in place of the env's own reward:

.. math::

    \\hat r = \\operatorname{mean}_k r_k - c_{\\text{dis}} \\operatorname{std}_k r_k + c_{\\text{bonus}}\\, g(s)

where ``r_k`` are the members' rewards, the std is the population std over
the members (``correction=0``), and ``g`` is an optional exploration bonus
(an :class:`~moprl.models.RNDBonus`, or anything with ``bonus(obs) -> [...]``)
on the same observation. Both coefficients default to 0 (the plain mean).

**Keys** are given in the *transition* layout that collectors and replay
buffers store: by moprl's convention the reward of a step is ``r(s', a)``, so
the observation key defaults to ``("next", "observation")`` (the state
reached) and the action key to ``"action"`` (read only when the ensemble
reads actions). A root observation key (``"observation"``, the state before
the action) works too. The reward and true-reward keys must be under
``"next"``.

* **In an env** (``TransformedEnv(env, LearnedRewardTransform(reward))``):
  each ``step`` replaces ``("next", "reward")``. The reward spec entry becomes
  an unbounded float32 spec of the env's reward shape, so
  :func:`torchrl.envs.utils.check_env_specs` passes. With
  ``true_reward_key=keys.NEXT_TRUE_REWARD`` (``("next", "true_reward")``) the env's own reward is kept
  there first (for logging only; the spec entry joins the observation spec,
  and reset writes zeros, as :class:`~torchrl.envs.transforms.RewardSum` does).
* **In a replay buffer** (``ReplayBuffer(transform=...)`` or
  ``rb.append_transform(...)``): every sampled batch of transitions, of any
  batch shape, is relabelled with the current reward. With a
  ``true_reward_key``, the stored reward is copied there first unless the
  batch already holds that key (data from an env that kept it).

The ensemble is evaluated under ``torch.no_grad()``; the transform never
trains it. Pass the same ensemble object to a
:class:`~moprl.preferences.RewardTrainer` and the env (in this process) sees
each update at once. Workers of a multi-process collector hold copies: push
the weights with :func:`~moprl.transforms.weight_sync.reward_weight_sync_schemes`.

Examples:
    >>> import torch
    >>> from torchrl.envs import TransformedEnv
    >>> from torchrl.envs.utils import check_env_specs
    >>> from moprl import keys
    >>> from moprl.envs import MazeEnv
    >>> from moprl.models import RewardEnsemble
    >>> from moprl.transforms import LearnedRewardTransform
    >>> _ = torch.manual_seed(0)
    >>> reward = RewardEnsemble(obs_dim=2, num_cells=16, depth=1)
    >>> transform = LearnedRewardTransform(reward, true_reward_key=keys.NEXT_TRUE_REWARD)
    >>> env = TransformedEnv(MazeEnv(seed=0, stepping="coarse"), transform)
    >>> check_env_specs(env, seed=0)
    >>> td = env.rollout(3)
    >>> expected = reward.members(td["next", "observation"]).mean(-1, keepdim=True)
    >>> torch.allclose(td["next", "reward"], expected), td["next", "true_reward"].shape
    (True, torch.Size([3, 1]))
"""

from __future__ import annotations

import math
from typing import Protocol

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from moprl import keys
from moprl.models.reward import RewardEnsemble

__all__ = ["ExplorationBonus", "LearnedRewardTransform"]


class ExplorationBonus(Protocol):
    """What the bonus needs (:class:`~moprl.models.RNDBonus`'s contract): ``bonus(obs [..., D]) -> [...]``."""

    def bonus(self, obs: torch.Tensor) -> torch.Tensor: ...


def _split(key: NestedKey, name: str) -> tuple[bool, NestedKey]:
    """``(under_next, key within its tensordict)`` of a transition-layout key."""
    key = unravel_key(key)
    if isinstance(key, tuple) and key[0] == keys.NEXT:
        if len(key) < 2:
            raise ValueError(f"{name} {key!r} names the whole 'next' tensordict, not an entry")
        rest = key[1:]
        return True, rest[0] if len(rest) == 1 else rest
    return False, key


def _check_coef(value: float, name: str) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


class LearnedRewardTransform(Transform):
    """Replaces the reward with a reward ensemble's prediction, in an env or a replay buffer.

    See the module docstring for the formula, the key layout and the two uses.

    Args:
        reward_model: the :class:`~moprl.models.RewardEnsemble` (``frame_stack=1``: one step's input).
        obs_key: the observation the reward reads, in the transition layout
            (default ``("next", "observation")``, the state reached).
        action_key: the action the reward reads when the ensemble uses actions (a root key).
        reward_key: where the learned reward goes (under ``"next"``).
        true_reward_key: where the env's own reward is kept (under ``"next"``), or ``None`` to drop it.
        disagreement_coef: ``c_dis >= 0``, the weight of the members' std subtracted from the mean.
        bonus: an exploration bonus with ``bonus(obs) -> [...]`` (e.g. an :class:`~moprl.models.RNDBonus`
            in eval mode), or ``None``.
        bonus_coef: ``c_bonus >= 0``, its weight (must be > 0 exactly when ``bonus`` is given).

    Raises:
        ValueError: on a reward model that stacks frames, keys in the wrong place or bad coefficients.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from moprl.models import RewardEnsemble
        >>> from moprl.transforms import LearnedRewardTransform
        >>> reward = RewardEnsemble(obs_dim=2, action_dim=1, num_cells=8, depth=1)
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(10), batch_size=4,
        ...                   transform=LearnedRewardTransform(reward, disagreement_coef=0.5))
        >>> _ = rb.extend(TensorDict({"action": torch.zeros(10, 1),
        ...     "next": {"observation": torch.randn(10, 2), "reward": torch.zeros(10, 1)}}, [10]))
        >>> batch = rb.sample()
        >>> members = reward.members(batch["next", "observation"], batch["action"])
        >>> want = members.mean(-1, keepdim=True) - 0.5 * members.std(-1, correction=0, keepdim=True)
        >>> torch.allclose(batch["next", "reward"], want)
        True
    """

    def __init__(
        self,
        reward_model: RewardEnsemble,
        obs_key: NestedKey = keys.NEXT_OBS,
        action_key: NestedKey = keys.ACTION,
        reward_key: NestedKey = keys.NEXT_REWARD,
        true_reward_key: NestedKey | None = None,
        disagreement_coef: float = 0.0,
        bonus: ExplorationBonus | None = None,
        bonus_coef: float = 0.0,
    ) -> None:
        if not isinstance(reward_model, RewardEnsemble):
            raise ValueError(f"reward_model must be a RewardEnsemble, got {type(reward_model).__name__}")
        if reward_model.frame_stack != 1:
            raise ValueError(
                f"reward_model stacks {reward_model.frame_stack} frames; an env step shows one step, so "
                "LearnedRewardTransform needs frame_stack=1"
            )
        obs_next, obs_sub = _split(obs_key, "obs_key")
        action_next, action_sub = _split(action_key, "action_key")
        reward_next, reward_sub = _split(reward_key, "reward_key")
        if reward_model.uses_action and action_next:
            raise ValueError(f"action_key must be a root key (the action taken), got {action_key!r}")
        if not reward_next:
            raise ValueError(f"reward_key must be under 'next' (a step's output), got {reward_key!r}")
        true_sub = None
        if true_reward_key is not None:
            true_next, true_sub = _split(true_reward_key, "true_reward_key")
            if not true_next:
                raise ValueError(f"true_reward_key must be under 'next', got {true_reward_key!r}")
            if unravel_key(true_sub) == unravel_key(reward_sub):
                raise ValueError("true_reward_key must differ from reward_key")
        self.disagreement_coef = _check_coef(disagreement_coef, "disagreement_coef")
        self.bonus_coef = _check_coef(bonus_coef, "bonus_coef")
        if bonus is not None and not callable(getattr(bonus, "bonus", None)):
            raise ValueError("bonus must have a bonus(obs) -> [...] method (e.g. an RNDBonus)")
        if (bonus is None) != (self.bonus_coef == 0.0):
            raise ValueError(
                f"give a bonus together with bonus_coef > 0 (got bonus={type(bonus).__name__}, "
                f"bonus_coef={bonus_coef!r})"
            )
        in_keys = [obs_sub] + ([action_sub] if reward_model.uses_action else [])
        out_keys = [reward_sub] + ([true_sub] if true_sub is not None else [])
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.reward_model = reward_model
        self.bonus = bonus
        self.obs_key, self.action_key = unravel_key(obs_key), unravel_key(action_key)
        self.reward_key = unravel_key(reward_key)
        self.true_reward_key = None if true_reward_key is None else unravel_key(true_reward_key)
        self._obs_next, self._obs_sub = obs_next, obs_sub
        self._action_sub = action_sub
        self._reward_sub, self._true_sub = reward_sub, true_sub

    # ----------------------------------------------------------- the reward
    @torch.no_grad()
    def predict(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """The learned reward of transitions: ``obs [..., D]`` (and ``action [..., A]``) -> ``[..., 1]`` float32.

        Args:
            obs: the observations the reward reads.
            action: the actions, when the ensemble reads them.

        Returns:
            The mean over members, minus ``disagreement_coef`` times their std, plus ``bonus_coef`` times the bonus.
        """
        members = self.reward_model.members(obs, action if self.reward_model.uses_action else None)
        out = members.mean(-1, keepdim=True)
        if self.disagreement_coef:
            out = out - self.disagreement_coef * members.std(-1, correction=0, keepdim=True)
        if self.bonus is not None:
            out = out + self.bonus_coef * self.bonus.bonus(obs).unsqueeze(-1).to(out.dtype)
        return out.to(torch.float32)

    def _inputs(self, root: TensorDictBase, nxt: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        obs = (nxt if self._obs_next else root).get(self._obs_sub, None)
        if obs is None:
            raise KeyError(f"LearnedRewardTransform needs {self.obs_key!r} in the transition")
        action = None
        if self.reward_model.uses_action:
            action = root.get(self._action_sub, None)
            if action is None:
                raise KeyError(f"LearnedRewardTransform needs {self.action_key!r} (the reward reads actions)")
        return obs, action

    def _write(self, nxt: TensorDictBase, reward: torch.Tensor, keep_true: bool) -> None:
        old = nxt.get(self._reward_sub, None)
        if self._true_sub is not None and keep_true and old is not None:
            nxt.set(self._true_sub, old.to(torch.float32))
        if old is not None and old.numel() == reward.numel():
            reward = reward.reshape(old.shape)  # keep the env's reward shape ([..., 1] or [...])
        nxt.set(self._reward_sub, reward)

    # ------------------------------------------------------------------ env
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = self.predict(*self._inputs(tensordict, next_tensordict))
        self._write(next_tensordict, reward, keep_true=True)
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict  # at reset there is no reward; steps go through _step

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self._true_sub is not None and self.parent is not None:
            spec = self.parent.full_reward_spec[self._reward_sub]
            tensordict_reset.set(self._true_sub, torch.zeros(spec.shape, dtype=torch.float32, device=spec.device))
        return tensordict_reset

    def transform_reward_spec(self, reward_spec: TensorSpec) -> TensorSpec:
        if not isinstance(reward_spec, Composite) or self._reward_sub not in reward_spec.keys(True):
            raise KeyError(f"the env has no reward entry {self._reward_sub!r} for LearnedRewardTransform to replace")
        old = reward_spec[self._reward_sub]
        reward_spec[self._reward_sub] = Unbounded(shape=old.shape, dtype=torch.float32, device=old.device)
        return reward_spec

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if self._true_sub is not None:
            old = self.parent.full_reward_spec[self._reward_sub]
            observation_spec[self._true_sub] = Unbounded(shape=old.shape, dtype=torch.float32, device=old.device)
        return observation_spec

    # -------------------------------------------------------- replay buffer
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabels a batch of stored transitions (the replay-buffer path).

        Args:
            tensordict: transitions of any batch shape, holding the observation key and (when the reward reads
                actions) the action key.

        Returns:
            The same tensordict with the reward key set (and the true-reward key, see the module docstring).
        """
        nxt = tensordict.get(keys.NEXT, None)
        if nxt is None:
            raise KeyError("LearnedRewardTransform relabels transitions: the batch has no 'next' entry")
        reward = self.predict(*self._inputs(tensordict, nxt))
        keep = self._true_sub is not None and self._true_sub not in nxt.keys(True)
        self._write(nxt, reward, keep_true=keep)
        return tensordict

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # what is written to a buffer is stored as it is

    def extra_repr(self) -> str:
        parts = [f"obs_key={self.obs_key!r}", f"reward_key={self.reward_key!r}"]
        if self.reward_model.uses_action:
            parts.append(f"action_key={self.action_key!r}")
        if self.true_reward_key is not None:
            parts.append(f"true_reward_key={self.true_reward_key!r}")
        if self.disagreement_coef:
            parts.append(f"disagreement_coef={self.disagreement_coef}")
        if self.bonus is not None:
            parts.append(f"bonus_coef={self.bonus_coef}")
        return ", ".join(parts)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.extra_repr()})"

