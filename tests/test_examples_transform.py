"""The examples of moprl in another TorchRL project run at tiny budgets, and the preference-loop page shows their code."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from moprl import keys
from moprl.preferences import PreferenceDataset

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "docs" / "examples"
PAGE = ROOT / "docs" / "preference_loop.md"
SNIPPET = re.compile(r'^\s*--8<--\s+"(?P<file>[^":]+):(?P<section>[\w-]+)"\s*$', re.MULTILINE)
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY  # noqa: E402


def _script(name: str, *args: str, cwd: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", WANDB_MODE="offline")
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_the_page_includes_the_examples_code_and_every_section_exists():
    text = PAGE.read_text()
    found = SNIPPET.findall(text)
    assert {("docs/examples/sac_pendulum_preferences.py", "setup"),
            ("docs/examples/sac_pendulum_preferences.py", "round"),
            ("docs/examples/sac_pendulum_preferences.py", "call"),
            ("tests/test_transforms.py", "multiprocess")} <= set(found)
    for file, section in found:
        source = (ROOT / file).read_text()
        start, end = f"# --8<-- [start:{section}]", f"# --8<-- [end:{section}]"
        assert source.count(start) == 1 and source.count(end) == 1, f"{file} lacks section {section!r}"
        assert source.index(start) < source.index(end)
    assert "pymdownx.snippets" in (ROOT / "mkdocs.yml").read_text()  # the build inlines them (check_paths: a
    # missing file fails the strict build)


@pytest.mark.slow
def test_sac_on_pendulum_from_preferences_and_from_the_true_reward_through_the_benchmark(tmp_path):
    """The benchmark runs the example twice (preferences, true reward) at a tiny budget and writes its page."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    tiny = ["--frames", "300", "--queries", "10", "--init-frames", "200", "--query-every", "50",
            "--queries-per-round", "5", "--segment", "10", "--eval-episodes", "1"]
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "pendulum_preferences.py"), "--seeds", "0",
                           *tiny, "--json", str(tmp_path / "p.json"), "--out", str(tmp_path / "runs")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "pendulum_fraction_min=" in proc.stdout
    run = json.loads((tmp_path / "p.json").read_text())["tuning"]["runs"][0]
    assert run["seed"] == 0 and run["eval_seed"] == 10000 and run["queries"] == 10 and run["env_steps"] == 300
    for r in ("return_preferences", "return_true", "return_random"):
        assert -16.3 * 200 <= run[r] <= 0  # Pendulum's per-step reward is in [-16.3, 0]
    assert run["fraction"] == pytest.approx((run["return_preferences"] - run["return_random"])
                                            / (run["return_true"] - run["return_random"]))
    for reward in ("preferences", "true"):
        res = json.loads((tmp_path / "runs" / "seed0" / f"{reward}.json").read_text())
        assert res["reward"] == reward and res["env_steps"] == 300
    pairs = PreferenceDataset(tmp_path / "runs" / "seed0" / "preferences").as_tensordict()
    assert pairs.batch_size == (10,) and pairs[keys.OBS].shape == (10, 2, 10, 3)  # what a person is shown
    assert keys.REWARD not in pairs.keys() and keys.NEXT not in pairs.keys()
    page = (tmp_path / "p.md").read_text()
    assert "## Tuning seeds (not held out)" in page and f"| 0 | {run['return_preferences']:.1f} |" in page


@pytest.mark.slow
def test_a_finished_runs_reward_drives_a_fresh_maze_env(tmp_path):
    from moprl_recipes.mop_rl.main import run

    conf = str(ROOT / "moprl_recipes" / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("mop_rl", overrides=[*TINY, f"run_dir={tmp_path / 'run'}", f"worlds_dir={tmp_path / 'worlds'}"])
    run(cfg)
    out = _script("load_reward_transform.py", str(tmp_path / "run"), "--episodes", "2", cwd=tmp_path)
    m = re.search(r"steps=(\d+) learned_mean=(\S+) true_mean=(\S+) correlation=(\S+)", out)
    assert m and int(m.group(1)) == 2 * 6, out  # 2 episodes of the tiny run's 6 steps
    assert float(m.group(3)) < 0  # the maze's own reward (a negated cost), kept beside the learned one
    (tmp_path / "run" / "checkpoints").rename(tmp_path / "run" / "moved")
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(EXAMPLES / "load_reward_transform.py"), str(tmp_path / "run")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "no checkpoint in" in proc.stderr


def test_the_pendulum_page_scores_held_out_attempts_and_reports_the_first_finished(load_benchmark):
    bench = load_benchmark("pendulum_preferences")
    from benchmarks import results_io as rio

    record = bench.record_default()
    prov = {"command": "python benchmarks/pendulum_preferences.py", "commit": "abc", "date": "2026-12-17T10:00:00+00:00"}
    frozen = {"frames": 10, "queries": 2, "init_frames": 1, "query_every": 1, "queries_per_round": 1,
              "segment": 5, "eval_episodes": 1, "threads": 1, "example": "x"}
    for seed, attempt, status, frac in ((100, 1, "failed", None), (100, 2, "finished", 0.9), (101, 1, "finished", 0.5)):
        rec = rio.begin_attempt(record["heldout"], seed, Path(f"/r/{seed}-{attempt}"), frozen, prov, reattempt=True)
        result = None if frac is None else {
            "seed": seed, "return_preferences": -100 - 1000 * (1 - frac), "return_true": -100.0,
            "return_random": -1100.0, "fraction": frac, "queries": 2, "env_steps": 10, "wall_clock_s": 60.0}
        rio.end_attempt(rec, status, result=result, error="boom" if frac is None else None)
    page = bench.render(record)
    assert "| 100 | -200.0 | -100.0 | -1100.0 | 0.900 | 2 | 10 | 1.0 |" in page
    assert "| 101 | -600.0 | -100.0 | -1100.0 | 0.500 |" in page
    assert "Mean fraction 0.700" in page and "1 of 2 seeds reach 0.8" in page
    assert "not reported: seed 100 attempt 1 (failed: boom)" in page
    assert "## Tuning seeds" not in page


def test_the_pendulum_results_page_is_what_the_benchmark_writes_from_its_json(load_benchmark):
    bench = load_benchmark("pendulum_preferences")
    record = json.loads(bench.RESULTS_JSON.read_text())
    analysis = bench.ANALYSIS.read_text() if bench.ANALYSIS.exists() else None
    assert bench.PAGE.read_text() == bench.render(record, analysis)
    assert len(rio_reported(record)) >= 3, "the page reports three held-out seeds"


def rio_reported(record: dict) -> dict:
    from benchmarks import results_io as rio

    return rio.reported_attempts(record["heldout"])
