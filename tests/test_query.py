"""Tests for moprl.preferences.query (QuerySelector, BALD, disagreement)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.preferences import query as query_mod
from moprl.preferences.query import (
    CANDIDATE_INDEX,
    QUERY_SCORE,
    QuerySelector,
    bald_scores,
    binary_entropy,
    disagreement_scores,
)

LOG3 = math.log(3.0)  # sigmoid(log 3) = 0.75


class LinearEnsemble(torch.nn.Module):
    """Per-member per-step reward r_k(s) = s · w_k (state only)."""

    action_dim = None

    def __init__(self, weights: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("w", weights)  # [E, D]
        self.num_members = weights.shape[0]

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        assert action is None, "a state-only model must not receive the action"
        return obs @ self.w.T


class ActionEnsemble(torch.nn.Module):
    """r_k(s, a) = k * a[0]: uses the action only."""

    action_dim = 1
    num_members = 2

    def __init__(self) -> None:
        super().__init__()
        self.seen_action = False

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        assert action is not None
        self.seen_action = True
        return torch.cat([action[..., :1], -action[..., :1]], -1)


def make_candidates(
    m: int = 12, h: int = 5, d: int = 3, groups: int = 3, per_step: bool = True, seed: int = 0
):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(m, h, d, generator=g)
    start = torch.arange(m) % groups
    cem_iter = torch.arange(m) // groups
    data = {
        keys.OBS: obs,
        keys.ACTION: torch.randn(m, h, 1, generator=g),
        keys.REWARD_HAT: torch.randn(m, h, generator=g),
    }
    per_item = {
        keys.START_ID: start,
        keys.CEM_ITER: cem_iter,
        keys.IS_ELITE: cem_iter == cem_iter.max(),
        keys.MODEL_RETURN: torch.randn(m, generator=g),
        keys.EPISODE_ID: torch.zeros(m, dtype=torch.long),
        keys.STEP_ID: torch.full((m,), 4, dtype=torch.long),
    }
    if per_step:
        data.update({k: v[:, None].expand(m, h).clone() for k, v in per_item.items()})
        return TensorDict(data, batch_size=[m, h])
    data.update(per_item)
    return TensorDict(data, batch_size=[m])


def unordered(idx: torch.Tensor) -> list[tuple[int, int]]:
    return [tuple(sorted(p)) for p in idx.tolist()]


# ---------------------------------------------------------------- BALD, by hand
def test_bald_hand_computed_two_members():
    # member returns differ by +log 3 and -log 3: p = [0.75, 0.25]
    ra = torch.tensor([[2.0 + LOG3, 2.0 - LOG3]])
    rb = torch.tensor([[2.0, 2.0]])
    # H(mean p) = H(0.5) = ln 2 = 0.693147
    # H(0.75) = H(0.25) = -(0.75 ln 0.75 + 0.25 ln 0.25) = 0.215762 + 0.346574 = 0.562335
    expected = 0.693147 - 0.562335  # 0.130812
    assert bald_scores(ra, rb).item() == pytest.approx(expected, abs=1e-5)
    assert QuerySelector.bald_scores(ra, rb).item() == pytest.approx(0.130812, abs=1e-5)
    # disagreement: population std of [0.75, 0.25] = 0.25
    assert disagreement_scores(ra, rb).item() == pytest.approx(0.25, abs=1e-6)


def test_bald_hand_computed_three_members_batch():
    # row 0: p = [0.75, 0.75, 0.5]; row 1: all members agree, p = 0.75 each
    ra = torch.tensor([[LOG3, LOG3, 0.0], [LOG3, LOG3, LOG3]])
    rb = torch.zeros(2, 3)
    # row 0: mean p = 2/3, H(2/3) = 2/3 * 0.405465 + 1/3 * 1.098612 = 0.270310 + 0.366204 = 0.636514
    # mean H(p_k) = (0.562335 + 0.562335 + 0.693147) / 3 = 0.605939
    # BALD = 0.030575; row 1: H(0.75) - H(0.75) = 0
    out = bald_scores(ra, rb)
    assert out.shape == (2,)
    assert out[0].item() == pytest.approx(0.030575, abs=1e-5)
    assert out[1].item() == pytest.approx(0.0, abs=1e-7)
    # population std of [0.75, 0.75, 0.5] = sqrt(((1/12)^2 * 2 + (1/6)^2) / 3) = 0.117851
    assert disagreement_scores(ra, rb)[0].item() == pytest.approx(0.117851, abs=1e-5)


def test_binary_entropy_and_bald_bounds():
    assert binary_entropy(torch.tensor([0.5])).item() == pytest.approx(math.log(2))
    assert binary_entropy(torch.tensor([0.0, 1.0])).tolist() == [0.0, 0.0]
    r = torch.randn(100, 5) * 5
    s = bald_scores(r, torch.randn(100, 5) * 5)
    assert (s >= 0).all() and (s <= math.log(2) + 1e-6).all()
    # symmetric in the order of the pair
    assert torch.allclose(bald_scores(r, r.roll(1, 0)), bald_scores(r.roll(1, 0), r), atol=1e-6)


def test_bald_shape_error():
    with pytest.raises(ValueError, match=r"\[N, E\]"):
        bald_scores(torch.zeros(3), torch.zeros(3))


# ---------------------------------------------------------------- selection
@pytest.mark.parametrize("strategy", ["info_gain", "disagreement", "random"])
@pytest.mark.parametrize("per_step", [True, False])
def test_select_same_start_distinct_and_layout(strategy, per_step):
    cands = make_candidates(m=12, h=5, groups=3, per_step=per_step)
    model = LinearEnsemble(torch.randn(4, 3, generator=torch.Generator().manual_seed(1)))
    # 3 groups of 4 candidates: 3 * 6 = 18 pairs in all; ask for all of them
    sel = QuerySelector(model, strategy=strategy, pool_size=18, num_queries=18, generator=0)
    pairs = sel.select(cands)
    assert pairs.batch_size == (18,)
    assert pairs[keys.OBS].shape == (18, 2, 5, 3)
    assert pairs[keys.ACTION].shape == (18, 2, 5, 1)
    assert pairs[keys.REWARD_HAT].shape == (18, 2, 5)
    for key in query_mod.PER_ITEM_KEYS:
        assert pairs[key].shape == (18, 2), key
    assert pairs[keys.INFO_GAIN].shape == (18,)
    assert pairs[QUERY_SCORE].shape == (18,)
    idx = pairs[CANDIDATE_INDEX]
    start = torch.arange(12) % 3
    # same start id, from the gathered key and from the candidate rows
    assert torch.equal(pairs[keys.START_ID][:, 0], pairs[keys.START_ID][:, 1])
    assert torch.equal(start[idx[:, 0]], start[idx[:, 1]])
    # distinct pairs, never a trajectory with itself, and all 18 pairs present
    assert (idx[:, 0] != idx[:, 1]).all()
    got = unordered(idx)
    assert len(set(got)) == 18
    expected = {(i, j) for i in range(12) for j in range(i + 1, 12) if i % 3 == j % 3}
    assert set(got) == expected
    # obs gathered from the right rows
    obs = cands[keys.OBS]
    assert torch.equal(pairs[keys.OBS][:, 0], obs[idx[:, 0]])
    assert torch.equal(pairs[keys.OBS][:, 1], obs[idx[:, 1]])


def test_info_gain_picks_top_bald_pairs():
    cands = make_candidates(m=10, h=4, groups=2, per_step=False, seed=3)
    model = LinearEnsemble(torch.randn(5, 3, generator=torch.Generator().manual_seed(4)))
    sel = QuerySelector(model, strategy="info_gain", pool_size=20, num_queries=4, generator=0)  # 2 * 10 pairs
    pairs = sel.select(cands)
    # brute force over every same-start pair
    returns = (cands[keys.OBS] @ model.w.T).sum(1)  # [M, E]
    start = cands[keys.START_ID]
    all_pairs = [(i, j) for i in range(10) for j in range(i + 1, 10) if start[i] == start[j]]
    ii, jj = torch.tensor(all_pairs).T
    scores = bald_scores(returns[ii], returns[jj])
    top = set(tuple(all_pairs[k]) for k in torch.topk(scores, 4).indices.tolist())
    assert set(unordered(pairs[CANDIDATE_INDEX])) == top
    # reported scores are the BALD values, sorted best first
    assert torch.allclose(pairs[keys.INFO_GAIN], torch.topk(scores, 4).values, atol=1e-6)
    assert torch.equal(pairs[QUERY_SCORE], pairs[keys.INFO_GAIN])
    assert (pairs[keys.INFO_GAIN][:-1] >= pairs[keys.INFO_GAIN][1:]).all()


def test_disagreement_ranks_by_std():
    cands = make_candidates(m=8, h=4, groups=1, per_step=False, seed=5)
    model = LinearEnsemble(torch.randn(3, 3, generator=torch.Generator().manual_seed(6)))
    pairs = QuerySelector(model, strategy="disagreement", pool_size=28, num_queries=3, generator=0).select(
        cands
    )
    returns = (cands[keys.OBS] @ model.w.T).sum(1)
    idx = pairs[CANDIDATE_INDEX]
    std = torch.sigmoid(returns[idx[:, 0]] - returns[idx[:, 1]]).std(-1, correction=0)
    assert torch.allclose(pairs[QUERY_SCORE], std, atol=1e-6)
    ii, jj = torch.triu_indices(8, 8, 1)
    best = disagreement_scores(returns[ii], returns[jj]).max()
    assert pairs[QUERY_SCORE][0].item() == pytest.approx(best.item(), abs=1e-6)


def test_random_strategy_seeded_reproducible():
    cands = make_candidates(m=30, h=3, groups=2, per_step=True)
    model = LinearEnsemble(torch.randn(3, 3))

    def pick(seed):
        return QuerySelector(model, strategy="random", pool_size=20, num_queries=8, generator=seed).select(
            cands
        )

    a, b, c = pick(123), pick(123), pick(7)
    assert torch.equal(a[CANDIDATE_INDEX], b[CANDIDATE_INDEX])
    assert not torch.equal(a[CANDIDATE_INDEX], c[CANDIDATE_INDEX])
    # a generator object works too, and successive calls differ
    g = torch.Generator().manual_seed(123)
    sel = QuerySelector(model, strategy="random", pool_size=20, num_queries=8, generator=g)
    first, second = sel.select(cands), sel.select(cands)
    assert torch.equal(first[CANDIDATE_INDEX], a[CANDIDATE_INDEX])
    assert not torch.equal(first[CANDIDATE_INDEX], second[CANDIDATE_INDEX])


def test_random_without_reward_model():
    cands = make_candidates(m=6, h=3, groups=1)
    pairs = QuerySelector(None, strategy="random", pool_size=5, num_queries=5, generator=0).select(cands)
    assert pairs.batch_size == (5,)
    assert pairs[keys.INFO_GAIN].isnan().all()


def test_pool_is_random_subset_and_order_shuffled():
    cands = make_candidates(m=40, h=2, groups=1, per_step=False)
    sel = QuerySelector(None, strategy="random", pool_size=300, num_queries=300, generator=0)
    idx = sel.select(cands)[CANDIDATE_INDEX]
    assert len(set(unordered(idx))) == 300  # distinct among 780
    first_is_lower = (idx[:, 0] < idx[:, 1]).float().mean().item()
    assert 0.35 < first_is_lower < 0.65  # order randomised


def test_rejection_path_for_many_pairs(monkeypatch):
    monkeypatch.setattr(query_mod, "_MAX_ENUMERATED_PAIRS", 10)
    cands = make_candidates(m=30, h=2, groups=2, per_step=False)  # 2 * 105 pairs > 10
    sel = QuerySelector(None, strategy="random", pool_size=100, num_queries=100, generator=0)
    idx = sel.select(cands)[CANDIDATE_INDEX]
    assert len(set(unordered(idx))) == 100
    start = cands[keys.START_ID]
    assert torch.equal(start[idx[:, 0]], start[idx[:, 1]])
    assert (idx[:, 0] != idx[:, 1]).all()


def test_fewer_pairs_than_queries_returns_all():
    cands = make_candidates(m=4, h=2, groups=2, per_step=False)  # 2 pairs only
    model = LinearEnsemble(torch.randn(2, 3))
    pairs = QuerySelector(model, pool_size=45, num_queries=10, generator=0).select(cands)
    assert pairs.batch_size == (2,)
    assert set(unordered(pairs[CANDIDATE_INDEX])) == {(0, 2), (1, 3)}


def test_no_group_with_two_candidates_raises():
    cands = make_candidates(m=4, h=2, groups=4, per_step=False)
    model = LinearEnsemble(torch.randn(2, 3))
    with pytest.raises(ValueError, match="at least 2 candidates"):
        QuerySelector(model, generator=0).select(cands)


def test_action_only_passed_when_model_uses_it():
    cands = make_candidates(m=6, h=3, groups=1)
    model = ActionEnsemble()
    pairs = QuerySelector(model, pool_size=15, num_queries=2, generator=0).select(cands)
    assert model.seen_action and pairs.batch_size == (2,)
    # LinearEnsemble asserts it never gets an action
    QuerySelector(LinearEnsemble(torch.randn(2, 3)), pool_size=15, num_queries=2, generator=0).select(cands)


def test_members_shape_checked():
    class Bad(torch.nn.Module):
        action_dim = None

        def members(self, obs, action=None):
            return obs.sum(-1)  # [M, H], no member dim

    with pytest.raises(ValueError, match=r"\[M, H, E\]"):
        QuerySelector(Bad(), generator=0).select(make_candidates(m=4, groups=1))


def test_constructor_validation():
    model = LinearEnsemble(torch.randn(2, 3))
    with pytest.raises(ValueError, match="strategy"):
        QuerySelector(model, strategy="entropy")
    with pytest.raises(ValueError, match="pool_size"):
        QuerySelector(model, pool_size=0)
    with pytest.raises(ValueError, match="num_queries"):
        QuerySelector(model, pool_size=5, num_queries=6)
    with pytest.raises(ValueError, match="reward_model"):
        QuerySelector(None, strategy="info_gain")
    with pytest.raises(ValueError, match="generator"):
        QuerySelector(model, generator="seed")


def test_missing_keys_named():
    model = LinearEnsemble(torch.randn(2, 3))
    cands = make_candidates(m=4, groups=1).exclude(keys.START_ID)
    with pytest.raises(KeyError, match=keys.START_ID):
        QuerySelector(model).select(cands)
    bad = make_candidates(m=4, groups=1, per_step=False)
    bad = bad.set(keys.START_ID, torch.zeros(4, 7, dtype=torch.long))
    with pytest.raises(ValueError, match=keys.START_ID):
        QuerySelector(model).select(bad)


def test_unflattened_planner_batch_refused():
    # the planner returns [B, M] items with OBS [B, M, H, D]; it must be flattened first
    b, m, h = 2, 6, 4
    td = TensorDict(
        {
            keys.OBS: torch.randn(b, m, h, 3),
            keys.REWARD_HAT: torch.randn(b, m, h),
            keys.START_ID: torch.arange(b)[:, None].expand(b, m).clone(),
        },
        batch_size=[b, m],
    )
    model = LinearEnsemble(torch.randn(2, 3))
    with pytest.raises(ValueError, match="reshape"):
        QuerySelector(model, generator=0).select(td)
    pairs = QuerySelector(model, pool_size=10, num_queries=3, generator=0).select(td.reshape(-1))
    assert pairs[keys.OBS].shape == (3, 2, h, 3)
    assert torch.equal(pairs[keys.START_ID][:, 0], pairs[keys.START_ID][:, 1])
