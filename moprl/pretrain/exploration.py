"""Exploration data collection for the dynamics model.

:func:`collect_random` fills a transitions replay buffer with uniformly random
actions, through a TorchRL :class:`~torchrl.collectors.Collector`.

Examples:
    >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
    >>> from moprl.pretrain.exploration import collect_random
    >>> buffer, env_steps = collect_random(ContinuousActionVecMockEnv, num_trajectories=2, max_steps=5, seed=0)
    >>> len(buffer), env_steps
    (10, 10)
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import RandomPolicy

from moprl import keys

__all__ = ["collect_random"]

logger = logging.getLogger(__name__)


def collect_random(
    env: EnvBase | Callable[[], EnvBase],
    num_trajectories: int,
    max_steps: int | None = None,
    storage_dir: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[TensorDictReplayBuffer, int]:
    """Collect ``num_trajectories`` random-action trajectories into a memmap replay buffer.

    Actions are drawn by :class:`torchrl.envs.utils.RandomPolicy` from the
    env's action spec (uniform inside ``Bounded`` specs). With a ``seed`` both
    the env (``set_seed``) and the action draws (a forked global generator,
    so the caller's RNG state is untouched) are seeded and the data is
    reproducible.

    The collector runs one trajectory per batch, so each batch ends on a
    done/truncated step and the buffer holds whole trajectories in order
    (each with its ``("collector", "traj_ids")``); every stored item is a
    transition ``(obs, action, ("next", obs), ...)``. With fixed-length
    trajectories (the maze: 30 steps) ``buffer[:].reshape(num_trajectories, T)``
    gives them as ``[N, T]``.

    Args:
        env: an env, or a function that makes one.
        num_trajectories: the number of trajectories to collect.
        max_steps: truncate trajectories after this many steps (``None``: the
            env's own done/truncated ends them; required if the env never ends).
        storage_dir: the memmap folder (a fresh temporary folder when ``None``).
        seed: the seed of the env and of the actions.
        progress: called as ``progress(trajectories_done, env_steps)`` after each trajectory.

    Returns:
        ``(buffer, env_steps)``: the filled buffer and the number of real env steps taken.

    Examples:
        >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
        >>> buffer, env_steps = collect_random(ContinuousActionVecMockEnv(), num_trajectories=3, max_steps=4, seed=1)
        >>> env_steps, buffer[:]["collector", "traj_ids"].unique().numel()
        (12, 3)
    """
    if isinstance(num_trajectories, bool) or not isinstance(num_trajectories, int) or num_trajectories < 1:
        raise ValueError(f"num_trajectories must be a positive int, got {num_trajectories!r}")
    if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
        raise ValueError(f"max_steps must be a positive int or None, got {max_steps!r}")
    made_here = not isinstance(env, EnvBase)
    env_obj: EnvBase = env() if made_here else env
    if not isinstance(env_obj, EnvBase):
        raise ValueError(f"env must be an EnvBase or a callable returning one, got {type(env_obj).__name__}")
    if env_obj.batch_size != torch.Size([]):
        raise ValueError(f"collect_random needs an unbatched env, got batch_size={list(env_obj.batch_size)}")
    if seed is not None:
        env_obj.set_seed(seed)
    horizon = max_steps
    if horizon is None:  # the env's own episode length, when it exposes one
        horizon = getattr(env_obj, "max_steps", None) or getattr(env_obj, "horizon", None)
        horizon = horizon if isinstance(horizon, int) and horizon > 0 else None
    # one trajectory per batch when the length is known; otherwise batches of 200 frames
    frames_per_batch = int(horizon) if horizon else 200
    capacity = num_trajectories * frames_per_batch if horizon else max(num_trajectories * 200, 1000)
    storage_dir = storage_dir or tempfile.mkdtemp(prefix="moprl-random-")
    buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(capacity, scratch_dir=storage_dir))

    env_steps = 0
    done_trajs = 0
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        collector = Collector(
            env_obj,
            RandomPolicy(env_obj.full_action_spec),
            frames_per_batch=frames_per_batch,
            total_frames=-1,
            max_frames_per_traj=max_steps,
            auto_register_policy_transforms=False,
        )
        try:
            for batch in collector:
                end = batch.get(keys.NEXT_DONE).reshape(-1)
                truncated = batch.get(("next", keys.TRUNCATED), None)
                if truncated is not None:
                    end = end | truncated.reshape(-1)
                ends = torch.nonzero(end).reshape(-1)
                remaining = num_trajectories - done_trajs
                if ends.numel() >= remaining:
                    # keep up to the end of the last trajectory needed
                    batch = batch[: int(ends[remaining - 1]) + 1]
                    n_new = remaining
                else:
                    n_new = ends.numel()
                if len(buffer) + batch.numel() > capacity:
                    raise RuntimeError(
                        "the trajectories are longer than the storage expected; pass max_steps"
                    )
                buffer.extend(batch)
                env_steps += batch.numel()
                done_trajs += n_new
                if progress is not None:
                    progress(done_trajs, env_steps)
                if done_trajs >= num_trajectories:
                    break
        finally:
            # close the env only when it was made here; a caller's env stays usable
            collector.shutdown(close_env=made_here)
    logger.info("collected %d random trajectories, %d env steps", done_trajs, env_steps)
    return buffer, env_steps
