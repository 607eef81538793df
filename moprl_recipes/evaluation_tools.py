"""A finished run, re-read and re-evaluated: its trained parts, references on its eval starts, coverage.

The results pages (``benchmarks/state_domains.py`` and the diagnostics beside it) compare
a run with references on the same evaluation starts: uniform random actions, an
*oracle* (the same planner on the run's learned dynamics with the domain's ground-truth
reward) and the domain's scripted reference controller. Everything here reads a run
folder that :mod:`moprl_recipes.mop_rl` wrote (its ``config.yaml``, ``checkpoints/`` and
``world`` link) and asks the domain object
(:func:`moprl_recipes.factories.make_domain`) for what differs between domains.

Examples:
    >>> from hydra import compose, initialize_config_dir
    >>> from pathlib import Path
    >>> import moprl_recipes
    >>> conf = str(Path(moprl_recipes.__file__).parent / "conf")
    >>> with initialize_config_dir(config_dir=conf, version_base="1.3"):
    ...     cfg = compose("mop_rl", overrides=["domain=itch"])
    >>> oracle_reward(cfg).uses_action
    True
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from moprl import keys
from moprl.algorithms.evaluation import evaluate_policy
from moprl_recipes import factories as F
from moprl_recipes import latent_world as LW

__all__ = [
    "coverage",
    "oracle_reward",
    "policy_stats",
    "rebuild_env_fn",
    "random_reference",
    "rebuild_planner",
    "record_episode",
    "references",
    "run_exploration_data",
    "scripted_reference",
    "trained_dynamics",
    "trained_reward",
]


def oracle_reward(cfg: DictConfig):
    """The domain's ground-truth reward as a planning reward (:class:`moprl.models.OracleReward`)."""
    from moprl.models.oracle import OracleReward

    reward_fn = F.make_domain(cfg).reward_fn
    if reward_fn is None:
        raise F.ConfigError(f"domain {cfg.domain.name!r} has no ground-truth reward: there is no oracle")
    return OracleReward(reward_fn, uses_action=True, action_dim=cfg.domain.action_dim)


def trained_reward(cfg: DictConfig, run_dir: Path):
    """A finished run's final reward ensemble and RND bonus (``None`` if it has none), from its latest
    checkpoint, in eval mode."""
    from moprl.algorithms.checkpoint import CheckpointDir

    state, _ = CheckpointDir(run_dir / "checkpoints").load_latest()
    reward = F.make_reward(cfg)
    rnd = F.make_rnd(cfg)
    return _load_trained(state, reward, rnd)


def _load_trained(state: dict, reward, rnd):
    reward.load_state_dict(state["reward_model"])
    if rnd is not None and state["rnd"] is not None:
        rnd.load_state_dict(state["rnd"])
        rnd.eval()
    return reward.eval(), rnd


def trained_dynamics(cfg: DictConfig, run_dir: Path, final: bool = True):
    """A finished run's dynamics in eval mode: with ``final``, as its latest checkpoint holds it (refit
    online with ``train.dynamics_update_every``), else the exploration fit (the world's ``dynamics.pt``)."""
    from moprl.algorithms.checkpoint import CheckpointDir
    from moprl.models import DynamicsModel, LatentVideoModel

    cls = LatentVideoModel if LW.is_latent(cfg) else DynamicsModel
    dynamics = cls.load(run_dir / "world" / "dynamics.pt")
    if final:
        state, _ = CheckpointDir(run_dir / "checkpoints").load_latest()
        if state is not None and state.get("dynamics") is not None:
            dynamics.load_state_dict(state["dynamics"])
    return dynamics.eval()


def rebuild_planner(cfg: DictConfig, run_dir: Path, reward_override=None, dynamics_override=None,
                    eval_seed: int | None = None):
    """The trained planner of a finished run: its final dynamics (or ``dynamics_override``) and its
    reward (or ``reward_override``). With ``eval_seed`` its generator is seeded as ``MoPRL.evaluate``
    seeds it for an evaluation from that seed, so that the run's own evaluation replays exactly.

    On a video-model world (``dynamics=latent_video``) it is the run's filtered planner (it reads the
    frames through the latent filter); plan with it in :func:`rebuild_env_fn`'s envs. Overrides are
    for vector worlds only.
    """
    cfg = F.eval_planner_config(cfg)  # the run's evaluation planner (eval.planner), which its figures used
    dynamics = dynamics_override if dynamics_override is not None else trained_dynamics(cfg, run_dir)
    action_spec = F.make_domain(cfg).action_spec()
    if LW.is_latent(cfg):
        if reward_override is not None or dynamics_override is not None:
            raise F.ConfigError("a video-model run's planner is rebuilt as it was trained: no reward or dynamics "
                                "override (there is no oracle on latents)")
        from moprl.algorithms.checkpoint import CheckpointDir

        parts = LW.make_latent_parts(cfg, dynamics, action_spec, {"planner": _planner_generator(cfg)})
        _load_trained(CheckpointDir(run_dir / "checkpoints").load_latest()[0], parts["reward"], parts["rnd"])
        model_env, planner = parts["model_env"], parts["planner"]
    else:
        if reward_override is not None:
            model_env = F.make_model_env(cfg, dynamics, reward_override, None, action_spec)
        else:
            model_env = F.make_model_env(cfg, dynamics, *trained_reward(cfg, run_dir), action_spec)
        planner = F.make_planner(cfg, model_env, _planner_generator(cfg))
    # the run's evaluation objective: no RND bonus unless eval.rnd_bonus (as MoPRL.evaluate plans)
    if not OmegaConf.select(cfg, "eval.rnd_bonus", default=True) and hasattr(model_env, "rnd_weight"):
        model_env.rnd_weight = 0.0
    if eval_seed is not None and getattr(planner, "generator", None) is not None:
        planner.generator = torch.Generator().manual_seed(int(eval_seed))
    return planner.eval()


def _planner_generator(cfg: DictConfig) -> torch.Generator:
    return torch.Generator().manual_seed(int(cfg.seed) * 1000 + 2)


def rebuild_env_fn(cfg: DictConfig, planner):
    """The envs that ``planner`` (:func:`rebuild_planner`'s) plans in: the recipe's, and on a video-model
    world with its latent filter's transforms (what the filtered planner reads)."""
    make_env = F.eval_env_fn(cfg)
    if LW.is_latent(cfg):
        return LW.filtered_env(make_env, planner.latent_filter)
    return make_env


def references(cfg: DictConfig, run_dir: Path) -> dict[str, float]:
    """The true return of random actions and of the oracle on the run's eval starts (``random``, ``oracle``;
    ``oracle_success`` where the domain has a success rule; with online dynamics refits also
    ``oracle_exploration_model``, the oracle on the exploration fit)."""
    make_env = F.eval_env_fn(cfg)
    n, T, seed = cfg.eval.num_rollouts, cfg.domain.episode_length, cfg.eval.seed
    rand = random_reference(cfg)
    planner = rebuild_planner(cfg, run_dir, reward_override=oracle_reward(cfg))
    oracle, _ = evaluate_policy(make_env, planner, n, T, seed, success_fn=F.make_domain(cfg).success_fn)
    out = {"random": rand["return"], "oracle": oracle["eval/return"]}
    if "eval/success_rate" in oracle:
        out["oracle_success"] = oracle["eval/success_rate"]
    if OmegaConf.select(cfg, "train.dynamics_update_every", default=0):  # also on the model before the refits
        planner = rebuild_planner(cfg, run_dir, oracle_reward(cfg), trained_dynamics(cfg, run_dir, final=False))
        out["oracle_exploration_model"] = evaluate_policy(make_env, planner, n, T, seed)[0]["eval/return"]
    return out


def random_reference(cfg: DictConfig) -> dict[str, float]:
    """:func:`policy_stats` of uniform random actions (drawn after ``torch.manual_seed(cfg.seed)``)."""
    probe = F.make_env_fn(cfg)(seed=0)
    spec = probe.action_spec
    probe.close()
    torch.manual_seed(cfg.seed)

    def random_policy(td):  # uniform actions for the whole [n] batch
        return td.set(keys.ACTION, spec.rand(td.batch_size))

    return policy_stats(cfg, random_policy)


def policy_stats(cfg: DictConfig, policy) -> dict[str, float]:
    """``policy`` on the run's eval starts: its mean true ``return`` and the domain's
    :meth:`~moprl.domains.Domain.rollout_stats` (itch: ``scratch_fraction``, ``distance``, ...)."""
    out, td = evaluate_policy(F.eval_env_fn(cfg), policy, cfg.eval.num_rollouts, cfg.domain.episode_length,
                              cfg.eval.seed)
    return {"return": out["eval/return"], **F.make_domain(cfg).rollout_stats(td)}


def scripted_reference(cfg: DictConfig) -> dict[str, float]:
    """The task's ceiling: :func:`policy_stats` of the domain's reference controller (it reads the true state)."""
    policy = F.make_domain(cfg).reference_policy()
    if policy is None:
        raise F.ConfigError(f"domain {cfg.domain.name!r} has no reference controller")
    return policy_stats(cfg, policy)


def run_exploration_data(cfg: DictConfig, run_dir: Path):
    """The data a finished run explored with (its world's ``exploration_buffer``) and its time (s)."""
    from moprl.algorithms.checkpoint import load_replay_buffer

    buffer = F.make_transitions_buffer(F.transitions_capacity(cfg))
    load_replay_buffer(run_dir / "world" / "exploration_buffer", buffer)
    meta = json.loads((run_dir / "world" / "world.json").read_text())
    return buffer[: len(buffer)], meta["metrics"].get("time/exploration_s")


def coverage(cfg: DictConfig, run_dir: Path) -> dict[str, dict]:
    """The run's own exploration data (``rnd_sac``) against random actions at the same budget (``random``),
    on one grid: occupied cells, per-dimension std and 1-99 % range, the time, and the domain's
    :meth:`~moprl.domains.Domain.rollout_stats` of each data set (rounded to 4 places)."""
    from moprl.pretrain.exploration import collect_random, state_coverage

    domain = F.make_domain(cfg)
    make_env = F.make_env_fn(cfg, count_steps=False)  # as the exploration: no StepCounter
    n, T = cfg.exploration.num_trajectories, cfg.domain.episode_length
    rnd_data, t_rnd = run_exploration_data(cfg, run_dir)
    t0 = time.perf_counter()
    rand_buf, _ = collect_random(make_env(seed=F.env_seed_for(cfg, "exploration")), n, max_steps=T, seed=int(cfg.seed))
    t_rand = time.perf_counter() - t0
    rand_data = rand_buf[:]

    a, b = rand_data.get(keys.NEXT_OBS), rnd_data.get(keys.NEXT_OBS)
    lo = torch.minimum(a.min(0).values, b.min(0).values)
    hi = torch.maximum(a.max(0).values, b.max(0).values)
    out = {}
    for name, data, t in (("random", rand_data, t_rand), ("rnd_sac", rnd_data, t_rnd)):
        c = state_coverage(data.get(keys.NEXT_OBS), lo, hi, bins=10)
        stats = domain.rollout_stats(data.reshape(n, T))
        out[name] = {"cells": c["cells"], "std": [round(float(v), 3) for v in c["std"]],
                     "range_1_99": [round(float(v), 3) for v in c["range_1_99"]],
                     "seconds": None if t is None else round(t, 1), **{k: round(v, 4) for k, v in stats.items()}}
    return out


def record_episode(cfg: DictConfig, run_dir: Path, path: Path, tries: int | None = None) -> dict[str, Any]:
    """One eval episode of the run's trained planner, written as a GIF to ``path`` (the domain picks the
    episode among the first ``tries`` eval starts, all of the run's ``eval.num_rollouts`` by default:
    :meth:`~moprl.domains.Domain.record_episode`); returns what the domain reports, less the frames."""
    import imageio.v2 as imageio

    planner = rebuild_planner(cfg, run_dir)
    # the recipe's env: with a StepCounter where the planner reads the episode step
    shot = F.make_domain(cfg).record_episode(rebuild_env_fn(cfg, planner), planner, cfg.domain.episode_length,
                                             int(cfg.eval.seed),
                                             tries=int(cfg.eval.num_rollouts) if tries is None else tries)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, shot.pop("frames"), duration=0.05, loop=0)
    return shot
