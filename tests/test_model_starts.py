"""Query candidates planned inside the model from seen states (``query.model_starts``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.collectors.model_starts import ModelStartCandidates, select_pairs, spread_indices
from moprl.planning import CEMPlanner
from moprl.preferences.query import QuerySelector
from moprl.testing import make_toy_model_env
from moprl_recipes import factories as F
from moprl_recipes.run_identity import config_hash

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import _cfg, _run  # noqa: E402


def _clustered(n_cluster: int = 950, n_spread: int = 50, seed: int = 0) -> torch.Tensor:
    """Most points in a small cluster at the origin, a few spread over the unit square."""
    g = torch.Generator().manual_seed(seed)
    return torch.cat([0.02 * torch.rand(n_cluster, 2, generator=g), torch.rand(n_spread, 2, generator=g)])


def _outside_cluster(points: torch.Tensor) -> int:
    return int((points.norm(dim=-1) > 0.1).sum())


def test_spread_draws_reach_the_sparse_states_a_uniform_draw_misses():
    pts = _clustered()
    spread = [_outside_cluster(pts[spread_indices(pts, 4, torch.Generator().manual_seed(s))]) for s in range(20)]
    uniform = [_outside_cluster(pts[torch.randperm(len(pts), generator=torch.Generator().manual_seed(s))[:4]])
               for s in range(20)]
    assert min(spread) >= 3  # at most the first (uniform) draw falls in the cluster
    assert sum(uniform) < sum(spread) / 4


def test_spread_indices_are_distinct_seeded_and_checked():
    pts = _clustered()
    a = spread_indices(pts, 8, torch.Generator().manual_seed(3))
    b = spread_indices(pts, 8, torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and a.unique().numel() == 8
    with pytest.raises(ValueError, match="k must be an int"):
        spread_indices(pts, len(pts) + 1)
    with pytest.raises(ValueError, match="k must be an int"):
        spread_indices(pts, 0)


def _planner(seed: int = 0) -> CEMPlanner:
    return CEMPlanner(make_toy_model_env(goal=(1.0, 0.0)), 4, 3, 16, 4, generator=torch.Generator().manual_seed(seed))


def test_candidates_start_from_drawn_seen_states_under_their_own_ids():
    seen = TensorDict({keys.OBS: _clustered()}, batch_size=[1000])
    planner = _planner()
    starts = ModelStartCandidates(planner, num_starts=3, m_keep=2, generator=torch.Generator().manual_seed(0))
    first = starts(seen, episode_id=7, policy_version=5, call=0)
    second = starts(seen, episode_id=8, policy_version=6, call=1)
    m = 2 * 3  # m_keep x CEM iterations, per start
    assert first.batch_size == second.batch_size == torch.Size([3 * m])
    ids_a, ids_b = first.get(keys.START_ID).unique(), second.get(keys.START_ID).unique()
    assert ids_a.tolist() == [-3, -2, -1] and ids_b.tolist() == [-6, -5, -4]
    for cands, episode, version in ((first, 7, 5), (second, 8, 6)):
        assert (cands.get(keys.EPISODE_ID) == episode).all() and (cands.get(keys.POLICY_VERSION) == version).all()
        assert (cands.get(keys.STEP_ID) == -1).all()
        # every start state is one of the seen states, and the candidates of a start share it
        for sid in cands.get(keys.START_ID).unique():
            obs0 = cands.get(keys.START_OBS)[cands.get(keys.START_ID) == sid]
            assert (obs0 == obs0[0]).all()
            assert ((seen.get(keys.OBS) - obs0[0]).abs().sum(-1) == 0).any()
    assert _outside_cluster(first.get(keys.START_OBS).unique(dim=0)) >= 2  # spread, not clustered
    assert planner._prev_mean is None  # no warm start leaks into the next real step


def test_candidates_are_planned_on_the_planner_objective():
    """From the drawn states the last CEM iteration's elites head for the reward's goal (x = 1)."""
    seen = TensorDict({keys.OBS: torch.zeros(10, 2)}, batch_size=[10])
    starts = ModelStartCandidates(_planner(1), num_starts=1, m_keep=4, generator=torch.Generator().manual_seed(0))
    cands = starts(seen, episode_id=0, policy_version=0)
    last = cands[cands.get(keys.CEM_ITER) == cands.get(keys.CEM_ITER).max()]
    first = cands[cands.get(keys.CEM_ITER) == 0]
    assert last.get(keys.MODEL_RETURN).mean() > first.get(keys.MODEL_RETURN).mean()
    assert (last.get(keys.OBS)[:, -1, 0] > 0).all()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="num_starts"):
        ModelStartCandidates(_planner(), num_starts=0, m_keep=2)
    with pytest.raises(ValueError, match="draw"):
        ModelStartCandidates(_planner(), num_starts=2, m_keep=2, draw="everywhere")
    with pytest.raises(ValueError, match="num_queries"):
        ModelStartCandidates(_planner(), num_starts=2, m_keep=2, num_queries=0)
    starts = ModelStartCandidates(_planner(), num_starts=2, m_keep=2)
    with pytest.raises(ValueError, match="no states"):
        starts(TensorDict({keys.OBS: torch.zeros(0, 2)}, batch_size=[0]), episode_id=0, policy_version=0)


def test_a_run_asks_queries_from_model_starts_and_off_keeps_its_hash(tmp_path):
    assert config_hash(_cfg(tmp_path, "query.model_starts=0")) == config_hash(_cfg(tmp_path))
    assert config_hash(_cfg(tmp_path, "query.model_starts=2")) != config_hash(_cfg(tmp_path))
    run_dir = tmp_path / "on"
    res = _run(_cfg(run_dir, "query.model_starts=2", "query.pool_size=40"))
    assert res["num_queries"] == 5
    pairs = F.make_dataset(run_dir, 5).as_tensordict()
    start_ids = pairs.get(keys.START_ID)
    assert (start_ids[:, 0] == start_ids[:, 1]).all()  # pairs still share a start
    assert (start_ids < 0).any()  # some queries start from states drawn in the model
    _run(_cfg(tmp_path / "off"))
    off = F.make_dataset(tmp_path / "off", 5).as_tensordict()
    assert off.batch_size[0] == 5 and (off.get(keys.START_ID) >= 0).all()


class _Spread(torch.nn.Module):
    """Two members that disagree more the farther a state is from the origin."""

    action_dim = None

    def members(self, obs, action=None):
        return torch.stack([obs.norm(dim=-1), -obs.norm(dim=-1)], -1)


def _mixed(n_own: int, n_model: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    own = 0.1 * torch.rand(n_own, 3, 2, generator=g)
    model = 5.0 + torch.rand(n_model, 3, 2, generator=g)  # the selector prefers these pairs by far
    ids = torch.tensor([0] * n_own + [-1] * (n_model // 2) + [-2] * (n_model - n_model // 2))
    return TensorDict({keys.OBS: torch.cat([own, model]), keys.START_ID: ids.unsqueeze(-1).expand(-1, 3)},
                      [n_own + n_model, 3])


def test_select_pairs_caps_the_pairs_from_model_starts_and_points_at_their_rows():
    cands = _mixed(8, 8)
    pooled = select_pairs(QuerySelector(_Spread(), pool_size=40, num_queries=1, generator=0), cands, 6)
    assert (pooled.get(keys.START_ID) < 0).all()  # pooled, the model starts crowd the episode's own out
    sel = QuerySelector(_Spread(), pool_size=40, num_queries=1, generator=0)
    split = select_pairs(sel, cands, 6, model_queries=2)
    sid = split.get(keys.START_ID)  # one id per pair member
    assert split.batch_size[0] == 6 and (sid[:4] == 0).all() and (sid[4:] < 0).all()
    assert (sid[:, 0] == sid[:, 1]).all()
    idx = split.get(keys.CANDIDATE_INDEX)
    assert torch.equal(cands.get(keys.OBS)[idx], split.get(keys.OBS))  # rows of the full candidates
    # a short own pool (3 candidates: 3 pairs) leaves its share to the model starts rather than unspent
    short = select_pairs(sel, _mixed(3, 8), 6, model_queries=2)
    assert (short.get(keys.START_ID)[:, 0] >= 0).sum() == 3 and short.batch_size[0] == 6


def test_a_run_asks_at_most_the_capped_pairs_from_model_starts(tmp_path):
    pooled = config_hash(_cfg(tmp_path, "query.model_starts=2"))
    assert config_hash(_cfg(tmp_path, "query.model_starts=2", "query.model_start_queries=1")) != pooled
    run_dir = tmp_path / "capped"
    res = _run(_cfg(run_dir, "query.model_starts=2", "query.model_start_queries=1", "query.pool_size=40"))
    assert res["num_queries"] == 5
    pairs = F.make_dataset(run_dir, 5).as_tensordict()
    episode = pairs.get(keys.QUERY_ID)[:, 0]
    from_model = pairs.get(keys.START_ID)[:, 0] < 0
    for e in episode.unique():
        assert int(from_model[episode == e].sum()) <= 1
    assert (~from_model).sum() >= 2  # the first two episodes' own candidates give one pair each


@pytest.mark.parametrize("override, message", [
    ("query.model_starts=-1", "query.model_starts"),
    ("query.model_start_draw=everywhere", "query.model_start_draw"),
    ("query.model_start_queries=1", "set query.model_starts too"),
    ("query.model_starts=2 query.model_start_queries=0", "query.model_start_queries"),
    ("query.model_starts=2 query.model_start_queries=3", "must not exceed train.queries_per_episode"),
])
def test_bad_model_start_settings_fail_up_front(tmp_path, override, message):
    with pytest.raises(F.ConfigError, match=message):
        F.validate_mop_rl(_cfg(tmp_path, *override.split()))
