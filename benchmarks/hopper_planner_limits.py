"""Hopper: is the backflip limited by the learned dynamics or by the planner?

Plans with the same :class:`~moprl.planning.CEMPlanner` and the true backflip
reward (:class:`~moprl.models.OracleReward` around
:func:`~moprl.envs.ground_truth.hopper_backflip_reward`) on two models of the
dynamics, and counts the eval episodes with a full backward rotation on the
true env (the same eval starts as ``benchmarks/state_domains.py``):

* **simulator**: the true MuJoCo Hopper stepped from each imagined
  observation (:class:`SimulatorDynamics`; ``qpos = [0, ob[0:5]]``,
  ``qvel = ob[5:11]``, 12 physics steps). It is exact except where the
  observation clips a velocity at ±10, and it is slow (a Python loop over the
  population);
* **learned**: the ``dynamics.pt`` of each finished run folder given
  (``runs/<name>/hopper_seed<k>``, as ``benchmarks/state_domains.py`` writes
  them).

The planner settings are those of the run's config, with ``--planner``
overrides (e.g. ``horizon=20``). With ``--refit`` (dynamics overrides, e.g.
``epochs=100``), each run's dynamics is first refit on its saved exploration
data (``exploration_buffer/``) with its config's dynamics settings and the
overrides; nothing else of the run changes.

Usage:
    python benchmarks/hopper_planner_limits.py --runs runs/sd_hop300 --seeds 0 1 2 3 --planner horizon=20,to_episode_end=true
    python benchmarks/hopper_planner_limits.py --runs runs/sd_hop300 --seeds 0 --simulator-only --episodes 4
    python benchmarks/hopper_planner_limits.py --runs runs/sd_hop300 --seeds 0 1 2 3 4 --learned-only --refit epochs=100

Final line: ``simulator_backflip_rate=A learned_backflip_rate=B`` (B: the mean over the seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from torch import nn  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # state_domains: the KEY=VALUE override parser


class SimulatorDynamics(nn.Module):
    """The true Hopper dynamics as a ``predict(obs, action)`` model (one MuJoCo copy, a Python loop).

    Args:
        env_kwargs: :class:`~moprl.envs.hopper.HopperBackflipEnv` options (gravity, frame skip, ...).
    """

    def __init__(self, **env_kwargs) -> None:
        super().__init__()
        from moprl.envs.hopper import HopperBackflipEnv

        self._env = HopperBackflipEnv(**env_kwargs)
        self._sim = self._env.unwrapped
        self.obs_dim, self.action_dim = 11, 3

    @torch.no_grad()
    def predict(self, obs: torch.Tensor, action: torch.Tensor, generator=None) -> tuple[torch.Tensor, torch.Tensor]:
        flat_obs = obs.reshape(-1, 11).double().numpy()
        flat_act = action.expand(*obs.shape[:-1], 3).reshape(-1, 3).double().numpy()
        out = np.empty_like(flat_obs)
        sim = self._sim
        for i in range(flat_obs.shape[0]):
            sim.set_state(np.concatenate([[0.0], flat_obs[i, :5]]), flat_obs[i, 5:])
            sim.do_simulation(flat_act[i], sim.frame_skip)
            out[i] = sim._get_obs()
        nxt = torch.from_numpy(out).to(obs.dtype).reshape(obs.shape)
        return nxt, torch.zeros_like(nxt)


def refit_dynamics(cfg, run_dir: Path, seed: int):
    """A new dynamics model fit on the run's saved exploration data with ``cfg.dynamics``; (model, metrics)."""
    from moprl_recipes import evaluation_tools as ET
    from moprl_recipes import factories as F

    data, _ = ET.run_exploration_data(cfg, run_dir)
    with torch.random.fork_rng(devices=[]):  # the weight init: seeded, and the caller's RNG untouched
        torch.manual_seed(seed)
        model = F.make_dynamics(cfg)
    metrics = F.make_dynamics_trainer(cfg, model, torch.Generator().manual_seed(seed)).train(data)
    return model.eval(), {k: float(v) for k, v in metrics.items()}


def backflip_rate(cfg, run_dir: Path, dynamics, episodes: int) -> tuple[float, float, list[int]]:
    """Plans with ``dynamics`` and the true reward; (backflip rate, mean true return, rotations per episode)."""
    from moprl import keys
    from moprl.algorithms.evaluation import evaluate_policy
    from moprl.envs.ground_truth import hopper_rotations
    from moprl_recipes import evaluation_tools as ET
    from moprl_recipes import factories as F

    planner = ET.rebuild_planner(cfg, run_dir, reward_override=ET.oracle_reward(cfg), dynamics_override=dynamics)
    out, td = evaluate_policy(F.make_env_fn(cfg), planner, episodes, cfg.domain.episode_length, cfg.eval.seed)
    rot = hopper_rotations(td[keys.OBS], td[keys.NEXT_OBS])
    return float((rot >= 1).float().mean()), out["eval/return"], [int(r) for r in rot]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, required=True, help="a folder of hopper_seed<k> run folders")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--planner", default="", help="planner overrides, e.g. horizon=20,iterations=5")
    p.add_argument("--refit", default="", help="dynamics overrides; refit each run's dynamics first, e.g. epochs=100")
    p.add_argument("--episodes", type=int, default=8, help="eval episodes per model")
    p.add_argument("--simulator-only", action="store_true")
    p.add_argument("--learned-only", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    args = p.parse_args()
    torch.set_num_threads(1)
    import state_domains as SD

    def config(seed: int):
        run = args.runs / f"hopper_seed{seed}"
        if not (run / "config.yaml").exists():
            raise SystemExit(f"no finished Hopper run in {run} (config.yaml missing)")
        cfg = OmegaConf.load(run / "config.yaml")
        SD.apply_overrides(cfg, "planner", args.planner, "--planner")
        SD.apply_overrides(cfg, "dynamics", args.refit, "--refit")
        return run, cfg

    run0, cfg0 = config(args.seeds[0])
    planner = {k: cfg0.planner.get(k, False) for k in ("iterations", "population", "elites", "horizon", "to_episode_end")}
    print(f"planner {planner}, {args.episodes} eval episodes from seed {cfg0.eval.seed}", flush=True)
    res: dict = {"planner": planner, "refit": args.refit or None, "episodes": args.episodes, "learned": {}}
    if not args.learned_only:
        t0 = time.perf_counter()
        rate, ret, rot = backflip_rate(cfg0, run0, SimulatorDynamics(**dict(cfg0.domain.env)), args.episodes)
        res["simulator"] = {"backflip_rate": rate, "return": ret, "rotations": rot,
                            "seconds": round(time.perf_counter() - t0, 1)}
        print(f"simulator: backflip rate {rate:.3f}, return {ret:.1f}, rotations {rot}", flush=True)
    if not args.simulator_only:
        for seed in args.seeds:
            run, cfg = config(seed)
            dynamics, fit = refit_dynamics(cfg, run, seed) if args.refit else (None, None)
            if fit is not None:
                print(f"refit (seed {seed}): val one-step RMSE {fit['val/one_step_rmse']:.3f}, "
                      f"{fit['train/epochs']:.0f} epochs", flush=True)
            rate, ret, rot = backflip_rate(cfg, run, dynamics, args.episodes)
            res["learned"][seed] = {"backflip_rate": rate, "return": ret, "rotations": rot, "refit": fit}
            print(f"learned (seed {seed}): backflip rate {rate:.3f}, return {ret:.1f}, rotations {rot}", flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(res, indent=2))
    sim = res.get("simulator", {}).get("backflip_rate", float("nan"))
    learned = [v["backflip_rate"] for v in res["learned"].values()]
    mean = sum(learned) / len(learned) if learned else float("nan")
    print(f"simulator_backflip_rate={sim:.3f} learned_backflip_rate={mean:.3f}")


if __name__ == "__main__":
    main()
