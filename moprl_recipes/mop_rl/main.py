"""MoP-RL recipe: explore, fit the dynamics, then the online preference loop.

Usage::

    python -m moprl_recipes.mop_rl                          # Maze-LowDim, synthetic labeler
    python -m moprl_recipes.mop_rl seed=1 train.num_episodes=30 logger=csv
    python -m moprl_recipes.mop_rl -m seed=0,1,2            # a local hydra multirun
    python -m moprl_recipes.mop_rl labeler=web              # you label, at the URL it prints (docs/teach.md)

Rerunning with the same ``run_dir`` resumes from its last checkpoint. With
``resume=false`` the run starts afresh: the folder's earlier ``preferences/``,
``audit/`` and ``checkpoints/`` are renamed to ``*.old-<time>`` (kept, not read).
The run writes ``results.json`` and PNG plots into ``run_dir`` and prints the
final success rate. The labeler's ground truth (true and perceived returns of
each labelled pair) goes to ``audit/`` (:class:`~moprl.preferences.audit.AuditLog`),
which nothing in training reads.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from moprl import keys
from moprl.algorithms import MoPRL
from moprl.preferences.audit import AuditLog
from moprl_recipes import factories as F
from moprl_recipes import latent_world as LW
from moprl_recipes import plots
from moprl_recipes.common import (
    MOP_RL_GENERATORS,
    cli,
    finish_logger,
    loop_seed,
    resume_or_start,
    seed_everything,
    set_aside,
    source_commit,
    start_run,
    write_json,
)
from moprl_recipes.run_identity import config_hash
from moprl_recipes.worlds import adopt_world_settings, explore_and_fit_dynamics, world_dir

__all__ = ["explore_and_fit_dynamics", "main", "pretrain_with_demos", "run", "world_dir"]


def _bar(enabled: bool, **kw):
    return tqdm(disable=not enabled, dynamic_ncols=True, file=sys.stderr, **kw)


def pretrain_with_demos(cfg: DictConfig, domain, make_env, algo: MoPRL, model_env, gen) -> dict[str, float]:
    """Model-based D-REX: scripted demos (real env), then BC, noisy model rollouts and ranking."""
    from moprl.pretrain import collect_demos, ground_truth_pair_accuracy, pretrain_reward_drex

    d = cfg.demos
    demos = collect_demos(make_env, F.make_demonstrator(cfg), d.num, seed=F.env_seed_for(cfg, "demos"))
    H = cfg.planner.horizon
    demos = demos[:, :H]  # pairs share the planner's horizon with the online queries
    latent = LW.is_latent(cfg)  # on frames: D-REX on the filter's latents, the pairs stored with decoded frames
    key = keys.LATENT if latent else keys.OBS
    if latent:
        demos = LW.latent_demos(model_env.model, demos)
    t0 = time.perf_counter()
    metrics = pretrain_reward_drex(
        algo.reward_trainer, LW.DecodingDataset(algo.dataset, model_env.model) if latent else algo.dataset,
        model_env, None, demos, noise_levels=tuple(d.noise_levels), rollouts_per_level=d.rollouts_per_level,
        horizon=H, max_pairs=d.max_pairs, generator=gen, obs_key=key,
    )
    pairs = algo.dataset.as_tensordict(sources=["drex"])
    metrics["drex/gt_pair_accuracy"] = ground_truth_pair_accuracy(algo.reward_model, pairs, domain.reward_fn,
                                                                  obs_key=key, truth_key=keys.OBS)
    metrics["drex/demo_env_steps"] = float(demos.numel())
    metrics["time/drex_s"] = time.perf_counter() - t0
    return metrics


def _eval_now(cfg: DictConfig, episode: int) -> bool:
    if cfg.eval.episodes:
        return episode in set(cfg.eval.episodes) or episode == cfg.train.num_episodes
    return episode % cfg.eval.every == 0 or episode == cfg.train.num_episodes


def run(cfg: DictConfig) -> dict[str, Any]:
    """Runs the recipe on a composed config; returns the final results dict."""
    F.validate_mop_rl(cfg)
    adopt_world_settings(cfg)  # world=PATH: the run's exploration and dynamics are the world's
    gens, run_dir, logger = start_run(
        cfg, "mop_rl", list(MOP_RL_GENERATORS),
        world_generators=("dynamics",))
    if not cfg.resume:  # a fresh run: an earlier run's labels and checkpoints in this folder are kept aside, unread
        set_aside(run_dir, ("preferences", "audit", "checkpoints", "labeling/pending"))
    t_start = time.perf_counter()
    commit = source_commit()

    domain = F.make_domain(cfg)
    make_env = F.make_env_fn(cfg)
    T = cfg.domain.episode_length
    transitions = F.make_transitions_buffer(F.transitions_capacity(cfg))
    candidates = F.make_candidates_buffer(F.candidates_capacity(cfg))
    dynamics, explore_steps, world = explore_and_fit_dynamics(
        cfg, F.make_env_fn(cfg, count_steps=False), transitions, gens["dynamics"], logger)
    dynamics.eval()
    link = run_dir / "world"  # the run's world, for the benchmarks and for people
    if not link.is_symlink() or link.resolve() != world.path:
        link.unlink(missing_ok=True)
        link.symlink_to(world.path)
    # from here on the run draws the same numbers whether it made its world or found it made
    loop = loop_seed(cfg)  # the seed's own, or train.loop_draw's: the online loop's draws
    seed_everything(loop * 1000 + 999)

    probe_env = make_env(seed=cfg.seed)
    latent = LW.is_latent(cfg)
    eval_with: dict[str, Any] = {}  # evaluate()'s planner and make_env with eval.planner (empty: the training planner)
    if latent:  # frames: plan on the video model's latents, filtered from the real frames (latent_world.py)
        parts = LW.make_latent_parts(cfg, dynamics, probe_env.action_spec_unbatched, gens)
        reward, rnd, model_env, planner = (parts[k] for k in ("reward", "rnd", "model_env", "planner"))
        make_env = LW.filtered_env(make_env, parts["latent_filter"])
        reward_obs_key, rnd_obs_key = keys.LATENT, keys.LATENT
    else:
        reward = F.make_reward(cfg)
        F.fit_reward_inputs(cfg, reward, transitions[: len(transitions)])  # z-scored on the exploration data
        rnd = F.make_rnd(cfg)
        model_env = F.make_model_env(cfg, dynamics, reward, rnd, probe_env.action_spec_unbatched)
        planner = F.make_planner(cfg, model_env, gens["planner"])
        # eval.planner: another planner on the same model env, for the evaluations only
        eval_with = F.make_eval_planner(cfg, model_env)
        reward_obs_key, rnd_obs_key = keys.OBS, keys.NEXT_OBS
    probe_env.close()
    reward_trainer = F.make_reward_trainer(cfg, reward, gens["reward"])
    if latent:
        reward_trainer.set_keys(obs=reward_obs_key)
    dataset = F.make_dataset(run_dir, cfg.planner.horizon)
    labeler = F.make_labeler(cfg, gens["labeler"], run_dir=run_dir, dataset=dataset)
    in_refit = cfg.demos.num == 0 or OmegaConf.select(cfg, "demos.in_refit", default=False)
    algo = MoPRL(
        make_env,
        planner,
        reward,
        reward_trainer,
        F.make_query_selector(cfg, reward, gens["query"], obs_key=reward_obs_key),
        labeler,
        dataset,
        candidates,
        transitions,
        T,
        rnd=rnd,
        dynamics=dynamics,
        dynamics_trainer=(F.make_refit_trainer(cfg, dynamics, gens["dynamics_refit"])
                          if cfg.train.dynamics_update_every else None),
        dynamics_update_every=cfg.train.dynamics_update_every,
        dynamics_update_until=OmegaConf.select(cfg, "train.dynamics_update_until", default=None),
        m_keep=cfg.train.m_keep,
        keep_steps=cfg.train.keep_steps,
        model_starts=F.make_model_starts(cfg, planner, gens["t_keep"]),
        queries_per_episode=cfg.train.queries_per_episode,
        max_queries=cfg.train.max_queries,
        reward_update_every=cfg.train.reward_update_every,
        retrain_on_same_labels=cfg.train.retrain_on_same_labels,
        refit_sources=None if in_refit else (labeler.source,),
        rnd_update_every=cfg.train.rnd_update_every,
        rnd_update_steps=cfg.train.rnd_update_steps,
        rnd_obs_key=rnd_obs_key,
        checkpoint_dir=run_dir / "checkpoints",
        generator=gens["t_keep"],
        success_fn=domain.success_fn,
        env_seed=F.env_seed_for(cfg, "train", loop),
        **F.make_collector_settings(cfg),
        audit=AuditLog(run_dir / "audit"),  # the labeler's ground truth, for diagnostics only
        wait_for_labels=OmegaConf.select(cfg, "labeler.wait", default=True),
        explore_before_fit=bool(OmegaConf.select(cfg, "train.explore_before_fit", default=None)),
    )
    server = F.make_labeling_server(cfg, labeler, domain, run_dir) if cfg.labeler.kind == "web" else None
    if server is not None:  # a person labels: the page is up before the loop (pending queries show at once)
        try:
            print(f"label at {server.start()}", file=sys.stderr, flush=True)
        except OSError as err:
            raise F.ConfigError(f"labeler=web: {err}; pass labeler.port=<a free port> (0: any)") from err
    results_path = run_dir / "results.json"
    resumed, history = resume_or_start(algo, cfg, results_path)
    if resumed:
        history = [h for h in history if h["episode"] <= algo.episode]
    else:
        if rnd is not None:  # fit the bonus to the exploration data before the first episode
            seen = (LW.exploration_latents(dynamics, transitions[: len(transitions)], T) if latent
                    else transitions[: len(transitions)].get(keys.NEXT_OBS))
            rnd.update(seen, num_steps=cfg.train.rnd_update_steps)
            rnd.eval()
        if cfg.demos.num > 0 and algo.dataset.counts().get("drex", 0) == 0:
            drex_metrics = pretrain_with_demos(cfg, domain, make_env, algo, model_env, gens["reward"])
            F.log_metrics(logger, drex_metrics, 0)
            algo.save_checkpoint()

    def evaluate() -> dict[str, float]:
        t0 = time.perf_counter()
        with _bar(cfg.progress, total=T, desc=f"evaluate ({cfg.eval.num_rollouts} rollouts)", unit="step",
                  leave=False) as bar:
            bonus = bool(cfg.eval.get("rnd_bonus", True))
            ev = algo.evaluate(cfg.eval.num_rollouts, seed=cfg.eval.seed, progress=lambda k: bar.update(k - bar.n),
                               rnd_bonus=bonus, **eval_with)
        if cfg.eval.get("compare_rnd_bonus", False):  # the other objective, on the same starts
            with _bar(cfg.progress, total=T, desc="evaluate, other objective", unit="step", leave=False) as bar:
                other = algo.evaluate(cfg.eval.num_rollouts, seed=cfg.eval.seed,
                                      progress=lambda k: bar.update(k - bar.n), rnd_bonus=not bonus, **eval_with)
            tag = "no_rnd_bonus" if bonus else "rnd_bonus"
            ev.update({f"eval/{tag}/{k.split('/', 1)[1]}": v for k, v in other.items() if k.startswith("eval/")})
        # the domain's own figures of the same rollouts (the maze: the final distance to the goal)
        ev.update({f"eval/{k}": v for k, v in domain.rollout_stats(algo.last_eval_rollout).items()})
        ev["time/eval_s"] = time.perf_counter() - t0
        ev.update(algo.counters())
        ev["episode"] = algo.episode
        history.append(ev)
        F.log_metrics(logger, ev, algo.episode)
        plots.plot_learning_curve(history, run_dir / "learning_curve.png", key=domain.eval_metric)
        domain.plot(run_dir, eval_rollout=algo.last_eval_rollout)
        return ev

    def write_results() -> dict[str, Any]:
        last = history[-1] if history else {}
        res = {
            "eval/success_rate": last.get("eval/success_rate"),
            "eval/return": last.get("eval/return"),
            "env_steps": explore_steps + algo.env_steps,
            "env_steps_exploration": explore_steps,
            "env_steps_training": algo.env_steps,
            "model_steps": algo.model_steps,
            "num_queries": algo.num_queries,
            "num_labels": algo.num_labels,
            "episodes": algo.episode,
            "seed": cfg.seed,
            "loop_draw": OmegaConf.select(cfg, "train.loop_draw", default=None),
            "config_hash": config_hash(cfg),
            "commit": commit,
            "run_dir": str(run_dir),
            "world": str(world.path),
            "world_hash": world.config_hash,
            "world_given": bool(OmegaConf.select(cfg, "world", default=None)),
            "world_env_steps": world.env_steps,  # what the world's exploration spent (counted here only if made here)
            "wall_clock_s": time.perf_counter() - t_start,
            "history": history,
            "config": OmegaConf.to_container(cfg, resolve=True),
        }
        write_json(results_path, res)
        return res

    if cfg.eval.at_start and not history:
        evaluate()
    if resumed and algo.episode and _eval_now(cfg, algo.episode) and (
            not history or history[-1]["episode"] != algo.episode):
        evaluate()  # killed between the checkpoint and its evaluation (an evaluation draws on no training stream)
    with _bar(cfg.progress, total=cfg.train.num_episodes, initial=algo.episode, desc="episodes", unit="ep") as bar:
        while algo.episode < cfg.train.num_episodes:
            decoded = dynamics.frames_decoded if latent else 0
            m = algo.train_episode()
            if latent:  # what showing the queries cost: frames decoded this episode (never the population)
                m["video/frames_decoded"] = float(dynamics.frames_decoded - decoded)
            F.log_metrics(logger, m, algo.episode)
            bar.update(1)
            bar.set_postfix(queries=algo.num_queries)
            if _eval_now(cfg, algo.episode):
                ev = evaluate()
                bar.set_postfix(queries=algo.num_queries, success=ev.get("eval/success_rate"))
            write_results()
    if server is not None:
        server.stop()
    if not history or history[-1]["episode"] != algo.episode:
        evaluate()
    pairs = algo.dataset.as_tensordict()
    if len(pairs):
        domain.plot(run_dir, pairs=pairs[-min(6, len(pairs)):])
    res = write_results()
    algo.close()
    finish_logger(logger, cfg)
    return res


@hydra.main(version_base="1.3", config_path="../conf", config_name="mop_rl")
def main(cfg: DictConfig) -> float | None:
    # a domain without a success rule (itch) leads the final line with the return
    return cli(run, cfg, metric=F.eval_metric(cfg))


if __name__ == "__main__":
    main()
