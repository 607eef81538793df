"""Behaviour cloning: an ensemble of small MLP policies fitted to demonstrations.

Model-based D-REX (:mod:`moprl.pretrain.drex`) rolls a behaviour-cloned policy
out inside the learned model. Following the authors, the policy is an
ensemble of 5 MLPs with hidden width 32; the action is the members' mean,
clamped to the action bounds.

Each member maps the z-scored observation (statistics fitted on the demos by
:func:`train_bc`) to an action scaled to ``[-1, 1]`` over the bounds
(``action = center + half_range * output``), and is trained by mean squared
error in that scaled space on its own shuffle of the demo steps. The clamp
applies to the policy's output only, so training gradients never vanish at
the bounds.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl.pretrain.bc import BCEnsemble, train_bc
    >>> g = torch.Generator().manual_seed(0)
    >>> obs = torch.rand(2, 10, 2, generator=g)
    >>> demos = TensorDict({"observation": obs, "action": obs[..., [1, 0]] - 0.5}, [2, 10])
    >>> _ = torch.manual_seed(0)
    >>> bc = BCEnsemble(2, 2, num_members=2, action_low=-1.0, action_high=1.0)
    >>> m = train_bc(bc, demos, epochs=40, lr=2e-2, batch_size=20, generator=g)
    >>> m["bc/loss"] < 0.2 * m["bc/loss_initial"]
    True
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from moprl import keys
from moprl.models.dynamics import MLPEnsemble, check_positive_int
from moprl.models.normalizer import Normalizer, check_features, check_finite_rows

__all__ = ["BCEnsemble", "train_bc"]


def _bound(value: float | torch.Tensor, dim: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float32)
    if t.ndim == 0:
        t = t.expand(dim)
    if t.shape != (dim,):
        raise ValueError(f"{name} must be a number or a [{dim}] tensor, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    return t.clone()


class BCEnsemble(TensorDictModuleBase):
    """A behaviour-cloning policy: ``num_members`` MLPs, mean action clamped to the bounds.

    ``forward(td)`` reads ``obs_key`` ``[..., obs_dim]`` (any batch shape) and
    writes ``action_key`` ``[..., action_dim]``. It is deterministic.

    Args:
        obs_dim: observation size.
        action_dim: action size.
        num_members: the number of MLPs (authors: 5).
        num_cells: hidden width (authors: 32).
        depth: the number of hidden layers.
        action_low: the lower action bound (a number or a ``[action_dim]`` tensor).
        action_high: the upper action bound.
        activation: the hidden activation class.
        obs_key: the observation key read.
        action_key: the action key written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> bc = BCEnsemble(2, 2, action_low=-2.0, action_high=2.0)
        >>> td = bc(TensorDict({"observation": torch.zeros(3, 7, 2)}, [3, 7]))
        >>> td["action"].shape, bool((td["action"].abs() <= 2).all())
        (torch.Size([3, 7, 2]), True)
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        num_members: int = 5,
        num_cells: int = 32,
        depth: int = 2,
        action_low: float | torch.Tensor = -1.0,
        action_high: float | torch.Tensor = 1.0,
        activation: type[nn.Module] = nn.ReLU,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
    ) -> None:
        super().__init__()
        check_positive_int(obs_dim, "obs_dim")
        check_positive_int(action_dim, "action_dim")
        check_positive_int(num_members, "num_members")
        check_positive_int(num_cells, "num_cells")
        check_positive_int(depth, "depth")
        low = _bound(action_low, action_dim, "action_low")
        high = _bound(action_high, action_dim, "action_high")
        if not (high > low).all():
            raise ValueError(f"action_high must exceed action_low everywhere, got low={low.tolist()}, high={high.tolist()}")
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.num_members = num_members
        self.obs_key = obs_key
        self.action_key = action_key
        self.in_keys = [obs_key]
        self.out_keys = [action_key]
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        self.obs_normalizer = Normalizer(obs_dim)
        self.net = MLPEnsemble(obs_dim, action_dim, num_members=num_members, num_cells=num_cells, depth=depth, activation=activation)

    # ------------------------------------------------------------ scaling
    def _center_half(self) -> tuple[torch.Tensor, torch.Tensor]:
        return (self.action_high + self.action_low) / 2, (self.action_high - self.action_low) / 2

    def scale_action(self, action: torch.Tensor) -> torch.Tensor:
        """Actions in env units -> the members' scaled space (``[-1, 1]`` over the bounds)."""
        center, half = self._center_half()
        return (action - center) / half

    def member_outputs(self, obs: torch.Tensor) -> torch.Tensor:
        """Every member's scaled, unclamped output ``[E, ..., action_dim]``."""
        check_features(obs, self.obs_key, self.obs_dim)
        return self.net(self.obs_normalizer.normalize(obs.float()))

    def action(self, obs: torch.Tensor) -> torch.Tensor:
        """The policy's action for observations ``[..., obs_dim]``: member mean, clamped."""
        center, half = self._center_half()
        act = center + half * self.member_outputs(obs).mean(0)
        return torch.maximum(torch.minimum(act, self.action_high), self.action_low)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``action_key`` for the observation under ``obs_key``."""
        obs = tensordict.get(self.obs_key, None)
        if obs is None:
            raise KeyError(f"BCEnsemble needs key {self.obs_key!r} in the input tensordict")
        tensordict.set(self.action_key, self.action(obs))
        return tensordict


def _demo_tensors(policy: BCEnsemble, demos: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    if not isinstance(demos, TensorDictBase):
        raise ValueError(f"demos must be a TensorDict, got {type(demos).__name__}")
    out = []
    for key, dim in ((policy.obs_key, policy.obs_dim), (policy.action_key, policy.action_dim)):
        value = demos.get(key, None)
        if value is None:
            raise KeyError(f"the demos have no key {key!r}")
        check_features(value, key, dim)
        out.append(value.reshape(-1, dim).float())
    obs, act = out
    if obs.shape[0] != act.shape[0]:
        raise ValueError(
            f"{policy.obs_key!r} has {obs.shape[0]} steps but {policy.action_key!r} has {act.shape[0]}"
        )
    if obs.shape[0] == 0:
        raise ValueError("the demos hold no steps")
    check_finite_rows(**{repr(policy.obs_key): obs, repr(policy.action_key): act})
    return obs, act


def train_bc(
    policy: BCEnsemble,
    demos: TensorDictBase,
    epochs: int = 200,
    lr: float = 1e-3,
    batch_size: int = 64,
    generator: torch.Generator | None = None,
    weight_decay: float = 0.0,
) -> dict[str, Any]:
    """Fit ``policy`` to the demos' ``(observation, action)`` pairs by mean squared error.

    The observation normaliser is fitted on the demos first. Each epoch, every
    member takes its own shuffle of the steps (drawn from ``generator``) in
    minibatches of ``batch_size``; the loss is the members' MSE in the scaled
    action space, summed over action dims and averaged over members. Adam.

    Args:
        policy: the policy to train (its ``obs_key`` and ``action_key`` are read from ``demos``).
        demos: any batch (e.g. ``[K, T]``) holding the observation each action
            was taken in and the action.
        epochs: passes over the data.
        lr: Adam learning rate.
        batch_size: steps per member per update.
        generator: the generator of the shuffles.
        weight_decay: Adam weight decay.

    Returns:
        ``bc/loss_initial`` (full-data loss before training), ``bc/loss``
        (after), ``bc/epochs``, ``bc/num_updates`` and ``bc/num_samples``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> bc = BCEnsemble(1, 1, num_members=2, num_cells=8)
        >>> demos = TensorDict({"observation": torch.zeros(5, 1), "action": torch.full((5, 1), 0.5)}, [5])
        >>> sorted(train_bc(bc, demos, epochs=2))
        ['bc/epochs', 'bc/loss', 'bc/loss_initial', 'bc/num_samples', 'bc/num_updates']
    """
    if not isinstance(policy, BCEnsemble):
        raise ValueError(f"policy must be a BCEnsemble, got {type(policy).__name__}")
    check_positive_int(epochs, "epochs")
    check_positive_int(batch_size, "batch_size")
    if not (isinstance(lr, (int, float)) and lr > 0):
        raise ValueError(f"lr must be > 0, got {lr!r}")
    if not (isinstance(weight_decay, (int, float)) and weight_decay >= 0):
        raise ValueError(f"weight_decay must be >= 0, got {weight_decay!r}")
    obs, act = _demo_tensors(policy, demos)
    policy.obs_normalizer.fit(obs)
    target = policy.scale_action(act)
    n, num_members = obs.shape[0], policy.num_members

    @torch.no_grad()
    def full_loss() -> float:
        pred = policy.member_outputs(obs)  # [E, N, A]
        return float((pred - target).pow(2).sum(-1).mean())

    initial = full_loss()
    optimizer = torch.optim.Adam(policy.net.parameters(), lr=lr, weight_decay=weight_decay)
    policy.train()
    updates = 0
    for _ in range(epochs):
        orders = torch.stack([torch.randperm(n, generator=generator) for _ in range(num_members)])  # [E, N]
        for i in range(0, n, batch_size):
            idx = orders[:, i : i + batch_size]  # [E, b]
            x = policy.obs_normalizer.normalize(obs[idx])
            pred = policy.net.forward_each(x)
            loss = (pred - target[idx]).pow(2).sum(-1).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            updates += 1
    policy.eval()
    final = full_loss()
    if not math.isfinite(final):
        raise RuntimeError(f"behaviour cloning diverged (final loss {final}); lower lr")
    return {
        "bc/loss_initial": initial,
        "bc/loss": final,
        "bc/epochs": float(epochs),
        "bc/num_updates": float(updates),
        "bc/num_samples": float(n),
    }
