"""Itch: where does a finished run's learned reward peak, and how close do ours and the oracle get?

For each ``itch_seed<k>`` run folder of ``benchmarks/state_domains.py``, re-evaluates on the run's
eval starts (true env):

* **ours**: the run's trained planner (learned reward; a fresh planner RNG, so its return differs a
  little from the run's own eval);
* **oracle**: the same planner and learned dynamics with the true reward (deterministic: equal to
  the page's oracle column);

and reports for each the mean true return, the fraction of steps that earn the scratch bonus
(:func:`~moprl.envs.itch_scratching`) and the mean tip distance over the last 10 steps. It also
reports where the final reward ensemble's mean peaks: the argmax on a grid of tip offsets within
``--extent`` of the itch (step ``--step``), at force 0, and the distance of each training episode's
``t_keep`` start state from the itch (from the run's stored labels).

With ``--refit-inits``, it instead refits the reward offline on each run's stored labels, once per
init seed, as the loop did (one fit per training episode on the labels so far, with the optimiser
kept), with ``--refit`` reward overrides, and reports where each refit peaks. That separates what
the labels pin down from the variance of one fit.

Usage:
    python benchmarks/itch_diagnostics.py --runs runs/sd_mkeep10 --seeds 0 1 2 3 4 5 6 7
    python benchmarks/itch_diagnostics.py --runs runs/sd_mkeep10 --seeds 0 1 --refit-inits 0 1 --refit activation=silu

Final line: ``peak_cm=[...]`` (the learned reward's peak distance per seed, cm); with
``--refit-inits``: ``refit_peak_cm_mean=A within_2cm=B`` (over all refits).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # state_domains: the KEY=VALUE override parser


def refit_reward(cfg, run_dir: Path, init: int):
    """A reward ensemble refit on the run's stored labels as the loop fit it: seeded init (``init``), inputs
    z-scored on the saved exploration data (``reward.normalize_inputs``), one fit per training episode on
    the labels up to it, the optimiser kept."""
    from moprl import keys
    from moprl_recipes import evaluation_tools as ET
    from moprl_recipes import factories as F

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(init)
        reward = F.make_reward(cfg)
    F.fit_reward_inputs(cfg, reward, ET.run_exploration_data(cfg, run_dir)[0])
    pairs = F.make_dataset(run_dir, cfg.planner.horizon).as_tensordict(answered_only=True)
    episode = pairs.get(keys.EPISODE_ID)[:, 0]
    trainer = F.make_reward_trainer(cfg, reward, torch.Generator().manual_seed(init))
    for e in episode.unique(sorted=True):
        trainer.train(pairs[episode <= e])
    return reward.eval()


@torch.no_grad()
def reward_peak(reward, extent: float = 0.1, step: float = 0.005) -> torch.Tensor:
    """The tip offset ``[3]`` (m) where a state-only itch reward ensemble's mean is highest, at force 0."""
    if reward.uses_action:
        raise SystemExit("the reward reads actions; this diagnostic grids states only")
    g = torch.arange(-extent, extent + step / 2, step)
    grid = torch.stack(torch.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    states = torch.cat([grid, torch.zeros(len(grid), 1)], -1)
    return grid[int(reward.members(states).mean(-1).argmax())]


def query_starts(cfg, run_dir: Path) -> list[float]:
    """The mean distance (m) from the itch of each training episode's ``t_keep`` start states (stored labels)."""
    from moprl import keys
    from moprl_recipes import factories as F

    pairs = F.make_dataset(run_dir, cfg.planner.horizon).as_tensordict(sources=["synthetic", "human"])  # not D-REX pairs
    episode = pairs.get(keys.EPISODE_ID)[:, 0]
    dist = pairs.get(keys.START_OBS)[:, 0, :3].norm(dim=-1)
    return [float(dist[episode == e].mean()) for e in episode.unique(sorted=True)]


def closeness(cfg, run_dir: Path, reward_override=None) -> dict[str, float]:
    """:func:`~moprl_recipes.evaluation_tools.policy_stats` of the run's rebuilt planner (or with
    ``reward_override``): the return, the scratch fraction and the final tip distance."""
    from moprl_recipes import evaluation_tools as ET

    return ET.policy_stats(cfg, ET.rebuild_planner(cfg, run_dir, reward_override=reward_override))


def run_config(runs: Path, seed: int, overrides: str = ""):
    """``(run folder, its config with reward overrides)`` of ``runs/itch_seed<seed>``."""
    import state_domains as SD

    run = runs / f"itch_seed{seed}"
    if not (run / "config.yaml").exists():
        raise SystemExit(f"no finished itch run in {run} (config.yaml missing)")
    cfg = OmegaConf.load(run / "config.yaml")
    SD.apply_overrides(cfg, "reward", overrides, "--refit")
    return run, cfg


def refit_peaks(args) -> None:
    """Prints, per seed, the peak distance (cm) of each refit of the reward on the run's labels."""
    print(f"reward refits ({args.refit or 'the run config'}), init seeds {args.refit_inits}", flush=True)
    peaks = []
    for seed in args.seeds:
        run, cfg = run_config(args.runs, seed, args.refit)
        mine = [round(100 * float(reward_peak(refit_reward(cfg, run, i), args.extent, args.step).norm()), 1)
                for i in args.refit_inits]
        peaks += mine
        print(f"seed {seed}: peak {mine} cm", flush=True)
    near = sum(x <= 2.0 for x in peaks) / len(peaks)
    print(f"refit_peak_cm_mean={sum(peaks) / len(peaks):.2f} within_2cm={near:.2f}")


def _fmt(r: dict | None) -> str:
    return "–" if r is None else f"{r['return']:.1f}, {r['scratch_fraction']:.2f}, {100 * r['distance']:.1f} cm"


def main() -> None:
    from moprl_recipes import evaluation_tools as ET

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, required=True, help="a folder of itch_seed<k> run folders")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--extent", type=float, default=0.1, help="the reward grid's half-width (m)")
    p.add_argument("--step", type=float, default=0.005, help="the reward grid's spacing (m)")
    p.add_argument("--peaks-only", action="store_true",
                   help="skip the re-evaluations: the reward peak and the query starts only (seconds per seed)")
    p.add_argument("--refit-inits", type=int, nargs="*", default=None,
                   help="refit the reward on the stored labels once per init seed and report the peaks only")
    p.add_argument("--refit", default="", help="reward overrides for the refits, e.g. activation=silu,weight_decay=0.01")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.refit_inits is not None:
        refit_peaks(args)
        return
    print("| seed | ours: return, scratch, distance | oracle: return, scratch, distance | reward peak | "
          "t_keep start per episode (cm) |", flush=True)
    print("|---|---|---|---|---|")
    peaks = []
    for seed in args.seeds:
        run, cfg = run_config(args.runs, seed)
        ours, oracle = (None, None) if args.peaks_only else (closeness(cfg, run), closeness(cfg, run, ET.oracle_reward(cfg)))
        peak = float(reward_peak(ET.trained_reward(cfg, run)[0], args.extent, args.step).norm()) * 100
        peaks.append(round(peak, 1))
        starts = " ".join(f"{100 * d:.0f}" for d in query_starts(cfg, run))
        print(f"| {seed} | {_fmt(ours)} | {_fmt(oracle)} | {peak:.1f} cm | {starts} |", flush=True)
    print(f"peak_cm={peaks}")


if __name__ == "__main__":
    main()
