"""Per-episode seeds: the start of an env's ``n``-th episode depends only on ``(seed, n)``.

A TorchRL env seeded once draws each episode's start from one stream, so the
start of episode ``k`` depends on every reset before it. A run resumed from a
checkpoint makes a fresh env and could not reproduce it. :class:`EpisodeSeed`
reseeds the wrapped env right before each reset with ``seed + n`` (``n``
counting this env's resets). An env made with ``seed + k`` then starts its
first episode where the original env started its ``k``-th, which is what
:class:`~moprl.algorithms.MoPRL` relies on when it makes the collector's env
with ``seed=env_seed + episode``.

Examples:
    >>> from torchrl.envs import TransformedEnv
    >>> from moprl.envs import MazeEnv
    >>> long = TransformedEnv(MazeEnv(horizon=2), EpisodeSeed(7))
    >>> starts = [long.reset()["observation"] for _ in range(3)]
    >>> later = TransformedEnv(MazeEnv(horizon=2), EpisodeSeed(9))  # as if made at episode 2
    >>> bool((later.reset()["observation"] == starts[2]).all())
    True
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs import Transform

__all__ = ["EpisodeSeed"]


class EpisodeSeed(Transform):
    """Reseeds the parent env with ``seed + n`` before its ``n``-th reset (``n = 0, 1, ...``).

    Args:
        seed: the seed of the first episode.

    It changes no key and no spec. The count of resets is the transform's only
    state; a fresh env made with ``seed + k`` continues the sequence of an env
    that has reset ``k`` times.
    """

    def __init__(self, seed: int) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        super().__init__(in_keys=[], out_keys=[])
        self.seed = seed
        self.resets = 0

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        parent = self.parent
        if parent is not None:
            parent.set_seed(self.seed + self.resets, static_seed=True)
        self.resets += 1
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
