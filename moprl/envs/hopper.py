"""Hopper backflip: gymnasium ``Hopper-v5`` through TorchRL with the authors' settings.

:class:`HopperBackflipEnv` (or :func:`make_hopper_backflip_env`) builds ``Hopper-v5`` with 12 physics steps
per env step (gymnasium's ``frame_skip``; TorchRL's own ``frame_skip`` would
repeat the action over 4-step frames instead), reset noise ±0.005, no early
termination and a 40-step time limit, sets the gravity to -5 m/s², and wraps
it in TorchRL's :class:`~torchrl.envs.GymWrapper` (the class behind
``GymEnv``) with two transforms:

* :class:`~torchrl.envs.transforms.DoubleToFloat`: float32 observations;
* :class:`HopperBackflipReward`: ``("next", "reward")`` becomes the hidden
  backflip reward :func:`~moprl.envs.ground_truth.hopper_backflip_reward` of
  the observation *before* the action and the action (the original
  definition), in place of gymnasium's forward-running reward.

The observation is gymnasium's 11-D one: ``qpos[1:]`` (height, torso angle,
three joint angles) and ``clip(qvel, ±10)``. Backflips are counted by
:func:`~moprl.envs.ground_truth.backward_rotations` on the torso angle
``ob[1]``.

Examples:
    >>> from moprl.envs.hopper import HopperBackflipEnv
    >>> env = HopperBackflipEnv(seed=0)
    >>> td = env.rollout(100)
    >>> td.shape, td["observation"].dtype, float(env.gravity[2])
    (torch.Size([40]), torch.float32, -5.0)
"""

from __future__ import annotations

import os

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, DoubleToFloat, GymWrapper, TransformedEnv
from torchrl.envs.transforms import Transform

from moprl import keys
from moprl.envs.ground_truth import hopper_backflip_reward

os.environ.setdefault("MUJOCO_GL", "egl")

__all__ = ["HopperBackflipEnv", "HopperBackflipReward", "make_hopper_backflip_env"]


class HopperBackflipReward(Transform):
    """Replaces the env's reward with the backflip reward of (observation before the step, action).

    Args:
        obs_key: the observation key.
        action_key: the action key.
        reward_key: the reward key (under ``"next"``) that is overwritten.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = HopperBackflipReward()
        >>> ob = torch.zeros(11); ob[7] = -1.0
        >>> td = TensorDict({"observation": ob, "action": torch.zeros(3)}, [])
        >>> nxt = TensorDict({"observation": torch.zeros(11), "reward": torch.zeros(1)}, [])
        >>> t._step(td, nxt)["reward"]
        tensor([1.])
    """

    def __init__(self, obs_key: str = keys.OBS, action_key: str = keys.ACTION, reward_key: str = keys.REWARD):
        super().__init__(in_keys=[obs_key, action_key], out_keys=[reward_key])
        self.obs_key, self.action_key, self.reward_key = obs_key, action_key, reward_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.obs_key)
        action = tensordict.get(self.action_key)
        reward = hopper_backflip_reward(obs.float(), action.float()).unsqueeze(-1)
        next_tensordict.set(self.reward_key, reward.to(torch.float32))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def transform_reward_spec(self, reward_spec):
        return reward_spec


def _check_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


class HopperBackflipEnv(TransformedEnv):
    """Hopper-v5 with the backflip settings, as a float32 TorchRL env.

    Args:
        horizon: steps per episode (truncation; no early termination).
        gravity: the vertical gravity (m/s², negative pulls down).
        frame_skip: MuJoCo steps per env step (of 2 ms each).
        reset_noise: the uniform reset-noise half-range of qpos and qvel.
        seed: the env's seed (``None``: unseeded).
        render: make :meth:`render_frame` available (gymnasium ``render_mode="rgb_array"``).
        render_size: the frame's side when ``render``.

    Examples:
        >>> env = HopperBackflipEnv(frame_skip=3)
        >>> env.unwrapped.frame_skip, env.observation_spec["observation"].shape
        (3, torch.Size([11]))
    """

    def __init__(
        self,
        horizon: int = 40,
        gravity: float = -5.0,
        frame_skip: int = 12,
        reset_noise: float = 0.005,
        seed: int | None = None,
        render: bool = False,
        render_size: int = 240,
    ) -> None:
        import gymnasium as gym

        _check_int("horizon", horizon)
        _check_int("frame_skip", frame_skip)
        _check_int("render_size", render_size, 16)
        if isinstance(gravity, bool) or not isinstance(gravity, (int, float)) or not np.isfinite(gravity):
            raise ValueError(f"gravity must be a finite number, got {gravity!r}")
        if isinstance(reset_noise, bool) or not isinstance(reset_noise, (int, float)) or not 0 <= reset_noise <= 0.5:
            raise ValueError(f"reset_noise must be a number in [0, 0.5], got {reset_noise!r}")
        if not isinstance(render, bool):
            raise ValueError(f"render must be a bool, got {render!r}")
        kwargs = {}
        if render:
            kwargs.update(render_mode="rgb_array", width=render_size, height=render_size)
        gym_env = gym.make(
            "Hopper-v5",
            frame_skip=frame_skip,
            reset_noise_scale=float(reset_noise),
            terminate_when_unhealthy=False,
            max_episode_steps=horizon,
            disable_env_checker=True,
            **kwargs,
        )
        gym_env.unwrapped.model.opt.gravity[:] = (0.0, 0.0, float(gravity))
        super().__init__(GymWrapper(gym_env), Compose(DoubleToFloat(), HopperBackflipReward()))
        self._horizon = horizon
        if seed is not None:
            self.set_seed(seed)

    @property
    def horizon(self) -> int:
        """The episode length."""
        return self._horizon

    @property
    def unwrapped(self):
        """The gymnasium ``Hopper-v5`` env (``.model``, ``.data``, ``.frame_skip``)."""
        return self.base_env._env.unwrapped

    @property
    def gravity(self) -> np.ndarray:
        """The model's gravity vector (a copy)."""
        return self.unwrapped.model.opt.gravity.copy()

    def render_frame(self) -> np.ndarray:
        """An RGB frame of the current state (needs ``render=True``)."""
        frame = self.base_env._env.render()
        if frame is None:
            raise RuntimeError("render_frame needs HopperBackflipEnv(render=True)")
        return np.asarray(frame)


def make_hopper_backflip_env(**kwargs) -> HopperBackflipEnv:
    """Builds :class:`HopperBackflipEnv` (the factory form, for ``functools.partial``).

    Examples:
        >>> env = make_hopper_backflip_env(seed=0, horizon=5)
        >>> env.rollout(10).shape
        torch.Size([5])
    """
    return HopperBackflipEnv(**kwargs)
