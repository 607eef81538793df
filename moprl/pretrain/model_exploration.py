"""Exploration by planning for novelty in a learned model: CEM on the RND bonus as the explorer.

:func:`collect_model_rnd` starts with uniform random trajectories, then
alternates: fit a dynamics model and an RND bonus on everything collected so
far, and collect the next trajectories with a planner that maximises the bonus
inside the model (no task reward). States the data never reached (the model
extrapolates into them, the bonus is high there) are planned towards, so the
real env is driven to their edge: on the itch task, the arm's surface, where
random actions from 10-20 cm above almost never arrive. The data it returns is
what :func:`~moprl.pretrain.exploration.collect_random` returns (whole
trajectories in order, in a memmap buffer); the world's dynamics are then fit
on it as usual, apart from the explorer's own model.

Examples:
    >>> import torch
    >>> from moprl.envs import ItchScratchEnv
    >>> from moprl.models import DynamicsModel, DynamicsTrainer, RNDBonus
    >>> from moprl.pretrain.model_exploration import collect_model_rnd, novelty_planner
    >>> dyn = DynamicsModel(4, 3, num_cells=16, depth=1)
    >>> rnd = RNDBonus(4, num_cells=16, depth=1, out_dim=8)
    >>> env = ItchScratchEnv(horizon=5)
    >>> planner = novelty_planner(dyn, rnd, env.action_spec, horizon=2, iterations=1, population=8, elites=2)
    >>> buffer, steps = collect_model_rnd(env, 3, dyn, DynamicsTrainer(dyn, epochs=1), rnd, planner,
    ...                                   max_steps=5, seed=0, random_trajectories=1, refit_every=1)
    >>> steps, len(buffer)
    (15, 15)
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer, TensorSpec
from torchrl.envs import EnvBase

from moprl import keys
from moprl.envs.model_env import LearnedModelEnv
from moprl.models import DynamicsModel, DynamicsTrainer, RNDBonus
from moprl.models.oracle import OracleReward
from moprl.planning import CEMPlanner
from moprl.pretrain.exploration import _open_env, _random_policy

__all__ = ["collect_model_rnd", "novelty_planner"]

logger = logging.getLogger(__name__)


def _no_reward(states: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
    return states.new_zeros(states.shape[:-1])


def novelty_planner(dynamics: DynamicsModel, rnd: RNDBonus, action_spec: TensorSpec, *, horizon: int = 8,
                    iterations: int = 5, population: int = 200, elites: int = 20,
                    generator: torch.Generator | None = None) -> CEMPlanner:
    """CEM on ``dynamics`` maximising the normalised RND bonus alone (weight 1, no task reward).

    Args:
        dynamics: the explorer's dynamics model (refit in place by :func:`collect_model_rnd`).
        rnd: the explorer's RND bonus (updated in place).
        action_spec: the real env's (unbatched, 1-D) action spec.
        horizon: the CEM planning horizon.
        iterations: the CEM iterations per step.
        population: the candidates per iteration.
        elites: the candidates refit on.
        generator: the planner's generator.
    """
    model_env = LearnedModelEnv(dynamics, OracleReward(_no_reward), action_spec=action_spec, rnd=rnd,
                                rnd_weight=1.0)
    return CEMPlanner(model_env, horizon, iterations, population, elites, generator=generator)


class _Switch:
    """Uniform random actions until :attr:`planning` is set, then the planner."""

    def __init__(self, random_policy, planner) -> None:
        self.random_policy, self.planner, self.planning = random_policy, planner, False

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.planning:
            return self.random_policy(tensordict)
        with torch.no_grad():
            return self.planner(tensordict)


def collect_model_rnd(
    env: EnvBase | Callable[[], EnvBase],
    num_trajectories: int,
    dynamics: DynamicsModel,
    trainer: DynamicsTrainer,
    rnd: RNDBonus,
    planner: CEMPlanner,
    max_steps: int | None = None,
    storage_dir: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    random_trajectories: int = 50,
    refit_every: int = 25,
    rnd_steps: int = 200,
    rnd_batch_size: int = 256,
    metrics: dict[str, float] | None = None,
) -> tuple[TensorDictReplayBuffer, int]:
    """Collect ``num_trajectories`` trajectories: random ones first, then CEM on the RND bonus in the model.

    After the first ``random_trajectories`` and then every ``refit_every`` trajectories, the
    explorer's ``dynamics`` is refit on all the data so far (``trainer.train``) and ``rnd`` takes
    ``rnd_steps`` predictor steps on all the next states so far; the following trajectories are
    planned by ``planner`` (built with :func:`novelty_planner` on the same ``dynamics`` and ``rnd``).

    Args:
        env: an env, or a function that makes one (unbatched; fixed-length episodes, or ``max_steps``).
        num_trajectories: the number of trajectories.
        dynamics: the explorer's dynamics model (fit here, in place).
        trainer: its trainer.
        rnd: the explorer's RND bonus (updated here, in place).
        planner: the novelty planner over ``dynamics`` and ``rnd``.
        max_steps: truncate trajectories after this many steps.
        storage_dir: the memmap folder (a fresh temporary folder when ``None``).
        seed: seeds the env and every draw (the caller's RNG state is untouched).
        progress: called as ``progress(trajectories_done, env_steps)`` after each trajectory.
        random_trajectories: the leading uniform random trajectories (at least 1).
        refit_every: trajectories between refits once planning (at least 1).
        rnd_steps: RND predictor steps per refit.
        rnd_batch_size: rows per RND step.
        metrics: if given, receives ``explore/refits`` and the last refit's dynamics and RND figures.

    Returns:
        ``(buffer, env_steps)``, as :func:`~moprl.pretrain.exploration.collect_random` returns them.
    """
    for name, v in (("random_trajectories", random_trajectories), ("refit_every", refit_every),
                    ("rnd_steps", rnd_steps), ("rnd_batch_size", rnd_batch_size)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    if planner.env.world_model.dynamics is not dynamics or planner.env.rnd is not rnd:
        raise ValueError("the planner must plan on the dynamics and RND bonus given (see novelty_planner)")
    env_obj, made_here, horizon = _open_env(env, num_trajectories, max_steps, seed, "collect_model_rnd")
    if not horizon:
        raise ValueError("collect_model_rnd needs fixed-length trajectories: pass max_steps")
    capacity = num_trajectories * int(horizon)
    storage_dir = storage_dir or tempfile.mkdtemp(prefix="moprl-model-rnd-")
    buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(capacity, scratch_dir=storage_dir))
    env_steps = done = refits = 0
    out = {}
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(0 if seed is None else int(seed))
        policy = _Switch(_random_policy(env_obj), planner)
        collector = Collector(env_obj, policy, frames_per_batch=int(horizon), total_frames=-1,
                              max_frames_per_traj=max_steps, auto_register_policy_transforms=False)
        try:
            for batch in collector:
                buffer.extend(batch)
                env_steps += batch.numel()
                done += 1
                if progress is not None:
                    progress(done, env_steps)
                if done >= num_trajectories:
                    break
                if done >= random_trajectories and (done - random_trajectories) % refit_every == 0:
                    data = buffer[: len(buffer)]
                    out = dict(trainer.train(data))
                    out.update(rnd.update(data.get(keys.NEXT_OBS), num_steps=rnd_steps,
                                          batch_size=rnd_batch_size, generator=gen))
                    dynamics.eval()
                    refits += 1
                    policy.planning = True
        finally:
            collector.shutdown(close_env=made_here)
    if metrics is not None:
        metrics.update({"explore/refits": float(refits), **{f"explore/{k}": float(v) for k, v in out.items()}})
    logger.info("collected %d trajectories (%d planned for novelty), %d env steps, %d refits", done,
                max(0, done - random_trajectories), env_steps, refits)
    return buffer, env_steps
