"""D-REX's noisy rollouts: ε-greedy noise around a BC policy, rolled out in the learned model.

Step 2 of model-based D-REX (:mod:`moprl.pretrain.drex`): :func:`drex_rollouts`
rolls a behaviour-cloning policy out inside a
:class:`~moprl.envs.model_env.LearnedModelEnv` under :class:`EpsilonGreedy` noise,
every start × noise level × rollout in one batch, and stores each rollout's ε under
:data:`DREX_NOISE`. Both names are re-exported by :mod:`moprl.pretrain.drex`.

Examples:
    >>> import torch
    >>> from moprl.testing import make_toy_model_env
    >>> from moprl.pretrain.bc import BCEnsemble
    >>> out = drex_rollouts(make_toy_model_env(), BCEnsemble(2, 2), torch.zeros(1, 2), rollouts_per_level=2,
    ...                     horizon=3, generator=torch.Generator().manual_seed(0))
    >>> out.batch_size  # [K starts, L levels, N rollouts, T steps]
    torch.Size([1, 4, 2, 3])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, TensorSpec

from moprl import keys
from moprl.models.dynamics import check_positive_int

__all__ = ["DEFAULT_NOISE_LEVELS", "DREX_NOISE", "EpsilonGreedy", "drex_rollouts"]

DREX_NOISE = keys.DREX_NOISE
#: The authors' ε levels.
DEFAULT_NOISE_LEVELS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)


def action_bounds(action_spec: TensorSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """The finite ``(low, high)`` float bounds of a :class:`~torchrl.data.Bounded` action spec."""
    space = getattr(action_spec, "space", None)
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if not isinstance(action_spec, Bounded) or low is None or high is None:
        raise ValueError(
            f"action_spec must be bounded (a Bounded spec) to draw uniform actions, got {type(action_spec).__name__}"
        )
    low, high = low.float(), high.float()
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError("action_spec must have finite bounds to draw uniform actions")
    return low, high


class EpsilonGreedy(TensorDictModuleBase):
    """ε-greedy noise around a policy: with probability ε a uniformly random action.

    Each sample (each element of the batch) flips its own coin every step:
    with probability ``eps`` its action is replaced by one drawn uniformly
    inside ``action_spec``'s bounds, otherwise ``policy``'s action is kept.

    Args:
        policy: a TensorDict policy that writes ``action_key``.
        action_spec: the (unbatched) bounded action spec ``[A]``.
        eps: the noise level in ``[0, 1]``: a number, or a tensor that
            broadcasts against the batch shape (e.g. ``[B]`` for a batch of
            ``B`` rollouts, one level each). Required: there is no default ε.
        generator: the generator of the coins and the random actions.
        action_key: the action key.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> zero = lambda td: td.set("action", torch.zeros(td.batch_size + (2,)))
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> noisy = EpsilonGreedy(zero, spec, eps=torch.tensor([0.0, 1.0]), generator=torch.Generator().manual_seed(0))
        >>> act = noisy(TensorDict({}, [2]))["action"]
        >>> bool((act[0] == 0).all()), bool((act[1] != 0).all())
        (True, True)
    """

    def __init__(
        self,
        policy: Callable[[TensorDictBase], TensorDictBase],
        action_spec: TensorSpec,
        eps: float | torch.Tensor,
        generator: torch.Generator | None = None,
        action_key: NestedKey = keys.ACTION,
    ) -> None:
        super().__init__()
        if not callable(policy):
            raise ValueError(f"policy must be callable, got {type(policy).__name__}")
        if action_spec is None or len(action_spec.shape) != 1:
            raise ValueError(
                "action_spec must be an unbatched 1-D spec [A], got "
                f"{None if action_spec is None else tuple(action_spec.shape)}"
            )
        low, high = action_bounds(action_spec)
        eps_t = torch.as_tensor(eps, dtype=torch.float32)
        if eps_t.numel() == 0 or not torch.isfinite(eps_t).all() or (eps_t < 0).any() or (eps_t > 1).any():
            raise ValueError(f"eps must lie in [0, 1], got {eps!r}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        self.policy = policy
        self.generator = generator
        self.action_key = action_key
        self.register_buffer("eps", eps_t.clone())
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.in_keys = list(getattr(policy, "in_keys", []))
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Run the policy, then replace each sample's action with probability ε."""
        tensordict = self.policy(tensordict)
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(f"the policy did not write {self.action_key!r}")
        if action.shape[-1:] != self.low.shape:
            raise ValueError(
                f"{self.action_key!r} must be shaped [..., {self.low.shape[0]}], got {tuple(action.shape)}"
            )
        batch = action.shape[:-1]
        try:
            eps = self.eps.to(action.device).expand(batch) if self.eps.ndim else self.eps
        except RuntimeError:
            raise ValueError(
                f"eps shaped {tuple(self.eps.shape)} does not broadcast against the batch {tuple(batch)}"
            ) from None
        coin = torch.rand(batch, generator=self.generator, device=action.device) < eps
        uniform = torch.rand(action.shape, generator=self.generator, device=action.device)
        random_action = (self.low + (self.high - self.low) * uniform).to(action.dtype)
        tensordict.set(self.action_key, torch.where(coin.unsqueeze(-1), random_action, action))
        return tensordict


def check_noise_levels(noise_levels: Sequence[float]) -> torch.Tensor:
    """The ε levels as a tensor: at least two, strictly increasing, in ``[0, 1]`` (else ``ValueError``)."""
    levels = torch.as_tensor(list(noise_levels), dtype=torch.float32)
    if levels.ndim != 1 or levels.numel() < 2:
        raise ValueError(f"noise_levels must hold at least two levels, got {list(noise_levels)}")
    if (levels < 0).any() or (levels > 1).any() or not torch.isfinite(levels).all():
        raise ValueError(f"noise_levels must lie in [0, 1], got {levels.tolist()}")
    if not (levels[1:] > levels[:-1]).all():
        raise ValueError(f"noise_levels must be strictly increasing, got {levels.tolist()}")
    return levels


@torch.no_grad()
def drex_rollouts(
    model_env: Any,
    bc_policy: Callable[[TensorDictBase], TensorDictBase],
    start_obs: torch.Tensor,
    noise_levels: Sequence[float] = DEFAULT_NOISE_LEVELS,
    rollouts_per_level: int = 10,
    horizon: int = 30,
    generator: torch.Generator | None = None,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
    noise_key: NestedKey = DREX_NOISE,
) -> TensorDict:
    """Closed-loop ε-greedy BC rollouts inside the learned model, all in one batch.

    Every start × level × rollout is one element of a single batch of
    ``K * L * N`` model-env rollouts (``model_env.rollout(horizon,
    policy=EpsilonGreedy(...), auto_reset=False, break_when_any_done=False)``
    from ``model_env.reset`` at the starts), each element with its own ε.

    Args:
        model_env: a :class:`~moprl.envs.model_env.LearnedModelEnv` (any
            TorchRL env that accepts a batch of starts through ``reset`` and
            is bounded in its action spec). It is never a real env here.
        bc_policy: the policy to perturb (e.g. a trained
            :class:`~moprl.pretrain.bc.BCEnsemble`); it must write the model
            env's action key.
        start_obs: the start states ``[K, D]`` (usually the demos' first states).
        noise_levels: the ε levels, strictly increasing, in ``[0, 1]``.
        rollouts_per_level: ``N``, rollouts per start and level.
        horizon: ``T``, steps per rollout.
        generator: the generator of the noise (the model env's own
            generator drives any random ensemble propagation).
        obs_key: the output key of the states reached.
        action_key: the output key of the actions.
        noise_key: the output key of each rollout's ε.

    Returns:
        A TensorDict with batch ``[K, L, N, T]``: ``obs_key`` (the state
        reached after each action, ``[K, L, N, T, D]``), ``action_key``,
        ``noise_key`` (ε), ``START_ID`` (the start's index ``k``) and
        ``REWARD_HAT`` (the model env's planning reward of each step).

    Examples:
        >>> import torch
        >>> from moprl.testing import make_toy_model_env
        >>> from moprl.pretrain.bc import BCEnsemble
        >>> env = make_toy_model_env()
        >>> out = drex_rollouts(env, BCEnsemble(2, 2), torch.zeros(1, 2), noise_levels=(0.0, 1.0),
        ...                     rollouts_per_level=2, horizon=3, generator=torch.Generator().manual_seed(0))
        >>> out["observation"].shape, out["drex_noise"][0, :, 0, 0]
        (torch.Size([1, 2, 2, 3, 2]), tensor([0., 1.]))
    """
    levels = check_noise_levels(noise_levels)
    check_positive_int(rollouts_per_level, "rollouts_per_level")
    check_positive_int(horizon, "horizon")
    env_obs_key = getattr(model_env, "obs_key", keys.OBS)
    env_action_key = getattr(model_env, "model_action_key", keys.ACTION)
    obs_dim = getattr(model_env, "obs_dim", None)
    if not isinstance(start_obs, torch.Tensor) or start_obs.ndim != 2 or start_obs.shape[0] < 1:
        raise ValueError(f"start_obs must be a tensor shaped [K, D], got {getattr(start_obs, 'shape', start_obs)}")
    if obs_dim is not None and start_obs.shape[-1] != obs_dim:
        raise ValueError(f"start_obs must be shaped [K, {obs_dim}], got {tuple(start_obs.shape)}")
    if not torch.isfinite(start_obs).all():
        raise ValueError("start_obs holds NaN or inf")
    action_spec = model_env.full_action_spec[env_action_key]
    k, d = start_obs.shape
    num_levels, n = levels.numel(), rollouts_per_level
    b = k * num_levels * n
    starts = start_obs.float()[:, None, None].expand(k, num_levels, n, d).reshape(b, d)
    eps = levels[None, :, None].expand(k, num_levels, n).reshape(b)
    start_id = torch.arange(k)[:, None, None].expand(k, num_levels, n).reshape(b)
    policy = EpsilonGreedy(bc_policy, action_spec, eps, generator=generator, action_key=env_action_key)
    td0 = model_env.reset(TensorDict({env_obs_key: starts}, batch_size=[b]))
    traj = model_env.rollout(
        horizon, policy=policy, tensordict=td0, auto_reset=False, break_when_any_done=False
    ).contiguous()  # [B, T]
    if traj.batch_size != torch.Size([b, horizon]):
        raise RuntimeError(f"the model rollout has batch {list(traj.batch_size)}, expected {[b, horizon]}")
    content = {
        obs_key: traj.get((keys.NEXT, env_obs_key)),
        action_key: traj.get(env_action_key),
        noise_key: eps[:, None].expand(b, horizon).clone(),
        keys.START_ID: start_id[:, None].expand(b, horizon).clone(),
    }
    reward_key = getattr(model_env, "model_reward_key", None)
    if reward_key is not None and (keys.NEXT, reward_key) in traj.keys(include_nested=True):
        content[keys.REWARD_HAT] = traj.get((keys.NEXT, reward_key)).reshape(b, horizon)
    return TensorDict(content, batch_size=[b, horizon]).reshape(k, num_levels, n, horizon)
