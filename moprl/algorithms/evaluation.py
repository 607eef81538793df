"""Evaluation on the true environment: rollouts planned (or acted) as one batch.

Examples:
    >>> import functools
    >>> from torchrl.envs.utils import RandomPolicy
    >>> from moprl.envs import MazeEnv
    >>> make_env = functools.partial(MazeEnv, stepping="coarse", horizon=3)
    >>> policy = RandomPolicy(make_env().action_spec)
    >>> out, td = evaluate_policy(make_env, policy, num_rollouts=2, episode_length=3)
    >>> td.batch_size, sorted(out)
    (torch.Size([2, 3]), ['eval/return', 'eval/return_std'])
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, SerialEnv

from moprl import keys

__all__ = ["evaluate_planner", "evaluate_policy", "kept_num_threads"]


@torch.no_grad()
@contextlib.contextmanager
def kept_num_threads() -> Iterator[None]:
    """Puts torch's intra-op thread count back on exit.

    TorchRL 0.14 changes it behind the caller's back: ``SerialEnv.close()``
    resets it, and a multi-process collector's ``shutdown()`` hands the
    workers' threads back.

    Examples:
        >>> import torch
        >>> before = torch.get_num_threads()
        >>> with kept_num_threads():
        ...     torch.set_num_threads(1)
        >>> torch.get_num_threads() == before
        True
    """
    threads = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def evaluate_policy(
    make_env: Callable[..., EnvBase],
    policy: Callable[[TensorDictBase], TensorDictBase],
    num_rollouts: int,
    episode_length: int,
    seed: int = 10_000,
    success_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
    reward_key=keys.NEXT_REWARD,
    progress: Callable[[int], None] | None = None,
) -> tuple[dict[str, float], TensorDictBase]:
    """Runs ``num_rollouts`` real episodes in one ``SerialEnv`` batch and scores them.

    The envs are made as ``make_env(seed=seed + i)``, so every evaluation sees
    the same starts. The true return is the sum of the env's (hidden) reward;
    evaluation is one of the two places allowed to read it.

    Args:
        make_env: makes one real env; takes a ``seed`` keyword.
        policy: the policy (a planner plans all rollouts in one call).
        num_rollouts: how many episodes.
        episode_length: steps per episode.
        seed: the first env's seed.
        success_fn: maps the rollout ``[B, T]`` to per-rollout success ``[B]``.
        reward_key (NestedKey): the true reward key.
        progress: called with the number of steps done (all rollouts step together) after each
            step, e.g. to move a progress bar (``None``: nothing).

    Returns:
        ``({"eval/return", "eval/return_std"[, "eval/success_rate"]}, rollout)``.
    """
    if not isinstance(num_rollouts, int) or num_rollouts < 1:
        raise ValueError(f"num_rollouts must be an int >= 1, got {num_rollouts!r}")
    with kept_num_threads():  # torchrl 0.14's SerialEnv.close() resets the thread count
        env = SerialEnv(num_rollouts, [lambda i=i: make_env(seed=seed + i) for i in range(num_rollouts)])
        try:
            steps = [0]

            def step_done(_env, _td) -> None:
                steps[0] += 1
                progress(steps[0])

            td = env.rollout(episode_length, policy, break_when_any_done=False,
                             callback=step_done if progress is not None else None)
            if progress is not None and steps[0] < td.shape[-1]:  # torchrl calls back between steps only
                progress(td.shape[-1])
        finally:
            env.close()
    returns = td.get(reward_key).sum((-2, -1))
    out = {"eval/return": float(returns.mean()), "eval/return_std": float(returns.std(correction=0))}
    if success_fn is not None:
        out["eval/success_rate"] = float(success_fn(td).float().mean())
    return out, td


@torch.no_grad()
def evaluate_planner(
    make_env: Callable[..., EnvBase],
    planner: Any,
    num_rollouts: int,
    episode_length: int,
    seed: int = 10_000,
    success_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
    progress: Callable[[int], None] | None = None,
    rnd_bonus: bool = True,
) -> tuple[dict[str, float], TensorDictBase]:
    """:func:`evaluate_policy` with a planner of a training loop, leaving the loop's streams untouched.

    The planner plans from a fresh warm start on its own generator, seeded ``seed``, under a forked host
    RNG, and its ``model_steps`` counter is put back afterwards: an evaluation is a function of the
    weights and ``seed`` alone, and a resumed run goes on exactly as an uninterrupted one.
    ``rnd_bonus=False`` plans on the reward alone (the model env's ``rnd_weight`` is 0 meanwhile): the
    exploration bonus serves the queries, not the person who wants the task done.

    Args:
        make_env: makes one real env; takes a ``seed`` keyword.
        planner: e.g. a :class:`~moprl.planning.CEMPlanner` on a learned model env.
        num_rollouts: how many episodes (planned as one batch).
        episode_length: steps per episode.
        seed: the first env's seed, and the planner generator's during the evaluation.
        success_fn: maps the rollout ``[B, T]`` to per-rollout success ``[B]``.
        progress: see :func:`evaluate_policy`.
        rnd_bonus: keep the model env's RND bonus in the objective.

    Returns:
        ``(metrics, rollout)`` as :func:`evaluate_policy`.

    Examples:
        >>> import torch
        >>> from moprl.envs import MazeEnv
        >>> from moprl.planning import CEMPlanner
        >>> from moprl.testing import make_toy_model_env
        >>> planner = CEMPlanner(make_toy_model_env(goal=(0.25, -0.25)), 4, 2, 16, 4,
        ...                      generator=torch.Generator().manual_seed(0))
        >>> make_env = lambda seed: MazeEnv(stepping="coarse", horizon=5, seed=seed)
        >>> out, rollout = evaluate_planner(make_env, planner, num_rollouts=2, episode_length=5)
        >>> rollout.batch_size, sorted(out)
        (torch.Size([2, 5]), ['eval/return', 'eval/return_std'])
    """
    planner.eval()
    reset_ws = getattr(planner, "reset_warm_start", None)
    if reset_ws is not None:
        reset_ws()
    train_gen = getattr(planner, "generator", None)
    planned = getattr(planner, "model_steps", None)
    if train_gen is not None:
        planner.generator = torch.Generator(device=train_gen.device).manual_seed(seed)
    model_env = getattr(planner, "env", None)  # a LearnedModelEnv / LatentModelEnv: the bonus is dropped for the block
    weights = (model_env.planning_weights(rnd=0.0) if not rnd_bonus and hasattr(model_env, "planning_weights")
               else contextlib.nullcontext())
    try:
        with torch.random.fork_rng(devices=[]), weights:
            return evaluate_policy(make_env, planner, num_rollouts, episode_length, seed, success_fn,
                                   progress=progress)
    finally:
        if train_gen is not None:
            planner.generator = train_gen
        if planned is not None:
            planner.model_steps = planned
        if reset_ws is not None:
            reset_ws()
