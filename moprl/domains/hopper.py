"""The Hopper backflip domain: :class:`HopperBackflip`.

The real env is :class:`~moprl.envs.HopperBackflipEnv` (gymnasium ``Hopper-v5``
with the authors' settings). The ground truth is
:func:`~moprl.envs.ground_truth.hopper_backflip_reward`; an episode succeeds
with at least one full backward rotation of the torso
(:func:`~moprl.envs.ground_truth.hopper_rotations`), so the success rate is
the backflip rate. The labeling page's frames come from MuJoCo
(:meth:`HopperBackflip.render_frames` sets each predicted state into the model
and renders it, the paper's Fig. 4); :meth:`HopperBackflip.render_trajectory`
gives the height and torso angle over time beside them.

Examples:
    >>> import torch
    >>> from moprl.domains import make_domain
    >>> hopper = make_domain("hopper", horizon=40)
    >>> hopper.episode_length, hopper.eval_metric
    (40, 'eval/success_rate')
    >>> page = hopper.render_trajectory(torch.zeros(3, 11))
    >>> page["view"], page["torso_angle"]
    ('mujoco', [0.0, 0.0, 0.0])
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from moprl import keys
from moprl.domains.base import Domain, check_trajectory, register_domain
from moprl.envs.ground_truth import HOPPER_ANGLE_INDEX, hopper_backflip_reward, hopper_rotations
from moprl.envs.hopper import HopperBackflipEnv

__all__ = ["HopperBackflip"]


@register_domain
class HopperBackflip(Domain):
    """Hopper backflip (Christiano et al. 2017).

    Args:
        **params: :class:`~moprl.envs.HopperBackflipEnv` options (``horizon``, ``gravity``,
            ``frame_skip``, ``reset_noise``).
    """

    name = "hopper"
    env_cls = HopperBackflipEnv

    @property
    def reward_fn(self):
        return hopper_backflip_reward

    @property
    def success_fn(self):
        return self.success

    @staticmethod
    def rotations(rollout: TensorDictBase) -> torch.Tensor:
        """Full backward rotations of each rollout ``[..., T]`` (from its start and next observations)."""
        return hopper_rotations(rollout.get(keys.OBS), rollout.get(keys.NEXT_OBS))

    def success(self, rollout: TensorDictBase) -> torch.Tensor:
        """At least one full backward rotation of the torso."""
        return self.rotations(rollout) >= 1

    def rollout_stats(self, rollout: TensorDictBase) -> dict[str, float]:
        """``max_rotations``: the most full backward rotations of one trajectory."""
        return {"max_rotations": int(self.rotations(rollout).max())}

    def render_trajectory(self, obs: torch.Tensor, actions: torch.Tensor | None = None) -> dict[str, Any]:
        """A note that frames come from MuJoCo, with the torso height and angle over time.

        Args:
            obs: observations ``[T, 11]`` (``qpos[1:]``, clipped ``qvel``).
            actions: torques ``[T, 3]`` (optional).
        """
        obs = check_trajectory(obs, actions)
        if obs.ndim != 2 or obs.shape[-1] != 11:
            raise ValueError(f"the Hopper page reads observations [T, 11], got {tuple(obs.shape)}")
        return self._page("mujoco", obs, actions,
                          note="frames come from MuJoCo: set Hopper-v5's qpos[1:] and qvel to each predicted "
                               "state and render (HopperBackflipEnv(render=True))",
                          height=obs[:, 0].tolist(), torso_angle=obs[:, HOPPER_ANGLE_INDEX].tolist())

    def render_frames(self, states: torch.Tensor, size: int = 160) -> np.ndarray:
        """MuJoCo frames of predicted states, for the labeling page's animation (the paper's Fig. 4).

        Each state ``[11]`` is set into Hopper-v5's model (``qpos[1:]`` and ``qvel``; ``qpos[0]``, the
        forward position, is not in the state and is set to 0, the camera follows the torso) and rendered.
        The render env is made once per size and kept; call from one thread (its GL context's).

        Args:
            states: observations ``[T, 11]``.
            size: the frame's side in pixels.

        Returns:
            ``[T, size, size, 3]`` uint8 frames.
        """
        states = check_trajectory(states, None)
        if states.ndim != 2 or states.shape[-1] != 11:
            raise ValueError(f"Hopper frames need observations [T, 11], got {tuple(states.shape)}")
        envs = self.__dict__.setdefault("_frame_envs", {})
        if size not in envs:
            envs[size] = HopperBackflipEnv(render=True, render_size=int(size), **self.params)
            envs[size].reset()
        env = envs[size]
        frames = []
        for s in states.double().numpy():
            env.unwrapped.set_state(np.concatenate([[0.0], s[:5]]), s[5:])
            frames.append(env.render_frame())
        return np.stack(frames).astype(np.uint8)

    @torch.no_grad()
    def record_episode(self, make_env: Callable[..., EnvBase], policy, episode_length: int, seed: int,
                       tries: int = 3, size: int = 200) -> dict[str, Any]:
        """The first of ``tries`` episodes with a backflip (else the one that turned most), as frames.

        Returns:
            ``{"frames", "rotations", "eval_seed_offset"}``.
        """
        best = None
        for i in range(tries):
            env = make_env(seed=int(seed) + i, render=True, render_size=size)
            frames = []
            start = env.reset()
            frames.append(env.render_frame())
            td = env.rollout(episode_length, policy, auto_reset=False, tensordict=start, break_when_any_done=False,
                             callback=lambda e, _td, frames=frames: frames.append(e.render_frame()))
            frames.append(env.render_frame())  # TorchRL calls the callback after every step but the last
            rot = int(self.rotations(td[None])[0])
            env.close()
            if best is None or rot > best["rotations"]:
                best = {"frames": frames, "rotations": rot, "eval_seed_offset": i}
            if rot >= 1:
                break
        return best
