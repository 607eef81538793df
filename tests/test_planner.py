"""CEMPlanner: spec bounds, untouched inputs, recording, batching, warm start, both paths."""

from __future__ import annotations

import pickle

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from moprl import keys
from moprl.envs.model_env import LearnedModelEnv
from moprl.planning import CEMPlanner
from moprl.testing import PointMassDynamics, QuadraticReward, make_toy_model_env

H, ITERS, K, TOP = 6, 4, 48, 8


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _planner(env=None, **kw) -> CEMPlanner:
    env = env if env is not None else make_toy_model_env(goal=(1.0, 0.0), num_members=3)
    kw.setdefault("generator", _gen())
    return CEMPlanner(env, H, ITERS, K, TOP, **kw)


class _NoFastPath(LearnedModelEnv):
    """The same env without ``imagine``: forces the ``env.rollout`` path."""

    imagine = None


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_action_within_spec_and_inputs_unchanged(batch):
    # goal far away: the unclipped optimum is outside the +-0.3 bounds
    env = LearnedModelEnv(
        PointMassDynamics(dt=0.25), QuadraticReward(goal=(10.0, -10.0)), Bounded(-0.3, 0.3, shape=(2,))
    )
    planner = _planner(env)
    obs = torch.randn(*batch, 2, generator=_gen(1))
    td = TensorDict({keys.OBS: obs.clone(), "other": torch.arange(4.0).expand(*batch, 4)}, batch_size=batch)
    before = td.clone()
    out = planner(td)
    action = out[keys.ACTION]
    assert action.shape == (*batch, 2)
    assert env.action_spec.is_in(action)
    assert (action.abs() <= 0.3 + 1e-6).all()
    # the plan saturates towards the goal
    assert (action[..., 0] > 0.2).all() and (action[..., 1] < -0.2).all()
    assert set(out.keys()) == set(before.keys()) | {keys.ACTION}
    for key in before.keys():
        torch.testing.assert_close(out[key], before[key])


def test_recorded_items_shapes_labels_and_elites():
    m_keep, batch = 5, (3,)
    planner = _planner()
    planner.record_next_call(m_keep)
    obs = torch.randn(*batch, 2, generator=_gen(2))
    plan = planner.plan(TensorDict({keys.OBS: obs}, batch_size=batch))
    cands = planner.pop_candidates()
    assert planner.pop_candidates() is None  # popped
    m = m_keep * ITERS
    assert cands.batch_size == (*batch, m)
    assert cands[keys.OBS].shape == (*batch, m, H, 2)
    assert cands[keys.ACTION].shape == (*batch, m, H, 2)
    assert cands[keys.REWARD_HAT].shape == (*batch, m, H)
    assert cands[keys.REWARD_MEMBERS].shape == (*batch, m, H, 3)
    assert cands[keys.MODEL_RETURN].shape == (*batch, m)
    assert cands[keys.START_OBS].shape == (*batch, m, 2)
    assert cands[keys.CEM_ITER].dtype == torch.int64 and cands[keys.IS_ELITE].dtype == torch.bool
    expected_iter = torch.arange(ITERS).repeat_interleave(m_keep).expand(*batch, m)
    assert torch.equal(cands[keys.CEM_ITER], expected_iter)
    assert torch.equal(cands[keys.IS_ELITE], expected_iter == ITERS - 1)
    torch.testing.assert_close(cands[keys.START_OBS], obs[:, None].expand(*batch, m, 2))
    torch.testing.assert_close(cands[keys.MODEL_RETURN], cands[keys.REWARD_HAT].sum(-1))
    # OBS[t] is the state reached after ACTION[t] (point mass, dt = 0.25)
    torch.testing.assert_close(cands[keys.OBS], obs[:, None, None] + 0.25 * cands[keys.ACTION].cumsum(-2))
    # the last iteration's items are elites: they beat the plan's iteration-0 non-elites
    last = cands[keys.MODEL_RETURN][:, -m_keep:]
    first = cands[keys.MODEL_RETURN][:, :m_keep]
    assert (last.min(1).values > first.max(1).values).all()
    assert plan.shape == (*batch, H, 2)


def test_keeping_all_elites_reproduces_the_final_mean():
    planner = _planner()
    planner.record_next_call(TOP)
    plan = planner.plan(TensorDict({keys.OBS: torch.zeros(2, 2)}, batch_size=[2]))
    cands = planner.pop_candidates()
    elites = cands[keys.ACTION][cands[keys.IS_ELITE]].reshape(2, TOP, H, 2)
    torch.testing.assert_close(elites.mean(1), plan)


def test_no_duplicate_candidates_and_caps():
    # m_keep larger than the elites and than the non-elites: capped, never duplicated
    planner = CEMPlanner(make_toy_model_env(), H, 3, 10, 4, generator=_gen())
    planner.record_next_call(8)
    planner(TensorDict({keys.OBS: torch.zeros(2, 2)}, batch_size=[2]))
    cands = planner.pop_candidates()
    counts = torch.bincount(cands[keys.CEM_ITER][0], minlength=3)
    assert counts.tolist() == [6, 6, 4]  # K - top_k non-elites, then top_k elites
    for b in range(2):
        flat = cands[keys.ACTION][b].reshape(cands.shape[1], -1)
        assert torch.unique(flat, dim=0).shape[0] == flat.shape[0]


def test_recording_is_armed_for_one_call_and_bounded():
    planner = _planner()
    td = TensorDict({keys.OBS: torch.zeros(2)}, batch_size=[])
    planner(td)
    assert planner.pop_candidates() is None
    planner.record_next_call(2)
    planner(td)
    c1 = planner.pop_candidates()
    assert c1.batch_size == (2 * ITERS,)
    planner(td)
    assert planner.pop_candidates() is None
    # memory is bounded by m_keep * iterations, not the population
    big = CEMPlanner(planner.env, H, ITERS, 4 * K, TOP, generator=_gen())
    big.record_next_call(2)
    big(td)
    c2 = big.pop_candidates()
    assert c2.batch_size == c1.batch_size
    assert sum(v.numel() for v in c2.values(True, True)) == sum(v.numel() for v in c1.values(True, True))


def test_beats_random_actions_on_toy_env():
    env = make_toy_model_env(goal=(1.0, -0.5), dt=0.25, num_members=3)
    planner = _planner(env)
    starts = torch.randn(8, 2, generator=_gen(3))
    plan = planner.plan(TensorDict({keys.OBS: starts}, batch_size=[8]))
    _, rew_plan, _ = env.imagine(starts, plan)
    rand = torch.rand(8, 64, H, 2, generator=_gen(4)) * 2 - 1
    _, rew_rand, _ = env.imagine(starts, rand)
    assert (rew_plan.sum(-1) > rew_rand.sum(-1).max(1).values).all()
    # closed loop (MPC) in the model: ends near the goal, random does not
    td = env.reset(TensorDict({keys.OBS: starts}, batch_size=[8]))
    ro = env.rollout(12, policy=planner, tensordict=td, auto_reset=False)
    final = ro[keys.NEXT_OBS][:, -1]
    dist = (final - torch.tensor([1.0, -0.5])).norm(dim=-1)
    assert (dist < 0.25).all(), dist
    ro_rand = env.rollout(
        12, tensordict=env.reset(TensorDict({keys.OBS: starts}, batch_size=[8])), auto_reset=False
    )
    dist_rand = (ro_rand[keys.NEXT_OBS][:, -1] - torch.tensor([1.0, -0.5])).norm(dim=-1)
    assert dist.mean() < 0.25 * dist_rand.mean()


def test_batched_plans_are_per_state():
    env = make_toy_model_env(goal=(0.0, 0.0))
    planner = _planner(env)
    starts = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    action = planner(TensorDict({keys.OBS: starts}, batch_size=[4]))[keys.ACTION]
    # every action points back to the origin, from its own start
    assert (torch.sign(action) == -torch.sign(starts))[starts != 0].all()


def test_slow_path_matches_fast_path_and_honours_action_key():
    def make(cls):
        return cls(
            PointMassDynamics(),
            QuadraticReward(goal=(1.0, 0.0), num_members=2),
            Bounded(-1.0, 1.0, shape=(2,)),
            action_key="force",
        )

    fast = CEMPlanner(make(LearnedModelEnv), H, 3, 16, 4, action_key="force", generator=_gen())
    slow = CEMPlanner(make(_NoFastPath), H, 3, 16, 4, action_key="force", generator=_gen())
    td = TensorDict({keys.OBS: torch.randn(3, 2, generator=_gen(5))}, batch_size=[3])
    for p in (fast, slow):
        p.record_next_call(3)
    a_fast = fast(td.clone())
    a_slow = slow(td.clone())
    assert "force" in a_fast.keys() and keys.ACTION not in a_fast.keys()
    torch.testing.assert_close(a_slow["force"], a_fast["force"])
    c_fast, c_slow = fast.pop_candidates(), slow.pop_candidates()
    for key in (keys.OBS, "force", keys.REWARD_HAT, keys.REWARD_MEMBERS, keys.MODEL_RETURN, keys.CEM_ITER):
        torch.testing.assert_close(c_slow[key], c_fast[key])


class _BumpAndRamp(QuadraticReward):
    """A small bump at x = -0.5 and a steep ramp past x = 0.6: worth the trip only with time left."""

    def members(self, obs, action=None):
        x = obs[..., :1]
        out = torch.exp(-((x + 0.5) ** 2) / 0.08) + 10 * torch.relu(x - 0.6)
        return out * self.scales.to(obs.dtype)


def _at_step(steps, obs=None) -> TensorDict:
    n = len(steps)
    obs = torch.zeros(n, 2) if obs is None else obs
    return TensorDict({keys.OBS: obs, keys.STEP_COUNT: torch.tensor(steps).reshape(n, 1)}, batch_size=[n])


@pytest.mark.parametrize("env_cls", [LearnedModelEnv, _NoFastPath])
def test_episode_end_masks_the_steps_past_it(env_cls):
    env = env_cls(PointMassDynamics(), QuadraticReward(goal=(1.0, 0.0), num_members=2), Bounded(-1.0, 1.0, shape=(2,)))
    planner = CEMPlanner(env, H, ITERS, K, TOP, episode_length=10, generator=_gen())
    planner.record_next_call(4)
    planner(_at_step([0, 6, 9, 12]))
    c = planner.pop_candidates()
    reward = c[keys.REWARD_HAT]
    for i, left in enumerate([H, 4, 1, 0]):
        assert (reward[i, :, left:] == 0).all()
        assert (reward[i, :, :left] != 0).all()
        torch.testing.assert_close(c[keys.MODEL_RETURN][i], reward[i].sum(-1))


def test_episode_end_changes_the_plan_near_the_end():
    env = LearnedModelEnv(PointMassDynamics(dt=0.25), _BumpAndRamp(), Bounded(-1.0, 1.0, shape=(2,)))

    def first_x(**kw):
        planner = CEMPlanner(env, 12, 5, 200, 20, generator=_gen(), **kw)
        return planner(_at_step([0, 38]))[keys.ACTION][:, 0]

    fixed = first_x()
    to_end = first_x(episode_length=40)
    assert (fixed > 0.5).all()  # both head up the ramp
    assert to_end[0] > 0.5  # 40 steps left: the same
    assert to_end[1] < -0.5  # 2 steps left: only the bump is in reach


def test_episode_end_rolls_out_only_the_steps_left():
    class Spy(LearnedModelEnv):
        def imagine(self, obs0, actions, generator=None):
            self.horizons.append(actions.shape[-2])
            return super().imagine(obs0, actions, generator)

    def make(cls):
        env = cls(PointMassDynamics(), QuadraticReward(goal=(1.0, 0.0), num_members=2), Bounded(-1.0, 1.0, shape=(2,)))
        env.horizons = []
        return env

    spy = make(Spy)
    planner = CEMPlanner(spy, H, ITERS, K, TOP, episode_length=10, generator=_gen())
    a_fast = planner(_at_step([7, 8]))[keys.ACTION]
    assert spy.horizons == [3] * ITERS  # the latest end in the batch: 3 steps left
    slow = CEMPlanner(make(_NoFastPath), H, ITERS, K, TOP, episode_length=10, generator=_gen())
    torch.testing.assert_close(slow(_at_step([7, 8]))[keys.ACTION], a_fast)
    planner.record_next_call(2)  # recording keeps all H steps
    planner(_at_step([7, 8]))
    assert spy.horizons[ITERS:] == [H] * ITERS and planner.pop_candidates()[keys.OBS].shape[-2] == H


def test_episode_end_needs_the_step_count():
    planner = _planner(episode_length=10)
    with pytest.raises(KeyError, match="StepCounter"):
        planner(TensorDict({keys.OBS: torch.zeros(3, 2)}, batch_size=[3]))
    with pytest.raises(ValueError, match=keys.STEP_COUNT):
        planner(TensorDict({keys.OBS: torch.zeros(3, 2), keys.STEP_COUNT: torch.zeros(3, 2, dtype=torch.long)}, [3]))
    # the unbatched form TorchRL's StepCounter writes, [1]
    td = planner(TensorDict({keys.OBS: torch.zeros(2), keys.STEP_COUNT: torch.tensor([3])}, []))
    assert td[keys.ACTION].shape == (2,)


def test_warm_start_shifts_previous_mean():
    env = make_toy_model_env()
    planner = CEMPlanner(env, H, 1, 16, 4, warm_start=True, init_std=1e-4, generator=_gen())
    td = TensorDict({keys.OBS: torch.zeros(2)}, batch_size=[])
    planner._prev_mean = torch.linspace(-0.5, 0.5, H * 2).reshape(1, H, 2)
    prev = planner._prev_mean.clone()
    plan = planner.plan(td)
    torch.testing.assert_close(plan[:-1], prev[0, 1:], atol=1e-3, rtol=0)
    torch.testing.assert_close(plan[-1], torch.zeros(2), atol=1e-3, rtol=0)
    planner.reset_warm_start()
    assert planner._prev_mean is None
    cold = CEMPlanner(env, H, 1, 16, 4, warm_start=False, init_std=1e-4, generator=_gen()).plan(td)
    assert cold.abs().max() < 1e-3


def test_min_std_and_momentum_keep_spread():
    env = make_toy_model_env()
    td = TensorDict({keys.OBS: torch.zeros(2)}, batch_size=[])

    def spread(**kw):
        p = CEMPlanner(env, H, 6, 32, 4, init_std=0.5, generator=_gen(), **kw)
        p.record_next_call(20)
        p(td)
        c = p.pop_candidates()
        return c[keys.ACTION][c[keys.CEM_ITER] == 4].std(0).mean()

    base = spread()
    assert spread(min_std=0.3) > base
    assert spread(momentum=0.5) > base


def test_bfloat16_runs_and_agrees():
    env = make_toy_model_env(goal=(1.0, 0.0))
    td = TensorDict({keys.OBS: torch.zeros(4, 2)}, batch_size=[4])
    a32 = _planner(env).plan(td)
    a16 = _planner(env, dtype="bfloat16").plan(td)
    _, r32, _ = env.imagine(td[keys.OBS], a32)
    _, r16, _ = env.imagine(td[keys.OBS], a16)
    assert a16.dtype == torch.float32
    assert (r16.sum(-1) >= r32.sum(-1) - 0.05 * r32.sum(-1).abs() - 0.01).all()


def test_register_collector_is_noop_and_pickles():
    planner = _planner()
    assert planner.register_collector(object()) is None
    clone = pickle.loads(pickle.dumps(planner))  # generator state travels too
    td = TensorDict({keys.OBS: torch.zeros(2)}, batch_size=[])
    torch.testing.assert_close(clone(td.clone())[keys.ACTION], planner(td.clone())[keys.ACTION])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(planning_horizon=0), "planning_horizon"),
        (dict(optim_steps=0), "optim_steps"),
        (dict(num_candidates=1), "num_candidates"),
        (dict(top_k=1), "top_k"),
        (dict(top_k=100), "top_k"),
        (dict(min_std=-1.0), "min_std"),
        (dict(momentum=1.0), "momentum"),
        (dict(init_std=0.0), "init_std"),
        (dict(dtype="float16"), "dtype"),
        (dict(episode_length=0), "episode_length"),
        (dict(episode_length=True), "episode_length"),
    ],
)
def test_constructor_validation(kw, match):
    args = dict(planning_horizon=4, optim_steps=2, num_candidates=16, top_k=4)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        CEMPlanner(make_toy_model_env(), **args)


def test_record_validation_and_obs_shape_check():
    planner = _planner()
    with pytest.raises(ValueError, match="m_keep"):
        planner.record_next_call(0)
    with pytest.raises(ValueError, match=keys.OBS):
        planner(TensorDict({keys.OBS: torch.zeros(3, 2, 2)}, batch_size=[3]))


@pytest.mark.slow
def test_maze_lowdim_learned_dynamics_oracle_reward():
    """Acceptance, small budget: learned dynamics + ground-truth reward reach the goal >= 12/16."""
    import functools

    from torch import nn
    from torchrl.envs import SerialEnv

    from moprl.envs.ground_truth import maze_reward, maze_success
    from moprl.envs.maze import MazeEnv
    from moprl.models import DynamicsModel, DynamicsTrainer
    from moprl.models.oracle import OracleReward
    from moprl.pretrain.exploration import collect_random

    torch.manual_seed(0)
    buffer, _ = collect_random(MazeEnv(seed=0, stepping="coarse"), num_trajectories=150, seed=0)
    dyn = DynamicsModel(2, 2, num_cells=256, depth=3, activation=nn.SiLU)
    DynamicsTrainer(dyn, lr=1e-3, epochs=20, batch_size=256, generator=_gen()).train(buffer)
    real = MazeEnv(stepping="coarse")
    model_env = LearnedModelEnv(dyn.eval(), OracleReward(maze_reward), real.action_spec)
    planner = CEMPlanner(model_env, 8, 4, 64, 8, generator=_gen())
    env = SerialEnv(
        16,
        functools.partial(MazeEnv, stepping="coarse"),
        create_env_kwargs=[{"seed": 10_000 + i} for i in range(16)],
    )
    with torch.no_grad():
        td = env.rollout(real.horizon, planner, break_when_any_done=False)
    env.close()
    successes = int(maze_success(td[keys.NEXT_OBS][:, -1]).sum())
    assert successes >= 12, successes
