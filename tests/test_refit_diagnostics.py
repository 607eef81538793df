"""benchmarks/refit_diagnostics.py on a tiny finished run: its swaps and redraws, and the page from the JSON."""

from __future__ import annotations

import json
import math

import pytest
from hydra import compose, initialize_config_dir
from test_mop_rl import CONF, TINY


@pytest.fixture(scope="module")
def refit_run(tmp_path_factory):
    from moprl_recipes.mop_rl.main import run

    run_dir = tmp_path_factory.mktemp("refits")
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("mop_rl", overrides=[*TINY, f"run_dir={run_dir}", f"worlds_dir={run_dir}/worlds",
                                           "train.dynamics_update_every=1", "train.dynamics_update_until=2",
                                           "eval.num_rollouts=2"])
    run(cfg)
    return run_dir


def test_diagnose_reads_the_run_and_replays_its_refits(refit_run, load_benchmark, tmp_path, monkeypatch):
    bench = load_benchmark("refit_diagnostics")
    monkeypatch.setattr(bench, "RESULTS_JSON", tmp_path / "maze_refits.json")
    monkeypatch.setattr(bench, "RESULTS_MD", tmp_path / "maze_refits.md")
    monkeypatch.setattr(bench, "ANALYSIS_MD", tmp_path / "none.md")
    bench.main([str(refit_run), "--draws", "2"])
    record = json.loads((tmp_path / "maze_refits.json").read_text())
    (r,) = record["runs"]
    assert r["refit_episodes"] == [1, 2] and r["exploration_transitions"] == 12 * 6
    assert set(r["swap"]) == {f"{a}_reward_{b}_dynamics" for a, b in bench.SWAPS}
    assert all(0.0 <= v <= 1.0 for v in r["swap"].values())
    assert {k: len(v) for k, v in r["redraws"].items()} == dict.fromkeys(bench.VARIANTS, 2)
    assert {k: len(v) for k, v in r["learned_redraws"].items()} == dict.fromkeys(bench.VARIANTS, 2)
    # the learned reward on the final dynamics is the run's own evaluation, replayed
    assert r["swap"]["learned_reward_final_dynamics"] == r["run_success"]
    assert r["swap_return"]["learned_reward_final_dynamics"] == pytest.approx(r["run_return"], rel=1e-5)
    assert r["swap_return"]["oracle_reward_final_dynamics"] != pytest.approx(r["run_return"], rel=1e-5)
    # the learned reward's return of each swap's real rollouts, one per swap, and its table on the page
    learned = r["swap_learned_return"]
    assert set(learned) == set(r["swap"]) and all(math.isfinite(v) for v in learned.values())
    page = (tmp_path / "maze_refits.md").read_text()
    assert page == bench.render(record) and refit_run.name in page
    assert "The learned reward's own verdict" in page
    # --add keeps the file's other runs and replaces a folder diagnosed again
    other = {**r, "run_dir": "/elsewhere/seed8", "seed": 8, "loop_draw": 2}
    (tmp_path / "maze_refits.json").write_text(json.dumps({**record, "runs": [other, r]}))
    bench.main([str(refit_run), "--draws", "1", "--add"])
    runs = json.loads((tmp_path / "maze_refits.json").read_text())["runs"]
    assert [x["run_dir"] for x in runs] == ["/elsewhere/seed8", r["run_dir"]] and runs[1]["draws"] == 1
    assert "(8, loop draw 2)" in (tmp_path / "maze_refits.md").read_text()
    assert all(x["diagnostic_provenance"]["commit"] == record["provenance"]["commit"] for x in runs)


def test_refuses_a_run_without_refits_and_a_folder_without_results(tmp_path, load_benchmark):
    bench = load_benchmark("refit_diagnostics")
    with pytest.raises(SystemExit):
        bench.main([str(tmp_path)])  # no results.json
    with pytest.raises(SystemExit):
        bench.main(["--draws", "0", str(tmp_path)])
