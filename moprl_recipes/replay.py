"""Replay a finished MoP-RL run's planner in the real env: its success rate, and a GIF of one episode.

Usage::

    python -m moprl_recipes.replay run_dir=runs/mop_rl/maze_lowdim/seed0-<hash>
    python -m moprl_recipes.replay run_dir=PATH episodes=16 seed=100 gif=maze.gif
    python -m moprl_recipes.replay run_dir=PATH gif=none            # the figures only

The planner is rebuilt from the run folder as the run left it: its ``config.yaml`` (planner,
reward, dynamics and domain settings), its latest checkpoint (the reward ensemble, the RND
bonus and the dynamics, refit online or not) and its world's ``dynamics.pt``
(:func:`moprl_recipes.evaluation_tools.rebuild_planner`; everything ``weights_only``). It plans
``episodes`` real episodes from the starts ``seed, seed + 1, ...`` (default: the run's own
evaluation starts, ``eval.seed`` and ``eval.num_rollouts``, so the figures match its
``results.json``) and prints ``success_rate=... return=... episodes=... seed=... gif=...``
(``return`` leads for a domain without a success rule).

The GIF shows one of those episodes (``show=i``; default: the first that succeeded), drawn by
the domain (:func:`moprl_recipes.frames.trajectory_frames`: MuJoCo frames for Hopper, the map
for the maze). It goes to ``<run_dir>/replay_seed<seed>.gif`` unless ``gif=`` says otherwise.
A folder that is not a finished MoP-RL run exits with status 2 and one line saying why.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo frames (Hopper), before mujoco is imported

import torch  # noqa: E402

from moprl import keys  # noqa: E402
from moprl_recipes.run_folder import RunFolderError, cli_main, open_run  # noqa: E402

__all__ = ["episode_states", "main", "replay"]


def episode_states(rollout, index: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The states ``[T + 1, ...]`` (the start, then every next observation) and actions ``[T, A]`` of
    episode ``index`` of a real rollout ``[B, T]``."""
    one = rollout[index]
    states = torch.cat([one.get(keys.OBS)[:1], one.get(keys.NEXT_OBS)], 0)
    return states, one.get(keys.ACTION)


def replay(run_dir: str | Path, episodes: int | None = None, seed: int | None = None,
           gif: str | Path | None = "", show: int | None = None, size: int = 200, fps: float = 10.0,
           threads: int | None = None, allow_unfinished: bool = False) -> dict[str, Any]:
    """Replays a finished run's planner (see the module docstring).

    Args:
        run_dir: the run folder.
        episodes: real episodes to plan (default: the run's ``eval.num_rollouts``).
        seed: the first episode's env seed (default: the run's ``eval.seed``).
        gif: where the GIF goes; ``""`` (default): ``<run_dir>/replay_seed<seed>.gif``; ``None``: no GIF.
        show: the episode the GIF shows (default: the first that succeeded, else 0).
        size: the GIF's side in pixels.
        fps: the GIF's frames a second.
        threads: torch's thread count (default: the run's ``threads``).
        allow_unfinished: replay the latest checkpoint of a run that has not finished.

    Returns:
        ``{"eval/return", "eval/return_std", ["eval/success_rate"], "episodes", "seed",
        "checkpoint_episode", "success" (per episode, if the domain has a rule), "gif", "shown"}``.

    Raises:
        RunFolderError: not a finished MoP-RL run, or bad arguments.
    """
    from moprl.algorithms.evaluation import evaluate_policy
    from moprl_recipes import factories as F
    from moprl_recipes.evaluation_tools import rebuild_env_fn, rebuild_planner
    from moprl_recipes.frames import trajectory_frames, write_gif

    run = open_run(run_dir, need_checkpoint=True, allow_unfinished=allow_unfinished)
    cfg = run.cfg
    if "planner" not in cfg or "reward" not in cfg:
        raise RunFolderError(f"{run.path} is not a MoP-RL run (its config.yaml has no planner): replay plans "
                             "with a MoP-RL run's planner")
    if not (run.path / "world" / "dynamics.pt").is_file():
        raise RunFolderError(f"{run.path / 'world'} holds no dynamics.pt: the run's world (the link to its "
                             "exploration data and dynamics fit) is missing; copy the world with the run folder")
    episodes = int(cfg.eval.num_rollouts if episodes is None else episodes)
    seed = int(cfg.eval.seed if seed is None else seed)
    if episodes < 1:
        raise RunFolderError(f"episodes must be >= 1, got {episodes}")
    if show is not None and not 0 <= show < episodes:
        raise RunFolderError(f"show must be an episode in [0, {episodes - 1}], got {show}")
    torch.set_num_threads(int(cfg.threads if threads is None else threads))

    domain = F.make_domain(cfg)
    planner = rebuild_planner(cfg, run.path, eval_seed=seed)  # seeded as MoPRL.evaluate seeds it: the run's figures
    out, rollout = evaluate_policy(rebuild_env_fn(cfg, planner), planner, episodes, int(cfg.domain.episode_length), seed,
                                   success_fn=domain.success_fn)
    res: dict[str, Any] = {**out, "episodes": episodes, "seed": seed, "checkpoint_episode": run.episode,
                           "gif": None, "shown": None}
    if domain.success_fn is not None:
        res["success"] = [bool(s) for s in domain.success_fn(rollout)]
    if gif is not None:
        if show is None:
            show = res["success"].index(True) if True in res.get("success", []) else 0
        path = Path(gif) if gif != "" else run.path / f"replay_seed{seed}.gif"
        states, _ = episode_states(rollout, show)  # T + 1 frames: the start, then every step
        frames = trajectory_frames(domain, states, size=size)
        res["gif"], res["shown"] = str(write_gif(path, frames, fps=fps)), show
    return res


def _run(args: argparse.Namespace) -> int:
    gif = None if args.gif.lower() in ("none", "false", "off") else args.gif
    res = replay(args.run_dir, args.episodes, args.seed, gif, args.show, args.size, args.fps, args.threads,
                 args.allow_unfinished)
    lead = ([f"success_rate={res['eval/success_rate']:.3f}"] if "eval/success_rate" in res else []) + [
        f"return={res['eval/return']:.3f}"]
    shown = f" (episode {res['shown']})" if res["gif"] else ""
    print(" ".join(lead) + f" episodes={res['episodes']} seed={res['seed']} checkpoint_episode="
          f"{res['checkpoint_episode']} gif={res['gif']}{shown}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m moprl_recipes.replay",
                                description="Replay a finished MoP-RL run's planner in the real env.")
    p.add_argument("--run-dir", required=True, help="the run folder (run_dir=PATH works too)")
    p.add_argument("--episodes", type=int, default=None, help="real episodes (default: the run's eval.num_rollouts)")
    p.add_argument("--seed", type=int, default=None, help="the first episode's env seed (default: the run's eval.seed)")
    p.add_argument("--gif", default="", help="where the GIF goes (default <run_dir>/replay_seed<seed>.gif; none: no GIF)")
    p.add_argument("--show", type=int, default=None, help="the episode the GIF shows (default: the first success)")
    p.add_argument("--size", type=int, default=200, help="the GIF's side in pixels")
    p.add_argument("--fps", type=float, default=10.0, help="the GIF's frames a second")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: the run's)")
    p.add_argument("--allow-unfinished", action="store_true", help="replay a run that has not finished")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    return cli_main(_run, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
