"""The itch studies of #25: the task ceiling (scripted controller against CEM on the true simulator), the
exploration study (coverage, open-loop error, oracle), the model-based RND explorer, and the itch
headline normalised against the ceiling."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict

from moprl import keys
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")
TINY_PLANNER = ["--override", "planner.population=16", "--override", "planner.elites=4",
                "--override", "planner.iterations=2", "--override", "eval.num_rollouts=2"]


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def test_itch_ceiling_is_the_better_of_scripted_and_true_simulator_cem(tmp_path, load_benchmark):
    ceiling = load_benchmark("itch_ceiling")
    out = tmp_path / "itch_ceiling.json"
    ceiling.main(["--horizons", "2", "--out", str(out), *TINY_PLANNER, "--override", "domain.env.horizon=12"])
    rec = json.loads(out.read_text())["eval_seeds"]["10000"]
    m = rec["measured"]
    assert m["scripted"]["scratch_fraction"] > 0.3 and m["random"]["scratch_fraction"] == 0.0
    cem = m["sim_cem"]["2"]
    assert len(cem["per_start"]) == 2 and cem["return"] > m["random"]["return"] + 10.0  # it plans onto the itch
    assert m["ceiling"]["return"] == max(cem["return"], m["scripted"]["return"])
    assert out.with_suffix(".md").read_text() == ceiling.render(json.loads(out.read_text()))
    # the state-domains page takes this ceiling only for the same episode length and number of eval starts
    assert ceiling.ceiling_for(10000, 12, 2, path=out)["return"] == m["ceiling"]["return"]
    assert ceiling.ceiling_for(10000, 40, 2, path=out) is None and ceiling.ceiling_for(20000, 12, 2, path=out) is None
    with pytest.raises(SystemExit, match="eval-seed"):
        ceiling.main(["--eval-seed", "3", "--out", str(out)])


def test_itch_page_headline_is_against_the_task_ceiling(tmp_path, load_benchmark):
    sd = load_benchmark("state_domains")
    res = json.loads((ROOT / "docs" / "results" / "itch_hopper.json").read_text())
    it = res["itch"]
    it["ceiling"] = {"return": 350.0, "source": "scripted", "scripted": 350.0, "sim_cem": 340.0, "commit": None}
    it["task_normalized"] = (it["ours_mean"] - it["random_mean"]) / (350.0 - it["random_mean"])
    it["oracle_task_normalized"] = (it["oracle_mean"] - it["random_mean"]) / (350.0 - it["random_mean"])
    page = sd.render(res)
    assert "| ours / ceiling | oracle / ceiling |" in page
    assert f"**{it['task_normalized']:.3f}** | **{it['oracle_task_normalized']:.3f}** |" in page
    assert "the better of the scripted controller (350.00) and CEM with the true reward on the true simulator (340.00)" in page
    # Hopper rows kept from the committed run say so
    res["hopper"]["kept_from"] = {"date": "2026-12-14", "command": "python benchmarks/state_domains.py", "provenance": None}
    assert "Not rerun with the itch rows" in sd.render(res)


def test_itch_page_shows_a_lever_beside_its_rows_with_the_config_difference_read_from_its_runs(tmp_path, load_benchmark):
    sd = load_benchmark("state_domains")
    base, ov = {}, ["domain.env.horizon=40"]
    for seed in (0, 1):  # the page's rows
        cfg = sd.compose_cfg("itch", seed, tmp_path / "page" / f"itch_seed{seed}", ov)
        base[seed] = (cfg, None, {"ours": 10.0 * (seed + 1), "oracle": 100.0, "random": -8.0})
    lever = tmp_path / "lever"
    cfg0 = sd.compose_cfg("itch", 0, lever / "itch_seed0", [*ov, "dynamics.ensemble_size=2"])
    (lever / "itch_seed0").mkdir(parents=True)
    sd.write_cached(lever / "itch_seed0", cfg0, {"ours": 30.0, "oracle": 200.0, "random": -8.0})  # seed 1 unfinished
    rec = sd.lever_record("TS", lever, base)
    assert rec["difference"] == {"dynamics.ensemble_size": 2}
    assert [x["seed"] for x in rec["seeds"]] == [0] and rec["seeds_better"] == 1
    assert rec["default_ours_mean"] == 10.0 and rec["oracle_mean"] == 200.0
    res = json.loads((ROOT / "docs" / "results" / "itch_hopper.json").read_text())
    res["itch"]["levers"] = [rec]
    assert "| TS | `dynamics.ensemble_size=2` | 0 | 30.00 | 10.00 | 200.00 |" in sd.render(res)
    # a lever whose seeds disagree on what changed, or that has no finished seed, is refused
    cfg1 = sd.compose_cfg("itch", 1, lever / "itch_seed1", [*ov, "dynamics.ensemble_size=3"])
    (lever / "itch_seed1").mkdir()
    sd.write_cached(lever / "itch_seed1", cfg1, {"ours": 30.0, "oracle": 200.0, "random": -8.0})
    with pytest.raises(SystemExit, match="differs from the page's"):
        sd.lever_record("TS", lever, base)
    with pytest.raises(SystemExit, match="no finished itch run"):
        sd.lever_record("TS", tmp_path / "nothing", base)


def test_hopper_lever_is_compared_on_the_backflip_rate(tmp_path, load_benchmark):
    sd = load_benchmark("state_domains")
    base = {}
    for seed in (0, 1):
        cfg = sd.compose_cfg("hopper", seed, tmp_path / "page" / f"hopper_seed{seed}", [])
        base[seed] = (cfg, None, {"backflip_rate": 0.5, "oracle_rate": 0.5, "return": 300.0})
    lever = tmp_path / "lever"
    for seed, rate in ((0, 0.75), (1, 0.25)):
        cfg = sd.compose_cfg("hopper", seed, lever / f"hopper_seed{seed}", ["dynamics.ensemble_size=5"])
        (lever / f"hopper_seed{seed}").mkdir(parents=True)
        sd.write_cached(lever / f"hopper_seed{seed}", cfg, {"backflip_rate": rate, "oracle_rate": 1.0, "return": 1.0})
    rec = sd.lever_record("TS", lever, base, "hopper")
    assert rec["seeds_better"] == 1 and rec["backflip_rate_mean"] == 0.5 and rec["oracle_rate_mean"] == 1.0
    assert rec["difference"] == {"dynamics.ensemble_size": 5}
    res = json.loads((ROOT / "docs" / "results" / "itch_hopper.json").read_text())
    res["hopper"]["levers"] = [rec]
    assert "| TS | `dynamics.ensemble_size=5` | 0, 1 | 0.500 | 0.500 | 1.000 | 0.500 | 1 of 2 |" in sd.render(res)


def test_itch_page_refuses_mixed_splits_and_wrong_eval_starts_before_running(tmp_path, load_benchmark, monkeypatch):
    sd = load_benchmark("state_domains")
    from benchmarks import results_io as rio

    base = ["state_domains.py", "--keep-hopper", "--no-write", "--pebble-seeds", "--runs", str(tmp_path)]
    for extra, match in ((["--seeds", "0", "100"], "mix tuning and held-out"),
                         (["--seeds", "100", "--itch-override", "eval.seed=10000"], "eval.seed=20000 only"),
                         (["--seeds", "1", "--itch-override", "eval.seed=20000"], "kept for the held-out seeds")):
        monkeypatch.setattr("sys.argv", [*base, *extra])
        with pytest.raises(rio.Refused, match=match):
            sd.main()
    assert not any(tmp_path.iterdir())  # refused before any run folder was made
    # a held-out itch page beside the kept (tuning) Hopper rows says which rows are held out
    res = json.loads((ROOT / "docs" / "results" / "itch_hopper.json").read_text())
    res["itch"]["seeds"] = res["itch"]["seeds"][:5]
    for i, s in enumerate(res["itch"]["seeds"]):
        s["seed"] = 100 + i
    res["eval_seed"] = rio.HELDOUT_EVAL_SEED
    page = sd.render(res)
    assert "**Seeds: itch held-out, Hopper tuning.**" in page and "only the itch rows are held out" in page


def test_itch_demonstrator_is_the_reference_made_worse_but_far_better_than_random():
    from moprl.domains import make_domain
    from moprl.pretrain import NoisyDemonstrator, collect_demos

    itch = make_domain("itch", horizon=30)
    ref = itch.reference_policy()
    quiet = itch.demonstrator(noise_std=0.0, gain=1.0)
    obs = torch.tensor([[0.03, -0.02, 0.1, 0.0], [0.0, 0.0, 0.004, 1.0]])
    td = lambda: TensorDict({keys.OBS: obs.clone()}, [2])  # noqa: E731
    assert torch.equal(quiet(td())[keys.ACTION], ref(td())[keys.ACTION])  # no noise: the controller itself
    noisy = itch.demonstrator(noise_std=0.5, gain=0.5, generator=torch.Generator().manual_seed(0))
    act = noisy(td())[keys.ACTION]
    assert act.abs().max() <= 1.0 and not torch.equal(act, ref(td())[keys.ACTION])
    returns = {}
    from torchrl.envs.utils import RandomPolicy

    for name, policy in (("reference", ref), ("demo", noisy), ("random", RandomPolicy(itch.make_env().action_spec))):
        demos = collect_demos(lambda: itch.make_env(seed=0), policy, num_demos=4, seed=3)
        returns[name] = float(demos["next", "reward"].sum(-2).mean())
    assert returns["random"] + 20 < returns["demo"] < returns["reference"], returns
    with pytest.raises(ValueError, match="noise_std"):
        NoisyDemonstrator(ref, noise_std=-1.0)
    with pytest.raises(ValueError, match="low must be below high"):
        NoisyDemonstrator(ref, noise_std=0.1, low=1.0, high=-1.0)


def _itch_cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=["domain=itch", "domain.env.horizon=10", "dynamics.epochs=2",
                                            "dynamics.num_cells=16", "dynamics.depth=1", "threads=1",
                                            "progress=false", *overrides])


def test_model_rnd_config_is_checked_up_front():
    from moprl_recipes.checks import ConfigError

    with pytest.raises(ConfigError, match="random_trajectories must be below"):
        F.validate_mop_rl(_itch_cfg("exploration=model_rnd", "exploration.num_trajectories=5",
                                    "exploration.random_trajectories=5"))
    with pytest.raises(ConfigError, match="elites"):
        F.validate_mop_rl(_itch_cfg("exploration=model_rnd", "exploration.elites=1"))
    F.validate_mop_rl(_itch_cfg("exploration=model_rnd"))


def test_model_rnd_world_is_seeded_and_plans_after_its_random_trajectories(tmp_path):
    from moprl_recipes.worlds import build_world

    ov = ["exploration=model_rnd", "exploration.num_trajectories=6", "exploration.random_trajectories=2",
          "exploration.refit_every=2", "exploration.population=16", "exploration.elites=4",
          "exploration.iterations=2", "exploration.horizon=3", f"worlds_dir={tmp_path / 'a'}"]
    world, data = build_world(_itch_cfg(*ov))
    assert world.env_steps == 6 * 10 and len(data) == 60
    again, data2 = build_world(_itch_cfg(*ov[:-1], f"worlds_dir={tmp_path / 'b'}"))  # made afresh elsewhere
    assert torch.equal(data[:].get(keys.NEXT_OBS), data2[:].get(keys.NEXT_OBS))
    rand, data3 = build_world(_itch_cfg(*ov[:-1], "exploration.random_trajectories=5", f"worlds_dir={tmp_path / 'c'}"))
    # the first two trajectories are the same uniform draws; the planned ones differ from random ones
    assert torch.equal(data[:20].get(keys.ACTION), data3[:20].get(keys.ACTION))
    assert not torch.equal(data[20:40].get(keys.ACTION), data3[20:40].get(keys.ACTION))


def test_model_rnd_refuses_a_planner_on_other_parts():
    from moprl.envs import ItchScratchEnv
    from moprl.models import DynamicsModel, DynamicsTrainer, RNDBonus
    from moprl.pretrain.model_exploration import collect_model_rnd, novelty_planner

    dyn, other = DynamicsModel(4, 3, num_cells=8, depth=1), DynamicsModel(4, 3, num_cells=8, depth=1)
    rnd = RNDBonus(4, num_cells=8, depth=1, out_dim=4)
    env = ItchScratchEnv(horizon=4)
    planner = novelty_planner(other, rnd, env.action_spec, horizon=2, iterations=1, population=4, elites=2)
    with pytest.raises(ValueError, match="must plan on the dynamics"):
        collect_model_rnd(env, 3, dyn, DynamicsTrainer(dyn, epochs=1), rnd, planner, max_steps=4)
    with pytest.raises(ValueError, match="refit_every"):
        collect_model_rnd(env, 3, other, DynamicsTrainer(other, epochs=1), rnd, planner, max_steps=4, refit_every=0)


def test_itch_exploration_study_reports_coverage_error_and_oracle(tmp_path, load_benchmark):
    study = load_benchmark("itch_exploration")
    out = tmp_path / "itch_exploration.json"
    args = ["--setting", "tiny random", "--seeds", "0", "--worlds", str(tmp_path / "w"), "--out", str(out),
            "--test-episodes", "2", "--override", "exploration=random", "--override", "exploration.num_trajectories=4",
            "--override", "dynamics.epochs=2", "--override", "domain.env.horizon=12", *TINY_PLANNER]
    study.main(args)
    rec = json.loads(out.read_text())["settings"]["tiny random"]["runs"]["0"]
    assert rec["env_steps"] == 4 * 12 and rec["transitions"] == 48
    assert 0.0 <= rec["coverage"]["contact_fraction"] <= 1.0 and "tip_contact_fraction" in rec["coverage"]
    assert set(rec["open_loop"]) == {"pos_cm_1", "force_n_1", "pos_cm_10", "force_n_10"}  # 40 > the 12-step episodes
    assert rec["open_loop"]["pos_cm_1"] > 0.0 and isinstance(rec["oracle"]["return"], float)
    assert out.with_suffix(".md").read_text() == study.render(json.loads(out.read_text()))
    with pytest.raises(SystemExit, match="was run with"):
        study.main([a if a != "exploration.num_trajectories=4" else "exploration.num_trajectories=5" for a in args])
    with pytest.raises(SystemExit, match="tuning seeds only"):
        study.main(["--setting", "x", "--seeds", "100", "--out", str(out)])


def test_held_out_itch_seeds_run_once_and_every_attempt_is_logged(tmp_path, load_benchmark):
    # benchmarks/state_domains.py on held-out seeds: each run is a logged attempt; a second run of a seed
    # is refused unless --reattempt (then into its own folder); a failure stays logged; --reuse reports the
    # first finished attempt; a folder made before the log existed is registered from the folder
    from omegaconf import OmegaConf

    from benchmarks import results_io as rio
    from benchmarks import state_domains_runs as SR
    from benchmarks.state_domains_page import attempt_lines

    sd = load_benchmark("state_domains")
    runs, frozen = tmp_path / "runs", {"overrides": ["eval.seed=20000"]}
    make_cfg = lambda seed, d: OmegaConf.create({"seed": seed, "run_dir": str(d), "eval": {"seed": 20000}})  # noqa: E731
    calls = []

    def compute(cfg, run_dir, seed):
        calls.append(Path(run_dir).name)
        Path(run_dir).mkdir(parents=True)
        if len(calls) == 3:
            raise RuntimeError("killed")
        (Path(run_dir) / "results.json").write_text(json.dumps({"config_hash": f"h{len(calls)}", "seed": seed}))
        return {"seed": seed, "ours": float(len(calls))}

    go = lambda reuse=False, reattempt=False: sd.run_seeds(  # noqa: E731
        [100], runs, "itch_seed", make_cfg, compute, reuse, str, frozen, reattempt)
    assert go()[100][2]["ours"] == 1.0 and calls == ["itch_seed100"]
    with pytest.raises(rio.Refused, match="has been run already"):
        go()
    assert go(reuse=True)[100][2]["ours"] == 1.0 and len(calls) == 1  # the finished attempt, not a rerun
    assert go(reattempt=True)[100][1].name == "itch_seed100-attempt2"
    with pytest.raises(RuntimeError, match="killed"):
        go(reattempt=True)
    log = SR.read_log(runs)["itch_seed"]
    assert [(a["attempt"], a["status"]) for a in log["attempts"]] == [(1, "finished"), (2, "finished"), (3, "failed")]
    assert log["attempts"][2]["error"] == "RuntimeError: killed" and log["attempts"][0]["config_hash"] == "h1"
    assert go(reuse=True)[100][2]["ours"] == 1.0  # still the first finished attempt
    with pytest.raises(rio.Refused, match="frozen"):
        sd.run_seeds([100], runs, "itch_seed", make_cfg, compute, False, str, {"overrides": []}, True)
    table = SR.attempts_table({"page": runs})
    assert [(a["attempt"], a["reported"]) for a in table] == [(1, True), (2, False), (3, False)]
    assert "| page | itch | 100 | 2 | finished | no |" in "\n".join(attempt_lines(table))
    # a finished folder from before the log: registered as attempt 1 by --reuse, not rerun
    old = tmp_path / "old"
    (old / "itch_seed101").mkdir(parents=True)
    (old / "itch_seed101" / "results.json").write_text(json.dumps({"config_hash": "old", "seed": 101}))
    sd.write_cached(old / "itch_seed101", make_cfg(101, old / "itch_seed101"), {"seed": 101, "ours": 7.0})
    before = len(calls)
    out = sd.run_seeds([101], old, "itch_seed", make_cfg, compute, True, str, frozen)
    assert out[101][2]["ours"] == 7.0 and len(calls) == before
    (rec,) = SR.read_log(old)["itch_seed"]["attempts"]
    assert rec["logged_by"] == "collect" and rec["status"] == "finished" and rec["config_hash"] == "old"


def test_itch_defaults_are_the_config_its_held_out_row_adopted(load_benchmark):
    # the lever the tuning rule adopted is the itch domain's default now: its config difference from the
    # frozen rows (read from its held-out runs) is what `domain=itch` composes
    sd = load_benchmark("state_domains")
    res = json.loads((ROOT / "docs" / "results" / "itch_heldout.json").read_text())
    (adopted,) = [lv for lv in res["itch"]["levers"] if lv["name"].endswith("(adopted)")]
    cfg = sd.compose_cfg("itch", 100, ROOT / "runs" / "unused", [])
    assert adopted["difference"] and all(
        OmegaConf.select(cfg, k) == v for k, v in adopted["difference"].items()), adopted["difference"]
