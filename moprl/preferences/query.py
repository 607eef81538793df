"""Query selection: which pairs of imagined trajectories to show the labeler.

The planner records *candidates*: imagined ``H``-step trajectories from every
CEM iteration of one planning call. :class:`QuerySelector` draws a pool of
random distinct pairs among candidates that share a start state (the same
``START_ID``), scores each pair, and returns the ``num_queries`` best.

**Candidates** (input): a TensorDict whose first batch dim ``M`` indexes the
trajectories. Either batch ``[M, H]`` (per-step layout, per-item keys are
broadcast along ``H``) or batch ``[M]``. Required: ``OBS [M, H, *obs_shape]``
and ``START_ID`` (int, shaped ``[M]``, ``[M, 1]`` or ``[M, H]``). ``ACTION
[M, H, A]`` is needed when the reward model uses actions. All other tensor
entries are carried over to the pairs. The planner's ``pop_candidates()``
returns batch ``[*B, M]``: flatten it with ``td.reshape(-1)`` and add
``START_ID`` before selecting (a ``[B, M]`` batch is refused).

**Pairs** (output, the layout shared with the labelers, the preference dataset
and the Bradley-Terry loss): a TensorDict with batch ``[N]`` (one row per
pair). Per-trajectory entries gain a pair dim of size 2 after ``N``:
``OBS [N, 2, H, *obs_shape]``, ``ACTION [N, 2, H, A]``, ``REWARD_HAT
[N, 2, H]``. The per-item keys (``CEM_ITER``, ``IS_ELITE``, ``MODEL_RETURN``,
``START_ID``, ``EPISODE_ID``, ``STEP_ID``) are reduced to one value per
trajectory: ``[N, 2]``. Per-pair entries are ``[N]``: ``INFO_GAIN``,
:data:`QUERY_SCORE`, and later ``PREF_LABEL`` / ``PREF_MASK``. Index 0 of the
pair dim is the *first* trajectory (label 1 means it is preferred).
:data:`CANDIDATE_INDEX` ``[N, 2]`` records the rows of the candidates each pair
came from.

Scores, with ``R_k(τ)`` the return of trajectory ``τ`` under ensemble member
``k`` (the per-step rewards of ``reward_model.members`` summed over ``H``)
and the Bradley-Terry probability ``p_k = σ(R_k(τ_a) − R_k(τ_b))``:

* ``info_gain`` (BALD, the paper's eq. 2): ``H(mean_k p_k) − mean_k H(p_k)``,
  with the binary entropy ``H(p) = −p log p − (1−p) log(1−p)`` in nats. It is
  the mutual information between the answer and the ensemble member, so it is
  high where members are confident but disagree.
* ``disagreement`` (B-Pref / PEBBLE): ``std_k p_k`` (population std,
  ``correction=0``).
* ``random``: the first ``num_queries`` pairs of the random pool.

``INFO_GAIN`` always holds the BALD value of each returned pair (whatever the
strategy, so runs with different strategies log the same measure);
:data:`QUERY_SCORE` holds the score the strategy ranked by. The score functions live in
:mod:`moprl.preferences.scores` and are re-exported here.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.preferences.query import QuerySelector
    >>> class TinyEnsemble(torch.nn.Module):
    ...     num_members, action_dim = 3, None
    ...     def members(self, obs, action=None):
    ...         w = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    ...         return obs @ w.T  # [..., H, E]
    >>> cands = TensorDict({
    ...     keys.OBS: torch.randn(6, 4, 2, generator=torch.Generator().manual_seed(0)),
    ...     keys.START_ID: torch.tensor([0, 0, 0, 1, 1, 1]),
    ... }, batch_size=[6])
    >>> sel = QuerySelector(TinyEnsemble(), pool_size=6, num_queries=2, generator=1)
    >>> pairs = sel.select(cands)
    >>> pairs.batch_size, pairs[keys.OBS].shape
    (torch.Size([2]), torch.Size([2, 2, 4, 2]))
    >>> bool((pairs[keys.START_ID][:, 0] == pairs[keys.START_ID][:, 1]).all())
    True
"""

from __future__ import annotations

from typing import Literal, Protocol

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from moprl import keys
from moprl.preferences.pairing import distinct_rows
from moprl.preferences.pairing import triangular_pair as _triangular_pair
from moprl.preferences.scores import (
    bald_scores,
    binary_entropy,
    disagreement_scores,
    preference_probabilities,
)

__all__ = [
    "CANDIDATE_INDEX",
    "PER_ITEM_KEYS",
    "QUERY_SCORE",
    "QuerySelector",
    "RewardMembers",
    "bald_scores",
    "binary_entropy",
    "disagreement_scores",
    "preference_probabilities",
]

CANDIDATE_INDEX = keys.CANDIDATE_INDEX
QUERY_SCORE = keys.QUERY_SCORE

#: Candidate keys holding one value per trajectory (broadcast along ``H`` in
#: the per-step layout); pairs hold them as ``[N, 2]``.
PER_ITEM_KEYS: tuple[NestedKey, ...] = (
    keys.CEM_ITER,
    keys.IS_ELITE,
    keys.MODEL_RETURN,
    keys.START_ID,
    keys.EPISODE_ID,
    keys.STEP_ID,
)

Strategy = Literal["info_gain", "disagreement", "random"]
_STRATEGIES = ("info_gain", "disagreement", "random")
# Above this many candidate pairs, the pool is drawn by rejection instead of a
# full permutation.
_MAX_ENUMERATED_PAIRS = 1 << 22


class RewardMembers(Protocol):
    """What :class:`QuerySelector` needs from a reward model (RewardEnsemble's contract).

    ``members(obs [..., H, *obs_shape], action [..., H, A] | None)`` returns
    per-member per-step rewards ``[..., H, E]``. ``action_dim`` is ``None``
    for a state-only reward (the action is then not passed).
    """

    action_dim: int | None

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor: ...


def _make_generator(generator: torch.Generator | int | None) -> torch.Generator | None:
    if generator is None or isinstance(generator, torch.Generator):
        return generator
    if isinstance(generator, int):
        return torch.Generator().manual_seed(generator)
    raise ValueError(f"generator must be a torch.Generator, an int seed or None, got {type(generator)}")


class QuerySelector:
    """Picks the most informative pairs among the planner's candidates.

    Pairs are only formed between candidates with the same start id (same
    planning call, same start state), and never between two rows holding the
    same action sequence (a candidate repeated, say an elite carried into a
    later CEM iteration, counts once). A pool of ``pool_size`` distinct pairs
    is drawn uniformly at random among all such pairs; each pair's order
    (which trajectory is first) is randomised; the pool is ranked by the
    strategy's score and the top ``num_queries`` are returned, best first.
    See the module docstring for the formulas and the pairs layout.

    Args:
        reward_model: anything with ``members(obs, action=None) -> [..., H, E]``
            (per-member per-step rewards) and an ``action_dim`` attribute (the
            action is passed only when it is not ``None``). May be ``None`` for
            the ``random`` strategy (``INFO_GAIN`` is then NaN).
        strategy: ``"info_gain"`` (BALD), ``"disagreement"`` or ``"random"``.
        pool_size: number of random candidate pairs to score.
        num_queries: number of pairs returned (fewer if fewer pairs exist).
        obs_key: the observation key of the candidates.
        action_key: the action key of the candidates.
        start_key: the start-state id key of the candidates.
        generator: a ``torch.Generator``, an int seed, or ``None`` (torch's
            global RNG).
        shuffle_order: randomise which trajectory of each pair is first.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.preferences.query import QuerySelector
        >>> cands = TensorDict({
        ...     keys.OBS: torch.zeros(4, 3, 2),
        ...     keys.START_ID: torch.tensor([7, 7, 7, 7]),
        ... }, batch_size=[4])
        >>> sel = QuerySelector(None, strategy="random", pool_size=6, num_queries=3, generator=0)
        >>> pairs = sel.select(cands)
        >>> pairs["candidate_index"].shape, pairs[keys.OBS].shape
        (torch.Size([3, 2]), torch.Size([3, 2, 3, 2]))
    """

    def __init__(
        self,
        reward_model: RewardMembers | None,
        strategy: Strategy = "info_gain",
        pool_size: int = 45,
        num_queries: int = 10,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        start_key: NestedKey = keys.START_ID,
        generator: torch.Generator | int | None = None,
        shuffle_order: bool = True,
    ) -> None:
        if strategy not in _STRATEGIES:
            raise ValueError(f"strategy must be one of {_STRATEGIES}, got {strategy!r}")
        if not isinstance(pool_size, int) or pool_size < 1:
            raise ValueError(f"pool_size must be a positive int, got {pool_size!r}")
        if not isinstance(num_queries, int) or num_queries < 1:
            raise ValueError(f"num_queries must be a positive int, got {num_queries!r}")
        if num_queries > pool_size:
            raise ValueError(f"num_queries ({num_queries}) must not exceed pool_size ({pool_size})")
        if reward_model is None and strategy != "random":
            raise ValueError(f"reward_model is required for strategy {strategy!r}")
        if reward_model is not None and not callable(getattr(reward_model, "members", None)):
            raise ValueError("reward_model must have a members(obs, action=None) method")
        self.reward_model = reward_model
        self.strategy: Strategy = strategy
        self.pool_size = pool_size
        self.num_queries = num_queries
        self.obs_key = obs_key
        self.action_key = action_key
        self.start_key = start_key
        self.generator = _make_generator(generator)
        self.shuffle_order = shuffle_order

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def bald_scores(returns_a: torch.Tensor, returns_b: torch.Tensor) -> torch.Tensor:
        """See :func:`bald_scores`.

        Examples:
            >>> import torch
            >>> from moprl.preferences.query import QuerySelector
            >>> QuerySelector.bald_scores(torch.ones(1, 3), torch.ones(1, 3))
            tensor([0.])
        """
        return bald_scores(returns_a, returns_b)

    @staticmethod
    def disagreement_scores(returns_a: torch.Tensor, returns_b: torch.Tensor) -> torch.Tensor:
        """See :func:`disagreement_scores`.

        Examples:
            >>> import torch
            >>> from moprl.preferences.query import QuerySelector
            >>> QuerySelector.disagreement_scores(torch.ones(1, 3), torch.ones(1, 3))
            tensor([0.])
        """
        return disagreement_scores(returns_a, returns_b)

    def _per_item(self, candidates: TensorDictBase, key: NestedKey, m: int, h: int) -> torch.Tensor:
        val = candidates.get(key)
        if val.ndim >= 2 and val.shape[-1] == 1 and val.ndim > candidates.batch_dims:
            val = val.squeeze(-1)
        if val.ndim == 2 and val.shape == (m, h):
            val = val[:, 0]
        if val.shape != (m,):
            raise ValueError(
                f"candidate key {key!r} must hold one value per trajectory, shaped [M], [M, 1] "
                f"or [M, H] with M={m}, H={h}; got {tuple(val.shape)}"
            )
        return val

    def _check_candidates(self, candidates: TensorDictBase) -> tuple[int, int]:
        if not isinstance(candidates, TensorDictBase):
            raise TypeError(f"candidates must be a TensorDict, got {type(candidates)}")
        if candidates.batch_dims < 1:
            raise ValueError("candidates must have a batch dim [M] or [M, H]")
        if self.obs_key not in candidates.keys(include_nested=True):
            raise KeyError(f"candidates lack the observation key {self.obs_key!r}")
        if self.start_key not in candidates.keys(include_nested=True):
            raise KeyError(f"candidates lack the start id key {self.start_key!r}")
        obs = candidates.get(self.obs_key)
        m = candidates.batch_size[0]
        if obs.ndim < 3 or obs.shape[0] != m:
            raise ValueError(
                f"candidate key {self.obs_key!r} must be shaped [M, H, *obs_shape] with M={m}, "
                f"got {tuple(obs.shape)}"
            )
        flatten_hint = "flatten the planner's [*B, M] candidates with td.reshape(-1) first"
        if candidates.batch_dims > 2:
            raise ValueError(
                f"candidates must have batch [M] or [M, H], got {tuple(candidates.batch_size)}: {flatten_hint}"
            )
        if candidates.batch_dims == 2:
            reward_hat = candidates.get(keys.REWARD_HAT, None)
            if candidates.batch_size[1] != obs.shape[1] or (
                isinstance(reward_hat, torch.Tensor) and reward_hat.ndim != 2
            ):
                raise ValueError(
                    f"candidates batch {tuple(candidates.batch_size)} is not the [M, H] layout of "
                    f"{self.obs_key!r} {tuple(obs.shape)}: {flatten_hint}"
                )
        return m, obs.shape[1]

    def _uses_action(self) -> bool:
        return self.reward_model is not None and getattr(self.reward_model, "action_dim", None) is not None

    @torch.no_grad()
    def candidate_returns(self, candidates: TensorDictBase) -> torch.Tensor:
        """Per-member returns of every candidate: ``members(obs, action)`` summed over ``H``.

        Args:
            candidates: the candidates TensorDict (see the module docstring).

        Returns:
            ``[M, E]`` returns.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from moprl import keys
            >>> from moprl.preferences.query import QuerySelector
            >>> class Two(torch.nn.Module):
            ...     action_dim = None
            ...     def members(self, obs, action=None):
            ...         return torch.stack([obs[..., 0], -obs[..., 0]], -1)
            >>> td = TensorDict({keys.OBS: torch.ones(2, 3, 1), keys.START_ID: torch.zeros(2)}, [2])
            >>> QuerySelector(Two()).candidate_returns(td)
            tensor([[ 3., -3.],
                    [ 3., -3.]])
        """
        if self.reward_model is None:
            raise ValueError("candidate_returns needs a reward_model")
        m, h = self._check_candidates(candidates)
        obs = candidates.get(self.obs_key)
        action = None
        if self._uses_action():
            if self.action_key not in candidates.keys(include_nested=True):
                raise KeyError(f"candidates lack the action key {self.action_key!r} the reward model needs")
            action = candidates.get(self.action_key)
            if action.shape[:2] != (m, h):
                raise ValueError(
                    f"candidate key {self.action_key!r} must be shaped [M, H, A] with M={m}, H={h}, "
                    f"got {tuple(action.shape)}"
                )
        rewards = self.reward_model.members(obs, action)
        if rewards.ndim != 3 or rewards.shape[:2] != (m, h):
            raise ValueError(
                f"reward_model.members must return [M, H, E] = [{m}, {h}, E] per-step rewards, "
                f"got {tuple(rewards.shape)}"
            )
        return rewards.sum(1)

    def draw_pool(self, start_ids: torch.Tensor) -> torch.Tensor:
        """Draws up to ``pool_size`` distinct random pairs of rows sharing a start id.

        Args:
            start_ids: ``[M]`` integer start ids.

        Returns:
            ``[P, 2]`` int64 row indices, ``P = min(pool_size, number of pairs)``,
            each unordered pair at most once.

        Raises:
            ValueError: if no start id has at least 2 candidates.

        Examples:
            >>> import torch
            >>> from moprl.preferences.query import QuerySelector
            >>> sel = QuerySelector(None, strategy="random", pool_size=10, num_queries=1, generator=0)
            >>> pool = sel.draw_pool(torch.tensor([0, 1, 0, 1, 2]))
            >>> sorted(sorted(p) for p in pool.tolist())
            [[0, 2], [1, 3]]
        """
        if start_ids.ndim != 1:
            raise ValueError(f"start ids must be shaped [M], got {tuple(start_ids.shape)}")
        if start_ids.is_floating_point():
            start_ids = start_ids.long()
        # Group rows by start id, in a deterministic order (sorted ids, stable rows).
        order = torch.sort(start_ids, stable=True).indices
        _, counts = torch.unique_consecutive(start_ids[order], return_counts=True)
        offsets = torch.cumsum(counts, 0) - counts
        pair_counts = counts * (counts - 1) // 2
        total = int(pair_counts.sum())
        if total == 0:
            raise ValueError(
                f"no start id ({self.start_key!r}) has at least 2 candidates: cannot form pairs "
                f"within one planning call (M={start_ids.numel()}, {counts.numel()} distinct ids)"
            )
        p = min(self.pool_size, total)
        device = start_ids.device
        if total <= _MAX_ENUMERATED_PAIRS:
            flat = torch.randperm(total, generator=self.generator)[:p]
        else:
            chosen: list[int] = []
            seen: set[int] = set()
            while len(chosen) < p:
                draw = torch.randint(total, (2 * p,), generator=self.generator).tolist()
                for k in draw:
                    if k not in seen:
                        seen.add(k)
                        chosen.append(k)
                        if len(chosen) == p:
                            break
            flat = torch.tensor(chosen, dtype=torch.long)
        flat = flat.to(device)
        cum = torch.cumsum(pair_counts, 0)
        group = torch.searchsorted(cum, flat, right=True)
        local = flat - (cum[group] - pair_counts[group])
        i, j = _triangular_pair(local, counts[group])
        rows_i = order[offsets[group] + i]
        rows_j = order[offsets[group] + j]
        pool = torch.stack([rows_i, rows_j], -1)
        if self.shuffle_order:
            swap = torch.rand(p, generator=self.generator).to(device) < 0.5
            pool = torch.where(swap[:, None], pool.flip(-1), pool)
        return pool

    # ------------------------------------------------------------------ main API
    def select(self, candidates: TensorDictBase) -> TensorDictBase:
        """Draws the pool, scores it, and returns the top pairs as a pairs TensorDict.

        Args:
            candidates: the candidates TensorDict, batch ``[M, H]`` or ``[M]``
                (see the module docstring).

        Returns:
            A pairs TensorDict with batch ``[N]``, ``N = min(num_queries, pool)``,
            sorted by decreasing score, holding every tensor entry of the
            candidates gathered per pair (``[N, 2, ...]``; per-item keys as
            ``[N, 2]``) plus ``INFO_GAIN [N]``, :data:`QUERY_SCORE` ``[N]`` and
            :data:`CANDIDATE_INDEX` ``[N, 2]``.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from moprl import keys
            >>> from moprl.preferences.query import QuerySelector
            >>> class Lin(torch.nn.Module):
            ...     action_dim = None
            ...     def members(self, obs, action=None):
            ...         return torch.cat([obs, -obs], -1)  # 2 members, per-step [M, H, 2]
            >>> obs = torch.tensor([0.0, 0.1, 3.0]).view(3, 1, 1).expand(3, 2, 1)
            >>> cands = TensorDict({keys.OBS: obs, keys.START_ID: torch.zeros(3, 2, dtype=torch.long)}, [3, 2])
            >>> pairs = QuerySelector(Lin(), pool_size=3, num_queries=1, generator=0).select(cands)
            >>> sorted(pairs["candidate_index"][0].tolist())  # the pair members disagree most on
            [0, 2]
        """
        m, h = self._check_candidates(candidates)
        start_ids = self._per_item(candidates, self.start_key, m, h)
        if start_ids.is_floating_point() or start_ids.dtype == torch.bool:
            raise ValueError(f"candidate key {self.start_key!r} must hold integer ids, got {start_ids.dtype}")
        # a trajectory that appears twice (an elite carried into a later CEM iteration) is paired only once
        if self.action_key in candidates.keys(include_nested=True):
            rows = distinct_rows(start_ids, candidates.get(self.action_key).reshape(m, -1))
            pool = rows[self.draw_pool(start_ids[rows])]
        else:
            pool = self.draw_pool(start_ids)

        if self.reward_model is not None:
            returns = self.candidate_returns(candidates)
            ra, rb = returns[pool[:, 0]], returns[pool[:, 1]]
            info = bald_scores(ra, rb)
        else:
            info = torch.full((pool.shape[0],), float("nan"))
        if self.strategy == "info_gain":
            score = info
        elif self.strategy == "disagreement":
            score = disagreement_scores(ra, rb)
        else:
            score = torch.zeros(pool.shape[0])
        n = min(self.num_queries, pool.shape[0])
        if self.strategy == "random":
            top = torch.arange(n)
        else:
            top = torch.sort(score, descending=True, stable=True).indices[:n]
        idx = pool[top]
        return self._gather(candidates, idx, m, h, info=info[top], score=score[top])

    def _gather(
        self,
        candidates: TensorDictBase,
        idx: torch.Tensor,
        m: int,
        h: int,
        info: torch.Tensor,
        score: torch.Tensor,
    ) -> TensorDictBase:
        n = idx.shape[0]
        out = TensorDict(batch_size=[n], device=candidates.device)
        per_item = set(PER_ITEM_KEYS)
        for key, val in candidates.items(include_nested=True, leaves_only=True):
            if not isinstance(val, torch.Tensor):
                continue
            if key in per_item:
                val = self._per_item(candidates, key, m, h)
            out.set(key, val[idx])
        out.set(CANDIDATE_INDEX, idx)
        out.set(keys.INFO_GAIN, info.to(torch.float32))
        out.set(QUERY_SCORE, score.to(torch.float32))
        return out

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(strategy={self.strategy!r}, pool_size={self.pool_size}, "
            f"num_queries={self.num_queries})"
        )
