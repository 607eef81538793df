"""``eval.planner``: an evaluation planner of its own, the run unchanged; benchmarks/eval_planner.py replays it."""

from __future__ import annotations

import json

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_mop_rl import CONF, _cfg, _run

TO_END = "eval.planner={horizon:6,to_episode_end:true,population:40}"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The tiny run twice, once with an evaluation planner that plans to the episode end."""
    plain, other = tmp_path_factory.mktemp("plain"), tmp_path_factory.mktemp("eval_planner")
    return (plain, _run(_cfg(plain))), (other, _run(_cfg(other, TO_END)))


def test_the_evaluation_planner_changes_the_evaluation_only(two_runs):
    from moprl.algorithms.checkpoint import CheckpointDir
    from moprl_recipes import evaluation_tools as E

    (plain, a), (other, b) = two_runs
    # the trained run is the same: same hash, labels, transitions; the evaluation differs
    assert a["config_hash"] == b["config_hash"]
    assert a["num_queries"] == b["num_queries"] and a["env_steps"] == b["env_steps"]
    for part in ("reward_model", "dynamics"):
        wa, wb = (CheckpointDir(d / "checkpoints").load_latest()[0][part] for d in (plain, other))
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa), part
    assert a["eval/return"] != pytest.approx(b["eval/return"], rel=1e-6)
    # the rebuilt evaluation planner is the run's: eval.planner's options, the episode end known
    cfg = OmegaConf.load(other / "config.yaml")
    planner = E.rebuild_planner(cfg, other)
    assert planner.episode_length == int(cfg.domain.episode_length) and planner.planning_horizon == 6
    assert E.rebuild_planner(OmegaConf.load(plain / "config.yaml"), plain).episode_length is None


def test_eval_planner_benchmark_replays_the_run_and_its_variants(two_runs, load_benchmark, tmp_path, monkeypatch):
    bench = load_benchmark("eval_planner")
    for name in ("RESULTS_JSON", "RESULTS_MD", "ANALYSIS_MD"):
        monkeypatch.setattr(bench, name, tmp_path / f"{name}.txt")
    (_, a), (other, b) = two_runs
    bench.main([str(other), "--variant", "short=planner.horizon=2"])
    record = json.loads(bench.RESULTS_JSON.read_text())
    (r,) = record["runs"]
    assert set(r["variants"]) == {"as_run", "short"} and r["variants"]["short"]["overrides"] == ["planner.horizon=2"]
    # as_run is the run's own evaluation, with its own evaluation planner
    assert r["variants"]["as_run"]["learned"]["success"] == b["eval/success_rate"]
    assert r["variants"]["as_run"]["learned"]["return"] == pytest.approx(b["eval/return"], rel=1e-5)
    page = bench.RESULTS_MD.read_text()
    assert page == bench.render(record) and "`short`: `planner.horizon=2`" in page
    # --add keeps a run's other variants; a variant name may not change its overrides
    bench.main([str(other), "--variant", "long=planner.horizon=8", "--add"])
    (r,) = json.loads(bench.RESULTS_JSON.read_text())["runs"]
    assert set(r["variants"]) == {"as_run", "short", "long"}
    with pytest.raises(SystemExit):
        bench.main([str(other), "--variant", "short=planner.horizon=3", "--add"])


@pytest.mark.parametrize("text", ["bad", "x=reward.lr=1", "as_run=planner.horizon=3", "x="])
def test_a_bad_variant_is_refused(text, load_benchmark):
    bench = load_benchmark("eval_planner")
    with pytest.raises(ValueError):
        bench.parse_variant(text)


@pytest.mark.parametrize("value, match", [("{horizont:30}", "horizont"), ("{elites:1}", "planner.elites"),
                                          ("{to_episode_end:maybe}", "to_episode_end")])
def test_a_bad_eval_planner_is_refused_up_front(tmp_path, value, match):
    from moprl_recipes.factories import ConfigError, validate_mop_rl

    with pytest.raises(ConfigError, match=match):
        validate_mop_rl(_cfg(tmp_path, f"eval.planner={value}"))


def test_eval_planner_is_refused_on_a_video_model_world(tmp_path):
    from moprl_recipes.factories import ConfigError, validate_mop_rl

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("mop_rl", overrides=["domain=maze_image", "eval.planner={horizon:5}", f"run_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="vector worlds"):
        validate_mop_rl(cfg)


def test_the_page_names_each_runs_setting_where_a_file_holds_several(load_benchmark):
    bench = load_benchmark("eval_planner")
    fig = {"learned": {"success": 1.0, "return": -1.0, "wall_clock_s": 1.0},
           "oracle": {"success": 0.5, "return": -1.0, "wall_clock_s": 1.0}}
    prov = {"commit": "0" * 40, "dirty": False, "dirty_paths": [], "command": "x", "machine": {}, "date": "d"}

    def run(setting: str, seed: int) -> dict:
        return {"run_dir": f"/r/{setting}/d0/seed{seed}", "seed": seed, "loop_draw": 0, "run_success": 1.0,
                "variants": {"as_run": fig}}

    record = {"schema": 1, "variants": {"as_run": []}, "runs": [run("b_set", 3), run("a_set", 3)],
              "loop_draws_setting": None, "provenance": prov}
    page = bench.render(record)
    assert page.index("| `a_set`, seed 3 |") < page.index("| `b_set`, seed 3 |")
    record["runs"] = [run("a_set", 4), run("a_set", 3)]
    page = bench.render(record)
    assert "| seed 3 |" in page and "a_set" not in page and page.index("| seed 3 |") < page.index("| seed 4 |")
