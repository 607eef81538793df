"""Soft Actor-Critic built from TorchRL parts, for RND exploration and the PEBBLE baseline.

:class:`SACAgent` bundles a tanh-Gaussian actor
(:class:`~torchrl.modules.ProbabilisticActor` with
:class:`~torchrl.modules.TanhNormal`), twin Q networks, TorchRL's
:class:`~torchrl.objectives.SACLoss` with a TD(0) value estimator, a
:class:`~torchrl.objectives.SoftUpdate` of the target critics, and one Adam
optimiser per loss term. It adds what PEBBLE needs beyond stock SAC: the
reward key is a constructor argument (the learned reward lives beside the
hidden env reward, never in its place) and :meth:`SACAgent.reset_critic`
re-initialises the critics after unsupervised pre-training.

BPref's SAC defaults (``config/agent/sac.yaml``): γ 0.99, initial
temperature 0.1 with a learned temperature (target entropy ``-|A|``),
Adam lr 1e-4 for actor, critic and temperature (3e-4 for actor and critic in
its Meta-world scripts), τ 0.005, MSE critic loss, log-std bounds [-5, 2],
2 × 1024 MLPs (3 × 256 in the Meta-world scripts), batch 1024 (512), the
target critics updated every second step (``target_update_every=2``) and a
log-std squashed into [-5, 2] by ``tanh`` (about ``scale_mapping=
"biased_softplus_0.22_0.0067"``: std 0.22 at a zero output, at least e^-5).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.data import Bounded
    >>> from moprl import keys
    >>> from moprl.agents.sac import SACAgent
    >>> _ = torch.manual_seed(0)
    >>> agent = SACAgent(2, Bounded(-2.0, 2.0, shape=(2,)), num_cells=16, depth=1,
    ...                  reward_key=keys.REWARD_HAT)
    >>> batch = TensorDict({
    ...     keys.OBS: torch.randn(8, 2), keys.ACTION: torch.rand(8, 2) * 4 - 2,
    ...     keys.NEXT: {keys.OBS: torch.randn(8, 2), keys.REWARD_HAT: torch.randn(8, 1),
    ...                 keys.DONE: torch.zeros(8, 1, dtype=torch.bool),
    ...                 keys.TERMINATED: torch.zeros(8, 1, dtype=torch.bool)}}, [8])
    >>> sorted(agent.update(batch))
    ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
    >>> agent.actor(TensorDict({keys.OBS: torch.zeros(3, 2)}, [3]))[keys.ACTION].shape
    torch.Size([3, 2])
"""

from __future__ import annotations

import warnings
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.modules.utils import mappings
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from moprl import keys

__all__ = ["SACAgent", "make_actor", "make_qvalue"]

WEIGHT_INITS = ("default", "orthogonal")

LOC_KEY = keys.LOC
SCALE_KEY = keys.SCALE


def _check_pos_int(value: Any, name: str) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def _check_pos(value: Any, name: str) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0):
        raise ValueError(f"{name} must be > 0, got {value!r}")


def _under_next(key: NestedKey) -> tuple[str, ...]:
    return (keys.NEXT, *key) if isinstance(key, tuple) else (keys.NEXT, key)


def make_actor(
    obs_dim: int,
    action_spec: TensorSpec,
    num_cells: int = 256,
    depth: int = 2,
    activation: type[nn.Module] = nn.ReLU,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
    scale_mapping: str = "biased_softplus_1.0",
    scale_lb: float = 1e-4,
) -> ProbabilisticActor:
    """A tanh-Gaussian SAC actor squashed into ``action_spec``'s bounds.

    Args:
        obs_dim: observation size.
        action_spec: a :class:`~torchrl.data.Bounded` spec ``[A]``.
        num_cells: hidden width.
        depth: hidden layers.
        activation: hidden activation class.
        obs_key: the observation key.
        action_key: where the action is written.
        scale_mapping: TorchRL's map of the net's raw output to the Gaussian's
            std (:class:`~torchrl.modules.NormalParamExtractor`; the default is
            TorchRL's, std 1 at a zero output).
        scale_lb: the std's lower bound.

    Returns:
        The actor; it writes ``action_key`` and ``"sample_log_prob"``-style
        entries as TorchRL's ``ProbabilisticActor`` does.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_actor(2, Bounded(-2.0, 2.0, shape=(2,)), num_cells=8, depth=1)
        >>> a = actor(TensorDict({"observation": torch.zeros(5, 2)}, [5]))["action"]
        >>> bool((a.abs() <= 2).all())
        True
    """
    _check_pos_int(obs_dim, "obs_dim")
    _check_pos_int(num_cells, "num_cells")
    _check_pos_int(depth, "depth")
    if not isinstance(action_spec, Bounded) or action_spec.ndim != 1:
        raise ValueError(f"action_spec must be a 1-D Bounded spec, got {action_spec!r}")
    action_dim = action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=num_cells, depth=depth,
            activation_class=activation),
        NormalParamExtractor(scale_mapping=scale_mapping, scale_lb=scale_lb),
    )
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=[LOC_KEY, SCALE_KEY])
    return ProbabilisticActor(
        module,
        in_keys=[LOC_KEY, SCALE_KEY],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=False,
    )


def make_qvalue(
    obs_dim: int,
    action_dim: int,
    num_cells: int = 256,
    depth: int = 2,
    activation: type[nn.Module] = nn.ReLU,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
) -> ValueOperator:
    """A Q network ``Q(s, a)`` writing ``"state_action_value"``.

    Args:
        obs_dim: observation size.
        action_dim: action size.
        num_cells: hidden width.
        depth: hidden layers.
        activation: hidden activation class.
        obs_key: the observation key.
        action_key: the action key.

    Returns:
        A :class:`~torchrl.modules.ValueOperator`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> q = make_qvalue(2, 2, num_cells=8, depth=1)
        >>> q(TensorDict({"observation": torch.zeros(4, 2), "action": torch.zeros(4, 2)}, [4]))[
        ...     "state_action_value"].shape
        torch.Size([4, 1])
    """
    _check_pos_int(obs_dim, "obs_dim")
    _check_pos_int(action_dim, "action_dim")
    net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=num_cells, depth=depth,
              activation_class=activation)
    return ValueOperator(net, in_keys=[obs_key, action_key])


class SACAgent:
    """SAC (TorchRL ``SACLoss``, TD(0), soft target updates) with a configurable reward key.

    Args:
        obs_dim: observation size.
        action_spec: the env's unbatched :class:`~torchrl.data.Bounded` action spec.
        num_cells: hidden width of actor and critics.
        depth: hidden layers of actor and critics.
        activation: hidden activation class.
        actor_lr: Adam lr of the actor.
        critic_lr: Adam lr of the critics.
        alpha_lr: Adam lr of the temperature.
        alpha_init: the initial temperature (BPref: 0.1).
        gamma: the discount.
        tau: the soft-update rate of the target critics (BPref: 0.005).
        reward_key: the reward the critics learn from, read under ``"next"``.
            Use the learned reward (``keys.REWARD_HAT``), never the env's hidden
            ``keys.REWARD``.
        obs_key: the observation key.
        action_key: the action key.
        target_update_every: soft-update the target critics on every this-many-th
            gradient step (the first included; BPref: 2).
        scale_mapping: the actor's std mapping (see :func:`make_actor`).
        scale_lb: the actor's std lower bound.
        weight_init: ``"default"`` (PyTorch's) or ``"orthogonal"`` (BPref: orthogonal
            weights, zero biases) for every linear layer of actor and critics.

    Examples:
        >>> from torchrl.data import Bounded
        >>> agent = SACAgent(2, Bounded(-1.0, 1.0, shape=(2,)), num_cells=8, depth=1)
        >>> before = [p.clone() for p in agent.loss.qvalue_network_params.values(True, True)]
        >>> agent.reset_critic()
        >>> any(not (a == b).all() for a, b in zip(before, agent.loss.qvalue_network_params.values(True, True)))
        True
    """

    def __init__(
        self,
        obs_dim: int,
        action_spec: TensorSpec,
        num_cells: int = 256,
        depth: int = 2,
        activation: type[nn.Module] = nn.ReLU,
        actor_lr: float = 3e-4,
        critic_lr: float = 3e-4,
        alpha_lr: float = 1e-4,
        alpha_init: float = 0.1,
        gamma: float = 0.99,
        tau: float = 0.005,
        reward_key: NestedKey = keys.REWARD_HAT,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        target_update_every: int = 1,
        scale_mapping: str = "biased_softplus_1.0",
        scale_lb: float = 1e-4,
        weight_init: Literal["default", "orthogonal"] = "default",
    ) -> None:
        _check_pos_int(target_update_every, "target_update_every")
        if weight_init not in WEIGHT_INITS:
            raise ValueError(f"weight_init must be one of {WEIGHT_INITS}, got {weight_init!r}")
        self.weight_init = weight_init
        _check_pos(scale_lb, "scale_lb")
        try:
            mappings(scale_mapping)
        except (NotImplementedError, ValueError) as err:
            raise ValueError(f"scale_mapping {scale_mapping!r} is not one of TorchRL's mappings: {err}") from err
        for name, v in (("actor_lr", actor_lr), ("critic_lr", critic_lr), ("alpha_lr", alpha_lr),
                        ("alpha_init", alpha_init)):
            _check_pos(v, name)
        if not (isinstance(gamma, (int, float)) and 0 <= gamma <= 1):
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        if not (isinstance(tau, (int, float)) and 0 < tau <= 1):
            raise ValueError(f"tau must be in (0, 1], got {tau!r}")
        self.obs_dim = obs_dim
        self.action_spec = action_spec
        self._net_kwargs = {"num_cells": num_cells, "depth": depth, "activation": activation,
                            "obs_key": obs_key, "action_key": action_key}
        self.actor = make_actor(obs_dim, action_spec, **self._net_kwargs, scale_mapping=scale_mapping,
                                scale_lb=float(scale_lb))
        self._init_weights(self.actor)
        self.target_update_every = target_update_every
        self.action_dim = action_spec.shape[-1]
        self.actor_lr, self.critic_lr, self.alpha_lr = float(actor_lr), float(critic_lr), float(alpha_lr)
        self.alpha_init, self.gamma, self.tau = float(alpha_init), float(gamma), float(tau)
        self.reward_key = reward_key
        self.loss = self._make_loss()
        self.target_updater = SoftUpdate(self.loss, tau=self.tau)
        self.actor_optim = torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=self.actor_lr)
        self.critic_optim = self._make_critic_optim()
        self.alpha_optim = torch.optim.Adam([self.loss.log_alpha], lr=self.alpha_lr)
        self.num_updates = 0

    def _init_weights(self, module: nn.Module) -> None:
        if self.weight_init == "orthogonal":
            for m in module.modules():
                if isinstance(m, nn.Linear):
                    nn.init.orthogonal_(m.weight)
                    nn.init.zeros_(m.bias)

    @torch.no_grad()
    def _init_critics(self, loss: SACLoss) -> None:
        # SACLoss draws its critics' parameters anew (uniform in the template's range): init them there
        if self.weight_init != "orthogonal":
            return
        for key, p in loss.qvalue_network_params.items(True, True):
            if key[-1] == "weight":
                for w in p.data:  # one per critic
                    nn.init.orthogonal_(w)
            else:
                p.data.zero_()
        with warnings.catch_warnings():  # the target updater is attached after the loss is made
            warnings.simplefilter("ignore", UserWarning)
            loss.target_qvalue_network_params.data.update_(loss.qvalue_network_params.data)

    def _make_loss(self) -> SACLoss:
        qvalue = make_qvalue(self.obs_dim, self.action_dim, **self._net_kwargs)
        loss = SACLoss(
            self.actor,
            qvalue,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=self.alpha_init,
            action_spec=self.action_spec,
            delay_qvalue=True,
            deactivate_vmap=True,  # a loop over the two critics is faster than vmap on CPU at these sizes
        )
        self._init_critics(loss)
        loss.set_keys(reward=self.reward_key)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=self.gamma)
        return loss

    def _make_critic_optim(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.loss.qvalue_network_params.values(True, True), lr=self.critic_lr)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One gradient step of critics, actor and temperature, then a soft target update.

        Args:
            batch: transitions with ``obs``, ``action`` and under ``"next"``:
                ``obs``, ``reward_key`` ``[B, 1]``, ``done`` and ``terminated``.

        Returns:
            ``loss_qvalue``, ``loss_actor``, ``loss_alpha``, ``alpha`` and ``entropy``.
        """
        reward = batch.get(_under_next(self.reward_key), None)
        if reward is None:
            raise KeyError(f"the SAC batch has no reward under ('next', {self.reward_key!r})")
        out = self.loss(batch)
        total = out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]
        self.critic_optim.zero_grad(set_to_none=True)
        self.actor_optim.zero_grad(set_to_none=True)
        self.alpha_optim.zero_grad(set_to_none=True)
        total.backward()
        self.critic_optim.step()
        self.actor_optim.step()
        self.alpha_optim.step()
        if self.num_updates % self.target_update_every == 0:
            self.target_updater.step()
        self.num_updates += 1
        return {k: float(out[k].detach()) for k in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy")}

    def reset_critic(self) -> None:
        """Re-initialise both critics and their targets (PEBBLE, after unsupervised pre-training).

        The actor and the temperature are kept; the critic optimiser restarts.
        """
        with warnings.catch_warnings():  # the throw-away loss has no target updater of its own
            warnings.simplefilter("ignore", UserWarning)
            fresh = self._make_loss()
            self.loss.qvalue_network_params.data.update_(fresh.qvalue_network_params.data)
            self.loss.target_qvalue_network_params.data.update_(fresh.target_qvalue_network_params.data)
        self.critic_optim = self._make_critic_optim()

    def state_dict(self) -> dict[str, Any]:
        """The loss's parameters and the optimisers' states."""
        return {
            "loss": self.loss.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "alpha_optim": self.alpha_optim.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores what :meth:`state_dict` returned (parameters, targets, temperature, optimisers, count).

        Examples:
            >>> from torchrl.data import Bounded
            >>> a = SACAgent(2, Bounded(-1.0, 1.0, shape=(2,)), num_cells=8, depth=1)
            >>> b = SACAgent(2, Bounded(-1.0, 1.0, shape=(2,)), num_cells=8, depth=1)
            >>> b.load_state_dict(a.state_dict())
            >>> all(bool((x == y).all()) for x, y in zip(a.loss.state_dict().values(), b.loss.state_dict().values()))
            True
        """
        self.loss.load_state_dict(state["loss"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.alpha_optim.load_state_dict(state["alpha_optim"])
        self.num_updates = int(state["num_updates"])
