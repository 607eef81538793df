"""A TorchRL environment that steps a learned dynamics model.

:class:`LearnedModelEnv` composes a dynamics model, a reward ensemble and an
optional RND bonus into a :class:`~torchrl.envs.model_based.ModelBasedEnvBase`.
It works through the normal ``env.reset`` / ``env.step`` / ``env.rollout``
path (so stock TorchRL planners and D-REX rollouts can use it), and it offers
a fast tensor-level method, :meth:`LearnedModelEnv.imagine`, that rolls out a
whole population of action sequences with no per-step TensorDict or spec
machinery. :class:`~moprl.planning.CEMPlanner` uses the fast path when it is
available.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.testing import make_toy_model_env
    >>> env = make_toy_model_env()
    >>> td = env.reset(TensorDict({keys.OBS: torch.zeros(3, 2)}, batch_size=[3]))
    >>> env.rollout(4, tensordict=td, auto_reset=False)[keys.NEXT_REWARD].shape
    torch.Size([3, 4, 1])
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from moprl import keys

__all__ = ["LearnedModelEnv"]


class _WorldModel(nn.Module):
    """Holds the three learned parts and computes one model step on tensors."""

    def __init__(
        self,
        dynamics: nn.Module,
        reward: nn.Module,
        rnd: nn.Module | None,
        rnd_weight: float,
    ) -> None:
        super().__init__()
        self.dynamics = dynamics
        self.reward = reward
        self.rnd = rnd
        self.rnd_weight = float(rnd_weight)
        #: the learned reward's weight in the planning reward (1: the paper's objective; 0: the bonus alone)
        self.reward_weight = 1.0
        self.reward_uses_action = getattr(reward, "action_dim", None) is not None

    def forward(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        next_obs = self.transition(obs, action, generator=generator)
        reward, members = self.score(next_obs, action)
        return next_obs, reward, members

    def transition(
        self, obs: torch.Tensor, action: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """The predicted next state, in float32."""
        next_obs, _ = self.dynamics.predict(obs, action, generator=generator)
        # Keep the state in float32 even under a bf16 autocast: the rollout
        # accumulates H steps and rounding would compound.
        return next_obs.float()

    def score(self, next_obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The planning reward ``[...]`` and the per-member rewards ``[..., E]`` of reached states."""
        members = self.reward.members(next_obs, action if self.reward_uses_action else None).float()
        reward = members.mean(-1)
        if self.reward_weight != 1.0:
            reward = reward * self.reward_weight
        if self.rnd is not None and self.rnd_weight != 0.0:
            reward = reward + self.rnd_weight * self.rnd.bonus(next_obs).float()
        return reward, members


class ModelEnvParts:
    """What both model envs offer over their ``world_model`` (which holds ``reward``, ``rnd`` and
    ``rnd_weight``): the reward, the RND bonus and its weight λ, and seeding of their ``generator``."""

    @property
    def reward(self) -> nn.Module:
        """The reward module (an ensemble, a sequence reward or an oracle)."""
        return self.world_model.reward

    @property
    def rnd(self) -> nn.Module | None:
        """The RND bonus module, if any."""
        return self.world_model.rnd

    @property
    def rnd_weight(self) -> float:
        """The weight λ of the RND bonus in the planning reward."""
        return self.world_model.rnd_weight

    @rnd_weight.setter
    def rnd_weight(self, value: float) -> None:
        if value < 0:
            raise ValueError(f"rnd_weight must be >= 0, got {value}")
        self.world_model.rnd_weight = float(value)

    @property
    def reward_weight(self) -> float:
        """The weight of the learned reward in the planning reward (1 by default; 0 plans on the bonus alone)."""
        return self.world_model.reward_weight

    @reward_weight.setter
    def reward_weight(self, value: float) -> None:
        if value < 0:
            raise ValueError(f"reward_weight must be >= 0, got {value}")
        self.world_model.reward_weight = float(value)

    @contextlib.contextmanager
    def planning_weights(self, reward: float | None = None, rnd: float | None = None) -> Iterator[None]:
        """Within the block the planning reward weighs the learned reward by ``reward`` and the bonus by
        ``rnd`` (``None``: as set); both come back after it. ``planning_weights(rnd=0.0)`` plans on the
        reward alone (an evaluation), ``planning_weights(reward=0.0)`` on the bonus alone."""
        before = self.reward_weight, self.rnd_weight
        try:
            if reward is not None:
                self.reward_weight = reward
            if rnd is not None:
                self.rnd_weight = rnd
            yield
        finally:
            self.world_model.reward_weight, self.world_model.rnd_weight = before

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            if self.generator is None:
                self.generator = torch.Generator(device=self.device)
            self.generator.manual_seed(seed)


class LearnedModelEnv(ModelEnvParts, ModelBasedEnvBase):
    """An environment whose transitions and rewards come from learned models.

    One step maps ``(OBS, ACTION)`` to the predicted next state, then scores
    that *next* state (and the action, unless the reward is state-only):

    * ``("next", OBS)``: ``dynamics.predict(obs, action)[0]``;
    * ``("next", reward_key)``: the planning reward, the ensemble mean plus
      ``rnd_weight`` times the RND bonus of the next state, shape ``[1]``;
    * ``("next", members_key)``: the per-member rewards ``[E]`` (no bonus).

    Both reward entries are declared in a composite ``reward_spec``, so
    ``_step`` keeps them. The env never signals ``done`` and accepts any batch
    size. :meth:`reset` keeps the observation it is given, so a rollout can
    start from any set of states; without one it samples ``start_states`` (if
    given) or starts at zeros.

    Args:
        dynamics: a module with ``predict(obs, action, generator=None) ->
            (next_obs, std)`` (e.g. :class:`~moprl.models.DynamicsModel`).
        reward: a module with ``members(obs, action=None) -> [..., E]`` and an
            attribute ``num_members`` (e.g. :class:`~moprl.models.RewardEnsemble`
            or :class:`~moprl.models.oracle.OracleReward`). If its
            ``action_dim`` attribute is ``None`` it is called without actions.
        action_spec: the (unbatched, 1-D) action spec, usually the real env's
            ``action_spec_unbatched``.
        obs_dim: the observation size. Defaults to ``dynamics.obs_dim``.
        rnd: an optional module with ``bonus(obs) -> [...]`` (e.g.
            :class:`~moprl.models.RNDBonus`, in ``.eval()`` mode).
        rnd_weight: the weight λ of the bonus in the planning reward.
        start_states: an optional pool ``[N, obs_dim]`` that :meth:`reset`
            samples from when no observation is given.
        generator: the generator used to sample ``start_states`` and passed to
            ``dynamics.predict`` (random ensemble propagation).
        obs_key: the observation key.
        action_key: the action key.
        reward_key: the planning reward key (under ``"next"``).
        members_key: the per-member reward key (under ``"next"``).
        device: the device of the env.

    Examples:
        >>> import torch
        >>> from moprl.testing import PointMassDynamics, QuadraticReward
        >>> from torchrl.data import Bounded
        >>> env = LearnedModelEnv(
        ...     PointMassDynamics(dt=0.5), QuadraticReward(goal=(1.0, 0.0), num_members=2),
        ...     action_spec=Bounded(-1.0, 1.0, shape=(2,)),
        ... )
        >>> obs, rew, mem = env.imagine(torch.zeros(1, 2), torch.ones(1, 3, 2))
        >>> obs[0, :, 0]
        tensor([0.5000, 1.0000, 1.5000])
        >>> mem.shape
        torch.Size([1, 3, 2])
    """

    def __init__(
        self,
        dynamics: nn.Module,
        reward: nn.Module,
        action_spec: TensorSpec,
        *,
        obs_dim: int | None = None,
        rnd: nn.Module | None = None,
        rnd_weight: float = 0.0,
        start_states: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        obs_key: str = keys.OBS,
        action_key: str = keys.ACTION,
        reward_key: str = keys.REWARD,
        members_key: str = keys.REWARD_MEMBERS,
        device: torch.device | str = "cpu",
    ) -> None:
        if not hasattr(dynamics, "predict"):
            raise ValueError("dynamics must offer predict(obs, action, generator=None)")
        if not hasattr(reward, "members"):
            raise ValueError("reward must offer members(obs, action=None)")
        if rnd is not None and not hasattr(rnd, "bonus"):
            raise ValueError("rnd must offer bonus(obs)")
        if rnd_weight < 0:
            raise ValueError(f"rnd_weight must be >= 0, got {rnd_weight}")
        if action_spec is None or len(action_spec.shape) != 1:
            raise ValueError(
                "action_spec must be an unbatched 1-D spec [A], got "
                f"{None if action_spec is None else tuple(action_spec.shape)}"
            )
        if obs_dim is None:
            obs_dim = getattr(dynamics, "obs_dim", None)
        if not isinstance(obs_dim, int) or obs_dim < 1:
            raise ValueError(f"obs_dim must be a positive int, got {obs_dim!r}")
        num_members = getattr(reward, "num_members", None)
        if not isinstance(num_members, int) or num_members < 1:
            raise ValueError(f"reward.num_members must be a positive int, got {num_members!r}")
        if start_states is not None and (start_states.ndim != 2 or start_states.shape[-1] != obs_dim):
            raise ValueError(f"start_states must be shaped [N, {obs_dim}], got {tuple(start_states.shape)}")
        world_model = _WorldModel(dynamics, reward, rnd, rnd_weight)
        super().__init__(world_model, device=device)
        self.obs_dim = obs_dim
        self.num_members = num_members
        self.obs_key = obs_key
        self.model_action_key = action_key
        self.members_key = members_key
        self.model_reward_key = reward_key
        self.generator = generator
        self.start_states = start_states
        self.observation_spec = Composite({obs_key: Unbounded((obs_dim,), device=self.device)})
        self.full_action_spec = Composite({action_key: action_spec.clone().to(self.device)})
        self.full_reward_spec = Composite(
            {
                reward_key: Unbounded((1,), device=self.device),
                members_key: Unbounded((num_members,), device=self.device),
            }
        )

    # ------------------------------------------------------------------ parts
    @property
    def dynamics(self) -> nn.Module:
        """The dynamics model."""
        return self.world_model.dynamics

    # ------------------------------------------------------------------ env API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None:
            batch_size = tensordict.batch_size
        else:
            batch_size = self.batch_size
        obs = None if tensordict is None else tensordict.get(self.obs_key, None)
        if obs is not None:
            expected = (*batch_size, self.obs_dim)
            if tuple(obs.shape) != expected:
                raise ValueError(f"reset: {self.obs_key!r} must be shaped {expected}, got {tuple(obs.shape)}")
            obs = obs.to(self.device, torch.float32).clone()
        elif self.start_states is not None:
            n = batch_size.numel()
            idx = torch.randint(self.start_states.shape[0], (n,), generator=self.generator)
            obs = self.start_states[idx].reshape(*batch_size, self.obs_dim).to(self.device)
        else:
            obs = torch.zeros(*batch_size, self.obs_dim, device=self.device)
        out = self.full_done_spec.zero(batch_size)
        out.set(self.obs_key, obs)
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.obs_key)
        action = tensordict.get(self.model_action_key)
        next_obs, reward, members = self.world_model(obs, action, generator=self.generator)
        out = self.full_done_spec.zero(tensordict.batch_size)
        out.update(
            {
                self.obs_key: next_obs,
                self.model_reward_key: reward.unsqueeze(-1),
                self.members_key: members,
            }
        )
        return out

    # ------------------------------------------------------------------ fast path
    @torch.no_grad()
    def imagine(
        self,
        obs0: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rolls action sequences out in the model, on plain tensors.

        The loop runs over the horizon only; each step is one batched call of
        the dynamics over all sequences, and the reward ensemble and the bonus
        then score all reached states in one call.
        It runs under whatever autocast the caller sets; states and rewards
        come back in float32.

        Args:
            obs0: start states ``[*B, D]``.
            actions: action sequences ``[*B, *S, H, A]``; ``obs0`` is broadcast
                over the extra dims ``S`` (e.g. a population ``K``).
            generator: for random ensemble propagation; defaults to the env's.

        Returns:
            ``(obs, reward, members)``: the states reached ``[*B, *S, H, D]``
            (``obs[..., t, :]`` follows ``actions[..., t, :]``), the planning
            reward ``[*B, *S, H]`` and the per-member rewards
            ``[*B, *S, H, E]``.

        Examples:
            >>> import torch
            >>> from moprl.testing import make_toy_model_env
            >>> env = make_toy_model_env()
            >>> obs, rew, mem = env.imagine(torch.zeros(4, 2), torch.zeros(4, 8, 5, 2))
            >>> obs.shape, rew.shape, mem.shape
            (torch.Size([4, 8, 5, 2]), torch.Size([4, 8, 5]), torch.Size([4, 8, 5, 1]))
        """
        if obs0.ndim < 1 or obs0.shape[-1] != self.obs_dim:
            raise ValueError(
                f"imagine: {self.obs_key!r} must be shaped [..., {self.obs_dim}], got {tuple(obs0.shape)}"
            )
        action_dim = self.full_action_spec[self.model_action_key].shape[-1]
        if actions.ndim < 2 or actions.shape[-1] != action_dim:
            raise ValueError(
                f"imagine: {self.model_action_key!r} must be shaped [..., H, {action_dim}], "
                f"got {tuple(actions.shape)}"
            )
        lead = actions.shape[:-2]
        horizon = actions.shape[-2]
        b = obs0.shape[:-1]
        if tuple(lead[: len(b)]) != tuple(b):
            raise ValueError(
                f"imagine: the leading dims of {self.model_action_key!r} {tuple(lead)} must "
                f"start with those of {self.obs_key!r} {tuple(b)}"
            )
        obs = obs0.float().reshape(*b, *([1] * (len(lead) - len(b))), self.obs_dim)
        obs = obs.expand(*lead, self.obs_dim).reshape(-1, self.obs_dim)
        flat_actions = actions.reshape(-1, horizon, action_dim)
        gen = self.generator if generator is None else generator
        # The dynamics must run step by step; the reward and the bonus of all
        # H reached states are then one batched call (larger matmuls, fewer calls).
        states = []
        for t in range(horizon):
            obs = self.world_model.transition(obs, flat_actions[:, t], generator=gen)
            states.append(obs)
        states_t = torch.stack(states, 1)  # [N, H, D]
        reward, members = self.world_model.score(states_t, flat_actions)
        return (
            states_t.reshape(*lead, horizon, self.obs_dim),
            reward.reshape(*lead, horizon),
            members.reshape(*lead, horizon, self.num_members),
        )
