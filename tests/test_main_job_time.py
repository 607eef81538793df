"""Tests of benchmarks/main_job_time.py's bookkeeping (the timing itself runs the main job: minutes)."""

from __future__ import annotations

import json
import sys

import pytest


@pytest.fixture
def mj(load_benchmark):
    return load_benchmark("main_job_time")


def test_the_phases_add_up_to_the_command_and_come_from_the_runs_records(mj, tmp_path):
    world = tmp_path / "world"
    world.mkdir()
    (world / "world.json").write_text(json.dumps({"metrics": {"time/exploration_s": 30.0,
                                                              "time/dynamics_fit_s": 20.0}}))
    run = tmp_path / "run"
    run.mkdir()
    (run / "results.json").write_text(json.dumps({"world": str(world), "history": [
        {"time/eval_s": 10.0}, {"time/eval_s": 40.0}]}))
    ph = mj.phases(run, recipe_s=190.0, total_s=200.0)
    assert ph["exploration"] == 30.0 and ph["dynamics fit"] == 20.0 and ph["evaluations"] == 50.0
    assert ph["start-up (env check, imports, config)"] == 10.0
    assert sum(ph.values()) == pytest.approx(200.0)
    record = {"goal_s": 180.0, "run": {"total_s": 200.0, "phases": ph, "command": "bash scripts/main.sh",
                                       "seed": 0, "config_hash": "abc", "final_line": "success_rate=1.000",
                                       "success_rate": 1.0, "cpu_count": 2, "load_before": [0.1, 0.1, 0.1]}}
    page = mj.render(record)
    assert "**not met** (over by 20.0 s)" in page and "| evaluations | 50.0 | 25 % |" in page
    assert mj.final_line(record) == "total_s=200.0 goal_s=180 met=False success_rate=1.000"


def test_a_busy_machine_is_refused_before_the_job_starts(mj, monkeypatch):
    monkeypatch.setattr(mj.os, "getloadavg", lambda: (3.0, 2.0, 1.0))
    monkeypatch.setattr(mj, "time_main_job", lambda *a: pytest.fail("a refused timing ran the job"))
    monkeypatch.setattr(sys, "argv", ["main_job_time.py", "--write"])
    with pytest.raises(SystemExit, match="the machine is busy"):
        mj.main()
