"""The step, reset and seeding shared by moprl's dm_control envs (the maze and the itch task).

A subclass builds ``self._dm_env`` (a :class:`dm_control.rl.control.Environment`
whose episodes only end at ``self.horizon``), sets its specs, and implements
``_observe(ts)`` (the observation TensorDict of a dm_control time step) and
``_reset``, which calls :meth:`_reset_output` after resetting ``_dm_env``.

Examples:
    >>> import torch
    >>> from moprl.envs import MazeEnv
    >>> from moprl.envs.dm_base import DMControlTimeLimitEnv
    >>> env = MazeEnv(horizon=2)
    >>> isinstance(env, DMControlTimeLimitEnv)
    True
    >>> td = env.rollout(5)
    >>> td.shape, td["next", "truncated"].squeeze(-1).tolist()
    (torch.Size([2]), [False, True])
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from moprl import keys

__all__ = ["DMControlTimeLimitEnv"]


class DMControlTimeLimitEnv(EnvBase):
    """A TorchRL env over a dm_control environment that ends only at its horizon (``truncated``)."""

    _dm_env: Any
    _steps: int
    horizon: int

    @property
    def physics(self) -> Any:
        """The underlying dm_control physics."""
        return self._dm_env.physics

    def _observe(self, ts: Any) -> TensorDict:  # pragma: no cover - every subclass implements it
        raise NotImplementedError

    def _reset_output(self, ts: Any) -> TensorDictBase:
        """Starts the step count and returns the first observation with every done flag False."""
        self._steps = 0
        out = self._observe(ts)
        out.update(self.full_done_spec.zero())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)
        ts = self._dm_env.step(action.detach().cpu().double().numpy())
        self._steps += 1
        out = self._observe(ts)
        out.set(keys.REWARD, torch.tensor([ts.reward], dtype=torch.float32))
        truncated = torch.tensor([self._steps >= self.horizon])
        out.set(keys.TRUNCATED, truncated)
        out.set(keys.TERMINATED, torch.zeros(1, dtype=torch.bool))
        out.set(keys.DONE, truncated.clone())
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._dm_env.task._random = np.random.RandomState(seed)
