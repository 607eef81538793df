"""A TorchRL environment that steps the video model's latent: what the planner plans in on Maze-Image.

:class:`LatentModelEnv` is a :class:`~torchrl.envs.model_based.ModelBasedEnvBase`
whose state is the RSSM latent ``[belief | state]`` of a
:class:`~moprl.models.latent.LatentVideoModel` (under :data:`moprl.keys.LATENT`).
A step is one prior step of the model; the reward is a TensorDict module
reading the reached latent, so planning never renders a frame. Like
:class:`~moprl.envs.model_env.LearnedModelEnv` it takes any batch size, keeps
the start latents it is reset with, and offers a tensor-level
:meth:`LatentModelEnv.imagine` that :class:`~moprl.planning.CEMPlanner`
uses for its whole population (TorchRL's ``WorldModelEnv`` / ``ImaginedEnv``
fix their batch size, which CEM's ``[*B, K]`` rollouts break).

The reward may be recurrent (a TorchRL :class:`~torchrl.modules.LSTMModule`
and a head, say): step by step it reads its hidden states from the input and
writes the next ones, which a ``TransformedEnv(env, lstm.make_tensordict_primer())``
carries; :meth:`~LatentModelEnv.imagine` scores whole imagined sequences in
one call under :class:`~torchrl.modules.set_recurrent_mode`, each from a zero
recurrent state (a fresh sequence, as the queries are).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> from torchrl.data import Bounded
    >>> from moprl import keys
    >>> from moprl.models.latent import LatentVideoModel
    >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
    >>> reward = TensorDictModule(torch.nn.Linear(12, 1), [keys.LATENT], [keys.REWARD])
    >>> env = LatentModelEnv(model, reward, Bounded(-1.0, 1.0, shape=(2,)))
    >>> td = env.reset(TensorDict({keys.LATENT: torch.zeros(3, 12)}, [3]))
    >>> env.rollout(4, tensordict=td, auto_reset=False)[keys.NEXT_REWARD].shape
    torch.Size([3, 4, 1])
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.modules import set_recurrent_mode
from torchrl.modules.utils import get_primers_from_module

from moprl import keys
from moprl.envs.model_env import ModelEnvParts

__all__ = ["LatentModelEnv"]


class _LatentWorld(nn.Module):
    """Holds the video model, the reward module and the bonus (the env's ``world_model``)."""

    def __init__(self, model: nn.Module, reward: TensorDictModuleBase, rnd: nn.Module | None, rnd_weight: float):
        super().__init__()
        self.model = model
        self.reward = reward
        self.rnd = rnd
        self.rnd_weight = float(rnd_weight)
        self.reward_weight = 1.0  # the learned reward's weight in the planning reward (ModelEnvParts)


class LatentModelEnv(ModelEnvParts, ModelBasedEnvBase):
    """An environment whose state is a video model's latent and whose reward is learned.

    One step maps ``(LATENT, ACTION)`` to:

    * ``("next", latent_key)``: ``model.step(latent, action)`` (the prior,
      sampled with the env's generator unless ``sample=False``);
    * ``("next", reward_key)``: the reward module's output on the reached
      latent, ``[1]``, plus ``rnd_weight`` times ``rnd.bonus(latent)``;
    * ``("next", members_key)``: the module's per-member rewards ``[E]``, if
      ``num_members`` is given;
    * whatever the module writes under ``"next"`` (a recurrent reward's next
      hidden states), at the root of the step's output.

    The reward module reads ``latent_key`` (the *reached* latent) and, if it
    asks for them, the action, its recurrent states and :data:`moprl.keys.IS_INIT`
    (False if absent) from the step's input. The env never signals ``done``.
    :meth:`reset` keeps the latents it is given (e.g. from
    :meth:`~moprl.models.latent.LatentVideoModel.observe`); without them it
    samples ``start_latents`` (if given) or starts at zeros.

    Args:
        model: a :class:`~moprl.models.latent.LatentVideoModel` (or any module
            with ``latent_dim``, ``step(latent, action, generator=, sample=)``).
        reward: a TensorDict module reading ``latent_key`` and writing
            ``reward_key`` (``[*B, 1]`` or ``[*B]``).
        action_spec: the unbatched 1-D action spec ``[A]``.
        num_members: the width of ``members_key`` when the reward writes per-member rewards.
        rnd: an optional module with ``bonus(latent) -> [...]`` (in ``.eval()`` mode).
        rnd_weight: the weight of the bonus in the planning reward.
        start_latents: an optional pool ``[N, D]`` that :meth:`reset` samples from.
        generator: draws the prior states and the start latents.
        sample: sample the prior states; ``False`` takes their means.
        latent_key: the state key.
        action_key: the action key.
        reward_key: the planning reward key (under ``"next"``).
        members_key: the per-member reward key (under ``"next"``).
        is_init_key: the sequence-start marker a recurrent reward reads.
        device: the device of the env.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from moprl import keys
        >>> from moprl.models.latent import LatentVideoModel
        >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
        >>> reward = TensorDictModule(torch.nn.Linear(12, 1), [keys.LATENT], [keys.REWARD])
        >>> env = LatentModelEnv(model, reward, Bounded(-1.0, 1.0, shape=(2,)))
        >>> latents, rew, members = env.imagine(torch.zeros(4, 12), torch.zeros(4, 8, 5, 2))
        >>> latents.shape, rew.shape, members
        (torch.Size([4, 8, 5, 12]), torch.Size([4, 8, 5]), None)
    """

    def __init__(
        self,
        model: nn.Module,
        reward: TensorDictModuleBase,
        action_spec: TensorSpec,
        *,
        num_members: int | None = None,
        rnd: nn.Module | None = None,
        rnd_weight: float = 0.0,
        start_latents: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        sample: bool = True,
        latent_key: NestedKey = keys.LATENT,
        action_key: NestedKey = keys.ACTION,
        reward_key: NestedKey = keys.REWARD,
        members_key: NestedKey = keys.REWARD_MEMBERS,
        is_init_key: NestedKey = keys.IS_INIT,
        batch_size: torch.Size | tuple[int, ...] | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        latent_dim = getattr(model, "latent_dim", None)
        if not callable(getattr(model, "step", None)) or not isinstance(latent_dim, int):
            raise ValueError("model must offer latent_dim and step(latent, action, generator=, sample=)")
        if not isinstance(reward, TensorDictModuleBase):
            raise ValueError(f"reward must be a TensorDict module, got {type(reward).__name__}")
        if latent_key not in reward.in_keys:
            raise ValueError(f"the reward module must read {latent_key!r}; it reads {reward.in_keys}")
        if reward_key not in reward.out_keys:
            raise ValueError(f"the reward module must write {reward_key!r}; it writes {reward.out_keys}")
        if num_members is not None and (not isinstance(num_members, int) or num_members < 1
                                        or members_key not in reward.out_keys):
            raise ValueError(f"num_members must be a positive int and the reward must write {members_key!r}; "
                             f"got {num_members!r} and out_keys {reward.out_keys}")
        if rnd is not None and not callable(getattr(rnd, "bonus", None)):
            raise ValueError("rnd must offer bonus(latent)")
        if rnd_weight < 0:
            raise ValueError(f"rnd_weight must be >= 0, got {rnd_weight}")
        if action_spec is None or len(action_spec.shape) != 1:
            raise ValueError("action_spec must be an unbatched 1-D spec [A], got "
                             f"{None if action_spec is None else tuple(action_spec.shape)}")
        if start_latents is not None and (start_latents.ndim != 2 or start_latents.shape[-1] != latent_dim):
            raise ValueError(f"start_latents must be shaped [N, {latent_dim}], got {tuple(start_latents.shape)}")
        super().__init__(_LatentWorld(model, reward, rnd, rnd_weight), device=device, batch_size=batch_size)
        self.latent_dim = latent_dim
        self.obs_key = latent_key  # the planner's fast path reads the start state here
        self.model_action_key = action_key
        self.model_reward_key = reward_key
        self.members_key = members_key
        self.num_members = num_members
        self.is_init_key = is_init_key
        self.generator = generator
        self.sample = bool(sample)
        self.start_latents = start_latents
        observation = Composite({latent_key: Unbounded((latent_dim,), device=self.device)})
        primer = get_primers_from_module(reward, warn=False)
        #: a recurrent reward's states (unbatched specs), declared and zeroed at reset by the env itself
        self.recurrent_specs = Composite() if primer is None else primer.primers.clone().to(self.device)
        for key, spec in self.recurrent_specs.items(True, True):
            observation[key] = spec
        rewards = {reward_key: Unbounded((1,), device=self.device)}
        if num_members is not None:
            rewards[members_key] = Unbounded((num_members,), device=self.device)
        batch = self.batch_size
        self.observation_spec = observation.expand(*batch, *observation.shape)
        self.full_action_spec = Composite({action_key: action_spec.clone().to(self.device)}).expand(*batch)
        # the latent is also a state (an input), so a TransformedEnv's reset passes given start latents on
        self.full_state_spec = Composite({latent_key: Unbounded((latent_dim,), device=self.device)}).expand(*batch)
        self.full_reward_spec = Composite(rewards).expand(*batch)

    # ------------------------------------------------------------------ parts
    @property
    def model(self) -> nn.Module:
        """The video model."""
        return self.world_model.model

    # ------------------------------------------------------------------ env API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch_size = tensordict.batch_size if tensordict is not None else self.batch_size
        latent = None if tensordict is None else tensordict.get(self.obs_key, None)
        if latent is not None:
            expected = (*batch_size, self.latent_dim)
            if tuple(latent.shape) != expected:
                raise ValueError(f"reset: {self.obs_key!r} must be shaped {expected}, got {tuple(latent.shape)}")
            latent = latent.to(self.device, torch.float32).clone()
        elif self.start_latents is not None:
            idx = torch.randint(self.start_latents.shape[0], (batch_size.numel(),), generator=self.generator)
            latent = self.start_latents[idx].reshape(*batch_size, self.latent_dim).to(self.device)
        else:
            latent = torch.zeros(*batch_size, self.latent_dim, device=self.device)
        out = self.full_done_spec_unbatched.zero(batch_size)
        out.set(self.obs_key, latent)
        for key, spec in self.recurrent_specs.items(True, True):
            out.set(key, spec.zero(batch_size))
        return out

    def _score(self, inputs: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor, torch.Tensor | None]:
        """Runs the reward module; ``(its output, reward [...], members [..., E] or None)`` (bonus included)."""
        out = self.reward(inputs)
        reward = out.get(self.model_reward_key).float()
        if reward.shape == (*inputs.batch_size, 1):
            reward = reward.squeeze(-1)
        if reward.shape != inputs.batch_size:
            raise ValueError(f"the reward module's {self.model_reward_key!r} must be [*B, 1] or [*B] with B "
                             f"{tuple(inputs.batch_size)}, got {tuple(reward.shape)}")
        if self.reward_weight != 1.0:
            reward = reward * self.reward_weight
        rnd = self.world_model.rnd
        if rnd is not None and self.rnd_weight != 0.0:
            reward = reward + self.rnd_weight * rnd.bonus(inputs.get(self.obs_key)).float()
        members = None if self.num_members is None else out.get(self.members_key).float()
        return out, reward, members

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        latent = tensordict.get(self.obs_key)
        action = tensordict.get(self.model_action_key)
        nxt = self.model.step(latent, action, generator=self.generator, sample=self.sample).float()
        inputs = tensordict.select(*self.reward.in_keys, strict=False).exclude(self.obs_key)
        inputs.set(self.obs_key, nxt)
        if self.is_init_key in self.reward.in_keys and self.is_init_key not in inputs.keys(True):
            inputs.set(self.is_init_key, torch.zeros(*tensordict.batch_size, 1, dtype=torch.bool, device=nxt.device))
        scored, reward, members = self._score(inputs)
        out = self.full_done_spec_unbatched.zero(tensordict.batch_size)
        out.set(self.obs_key, nxt)
        out.set(self.model_reward_key, reward.unsqueeze(-1))
        if members is not None:
            out.set(self.members_key, members)
        if keys.NEXT in scored.keys():
            out.update(scored.get(keys.NEXT))  # a recurrent reward's next hidden states
        return out

    # ------------------------------------------------------------------ fast path
    @torch.no_grad()
    def imagine(
        self, latent0: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Rolls action sequences out in the latent model, on plain tensors.

        The prior runs step by step over all sequences at once; the reward
        module then scores the ``[N, H]`` latent sequences in one call under
        ``set_recurrent_mode(True)`` with ``is_init`` True at the first step
        (a recurrent reward starts from zeros; a per-step one ignores both).

        Args:
            latent0: start latents ``[*B, D]``.
            actions: action sequences ``[*B, *S, H, A]``; ``latent0`` is
                broadcast over the extra dims ``S`` (a population ``K``).
            generator: draws the prior states; defaults to the env's.

        Returns:
            ``(latents [*B, *S, H, D], reward [*B, *S, H], members [*B, *S, H, E] or None)``;
            ``latents[..., t, :]`` follows ``actions[..., t, :]``.
        """
        if latent0.ndim < 1 or latent0.shape[-1] != self.latent_dim:
            raise ValueError(f"imagine: {self.obs_key!r} must be shaped [..., {self.latent_dim}], "
                             f"got {tuple(latent0.shape)}")
        action_dim = self.full_action_spec[self.model_action_key].shape[-1]
        if actions.ndim < 2 or actions.shape[-1] != action_dim:
            raise ValueError(f"imagine: {self.model_action_key!r} must be shaped [..., H, {action_dim}], "
                             f"got {tuple(actions.shape)}")
        lead, horizon, b = actions.shape[:-2], actions.shape[-2], latent0.shape[:-1]
        if tuple(lead[: len(b)]) != tuple(b):
            raise ValueError(f"imagine: the leading dims of {self.model_action_key!r} {tuple(lead)} must start "
                             f"with those of {self.obs_key!r} {tuple(b)}")
        latent = latent0.float().reshape(*b, *([1] * (len(lead) - len(b))), self.latent_dim)
        latent = latent.expand(*lead, self.latent_dim).reshape(-1, self.latent_dim)
        flat_actions = actions.reshape(-1, horizon, action_dim).float()
        gen = self.generator if generator is None else generator
        latents = self.model.imagine(latent, flat_actions, generator=gen, sample=self.sample).float()
        n = latents.shape[0]
        is_init = torch.zeros(n, horizon, 1, dtype=torch.bool, device=latents.device)
        is_init[:, 0] = True
        inputs = TensorDict({self.obs_key: latents, self.model_action_key: flat_actions, self.is_init_key: is_init},
                            batch_size=[n, horizon])
        with set_recurrent_mode(True):
            _, reward, members = self._score(inputs)
        return (
            latents.reshape(*lead, horizon, self.latent_dim),
            reward.reshape(*lead, horizon),
            None if members is None else members.reshape(*lead, horizon, self.num_members),
        )
