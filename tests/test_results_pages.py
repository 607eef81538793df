"""The results pages are written from their committed JSON, and the seed split and one-shot rule hold.

No training here: the run folders below are small ``results.json`` files, test data for the readers.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the benchmarks are scripts that import their shared module as benchmarks.results_io
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402

RESULTS = ROOT / "docs" / "results"
ANALYSES = Path(__file__).resolve().parents[1] / "benchmarks" / "analysis"  # the dated hand-written parts

#: page -> (the script that writes it, the pages whose generated part its analysis may quote)
PAGES = {
    "maze_lowdim": ("maze_lowdim_table", ("maze_lowdim",)),
    "maze_reference": ("maze_reference", ("maze_reference",)),
    "itch_hopper": ("state_domains", ("itch_hopper", "itch_heldout", "itch_budget")),
    "itch_heldout": ("state_domains", ("itch_heldout", "itch_hopper", "itch_ceiling", "itch_budget_heldout")),
    "itch_hopper_2026-12-14": ("state_domains", ("itch_hopper_2026-12-14", "itch_budget")),
    "itch_budget": ("itch_budget", ("itch_budget", "itch_hopper", "itch_hopper_2026-12-14")),
    "itch_budget_heldout": ("itch_budget", ("itch_budget_heldout", "itch_heldout")),
    "itch_ceiling": ("itch_ceiling", ("itch_ceiling",)),
    "itch_exploration": ("itch_exploration", ("itch_exploration", "itch_ceiling", "itch_hopper", "itch_heldout")),
    "pendulum_preferences": ("pendulum_preferences", ("pendulum_preferences",)),
    "maze_labelers": ("maze_labelers", ("maze_labelers",)),
    "maze_labelers_2026-12-17": ("maze_labelers", ("maze_labelers_2026-12-17",)),
    "maze_labelers_2026-12-23": ("maze_labelers", ("maze_labelers_2026-12-23",)),
    "maze_labelers_2026-12-24": ("maze_labelers", ("maze_labelers_2026-12-24",)),
    "maze_labelers_2026-12-25": ("maze_labelers", ("maze_labelers_2026-12-25",)),
    "many_users": ("many_users", ("many_users",)),
    "many_users_2026-12-17": ("many_users", ("many_users_2026-12-17",)),
    "many_users_2026-12-24": ("many_users", ("many_users_2026-12-24",)),
    "video_model_quality": ("video_model_quality", ("video_model_quality",)),
    "maze_image": ("maze_image_table", ("maze_image", "video_model_quality")),
    "maze_refits": ("refit_diagnostics", ("maze_refits", "maze_lowdim")),
    "maze_loop_draws": ("loop_draws", ("maze_loop_draws", "maze_lowdim", "maze_refits")),
    "maze_eval_planner": ("eval_planner", ("maze_eval_planner", "maze_loop_draws")),
    "maze_reward_refits": ("reward_refits", ("maze_reward_refits", "maze_loop_draws")),
    "maze_eval_planner_no_bootstrap": ("eval_planner", ("maze_eval_planner_no_bootstrap", "maze_eval_planner",
                                                        "maze_loop_draws")),
    "maze_eval_planner_round4": ("eval_planner", ("maze_eval_planner_round4",)),
    "maze_eval_planner_round5": ("eval_planner", ("maze_eval_planner_round5",)),
    "maze_query_coverage": ("query_coverage", ("maze_query_coverage", "maze_eval_planner_round4")),
    "maze_query_coverage_model_starts": ("query_coverage", ("maze_query_coverage_model_starts", "maze_query_coverage",
                                                             "maze_loop_draws")),
}

#: Figures an analysis may state that its pages do not show, each with why.
WHITELIST = {
    "maze_lowdim": set(),
    "maze_reference": set(),
    "itch_hopper": {"0.9", "0.8"},  # the goals for the itch score and the Hopper backflip rate
    "itch_hopper_2026-12-14": {"0.9", "0.8"},
    "itch_heldout": {"0.9", "0.8"},  # the goals for the Hopper oracle and MoP-RL
    "itch_budget": set(),
    "itch_budget_heldout": {"0.7", "0.8"},  # the goals for ours and the oracle
    "itch_ceiling": set(),
    "itch_exploration": {"0.8"},  # the goal for the oracle's share of the ceiling's gain
    "pendulum_preferences": set(),
    "maze_labelers": set(),
    "maze_labelers_2026-12-17": set(),
    "maze_labelers_2026-12-23": set(),
    "maze_labelers_2026-12-24": set(),
    "maze_labelers_2026-12-25": set(),
    "many_users": set(),
    "many_users_2026-12-17": set(),
    "many_users_2026-12-24": set(),
    "video_model_quality": set(),
    "maze_image": set(),
    "maze_refits": set(),
    "maze_loop_draws": set(),
    "maze_eval_planner": {"6.25"},  # the adoption rule's tolerance, one rollout in 16 (benchmarks/plans/)
    "maze_reward_refits": set(),
    "maze_eval_planner_no_bootstrap": {"6.25"},  # the adoption rule's tolerance (benchmarks/plans/)
    "maze_eval_planner_round4": {"16"},  # "one rollout in 16": the rule's tolerance in words
    "maze_eval_planner_round5": set(),
    "maze_query_coverage": set(),
    "maze_query_coverage_model_starts": set(),
}

NUMBER = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?")


@pytest.fixture
def scripts(load_benchmark):
    return {page: load_benchmark(script) for page, (script, _) in PAGES.items()}


def generated(scripts, page: str) -> str:
    """The page as its script renders it from the committed JSON, without the hand-written analysis."""
    return scripts[page].render(json.loads((RESULTS / f"{page}.json").read_text()), None)


def analysis(page: str) -> str | None:
    path = ANALYSES / f"{page}.md"
    return path.read_text() if path.exists() else None


def figures(text: str) -> set[str]:
    """The numbers in markdown prose: not in code spans or link targets, not in dated headings."""
    text = re.sub(r"`[^`]*`", " ", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    text = "\n".join(line for line in text.splitlines() if not re.match(r"#+ .*\(\d{4}-\d{2}-\d{2}\)\s*$", line))
    return {m.group(0).rstrip(",") for m in NUMBER.finditer(text)}


def test_every_results_page_has_its_json_and_script():
    pages = {p.stem for p in RESULTS.glob("*.md")}
    assert pages == set(PAGES)
    for page in pages:
        assert (RESULTS / f"{page}.json").exists()
    for a in ANALYSES.glob("*.md"):
        assert a.stem in PAGES


@pytest.mark.parametrize("page", sorted(PAGES))
def test_page_is_what_its_script_writes_from_the_committed_json(scripts, page):
    record = json.loads((RESULTS / f"{page}.json").read_text())
    assert (RESULTS / f"{page}.md").read_text() == scripts[page].render(record, analysis(page))


@pytest.mark.parametrize("page", sorted(PAGES))
def test_analysis_figures_are_on_the_generated_pages(scripts, page):
    text = analysis(page)
    if text is None:
        pytest.skip("no analysis")
    assert re.match(r"## Analysis \(\d{4}-\d{2}-\d{2}\)\n", text), "the analysis starts with a dated heading"
    shown = set().union(*(figures(generated(scripts, p)) for p in PAGES[page][1]))
    missing = figures(text) - shown - WHITELIST[page]
    assert not missing, f"figures in benchmarks/analysis/{page}.md that no generated page shows: {sorted(missing)}"


def test_figures_ignore_code_links_and_dates():
    assert figures("## Analysis (2026-12-13)\n`x=3` [a](b2.md) 81.3 / 0.0 and 30,540.") == {"81.3", "0.0", "30,540"}


def test_maze_page_shows_the_split_and_every_table_one_row(scripts):
    table = json.loads((RESULTS / "maze_lowdim.json").read_text())
    page = (RESULTS / "maze_lowdim.md").read_text()
    assert "## Held-out seeds (frozen config)" in page and "## Tuning seeds (not held out)" in page
    assert table["split"]["heldout"] == {**table["split"]["heldout"], "seeds": [100, 101, 102, 103, 104],
                                         "eval_seed": 20000}
    for method in ("MoP-RL (w/o demos)", "MoP-RL (w/ 2 demos)", "PEBBLE"):
        tuning = table["rows"][method]["tuning"]
        assert tuning["label"] == "tuning seeds 0, 1, 2, eval.seed 10000, not held out"
        assert f"- **{method}** (tuning seeds 0, 1, 2, eval.seed 10000, not held out)" in page


# ------------------------------------------------------------------------------------------- statistics


def test_bootstrap_interval_is_deterministic_and_holds_the_mean():
    for values in ([1.0, 0.9375, 0.875], [0.0, 0.0, 1.0], [0.5, 0.5], [0.8125, 0.875, 0.0, 0.25, 1.0]):
        a, b = rio.summarize(values), rio.summarize(values)
        assert a == b
        assert a["ci95"][0] <= a["mean"] <= a["ci95"][1]
        assert a["std"] == pytest.approx((sum((v - a["mean"]) ** 2 for v in values) / (len(values) - 1)) ** 0.5)
    assert rio.summarize([0.5]) == {"n": 1, "mean": 0.5, "std": None, "ci95": None}
    assert rio.summarize([1.0, 0.0], seed=1) != rio.summarize([1.0, 0.0, 1.0], seed=1)
    narrow, wide = rio.summarize([0.5, 0.5, 0.5]), rio.summarize([0.0, 1.0, 1.0])
    assert rio.within_noise(narrow, wide) is True  # 0.167 apart, the wide interval's half-width is 0.5
    assert rio.within_noise(rio.summarize([0.0, 0.0, 0.0]), rio.summarize([1.0, 1.0, 0.9])) is False
    assert rio.within_noise(rio.summarize([1.0, 1.0, 1.0]), rio.summarize([1.0, 1.0, 1.0])) is True  # equal


# ------------------------------------------------------------------------------------------- the split


def test_split_check_refuses_the_wrong_eval_starts_and_mixed_splits():
    assert rio.check_split([0, 1, 2], 10000) == "tuning"
    assert rio.check_split([100, 104], 20000) == "heldout"
    assert rio.eval_seed_for(100) == 20000 and rio.eval_seed_for(2) == 10000
    with pytest.raises(rio.Refused, match=r"seed\(s\) \[100\] with eval.seed=10000: held-out seeds .* eval.seed=20000"):
        rio.check_split([100], 10000)
    with pytest.raises(rio.Refused, match="eval.seed=20000 is kept for the held-out seeds"):
        rio.check_split([0], 20000)
    with pytest.raises(rio.Refused, match="mix tuning and held-out seeds"):
        rio.check_split([2, 100])


# ------------------------------------------------------------------------------------------- attempts


def _results(run_dir: Path, seed: int, success: dict[int, float], *, eval_seed: int, episodes: int | None = None,
             config_hash: str | None = "abc123", pebble: bool = False) -> Path:
    """A small results.json as the recipes write it (test data for the readers)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    last = max(success)
    history = [{"episode": e, "eval/success_rate": s, "budget/env_steps": 30 * e + (6000 if pebble else 0),
                ("budget/queries" if pebble else "budget/queries_asked"): min(60, 4 * e)} for e, s in success.items()]
    res = {"seed": seed, "episodes": last if episodes is None else episodes, "env_steps_exploration": 30000,
           "wall_clock_s": 12.5, "history": history, "run_dir": str(run_dir), "num_labels": 60,
           "config": {"seed": seed, "eval": {"seed": eval_seed, "num_rollouts": 16},
                      "train": {"num_episodes": last, "max_queries": 60}, "feedback": {"max_queries": 60}}}
    if config_hash is not None:
        res["config_hash"] = config_hash
    (run_dir / "results.json").write_text(json.dumps(res))
    return run_dir


def test_provenance_is_dirty_for_changed_code_not_for_the_results_a_benchmark_writes(tmp_path, monkeypatch):
    import subprocess

    def git(*a):
        subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "moprl").mkdir()
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "benchmarks" / "analysis").mkdir(parents=True)
    (tmp_path / "moprl" / "a.py").write_text("x = 1\n")
    (tmp_path / "docs" / "results" / "t.json").write_text("{}\n")
    (tmp_path / "benchmarks" / "analysis" / "t.md").write_text("## Analysis\n")
    (tmp_path / "benchmarks" / "b.py").write_text("y = 1\n")
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    monkeypatch.setattr(rio, "ROOT", tmp_path)
    assert rio.provenance([])["dirty"] is False
    (tmp_path / "docs" / "results" / "t.json").write_text('{"rows": 1}\n')  # what a table script writes
    assert rio.provenance([])["dirty"] is False
    (tmp_path / "benchmarks" / "analysis" / "t.md").write_text("## Analysis\nprose\n")  # a page's analysis
    assert rio.provenance([])["dirty"] is False
    (tmp_path / "moprl" / "a.py").write_text("x = 2\n")
    (tmp_path / "benchmarks" / "b.py").write_text("y = 2\n")
    prov = rio.provenance([])
    assert prov["dirty"] is True and prov["dirty_paths"] == ["benchmarks/b.py", "moprl/a.py"]


def test_attempts_log_keeps_every_attempt_and_refuses_a_second_without_reattempt(tmp_path):
    heldout = {"frozen": None, "attempts": []}
    frozen = {"checkpoints": [18, 24, 30], "overrides": []}
    prov = rio.provenance(["benchmarks/maze_lowdim_table.py", "--seeds", "100"])
    assert prov["command"] == "python benchmarks/maze_lowdim_table.py --seeds 100"
    first = rio.begin_attempt(heldout, 100, tmp_path / "seed100", frozen, prov, reattempt=False)
    assert first["status"] == "running" and first["attempt"] == 1 and first["eval_seed"] == 20000
    rio.end_attempt(first, "failed", error="RuntimeError: boom")
    with pytest.raises(rio.Refused, match="held-out seed 100 has been run already .*attempt 1 failed.*--reattempt"):
        rio.begin_attempt(heldout, 100, tmp_path / "seed100-attempt2", frozen, prov, reattempt=False)
    with pytest.raises(rio.Refused, match="folder of an earlier attempt"):
        rio.begin_attempt(heldout, 100, tmp_path / "seed100", frozen, prov, reattempt=True)
    with pytest.raises(rio.Refused, match="frozen"):
        rio.begin_attempt(heldout, 101, tmp_path / "seed101", {**frozen, "overrides": ["planner.horizon=8"]}, prov,
                          reattempt=False)
    with pytest.raises(rio.Refused, match="not a held-out seed"):
        rio.begin_attempt(heldout, 1, tmp_path / "seed1", frozen, prov, reattempt=True)
    second = rio.begin_attempt(heldout, 100, rio.attempt_run_dir(tmp_path, 100, 2), frozen, prov, reattempt=True)
    assert second["attempt"] == 2 and second["run_dir"].endswith("seed100-attempt2")
    rio.end_attempt(second, "finished", result={"seed": 100, "success": {"18": 1.0}, "config_hash": "abc123"})
    third = rio.begin_attempt(heldout, 100, rio.attempt_run_dir(tmp_path, 100, 3), frozen, prov, reattempt=True)
    rio.end_attempt(third, "finished", result={"seed": 100, "success": {"18": 0.0}, "config_hash": "abc123"})
    assert [(a["attempt"], a["status"]) for a in heldout["attempts"]] == [(1, "failed"), (2, "finished"), (3, "finished")]
    assert rio.reported_attempts(heldout)[100]["attempt"] == 2  # the first finished one
    assert second["config_hash"] == "abc123" and second["wall_clock_s"] is not None


def test_collect_logs_a_dead_attempt_as_failed_without_a_wall_clock(tmp_path):
    import subprocess

    heldout = {"frozen": None, "attempts": []}
    frozen = {"checkpoints": [18], "overrides": []}
    rec = rio.begin_attempt(heldout, 100, tmp_path / "seed100", frozen, rio.provenance([]), reattempt=False)
    rio.refresh_attempt(rec, lambda res, d: res, [18])
    assert rec["status"] == "running"  # its process (this one) still runs
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    rec["pid"] = dead.pid  # killed before it wrote results.json
    rio.refresh_attempt(rec, lambda res, d: res, [18])
    assert rec["status"] == "failed" and "process ended" in rec["error"] and rec["result"] is None
    assert rec["wall_clock_s"] is None and rec["ended"] is None and rec["found"]


def test_a_folder_that_holds_an_unlogged_run_is_refused(tmp_path):
    rio.check_fresh(tmp_path / "seed100")  # absent: fine
    _results(tmp_path / "seed100", 100, {18: 1.0}, eval_seed=20000)
    with pytest.raises(rio.Refused, match="no attempt records"):
        rio.check_fresh(tmp_path / "seed100")


# ------------------------------------------------------------------------------------------- --collect


def test_collect_builds_tuning_and_heldout_rows_from_run_folders(load_benchmark, tmp_path):
    table_mod = load_benchmark("maze_lowdim_table")
    runs = tmp_path / "runs"
    dirs = [_results(runs / f"seed{s}", s, {18: v, 24: v, 30: 1.0}, eval_seed=10000, config_hash=None if s == 0 else "h1")
            for s, v in ((0, 0.75), (1, 1.0), (2, 0.875))]
    records = table_mod.collect_tuning(dirs, table_mod.run_record)
    assert [r["seed"] for r in records] == [0, 1, 2]
    assert records[0]["config_hash"] is None and records[1]["config_hash"] == "h1"  # older results lack it
    assert records[1]["success"] == {"18": 1.0, "24": 1.0, "30": 1.0} and records[1]["env_steps"]["18"] == 30540
    assert records[1]["queries"]["24"] == 60

    results_json = tmp_path / "maze_lowdim.json"
    table = table_mod.empty_table()
    row = table_mod.row_of(table, "MoP-RL (w/o demos)", "mop_rl")
    row["tuning"] = table_mod.tuning_set(records, [18, 24, 30], "python benchmarks/maze_lowdim_table.py --collect",
                                         "recipe defaults", rio.provenance([]), 12.5)
    results_json.write_text(json.dumps(table))

    frozen = {"script": "benchmarks/maze_lowdim_table.py", "checkpoints": [18, 24, 30], "overrides": []}
    held = runs / "heldout"
    _results(held / "seed100", 100, {18: 0.9375, 24: 1.0, 30: 1.0}, eval_seed=20000)
    _results(held / "seed101", 101, {18: 0.5}, eval_seed=20000, episodes=18)  # still running: 30 not reached
    table = table_mod.heldout_collect("MoP-RL (w/o demos)", "mop_rl", [100, 101], None, held, frozen, False,
                                      table_mod.run_record, results_json=results_json)
    attempts = table["rows"]["MoP-RL (w/o demos)"]["heldout"]["attempts"]
    assert [(a["seed"], a["status"], a["logged_by"]) for a in attempts] == [(100, "finished", "collect"),
                                                                              (101, "running", "collect")]
    assert attempts[0]["result"]["success"]["18"] == 0.9375 and attempts[0]["config_hash"] == "abc123"
    assert json.loads(results_json.read_text()) == table  # written back

    # collecting again refreshes the same attempts; a second folder for a seed needs --reattempt
    _results(held / "seed101", 101, {18: 0.5, 24: 0.5, 30: 0.75}, eval_seed=20000)
    table = table_mod.heldout_collect("MoP-RL (w/o demos)", "mop_rl", [100, 101], None, held, frozen, False,
                                      table_mod.run_record, results_json=results_json)
    attempts = table["rows"]["MoP-RL (w/o demos)"]["heldout"]["attempts"]
    assert [(a["seed"], a["status"]) for a in attempts] == [(100, "finished"), (101, "finished")]
    other = _results(tmp_path / "elsewhere" / "seed100", 100, {18: 0.0, 24: 0.0, 30: 0.0}, eval_seed=20000)
    with pytest.raises(rio.Refused, match="has been run already"):
        table_mod.heldout_collect("MoP-RL (w/o demos)", "mop_rl", [100], [other], held, frozen, False,
                                  table_mod.run_record, results_json=results_json)
    wrong = _results(tmp_path / "wrong" / "seed102", 102, {18: 1.0, 24: 1.0, 30: 1.0}, eval_seed=10000)
    with pytest.raises(rio.Refused, match="eval.seed=10000"):
        table_mod.heldout_collect("MoP-RL (w/o demos)", "mop_rl", [102], [wrong], held, frozen, False,
                                  table_mod.run_record, results_json=results_json)
    table = json.loads(results_json.read_text())
    assert len(table["rows"]["MoP-RL (w/o demos)"]["heldout"]["attempts"]) == 2  # the refused ones left no trace

    page = table_mod.render(table)
    held_part = page.split("## Held-out seeds (frozen config)")[1].split("## Tuning seeds")[0]
    assert "| MoP-RL (w/o demos) | 18 | 60 | 71.9 ± 30.9 % |" in held_part
    assert "| 100, 101 |" in held_part and "| MoP-RL (w/o demos) | 100 | 1 | finished | yes |" in held_part
    assert "| MoP-RL (w/o demos) | 18 | 60 | 87.5 ± 12.5 % | [75.0, 100.0] % | 75.0 / 100.0 / 87.5 |" in page
    assert "Table I rows with no finished held-out seed yet: MoP-RL (w/ 2 demos), PEBBLE." in page
    means, seeds = table_mod.split_means(table, "MoP-RL (w/o demos)", "heldout")
    assert seeds == [100, 101] and table_mod.final_line("MoP-RL (w/o demos)", means).startswith("success_18=0.719 ")


def test_pebble_collect_reads_its_own_counters(load_benchmark, tmp_path):
    pebble = load_benchmark("pebble_table")
    run = _results(tmp_path / "seed0", 0, {50: 0.0, 100: 0.5, 200: 1.0}, eval_seed=10000, pebble=True)
    rec = pebble.run_record(json.loads((run / "results.json").read_text()), run)
    assert rec["env_steps"] == {"50": 7500, "100": 9000, "200": 12000} and rec["queries"]["200"] == 60
    assert pebble.pebble_line("PEBBLE", {"50": 0.0, "100": 0.5}) == "pebble_success_50=0.000 pebble_success_100=0.500"


def _time_scalars(run_dir: Path, phases: dict[str, list[float]], frames: list[float]) -> None:
    """The recipe's ``time/<phase>_s`` and ``video/frames_decoded`` CSV scalars (torchrl's CSVLogger rows)."""
    base = run_dir / "logs" / "mop_rl__maze_image__seed0" / "scalars"
    for name, values in [*((f"time/{p}_s", v) for p, v in phases.items()), ("video/frames_decoded", frames)]:
        path = base / f"{name}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{i + 1},{v}\n" for i, v in enumerate(values)))


def test_the_table_ii_command_line_collects_both_rows_and_their_wall_clock_per_phase(load_benchmark, tmp_path,
                                                                                    capsys):
    import dataclasses

    image = load_benchmark("maze_image_table")
    results_json, page = tmp_path / "maze_image.json", tmp_path / "maze_image.md"
    spec = dataclasses.replace(image.SPEC, results_json=results_json,
                               write_page=lambda t: page.write_text(image.render(t)))
    for method, values, sub in ((image.NODEMOS, (0.25, 0.5), "nodemos"), (image.DEMOS, (0.75, 1.0), "demos")):
        dirs = []
        for seed, v in zip((0, 1), values, strict=True):
            d = _results(tmp_path / sub / f"seed{seed}", seed, {18: v}, eval_seed=10000)
            _time_scalars(d, {"collect": [3.0, 4.0], "update": [1.0], "eval": [20.0]}, [1000.0, 1000.0])
            dirs.append(str(d))
        image.table_main(spec, ["--collect", "--method", method, "--runs", *dirs])
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == "image_success_demos=0.875 image_success_nodemos=0.375 training_rollouts=18 queries=60 " \
                      "split=tuning"
    table = json.loads(results_json.read_text())
    run = table["rows"][image.DEMOS]["tuning"]["runs"][0]
    assert run["phase_s"] == {"collect": 7.0, "update": 1.0, "eval": 20.0} and run["frames_decoded_per_episode"] == 1000
    assert run["collect_s_per_step"] is None  # the test data has no training env steps
    text = page.read_text()
    assert text.startswith("# Maze-Image: Table II") and "Table II rows with no finished held-out seed yet" in text
    assert "| MoP-RL (w/ 10 demos) | 0 | – | – | 7 | – | – | 1 | 20 | – | – | 1,000 | reused |" in text
    assert "| MoP-RL (w/ 10 demos) | 800 | 68.8 % |" in text  # the paper's figure, from the file
    assert text == image.render(table)
    table["coverage"] = {"num_trajectories": 400, "seed": 0, "f_max": 0.6, "provenance": rio.provenance([]),
                         "rows": [{"action_repeat": 10, "trajectories_in_right_room": 0.1325,
                                   "trajectories_near_goal": 0.0075, "frames_right_room_lower_half": 0.0082}]}
    assert "| 10 | 13.3 % | 0.8 % | 0.8 % |" in image.render(table)  # --coverage's section


def test_the_final_line_reads_the_defaults_demo_row(load_benchmark, capsys):
    table_mod = load_benchmark("maze_lowdim_table")
    table = json.loads((ROOT / "docs" / "results" / "maze_lowdim.json").read_text())

    def demo_mean(method: str) -> float:
        runs = table_mod.split_runs(table, method, "heldout")
        return statistics.mean(r["success"]["10"] for r in runs)

    mapped = "MoP-RL (w/o demos, reward members on every label)"
    assert table_mod.DEMO_ROWS[mapped] != mapped.replace("w/o demos", "w/ 2 demos")
    table_mod.print_final(table, mapped, "heldout")
    line = capsys.readouterr().out
    assert f"demo_success_10={demo_mean(table_mod.DEMO_ROWS[mapped]):.3f} " in line
    assert f"demo_success_10={demo_mean(mapped.replace('w/o demos', 'w/ 2 demos')):.3f} " not in line
    # any other no-demo row: its name with "w/ 2 demos"
    table_mod.print_final(table, "MoP-RL (w/o demos, refits until episode 10)", "heldout")
    line = capsys.readouterr().out
    assert f"demo_success_10={demo_mean('MoP-RL (w/ 2 demos, refits until episode 10)'):.3f} " in line
