"""The maze's hand-coded reference controller (:class:`MazeWaypointController`), on the true position.

Examples:
    >>> from moprl.envs.maze_controller import MazeWaypointController
    >>> MazeWaypointController().gain
    10.0
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from moprl import keys
from moprl.envs.ground_truth import MAZE_GOAL

__all__ = ["MazeWaypointController"]


class MazeWaypointController(torch.nn.Module):
    """A hand-coded reference controller: a P-controller through the wall openings.

    It steers towards the first waypoint until it reaches the waypoint's x, then
    the second, then the goal, with ``action = clip(gain * (target - position),
    ±f_max)``. A waypoint is passed rightwards if the next one lies right of it (reached
    past ``x - tol``), else leftwards (past ``x + tol``): a path may lead back. It is
    the domain's reference expert (``benchmarks/maze_reference.py``) and the
    base of the scripted demonstrator. It reads the true position, so it is not
    a learning component.

    Args:
        gain: the proportional gain.
        f_max: the action bound.
        waypoints: the targets, in order, the goal last; the default passes the paper's openings.
        tol: a waypoint counts as reached once the agent is within ``tol`` of its x.
        obs_key: the position key.
        action_key: where the action is written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> ctrl = MazeWaypointController()
        >>> td = ctrl(TensorDict({"observation": torch.tensor([[-0.2, 0.0]])}, [1]))
        >>> [[round(v, 4) for v in row] for row in td["action"].tolist()]
        [[0.5, -1.25]]
    """

    def __init__(
        self,
        gain: float = 10.0,
        f_max: float = 2.0,
        waypoints: Sequence[tuple[float, float]] = ((-0.15, -0.125), (0.15, 0.125), MAZE_GOAL),
        tol: float = 0.02,
        obs_key: str = keys.OBS,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__()
        self.tol = float(tol)
        if gain <= 0 or f_max <= 0:
            raise ValueError(f"gain and f_max must be positive, got gain={gain}, f_max={f_max}")
        self.gain = float(gain)
        self.f_max = float(f_max)
        wp = torch.tensor(waypoints, dtype=torch.float32)
        if wp.ndim != 2 or wp.shape[0] < 1 or wp.shape[1] != 2:
            raise ValueError(f"waypoints must be one or more (x, y) points, the goal last, got {waypoints!r}")
        self.register_buffer("waypoints", wp)
        self.obs_key = obs_key
        self.action_key = action_key

    def action(self, pos: torch.Tensor) -> torch.Tensor:
        """The action for positions ``[..., 2]``."""
        wp = self.waypoints
        if len(wp) == 1:
            return (self.gain * (wp[0] - pos)).clamp(-self.f_max, self.f_max)
        # the first waypoint whose x the agent has not reached (within ``tol``, going its way); the goal last
        rightwards = wp[1:, 0] >= wp[:-1, 0]
        ahead = torch.where(rightwards, pos[..., :1] < wp[:-1, 0] - self.tol, pos[..., :1] > wp[:-1, 0] + self.tol)
        idx = torch.where(ahead.any(-1), ahead.float().argmax(-1), torch.full_like(ahead[..., 0], len(wp) - 1, dtype=torch.long))
        target = wp[idx]
        return (self.gain * (target - pos)).clamp(-self.f_max, self.f_max)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.action_key, self.action(tensordict.get(self.obs_key)))
        return tensordict
