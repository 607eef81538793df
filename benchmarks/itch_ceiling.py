"""Itch: is the scripted controller a real ceiling? It against CEM with the true reward on the true simulator.

On the itch page's evaluation starts (``make_env(seed=eval.seed + i)``, the same starts as every itch
row), three policies run on the true env:

* **scripted**: the domain's reference controller (:class:`moprl.envs.ItchReachController`, it reads
  the true state);
* **true-simulator CEM**: the recipe's planner (:class:`moprl.planning.CEMPlanner` with the
  config's ``planner`` settings) planning on copies of the real env's physics
  (:class:`moprl.envs.simulator_env.SimulatorModelEnv`) with the ground-truth reward
  :func:`moprl.envs.itch_reward`, one planner horizon per ``--horizons`` entry;
* **random**: uniform random actions.

The task's ceiling is the better of the scripted controller and the best true-simulator CEM, per
the #25 decision; ``benchmarks/state_domains.py`` normalises against it. Each row reports the
mean true return per episode and the domain's rollout statistics (scratch fraction, contact
fraction, final distance), and the wall clock.

Usage:
    python benchmarks/itch_ceiling.py                          # tuning eval starts (eval.seed 10000)
    python benchmarks/itch_ceiling.py --eval-seed 20000        # the held-out seeds' eval starts (added)
    python benchmarks/itch_ceiling.py --render                 # only rewrite the page from the JSON

Final line: ``itch_scripted_return=A itch_sim_cem_return=B itch_ceiling_return=C`` (the last eval seed run).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.state_domains import compose_cfg  # noqa: E402

OUT_JSON = ROOT / "docs" / "results" / "itch_ceiling.json"
OUT_MD = ROOT / "docs" / "results" / "itch_ceiling.md"
#: The itch page's reduced budget (docs/results/itch_hopper.md): 40-step episodes, planner horizon 8.
DEFAULT_OVERRIDES = ["domain.env.horizon=40", "planner.horizon=8"]


def sim_cem(cfg, horizon: int, progress=None) -> dict:
    """The config's CEM planner with the true reward on the true simulator, one eval start at a time."""
    from tensordict import TensorDict
    from torchrl.envs import TransformedEnv

    from moprl.envs.simulator_env import SimulatorModelEnv, SimulatorState
    from moprl_recipes import factories as F

    domain = F.make_domain(cfg)
    n, T = int(cfg.eval.num_rollouts), int(cfg.domain.episode_length)
    cfg = cfg.copy()
    cfg.planner.horizon = int(horizon)
    rollouts, t0 = [], time.perf_counter()
    for i in range(n):
        env = F.make_env_fn(cfg)(seed=int(cfg.eval.seed) + i)
        env = env.append_transform(SimulatorState()) if isinstance(env, TransformedEnv) else \
            TransformedEnv(env, SimulatorState())
        sim = SimulatorModelEnv(env.base_env, domain.reward_fn)
        planner = F.make_planner(cfg, sim, torch.Generator().manual_seed(int(cfg.eval.seed) + i))
        with torch.no_grad():
            ro = env.rollout(T, planner, break_when_any_done=False)
        rollouts.append(ro.select(("next", "observation"), ("next", "reward")))
        env.close()
        if progress is not None:
            progress(i + 1)
    td = TensorDict.stack(rollouts)
    returns = td.get(("next", "reward")).sum((-2, -1))
    return {"return": float(returns.mean()), "per_start": [round(float(r), 3) for r in returns],
            **domain.rollout_stats(td), "time_s": round(time.perf_counter() - t0, 1)}


def measure(cfg, horizons: list[int]) -> dict:
    from tqdm.auto import tqdm

    from moprl_recipes import evaluation_tools as ET

    out = {"sim_cem": {}}
    for name, fn in (("scripted", ET.scripted_reference), ("random", ET.random_reference)):
        t0 = time.perf_counter()
        out[name] = {**fn(cfg), "time_s": round(time.perf_counter() - t0, 1)}
    for h in horizons:
        with tqdm(total=int(cfg.eval.num_rollouts), desc=f"true-simulator CEM, horizon {h}", unit="episode") as bar:
            out["sim_cem"][str(h)] = sim_cem(cfg, h, progress=lambda k: bar.update(k - bar.n))
    best = max(out["sim_cem"].values(), key=lambda r: r["return"])["return"]
    out["ceiling"] = {"return": max(best, out["scripted"]["return"]),
                      "source": "scripted" if out["scripted"]["return"] >= best else "sim_cem"}
    return out


def ceiling_for(eval_seed: int, episode_length: int, num_rollouts: int, path: Path = OUT_JSON) -> dict | None:
    """The committed ceiling on these eval starts (``None`` if none was measured with this episode length and
    number of eval rollouts): ``{"return", "source", "scripted", "sim_cem", "commit"}``."""
    import json

    if not path.exists():
        return None
    rec = json.loads(path.read_text())["eval_seeds"].get(str(eval_seed))
    if rec is None or rec["config"]["episode_length"] != episode_length or rec["config"]["num_rollouts"] != num_rollouts:
        return None
    m = rec["measured"]
    return {"return": m["ceiling"]["return"], "source": m["ceiling"]["source"], "scripted": m["scripted"]["return"],
            "sim_cem": max(r["return"] for r in m["sim_cem"].values()), "commit": rec["provenance"].get("commit")}


def _f(x, nd=2) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def render(data: dict, analysis: str | None = None) -> str:
    lines = ["# Itch: the task's ceiling", "",
             "Written by `benchmarks/itch_ceiling.py` from `itch_ceiling.json` (committed beside this page); "
             "every figure below is in that file.", ""]
    for ev, rec in sorted(data["eval_seeds"].items()):
        cfg = rec["config"]
        lines += [f"## Eval starts from eval.seed {ev}", "",
                  f"Command: `{rec['provenance'].get('command')}`", "",
                  f"Provenance: {rio.provenance_text(rec['provenance'])}.", "",
                  f"{cfg['num_rollouts']} eval episodes of {cfg['episode_length']} steps; planner "
                  f"{cfg['iterations']} iterations x {cfg['population']} candidates, {cfg['elites']} elites; "
                  f"overrides: `{' '.join(cfg['overrides'])}`.", "",
                  "| policy | mean true return | scratch fraction | contact fraction | final distance (m) | time (s) |",
                  "|---|---|---|---|---|---|"]
        m = rec["measured"]
        rows = [("random actions", m["random"]), ("scripted controller (reads the true state)", m["scripted"])]
        rows += [(f"CEM + true reward on the true simulator, horizon {h}", r) for h, r in m["sim_cem"].items()]
        for name, r in rows:
            lines.append(f"| {name} | {_f(r['return'])} | {_f(r.get('scratch_fraction'), 3)} | "
                         f"{_f(r.get('contact_fraction'), 3)} | {_f(r.get('distance'), 4)} | {_f(r.get('time_s'), 1)} |")
        lines += ["", f"**Ceiling** (the better of the two): {_f(m['ceiling']['return'])} "
                      f"({'the scripted controller' if m['ceiling']['source'] == 'scripted' else 'true-simulator CEM'}).",
                  ""]
        per = [(h, r["per_start"]) for h, r in m["sim_cem"].items()]
        if per:
            lines += ["Per start (true-simulator CEM): " + "; ".join(
                f"horizon {h}: " + ", ".join(_f(v, 1) for v in vals) for h, vals in per) + ".", ""]
    if analysis:
        lines += [analysis.strip("\n"), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eval-seed", type=int, default=rio.TUNING_EVAL_SEED)
    parser.add_argument("--horizons", type=int, nargs="+", default=[8])
    parser.add_argument("--override", action="append", default=[], help="a recipe override (repeatable)")
    parser.add_argument("--out", type=Path, default=OUT_JSON)
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the JSON")
    args = parser.parse_args(argv)
    if args.render:
        with rio.locked_json(args.out) as data:
            rio.write_page(data, args.out, OUT_JSON, render)
        return
    if args.eval_seed not in (rio.TUNING_EVAL_SEED, rio.HELDOUT_EVAL_SEED):
        raise SystemExit(f"--eval-seed must be {rio.TUNING_EVAL_SEED} (tuning) or {rio.HELDOUT_EVAL_SEED} (held-out)")
    torch.set_num_threads(1)
    overrides = [*DEFAULT_OVERRIDES, *args.override, f"eval.seed={args.eval_seed}"]
    cfg = compose_cfg("itch", 0, Path("/nonexistent-run-dir"), overrides)
    prov = rio.provenance(argv)
    measured = measure(cfg, args.horizons)
    rec = {"provenance": prov, "measured": measured,
           "config": {"overrides": overrides, "num_rollouts": int(cfg.eval.num_rollouts),
                      "episode_length": int(cfg.domain.episode_length), "iterations": int(cfg.planner.iterations),
                      "population": int(cfg.planner.population), "elites": int(cfg.planner.elites)}}
    with rio.locked_json(args.out, default={"eval_seeds": {}}) as data:
        data["eval_seeds"][str(args.eval_seed)] = rec
        rio.write_page(data, args.out, OUT_JSON, render)
    best = max(r["return"] for r in measured["sim_cem"].values())
    print(f"itch_scripted_return={measured['scripted']['return']:.2f} itch_sim_cem_return={best:.2f} "
          f"itch_ceiling_return={measured['ceiling']['return']:.2f}")


if __name__ == "__main__":
    main()
