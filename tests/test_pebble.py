"""The PEBBLE baseline: state entropy, relabelling, query selection, ground-truth leak, recipe smoke run, config errors."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer

from moprl import keys
from moprl.baselines import (
    PEBBLE,
    RunningMeanStd,
    SACAgent,
    TanhRewardEnsemble,
    knn_state_entropy,
    predict_rewards,
    relabel_rewards,
    sample_segment_pairs,
    select_queries,
)
from moprl.envs import MazeEnv
from moprl.envs.ground_truth import maze_reward
from moprl.preferences import RewardTrainer, SyntheticLabeler
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")

TINY = [
    "unsup.num_episodes=4", "unsup.random_episodes=2",
    "train.num_episodes=4", "train.batch_size=16", "train.reset_updates=3",
    "sac.num_cells=16", "sac.depth=1", "reward.num_cells=16", "reward.depth=1", "reward.max_epochs=3", "reward.min_epochs=0",
    "feedback.queries_per_feed=3", "feedback.feed_every=2", "feedback.max_queries=5", "feedback.segment_len=6",
    "domain.env.horizon=6", "eval.episodes=[2]", "eval.num_rollouts=2",
    "logger=csv", "progress=false", "threads=1",
]


def _cfg(run_dir, *extra):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("pebble", overrides=[*TINY, f"run_dir={run_dir}", *extra])


def _run(cfg):
    from moprl_recipes.pebble.main import run

    return run(cfg)


# ------------------------------------------------------------ state entropy
def test_knn_entropy_is_higher_for_spread_out_states():
    g = torch.Generator().manual_seed(0)
    clustered = 0.01 * torch.randn(200, 2, generator=g)
    spread = 0.3 * (2 * torch.rand(200, 2, generator=g) - 1)
    ent_c = knn_state_entropy(clustered, clustered, k=5)
    ent_s = knn_state_entropy(spread, spread, k=5)
    assert ent_c.shape == (200,)
    assert ent_s.mean() > 5 * ent_c.mean()
    # one state moved far from a cluster gets the highest bonus
    mixed = torch.cat([clustered[:50], torch.tensor([[0.25, -0.25]])])
    assert int(knn_state_entropy(mixed, mixed).argmax()) == 50


def test_knn_entropy_matches_hand_computation():
    ref = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1.0, 0.0], [0.0, 2.0]])
    # from (0, 0): distances 0 (itself), 1, 2, 5 -> k=2 skipping itself is 2
    assert knn_state_entropy(ref[:1], ref, k=2).item() == pytest.approx(2.0)
    assert knn_state_entropy(ref[:1], ref, k=2, exclude_self=False).item() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="reference"):
        knn_state_entropy(ref[:1], ref[:2], k=2)


def test_running_std_matches_the_batch_statistics():
    x = torch.randn(1000, generator=torch.Generator().manual_seed(1)) * 3 + 2
    rms = RunningMeanStd(epsilon=1e-8)
    for chunk in x.split(100):
        rms.update(chunk)
    assert rms.mean == pytest.approx(float(x.mean()), abs=1e-4)
    assert rms.std == pytest.approx(float(x.std(correction=0)), rel=1e-4)


# ---------------------------------------------------------------- relabelling
def _buffer_with_rewards(n=50):
    g = torch.Generator().manual_seed(0)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(TensorDict({
        keys.OBS: torch.rand(n, 2, generator=g),
        keys.ACTION: torch.rand(n, 2, generator=g),
        keys.NEXT: {keys.OBS: torch.rand(n, 2, generator=g), keys.REWARD_HAT: torch.zeros(n, 1),
                    keys.REWARD: torch.full((n, 1), float("nan"))},  # a poisoned env reward
    }, [n]))
    return rb


def test_relabel_changes_buffer_rewards_and_never_reads_the_env_reward():
    torch.manual_seed(0)
    rb = _buffer_with_rewards()
    reward = TanhRewardEnsemble(2, action_dim=2, num_cells=16, depth=2)
    assert relabel_rewards(rb, reward) == 50
    assert len(rb) == 50  # length and cursor untouched
    data = rb[:].clone()
    new = data.get((keys.NEXT, keys.REWARD_HAT))
    assert torch.isfinite(new).all() and (new != 0).all()  # the NaN env reward was never read
    expected = reward.members(data.get(keys.NEXT_OBS), data.get(keys.ACTION)).mean(-1, keepdim=True)
    torch.testing.assert_close(new, expected)
    # a changed reward model changes the stored rewards
    with torch.no_grad():
        for p in reward.parameters():
            p.mul_(-1.0)
    relabel_rewards(rb, reward)
    assert not torch.allclose(rb[:].get((keys.NEXT, keys.REWARD_HAT)), new)
    torch.testing.assert_close(rb[:].get(keys.NEXT_OBS), data.get(keys.NEXT_OBS))


def test_tanh_reward_is_bounded():
    r = TanhRewardEnsemble(2, num_cells=8, depth=1)
    out = predict_rewards(r, TensorDict({keys.NEXT_OBS: 1e3 * torch.randn(10, 2)}, [10]))
    assert out.shape == (10, 1) and (out.abs() <= 1).all()


# -------------------------------------------------------------------- queries
class _Members(TanhRewardEnsemble):
    """Members reward the first coordinate with weights (1, 1, -1): pairs differing in it are disputed."""

    def members(self, obs, action=None):
        return obs[..., :1] * torch.tensor([1.0, 1.0, -1.0])


def test_disagreement_and_entropy_pick_the_disputed_pairs():
    obs = torch.zeros(6, 2, 4, 2)
    obs[2, 0, :, 0] = 1.0  # pair 2: members disagree strongly
    obs[4, 1, :, 0] = 0.5  # pair 4: less so
    pairs = TensorDict({keys.OBS: obs}, [6])
    model = _Members(2, num_cells=4, depth=1)
    top = select_queries(model, pairs, 2, "disagreement")
    assert torch.equal(top[keys.OBS], obs[[2, 4]])
    assert top[keys.QUERY_SCORE][0] > top[keys.QUERY_SCORE][1] > 0
    # the members' mean entropy is highest where every member is unsure: the undisputed, equal-return pairs
    ent = select_queries(model, pairs, 1, "entropy")
    assert ent[keys.QUERY_SCORE].item() == pytest.approx(math.log(2), rel=1e-5)
    assert torch.equal(select_queries(model, pairs, 3, "uniform")[keys.OBS], obs[:3])
    with pytest.raises(ValueError, match="strategy"):
        select_queries(model, pairs, 1, "bald")


def test_segments_are_real_contiguous_steps_of_one_trajectory():
    n_traj, T = 4, 6
    traj = torch.arange(n_traj).repeat_interleave(T)
    step = torch.arange(T).repeat(n_traj).float()
    storage = LazyTensorStorage(100)
    rb = TensorDictReplayBuffer(storage=storage,
                                sampler=SliceSampler(slice_len=3, traj_key=keys.TRAJ_IDS),
                                generator=torch.Generator().manual_seed(0))
    rb.extend(TensorDict({
        keys.ACTION: torch.stack([step, step], -1),
        keys.TRAJ_IDS: traj,
        keys.NEXT: {keys.OBS: torch.stack([traj.float(), step + 1], -1)},
    }, [n_traj * T]))
    pairs = sample_segment_pairs(rb, 5, 3)
    obs = pairs[keys.OBS]
    assert obs.shape == (5, 2, 3, 2) and pairs[keys.ACTION].shape == (5, 2, 3, 2)
    assert (obs[..., 0] == obs[..., :1, 0]).all()  # one trajectory per segment
    assert (obs[..., 1:, 1] - obs[..., :-1, 1] == 1).all()  # consecutive steps
    assert torch.equal(obs[..., 1], pairs[keys.ACTION][..., 0] + 1)  # OBS[t] is the state after ACTION[t]


# ------------------------------------------------------------------ SAC reset
def test_reset_critic_reinitialises_the_critics_and_keeps_the_actor():
    torch.manual_seed(0)
    agent = SACAgent(2, Bounded(-2.0, 2.0, shape=(2,)), num_cells=16, depth=1)
    actor = [p.clone() for p in agent.actor.parameters()]
    q = [p.clone() for p in agent.loss.qvalue_network_params.values(True, True)]
    agent.reset_critic()
    assert all(torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters(), strict=True))
    assert all(not torch.equal(a, b) for a, b in zip(q, agent.loss.qvalue_network_params.values(True, True), strict=True))
    with pytest.raises(KeyError, match="reward_hat"):
        agent.update(TensorDict({keys.OBS: torch.zeros(2, 2)}, [2]))


# ---------------------------------------------------------------- the loop
class _ZeroRewardMaze(MazeEnv):
    def _step(self, tensordict):
        out = super()._step(tensordict)
        out.set(keys.REWARD, torch.zeros_like(out.get(keys.REWARD)))
        return out


def _tiny_pebble(env_cls, seed=0):
    torch.manual_seed(seed)
    make_env = lambda seed=None: env_cls(seed=seed, stepping="coarse", horizon=5)  # noqa: E731
    agent = SACAgent(2, make_env().action_spec_unbatched, num_cells=16, depth=1)
    reward = TanhRewardEnsemble(2, 2, num_cells=16, depth=1)
    algo = PEBBLE(make_env, agent, reward, RewardTrainer(reward, epochs=1, batch_size=8,
                                                         generator=torch.Generator().manual_seed(1)),
                  SyntheticLabeler(maze_reward), episode_length=5, unsup_episodes=4, random_episodes=1,
                  batch_size=8, segment_len=5, queries_per_feed=3, feed_every=1, max_queries=5,
                  max_reward_epochs=3, reset_updates=2, generator=torch.Generator().manual_seed(2))
    return algo


def test_training_never_sees_the_env_reward():
    rewards_hat, algos = [], []
    for env_cls in (MazeEnv, _ZeroRewardMaze):  # built and run one after the other: the same RNG stream
        algo = _tiny_pebble(env_cls)
        algos.append(algo)
        for _ in range(6):
            algo.train_episode()
        data = algo.buffer[:]
        assert keys.NEXT_REWARD not in data.keys(include_nested=True)
        assert algo.num_queries == 5 and algo.num_reward_updates == 2
        rewards_hat.append(data.get((keys.NEXT, keys.REWARD_HAT)))
        algo.close()
    a, b = algos
    for pa, pb in zip(a.reward_model.parameters(), b.reward_model.parameters(), strict=True):
        assert torch.equal(pa, pb)
    for pa, pb in zip(a.agent.loss.parameters(), b.agent.loss.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert torch.equal(rewards_hat[0], rewards_hat[1])
    # relabelling after the last reward update: the stored rewards are the model's predictions
    torch.testing.assert_close(rewards_hat[0], predict_rewards(a.reward_model, a.buffer[:]))


def test_min_reward_epochs_holds_off_the_accuracy_stop():
    algo = _tiny_pebble(MazeEnv)
    algo.max_reward_epochs = 40
    algo.reward_accuracy_stop = -1.0  # any accuracy, 0 included, stops it at the first allowed epoch
    for _ in range(5):  # through the unsupervised phase and the first feedback session
        algo.train_episode()
    first = algo.learn_reward()["reward/epochs"]
    algo.min_reward_epochs = 7
    second = algo.learn_reward()["reward/epochs"]
    algo.close()
    assert first == 1.0 and second == 7.0


def test_smoke_run_writes_results_with_env_steps(tmp_path):
    res = _run(_cfg(tmp_path))
    assert torch.get_num_threads() == 1  # evaluation (SerialEnv.close) must not change the thread count
    assert res["episodes"] == 4 and res["num_queries"] == 5
    assert res["env_steps_unsup"] == 4 * 6 and res["env_steps_training"] == 4 * 6
    assert 0.0 <= res["eval/success_rate"] <= 1.0
    assert [h["episode"] for h in res["history"]] == [2, 4]
    assert res["history"][0]["budget/env_steps"] == (4 + 2) * 6
    saved = json.loads((tmp_path / "results.json").read_text())
    for field in ("eval/success_rate", "env_steps", "num_queries", "seed", "config"):
        assert field in saved
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000
    assert len(list((tmp_path / "preferences").glob("chunk-*.pt"))) == 2


def test_runs_on_the_itch_task_from_the_command_line(tmp_path):
    # the itch domain file overrides the MoP-RL explorer group: PEBBLE's config must compose with it
    cmd = [sys.executable, "-m", "moprl_recipes.pebble", "domain=itch", *TINY, f"run_dir={tmp_path}"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, PYTHONPATH=str(ROOT), WANDB_MODE="offline"))
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1].startswith("return=")  # no success rule on this task
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["eval/success_rate"] is None and isinstance(res["eval/return"], float)
    assert res["config"]["domain"]["name"] == "itch" and res["num_queries"] == 5
    assert (tmp_path / "learning_curve.png").exists() and not (tmp_path / "eval_trajectories.png").exists()


def test_bpref_presets_restore_bprefs_own_settings():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        scaled = compose("pebble")
        bpref = compose("pebble", overrides=["sac=bpref", "pebble_reward@reward=bpref"])
    assert (bpref.sac.alpha_lr, bpref.sac.alpha_init, bpref.sac.gamma, bpref.sac.tau) == (1e-4, 0.1, 0.99, 0.005)
    assert (bpref.reward.batch_size, bpref.reward.min_epochs) == (128, 0)
    assert (scaled.sac.gamma, scaled.reward.min_epochs, scaled.feedback.segment_len, scaled.feedback.feed_every) == (
        0.95, 50, 15, 20)


def test_pebble_config_shares_the_mop_rl_groups():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        pebble = compose("pebble", overrides=["labeler.mode=tie"])
        mop = compose("mop_rl", overrides=["labeler.mode=tie"])
    for group in ("domain", "labeler", "logger"):
        assert pebble[group] == mop[group]


@pytest.mark.parametrize(
    "override, message",
    [
        ("domain.name=nowhere", "domain.name"),
        ("train.num_episodes=-1", "train.num_episodes"),
        ("feedback.strategy=bald", "feedback.strategy"),
        ("feedback.segment_len=40", "feedback.segment_len"),
        ("unsup.random_episodes=9", "unsup.random_episodes"),
        ("unsup.random_action_repeat=0", "unsup.random_action_repeat"),
        ("reward.activation=gelu", "reward.activation"),
        ("sac.tau=2.0", "sac.tau"),
        ("reward.min_epochs=4", "reward.min_epochs"),
        ("sac.target_update_every=0", "sac.target_update_every"),
        ("sac.scale_mapping=tanh_bounds", "sac.scale_mapping"),
        ("sac.scale_lb=0", "sac.scale_lb"),
        ("feedback.pool_episodes=0", "feedback.pool_episodes"),
        ("reward.normalize_inputs=sometimes", "reward.normalize_inputs"),
        ("checkpoint_every=0", "checkpoint_every"),
        ("sac.weight_init=xavier", "sac.weight_init"),
        ("reward.l2_penalty=-1", "reward.l2_penalty"),
        ("resume=maybe", "resume"),
    ],
)
def test_bad_config_fails_up_front(tmp_path, override, message):
    with pytest.raises(F.ConfigError, match=message):
        _run(_cfg(tmp_path / "run", override))
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------- levers (#28)
def _targets(agent):
    return [p.clone() for p in agent.loss.target_qvalue_network_params.values(True, True)]


def _sac_batch(n=8):
    g = torch.Generator().manual_seed(3)
    return TensorDict({
        keys.OBS: torch.randn(n, 2, generator=g), keys.ACTION: torch.rand(n, 2, generator=g) * 4 - 2,
        keys.NEXT: {keys.OBS: torch.randn(n, 2, generator=g), keys.REWARD_HAT: torch.randn(n, 1, generator=g),
                    keys.DONE: torch.zeros(n, 1, dtype=torch.bool), keys.TERMINATED: torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def test_target_critics_move_on_every_kth_update_only():
    torch.manual_seed(0)
    agent = SACAgent(2, Bounded(-2.0, 2.0, shape=(2,)), num_cells=16, depth=1, target_update_every=2)
    moved = []
    for _ in range(4):
        before = _targets(agent)
        agent.update(_sac_batch())
        moved.append(any(not torch.equal(a, b) for a, b in zip(before, _targets(agent), strict=True)))
    assert moved == [True, False, True, False]
    every = SACAgent(2, Bounded(-2.0, 2.0, shape=(2,)), num_cells=16, depth=1)
    before = _targets(every)
    every.update(_sac_batch())
    mid = _targets(every)
    every.update(_sac_batch())
    assert any(not torch.equal(a, b) for a, b in zip(before, mid, strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(mid, _targets(every), strict=True))
    with pytest.raises(ValueError, match="target_update_every"):
        SACAgent(2, Bounded(-2.0, 2.0, shape=(2,)), target_update_every=0)


def test_scale_mapping_sets_the_actors_initial_std():
    spec = Bounded(-2.0, 2.0, shape=(2,))
    stds = {}
    for mapping in ("biased_softplus_1.0", "biased_softplus_0.22_0.0067"):
        agent = SACAgent(2, spec, num_cells=8, depth=1, scale_mapping=mapping, scale_lb=0.0067)
        with torch.no_grad():
            for p in agent.actor.parameters():
                p.zero_()  # a zero raw output: the std is the mapping's value at 0
        td = agent.actor(TensorDict({keys.OBS: torch.zeros(1, 2)}, [1]))
        stds[mapping] = float(td.get(keys.SCALE).detach().mean())
    assert stds["biased_softplus_1.0"] == pytest.approx(1.0, rel=1e-4)
    assert stds["biased_softplus_0.22_0.0067"] == pytest.approx(0.22, rel=1e-4)
    with pytest.raises(ValueError, match="scale_mapping"):
        SACAgent(2, spec, scale_mapping="tanh_bounds")


def _tiny_algo(**kwargs):
    torch.manual_seed(0)
    make_env = lambda seed=None: MazeEnv(seed=seed, stepping="coarse", horizon=5)  # noqa: E731
    agent = SACAgent(2, make_env().action_spec_unbatched, num_cells=16, depth=1)
    reward = TanhRewardEnsemble(2, 2, num_cells=16, depth=1)
    trainer = RewardTrainer(reward, epochs=1, batch_size=8, generator=torch.Generator().manual_seed(1))
    opts = dict(episode_length=5, unsup_episodes=4, random_episodes=1, batch_size=8, segment_len=3,
                queries_per_feed=3, feed_every=1, max_queries=6, max_reward_epochs=2, reset_updates=2,
                generator=torch.Generator().manual_seed(2)) | kwargs
    return PEBBLE(make_env, agent, reward, trainer, SyntheticLabeler(maze_reward), **opts)


def test_held_random_warm_up_holds_each_draw_then_hands_over_to_the_actor():
    algo = _tiny_algo(random_episodes=2, random_action_repeat=2)
    for _ in range(3):
        algo.train_episode()
    act = algo.buffer[:].get(keys.ACTION)
    spec = algo.make_env().action_spec_unbatched
    assert all(spec.is_in(a) for a in act)
    warm = act[:10].reshape(2, 5, 2)  # two episodes of 5 steps: draws held for steps 0-1, 2-3, 4 of each
    for ep in warm:
        assert torch.equal(ep[0], ep[1]) and torch.equal(ep[2], ep[3])
        assert not torch.equal(ep[1], ep[2]) and not torch.equal(ep[3], ep[4])
    assert not torch.equal(warm[0][4], warm[1][0])  # a new draw at each episode's start
    actor = act[10:15]  # the third episode is the SAC actor's: a new action every step
    assert all(not torch.equal(actor[i], actor[i + 1]) for i in range(4))
    algo.close()
    with pytest.raises(ValueError, match="random_action_repeat"):
        _tiny_algo(random_action_repeat=0)


def test_query_pool_holds_the_last_episodes_only():
    algo = _tiny_algo(pool_episodes=2)
    for _ in range(4):
        algo.train_episode()
    pool = algo.segments[: len(algo.segments)]
    assert len(algo.segments) == 10 and len(algo.buffer) == 20
    assert sorted(pool.get(keys.TRAJ_IDS).unique().tolist()) == [2, 3]
    recent = algo.buffer[10:20].get(keys.NEXT_OBS)
    pairs = sample_segment_pairs(algo.segments, 20, 3)
    seg = pairs.get(keys.OBS).reshape(-1, 3, 2)
    # every segment is three consecutive states of episode 2 or 3
    for s in seg:
        hits = [(recent[i : i + 3] == s).all().item() for i in range(len(recent) - 2)]
        assert any(hits)
    algo.train_episode()  # the first feedback session draws its queries from that pool
    assert algo.num_queries == 3
    algo.close()
    with pytest.raises(ValueError, match="pool_episodes"):
        _tiny_algo(pool_episodes=0)


def test_reward_inputs_are_normalised_on_the_unsupervised_data():
    for flag in (False, True):
        algo = _tiny_algo(normalize_reward_inputs=flag)
        for _ in range(4):
            algo.train_episode()
        unsup_obs = algo.buffer[:20].get(keys.NEXT_OBS)
        algo.train_episode()  # the first session fits the normaliser, then the reward
        norm = algo.reward_model.input_normalizer
        assert bool(norm.fitted) is flag
        if flag:
            torch.testing.assert_close(norm.mean[:2], unsup_obs.mean(0))  # (state, action) features
            # the stored rewards are the normalised model's
            torch.testing.assert_close(algo.buffer[:].get((keys.NEXT, keys.REWARD_HAT)),
                                       predict_rewards(algo.reward_model, algo.buffer[:]))
        algo.close()


def test_orthogonal_init_reaches_the_actor_and_both_critics_and_their_reset():
    def orthogonal(w):
        m = w.T @ w if w.shape[0] >= w.shape[1] else w @ w.T
        return torch.allclose(m, torch.eye(m.shape[0]), atol=1e-5)

    torch.manual_seed(0)
    spec = Bounded(-2.0, 2.0, shape=(2,))
    for init, expected in (("orthogonal", True), ("default", False)):
        agent = SACAgent(2, spec, num_cells=16, depth=2, weight_init=init)
        for _ in range(2):  # at construction, then after the critic reset
            q = agent.loss.qvalue_network_params
            weights = [p for k, p in q.items(True, True) if k[-1] == "weight"]
            assert all(orthogonal(w[i].detach()) is expected for w in weights for i in range(2))
            if expected:
                assert all(bool((p == 0).all()) for k, p in q.items(True, True) if k[-1] == "bias")
                targets = agent.loss.target_qvalue_network_params
                assert all(torch.equal(targets.get(k), p.data) for k, p in q.items(True, True))
            agent.reset_critic()
        actor_w = [m.weight.detach() for m in agent.actor.modules() if isinstance(m, torch.nn.Linear)]
        assert all(orthogonal(w) is expected for w in actor_w)
    with pytest.raises(ValueError, match="weight_init"):
        SACAgent(2, spec, weight_init="xavier")


def test_l2_penalty_keeps_the_learned_rewards_off_tanhs_flat_ends(tmp_path):
    from moprl_recipes.pebble.main import make_reward, make_reward_trainer

    # a target that pushes returns apart: labels by the first coordinate's sum, far-apart segments
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(40, 2, 4, 2, generator=g) * 2 - 1
    label = (obs[:, 0, :, 0].sum(-1) > obs[:, 1, :, 0].sum(-1)).float()
    pairs = TensorDict({keys.OBS: obs, keys.PREF_LABEL: label, keys.PREF_MASK: torch.ones(40, dtype=torch.bool)}, [40])
    peak = {}
    for l2 in (0.0, 1.0):
        cfg = _cfg(tmp_path, f"reward.l2_penalty={l2}", "reward.lr=0.01")  # TINY: 16 cells, 1 hidden layer
        torch.manual_seed(0)
        reward = make_reward(cfg)
        trainer = make_reward_trainer(cfg, reward, torch.Generator().manual_seed(1))
        assert trainer.l2_penalty == l2 and trainer.epochs == 1
        for _ in range(60):
            trainer.train(pairs)
        with torch.no_grad():
            peak[l2] = float(reward.members(obs.reshape(-1, 2)).abs().mean())
    assert peak[1.0] < 0.5 * peak[0.0]
