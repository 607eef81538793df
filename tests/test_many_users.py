"""Tests of benchmarks/many_users.py's bookkeeping: the summary, the goals and the one-shot held-out rule.

The runs themselves are MoP-RL recipe runs (tests/test_world.py covers a run on a given world); here the
records are written by hand so that each goal can be seen to pass and to fail.
"""

from __future__ import annotations

import json
import sys

import pytest


@pytest.fixture
def mu(load_benchmark):
    return load_benchmark("many_users")


def _rec(success: float, env_steps: int) -> dict:
    return {"success": success, "env_steps": env_steps}


def _table(mu, shared: dict[str, list[float]], scratch: dict[str, list[float]], extra_steps: int = 540) -> dict:
    seeds = {}
    for i, s in enumerate(("100", "101", "102")):
        seeds[s] = {"shared": {u: _rec(v[i], extra_steps) for u, v in shared.items()},
                    "scratch": {u: _rec(v[i], 30_540) for u, v in scratch.items()}}
    users = {"A": [0.25, -0.25], "B": [0.25, 0.25], "C": [-0.25, 0.25]}
    table = {"users": users, "seeds": seeds, "episodes": 18, "queries_budget": 60, "attempts": [
        {"seed": int(s), "attempt": 1, "status": "finished", "started": "t0", "ended": "t1"} for s in seeds]}
    table["summary"] = mu.summary(seeds, list(users))
    return table


def test_the_summary_pools_users_and_counts_only_training_steps_for_the_shared_world(mu):
    t = _table(mu, {u: [1.0, 0.9375, 1.0] for u in "ABC"}, {u: [1.0, 1.0, 0.9375] for u in "ABC"})
    s = t["summary"]
    assert s["users"]["B"]["shared"]["n"] == 3
    assert s["shared_world_success"]["mean"] == pytest.approx((1.0 + 0.9375 + 1.0) / 3)
    assert s["env_steps_per_extra_user"]["mean"] == 540
    assert s["users"]["C"]["scratch"]["env_steps"]["mean"] == 30_540
    assert mu.final_line(t) == ("users=3 shared_world_success=0.979 scratch_success=0.979 "
                                "env_steps_per_extra_user=540")


def test_the_goals_are_met_only_when_every_user_reaches_them(mu):
    good = mu.goals(_table(mu, {u: [1.0, 0.9375, 1.0] for u in "ABC"}, {u: [1.0, 1.0, 0.9375] for u in "ABC"}))
    assert all(met for met, _ in good.values()), good
    short = _table(mu, {"A": [0.5625, 0.8125, 0.9375], "B": [1.0] * 3, "C": [1.0] * 3},
                   {u: [1.0] * 3 for u in "ABC"}, extra_steps=900)
    g = mu.goals(short)
    assert g["success"] == (False, "short: user A")
    assert g["within_noise"][0] is False and "A" in g["within_noise"][1]
    assert g["extra_user_steps"] == (False, "at most 900 per extra user's run")
    page = mu.render(short)
    assert "**not met** (short: user A)" in page and "| 101 | 1 | finished |" in page
    # the per-seed columns are labelled in the order their cells are written
    assert "| seed | A scratch | A shared | B scratch |" in page
    assert "| 100 | 100.0 %; 30,540 | 56.3 %; 900 |" in page  # rounded half up, as on Table I


def test_a_held_out_seed_with_results_is_refused_before_anything_runs(mu, tmp_path, monkeypatch):
    done = tmp_path / "many_users.json"
    done.write_text(json.dumps({"split": "heldout", "seeds": {"100": {}}, "attempts": []}))
    monkeypatch.setattr(mu, "RESULTS_JSON", done)
    monkeypatch.setattr(mu, "run_seeds", lambda *a, **k: pytest.fail("a refused invocation ran something"))
    monkeypatch.setattr(sys, "argv", ["many_users.py", "--seeds", "100", "--out", str(tmp_path / "runs")])
    with pytest.raises(SystemExit, match="held-out seeds \\[100\\] have results already"):
        mu.main()
    assert json.loads(done.read_text())["attempts"] == []
