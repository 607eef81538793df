"""PEBBLE recipe: unsupervised pre-training, then SAC on a preference-learned, relabelled reward.

Usage::

    python -m moprl_recipes.pebble                                  # Maze-LowDim, synthetic labeler
    python -m moprl_recipes.pebble seed=1 feedback.strategy=entropy logger=csv
    python -m moprl_recipes.pebble -m seed=0,1,2                    # a local hydra multirun

It uses the same ``domain``, ``labeler`` and ``logger`` groups as
``moprl_recipes.mop_rl``, so ``domain=... labeler.mode=tie`` means the same task and
teacher for both methods. The run writes ``results.json`` (with the real env
steps of each phase) and PNG plots into ``run_dir`` and prints the final
success rate. It writes a checkpoint every ``checkpoint_every`` episodes (and at the end);
rerunning the same command resumes from the last one and ends exactly as an uninterrupted run
would. With ``resume=false`` the run starts afresh: the folder's earlier ``preferences/``,
``audit/`` and ``checkpoints/`` are renamed to ``*.old-<time>`` (kept, not read). A rerun of
another config in an explicit ``run_dir`` is refused.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf
from torchrl.modules.utils import mappings
from tqdm.auto import tqdm

from moprl.agents.sac import WEIGHT_INITS
from moprl.baselines import PEBBLE, SACAgent, TanhRewardEnsemble
from moprl.preferences.audit import AuditLog
from moprl.preferences.dataset import PreferenceDataset
from moprl.preferences.trainer import RewardTrainer
from moprl_recipes import factories as F
from moprl_recipes import plots
from moprl_recipes.common import (
    cli,
    finish_logger,
    resume_or_start,
    set_aside,
    source_commit,
    start_run,
    write_json,
)
from moprl_recipes.run_identity import config_hash

STRATEGIES = ("disagreement", "entropy", "uniform")


# --------------------------------------------------------------- validation
def _get(cfg: DictConfig, path: str) -> Any:
    return OmegaConf.select(cfg, path)


def _int(cfg: DictConfig, path: str, minimum: int = 0) -> None:
    v = _get(cfg, path)
    if not (isinstance(v, int) and not isinstance(v, bool)):
        raise F.ConfigError(f"{path} must be an int, got {v!r}")
    if v < minimum:
        raise F.ConfigError(f"{path} must be >= {minimum}, got {v}")


def _pos(cfg: DictConfig, path: str) -> None:
    v = _get(cfg, path)
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 and math.isfinite(v)):
        raise F.ConfigError(f"{path} must be a number > 0, got {v!r}")


def _bool(cfg: DictConfig, path: str) -> None:
    if not isinstance(_get(cfg, path), bool):
        raise F.ConfigError(f"{path} must be true or false, got {_get(cfg, path)!r}")


def validate_pebble(cfg: DictConfig) -> None:
    """Checks the PEBBLE config up front, with one clear error per problem."""
    F.validate_common(cfg)
    _bool(cfg, "resume")
    _int(cfg, "checkpoint_every", 1)
    _int(cfg, "sac.target_update_every", 1)
    _pos(cfg, "sac.scale_lb")
    try:
        mappings(str(_get(cfg, "sac.scale_mapping")))
    except (NotImplementedError, ValueError) as err:
        raise F.ConfigError(f"sac.scale_mapping must be one of TorchRL's mappings (e.g. biased_softplus_1.0, "
                            f"exp, softplus), got {_get(cfg, 'sac.scale_mapping')!r}") from err
    if _get(cfg, "sac.weight_init") not in WEIGHT_INITS:
        raise F.ConfigError(f"sac.weight_init must be one of {list(WEIGHT_INITS)}, got {_get(cfg, 'sac.weight_init')!r}")
    if _get(cfg, "feedback.pool_episodes") is not None:
        _int(cfg, "feedback.pool_episodes", 1)
    _bool(cfg, "reward.normalize_inputs")
    l2 = _get(cfg, "reward.l2_penalty")
    if not (isinstance(l2, (int, float)) and not isinstance(l2, bool) and l2 >= 0 and math.isfinite(l2)):
        raise F.ConfigError(f"reward.l2_penalty must be a number >= 0, got {l2!r}")
    _int(cfg, "unsup.num_episodes", 0)
    _int(cfg, "unsup.random_episodes", 0)
    if cfg.unsup.random_episodes > cfg.unsup.num_episodes:
        raise F.ConfigError(
            f"unsup.random_episodes must be <= unsup.num_episodes, got {cfg.unsup.random_episodes}"
        )
    if _get(cfg, "unsup.random_action_repeat") is not None:
        _int(cfg, "unsup.random_action_repeat", 1)
    _int(cfg, "unsup.knn_k", 1)
    _int(cfg, "train.num_episodes", 0)
    _int(cfg, "train.batch_size", 1)
    _int(cfg, "train.updates_per_step", 0)
    _int(cfg, "train.reset_updates", 0)
    for p in ("sac.num_cells", "sac.depth"):
        _int(cfg, p, 1)
    for p in ("sac.actor_lr", "sac.critic_lr", "sac.alpha_lr", "sac.alpha_init", "sac.tau"):
        _pos(cfg, p)
    if cfg.sac.tau > 1:
        raise F.ConfigError(f"sac.tau must be <= 1, got {cfg.sac.tau}")
    g = _get(cfg, "sac.gamma")
    if not (isinstance(g, (int, float)) and 0 <= g <= 1):
        raise F.ConfigError(f"sac.gamma must be in [0, 1], got {g!r}")
    for p in ("sac.activation", "reward.activation"):
        if _get(cfg, p) not in F.ACTIVATIONS:
            raise F.ConfigError(f"{p} must be one of {sorted(F.ACTIVATIONS)}, got {_get(cfg, p)!r}")
    for p in ("reward.num_members", "reward.num_cells", "reward.depth", "reward.batch_size", "reward.max_epochs"):
        _int(cfg, p, 1)
    _int(cfg, "reward.min_epochs", 0)
    if cfg.reward.min_epochs > cfg.reward.max_epochs:
        raise F.ConfigError(f"reward.min_epochs ({cfg.reward.min_epochs}) must be <= reward.max_epochs ({cfg.reward.max_epochs})")
    _pos(cfg, "reward.lr")
    acc = _get(cfg, "reward.accuracy_stop")
    if not (isinstance(acc, (int, float)) and 0 < acc <= 1):
        raise F.ConfigError(f"reward.accuracy_stop must be in (0, 1], got {acc!r}")
    if _get(cfg, "feedback.strategy") not in STRATEGIES:
        raise F.ConfigError(f"feedback.strategy must be one of {list(STRATEGIES)}, got {_get(cfg, 'feedback.strategy')!r}")
    _int(cfg, "feedback.segment_len", 1)
    if cfg.feedback.segment_len > cfg.domain.episode_length:
        raise F.ConfigError(
            f"feedback.segment_len must be <= domain.episode_length ({cfg.domain.episode_length}), "
            f"got {cfg.feedback.segment_len}"
        )
    for p in ("feedback.queries_per_feed", "feedback.feed_every", "feedback.large_batch"):
        _int(cfg, p, 1)
    _int(cfg, "feedback.max_queries", 0)
    eps = _get(cfg, "eval.episodes")
    if eps is None or not all(isinstance(e, int) and e >= 0 for e in eps):
        raise F.ConfigError(f"eval.episodes must be a list of ints >= 0, got {eps!r}")
    _int(cfg, "eval.num_rollouts", 1)
    _int(cfg, "eval.seed", 0)
    shape = tuple(F.make_domain(cfg).observation_spec().shape)
    if len(shape) != 1:
        raise F.ConfigError(f"domain.env: this PEBBLE recipe is low-dimensional, but domain {cfg.domain.name!r} "
                            f"observes {list(shape)} (e.g. domain.env.from_pixels=true)")


# --------------------------------------------------------------- factories
def make_agent(cfg: DictConfig, action_spec) -> SACAgent:
    s = cfg.sac
    return SACAgent(
        cfg.domain.obs_dim,
        action_spec,
        num_cells=s.num_cells,
        depth=s.depth,
        activation=F.ACTIVATIONS[s.activation],
        actor_lr=s.actor_lr,
        critic_lr=s.critic_lr,
        alpha_lr=s.alpha_lr,
        alpha_init=s.alpha_init,
        gamma=s.gamma,
        tau=s.tau,
        target_update_every=s.target_update_every,
        scale_mapping=s.scale_mapping,
        scale_lb=s.scale_lb,
        weight_init=s.weight_init,
    )


def make_reward(cfg: DictConfig) -> TanhRewardEnsemble:
    return F.make_reward(cfg, cls=TanhRewardEnsemble)


def make_reward_trainer(cfg: DictConfig, reward: TanhRewardEnsemble, generator) -> RewardTrainer:
    """PEBBLE's reward trainer: one epoch per ``train`` call (the loop counts the epochs and stops them)."""
    return RewardTrainer(reward, lr=cfg.reward.lr, batch_size=cfg.reward.batch_size, epochs=1,
                         l2_penalty=cfg.reward.l2_penalty, generator=generator)


def run(cfg: DictConfig, pebble_cls: type[PEBBLE] = PEBBLE) -> dict[str, Any]:
    """Runs the recipe on a composed config; returns the final results dict.

    ``pebble_cls`` is the algorithm class to build (a subclass for ablations,
    e.g. ``benchmarks/pebble_oracle_reward.py``).
    """
    validate_pebble(cfg)
    gens, run_dir, logger = start_run(cfg, "pebble", ["reward", "labeler", "buffers"])
    t_start = time.perf_counter()
    commit = source_commit()

    domain = F.make_domain(cfg)
    make_env = F.make_env_fn(cfg, count_steps=False)  # no planner; SAC's collector counts the steps
    T = cfg.domain.episode_length
    probe = make_env(seed=cfg.seed)
    action_spec = probe.action_spec_unbatched
    probe.close()
    agent = make_agent(cfg, action_spec)
    reward = make_reward(cfg)
    trainer = make_reward_trainer(cfg, reward, gens["reward"])
    prefs_dir = run_dir / "preferences"
    if not cfg.resume:  # a fresh run: an earlier run's labels and checkpoints in this folder are kept aside, unread
        set_aside(run_dir, ("preferences", "audit", "checkpoints"))
    algo = pebble_cls(
        make_env,
        agent,
        reward,
        trainer,
        F.make_labeler(cfg, gens["labeler"]),
        T,
        dataset=PreferenceDataset(prefs_dir, horizon=cfg.feedback.segment_len),
        unsup_episodes=cfg.unsup.num_episodes,
        random_episodes=cfg.unsup.random_episodes,
        random_action_repeat=_get(cfg, "unsup.random_action_repeat") or 1,
        max_train_episodes=cfg.train.num_episodes,
        batch_size=cfg.train.batch_size,
        updates_per_step=cfg.train.updates_per_step,
        knn_k=cfg.unsup.knn_k,
        segment_len=cfg.feedback.segment_len,
        queries_per_feed=cfg.feedback.queries_per_feed,
        feed_every=cfg.feedback.feed_every,
        max_queries=cfg.feedback.max_queries,
        query_strategy=cfg.feedback.strategy,
        large_batch=cfg.feedback.large_batch,
        pool_episodes=cfg.feedback.pool_episodes,
        normalize_reward_inputs=cfg.reward.normalize_inputs,
        max_reward_epochs=cfg.reward.max_epochs,
        min_reward_epochs=cfg.reward.min_epochs,
        reward_accuracy_stop=cfg.reward.accuracy_stop,
        reset_updates=cfg.train.reset_updates,
        success_fn=domain.success_fn,
        env_seed=F.env_seed_for(cfg, "train"),
        generator=gens["buffers"],
        audit=AuditLog(run_dir / "audit"),  # the labeler's ground truth, for diagnostics only
        checkpoint_dir=run_dir / "checkpoints",
        checkpoint_every=cfg.checkpoint_every,
    )
    results_path = run_dir / "results.json"
    resumed, history = resume_or_start(algo, cfg, results_path)
    if resumed:
        history = [h for h in history if algo.phase == "training" and h["episode"] <= algo.train_episodes]

    def evaluate() -> dict[str, float]:
        t0 = time.perf_counter()
        ev = algo.evaluate(cfg.eval.num_rollouts, seed=cfg.eval.seed)
        ev["time/eval_s"] = time.perf_counter() - t0
        ev.update(algo.counters())
        ev["episode"] = algo.train_episodes
        ev["wall_clock_s"] = time.perf_counter() - t_start
        history.append(ev)
        F.log_metrics(logger, ev, algo.env_steps)
        return ev

    def write_results() -> dict[str, Any]:
        last = history[-1] if history else {}
        c = algo.counters()
        res = {
            "eval/success_rate": last.get("eval/success_rate"),
            "eval/return": last.get("eval/return"),
            "env_steps": algo.env_steps,
            "env_steps_unsup": int(c["budget/env_steps_unsup"]),
            "env_steps_training": int(c["budget/env_steps_train"]),
            "num_queries": algo.num_queries,
            "num_labels": algo.num_labels,
            "episodes": algo.train_episodes,
            "unsup_episodes": min(algo.episode, cfg.unsup.num_episodes),
            "sac_updates": agent.num_updates,
            "seed": cfg.seed,
            "config_hash": config_hash(cfg),
            "commit": commit,
            "run_dir": str(run_dir),
            "wall_clock_s": time.perf_counter() - t_start,
            "history": history,
            "config": OmegaConf.to_container(cfg, resolve=True),
        }
        write_json(results_path, res)
        return res

    total = cfg.unsup.num_episodes + cfg.train.num_episodes
    eval_at = set(cfg.eval.episodes) | {cfg.train.num_episodes}

    def eval_due() -> bool:
        return algo.phase == "training" and algo.episode > cfg.unsup.num_episodes and algo.train_episodes in eval_at

    if resumed and eval_due() and (not history or history[-1]["episode"] != algo.train_episodes):
        evaluate()  # killed between the checkpoint and its evaluation (an evaluation draws on no training stream)
        write_results()
    with tqdm(total=total, initial=algo.episode, desc="pebble", unit="ep", disable=not cfg.progress,
              dynamic_ncols=True, file=sys.stderr) as bar:
        while algo.train_episodes < cfg.train.num_episodes or algo.episode < cfg.unsup.num_episodes:
            m = algo.train_episode()
            F.log_metrics(logger, m, algo.env_steps)
            bar.update(1)
            bar.set_postfix(phase=algo.phase, queries=algo.num_queries)
            if eval_due():
                ev = evaluate()
                bar.set_postfix(phase=algo.phase, queries=algo.num_queries, success=ev.get("eval/success_rate"))
                write_results()
    if algo.episode % cfg.checkpoint_every != 0:
        algo.save_checkpoint()  # the final state (a rerun with a larger budget goes on from here)
    if not history or history[-1]["episode"] != algo.train_episodes:
        evaluate()
    if cfg.plots:
        plots.plot_learning_curve(history, run_dir / "learning_curve.png", key=domain.eval_metric)
        pairs = algo.dataset.as_tensordict() if algo.dataset is not None else None
        domain.plot(run_dir, eval_rollout=algo.last_eval_rollout,
                    pairs=pairs[-min(6, len(pairs)):] if pairs is not None and len(pairs) else None)
    res = write_results()
    algo.close()
    finish_logger(logger, cfg)
    return res


@hydra.main(version_base="1.3", config_path="../conf", config_name="pebble")
def main(cfg: DictConfig) -> float | None:
    # a domain without a success rule (itch) leads the final line with the return
    return cli(run, cfg, " (unsup {env_steps_unsup} + train {env_steps_training})",
               metric=F.eval_metric(cfg))


if __name__ == "__main__":
    main()
