"""Itch: which exploration reaches the behaviour the reward is about, and what the dynamics then allow.

For each setting (an exploration and dynamics choice, given as recipe overrides) and seed, it makes
or finds the world a MoP-RL run of those settings would use
(:func:`moprl_recipes.worlds.build_world`, under ``--worlds``) and reports:

* **coverage** of the exploration data: the fraction of steps with a contact force at the itch, in
  the itch zone (tip within the itch radius), earning the scratch bonus, and with the tip touching
  anything (the tip's own touch sensor), with the exploration's and the fit's wall clock;
* **open-loop error** of the dynamics on a fixed test set (``--test-episodes`` trajectories of the
  scripted controller with Gaussian action noise ``--test-noise``, from the page's eval starts
  shifted by 1000): the RMSE of the tip offset (cm) and of the force (N) after 1, 10 and 40 model
  steps fed back on themselves, over every start time that fits;
* **the oracle**: CEM with the true reward on the world's dynamics, evaluated on the page's eval
  starts, and its gain over random actions as a fraction of the task ceiling's
  (``docs/results/itch_ceiling.json``: the better of the scripted controller and CEM on the true
  simulator, on the same starts), the #25 goal being at least 0.8.

Usage:
    python benchmarks/itch_exploration.py --setting "random 12" --seeds 0 --override exploration.method=random \\
        --override exploration.num_trajectories=12 --worlds ~/runs/worlds
    python benchmarks/itch_exploration.py --render      # only rewrite the page from the JSON

Final line: ``oracle_task_normalized=A contact_fraction=B`` (means over the seeds just run).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.itch_ceiling import DEFAULT_OVERRIDES  # noqa: E402
from benchmarks.itch_ceiling import OUT_JSON as CEILING_JSON  # noqa: E402
from benchmarks.state_domains import compose_cfg  # noqa: E402

OUT_JSON = ROOT / "docs" / "results" / "itch_exploration.json"
HORIZONS = (1, 10, 40)


def test_set(cfg, episodes: int, noise: float):
    """Noisy scripted trajectories ``[N, T]`` from eval starts ``eval.seed + 1000 + i`` (no StepCounter)."""
    from tensordict import TensorDict

    from moprl import keys
    from moprl_recipes import factories as F

    ctrl = F.make_domain(cfg).reference_policy()
    gen = torch.Generator().manual_seed(int(cfg.eval.seed) + 1000)

    def policy(td):
        ctrl(td)
        a = td.get(keys.ACTION)
        return td.set(keys.ACTION, (a + noise * torch.randn(a.shape, generator=gen)).clamp(-1.0, 1.0))

    make_env = F.make_env_fn(cfg, count_steps=False)
    out = []
    for i in range(episodes):
        env = make_env(seed=int(cfg.eval.seed) + 1000 + i)
        out.append(env.rollout(int(cfg.domain.episode_length), policy, break_when_any_done=False))
        env.close()
    return TensorDict.stack(out).select(keys.OBS, keys.ACTION, keys.NEXT_OBS)


@torch.no_grad()
def open_loop(dynamics, data, horizons=HORIZONS) -> dict[str, float]:
    """RMSE of the tip offset (cm) and the force (N) after ``h`` fed-back steps, over every start time."""
    from moprl import keys

    obs, act, nxt = data.get(keys.OBS), data.get(keys.ACTION), data.get(keys.NEXT_OBS)
    T = obs.shape[1]
    out = {}
    for h in horizons:
        if h > T:
            continue
        starts = range(T - h + 1)
        x = torch.cat([obs[:, t] for t in starts])
        for k in range(h):
            x = dynamics.predict(x, torch.cat([act[:, t + k] for t in starts]))[0]
        err = x - torch.cat([nxt[:, t + h - 1] for t in starts])
        out[f"pos_cm_{h}"] = round(float(err[:, :3].pow(2).sum(-1).mean().sqrt()) * 100, 3)
        out[f"force_n_{h}"] = round(float(err[:, 3].pow(2).mean().sqrt()), 3)
    return out


def coverage(data) -> dict[str, float]:
    from moprl import keys
    from moprl.envs.ground_truth import ITCH_RADIUS, itch_scratching

    nxt = data.get(keys.NEXT_OBS)
    out = {"contact_fraction": float((nxt[..., 3] > 0).float().mean()),
           "itch_zone_fraction": float((nxt[..., :3].norm(dim=-1) < ITCH_RADIUS).float().mean()),
           "scratch_fraction": float(itch_scratching(nxt).float().mean())}
    tip = data.get((keys.NEXT, keys.TIP_FORCE), None)
    if tip is not None:
        out["tip_contact_fraction"] = float((tip > 0).float().mean())
    return {k: round(v, 5) for k, v in out.items()}


def ceiling(eval_seed: int) -> dict | None:
    if not CEILING_JSON.exists():
        return None
    rec = json.loads(CEILING_JSON.read_text())["eval_seeds"].get(str(eval_seed))
    return None if rec is None else {"return": rec["measured"]["ceiling"]["return"],
                                     "random": rec["measured"]["random"]["return"],
                                     "source": rec["measured"]["ceiling"]["source"]}


def measure(cfg, test) -> dict:
    from moprl_recipes import evaluation_tools as ET
    from moprl_recipes import factories as F
    from moprl_recipes.worlds import build_world

    t0 = time.perf_counter()
    world, transitions = build_world(cfg)
    made = time.perf_counter() - t0
    data = transitions[: len(transitions)]
    dynamics = world.dynamics.eval()
    model_env = F.make_model_env(cfg, dynamics, ET.oracle_reward(cfg), None, F.make_domain(cfg).action_spec())
    planner = F.make_planner(cfg, model_env, torch.Generator().manual_seed(int(cfg.eval.seed)))
    t1 = time.perf_counter()
    oracle = ET.policy_stats(cfg, planner)
    m = world.metrics
    return {"coverage": coverage(data), "transitions": len(transitions), "env_steps": world.env_steps,
            "time_s": {"exploration": m.get("time/exploration_s"), "dynamics_fit": m.get("time/dynamics_fit_s"),
                       "world_here": round(made, 1), "oracle_eval": round(time.perf_counter() - t1, 1)},
            "open_loop": open_loop(dynamics, test), "oracle": {k: round(v, 4) for k, v in oracle.items()},
            "world": str(world.path)}


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return statistics.fmean(xs) if xs else None


def render(data: dict, analysis: str | None = None) -> str:
    def f(x, nd=3):
        return "–" if x is None else f"{x:.{nd}f}"

    def err(x):  # a diverged open-loop error reads as 1.7e+18, not as 19 digits
        return "–" if x is None else f"{x:.1e}" if abs(x) >= 1e4 else f"{x:.2f}"

    ceil = data.get("ceiling")

    def share(oracle):  # the oracle's gain over random actions as a fraction of the ceiling's
        return None if ceil is None or oracle is None else (oracle - ceil["random"]) / (ceil["return"] - ceil["random"])

    lines = ["# Itch: exploration coverage, open-loop error and the oracle", "",
             "Written by `benchmarks/itch_exploration.py` from `itch_exploration.json` (committed beside this "
             "page); every figure below is in that file. Means over the seeds listed; tuning seeds only.", "",
             "The oracle plans with CEM and the true reward on the setting's learned dynamics; *oracle / ceiling* "
             "is its gain over random actions as a fraction of the task ceiling's (`itch_ceiling.md`), the "
             "#25 goal being at least 0.8. Open-loop errors are on noisy scripted trajectories "
             "(`test_set` in the script).", "",
             *([f"Ceiling {ceil['return']:.2f} ({'the scripted controller' if ceil['source'] == 'scripted' else 'true-simulator CEM'}), "
                f"random actions {ceil['random']:.2f}, on the same eval starts.", ""] if ceil else
               ["No ceiling was measured on these eval starts yet (`benchmarks/itch_ceiling.py`).", ""]),
             "| setting | seeds | env steps | itch contact | itch zone | scratch | tip contact | explore (s) | fit (s) "
             "| pos err 1 / 10 / 40 (cm) | force err 1 / 10 / 40 (N) | oracle return | oracle scratch | oracle / ceiling |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in data["settings"].items():
        runs = list(s["runs"].values())
        seeds = ", ".join(s["runs"])

        def mean(path, runs=runs):
            vals = []
            for r in runs:
                v = r
                for p in path:
                    v = None if v is None else v.get(p)
                vals.append(v)
            return _mean(vals)

        ol = lambda kind: " / ".join(err(mean(("open_loop", f"{kind}_{h}"))) for h in HORIZONS)  # noqa: E731
        lines.append(
            f"| {name} | {seeds} | {f(mean(('env_steps',)), 0)} | {f(mean(('coverage', 'contact_fraction')), 4)} | "
            f"{f(mean(('coverage', 'itch_zone_fraction')), 4)} | {f(mean(('coverage', 'scratch_fraction')), 4)} | "
            f"{f(mean(('coverage', 'tip_contact_fraction')), 4)} | {f(mean(('time_s', 'exploration')), 0)} | "
            f"{f(mean(('time_s', 'dynamics_fit')), 0)} | {ol('pos_cm')} | {ol('force_n')} | "
            f"{f(mean(('oracle', 'return')), 2)} | {f(mean(('oracle', 'scratch_fraction')), 3)} | "
            f"{f(share(mean(('oracle', 'return'))), 3)} |")
    lines += ["", "Settings (recipe overrides on top of the page's reduced budget "
              f"`{' '.join(DEFAULT_OVERRIDES)}`):", ""]
    for name, s in data["settings"].items():
        lines.append(f"- **{name}**: `{' '.join(s['overrides']) or '(none)'}`; command `{s['provenance'].get('command')}`; "
                     f"{rio.provenance_text(s['provenance'])}.")
    lines.append("")
    if analysis:
        lines += [analysis.strip("\n"), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setting", help="the setting's name on the page")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--override", action="append", default=[], help="a recipe override (repeatable)")
    parser.add_argument("--worlds", type=Path, default=ROOT / "runs" / "worlds", help="the worlds folder")
    parser.add_argument("--test-episodes", type=int, default=16)
    parser.add_argument("--test-noise", type=float, default=0.5)
    parser.add_argument("--out", type=Path, default=OUT_JSON)
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the JSON")
    args = parser.parse_args(argv)
    if args.render:
        with rio.locked_json(args.out) as data:
            data["ceiling"] = ceiling(rio.TUNING_EVAL_SEED)
            rio.write_page(data, args.out, OUT_JSON, render)
        return
    if not args.setting:
        raise SystemExit("--setting NAME is required (or --render)")
    rio.check_split(args.seeds)
    if rio.split_of(args.seeds[0]) != "tuning":
        raise SystemExit("this study tunes the exploration: tuning seeds only")
    prov = rio.provenance(argv)
    results = {}
    for seed in args.seeds:
        overrides = [*DEFAULT_OVERRIDES, *args.override, f"worlds_dir={args.worlds.expanduser()}",
                     f"eval.seed={rio.TUNING_EVAL_SEED}"]
        cfg = compose_cfg("itch", seed, Path("/nonexistent-run-dir"), overrides)
        test = test_set(cfg, args.test_episodes, args.test_noise)
        rec = measure(cfg, test)
        results[str(seed)] = rec
        print(json.dumps({"seed": seed, **rec}), file=sys.stderr, flush=True)
        with rio.locked_json(args.out, default={"settings": {}}) as data:
            s = data["settings"].setdefault(args.setting, {"overrides": args.override, "runs": {}})
            if s["overrides"] != args.override:
                raise SystemExit(f"setting {args.setting!r} was run with {s['overrides']}, not {args.override}")
            s["provenance"] = prov
            s["test_set"] = {"episodes": args.test_episodes, "noise": args.test_noise}
            s["runs"][str(seed)] = rec
            data["ceiling"] = ceiling(rio.TUNING_EVAL_SEED)
            rio.write_page(data, args.out, OUT_JSON, render)
    ceil = ceiling(rio.TUNING_EVAL_SEED)
    norm = None if ceil is None else _mean([(r["oracle"]["return"] - ceil["random"]) / (ceil["return"] - ceil["random"])
                                            for r in results.values()])
    contact = _mean([r["coverage"]["contact_fraction"] for r in results.values()])
    print(f"oracle_task_normalized={'nan' if norm is None else f'{norm:.3f}'} contact_fraction={contact:.4f}")


if __name__ == "__main__":
    main()
