"""Planning on the true simulator: a reference model for the ceilings on the results pages.

:class:`SimulatorModelEnv` steps copies of a real dm_control env's physics,
so that a planner built for learned models (:class:`~moprl.planning.CEMPlanner`)
can plan with the *true* dynamics. The physics state travels in the
TensorDict under ``keys.SIM_STATE`` (like the learned model's state, it is the
input of each step, so a whole population rolls out from one start);
:class:`SimulatorState` writes that state into the real env's output so the
planner sees it. The reward is a ground-truth function of
``(next observation, action)``, as in :class:`~moprl.models.OracleReward`.

It reads the simulator, so it is a reference (what CEM with the true model
and the true reward reaches), not a learning component.

Examples:
    >>> import torch
    >>> from torchrl.envs import TransformedEnv
    >>> from moprl import keys
    >>> from moprl.envs import ItchScratchEnv, itch_reward
    >>> from moprl.envs.simulator_env import SimulatorModelEnv, SimulatorState
    >>> real = TransformedEnv(ItchScratchEnv(seed=0, horizon=5), SimulatorState())
    >>> start = real.reset()
    >>> sim = SimulatorModelEnv(real.base_env, itch_reward)
    >>> batch = start.select(keys.OBS, keys.SIM_STATE).expand(4).clone()
    >>> out = sim.rollout(3, auto_reset=False, tensordict=batch)
    >>> out[keys.NEXT_OBS].shape, out[keys.NEXT_REWARD].shape
    (torch.Size([4, 3, 4]), torch.Size([4, 3, 1]))
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, Transform

from moprl import keys
from moprl.envs.dm_base import DMControlTimeLimitEnv

__all__ = ["SimulatorModelEnv", "SimulatorState"]


def _flat_observation(task, physics) -> np.ndarray:
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in task.get_observation(physics).values()])


class SimulatorState(Transform):
    """Writes the base env's physics state (``physics.get_state()``, float64) under ``state_key``
    at reset and after each step, for :class:`SimulatorModelEnv`.

    Args:
        state_key: where the state goes.
    """

    def __init__(self, state_key: NestedKey = keys.SIM_STATE) -> None:
        super().__init__(in_keys=[], out_keys=[state_key])
        self.state_key = state_key

    def _physics(self):
        env = self.parent.base_env if self.parent is not None else None
        if not isinstance(env, DMControlTimeLimitEnv):
            raise TypeError(f"SimulatorState needs a dm_control-based moprl env as its base env, got {type(env)}")
        return env.physics

    def _write(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = torch.as_tensor(self._physics().get_state(), dtype=torch.float64)
        return tensordict.set(self.state_key, state.expand(*tensordict.batch_size, state.numel()).clone())

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        size = self._physics().get_state().size
        observation_spec[self.state_key] = Unbounded((size,), dtype=torch.float64, device=observation_spec.device)
        return observation_spec


class SimulatorModelEnv(EnvBase):
    """A batch of copies of a real env's physics, stepped from the states in the input.

    Each step restores every batch element's physics from ``state_key``, applies the task's
    ``before_step`` (the real env's action semantics), steps the env's number of MuJoCo
    substeps, and writes the next observation (the task's observation, flattened), the next
    physics state and ``reward_fn(next_obs, action)``. The copies share the real env's model,
    so per-episode model changes (the itch's position) are seen; the real env is never stepped.
    Episodes do not end inside it (a planner masks steps past the episode's end itself).

    Args:
        env: the real env (a :class:`~moprl.envs.dm_base.DMControlTimeLimitEnv` with a flat
            state observation, e.g. :class:`~moprl.envs.ItchScratchEnv`).
        reward_fn: ``(next_obs [..., D], action [..., A]) -> [...]``, e.g. :func:`~moprl.envs.itch_reward`.
        obs_key: the observation key (the real env's).
        state_key: the physics-state key (as :class:`SimulatorState` writes it).
        action_key: the action key.
        reward_key: where the reward goes (under ``"next"``).
    """

    batch_locked = False

    def __init__(
        self,
        env: DMControlTimeLimitEnv,
        reward_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        obs_key: NestedKey = keys.OBS,
        state_key: NestedKey = keys.SIM_STATE,
        action_key: NestedKey = keys.ACTION,
        reward_key: NestedKey = keys.REWARD,
    ) -> None:
        if not isinstance(env, DMControlTimeLimitEnv):
            raise TypeError(f"env must be a dm_control-based moprl env (DMControlTimeLimitEnv), got {type(env)}")
        if not callable(reward_fn):
            raise TypeError(f"reward_fn must be callable, got {type(reward_fn)}")
        super().__init__(device="cpu")
        self.real_env, self.reward_fn = env, reward_fn
        self.obs_key, self.state_key, self.model_action_key = obs_key, state_key, action_key
        self.model_reward_key = reward_key
        self._dm = env._dm_env
        self._task = copy.deepcopy(self._dm.task)  # before_step may keep per-step values on the task
        obs_spec = env.observation_spec[obs_key]
        physics = env.physics
        if _flat_observation(self._task, physics).shape != tuple(obs_spec.shape):
            raise ValueError(
                f"the task's observation flattens to {_flat_observation(self._task, physics).shape}, but the env's "
                f"{obs_key!r} is {tuple(obs_spec.shape)}: SimulatorModelEnv needs a flat state observation"
            )
        self._pool: list = []
        size = physics.get_state().size
        self.observation_spec = Composite({obs_key: obs_spec.clone(), state_key: Unbounded((size,), dtype=torch.float64)})
        self.full_action_spec = Composite({action_key: env.action_spec.clone()})
        self.reward_spec = Unbounded((1,))

    def _physics(self, n: int) -> list:
        while len(self._pool) < n:
            self._pool.append(self.real_env.physics.copy(share_model=True))
        return self._pool[:n]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Every element at the real env's current state (a planner passes its start instead)."""
        batch = tensordict.batch_size if tensordict is not None else self.batch_size
        physics = self.real_env.physics
        obs = torch.as_tensor(_flat_observation(self._task, physics), dtype=torch.float32)
        state = torch.as_tensor(physics.get_state(), dtype=torch.float64)
        out = self.full_done_spec.zero(batch)
        out.set(self.obs_key, obs.expand(*batch, obs.numel()).clone())
        return out.set(self.state_key, state.expand(*batch, state.numel()).clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        action = tensordict.get(self.model_action_key)
        states = tensordict.get(self.state_key).reshape(-1, tensordict.get(self.state_key).shape[-1])
        acts = action.detach().reshape(states.shape[0], -1).double().numpy()
        states_np = states.detach().numpy()
        obs, new = [], []
        for physics, s, a in zip(self._physics(states.shape[0]), states_np, acts, strict=True):
            physics.set_state(s)
            self._task.before_step(a, physics)
            physics.step(self._dm._n_sub_steps)
            self._task.after_step(physics)
            obs.append(_flat_observation(self._task, physics))
            new.append(physics.get_state())
        next_obs = torch.as_tensor(np.stack(obs), dtype=torch.float32).reshape(*batch, -1)
        out = self.full_done_spec.zero(batch)
        out.set(self.obs_key, next_obs)
        out.set(self.state_key, torch.as_tensor(np.stack(new), dtype=torch.float64).reshape(*batch, -1))
        reward = self.reward_fn(next_obs, action.float())
        return out.set(self.model_reward_key, reward.reshape(*batch, 1).float())

    def _set_seed(self, seed: int | None) -> None:
        """The simulator is deterministic; nothing to seed."""
