"""Demonstrations for reward pre-training: a scripted demonstrator, collection, save and load.

Two sources of demonstrations feed model-based D-REX (:mod:`moprl.pretrain.drex`):

* :class:`ScriptedMazeDemonstrator`, a deliberately *suboptimal* scripted
  demonstrator for the maze, and :class:`NoisyDemonstrator`, any reference
  controller made worse with action noise (the itch domain's), driven through
  the real env by :func:`collect_demos`;
* a user's own demonstrations, saved by :func:`save_demos` and read back by
  :func:`load_demos`, which checks them against the env's specs.

**Layout.** Demonstrations are whole trajectories in TorchRL's rollout layout:
a TensorDict with batch ``[K, T]`` (``K`` demos of ``T`` steps) holding at
least ``OBS [K, T, D]`` (the state each action was taken in), ``ACTION [K, T,
A]`` and ``("next", OBS) [K, T, D]`` (the state reached). Behaviour cloning
reads ``(OBS, ACTION)``; D-REX compares trajectories by the states *reached*,
``("next", OBS)``, so that demos and model rollouts line up step for step (in
an imagined trajectory ``OBS[t]`` is the state reached after ``ACTION[t]``).
:func:`demo_trajectories` returns that view.

**File format.** :func:`save_demos` writes, atomically (temporary file, then
``os.replace``), a ``torch.save`` of a plain dict ``{"format":
"moprl.demos/1", "batch_size": [K, T], "data": <nested dict of tensors>}``;
:func:`load_demos` reads it with ``torch.load(..., weights_only=True)``, so a
demo file can never run code. A bare ``TensorDict.to_dict()`` of batch ``[K,
T]`` (``torch.save(td.to_dict(), path)``) is accepted too.

Examples:
    >>> import tempfile, os
    >>> from moprl.envs import MazeEnv
    >>> from moprl.pretrain.demos import ScriptedMazeDemonstrator, collect_demos, save_demos, load_demos
    >>> env = MazeEnv(seed=0, stepping="coarse", horizon=5)
    >>> demos = collect_demos(env, ScriptedMazeDemonstrator(), num_demos=2, seed=0)
    >>> demos.batch_size
    torch.Size([2, 5])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     save_demos(demos, os.path.join(d, "demos.pt"))
    ...     load_demos(os.path.join(d, "demos.pt"), env)["next", "observation"].shape
    torch.Size([2, 5, 2])
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from moprl import keys
from moprl.envs.ground_truth import MAZE_GOAL, MAZE_W1, MAZE_W2
from moprl.envs.maze import MazeWaypointController
from moprl.models.normalizer import atomic_save

__all__ = [
    "DEMOS_FORMAT",
    "NoisyDemonstrator",
    "ScriptedMazeDemonstrator",
    "collect_demos",
    "demo_trajectories",
    "load_demos",
    "save_demos",
]

#: The format tag of a demo file written by :func:`save_demos`.
DEMOS_FORMAT = "moprl.demos/1"


class ScriptedMazeDemonstrator(TensorDictModuleBase):
    """A deliberately suboptimal scripted demonstrator for the maze.

    It is the reference :class:`~moprl.envs.maze.MazeWaypointController` made
    worse in two documented ways:

    1. a *lower gain* (``gain=5`` against the reference 10), so it approaches
       each waypoint more slowly and spends more steps in high-cost regions;
    2. *Gaussian action noise*: ``action = clip(controller(pos) + noise_std *
       N(0, I), ±f_max)``, drawn from ``generator`` (the global generator when
       ``None``).

    Measured on Maze-LowDim (coarse stepping, 16 random starts): the
    reference controller (gain 10, no noise) succeeds 16/16 with a mean true
    return of -1.79; this demonstrator with the defaults (gain 5, noise std
    1.0) succeeds 13/16 with a mean true return of -5.74 (starts seed 123,
    noise seed 1) and 9/16 with -5.62 (starts seed 1000, noise seed 0);
    uniform random actions succeed 0/16 (about -15). So the demos are
    imperfect but far better than random behaviour.

    It reads the true position, so it stands in for a person giving demos; it
    is not a learning component.

    Args:
        noise_std: the std of the Gaussian action noise (force units; the
            action bound is ``f_max``). 0 gives a noiseless, slow controller.
        gain: the controller's proportional gain.
        f_max: the action bound.
        waypoints: the controller's targets, in order (default: both wall
            openings, then the goal).
        generator: the generator of the action noise.
        obs_key: the position key read.
        action_key: the action key written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> demo = ScriptedMazeDemonstrator(noise_std=0.0)
        >>> demo(TensorDict({"observation": torch.tensor([[-0.2, 0.0]])}, [1]))["action"]
        tensor([[ 0.2500, -0.6250]])
    """

    def __init__(
        self,
        noise_std: float = 1.0,
        gain: float = 5.0,
        f_max: float = 2.0,
        waypoints: Sequence[tuple[float, float]] = (MAZE_W1, MAZE_W2, MAZE_GOAL),
        generator: torch.Generator | None = None,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
    ) -> None:
        super().__init__()
        if not (isinstance(noise_std, (int, float)) and noise_std >= 0):
            raise ValueError(f"noise_std must be a number >= 0, got {noise_std!r}")
        if not (isinstance(gain, (int, float)) and gain > 0):
            raise ValueError(f"gain must be a number > 0, got {gain!r}")
        if not (isinstance(f_max, (int, float)) and f_max > 0):
            raise ValueError(f"f_max must be a number > 0, got {f_max!r}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        self.noise_std = float(noise_std)
        self.f_max = float(f_max)
        self.generator = generator
        self.controller = MazeWaypointController(
            gain=float(gain), f_max=float(f_max), waypoints=tuple(waypoints), obs_key=obs_key, action_key=action_key
        )
        self.obs_key = obs_key
        self.action_key = action_key
        self.in_keys = [obs_key]
        self.out_keys = [action_key]

    def action(self, pos: torch.Tensor) -> torch.Tensor:
        """The noisy action for positions ``[..., 2]``."""
        if pos.ndim < 1 or pos.shape[-1] != 2:
            raise ValueError(f"{self.obs_key!r} must be shaped [..., 2], got {tuple(pos.shape)}")
        act = self.controller.action(pos.float())
        if self.noise_std > 0:
            noise = torch.randn(act.shape, generator=self.generator, dtype=act.dtype, device=act.device)
            act = act + self.noise_std * noise
        return act.clamp(-self.f_max, self.f_max)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the action for the position under ``obs_key``."""
        pos = tensordict.get(self.obs_key, None)
        if pos is None:
            raise KeyError(f"ScriptedMazeDemonstrator needs key {self.obs_key!r}")
        tensordict.set(self.action_key, self.action(pos))
        return tensordict


class NoisyDemonstrator(TensorDictModuleBase):
    """A reference controller made a deliberately imperfect demonstrator by Gaussian action noise.

    ``action = clip(controller(td)[action_key] + noise_std * N(0, I), low, high)``, the noise drawn
    from ``generator`` (the global generator when ``None``). The controller reads the true state, so
    this stands in for a person giving demos; it is not a learning component. A domain returns one
    from :meth:`~moprl.domains.Domain.demonstrator` (the itch domain wraps
    :class:`~moprl.envs.ItchReachController` with a lower gain).

    Args:
        controller: a TensorDict policy that writes ``action_key``.
        noise_std: the std of the noise, in action units; 0 gives the controller itself.
        low: the action's lower bound (a number or a tensor broadcastable to the action).
        high: the action's upper bound.
        generator: the generator of the noise.
        action_key: the action key the controller writes.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl.envs import ItchReachController
        >>> demo = NoisyDemonstrator(ItchReachController(), noise_std=0.0, low=-1.0, high=1.0)
        >>> demo(TensorDict({"observation": torch.tensor([0.0, 0.0, 0.15, 0.0])}, []))["action"]
        tensor([ 0.,  0., -1.])
    """

    def __init__(
        self,
        controller: Callable[[TensorDictBase], TensorDictBase],
        noise_std: float,
        low: float | torch.Tensor = -1.0,
        high: float | torch.Tensor = 1.0,
        generator: torch.Generator | None = None,
        action_key: NestedKey = keys.ACTION,
    ) -> None:
        super().__init__()
        if not callable(controller):
            raise ValueError(f"controller must be a TensorDict policy, got {type(controller).__name__}")
        if not (isinstance(noise_std, (int, float)) and not isinstance(noise_std, bool) and noise_std >= 0):
            raise ValueError(f"noise_std must be a number >= 0, got {noise_std!r}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        self.controller, self.noise_std, self.generator = controller, float(noise_std), generator
        self.low, self.high = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
        if bool((self.low >= self.high).any()):
            raise ValueError(f"low must be below high, got low={low!r} high={high!r}")
        self.action_key = action_key
        self.in_keys = list(getattr(controller, "in_keys", [keys.OBS]))
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the controller's action plus noise, clipped to the bounds."""
        act = self.controller(tensordict).get(self.action_key)
        if self.noise_std > 0:
            act = act + self.noise_std * torch.randn(act.shape, generator=self.generator, dtype=act.dtype,
                                                     device=act.device)
        tensordict.set(self.action_key, torch.max(torch.min(act, self.high.to(act)), self.low.to(act)))
        return tensordict


def collect_demos(
    env_fn_or_env: EnvBase | Callable[[], EnvBase],
    policy: Callable[[TensorDictBase], TensorDictBase],
    num_demos: int,
    seed: int,
    max_steps: int | None = None,
    start_obs: torch.Tensor | None = None,
    obs_key: NestedKey = keys.OBS,
) -> TensorDict:
    """Run ``policy`` in the *real* env for ``num_demos`` whole episodes.

    The env is seeded with ``seed`` (its start distribution), and the global
    torch RNG is seeded with ``seed`` inside a fork (the caller's RNG state
    is untouched), so a policy sampling from the global generator (e.g.
    :class:`ScriptedMazeDemonstrator` with ``generator=None``) gives the same
    demos for the same seed.

    Args:
        env_fn_or_env: an unbatched env, or a function that makes one.
        policy: a TensorDict policy (reads the observation, writes the action).
        num_demos: the number of demos ``K``.
        seed: the seed of the starts and of the global RNG.
        max_steps: the episode length ``T``; defaults to the env's ``horizon``
            (or ``max_steps``) attribute. Every demo must have the same length.
        start_obs: optional starts ``[K, *obs_shape]``, passed to
            ``env.reset`` under ``obs_key`` (the maze resets there).
        obs_key: the observation key.

    Returns:
        The demos, batch ``[K, T]`` in TorchRL's rollout layout (contiguous,
        including ``("next", OBS)`` and ``("next", "reward")``; the reward is
        the real env's and, like any ground truth, is for evaluation only).

    Examples:
        >>> from moprl.envs import MazeEnv
        >>> env = MazeEnv(seed=0, stepping="coarse", horizon=4)
        >>> demos = collect_demos(env, ScriptedMazeDemonstrator(noise_std=0.0), num_demos=3, seed=1)
        >>> demos["action"].shape, bool(demos["next", "truncated"][:, -1].all())
        (torch.Size([3, 4, 2]), True)
    """
    if isinstance(num_demos, bool) or not isinstance(num_demos, int) or num_demos < 1:
        raise ValueError(f"num_demos must be a positive int, got {num_demos!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int, got {seed!r}")
    env = env_fn_or_env if isinstance(env_fn_or_env, EnvBase) else env_fn_or_env()
    if not isinstance(env, EnvBase):
        raise ValueError(f"env_fn_or_env must be an EnvBase or make one, got {type(env).__name__}")
    if env.batch_size != torch.Size([]):
        raise ValueError(f"collect_demos needs an unbatched env, got batch_size={list(env.batch_size)}")
    if max_steps is None:
        max_steps = getattr(env, "horizon", None) or getattr(env, "max_steps", None)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int (or the env must have a horizon), got {max_steps!r}")
    if start_obs is not None and (start_obs.ndim < 1 or start_obs.shape[0] != num_demos):
        raise ValueError(
            f"start_obs must be shaped [num_demos={num_demos}, ...], got {tuple(start_obs.shape)}"
        )
    env.set_seed(seed)
    demos = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for k in range(num_demos):
            init = None
            if start_obs is not None:
                init = env.reset(TensorDict({obs_key: start_obs[k]}, batch_size=[]))
            td = env.rollout(
                max_steps,
                policy=policy,
                auto_reset=init is None,
                tensordict=init,
                break_when_any_done=True,
            )
            if td.batch_size != torch.Size([max_steps]):
                raise RuntimeError(
                    f"demo {k} lasted {td.batch_size[0]} steps, not {max_steps}; every demo must have the same length"
                )
            demos.append(td.contiguous())
    return torch.stack(demos, 0).contiguous()


def demo_trajectories(
    demos: TensorDictBase,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
    next_obs_key: NestedKey = keys.NEXT_OBS,
) -> TensorDict:
    """The demos as imagined-trajectory items: ``OBS[t]`` = the state reached after ``ACTION[t]``.

    Args:
        demos: batch ``[K, T]`` in rollout layout.
        obs_key: the output observation key.
        action_key: the action key.
        next_obs_key: where the demos hold the state reached.

    Returns:
        A TensorDict ``[K, T]`` with ``obs_key`` (from ``next_obs_key``) and ``action_key``.

    Examples:
        >>> import torch
        >>> td = TensorDict({"observation": torch.zeros(1, 3, 2), "action": torch.ones(1, 3, 2),
        ...                  ("next", "observation"): torch.ones(1, 3, 2)}, [1, 3])
        >>> demo_trajectories(td)["observation"].sum().item()
        6.0
    """
    if demos.batch_dims != 2:
        raise ValueError(f"demos must have batch [K, T], got {list(demos.batch_size)}")
    for key in (next_obs_key, action_key):
        if key not in demos.keys(include_nested=True):
            raise KeyError(f"the demos have no key {key!r}")
    return TensorDict(
        {obs_key: demos.get(next_obs_key).float(), action_key: demos.get(action_key).float()},
        batch_size=demos.batch_size,
    )


def save_demos(demos: TensorDictBase, path: str | os.PathLike) -> None:
    """Save demos ``[K, T]`` atomically as a plain dict (see the module docstring).

    Args:
        demos: the demos, batch ``[K, T]``.
        path: the destination file.

    Examples:
        >>> import os, tempfile, torch
        >>> td = TensorDict({"observation": torch.zeros(1, 3, 2)}, [1, 3])
        >>> with tempfile.TemporaryDirectory() as d:
        ...     save_demos(td, os.path.join(d, "x.pt"))
        ...     sorted(torch.load(os.path.join(d, "x.pt"), weights_only=True))
        ['batch_size', 'data', 'format']
    """
    if not isinstance(demos, TensorDictBase):
        raise ValueError(f"demos must be a TensorDict, got {type(demos).__name__}")
    if demos.batch_dims != 2:
        raise ValueError(f"demos must have batch [K, T], got {list(demos.batch_size)}")
    data = demos.to_tensordict().cpu() if demos.is_memmap() else demos.detach().cpu()
    atomic_save(
        {"format": DEMOS_FORMAT, "batch_size": list(demos.batch_size), "data": data.to_dict()},
        path,
    )


def _batch_size_of(data: dict[str, Any]) -> list[int]:
    for value in data.values():
        if isinstance(value, torch.Tensor):
            if value.ndim < 2:
                raise ValueError(f"demo entries must be shaped [K, T, ...], got {tuple(value.shape)}")
            return list(value.shape[:2])
        if isinstance(value, dict):
            return _batch_size_of(value)
    raise ValueError("the demo file holds no tensors")


def _check_entry(
    demos: TensorDictBase, key: NestedKey, spec: Any, check_bounds: bool
) -> None:
    if key not in demos.keys(include_nested=True):
        raise ValueError(f"demos have no key {key!r} (keys: {sorted(map(str, demos.keys(True, True)))})")
    value = demos.get(key)
    k, t = demos.batch_size
    expected = (k, t, *spec.shape)
    if tuple(value.shape) != expected:
        raise ValueError(
            f"demos key {key!r} must be shaped [K, T, *spec] = {list(expected)}, found {list(value.shape)}"
        )
    if value.dtype != spec.dtype:
        raise ValueError(f"demos key {key!r} must have dtype {spec.dtype}, found {value.dtype}")
    if value.is_floating_point() and not torch.isfinite(value).all():
        bad = int((~torch.isfinite(value)).reshape(k * t, -1).any(-1).sum())
        raise ValueError(f"demos key {key!r} holds NaN or inf in {bad} of {k * t} steps")
    if check_bounds:
        low = getattr(spec, "low", None)
        high = getattr(spec, "high", None)
        if low is not None and high is not None:
            low, high = low.to(value.dtype), high.to(value.dtype)
            outside = (value < low) | (value > high)
            if outside.any():
                n_out = int(outside.reshape(k * t, -1).any(-1).sum())
                raise ValueError(
                    f"demos key {key!r} leaves the spec bounds [{low.min().item():g}, {high.max().item():g}] "
                    f"in {n_out} of {k * t} steps (found min {value.min().item():g}, max {value.max().item():g})"
                )


def load_demos(
    path: str | os.PathLike,
    env: EnvBase,
    obs_key: NestedKey = keys.OBS,
    action_key: NestedKey = keys.ACTION,
    next_obs_key: NestedKey = keys.NEXT_OBS,
) -> TensorDict:
    """Load demos saved by :func:`save_demos` and check them against ``env``'s specs.

    Checks, each refused with a :class:`ValueError` naming the key and the
    expected against the found value: the file's format; a batch ``[K, T]``
    with ``K, T >= 1``; ``obs_key`` and ``next_obs_key`` shaped ``[K, T,
    *observation_spec[obs_key].shape]`` with its dtype; ``action_key`` shaped
    ``[K, T, *action_spec.shape]`` with its dtype, inside the action bounds;
    every float entry finite.

    Args:
        path: the demo file.
        env: the env the demos are for (its specs are read, it is not stepped).
        obs_key: the observation key.
        action_key: the action key.
        next_obs_key: the key of the state reached.

    Returns:
        The demos, batch ``[K, T]``.

    Examples:
        >>> import os, tempfile, torch
        >>> from moprl.envs import MazeEnv
        >>> env = MazeEnv(stepping="coarse")
        >>> bad = TensorDict({"observation": torch.zeros(1, 3, 3), "action": torch.zeros(1, 3, 2),
        ...                   ("next", "observation"): torch.zeros(1, 3, 3)}, [1, 3])
        >>> with tempfile.TemporaryDirectory() as d:
        ...     save_demos(bad, os.path.join(d, "bad.pt"))
        ...     load_demos(os.path.join(d, "bad.pt"), env)
        Traceback (most recent call last):
        ...
        ValueError: demos key 'observation' must be shaped [K, T, *spec] = [1, 3, 2], found [1, 3, 3]
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"no demo file at {path!r}")
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - re-raised with the file name
        raise ValueError(f"cannot read demo file {path!r} (expected a torch.save of a plain dict): {err}") from err
    if not isinstance(blob, dict):
        raise ValueError(f"demo file {path!r} must hold a dict, found {type(blob).__name__}")
    if "format" in blob:
        if blob["format"] != DEMOS_FORMAT:
            raise ValueError(f"demo file {path!r} has format {blob['format']!r}, expected {DEMOS_FORMAT!r}")
        data, batch_size = blob.get("data"), blob.get("batch_size")
        if not isinstance(data, dict):
            raise ValueError(f"demo file {path!r} has no 'data' dict")
    else:  # a bare TensorDict.to_dict()
        data, batch_size = blob, None
    if batch_size is None:
        batch_size = _batch_size_of(data)
    batch_size = [int(b) for b in batch_size]
    if len(batch_size) != 2 or min(batch_size) < 1:
        raise ValueError(f"demos must have batch [K, T] with K, T >= 1, found {batch_size}")
    try:
        demos = TensorDict(data, batch_size=batch_size)
    except Exception as err:  # noqa: BLE001
        raise ValueError(f"demo file {path!r}: entries do not share the batch [K, T] = {batch_size}: {err}") from err
    obs_spec = getattr(env, "observation_spec_unbatched", env.observation_spec)[obs_key]
    action_spec = getattr(env, "full_action_spec_unbatched", env.full_action_spec)[action_key]
    _check_entry(demos, obs_key, obs_spec, check_bounds=False)
    _check_entry(demos, next_obs_key, obs_spec, check_bounds=False)
    _check_entry(demos, action_key, action_spec, check_bounds=True)
    for key, value in demos.items(include_nested=True, leaves_only=True):
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"demos key {key!r} holds NaN or inf")
    return demos
