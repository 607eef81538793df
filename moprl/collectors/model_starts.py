"""Query candidates planned inside the learned model from states the agent has seen.

The paper's queries come from one real state per episode (the state at
``t_keep``), so a run only asks about the places its current reward already
leads to. A model-based learner can plan from *any* state: :class:`ModelStartCandidates`
draws ``num_starts`` states from the real transitions (exploration and the run's
own episodes), plans once from each with the same recording planner, on the same
objective, and returns the kept candidates in the candidate-item layout of
:mod:`moprl.collectors.planning`. The online loop adds them to the episode's own
candidates before the query selector pairs them (pairs still share a start
state). Off by default (the paper).

Draws:

* ``spread``: farthest-point sampling over a random subset of the states, so the
  starts cover the region the agent has seen whatever its density (the first
  start is a uniform draw; each next one is the subset's state farthest, in
  Euclidean distance, from the starts chosen so far);
* ``uniform``: ``num_starts`` distinct states drawn uniformly.

Model-start candidates carry ``STEP_ID = -1`` (no step of a real episode) and
negative ``START_ID`` values, ``-(1 + call * num_starts + i)`` for the ``call``-th
draw, so they never share an id with the recorder's (non-negative) ones.

By default the query selector draws its pool from the episode's and the model
starts' candidates together, so the model starts can take the whole budget
(they are several starts against the episode's one). ``num_queries`` caps
them: :func:`select_pairs` then asks at most that many pairs of the model-start
candidates and the rest of the episode's own.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import NestedKey, TensorDictBase

from moprl import keys
from moprl.models.dynamics import check_positive_int

__all__ = ["DRAWS", "ModelStartCandidates", "select_pairs", "spread_indices"]

DRAWS = ("spread", "uniform")


def spread_indices(points: torch.Tensor, k: int, generator: torch.Generator | None = None,
                   subset: int = 1024) -> torch.Tensor:
    """``k`` row indices of ``points`` ``[N, D]`` spread over them by farthest-point sampling.

    A random subset of at most ``subset`` rows is searched: the first index is a uniform draw
    from it, each next one the subset's row farthest from those chosen so far.

    Args:
        points: ``[N, D]`` (any trailing shape is flattened).
        k: how many indices, ``1 <= k <= N``.
        generator: the generator for the subset and the first draw.
        subset: the largest number of rows searched.

    Returns:
        ``[k]`` distinct int64 indices into ``points``.

    Examples:
        >>> import torch
        >>> pts = torch.tensor([[0.0, 0.0], [0.01, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0]])
        >>> idx = spread_indices(pts, 4, torch.Generator().manual_seed(0))
        >>> sorted({tuple(p) for p in pts[idx].round().tolist()})
        [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)]
    """
    n = points.shape[0]
    if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= n:
        raise ValueError(f"k must be an int in [1, {n}] (the number of points), got {k!r}")
    rows = torch.randperm(n, generator=generator)[: max(k, min(subset, n))]
    flat = points[rows].reshape(rows.numel(), -1).float()
    chosen = [0]
    dist = (flat - flat[0]).norm(dim=-1)
    for _ in range(k - 1):
        dist[chosen] = -1.0
        nxt = int(dist.argmax())
        chosen.append(nxt)
        dist = torch.minimum(dist, (flat - flat[nxt]).norm(dim=-1))
    return rows[torch.tensor(chosen, dtype=torch.int64)]


class ModelStartCandidates:
    """Plans from ``num_starts`` seen states in the learned model and returns the kept candidates.

    Args:
        planner: the recording planner of the online loop (``record_next_call``, ``pop_candidates``,
            ``plan``; e.g. :class:`~moprl.planning.CEMPlanner`). Its warm start is reset before and
            after each call, so the real episodes plan as they would without this.
        num_starts: start states per call (>= 1).
        m_keep: trajectories kept per CEM iteration and start state.
        draw: ``"spread"`` (farthest-point) or ``"uniform"``.
        generator: the generator of the draws (the loop's checkpointed one, so resume is exact).
        obs_key: the observation key the planner reads.
        step_count_key: also passed on when the states hold it (a planner that stops at the episode
            end reads it).
        num_queries: the most pairs per episode drawn from these candidates (the rest come from the
            episode's own, see :func:`select_pairs`); ``None`` (default) pools them with the episode's.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.planning import CEMPlanner
        >>> from moprl.testing import make_toy_model_env
        >>> env = make_toy_model_env(goal=(1.0, 0.0))
        >>> planner = CEMPlanner(env, 4, 2, 16, 4, generator=torch.Generator().manual_seed(0))
        >>> seen = TensorDict({keys.OBS: torch.rand(50, 2)}, batch_size=[50])
        >>> starts = ModelStartCandidates(planner, num_starts=3, m_keep=2, generator=torch.Generator().manual_seed(0))
        >>> cands = starts(seen, episode_id=0, policy_version=0)
        >>> cands.batch_size, sorted(cands[keys.START_ID].unique().tolist())
        (torch.Size([12]), [-3, -2, -1])
    """

    def __init__(self, planner: Any, num_starts: int, m_keep: int, *, draw: Literal["spread", "uniform"] = "spread",
                 generator: torch.Generator | None = None, obs_key: NestedKey = keys.OBS,
                 step_count_key: NestedKey = "step_count", num_queries: int | None = None) -> None:
        check_positive_int(num_starts, "num_starts")
        check_positive_int(m_keep, "m_keep")
        if num_queries is not None:
            check_positive_int(num_queries, "num_queries")
        if draw not in DRAWS:
            raise ValueError(f"draw must be one of {DRAWS}, got {draw!r}")
        self.planner = planner
        self.num_starts = num_starts
        self.m_keep = m_keep
        self.draw = draw
        self.generator = generator
        self.obs_key = obs_key
        self.step_count_key = step_count_key
        self.num_queries = num_queries
        #: calls so far (checkpointed by the loop through its episode counter, see ``__call__``)
        self.calls = 0

    def pick(self, states: TensorDictBase) -> torch.Tensor:
        """The indices of the start states drawn from ``states`` (batch ``[N]``)."""
        n = states.batch_size[0]
        if n == 0:
            raise ValueError("no states to start from: the transitions buffer is empty")
        k = min(self.num_starts, n)
        obs = states.get(self.obs_key)
        if self.draw == "spread":
            return spread_indices(obs, k, self.generator)
        return torch.randperm(n, generator=self.generator)[:k]

    @torch.no_grad()
    def __call__(self, states: TensorDictBase, *, episode_id: int, policy_version: int,
                 call: int | None = None) -> TensorDictBase:
        """Plans from states drawn from ``states`` and returns their candidates, batch ``[k * M]``.

        Args:
            states: seen states, batch ``[N]``, holding ``obs_key`` (e.g. the transitions buffer's rows).
            episode_id: the ``EPISODE_ID`` the candidates join (the loop pairs them with that episode's).
            policy_version: stored as ``POLICY_VERSION``.
            call: the index that makes the ``START_ID`` values unique (default: the calls so far;
                the loop passes its episode counter, so a resumed run numbers them as before).
        """
        call = self.calls if call is None else call
        idx = self.pick(states)
        wanted = [self.obs_key] + ([self.step_count_key] if self.step_count_key in states.keys(True) else [])
        start = states[idx].select(*wanted).clone()
        reset = getattr(self.planner, "reset_warm_start", None)
        if reset is not None:
            reset()
        self.planner.record_next_call(self.m_keep)
        self.planner.plan(start)
        cands = self.planner.pop_candidates()
        if reset is not None:
            reset()
        if cands is None:
            raise RuntimeError("the planner was asked to record but returned no candidates")
        k, m = cands.batch_size
        ids = -(1 + call * self.num_starts + torch.arange(k, dtype=torch.int64))
        cands.set(keys.START_ID, ids.unsqueeze(-1).expand(k, m).clone())
        cands.set(keys.EPISODE_ID, torch.full((k, m), int(episode_id), dtype=torch.int64))
        cands.set(keys.STEP_ID, torch.full((k, m), -1, dtype=torch.int64))
        cands.set(keys.POLICY_VERSION, torch.full((k, m), int(policy_version), dtype=torch.int64))
        self.calls = call + 1
        return cands.reshape(-1).contiguous()

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(num_starts={self.num_starts}, m_keep={self.m_keep}, draw={self.draw!r}, "
                f"num_queries={self.num_queries})")


def select_pairs(selector: Any, candidates: TensorDictBase, budget: int,
                 model_queries: int | None = None) -> TensorDictBase:
    """The episode's query pairs: one pooled selection, or at most ``model_queries`` from model starts.

    Args:
        selector: a :class:`~moprl.preferences.query.QuerySelector` (its ``num_queries`` is set here).
        candidates: the episode's candidates, batch ``[M]`` or ``[M, H]``; model-start ones have a
            negative id under the selector's ``start_key``.
        budget: the pairs asked (>= 1).
        model_queries: ``None``: one selection over all candidates (``budget`` pairs). Otherwise the
            episode's own candidates give ``budget - model_queries`` pairs first, then the model-start
            ones fill the rest of the budget: at most ``model_queries`` pairs, more only when the
            episode's own pool is short of its share.

    Returns:
        The pairs, own first, with ``CANDIDATE_INDEX`` pointing at rows of ``candidates``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.preferences.query import QuerySelector
        >>> cands = TensorDict({keys.OBS: torch.rand(8, 3, 2),
        ...                     keys.START_ID: torch.tensor([0] * 4 + [-1] * 4)}, [8])
        >>> sel = QuerySelector(None, strategy="random", pool_size=12, num_queries=1, generator=0)
        >>> pairs = select_pairs(sel, cands, budget=4, model_queries=1)
        >>> pairs[keys.START_ID][:, 0].tolist()
        [0, 0, 0, -1]
    """
    if model_queries is None:
        selector.num_queries = budget
        return selector.select(candidates)
    ids = candidates.get(selector.start_key)
    ids = ids[:, 0] if ids.ndim > 1 else ids
    parts = []
    for mask, want in ((ids >= 0, budget - model_queries), (ids < 0, None)):
        want = budget - sum(p.batch_size[0] for p in parts) if want is None else want
        rows = mask.nonzero().squeeze(-1)
        if want < 1 or rows.numel() < 2:
            continue
        selector.num_queries = want
        pairs = selector.select(candidates[rows])
        pairs.set(keys.CANDIDATE_INDEX, rows[pairs.get(keys.CANDIDATE_INDEX)])
        parts.append(pairs)
    if not parts:  # nothing to pair: the pooled selection's own answer (an empty batch or an error)
        selector.num_queries = budget
        return selector.select(candidates)
    return torch.cat(parts) if len(parts) > 1 else parts[0]
