"""Pair scores of query selection: Bradley-Terry probabilities, BALD information gain, disagreement.

Each function takes the per-member returns of the two sides of ``N`` pairs, ``[N, E]``
(``E`` ensemble members), and returns one value per pair (or per pair and member).
:class:`~moprl.preferences.query.QuerySelector` ranks pairs by them; PEBBLE's reward
(:mod:`moprl.baselines.pebble_reward`) uses them too. They are re-exported by
:mod:`moprl.preferences.query`.

Examples:
    >>> import torch
    >>> from moprl.preferences.scores import bald_scores
    >>> float(bald_scores(torch.tensor([[1.0, 1.0]]), torch.zeros(1, 2))[0])
    0.0
"""

from __future__ import annotations

import torch

__all__ = ["bald_scores", "binary_entropy", "disagreement_scores", "preference_probabilities"]


def binary_entropy(p: torch.Tensor) -> torch.Tensor:
    """Entropy of a Bernoulli(p) variable in nats, with ``0 log 0 = 0``.

    Args:
        p: probabilities, any shape.

    Returns:
        ``−p log p − (1−p) log(1−p)``, same shape as ``p``.

    Examples:
        >>> import torch
        >>> from moprl.preferences.scores import binary_entropy
        >>> binary_entropy(torch.tensor([0.5, 0.0, 1.0]))
        tensor([0.6931, 0.0000, 0.0000])
    """
    # ``+ 0.0`` turns the -0.0 of certain outcomes into 0.0.
    return -(torch.special.xlogy(p, p) + torch.special.xlogy(1 - p, 1 - p)) + 0.0


def preference_probabilities(returns_a: torch.Tensor, returns_b: torch.Tensor) -> torch.Tensor:
    """Per-member Bradley-Terry probabilities ``p_k = σ(R_k(a) − R_k(b))``.

    Args:
        returns_a: per-member returns of the first trajectories, ``[N, E]``.
        returns_b: per-member returns of the second trajectories, ``[N, E]``.

    Returns:
        ``[N, E]`` probabilities that the first trajectory is preferred.

    Examples:
        >>> import torch
        >>> from moprl.preferences.scores import preference_probabilities
        >>> preference_probabilities(torch.zeros(1, 2), torch.zeros(1, 2))
        tensor([[0.5000, 0.5000]])
    """
    _check_returns(returns_a, returns_b)
    return torch.sigmoid(returns_a - returns_b)


def bald_scores(returns_a: torch.Tensor, returns_b: torch.Tensor) -> torch.Tensor:
    """BALD information gain of each pair: ``H(mean_k p_k) − mean_k H(p_k)``.

    ``p_k`` is member ``k``'s Bradley-Terry probability that the first
    trajectory is preferred (see :func:`preference_probabilities`); entropies
    are in nats. The score lies in ``[0, log 2]``.

    Args:
        returns_a: per-member returns of the first trajectories, ``[N, E]``.
        returns_b: per-member returns of the second trajectories, ``[N, E]``.

    Returns:
        ``[N]`` scores.

    Examples:
        >>> import torch
        >>> from moprl.preferences.scores import bald_scores
        >>> # two members, confidently opposite: the mean is 0.5, maximal gain
        >>> s = bald_scores(torch.tensor([[20.0, -20.0]]), torch.zeros(1, 2))
        >>> round(float(s[0]), 4)
        0.6931
        >>> # members agree: no information about which member is right
        >>> float(bald_scores(torch.tensor([[1.0, 1.0]]), torch.zeros(1, 2))[0])
        0.0
    """
    p = preference_probabilities(returns_a, returns_b)
    score = binary_entropy(p.mean(-1)) - binary_entropy(p).mean(-1)
    return score.clamp_min(0.0)


def disagreement_scores(returns_a: torch.Tensor, returns_b: torch.Tensor) -> torch.Tensor:
    """Ensemble disagreement of each pair: ``std_k p_k`` (population std).

    Args:
        returns_a: per-member returns of the first trajectories, ``[N, E]``.
        returns_b: per-member returns of the second trajectories, ``[N, E]``.

    Returns:
        ``[N]`` scores.

    Examples:
        >>> import torch
        >>> from moprl.preferences.scores import disagreement_scores
        >>> disagreement_scores(torch.tensor([[20.0, -20.0]]), torch.zeros(1, 2))
        tensor([0.5000])
    """
    p = preference_probabilities(returns_a, returns_b)
    return p.std(-1, correction=0)


def _check_returns(returns_a: torch.Tensor, returns_b: torch.Tensor) -> None:
    if returns_a.ndim != 2 or returns_a.shape != returns_b.shape:
        raise ValueError(
            "returns_a and returns_b must both be shaped [N, E]; got "
            f"{tuple(returns_a.shape)} and {tuple(returns_b.shape)}"
        )
