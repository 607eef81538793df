"""Planned real env steps per second: one process, 2 worker processes, 2 Ray actors.

Usage:
    python benchmarks/collector_scaling.py [--batches 2] [--warmup 1] [--steps 30] [--workers 2] [--no-ray]

Maze-LowDim (coarse stepping) with the recipe's planner settings (CEM,
population 200, horizon 20, 5 iterations, 20 elites) and the recipe's model
sizes, **random-init** dynamics, reward and RND (throughput does not depend on
what the models learned). Each backend plays ``--warmup`` untimed batches and
then ``--batches`` timed batches of one ``--steps``-step episode per worker, with
candidate recording on, exactly as ``MoPRL.train_episode`` does.

Reported per backend:

* ``sps``: real env steps per second over the timed batches (wall time of
  ``next(collector)``, which includes the main process storing candidates and
  transitions);
* ``plan_ms``: the median planning time per real step (per call of the
  planner in its own process: worker-side for the multi-worker backends);
* ``overhead_ms``: per batch, the batch wall time minus the slowest worker's
  planning time and env stepping (``env_ms`` per step, measured alone): the
  cost of dispatch, transport of the batch and the sink;
* ``startup_s``: the time to build the collector (spawning workers).

The last line is ``single_sps=A mp2_sps=B ray2_sps=C``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from moprl import keys
from moprl.collectors import make_planning_collector
from moprl_recipes import factories as F

CONF = str(Path(__file__).resolve().parents[1] / "moprl_recipes" / "conf")


def build(steps: int):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("mop_rl", overrides=[f"domain.env.horizon={steps}"])
    torch.manual_seed(0)
    make_env = F.make_env_fn(cfg)
    probe = make_env(seed=0)
    model_env = F.make_model_env(cfg, F.make_dynamics(cfg).eval(), F.make_reward(cfg), F.make_rnd(cfg),
                                 probe.action_spec_unbatched)
    planner = F.make_planner(cfg, model_env, torch.Generator().manual_seed(0)).eval()
    t0 = time.perf_counter()
    td = probe.reset()
    for _ in range(steps):
        td = probe.rand_step(td)
        td = td["next"]
    env_ms = (time.perf_counter() - t0) / steps * 1e3
    probe.close()
    return cfg, make_env, planner, env_ms


def run_backend(backend, cfg, make_env, planner, workers, batches, warmup, options) -> dict[str, float]:
    steps = cfg.domain.episode_length
    cands = TensorDictReplayBuffer(storage=LazyTensorStorage(100_000))
    trans = TensorDictReplayBuffer(storage=LazyTensorStorage(100_000))
    plan_s: list[float] = []
    hooks = []
    if backend == "single":  # time the planner in this process
        starts: list[float] = []
        hooks.append(planner.register_forward_pre_hook(lambda *_: starts.append(time.perf_counter())))
        hooks.append(planner.register_forward_hook(lambda *_: plan_s.append(time.perf_counter() - starts[-1])))
    t0 = time.perf_counter()
    col = make_planning_collector(backend, make_env, planner, candidates=cands, transitions=trans,
                                  episode_length=steps, m_keep=cfg.train.m_keep,
                                  num_workers=1 if backend == "single" else workers, seed=0, **options)
    startup = time.perf_counter() - t0
    walls, worker_plan = [], []
    try:
        it = iter(col)
        for _ in range(warmup):
            next(it)
        plan_s.clear()
        for _ in range(batches):
            n0 = len(plan_s)
            t0 = time.perf_counter()
            batch = next(it)
            walls.append(time.perf_counter() - t0)
            if keys.PLAN_TIME in batch.keys():
                per_step = batch.get(keys.PLAN_TIME).reshape(-1, steps)
                plan_s.extend(per_step.reshape(-1).tolist())
                worker_plan.append(float(per_step.sum(-1).max()))
            else:
                worker_plan.append(sum(plan_s[n0:]))
    finally:
        col.shutdown()
        for h in hooks:
            h.remove()
    frames = batches * steps * (1 if backend == "single" else workers)
    return {"sps": frames / sum(walls), "plan_ms": statistics.median(plan_s) * 1e3,
            "batch_s": statistics.mean(walls), "worker_plan_s": statistics.mean(worker_plan),
            "startup_s": startup}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, default=2, help="timed batches per backend (after one warm-up)")
    p.add_argument("--steps", type=int, default=30, help="env steps per episode (Maze horizon)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--warmup", type=int, default=1, help="untimed batches per backend first")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the main process")
    p.add_argument("--no-ray", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    cfg, make_env, planner, env_ms = build(args.steps)
    load = os.getloadavg()
    print(f"Maze-LowDim, CEM pop {cfg.planner.population} H {cfg.planner.horizon} iters "
          f"{cfg.planner.iterations}, random-init models; {args.steps} steps/episode, {args.batches} timed "
          f"batches; env step {env_ms:.2f} ms; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    runs = [("single", "single", {}), (f"mp{args.workers}", "multiprocess", {})]
    ray_tmp = None
    if not args.no_ray:
        try:
            import ray  # noqa: F401

            ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
            runs.append((f"ray{args.workers}", "ray", {"ray_init_config": {
                "num_cpus": args.workers, "_temp_dir": ray_tmp, "include_dashboard": False,
                "log_to_driver": False}}))
        except ImportError:
            print("ray is not installed (pip install 'moprl[ray]'): skipping it")
    results = {}
    try:
        for name, backend, options in runs:
            r = run_backend(backend, cfg, make_env, planner, args.workers, args.batches, args.warmup, options)
            r["overhead_ms"] = (r["batch_s"] - r["worker_plan_s"] - args.steps * env_ms / 1e3) * 1e3
            results[name] = r
            print(f"{name:>7}: sps={r['sps']:.2f} plan_ms={r['plan_ms']:.1f} batch_s={r['batch_s']:.2f} "
                  f"worker_plan_s={r['worker_plan_s']:.2f} overhead_ms={r['overhead_ms']:.0f} "
                  f"startup_s={r['startup_s']:.1f}", flush=True)
    finally:
        if ray_tmp is not None:
            import ray

            ray.shutdown()
            shutil.rmtree(ray_tmp, ignore_errors=True)
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    get = lambda name: results[name]["sps"] if name in results else float("nan")  # noqa: E731
    print(f"single_sps={get('single'):.2f} mp{args.workers}_sps={get(f'mp{args.workers}'):.2f} "
          f"ray{args.workers}_sps={get(f'ray{args.workers}'):.2f}")


if __name__ == "__main__":
    main()
