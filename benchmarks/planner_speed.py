"""Planning quality against time: TorchRL's stock CEMPlanner, moprl's CEM, and moprl's iCEM options.

Usage:
    python benchmarks/planner_speed.py [--seeds 0 1 2] [--threads 1] [--write] [--quick]

Every setting plans at the paper's maze settings (horizon 30, 5 iterations, elites 10 % of
the population, 3x512 SiLU dynamics, a reward ensemble of 3 members of 3x512 SELU): stock CEM
and ours at population 200 with 20 elites, and ours with the iCEM options
(``--noise-beta``, ``--keep-elites``, ``--decay`` with iCEM's floor of twice the elites,
``--return-best``, ``--warm-start``) at each of ``--icem-populations``. Per setting:

* **ms per call**: the median over ``--calls`` calls from one start state (B=1), the
  settings interleaved so that load on the machine hits them alike; random weights (seed
  of the first ``--seeds``) shared by all planners through one set of modules.
* **model-return quality**: the model return of the plan each planner executes (its final
  mean; with ``return_best`` the best sequence seen; stock's final mean rebuilt from its last
  rollout) averaged over ``--starts`` fixed start states planned in one call, on random
  weights per seed, normalised as ``(R - R_random) / (R_stock - R_random)`` (random-weight
  returns have an arbitrary sign and offset; ``R_random`` is uniform random actions), then
  averaged over seeds.
* **closed-loop true cost**: ``--episodes`` real Maze-LowDim episodes (coarse stepping,
  starts from ``eval.seed`` 10000 on) per seed, planned on dynamics learned from random
  exploration (``--trajectories``, fitted once per seed and cached under ``--cache``) with
  the true cost as the reward (``OracleReward(maze_reward)``), all episodes' states in one
  planner call per step. The summed true cost per episode is pooled over seeds (mean and a
  95 % bootstrap interval, ``benchmarks/results_io.summarize``) with the success count.

``ours`` is the cheapest of our settings whose quality is >= 0.99 and whose closed-loop cost
is within noise of stock's (``results_io.within_noise``) or lower. ``--write`` stores
``docs/results/planner_speed.json`` (commit, command, seeds, threads, wall clock) and renders
its tables into ``docs/components/planning.md`` and ``docs/benchmarks.md`` (section
``planner_speed``); ``--render`` re-renders from the JSON. The last line is
``stock_ms=X ours_ms=Y speedup=S quality_ratio=Q``.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.modules.planners import CEMPlanner as StockCEMPlanner

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.doc_sections import write_section  # noqa: E402
from moprl import keys  # noqa: E402
from moprl.envs.model_env import LearnedModelEnv  # noqa: E402
from moprl.planning import CEMPlanner  # noqa: E402
from moprl.planning.icem import population_schedule, round_half_up  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "planner_speed.json"
PAGES = (ROOT / "docs" / "components" / "planning.md", ROOT / "docs" / "benchmarks.md")
SECTION = "planner_speed"
OBS_DIM, ACT_DIM, F_MAX = 2, 2, 2.0
QUALITY_MIN = 0.99
PRESET = ROOT / "moprl_recipes" / "conf" / "planner" / "icem.yaml"


# ------------------------------------------------------------------------------------------- settings


def settings(args) -> list[dict]:
    """The planners compared: stock, ours CEM, ours iCEM at each population."""
    k, e = args.population, args.elites
    rows = [{"name": f"stock CEM {k}", "kind": "stock", "population": k, "elites": e, "options": {}},
            {"name": f"ours CEM {k}", "kind": "ours", "population": k, "elites": e, "options": {}}]
    icem = [(kk, args.noise_beta, f"ours iCEM {kk}") for kk in args.icem_populations]
    if args.extra_beta is not None:  # the preset's population with coloured noise, to show what it does
        icem.append((args.preset_population, args.extra_beta, f"ours iCEM {args.preset_population} β={args.extra_beta:g}"))
    for kk, beta, name in icem:
        ee = max(2, round_half_up(kk * e / k))
        opts = {"noise_beta": beta, "keep_elites": args.keep_elites, "population_decay": args.decay,
                "min_population": min(2 * ee, kk), "return_best": args.return_best, "warm_start": args.warm_start}
        rows.append({"name": name, "kind": "ours", "population": kk, "elites": ee, "options": opts})
    for r in rows:
        o = r["options"]
        r["population_sizes"] = [p for p, _ in population_schedule(
            r["population"], r["elites"], args.iterations, o.get("population_decay", 1.0), o.get("min_population"))]
    return rows


def make_planner(row: dict, env, args, seed: int, horizon: int | None = None):
    """A fresh planner for ``row`` (stock draws from torch's global RNG, seeded here)."""
    torch.manual_seed(seed)
    h = args.horizon if horizon is None else horizon
    if row["kind"] == "stock":
        return StockCEMPlanner(env, h, args.iterations, row["population"], row["elites"])
    return CEMPlanner(env, h, args.iterations, row["population"], row["elites"],
                      generator=torch.Generator().manual_seed(seed), **row["options"])


class CapturingEnv(LearnedModelEnv):
    """Remembers the actions and rewards of its last rollout (to rebuild stock's final plan)."""

    def rollout(self, *args, **kwargs):
        out = super().rollout(*args, **kwargs)
        self.last_actions = kwargs["policy"].actions
        self.last_reward = out[keys.NEXT_REWARD][..., 0]
        return out


def executed_plan(planner, env: CapturingEnv, td: TensorDict) -> torch.Tensor:
    """The sequence ``[B, H, A]`` a planner executes the first step of."""
    if isinstance(planner, CEMPlanner):
        return planner.plan(td)
    planner(td)
    idx = env.last_reward.sum(-1).topk(planner.top_k, dim=-1).indices  # stock: the mean of its last top-k
    acts = env.last_actions
    return acts.gather(1, idx[..., None, None].expand(*idx.shape, *acts.shape[-2:])).mean(1)


def paper_models(seed: int) -> tuple[nn.Module, nn.Module]:
    from moprl.models import DynamicsModel, RewardEnsemble

    torch.manual_seed(seed)
    dyn = DynamicsModel(OBS_DIM, ACT_DIM, num_cells=512, depth=3, activation=nn.SiLU)
    rew = RewardEnsemble(OBS_DIM, None, num_members=3, num_cells=512, depth=3, activation=nn.SELU)
    return dyn.eval(), rew.eval()


def start_states(n: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(1234)
    return torch.stack([torch.empty(n).uniform_(-0.22, -0.13, generator=g),
                        torch.empty(n).uniform_(-0.25, 0.25, generator=g)], -1)


def timed(fn) -> float:
    t0 = time.perf_counter()
    with torch.no_grad():
        fn()
    return (time.perf_counter() - t0) * 1e3


# ------------------------------------------------------------------------------------------- measurements


def measure_speed(rows: list[dict], args) -> None:
    dyn, rew = paper_models(args.seeds[0])
    spec = Bounded(-F_MAX, F_MAX, shape=(ACT_DIM,))
    env = CapturingEnv(dyn, rew, spec, obs_dim=OBS_DIM)
    planners = [make_planner(r, env, args, args.seeds[0]) for r in rows]
    td = TensorDict({keys.OBS: start_states(1)}, batch_size=[1])
    for p in planners:
        p(td.clone())  # warm-up
    times = [[] for _ in rows]
    for _ in range(args.calls):
        for i, p in enumerate(planners):
            times[i].append(timed(lambda p=p: p(td.clone())))
    for r, t, p in zip(rows, times, planners, strict=True):
        r["ms"], r["ms_calls"] = statistics.median(t), t
        if isinstance(p, CEMPlanner):  # sequences evaluated per call (carried elites included)
            r["samples_per_call"] = p.model_steps / (args.horizon * (args.calls + 1))
        else:
            r["samples_per_call"] = float(args.population * args.iterations)


def measure_quality(rows: list[dict], args) -> dict:
    starts = start_states(args.starts)
    spec = Bounded(-F_MAX, F_MAX, shape=(ACT_DIM,))
    random_returns = []
    for r in rows:
        r["model_return"], r["quality_per_seed"] = [], []
    for seed in args.seeds:
        dyn, rew = paper_models(seed)
        env = CapturingEnv(dyn, rew, spec, obs_dim=OBS_DIM)
        td = TensorDict({keys.OBS: starts.clone()}, batch_size=[args.starts])
        g = torch.Generator().manual_seed(seed)
        rand = torch.empty(args.starts, 256, args.horizon, ACT_DIM).uniform_(-F_MAX, F_MAX, generator=g)
        with torch.no_grad():
            r_rand = env.imagine(starts, rand)[1].sum(-1).mean().item()
            for r in rows:
                plan = executed_plan(make_planner(r, env, args, seed), env, td.clone())
                r["model_return"].append(env.imagine(starts, plan)[1].sum(-1).mean().item())
        random_returns.append(r_rand)
        stock = rows[0]["model_return"][-1]
        for r in rows:
            r["quality_per_seed"].append((r["model_return"][-1] - r_rand) / (stock - r_rand))
    for r in rows:
        r["quality"] = statistics.mean(r["quality_per_seed"])
    return {"random_return": random_returns}


def maze_physics_version() -> int:
    """The physics version of the Maze-LowDim env the closed loop runs (``MazeEnv``'s default)."""
    from moprl.envs.maze import MazeEnv

    return MazeEnv(stepping="coarse").physics_version


def learned_dynamics(seed: int, args) -> nn.Module:
    """Dynamics (``--dyn-depth`` x ``--dyn-cells`` SiLU) fitted on random Maze-LowDim data, cached per config."""
    from moprl.envs.maze import MazeEnv
    from moprl.models import DynamicsModel, DynamicsTrainer
    from moprl.pretrain.exploration import collect_random

    phys = maze_physics_version()  # a model fitted on other physics is another model
    name = f"maze_dyn_seed{seed}_traj{args.trajectories}_ep{args.epochs}_{args.dyn_depth}x{args.dyn_cells}_phys{phys}.pt"
    path = Path(args.cache) / name
    if path.exists():
        return DynamicsModel.load(path).eval()
    torch.manual_seed(seed)
    buffer, _ = collect_random(MazeEnv(seed=seed, stepping="coarse"), num_trajectories=args.trajectories, seed=seed)
    dyn = DynamicsModel(2, 2, num_cells=args.dyn_cells, depth=args.dyn_depth, activation=nn.SiLU)
    DynamicsTrainer(dyn, lr=1e-3, weight_decay=1e-4, epochs=args.epochs, batch_size=256,
                    generator=torch.Generator().manual_seed(seed)).train(buffer)
    path.parent.mkdir(parents=True, exist_ok=True)
    dyn.save(path)
    return dyn.eval()


def closed_loop(planner, n: int, eval_seed: int) -> tuple[list[float], list[bool], float]:
    """``n`` real episodes in one batch: summed true cost and success per episode, ms per planner call."""
    from torchrl.envs import SerialEnv

    from moprl.envs.ground_truth import maze_cost, maze_success
    from moprl.envs.maze import MazeEnv

    make = functools.partial(MazeEnv, stepping="coarse")
    env = SerialEnv(n, make, create_env_kwargs=[{"seed": eval_seed + i} for i in range(n)])
    env.set_seed(eval_seed)
    if isinstance(planner, CEMPlanner):
        planner.reset_warm_start()
    steps = MazeEnv(stepping="coarse").horizon
    t0 = time.perf_counter()
    with torch.no_grad():
        td = env.rollout(steps, planner, break_when_any_done=False)
    ms = (time.perf_counter() - t0) * 1e3 / steps
    env.close()
    states = td.get(keys.NEXT_OBS)
    return maze_cost(states).sum(-1).tolist(), maze_success(states[:, -1]).tolist(), ms


def measure_closed_loop(rows: list[dict], args) -> None:
    from moprl.envs.ground_truth import maze_reward
    from moprl.envs.maze import MazeEnv
    from moprl.models.oracle import OracleReward

    for r in rows:
        r["closed_loop"] = {"costs": [], "success": [], "ms_per_step": []}
    for seed in args.closed_loop_seeds:
        dyn = learned_dynamics(seed, args)
        env = LearnedModelEnv(dyn, OracleReward(maze_reward), MazeEnv(stepping="coarse").action_spec, obs_dim=2)
        for r in rows:
            planner = make_planner(r, env, args, seed, args.closed_horizon)
            cost, ok, ms = closed_loop(planner, args.episodes, rio.TUNING_EVAL_SEED)
            c = r["closed_loop"]
            c["costs"] += cost
            c["success"] += ok
            c["ms_per_step"].append(ms)
            print(f"  closed loop seed {seed} {r['name']:<16} cost {statistics.mean(cost):.3f} "
                  f"success {sum(ok)}/{len(ok)} ({ms:.0f} ms per call of B={args.episodes})", flush=True)
    for r in rows:
        r["closed_loop"]["summary"] = rio.summarize(r["closed_loop"]["costs"])


def choose(rows: list[dict], with_closed_loop: bool) -> dict:
    stock = rows[0]
    for r in rows:
        ok = r["quality"] >= QUALITY_MIN
        if with_closed_loop:
            a, b = r["closed_loop"]["summary"], stock["closed_loop"]["summary"]
            ok = ok and (a["mean"] <= b["mean"] or bool(rio.within_noise(a, b)))
        r["qualifies"] = r["kind"] == "ours" and ok
    ours = min((r for r in rows if r["qualifies"]), key=lambda r: r["ms"], default=rows[1])
    return {"ours": ours["name"], "stock_ms": stock["ms"], "ours_ms": ours["ms"],
            "speedup": stock["ms"] / ours["ms"], "quality_ratio": ours["quality"]}


# ------------------------------------------------------------------------------------------- pages


def final_line(final: dict) -> str:
    return (f"stock_ms={final['stock_ms']:.1f} ours_ms={final['ours_ms']:.1f} speedup={final['speedup']:.2f} "
            f"quality_ratio={final['quality_ratio']:.4f}")


def render(record: dict) -> str:
    """The ``planner_speed`` section of the planning and benchmarks pages, from the JSON."""
    s, cl = record["settings"], record.get("closed_loop_settings")
    icem = next((r["options"] for r in record["rows"] if r["options"]), {})
    lines = [
        f"`{record['provenance']['command']}` ({rio.provenance_text(record['provenance'])}; torch threads "
        f"{record['threads']}; seeds {', '.join(map(str, record['seeds']))}, tuning split; wall clock "
        f"{record['wall_clock_s'] / 60:.0f} min).",
        "",
        f"Horizon {s['horizon']}, {s['iterations']} iterations, elites 10 % of the population; 3×512 dynamics and "
        f"a 3-member 3×512 reward ensemble. iCEM rows: noise β {icem.get('noise_beta')}, keep elites "
        f"{icem.get('keep_elites')}, population decay {icem.get('population_decay')} (floor: twice the elites), "
        f"return best {icem.get('return_best')}, warm start {icem.get('warm_start')}. Model-return quality: "
        f"{s['starts']} start states per seed on random weights, normalised to stock = 1 and random actions = 0."
        + ("" if cl is None else f" Closed loop: {cl['episodes']} Maze-LowDim episodes per seed (seeds "
           f"{', '.join(map(str, cl['seeds']))}) from eval.seed {cl['eval_seed']} (coarse stepping, maze physics "
           f"v{cl.get('physics_version', 1)}), planning "
           f"horizon {cl['horizon']}, {cl['dynamics'].replace('x', '×')} dynamics learned from {cl['trajectories']} "
           f"random trajectories ({cl['epochs']} epochs), the true cost as the planning reward; cost summed per "
           "episode, mean [95 % bootstrap interval] over all episodes."),
        "",
        "| planner | population per iteration | sequences per call | ms per call (B=1) | × vs stock | "
        "model-return quality | closed-loop true cost | success | ms per call (B=16) | qualifies |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    stock_ms = record["rows"][0]["ms"]
    for r in record["rows"]:
        c = r.get("closed_loop")
        if c:
            sm = c["summary"]
            ci = "" if sm["ci95"] is None else f" [{sm['ci95'][0]:.2f}, {sm['ci95'][1]:.2f}]"
            cost, succ = f"{sm['mean']:.2f}{ci}", f"{sum(c['success'])}/{len(c['success'])}"
            ms16 = f"{statistics.median(c['ms_per_step']):.0f}"
        else:
            cost = succ = ms16 = "not run"
        lines.append(
            f"| {r['name']} | {'/'.join(map(str, r['population_sizes']))} | {r['samples_per_call']:.0f} | "
            f"{r['ms']:.0f} | {stock_ms / r['ms']:.2f} | {r['quality']:.3f} | {cost} | {succ} | {ms16} | "
            f"{'yes' if r.get('qualifies') else 'no'} |")
    f = record["final"]
    lines += ["", f"Cheapest qualifying setting (quality ≥ {QUALITY_MIN}, closed-loop cost within noise of stock's "
              f"or lower): **{f['ours']}**, `{final_line(f)}`."]
    rec = record.get("recording")
    if rec:
        lines += ["", "Recording (`record_next_call(10)`, B=1): " + "; ".join(
            f"population {k}: {v['items']} items, {v['kib']:.1f} KiB kept" for k, v in rec.items()) + "."]
    return "\n".join(lines)


def write_pages(record: dict) -> None:
    for page in PAGES:
        write_section(page, SECTION, render(record))


def measure_recording(args) -> dict:
    dyn, rew = paper_models(args.seeds[0])
    env = LearnedModelEnv(dyn, rew, Bounded(-F_MAX, F_MAX, shape=(ACT_DIM,)), obs_dim=OBS_DIM)
    out = {}
    for k in (args.population // 4, args.population):
        p = CEMPlanner(env, args.horizon, args.iterations, k, max(2, k // 10), generator=torch.Generator())
        p.record_next_call(10)
        p(TensorDict({keys.OBS: start_states(1)}, batch_size=[1]))
        c = p.pop_candidates()
        out[str(k)] = {"items": int(c.shape[-1]), "kib": c.bytes() / 1024}
    return out


# ------------------------------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--population", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--elites", type=int, default=20)
    preset = OmegaConf.load(PRESET)  # the iCEM rows' options default to the recipes' preset (planner=icem)
    parser.add_argument("--icem-populations", type=int, nargs="+", default=[200, 100, 50, 25])
    parser.add_argument("--noise-beta", type=float, default=preset.noise_beta)
    parser.add_argument("--keep-elites", type=float, default=preset.keep_elites)
    parser.add_argument("--decay", type=float, default=preset.population_decay)
    parser.add_argument("--return-best", action=argparse.BooleanOptionalAction, default=preset.return_best)
    parser.add_argument("--warm-start", action=argparse.BooleanOptionalAction, default=preset.warm_start)
    parser.add_argument("--extra-beta", type=lambda v: None if v.lower() == "none" else float(v), default=2.0,
                        help="one more iCEM row at the preset's population with this noise_beta (none: omit)")
    parser.add_argument("--calls", type=int, default=10)
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--trajectories", type=int, default=1000)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--dyn-cells", type=int, default=512, help="closed loop: the learned dynamics' width")
    parser.add_argument("--dyn-depth", type=int, default=3, help="closed loop: the learned dynamics' depth")
    parser.add_argument("--closed-horizon", type=int, default=15, help="closed loop: the planning horizon")
    parser.add_argument("--closed-loop-seeds", type=int, nargs="+", default=None, help="default: --seeds")
    parser.add_argument("--closed-loop-only", action="store_true", help="tuning: skip speed and quality")
    parser.add_argument("--icem-only", action="store_true", help="tuning, with --closed-loop-only: no CEM rows")
    parser.add_argument("--cache", default=str(ROOT / "runs" / "planner_speed"), help="learned dynamics cache")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--no-closed-loop", action="store_true")
    parser.add_argument("--quick", action="store_true", help="tiny settings for a smoke run")
    parser.add_argument("--write", action="store_true", help="write the JSON and the pages' sections")
    parser.add_argument("--render", action="store_true", help="only re-render the pages from the JSON")
    args = parser.parse_args()
    args.preset_population = int(preset.population)
    if args.render:
        write_pages(rio.json.loads(RESULTS.read_text()))
        return
    if args.write and rio.split_of(max(args.seeds)) == "heldout":
        raise SystemExit("--write records the tuning seeds only; the preset was chosen on them")
    if args.quick:
        args.calls, args.starts, args.episodes, args.trajectories, args.epochs = 2, 4, 4, 40, 2
        args.horizon, args.population, args.elites, args.icem_populations = 8, 40, 4, [20]
        args.closed_horizon, args.dyn_cells, args.dyn_depth, args.preset_population = 8, 64, 2, 20
    args.closed_loop_seeds = args.closed_loop_seeds or args.seeds
    if args.write and args.closed_loop_only:
        raise SystemExit("--closed-loop-only is for tuning: it writes nothing")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    # --- seeding: each measurement seeds its models and planners from args.seeds -------------
    rows = settings(args)
    print(f"threads={torch.get_num_threads()} capability={torch.backends.cpu.get_cpu_capability()} "
          f"seeds={args.seeds}; horizon={args.horizon} iterations={args.iterations}", flush=True)
    if args.closed_loop_only:
        rows = [r for r in rows if not (args.icem_only and not r["options"])]
        measure_closed_loop(rows, args)
        for r in rows:
            sm = r["closed_loop"]["summary"]
            print(f"{r['name']:<18} cost {sm['mean']:.3f} ci {sm['ci95']} success "
                  f"{sum(r['closed_loop']['success'])}/{len(r['closed_loop']['success'])} "
                  f"ms/call {statistics.median(r['closed_loop']['ms_per_step']):.0f}")
        return
    measure_speed(rows, args)
    extra = measure_quality(rows, args)
    print(f"\n{'planner':<18}{'populations':<24}{'seq/call':>9}{'ms':>9}{'x':>7}{'quality':>9}")
    for r in rows:
        print(f"{r['name']:<18}{'/'.join(map(str, r['population_sizes'])):<24}{r['samples_per_call']:>9.0f}"
              f"{r['ms']:>9.1f}{rows[0]['ms'] / r['ms']:>7.2f}{r['quality']:>9.4f}", flush=True)
    if not args.no_closed_loop:
        print("\nclosed loop:", flush=True)
        measure_closed_loop(rows, args)
        for r in rows:
            sm = r["closed_loop"]["summary"]
            print(f"  {r['name']:<18} cost {sm['mean']:.3f} ci {sm['ci95']} "
                  f"success {sum(r['closed_loop']['success'])}/{len(r['closed_loop']['success'])}")
    final = choose(rows, not args.no_closed_loop)
    record = {
        "provenance": rio.provenance(), "threads": torch.get_num_threads(), "seeds": args.seeds,
        "split": rio.split_of(max(args.seeds)), "wall_clock_s": time.perf_counter() - t0,
        "settings": {"horizon": args.horizon, "iterations": args.iterations, "population": args.population,
                     "elites": args.elites, "calls": args.calls, "starts": args.starts},
        "closed_loop_settings": None if args.no_closed_loop else {
            "episodes": args.episodes, "eval_seed": rio.TUNING_EVAL_SEED, "trajectories": args.trajectories,
            "epochs": args.epochs, "stepping": "coarse", "horizon": args.closed_horizon,
            "physics_version": maze_physics_version(),
            "dynamics": f"{args.dyn_depth}x{args.dyn_cells}", "seeds": args.closed_loop_seeds},
        "rows": rows, **extra, "recording": measure_recording(args), "final": final,
    }
    record["wall_clock_s"] = time.perf_counter() - t0
    if args.write:
        rio.write_json(RESULTS, record)
        write_pages(record)
        print(f"wrote {RESULTS.relative_to(ROOT)} and the '{SECTION}' sections of {[str(p.relative_to(ROOT)) for p in PAGES]}")
    print(f"\nours = {final['ours']}")
    print(final_line(final))


if __name__ == "__main__":
    main()
