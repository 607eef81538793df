"""CEMPlanner's iCEM options: coloured noise, population decay, elite carry-over, best-so-far, the preset."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded

from moprl import keys
from moprl.envs.model_env import LearnedModelEnv
from moprl.planning import CEMPlanner
from moprl.planning.icem import coloured_noise, population_schedule
from moprl.preferences.query import QuerySelector
from moprl.testing import PointMassDynamics, QuadraticReward, make_toy_model_env

ROOT = Path(__file__).resolve().parents[1]
H = 8


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class _Spy(LearnedModelEnv):
    """Records every population the planner rolls out (actions and returns)."""

    def imagine(self, obs0, actions, generator=None):
        obs, reward, members = super().imagine(obs0, actions, generator)
        self.calls.append((actions.clone(), reward.sum(-1).clone()))
        return obs, reward, members


def _spy(goal=(1.0, -0.5), bound=1.0) -> _Spy:
    env = _Spy(PointMassDynamics(), QuadraticReward(goal=goal, num_members=2), Bounded(-bound, bound, shape=(2,)))
    env.calls = []
    return env


ICEM = dict(noise_beta=2.0, keep_elites=0.3, population_decay=1.5, min_population=12, return_best=True)


# ------------------------------------------------------------------------ default path unchanged


def test_default_options_give_todays_plans_and_random_stream():
    """Reference values computed with the planner before the iCEM options existed (same generator)."""
    env = make_toy_model_env(goal=(1.0, -0.5), num_members=3)
    p = CEMPlanner(env, 5, 3, 24, 6, warm_start=True, momentum=0.1, min_std=0.05, generator=_gen(7))
    td = TensorDict({keys.OBS: torch.tensor([[0.1, 0.2], [-0.3, 0.4]])}, [2])
    a1 = p(td.clone())[keys.ACTION]
    p.record_next_call(3)
    plan = p.plan(td.clone())
    ret = p.pop_candidates()[keys.MODEL_RETURN]
    ref_a1 = [[0.8470485210418701, -0.5740911364555359], [0.9042690992355347, -0.6301203966140747]]
    ref_plan0 = [0.9020773768424988, -0.8612391948699951, 0.8742982745170593, -0.6293178796768188]
    ref_ret0 = [-4.539343357086182, -6.921345233917236, -12.634650230407715, -4.181297302246094]
    torch.testing.assert_close(a1, torch.tensor(ref_a1), atol=1e-5, rtol=0)
    torch.testing.assert_close(plan.reshape(-1)[:4], torch.tensor(ref_plan0), atol=1e-5, rtol=0)
    torch.testing.assert_close(ret.reshape(-1)[:4], torch.tensor(ref_ret0), atol=1e-4, rtol=0)
    assert ret.shape == (2, 9)
    # the generator is where it was: the options drew nothing extra
    after = torch.rand(3, generator=p.generator)
    torch.testing.assert_close(after, torch.tensor([0.9031016826629639, 0.4786379337310791, 0.8664504885673523]))
    assert p.population_sizes == [(24, 6)] * 3 and p.model_steps == 2 * 2 * 24 * 5 * 3


# ------------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(noise_beta=-0.5), "noise_beta"),
        (dict(noise_beta=float("nan")), "noise_beta"),
        (dict(noise_beta="2"), "noise_beta"),
        (dict(keep_elites=1.5), "keep_elites"),
        (dict(keep_elites=-0.1), "keep_elites"),
        (dict(population_decay=0.9), "population_decay"),
        (dict(population_decay=float("inf")), "population_decay"),
        (dict(min_population=1), "min_population"),
        (dict(min_population=100), "min_population"),
        (dict(min_population=4.0), "min_population"),
        (dict(min_population=True), "min_population"),
        (dict(return_best=1), "return_best"),
    ],
)
def test_icem_option_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        CEMPlanner(make_toy_model_env(), 4, 2, 16, 4, **kw)


def test_coloured_noise_validation():
    with pytest.raises(ValueError, match="beta"):
        coloured_noise((3, 4), -1.0)
    with pytest.raises(ValueError, match="last"):
        coloured_noise((3, 0), 1.0)


# ------------------------------------------------------------------------ coloured noise


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0, 3.0])
def test_coloured_noise_spectrum_slope_is_minus_beta(beta):
    x = coloured_noise((4000, 64), beta, generator=_gen(1)).double()
    power = torch.fft.rfft(x, dim=-1).abs().pow(2).mean(0)[1:]  # drop f = 0
    f = torch.fft.rfftfreq(64, dtype=torch.float64)[1:]
    lf, lp = f.log(), power.log()
    slope = float(((lf - lf.mean()) * (lp - lp.mean())).sum() / ((lf - lf.mean()) ** 2).sum())
    assert slope == pytest.approx(-beta, abs=0.1)


@pytest.mark.parametrize("horizon", [1, 2, 5, 20, 30])
def test_coloured_noise_has_unit_variance_per_step_at_any_horizon(horizon):
    x = coloured_noise((20000, horizon), 2.5, generator=_gen(2))
    assert x.shape == (20000, horizon) and x.dtype == torch.float32
    assert x.var(0).sub(1).abs().max() < 0.05 and x.mean().abs() < 0.03
    if horizon >= 20:  # red noise: neighbouring steps correlate, unlike white noise
        assert (x[:, 1:] * x[:, :-1]).mean() > 0.7


def test_planner_noise_is_coloured_along_the_horizon_and_seeded():
    planner = CEMPlanner(make_toy_model_env(), 30, 2, 16, 4, noise_beta=2.0, generator=_gen(3))
    noise = planner._noise(2, 500, 30, 2, "cpu")
    assert noise.shape == (2, 500, 30, 2)
    lag1 = (noise[:, :, 1:] * noise[:, :, :-1]).mean()
    assert lag1 > 0.7
    assert (noise[..., 0] * noise[..., 1]).mean().abs() < 0.05  # action dims independent
    again = CEMPlanner(make_toy_model_env(), 30, 2, 16, 4, noise_beta=2.0, generator=_gen(3))
    torch.testing.assert_close(again._noise(2, 500, 30, 2, "cpu"), noise)


# ------------------------------------------------------------------------ populations


def test_population_schedule_decays_to_the_floor_with_a_fixed_elite_fraction():
    assert population_schedule(200, 20, 5) == [(200, 20)] * 5
    sizes = population_schedule(200, 20, 6, decay=2.0, min_population=16)
    assert [k for k, _ in sizes] == [200, 100, 50, 25, 16, 16]
    assert [e for _, e in sizes] == [20, 10, 5, 3, 2, 2]  # 10 %, at least 2
    assert population_schedule(10, 4, 3, decay=4.0) == [(10, 4), (8, 3), (8, 3)]  # floor: 2 * top_k
    assert population_schedule(10, 4, 3, decay=4.0, min_population=2) == [(10, 4), (3, 2), (2, 2)]  # 2.5 -> 3


def test_population_per_iteration_and_model_steps_count_the_real_samples():
    env = _spy()
    planner = CEMPlanner(env, H, 4, 48, 8, keep_elites=0.25, population_decay=2.0, min_population=10,
                         generator=_gen())
    assert planner.population_sizes == [(48, 8), (24, 4), (12, 2), (10, 2)]
    td = TensorDict({keys.OBS: torch.zeros(3, 2)}, [3])
    planner(td)
    # carried: max(1, round(0.25 * e)) of the previous iteration's e elites
    assert [c[0].shape[:2] for c in env.calls] == [(3, 48), (3, 24 + 2), (3, 12 + 1), (3, 10 + 1)]
    assert planner.model_steps == 3 * (48 + 26 + 13 + 11) * H
    env.calls.clear()
    planner(td)  # the previous step's last elite, shifted, joins the first iteration
    assert env.calls[0][0].shape[1] == 48 + 1
    planner.reset_warm_start()
    env.calls.clear()
    planner(td)
    assert env.calls[0][0].shape[1] == 48


def test_carried_elites_are_the_previous_best_and_the_shifted_last_plan():
    env = _spy()
    planner = CEMPlanner(env, H, 3, 40, 8, keep_elites=0.5, generator=_gen())
    td = TensorDict({keys.OBS: torch.zeros(2, 2)}, [2])
    planner(td)
    (a0, r0), (a1, _), (a2, r2) = env.calls
    best0 = a0.gather(1, r0.topk(4, dim=1).indices[..., None, None].expand(2, 4, H, 2))
    torch.testing.assert_close(a1[:, 40:], best0)  # the top 4 of 8 elites, best first
    last_best = a2.gather(1, r2.topk(4, dim=1).indices[..., None, None].expand(2, 4, H, 2))
    env.calls.clear()
    planner(td)
    shifted = env.calls[0][0][:, 40:]
    torch.testing.assert_close(shifted[:, :, :-1], last_best[:, :, 1:])
    assert (shifted[:, :, -1].abs() <= 1.0).all()  # the fresh last step is within bounds
    # another batch shape: nothing to carry
    env.calls.clear()
    planner(TensorDict({keys.OBS: torch.zeros(5, 2)}, [5]))
    assert env.calls[0][0].shape[1] == 40


# ------------------------------------------------------------------------ return_best


def test_return_best_executes_the_argmax_sequence_over_all_iterations():
    env = _spy(goal=(0.6, -0.4))
    planner = CEMPlanner(env, H, 4, 32, 4, return_best=True, **{"noise_beta": 1.0}, generator=_gen(5))
    td = TensorDict({keys.OBS: torch.randn(3, 2, generator=_gen(6))}, [3])
    plan = planner.plan(td)
    assert [a.shape[1] for a, _ in env.calls] == [32, 32, 32, 33]  # iCEM: the mean joins the last population
    actions = torch.cat([a for a, _ in env.calls], 1)
    returns = torch.cat([r for _, r in env.calls], 1)
    best = actions[torch.arange(3), returns.argmax(1)]
    torch.testing.assert_close(plan, best)
    _, r_plan, _ = env.imagine(td[keys.OBS], plan)
    torch.testing.assert_close(r_plan.sum(-1), returns.max(1).values)
    action = CEMPlanner(env, H, 4, 32, 4, return_best=True, noise_beta=1.0, generator=_gen(5))(td)[keys.ACTION]
    torch.testing.assert_close(action, best[:, 0])


# ------------------------------------------------------------------------ recording contract


def test_recording_follows_each_iterations_population_with_decay_and_carry_over():
    env = _spy()
    m_keep = 6
    planner = CEMPlanner(env, H, 4, 40, 8, keep_elites=0.5, population_decay=2.0, min_population=8,
                         generator=_gen(8))
    sizes = planner.population_sizes
    assert sizes == [(40, 8), (20, 4), (10, 2), (8, 2)]
    planner(TensorDict({keys.OBS: torch.zeros(2, 2)}, [2]))  # a first call, so the next one carries in
    env.calls.clear()
    planner.record_next_call(m_keep)
    planner(TensorDict({keys.OBS: torch.zeros(2, 2)}, [2]))
    cands = planner.pop_candidates()
    populations = [a.shape[1] for a, _ in env.calls]
    assert populations == [40 + 1, 20 + 4, 10 + 2, 8 + 1]
    expected = [min(m_keep, k - e) for k, (_, e) in zip(populations[:-1], sizes[:-1], strict=True)] + [sizes[-1][1]]
    assert expected == [6, 6, 6, 2]
    counts = torch.bincount(cands[keys.CEM_ITER][0], minlength=4).tolist()
    assert counts == expected
    assert torch.equal(cands[keys.IS_ELITE], cands[keys.CEM_ITER] == 3)
    for it, (acts, rets) in enumerate(env.calls):
        mine = cands[keys.CEM_ITER][0] == it
        for b in range(2):
            got = cands[keys.ACTION][b][mine].reshape(int(mine.sum()), -1)
            assert torch.unique(got, dim=0).shape[0] == got.shape[0]  # no duplicate within an iteration
            match = (got[:, None] == acts[b].reshape(acts.shape[1], -1)[None]).all(-1)
            assert bool(match.any(1).all())  # every item is one of the iteration's population
            rows = match.float().argmax(1)
            elite = torch.zeros(acts.shape[1], dtype=torch.bool)
            elite[rets[b].topk(sizes[it][1]).indices] = True
            assert bool((elite[rows] == (it == 3)).all())  # non-elites early, elites last
            torch.testing.assert_close(cands[keys.MODEL_RETURN][b][mine], rets[b][rows])


def test_an_iteration_with_few_non_elites_keeps_what_there_is():
    planner = CEMPlanner(make_toy_model_env(), H, 3, 12, 4, population_decay=3.0, min_population=3, generator=_gen())
    assert planner.population_sizes == [(12, 4), (4, 2), (3, 2)]
    planner.record_next_call(5)
    planner(TensorDict({keys.OBS: torch.zeros(2)}, []))
    counts = torch.bincount(planner.pop_candidates()[keys.CEM_ITER], minlength=3).tolist()
    assert counts == [5, 2, 2]  # 8 non-elites (5 kept), 2 non-elites (both), 2 elites (last)


def test_selector_never_pairs_a_trajectory_with_itself():
    """A carried elite can be recorded twice (e.g. by a stochastic model): its copies are one trajectory."""
    g = _gen(9)
    actions = torch.randn(4, H, 2, generator=g)
    rows = torch.tensor([0, 1, 2, 0, 3, 1, 0])  # rows 3, 5 and 6 repeat rows 0 and 1
    cands = TensorDict({
        keys.OBS: torch.randn(7, H, 2, generator=g),  # different states: still the same plan
        keys.ACTION: actions[rows],
        keys.START_ID: torch.zeros(7, dtype=torch.long),
    }, [7])
    for strategy, model in (("random", None), ("info_gain", QuadraticReward(goal=(1.0, 0.0), num_members=3))):
        for seed in range(5):
            sel = QuerySelector(model, strategy=strategy, pool_size=21, num_queries=10, generator=seed)
            pairs = sel.select(cands)
            assert pairs.batch_size == (6,)  # the 4 distinct plans make 6 pairs
            a, b = pairs[keys.ACTION][:, 0], pairs[keys.ACTION][:, 1]
            assert not (a == b).flatten(1).all(1).any()
    # without repeats the selector draws exactly as before (rows map to themselves)
    distinct = cands[torch.tensor([0, 1, 2, 4])]
    sel = QuerySelector(None, strategy="random", pool_size=6, num_queries=6, generator=0)
    assert torch.equal(sel.select(distinct)["candidate_index"],
                       QuerySelector(None, strategy="random", pool_size=6, num_queries=6, generator=0)
                       .draw_pool(distinct[keys.START_ID]))


def test_icem_fast_and_slow_paths_agree():
    class NoFast(LearnedModelEnv):
        imagine = None

    def make(cls):
        return cls(PointMassDynamics(), QuadraticReward(goal=(1.0, 0.0), num_members=2), Bounded(-1.0, 1.0, shape=(2,)))

    td = TensorDict({keys.OBS: torch.randn(3, 2, generator=_gen(5))}, [3])
    out = []
    for cls in (LearnedModelEnv, NoFast):
        p = CEMPlanner(make(cls), H, 3, 24, 6, **ICEM, generator=_gen())
        p(td.clone())
        p.record_next_call(3)
        out.append((p(td.clone())[keys.ACTION], p.pop_candidates()))
    torch.testing.assert_close(out[0][0], out[1][0])
    torch.testing.assert_close(out[0][1][keys.MODEL_RETURN], out[1][1][keys.MODEL_RETURN])


# ------------------------------------------------------------------------ the preset


def _preset():
    return OmegaConf.load(ROOT / "moprl_recipes" / "conf" / "planner" / "icem.yaml")


def test_preset_builds_through_the_factory_and_cem_stays_plain():
    from moprl_recipes.factories import make_planner

    env = make_toy_model_env()
    base = {"domain": {"episode_length": 30}}
    icem = make_planner(OmegaConf.create({**base, "planner": _preset()}), env, _gen())
    p = _preset()
    assert (icem.noise_beta, icem.keep_elites, icem.population_decay, icem.return_best) == (
        p.noise_beta, p.keep_elites, p.population_decay, p.return_best)
    assert icem.num_candidates == p.population and icem.population_sizes[0][0] == p.population
    cem_cfg = OmegaConf.load(ROOT / "moprl_recipes" / "conf" / "planner" / "cem.yaml")
    cem = make_planner(OmegaConf.create({**base, "planner": cem_cfg}), env, _gen())
    assert (cem.noise_beta, cem.keep_elites, cem.population_decay, cem.return_best) == (0.0, 0.0, 1.0, False)
    assert set(cem_cfg) <= set(p)  # the preset sets every CEM key


def test_planner_icem_composes_validates_and_builds():
    from hydra import compose, initialize_config_dir

    from moprl_recipes import factories as F

    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        cfg = compose("mop_rl", overrides=["planner=icem"])
    F.validate_mop_rl(cfg)
    planner = F.make_planner(cfg, make_toy_model_env(), _gen())
    assert planner.return_best and planner.keep_elites == cfg.planner.keep_elites
    assert planner.population_sizes[0] == (cfg.planner.population, cfg.planner.elites)


def test_preset_beats_random_actions_closed_loop_on_toy_env():
    p = _preset()
    env = make_toy_model_env(goal=(1.0, -0.5), dt=0.25, num_members=3)
    planner = CEMPlanner(env, 12, p.iterations, p.population, p.elites, warm_start=p.warm_start,
                         noise_beta=p.noise_beta, keep_elites=p.keep_elites, population_decay=p.population_decay,
                         min_population=p.min_population, return_best=p.return_best, generator=_gen())
    starts = torch.randn(8, 2, generator=_gen(3))
    goal = torch.tensor([1.0, -0.5])
    ro = env.rollout(12, policy=planner, tensordict=env.reset(TensorDict({keys.OBS: starts}, [8])), auto_reset=False)
    dist = (ro[keys.NEXT_OBS][:, -1] - goal).norm(dim=-1)
    ro_rand = env.rollout(12, tensordict=env.reset(TensorDict({keys.OBS: starts}, [8])), auto_reset=False)
    dist_rand = (ro_rand[keys.NEXT_OBS][:, -1] - goal).norm(dim=-1)
    assert (dist < 0.25).all(), dist
    assert dist.mean() < 0.25 * dist_rand.mean()


# ------------------------------------------------------------------------ generated docs sections


@pytest.mark.parametrize("script", ["planner_speed", "ensemble_speed", "main_job_time"])
def test_docs_sections_are_what_the_benchmark_writes_from_its_committed_json(load_benchmark, script):
    import json

    from benchmarks.doc_sections import section

    bench = load_benchmark(script)
    record = json.loads(bench.RESULTS.read_text())
    body = bench.render(record)
    assert body.strip()
    for page in bench.PAGES:
        assert section(page.read_text(), bench.SECTION) == body, f"{page}: rerun {script}.py --render"


def test_planner_speed_picks_the_cheapest_setting_within_quality_and_noise(load_benchmark):
    bench = load_benchmark("planner_speed")

    def row(name, kind, ms, quality, costs):
        return {"name": name, "kind": kind, "ms": ms, "quality": quality,
                "closed_loop": {"summary": bench.rio.summarize(costs)}}

    stock = row("stock", "stock", 1000.0, 1.0, [1.0, 1.2, 1.4, 1.1])
    rows = [stock, row("cem", "ours", 900.0, 1.0, [1.0, 1.2, 1.4, 1.1]),
            row("fast-but-worse", "ours", 100.0, 0.95, [1.0, 1.2, 1.4, 1.1]),
            row("fast-lost", "ours", 150.0, 1.01, [5.0, 6.0, 5.5, 6.5]),
            row("pick", "ours", 250.0, 0.995, [1.1, 1.3, 1.3, 1.2])]
    final = bench.choose(rows, with_closed_loop=True)
    assert final["ours"] == "pick" and final["speedup"] == pytest.approx(4.0)
    assert [r["qualifies"] for r in rows] == [False, True, False, False, True]
    assert bench.final_line(final) == "stock_ms=1000.0 ours_ms=250.0 speedup=4.00 quality_ratio=0.9950"


# ------------------------------------------------------------------------ plain CEM at t_keep


def test_recorded_calls_plan_as_plain_cem_and_the_others_as_icem():
    """With record_population, a recorded call rolls out the plain population every iteration (no carried
    elites, no mean added, white noise) and records the plain call's candidates; unrecorded calls are iCEM's."""
    env = _spy()
    p = CEMPlanner(env, H, 3, 24, 4, generator=_gen(), record_population=40, record_elites=6, **ICEM)
    td = TensorDict({keys.OBS: torch.tensor([[0.3, -0.2]])}, [1])
    p(td.clone())  # an iCEM call: decaying population, carried elites kept for the next call
    assert [a.shape[1] for a, _ in env.calls] == [24, 16 + 1, 12 + 1 + 1]
    env.calls.clear()
    p.record_next_call(3)
    p(td.clone())
    assert [a.shape[1] for a, _ in env.calls] == [40, 40, 40]
    cands = p.pop_candidates()
    assert cands.batch_size == torch.Size([1, 9])
    assert cands[keys.IS_ELITE][0].tolist() == [False] * 6 + [True] * 3
    first_pop = env.calls[0][0][0]  # [40, H, A]: none of it is a carried elite of the previous call
    assert p._prev_elites is None
    env.calls.clear()
    p(td.clone())  # the next iCEM call carries nothing from the plain call
    assert [a.shape[1] for a, _ in env.calls] == [24, 16 + 1, 12 + 1 + 1]
    assert first_pop.shape == (40, H, 2)
    # a recorded call matches a plain CEMPlanner's recorded call with the same generator state
    plain = CEMPlanner(_spy(), H, 3, 40, 6, generator=_gen(5))
    mixed = CEMPlanner(_spy(), H, 3, 24, 4, generator=_gen(5), record_population=40, record_elites=6, **ICEM)
    for q in (plain, mixed):
        q.record_next_call(3)
    a_plain, a_mixed = plain(td.clone())[keys.ACTION], mixed(td.clone())[keys.ACTION]
    torch.testing.assert_close(a_plain, a_mixed)
    torch.testing.assert_close(plain.pop_candidates()[keys.ACTION], mixed.pop_candidates()[keys.ACTION])


@pytest.mark.parametrize("kw, match", [
    (dict(record_population=40), "go together"),
    (dict(record_population=1, record_elites=1), "record_population"),
    (dict(record_population=10, record_elites=11), "record_elites"),
])
def test_record_population_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        CEMPlanner(make_toy_model_env(), H, 3, 24, 4, **kw)


def test_icem_preset_records_with_the_cem_presets_population():
    cem = OmegaConf.load(ROOT / "moprl_recipes" / "conf" / "planner" / "cem.yaml")
    p = _preset()
    assert (p.record_population, p.record_elites) == (cem.population, cem.elites)
