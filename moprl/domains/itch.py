"""The itch-scratching domain: :class:`ItchScratch`.

The real env is :class:`~moprl.envs.ItchScratchEnv` (a scratcher tip above a
forearm; the state is the tip's offset from the itch and the contact force at
the itch). The ground truth is :func:`~moprl.envs.ground_truth.itch_reward`;
the task has no success rule, so evaluation reports the average true return.
The reference controller (:class:`~moprl.envs.ItchReachController`, which
reads the true state) is the task's ceiling on the results page; the scripted
demonstrator of D-REX's demos is that controller with another gain and
Gaussian action noise (:class:`~moprl.pretrain.NoisyDemonstrator`). The labeling page shows the tip's path
relative to the itch and the contact force over time.

Examples:
    >>> import torch
    >>> from moprl.domains import make_domain
    >>> itch = make_domain("itch", horizon=20)
    >>> itch.episode_length, itch.eval_metric, itch.success_fn is None
    (20, 'eval/return', True)
    >>> page = itch.render_trajectory(torch.tensor([[0.0, 0.0, 0.05, 0.0], [0.0, 0.0, 0.01, 2.0]]))
    >>> page["view"], page["force"], "scratching" in page  # the task's radius and force window, not its verdict
    ('itch', [0.0, 2.0], False)
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from moprl import keys
from moprl.domains.base import Domain, check_trajectory, register_domain
from moprl.envs.ground_truth import ITCH_FORCE_LIMIT, ITCH_RADIUS, itch_reward, itch_scratching
from moprl.envs.itch import ARM_LENGTH, ARM_RADIUS, STEP_SIZE, ItchReachController, ItchScratchEnv

__all__ = ["ItchScratch"]


@register_domain
class ItchScratch(Domain):
    """Itch scratching (a MuJoCo version of Assistive Gym's ScratchItch).

    Args:
        **params: :class:`~moprl.envs.ItchScratchEnv` options (``horizon``, ``step_size``,
            ``itch_along``, ``itch_around``, ``start_height``, ...).
    """

    name = "itch"
    env_cls = ItchScratchEnv

    @property
    def layout(self) -> dict[str, Any]:
        """The forearm, the itch zone and the itch's range, with the parameters."""
        return {"arm_length": ARM_LENGTH, "arm_radius": ARM_RADIUS, "itch_radius": ITCH_RADIUS,
                "force_limit": ITCH_FORCE_LIMIT, **self.params}

    @property
    def reward_fn(self):
        return itch_reward

    def rollout_stats(self, rollout: TensorDictBase) -> dict[str, float]:
        """``contact_fraction`` (steps with a force at the itch), ``scratch_fraction`` (steps that earn the
        scratch bonus) and ``distance`` (the mean tip distance over each trajectory's last 10 steps, m)."""
        nxt = rollout.get(keys.NEXT_OBS)
        return {"contact_fraction": float((nxt[..., 3] > 0).float().mean()),
                "scratch_fraction": float(itch_scratching(nxt).float().mean()),
                "distance": float(nxt[..., -10:, :3].norm(dim=-1).mean())}

    def demonstrator(self, *, noise_std: float, gain: float, generator: torch.Generator | None = None):
        """:class:`~moprl.envs.ItchReachController` with ``gain`` (the reference uses 1: it reaches its
        target in one step when close), plus Gaussian action noise of ``noise_std`` in action units,
        clipped to the action bound of 1."""
        from moprl.pretrain.demos import NoisyDemonstrator

        ctrl = ItchReachController(gain=gain, step_size=self.params.get("step_size", STEP_SIZE))
        return NoisyDemonstrator(ctrl, noise_std=noise_std, low=-1.0, high=1.0, generator=generator)

    def reference_policy(self) -> ItchReachController:
        """:class:`~moprl.envs.ItchReachController` with the env's step size."""
        return ItchReachController(step_size=self.params.get("step_size", STEP_SIZE))

    def render_trajectory(self, obs: torch.Tensor, actions: torch.Tensor | None = None) -> dict[str, Any]:
        """The tip's path relative to the itch (m), its distance, the contact force (N) over time and
        whether each step scratches.

        Args:
            obs: states ``[T, 4]`` (``tip - itch``, force).
            actions: ``[T, 3]`` (optional).
        """
        obs = check_trajectory(obs, actions)
        if obs.ndim != 2 or obs.shape[-1] != 4:
            raise ValueError(f"the itch page draws states [T, 4], got {tuple(obs.shape)}")
        return self._page("itch", obs, actions, itch_radius=ITCH_RADIUS, force_limit=ITCH_FORCE_LIMIT,
                          tip_offset=obs[:, :3].tolist(), distance=obs[:, :3].norm(dim=-1).tolist(),
                          force=obs[:, 3].tolist())
