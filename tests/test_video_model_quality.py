"""benchmarks/video_model_quality.py: its summaries and page on a synthetic record, and a tiny end-to-end run.

The end-to-end runs use 32 x 32 frames, a few trajectories and a model of a few hundred weights: they check the
plumbing (uint8 data, the finder on every predicted frame, the seed split and the one-shot rule), not the figures.
"""

from __future__ import annotations

import json

import pytest
import torch

from moprl.models.latent import LatentVideoModel

TINY = ["--image-size", "32", "--train-trajectories", "4", "--test-trajectories", "3", "--epochs", "1",
        "--batch-size", "2", "--chunk-len", "6", "--channels", "4", "--belief-dim", "8", "--state-dim", "4",
        "--hidden-dim", "8", "--population", "8", "--decode-batch", "8"]


@pytest.fixture
def vq(load_benchmark):
    return load_benchmark("video_model_quality")


def fake_record(vq, seed: int, model_err: float, copy_err: float, found: float = 1.0) -> dict:
    """A per-seed record shaped as run_seed writes it (test data for the summaries)."""
    def pos(err):
        return {str(k): {"err": err * k, "err_px": err * k / 0.009375, "median": err * k, "err_found": err * k,
                         "found": found, "missing": round((1 - found) * 100), "n": 100} for k in range(1, 31)}

    st = vq.Settings()
    return {"seed": seed, "test_seed": vq.rio.eval_seed_for(seed) + seed, "run_dir": f"/tmp/seed{seed}",
            "settings": st._asdict(), "env_steps": {"train": 12000, "test": 3000},
            "fit": {"steps": 600, "loss_per_epoch": [900.0, 120.5]}, "metres_per_pixel": 0.009375,
            "position": {"model": pos(model_err), "model_sampled": pos(model_err * 1.5), "copy_last": pos(copy_err),
                         "true_frames": pos(0.001)},
            "pixel_rmse": {n: {str(k): 10.0 + k for k in range(1, 31)} for n in ("model", "model_sampled", "copy_last")},
            "costs": {"decode_ms_one_frame": 0.5, "decode_batch": 200, "decode_ms_per_frame_in_batch": 0.05,
                      "imagine_population": 200, "imagine_horizon": 20, "imagine_ms_sampled": 40.0,
                      "imagine_ms_mean": 35.0, "fit_s_per_step": 1.2},
            "phases_s": {"collect_train": 50.0, "collect_test": 12.0, "fit": 720.0, "evaluate": 8.0, "costs": 2.0,
                         "total": 792.0}}


def test_summaries_and_page_on_a_synthetic_record(vq):
    table = vq.empty_table()
    table["tuning"]["runs"] = [fake_record(vq, 0, 0.002, 0.02)]
    assert vq.reported(table)[0] == "tuning"
    heldout = table["heldout"]
    prov = vq.rio.provenance(["benchmarks/video_model_quality.py", "--seeds", "100"])
    for seed, (m, c) in zip((100, 101), ((0.001, 0.02), (0.003, 0.04)), strict=True):
        rec = vq.rio.begin_attempt(heldout, seed, f"/tmp/seed{seed}", {"settings": 1}, prov, reattempt=False)
        vq.rio.end_attempt(rec, "finished", result=fake_record(vq, seed, m, c, found=0.9))
    split, records = vq.reported(table)
    assert split == "heldout" and [r["seed"] for r in records] == [100, 101]
    line = vq.final_line(records, split)
    assert line.startswith("video_pos_err_1=0.0020 video_pos_err_10=0.0200 video_pos_err_30=0.0600 "
                           "copy_pos_err_1=0.0300 copy_pos_err_10=0.3000 copy_pos_err_30=0.9000 split=heldout")
    page = vq.render(table, "## Analysis (2026-12-17)\n\nhand text\n")
    held = page.split("## Held-out seeds (frozen settings)")[1].split("## Tuning seeds")[0]
    assert "| 10 | the video model (prior means) | 0.0200 ± 0.0141 | 0.0100 / 0.0300 | 2.13 ± 1.51 | 90.0 % ± 0.0 % |" in held
    assert "| 30 | copy the last seen frame | 0.9000 ± 0.4243 |" in held
    assert "| fit: s per training step | 1.200 ± 0.000 | 1.200 / 1.200 |" in held
    assert "| 101 | 1 | finished |" in held
    assert "### Seed 0, current settings (tuning seeds 0, eval.seed 10000, not held out)" in page
    assert page.endswith("hand text\n") and "| 1 | the true frames (the finder's own error) | 0.0010 |" in page


def test_tuning_summary_reads_the_runs_with_the_current_settings(vq):
    old = fake_record(vq, 0, 0.2, 0.01)
    old["settings"] = {k: v for k, v in old["settings"].items() if k not in vq.SETTINGS_BEFORE}  # made before them
    new = fake_record(vq, 0, 0.004, 0.01)
    table = vq.empty_table()
    table["tuning"]["runs"] = [old, new]
    split, records = vq.reported(table)
    assert split == "tuning" and records == [new]  # the plain-ELBO run is not averaged into the summary
    assert vq.changed_settings(old) == {"foreground_weight": 0.0}
    page = vq.render(table)
    assert "### Seed 0, with `foreground_weight=0.0` (tuning" in page
    table["tuning"]["runs"] = [old]
    assert vq.reported(table)[1] == [old]  # no run with the current settings: all of them


def test_predict_with_one_context_frame():
    # the open-loop evaluation filters a single frame: no action precedes it (an empty [N, 0, A] tensor)
    torch.manual_seed(0)
    model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
    frames = torch.randint(0, 256, (3, 6, 1, 16, 16), dtype=torch.uint8)
    assert model.predict(frames, torch.zeros(3, 5, 2), context=1).shape == (3, 5, 1, 16, 16)
    assert model.observe(frames[:, :1], torch.zeros(3, 0, 2)).shape == (3, 1, 12)


def test_tiny_run_end_to_end_and_the_one_shot_rule(vq, tmp_path, capsys):
    out, js, md = tmp_path / "runs", tmp_path / "vq.json", tmp_path / "vq.md"
    vq.main(["--seeds", "100", *TINY, "--out", str(out), "--json", str(js), "--page", str(md)])
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("video_pos_err_1=")
    table = json.loads(js.read_text())
    (attempt,) = table["heldout"]["attempts"]
    assert attempt["status"] == "finished" and attempt["run_dir"] == str(out / "seed100")
    rec = attempt["result"]
    assert rec["test_seed"] == 20100 and rec["env_steps"] == {"train": 120, "test": 90}
    for name in vq.PREDICTORS:
        for k in ("1", "10", "30"):
            p = rec["position"][name][k]
            assert p["n"] == 3 and 0.0 <= p["found"] <= 1.0 and p["missing"] == round(3 * (1 - p["found"]))
    assert rec["position"]["true_frames"]["1"]["err_px"] < 1.0  # the finder reads real frames within a pixel
    assert rec["position"]["copy_last"]["30"]["err"] > 0.0
    assert set(rec["costs"]) >= {"decode_ms_one_frame", "imagine_ms_sampled", "fit_s_per_step"}
    assert (out / "seed100" / "model.pt").exists() and md.read_text() == vq.render(table, vq.ANALYSIS_MD.read_text()
                                                                                   if vq.ANALYSIS_MD.exists() else None)
    with pytest.raises(vq.rio.Refused, match="held-out seed 100 has been run already"):
        vq.main(["--seeds", "100", *TINY, "--out", str(out), "--json", str(js), "--page", str(md)])
    assert len(json.loads(js.read_text())["heldout"]["attempts"]) == 1


def test_collect_keeps_frames_uint8(vq):
    from moprl.domains import make_domain

    maze = make_domain("maze_image", stepping="coarse", image_size=32, f_max=0.3)
    frames, actions, states, steps = vq.collect(maze, 2, seed=3)
    assert frames.dtype == torch.uint8 and frames.shape == (2, 31, 1, 32, 32) and steps == 60
    assert actions.shape == (2, 30, 2) and float(actions.abs().max()) <= 0.3 and states.shape == (2, 31, 2)
