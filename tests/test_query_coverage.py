"""benchmarks/query_coverage.py: where a run's queries were asked, from its preference dataset."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from tensordict import TensorDict
from test_mop_rl import _cfg, _run

from moprl import keys
from moprl.preferences.dataset import PreferenceDataset


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("setting") / "d0" / "seed0"
    return run_dir, _run(_cfg(run_dir))


def _pairs(starts: list[tuple[float, float]], states: list[tuple[float, float]]) -> TensorDict:
    """One answered pair per start, every step of both segments at ``states[i]``."""
    n = len(starts)
    obs = torch.tensor(states).view(n, 1, 1, 2).expand(n, 2, 3, 2).clone()
    start = torch.tensor(starts).view(n, 1, 2).expand(n, 2, 2).clone()
    return TensorDict({keys.OBS: obs, keys.START_OBS: start, keys.PREF_LABEL: torch.ones(n),
                       keys.PREF_MASK: torch.ones(n, dtype=torch.bool)}, [n])


def test_coverage_counts_the_starts_in_the_goals_room_and_the_states_near_the_goal(tiny_run, load_benchmark,
                                                                                    tmp_path):
    bench = load_benchmark("query_coverage")
    run_dir, _ = tiny_run
    fake = tmp_path / "mine" / "d0" / "seed0"
    fake.mkdir(parents=True)
    for name in ("config.yaml", "results.json"):
        shutil.copy(run_dir / name, fake / name)
    ds = PreferenceDataset(fake / "preferences")
    # the paper's goal (0.25, -0.25) is in the right room (x >= 0.15): starts there 1 of 4; states near it 2 of 4,
    # by the RMS over the coordinates (0.09 off on each axis is near; its Euclidean distance, 0.127, is not)
    ds.append(_pairs([(0.2, 0.1), (-0.2, 0.0), (0.0, 0.0), (-0.25, 0.2)],
                     [(-0.2, 0.0), (0.24, -0.26), (0.16, -0.16), (0.0, 0.0)]), "synthetic", "synthetic")
    ds.append(_pairs([(0.25, -0.25)], [(0.25, -0.25)]), "drex", "drex")  # not a query: left out
    r = bench.coverage_of(fake)
    assert r["setting"] == "mine" and r["queries"] == 4
    assert r["goal_room_starts"] == pytest.approx(0.25) and r["near_goal_states"] == pytest.approx(0.5)
    assert r["success"] == json.loads((run_dir / "results.json").read_text())["eval/success_rate"]


def test_the_benchmark_writes_its_results_and_page_and_refuses_a_folder_without_queries(tiny_run, load_benchmark,
                                                                                       tmp_path, capsys):
    bench = load_benchmark("query_coverage")
    run_dir, res = tiny_run
    out = tmp_path / "coverage.json"
    bench.main([str(run_dir), "--results", str(out)])
    record = json.loads(out.read_text())
    (r,) = record["runs"]
    assert r["queries"] == res["num_queries"] and 0.0 <= r["near_goal_states"] <= 1.0
    assert out.with_suffix(".md").read_text() == bench.render(record)
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("runs=1 solved=")
    empty = tmp_path / "empty" / "d0" / "seed0"
    empty.mkdir(parents=True)
    for name in ("config.yaml", "results.json"):
        shutil.copy(run_dir / name, empty / name)
    with pytest.raises(SystemExit):
        bench.main([str(empty), "--results", str(out), "--add"])
    assert len(json.loads(out.read_text())["runs"]) == 1  # nothing lost
