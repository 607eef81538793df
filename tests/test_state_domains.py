"""The itch and Hopper domains end to end: RND-SAC exploration, state coverage and recipe smoke runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from moprl import keys
from moprl.envs import ItchScratchEnv, itch_reward
from moprl.pretrain.exploration import collect_random, collect_rnd_sac, state_coverage
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")

TINY_NETS = {"num_cells": 16, "depth": 1, "rnd_num_cells": 16, "rnd_out_dim": 8}

TINY = [
    "exploration.num_trajectories=3", "exploration.num_cells=16", "exploration.depth=1",
    "exploration.updates_per_step=0.5", "exploration.rnd_num_cells=16", "exploration.rnd_out_dim=8",
    "dynamics.num_cells=32", "dynamics.depth=2", "dynamics.epochs=2", "dynamics.batch_size=64",
    "reward.num_cells=32", "reward.depth=2", "reward.epochs=2",
    "planner.horizon=4", "planner.iterations=2", "planner.population=16", "planner.elites=4",
    "train.num_episodes=2", "train.queries_per_episode=2", "train.max_queries=3", "train.m_keep=3",
    "train.rnd_update_steps=5", "query.pool_size=6",
    "eval.every=2", "eval.num_rollouts=2",
    "domain.env.horizon=6", "logger=csv", "progress=false", "threads=1",
]


def _cfg(domain, run_dir, *extra, random_exploration=False):
    tiny = [o for o in TINY if not (random_exploration and o.split("=")[0] not in (
        "exploration.num_trajectories",) and o.startswith("exploration."))]
    if random_exploration:
        tiny.append("exploration=random")
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[f"domain={domain}", *tiny, f"run_dir={run_dir}", *extra])


@pytest.fixture(autouse=True)
def one_thread():
    # small SAC updates are several times slower on two threads of a loaded 2-core machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --------------------------------------------------------------- RND-SAC
def test_rnd_sac_fills_the_buffer_like_collect_random():
    metrics = {}
    buffer, steps = collect_rnd_sac(ItchScratchEnv(horizon=8), 4, seed=0, updates_per_step=0.5,
                                    metrics=metrics, **TINY_NETS)
    assert len(buffer) == steps == 32
    data = buffer[:]
    assert data[keys.TRAJ_IDS].unique().numel() == 4
    assert data[keys.NEXT_DONE].reshape(4, 8)[:, -1].all() and not data[keys.NEXT_DONE].reshape(4, 8)[:, :-1].any()
    # the same stored keys as random exploration (the recipe's transitions buffer takes either)
    rand, _ = collect_random(ItchScratchEnv(horizon=8), 2, seed=0)
    assert set(data.keys(True, True)) == set(rand[:].keys(True, True))
    # SAC trained on the bonus: the promised number of updates happened, on the bonus reward
    assert metrics["explore/sac_updates"] == 0.5 * 32
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())


def test_rnd_sac_is_seeded_and_leaves_the_callers_rng_alone():
    def run(seed):
        b, _ = collect_rnd_sac(ItchScratchEnv(horizon=5), 2, seed=seed, updates_per_step=0.4, **TINY_NETS)
        return b[:][keys.ACTION]

    state = torch.get_rng_state()
    a, b, c = run(1), run(1), run(2)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(a, b) and not torch.equal(a, c)
    # after the random first trajectory the actions come from the actor: not uniform over [-1, 1]
    assert not torch.equal(a[:5], a[5:10])


def test_rnd_sac_progress_and_bad_arguments():
    seen = []
    collect_rnd_sac(ItchScratchEnv(horizon=5), 2, seed=0, updates_per_step=0, progress=lambda d, s: seen.append((d, s)),
                    **TINY_NETS)
    assert seen == [(1, 5), (2, 10)]
    for kwargs, name in (({"bonus_scale": 0}, "bonus_scale"), ({"batch_size": 0}, "batch_size"),
                         ({"updates_per_step": -1}, "updates_per_step")):
        with pytest.raises(ValueError, match=name):
            collect_rnd_sac(ItchScratchEnv(horizon=5), 1, **kwargs)


def test_explorers_take_an_env_that_counts_its_own_steps():
    from torchrl.envs import StepCounter, TransformedEnv

    def counting():
        return TransformedEnv(ItchScratchEnv(horizon=5), StepCounter())

    for collect, kw in ((collect_random, {}), (collect_rnd_sac, {"updates_per_step": 0, **TINY_NETS})):
        with pytest.raises(ValueError, match="StepCounter"):
            collect(counting(), 2, max_steps=5, seed=0, **kw)
        buffer, steps = collect(counting(), 2, seed=0, **kw)  # the env's own horizon ends the episodes
        assert steps == 10 and buffer[:][keys.STEP_COUNT].reshape(2, 5).tolist() == [list(range(5))] * 2


def test_state_coverage_counts_cells_and_spread():
    grid = torch.stack(torch.meshgrid(torch.arange(4.0), torch.arange(4.0), indexing="ij"), -1).reshape(-1, 2)
    wide = state_coverage(grid, low=torch.zeros(2), high=torch.full((2,), 4.0), bins=4)
    narrow = state_coverage(grid * 0.1, low=torch.zeros(2), high=torch.full((2,), 4.0), bins=4)
    assert wide["cells"] == 16 and narrow["cells"] == 1
    assert torch.allclose(wide["std"].float(), torch.full((2,), 1.118), atol=1e-3)
    assert (wide["range_1_99"] > narrow["range_1_99"]).all()
    with pytest.raises(ValueError, match="bins"):
        state_coverage(grid, bins=0)


# ---------------------------------------------------------- recipe smoke
def test_itch_recipe_smoke_run(tmp_path, load_benchmark):
    from moprl_recipes.mop_rl.main import run

    res = run(_cfg("itch", tmp_path))
    assert res["episodes"] == 2 and res["num_queries"] == 3
    assert res["eval/success_rate"] is None and isinstance(res["eval/return"], float)
    assert res["env_steps_exploration"] == 3 * 6 and res["env_steps_training"] == 2 * 6
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["config"]["exploration"]["method"] == "rnd_sac" and not saved["config"]["reward"]["use_action"]
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000
    # the labels were judged by the itch ground truth of the imagined states *and* actions
    pairs = F.make_dataset(tmp_path, 4).as_tensordict()
    assert len(pairs) == 3 and pairs.get(keys.ACTION).shape == (3, 2, 4, 3)
    true = itch_reward(pairs.get(keys.OBS), pairs.get(keys.ACTION)).sum(-1)
    from moprl.preferences.audit import AuditLog  # the ground truth lives in the audit record, not the pairs

    assert keys.TRUE_RETURN not in pairs.keys()
    audited = AuditLog(tmp_path / "audit").align(pairs)
    assert torch.allclose(audited.get(keys.TRUE_RETURN).float(), true.float(), atol=1e-4)
    # the itch config z-scores the reward inputs with the exploration data's statistics (saved with the reward)
    from moprl.algorithms.checkpoint import CheckpointDir

    state, _ = CheckpointDir(tmp_path / "checkpoints").load_latest()
    sd = state["reward_model"]
    assert bool(sd["input_normalizer.fitted"]) and sd["input_normalizer.std"].shape == (4,)  # state-only reward
    assert sd["input_normalizer.std"][3] == 1.0  # the force never varied without contact: left unscaled
    # benchmarks/itch_diagnostics.py on this run: the reward's peak lies on its grid, one start per episode
    from omegaconf import OmegaConf

    from moprl_recipes import evaluation_tools as ET

    diag = load_benchmark("itch_diagnostics")
    cfg = OmegaConf.load(tmp_path / "config.yaml")
    final, _ = ET.trained_reward(cfg, tmp_path)
    peak = diag.reward_peak(final, extent=0.02, step=0.01)
    assert peak.shape == (3,) and peak.abs().max() <= 0.02 + 1e-6
    # --refit-inits: a refit on the stored labels is seeded, and z-scores its inputs as the run did
    refit = diag.refit_reward(cfg, tmp_path, 0)
    again = diag.refit_reward(cfg, tmp_path, 0)
    assert all(torch.equal(a, b) for a, b in zip(refit.state_dict().values(), again.state_dict().values(), strict=True))
    assert torch.equal(refit.input_normalizer.std, final.input_normalizer.std)
    starts = diag.query_starts(cfg, tmp_path)
    assert len(starts) == 2 and all(0.0 < d < 0.6 for d in starts)


def test_benchmark_itch_ceiling_is_the_scripted_controller_on_the_eval_starts(tmp_path):
    # benchmarks/state_domains.py: the page's task ceiling beside random actions, on the same starts
    from moprl_recipes import evaluation_tools as sd

    cfg = _cfg("itch", tmp_path, "domain.env.horizon=20", "eval.num_rollouts=2")
    ref = sd.scripted_reference(cfg)
    assert ref["scratch_fraction"] > 0.5 and ref["distance"] < 0.025  # it reaches the itch, then scratches
    assert ref["return"] > 0.5 * 20 * 10 * 0.5  # about 10 per scratching step over 20 steps
    assert sd.scripted_reference(cfg) == ref  # the same eval starts every time


@pytest.mark.slow
def test_hopper_recipe_smoke_run_from_the_command_line(tmp_path):
    pytest.importorskip("gymnasium")
    cmd = [sys.executable, "-m", "moprl_recipes.mop_rl", "domain=hopper", *TINY, f"run_dir={tmp_path}"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    line = out.stdout.strip().splitlines()[-1]
    assert line.startswith("success_rate=") and "episodes=2" in line
    res = json.loads((tmp_path / "results.json").read_text())
    assert 0.0 <= res["eval/success_rate"] <= 1.0  # the backflip rate


def test_hopper_recipe_in_process_and_config_checks(tmp_path, load_benchmark):
    pytest.importorskip("gymnasium")
    from moprl_recipes.mop_rl.main import run

    res = run(_cfg("hopper", tmp_path, "exploration.num_trajectories=2", random_exploration=True))
    assert res["config"]["exploration"]["method"] == "random"
    assert res["config"]["planner"]["to_episode_end"]  # domain=hopper: the env counts steps, plans stop at the end
    # the benchmark's coverage table explores again with random actions beside the run's data
    from moprl_recipes.evaluation_tools import coverage

    cov = coverage(_cfg("hopper", tmp_path, "exploration.num_trajectories=2", random_exploration=True), tmp_path)
    for explorer in ("random", "rnd_sac"):  # both sides of the table, over the 11 state dimensions
        assert cov[explorer]["cells"] >= 1 and len(cov[explorer]["std"]) == 11
    # benchmarks/hopper_planner_limits.py --refit: a new model fit on the run's saved exploration data
    limits = load_benchmark("hopper_planner_limits")
    refit_cfg = _cfg("hopper", tmp_path, "dynamics.epochs=3", random_exploration=True)
    model, fit = limits.refit_dynamics(refit_cfg, tmp_path, 0)
    assert fit["train/epochs"] == 3 and fit["val/one_step_rmse"] > 0 and not model.training
    again, _ = limits.refit_dynamics(refit_cfg, tmp_path, 0)  # seeded: init and batches alike
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values(), strict=True))
    assert 0.0 <= res["eval/success_rate"] <= 1.0 and res["episodes"] == 2
    with pytest.raises(F.ConfigError, match="demos.num"):  # Hopper has no scripted demonstrator
        F.validate_mop_rl(_cfg("hopper", tmp_path, "demos=scripted"))
    F.validate_mop_rl(_cfg("itch", tmp_path, "demos=scripted"))  # the itch domain has one (#25, decision 4)
    with pytest.raises(F.ConfigError, match="exploration.bonus_scale"):
        F.validate_mop_rl(_cfg("itch", tmp_path, "exploration.bonus_scale=0"))
    with pytest.raises(F.ConfigError, match="reward.normalize_inputs"):
        F.validate_mop_rl(_cfg("itch", tmp_path, "reward.normalize_inputs=3"))


def test_benchmark_cache_reads_configs_saved_before_a_key_was_added(tmp_path, load_benchmark):
    # benchmarks/state_domains.py --reuse: a MoP-RL run saved before train.keep_steps existed still
    # counts as keep_steps=1, and a PEBBLE config (which has no such key) is not given one
    from omegaconf import OmegaConf

    sd = load_benchmark("state_domains")
    for saved, now, expected in (
        ({"train": {"m_keep": 10}}, {"train": {"m_keep": 10, "keep_steps": 1}}, True),
        ({"train": {"m_keep": 10}}, {"train": {"m_keep": 10, "keep_steps": 4}}, False),
        ({"train": {"num_episodes": 100}}, {"train": {"num_episodes": 100}}, True),  # PEBBLE's train group
        ({"train": {"m_keep": 10}}, {"train": {"m_keep": 10, "dynamics_update_every": 0}}, True),
        ({"train": {"m_keep": 10}}, {"train": {"m_keep": 10, "dynamics_update_every": 1}}, False),
    ):
        run_dir = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
        run_dir.mkdir()
        (run_dir / "benchmark_result.json").write_text(json.dumps({"config": saved, "result": {"x": 1}}))
        assert (sd.read_cached(run_dir, OmegaConf.create(now)) is not None) is expected


def test_itch_budget_scores_every_evaluation_against_the_seed_references(tmp_path, load_benchmark):
    # benchmarks/itch_budget.py: each evaluation of ours, pooled over seeds with the seeds' references
    budget = load_benchmark("itch_budget")
    for seed, (rand, orc, at8, at16) in enumerate(((-8.0, 100.0, 10.0, 60.0), (-10.0, 200.0, 50.0, 150.0))):
        run = tmp_path / f"itch_seed{seed}"
        run.mkdir()
        history = [{"episode": e, "eval/return": r, "budget/queries_asked": 10 * e} for e, r in ((8, at8), (16, at16))]
        history.insert(1, {"episode": 9})  # a training episode without an evaluation
        (run / "results.json").write_text(json.dumps({"history": history, "config": {"train": {}}}))
        (run / "benchmark_result.json").write_text(json.dumps({"result": {"seed": seed, "random": rand, "oracle": orc}}))
    rows = [budget.seed_row(tmp_path / f"itch_seed{s}") for s in (0, 1)]
    summary = budget.summarise(rows)
    assert list(summary) == [8, 16] and summary[16]["queries"] == 160
    assert summary[8]["normalized"] == pytest.approx((30.0 + 9.0) / (150.0 + 9.0))
    assert summary[16]["normalized"] == pytest.approx((105.0 + 9.0) / (150.0 + 9.0))
    final = budget.write_md(rows, summary, tmp_path, tmp_path / "page.md")
    assert final == f"itch_normalized_by_episode=8:{summary[8]['normalized']:.3f},16:{summary[16]['normalized']:.3f}"
    assert "| **normalised** |" in (tmp_path / "page.md").read_text()
    # against the task ceiling: the same pooled means over the ceiling's gain
    ceil = {"return": 300.0}
    task = budget.summarise(rows, ceil)
    assert task[8]["task_normalized"] == pytest.approx((30.0 + 9.0) / (300.0 + 9.0))
    final = budget.write_md(rows, task, tmp_path, tmp_path / "page.md", ceiling=ceil)
    assert final.endswith(f"itch_task_normalized_by_episode=8:{task[8]['task_normalized']:.3f},"
                          f"16:{task[16]['task_normalized']:.3f}")
    assert "| **ours / ceiling** |" in (tmp_path / "page.md").read_text()
    assert budget.task_ceiling(rows) is None  # these rows record no eval starts
    (tmp_path / "itch_seed1" / "benchmark_result.json").unlink()
    with pytest.raises(SystemExit, match="no benchmark_result.json"):
        budget.seed_row(tmp_path / "itch_seed1")


def test_results_page_is_written_from_its_json_and_names_refit_oracles(tmp_path, load_benchmark):
    # the committed page is what write_md makes of the committed JSON, with the dated analysis
    # (benchmarks/analysis/itch_hopper.md) appended; a run with online dynamics refits also lists the
    # exploration-fit oracles
    sd = load_benchmark("state_domains")
    results = Path(__file__).resolve().parents[1] / "docs" / "results"
    res = json.loads((results / "itch_hopper.json").read_text())
    assert sd.analysis_path(results / "itch_hopper.md") == results.parents[1] / "benchmarks" / "analysis" / "itch_hopper.md"
    page = sd.render(res, (results.parents[1] / "benchmarks" / "analysis" / "itch_hopper.md").read_text())
    assert (results / "itch_hopper.md").read_text() == page
    sd.write_md(res, tmp_path / "page.md")  # no analysis beside it: the generated part alone
    written = (tmp_path / "page.md").read_text()
    assert page.startswith(written) and "## Analysis" not in written
    assert "oracle on the exploration fit" not in written
    res["itch"]["seeds"][0]["oracle_exploration_model"] = 12.5
    sd.write_md(res, tmp_path / "refit.md")
    assert f"exploration fit, per seed: {res['itch']['seeds'][0]['seed']}: 12.50." in (tmp_path / "refit.md").read_text()
