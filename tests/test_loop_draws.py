"""benchmarks/loop_draws.py: two loop draws of one seed run on one world, and the page's statistics from the JSON."""

from __future__ import annotations

import json
import math

import pytest
from test_mop_rl import TINY

SHORT = [o for o in TINY if not o.startswith(("train.num_episodes", "eval.every"))]


@pytest.fixture
def bench(load_benchmark, tmp_path, monkeypatch):
    b = load_benchmark("loop_draws")
    monkeypatch.setattr(b, "RESULTS_JSON", tmp_path / "draws.json")
    monkeypatch.setattr(b, "RESULTS_MD", tmp_path / "draws.md")
    monkeypatch.setattr(b, "ANALYSIS_MD", tmp_path / "none.md")
    monkeypatch.setattr(b, "CHECKPOINTS", (1, 2, 3))
    return b


def test_draws_of_one_seed_run_on_its_world_and_land_on_the_page(bench, tmp_path, capsys):
    overrides = [a for o in (*SHORT, f"worlds_dir={tmp_path / 'worlds'}") for a in ("--override", o)]
    bench.main(["--setting", "tiny", "--seeds", "0", "--draws", "0", "1", "--out", str(tmp_path / "runs"), *overrides])
    record = json.loads((tmp_path / "draws.json").read_text())
    runs = record["settings"]["tiny"]["runs"]
    assert [(r["seed"], r["loop_draw"]) for r in runs] == [(0, 0), (0, 1)]
    worlds = {json.loads((p / "results.json").read_text())["world"] for p in (tmp_path / "runs").rglob("seed0")}
    assert len(worlds) == 1  # both draws on the seed's one world
    assert "train.m_keep=3" in runs[0]["overrides"] and not any("loop_draw" in o for o in runs[1]["overrides"])
    page = (tmp_path / "draws.md").read_text()
    assert "### tiny" in page and "| 0 | " in page
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("setting='tiny' runs=2 seeds=1 success_3=")
    # registering a folder again replaces its seed and draw, it does not add a third run
    bench.main(["--setting", "tiny", "--runs", str(tmp_path / "runs" / "tiny" / "d1" / "seed0")])
    assert len(json.loads((tmp_path / "draws.json").read_text())["settings"]["tiny"]["runs"]) == 2
    with pytest.raises(SystemExit, match="different settings"):  # another setting's folder under this name
        bench.add_runs(json.loads((tmp_path / "draws.json").read_text()), "tiny",
                       [{**runs[0], "overrides": ["train.m_keep=5"]}])


def _run(seed, draw, s):
    return {"seed": seed, "loop_draw": draw, "success": {"1": s}, "overrides": [], "commit": "abc"}


def test_within_and_between_seed_spread_and_the_paired_comparison(bench):
    a = [_run(0, 0, 1.0), _run(0, 1, 0.5), _run(1, 0, 1.0), _run(1, 1, 1.0)]
    st = bench.setting_stats(a, 1)
    assert st["runs"] == 4 and st["perfect_runs"] == 3 and st["mean"] == pytest.approx(0.875)
    assert st["seed_means"] == {"0": 0.75, "1": 1.0}
    assert st["within_seed_std"] == pytest.approx(math.sqrt(0.125 / 2))  # pooled: (0.125 + 0) / (1 + 1)
    assert st["between_seed_std"] == pytest.approx(math.sqrt(2 * 0.125 ** 2))
    b = [_run(0, 0, 1.0), _run(0, 1, 1.0), _run(1, 0, 0.5), _run(1, 2, 0.0), _run(2, 0, 1.0)]
    p = bench.paired(a, b, 1)  # paired on (seed, draw): seed 1's draw 2 and seed 2 are not in both
    assert p["seeds"] == [0, 1] and p["pairs"] == 3 and p["diffs"] == pytest.approx([0.25, -0.5])
    assert (p["perfect"], p["perfect_reference"]) == (2, 2)  # the three pairs: B 1.0, 1.0, 0.5; A 1.0, 0.5, 1.0

    text = bench.render({"schema": 1, "settings": {"A": {"runs": a}, "B": {"runs": b}}}, "## Analysis (2026-12-24)")
    assert "| B | 1 | 0, 1 | 3 | 2 / 2 | 25.0 / -50.0 |" in text and text.rstrip().endswith("## Analysis (2026-12-24)")


def test_a_held_out_seed_is_refused(bench, tmp_path):
    with pytest.raises(SystemExit):
        bench.main(["--setting", "x", "--seeds", "100"])


def test_a_setting_registered_against_another_reference(bench):
    a, b, c = ([_run(0, 0, s)] for s in (0.0, 0.5, 1.0))
    record = {"schema": 1, "settings": {"A": {"runs": a}, "B": {"runs": b}}}
    with pytest.raises(SystemExit, match="not another registered setting"):
        bench.add_runs(record, "C", c, against="Z")
    bench.add_runs(record, "C", c, against="B")
    text = bench.render(record)
    assert "| C (against **B**) | 1 | 0 | 1 | 1 / 0 | 50.0 |" in text  # C - B, not C - A
    assert "| B | 1 | 0 | 1 | 0 / 0 | 50.0 |" in text  # B still against the first setting
