"""The domain protocol and the registry of domains.

A *domain* is one task family's knowledge in one object: how to make the real
env, its specs and layout, the optional ground truth (reward and success rule,
for synthetic labelers and evaluation only), the optional scripted
demonstrator and reference controller, the evaluation metric, what a labeling
page shows of an imagined trajectory, and the domain's plots. Recipes, plots
and benchmarks ask the domain; nothing else branches on a domain's name.

A domain takes plain parameters (the options of its env, as a recipe's
``domain.env`` group holds them) and is made by name from the registry
:data:`DOMAINS`. A new domain is one subclass of :class:`Domain` with a
``name``, decorated with :func:`register_domain`.

Examples:
    >>> import torch
    >>> from moprl.domains import DOMAINS, make_domain
    >>> {"maze_lowdim", "itch", "hopper"} <= set(DOMAINS)
    True
    >>> maze = make_domain("maze_lowdim", stepping="coarse", horizon=5)
    >>> maze.episode_length, tuple(maze.observation_spec().shape), maze.eval_metric
    (5, (2,), 'eval/success_rate')
    >>> env = maze.make_env(seed=0)
    >>> env.rollout(5).batch_size
    torch.Size([5])
"""

from __future__ import annotations

import inspect
import json
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase

from moprl import keys

__all__ = [
    "DOMAINS",
    "Domain",
    "DomainRegistry",
    "check_trajectory",
    "get_domain",
    "make_domain",
    "register_domain",
    "save_figure",
]

#: ``fn(states [..., T, D], actions [..., T, A] | None) -> [..., T]``: a ground-truth reward.
RewardFn = Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor]
#: ``fn(rollout [B, T]) -> [B]`` (bool): a success rule of real rollouts.
SuccessFn = Callable[[TensorDictBase], torch.Tensor]


class Domain:
    """One domain: the questions that recipes, plots, benchmarks and the labeling page ask.

    A subclass sets :attr:`name` and :attr:`env_cls` (or overrides
    :meth:`make_env`) and answers the optional questions it can. The
    ground truth is optional: a user's own env taught only by a person has
    no :attr:`reward_fn` and no :attr:`success_fn`; its evaluation reports
    the env's return and a synthetic labeler cannot be used.

    Args:
        **params: the env's options (plain values: numbers, strings, lists), passed to
            :meth:`make_env` for every env.

    Attributes:
        name: the registry key (``domain.name`` in the recipes).
        env_cls: the real env's class, called as ``env_cls(seed=seed, **params)``.
        user_params: the names of the parameters that belong to the *user* (the reward and the
            success rule: the maze's goal), not to the *world* (dynamics and specs). One world
            serves every user: :meth:`world_params` leaves these out.
        users: named synthetic users, each a mapping of user parameters (the maze's
            :data:`~moprl.domains.maze.MAZE_USERS`); :meth:`for_user` makes the domain for one.
        params: the parameters given.
    """

    name: ClassVar[str] = ""
    env_cls: ClassVar[Callable[..., EnvBase] | None] = None
    user_params: ClassVar[tuple[str, ...]] = ()
    users: ClassVar[Mapping[str, Mapping[str, Any]]] = {}

    def __init__(self, **params: Any) -> None:
        self.params = dict(params)
        self._probed: dict[str, Any] | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.params.items())})"

    # ------------------------------------------------------------------ world and user
    def world_params(self) -> dict[str, Any]:
        """The parameters given, minus :attr:`user_params`, as JSON values (tuples become lists).

        Two domains with equal ``world_params()`` share a world (dynamics, specs) whatever
        their users want. Only the parameters given are listed: see :meth:`world_identity`
        for one with the env's defaults filled in.

        Raises:
            TypeError: a parameter is not JSON-serialisable.
        """
        return _json_values({k: v for k, v in self.params.items() if k not in self.user_params},
                            f"{type(self).__name__}.world_params")

    def world_identity(self) -> dict[str, Any]:
        """The world's full description: the domain's name and every env option but the user's and the seed.

        The options the caller did not give are filled in from :attr:`env_cls`'s signature, so that
        ``stepping="faithful"`` given and left to its default describe one world.
        """
        options: dict[str, Any] = {}
        if self.env_cls is not None:
            target = self.env_cls.__init__ if isinstance(self.env_cls, type) else self.env_cls
            try:  # a class's own __init__: TorchRL's env metaclass hides the signature of the call
                signature = inspect.signature(target)
            except (TypeError, ValueError):
                signature = None
            if signature is not None:
                options = {k: p.default for k, p in signature.parameters.items()
                           if p.default is not inspect.Parameter.empty and k != "seed"
                           and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        options = {k: v for k, v in options.items() if k not in self.user_params}
        return {"domain": self.name, "params": {**_json_values(options, "world_identity"), **self.world_params()}}

    def user(self) -> dict[str, Any]:
        """The user's parameters that were given (the names in :attr:`user_params`), as JSON values."""
        return _json_values({k: v for k, v in self.params.items() if k in self.user_params},
                            f"{type(self).__name__}.user")

    def for_user(self, user: str | Mapping[str, Any]) -> Domain:
        """The same world for another user: these parameters with the user's replaced.

        Args:
            user: a name in :attr:`users`, or a mapping of user parameters (names in :attr:`user_params`).

        Returns:
            A new domain of this class.

        Raises:
            KeyError: an unknown user name.
            ValueError: a parameter that is not one of :attr:`user_params`.
        """
        if isinstance(user, str):
            if user not in self.users:
                raise KeyError(f"{type(self).__name__} has no user {user!r}; its users: {sorted(self.users)}")
            user = self.users[user]
        foreign = sorted(set(user) - set(self.user_params))
        if foreign:
            raise ValueError(f"{foreign} are not user parameters of {type(self).__name__} "
                             f"(its user parameters: {list(self.user_params)})")
        world = {k: v for k, v in self.params.items() if k not in self.user_params}
        return type(self)(**world, **dict(user))

    # ------------------------------------------------------------------ the real env
    def make_env(self, seed: int | None = None, **options: Any) -> EnvBase:
        """The real env, seeded with ``seed``; ``options`` add to (and win over) :attr:`params`."""
        if self.env_cls is None:
            raise NotImplementedError(f"{type(self).__name__} sets no env_cls and does not override make_env")
        return type(self).env_cls(seed=seed, **{**self.params, **options})

    def check(self) -> dict[str, Any]:
        """Makes one env and reads its specs and horizon (cached), so bad parameters fail here.

        Returns:
            ``{"observation_spec", "action_spec", "horizon"}`` (unbatched specs; the horizon
            is the env's ``horizon`` attribute, ``None`` if it has none).

        Raises:
            ValueError, TypeError: the env refused the parameters.
        """
        if self._probed is None:
            env = self.make_env(seed=0)
            try:
                self._probed = {"observation_spec": env.observation_spec[keys.OBS].clone(),
                                "action_spec": env.action_spec_unbatched.clone(),
                                "horizon": getattr(env, "horizon", None)}
            finally:
                env.close()
        return self._probed

    def observation_spec(self) -> TensorSpec:
        """The unbatched spec of the observation (``keys.OBS``)."""
        return self.check()["observation_spec"]

    def action_spec(self) -> TensorSpec:
        """The unbatched action spec."""
        return self.check()["action_spec"]

    @property
    def episode_length(self) -> int:
        """Steps per episode: the ``horizon`` parameter, else the env's own horizon."""
        horizon = self.params.get("horizon", self.check()["horizon"])
        if horizon is None:
            raise NotImplementedError(f"{type(self).__name__}: no horizon parameter and the env has none")
        return int(horizon)

    @property
    def layout(self) -> Any:
        """The world's description (the maze: :class:`~moprl.domains.maze.MazeLayout`); default: the parameters."""
        return dict(self.params)

    # ---------------------------------------------- ground truth (labelers and evaluation only)
    @property
    def reward_fn(self) -> RewardFn | None:
        """The hidden ground-truth reward ``fn(states, actions) -> [..., T]``, or ``None``."""
        return None

    @property
    def success_fn(self) -> SuccessFn | None:
        """The success rule ``fn(rollout [B, T]) -> [B]`` of real rollouts, or ``None``."""
        return None

    @property
    def eval_metric(self) -> str:
        """The metric that leads results and learning curves: the success rate if there is a rule, else the return."""
        return "eval/success_rate" if self.success_fn is not None else "eval/return"

    def rollout_stats(self, rollout: TensorDictBase) -> dict[str, float]:
        """The domain's own figures of a batch of real trajectories ``[B, T]`` (default: none)."""
        return {}

    # --------------------------------------------------------------- scripted policies
    def demonstrator(self, *, noise_std: float, gain: float,
                     generator: torch.Generator | None = None) -> Callable[[TensorDictBase], TensorDictBase] | None:
        """The scripted, deliberately imperfect demonstrator of D-REX's demos, or ``None`` (default).

        Args:
            noise_std: its Gaussian action noise.
            gain: its controller gain.
            generator: the noise's generator.
        """
        return None

    def reference_policy(self) -> Callable[[TensorDictBase], TensorDictBase] | None:
        """A scripted controller that reads the true state (the task's ceiling), or ``None`` (default)."""
        return None

    # ------------------------------------------------------------- people and plots
    def render_trajectory(self, obs: torch.Tensor, actions: torch.Tensor | None = None) -> dict[str, Any]:
        """What a labeling page shows of one imagined trajectory, as JSON-able data.

        Args:
            obs: the states ``[T, *obs_shape]``.
            actions: the actions ``[T, A]`` (optional).

        Returns:
            ``{"domain", "view", ...}``; the default view ``"states"`` lists the states and actions.
        """
        obs = check_trajectory(obs, actions)
        return self._page("states", obs, actions, states=obs.tolist())

    def _page(self, view: str, obs: torch.Tensor, actions: torch.Tensor | None, **fields: Any) -> dict[str, Any]:
        """``{"domain", "view", "steps", **fields}`` and the actions (if any): a :meth:`render_trajectory` result."""
        out = {"domain": self.name, "view": view, "steps": int(obs.shape[0]), **fields}
        if actions is not None:
            out["actions"] = actions.detach().float().tolist()
        return out

    def plot(self, run_dir: str | os.PathLike, *, eval_rollout: TensorDictBase | None = None,
             pairs: TensorDictBase | None = None) -> list[Path]:
        """Writes the domain's own plots of a run into ``run_dir`` (default: none).

        Args:
            run_dir: the run folder.
            eval_rollout: the last evaluation's real rollouts ``[B, T]``.
            pairs: labelled pairs ``[N]`` (the layout of :mod:`moprl.preferences.query`).

        Returns:
            The files written.
        """
        return []

    def record_episode(self, make_env: Callable[..., EnvBase], policy: Callable[[TensorDictBase], TensorDictBase],
                       episode_length: int, seed: int, tries: int = 3, size: int = 200) -> dict[str, Any]:
        """Frames of one real episode of ``policy``, for a video (domains that render one override this).

        Args:
            make_env: makes the real env, ``make_env(seed=..., **render options)``.
            policy: the policy (e.g. a run's planner).
            episode_length: steps per episode.
            seed: the seed of the first episode tried.
            tries: episodes tried (``seed``, ``seed + 1``, ...); the domain picks one to show.
            size: the frame's side in pixels.

        Returns:
            ``{"frames": [uint8 arrays], "eval_seed_offset": i, ...}`` (the domain may add figures).
        """
        raise NotImplementedError(f"domain {self.name!r} renders no episode video")


def _json_values(params: Mapping[str, Any], what: str) -> dict[str, Any]:
    """``params`` with tuples turned into lists, checked JSON-serialisable."""

    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, Mapping):
            return {str(k): plain(x) for k, x in v.items()}
        return v

    out = {k: plain(v) for k, v in params.items()}
    try:
        json.dumps(out, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what}: the parameters must be JSON values (numbers, strings, lists): {err}") from err
    return out


def check_trajectory(obs: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
    """``obs`` as a detached float tensor ``[T, ...]``, checked against ``actions`` ``[T, A]``."""
    if not isinstance(obs, torch.Tensor) or obs.ndim < 2 or obs.shape[0] < 1:
        raise ValueError(f"obs must be a tensor shaped [T, ...], got {getattr(obs, 'shape', obs)}")
    if actions is not None and (actions.ndim != 2 or actions.shape[0] != obs.shape[0]):
        raise ValueError(f"actions must be shaped [{obs.shape[0]}, A], got {tuple(actions.shape)}")
    return obs.detach().float()


def save_figure(fig: Any, path: str | os.PathLike) -> Path:
    """Saves a matplotlib figure atomically (a temporary file, then ``os.replace``) and returns the path."""
    path = Path(path)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100, bbox_inches="tight")
    os.replace(tmp, path)
    return path


class DomainRegistry(Mapping[str, type[Domain]]):
    """Domain classes by name: ``registry["maze_lowdim"]`` is :class:`~moprl.domains.maze.MazeLowDim`."""

    def __init__(self) -> None:
        self._classes: dict[str, type[Domain]] = {}

    def register(self, cls: type[Domain], replace: bool = False) -> type[Domain]:
        """Adds ``cls`` under ``cls.name``; another class under a taken name needs ``replace``."""
        if not (isinstance(cls, type) and issubclass(cls, Domain)):
            raise TypeError(f"a domain must be a subclass of Domain, got {cls!r}")
        if not isinstance(cls.name, str) or not cls.name:
            raise ValueError(f"{cls.__name__}.name must be a non-empty string")
        held = self._classes.get(cls.name)
        if held is not None and held is not cls and not replace:
            raise ValueError(f"domain {cls.name!r} is already {held.__module__}.{held.__qualname__}; "
                             "pass replace=True to replace it")
        self._classes[cls.name] = cls
        return cls

    def unregister(self, name: str) -> None:
        """Removes ``name`` (a no-op if it is not registered)."""
        self._classes.pop(name, None)

    def __getitem__(self, name: str) -> type[Domain]:
        try:
            return self._classes[name]
        except KeyError:
            raise KeyError(f"unknown domain {name!r}; registered: {sorted(self._classes)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._classes)

    def __len__(self) -> int:
        return len(self._classes)

    def make(self, name: str, **params: Any) -> Domain:
        """``self[name](**params)``."""
        return self[name](**params)


#: Every registered domain, by name.
DOMAINS = DomainRegistry()


def register_domain(cls: type[Domain] | None = None, *, replace: bool = False):
    """Class decorator: registers a :class:`Domain` subclass in :data:`DOMAINS` under its ``name``.

    Examples:
        >>> from moprl.domains import DOMAINS, Domain, register_domain
        >>> @register_domain
        ... class Nothing(Domain):
        ...     name = "nothing"
        >>> DOMAINS["nothing"] is Nothing
        True
        >>> DOMAINS.unregister("nothing")
    """
    if cls is None:
        return lambda c: DOMAINS.register(c, replace=replace)
    return DOMAINS.register(cls, replace=replace)


def get_domain(name: str) -> type[Domain]:
    """The domain class registered as ``name`` (``KeyError`` naming the registered ones otherwise)."""
    return DOMAINS[name]


def make_domain(name: str, **params: Any) -> Domain:
    """The domain ``name`` with its parameters: ``get_domain(name)(**params)``."""
    return DOMAINS.make(name, **params)
