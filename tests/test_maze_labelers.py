"""The imperfect-labelers benchmark (benchmarks/maze_labelers.py): its calibration, and tiny runs of its teachers.

The runs are the recipe at a tiny budget on tuning seed 0, into a results file under tmp_path.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_mop_rl import TINY

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the benchmarks are scripts that import their shared modules as benchmarks.*
    sys.path.insert(0, str(ROOT))
from benchmarks import maze_labelers as ml  # noqa: E402
from benchmarks import results_io as rio  # noqa: E402

#: the recipe's tiny settings; the benchmark sets the episodes and the evaluations from its checkpoints
SMALL = [o for o in TINY if not o.startswith(("train.num_episodes=", "eval.every="))]
CHECKPOINTS = [2, 3]


def _analysis() -> str | None:
    return ml.ANALYSIS_MD.read_text() if ml.ANALYSIS_MD.exists() else None


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The perfect and the mistake teacher on seed 0 (one world), then the calibration from the perfect run."""
    d = tmp_path_factory.mktemp("labelers")
    over = [*SMALL, f"worlds_dir={d / 'worlds'}"]
    paths = {"json": d / "maze_labelers.json", "md": d / "maze_labelers.md", "out": d / "out", "over": over}
    ml.run_teachers(["perfect", "mistake"], [0], CHECKPOINTS, over, paths["out"], paths["json"], paths["md"])
    return paths


def _config(run_dir: Path) -> dict:
    return yaml.safe_load((run_dir / "config.yaml").read_text())


def test_calibration_solves_for_the_agreement_and_the_skipped_share():
    diffs = np.abs(np.random.default_rng(0).normal(0.0, 0.3, size=500))
    beta = ml.solve_beta(diffs)
    assert ml.agreement(beta, diffs) == pytest.approx(0.8, abs=1e-6)
    assert ml.agreement(2 * beta, diffs) > 0.85 and ml.agreement(beta / 2, diffs) < 0.75  # it is the crossing
    t = ml.skip_threshold(diffs)
    assert ml.skipped_fraction(t, diffs) == pytest.approx(0.1, abs=0.005)
    with pytest.raises(ValueError, match="out of reach"):  # half the pairs are exact ties: at most 75 % agreement
        ml.solve_beta(np.r_[np.zeros(50), np.ones(50)])


def test_boltzmann_and_skip_are_refused_before_calibration(tmp_path):
    with pytest.raises(rio.Refused, match="needs the calibration first: .*--calibrate RUN_DIR"):
        ml.run_teachers(["boltzmann"], [0], CHECKPOINTS, SMALL, tmp_path / "out", tmp_path / "r.json", None)
    with pytest.raises(rio.Refused, match="needs the calibration first"):
        ml.main(["--teachers", "skip", "--seeds", "0", "--json", str(tmp_path / "r.json"),
                 "--page", str(tmp_path / "r.md"), "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()
    with pytest.raises(rio.Refused, match="the labeler is what the teachers change"):
        ml.run_teachers(["perfect"], [0], CHECKPOINTS, ["labeler.beta=3"], tmp_path / "out", tmp_path / "r.json", None)


def test_each_teacher_runs_with_its_override(runs):
    perfect, mistake = (_config(runs["out"] / t / "seed0")["labeler"] for t in ("perfect", "mistake"))
    assert mistake["eps_mistake"] == 0.1 and perfect["eps_mistake"] == 0.0
    assert {k: v for k, v in mistake.items() if k != "eps_mistake"} == {k: v for k, v in perfect.items()
                                                                       if k != "eps_mistake"}
    table = json.loads(runs["json"].read_text())
    for t in ("perfect", "mistake"):
        run = table["rows"][t]["tuning"]["runs"][0]
        assert run["seed"] == 0 and set(run["success"]) == {"2", "3"} and run["labels"]["3"] == run["queries"]["3"]
    lines = ml.final_lines(table, "tuning", ml.TEACHERS)
    assert lines[0].startswith("perfect_success_2=") and lines[1].startswith("noisy_mistake_success_2=")


def test_calibration_from_a_run_folder_and_a_skip_teacher_that_skips(runs, capsys):
    perfect = runs["out"] / "perfect" / "seed0"
    ml.main(["--calibrate", str(perfect), "--json", str(runs["json"]), "--page", str(runs["md"])])
    beta, threshold = (float(x.split("=")[1]) for x in capsys.readouterr().out.split()[:2])
    cal = json.loads(runs["json"].read_text())["calibration"]
    diffs = ml.pair_differences(perfect)
    assert cal["num_pairs"] == len(diffs) == 5 and (cal["beta"], cal["threshold"]) == (beta, threshold)
    assert cal["agreement"] == pytest.approx(0.8, abs=1e-4) and cal["run_dir"] == str(perfect.absolute())
    assert ml.teacher_overrides("boltzmann", cal) == [f"labeler.beta={beta}"]
    # a threshold at the median |ΔR| of these pairs: the skip teacher leaves some of its queries unanswered
    with rio.locked_json(runs["json"]) as table:
        table["calibration"]["threshold"] = float(np.median(diffs))
    table = ml.run_teachers(["skip"], [0], CHECKPOINTS, runs["over"], runs["out"], runs["json"], runs["md"])
    skip = _config(runs["out"] / "skip" / "seed0")["labeler"]
    assert skip["mode"] == "skip" and skip["threshold"] == pytest.approx(float(np.median(diffs)))
    run = table["rows"]["skip"]["tuning"]["runs"][0]
    assert run["labels"]["3"] < run["queries"]["3"] and run["skipped_fraction"]["3"] > 0
    assert set(table["rows"]) == {"perfect", "mistake", "skip"}  # the earlier teachers' runs are kept


def test_render_reproduces_the_page_from_the_json_alone(runs, tmp_path):
    table = json.loads(runs["json"].read_text())
    assert runs["md"].read_text() == ml.render(table, _analysis())  # as every run and calibration wrote it
    page = tmp_path / "page.md"
    ml.main(["--render", "--seeds", "0", "--json", str(runs["json"]), "--page", str(page)])
    assert page.read_text() == runs["md"].read_text()
    assert "| perfect | 3 |" in page.read_text() and "| mistake | 3 |" in page.read_text()
