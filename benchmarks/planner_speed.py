"""TorchRL's stock CEMPlanner against moprl's, side by side: speed, plan quality, scaling, memory.

Usage:
    python benchmarks/planner_speed.py [--calls 10] [--starts 20] [--no-scaling] [--quick]

The paper's maze settings: population 200, horizon 30, 5 iterations, 20
elites; dynamics 3x512 SiLU, a reward ensemble of 3 members of 3x512 SELU,
random weights (seeded) shared by both planners through one set of modules.

* Speed: the median ms per call (one start state, B=1) over ``--calls``
  calls, interleaved stock / ours so that load on the machine hits both.
  Ours is timed in float32 and in its fastest mode, chosen by a probe call
  of each precision.
* Quality: the model return (fp32, deterministic) of the plan each planner
  executes, i.e. its final mean action sequence, averaged over ``--starts``
  fixed start states. For stock, the final mean is rebuilt from its last
  rollout (the mean of that rollout's top-k, exactly what it returns the
  first step of). ``quality_ratio`` normalises both by a random-action
  baseline, ``(R_ours - R_rand) / (R_stock - R_rand)``, because the returns
  of random-weight nets have an arbitrary sign and offset; the raw means are
  printed as well.
* Scaling: ours (fastest mode) with population, horizon and iterations varied
  one at a time, and per-state cost when B start states are planned at once.
* Recording memory: the bytes kept by ``record_next_call(10)``, at two
  populations (it must not grow with the population), and the peak RSS.

The last line is ``stock_ms=X ours_ms=Y speedup=S quality_ratio=Q``.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.modules.planners import CEMPlanner as StockCEMPlanner

from moprl import keys
from moprl.envs.model_env import LearnedModelEnv
from moprl.planning import CEMPlanner

OBS_DIM, ACT_DIM, F_MAX = 2, 2, 2.0


def make_models(seed: int) -> tuple[nn.Module, nn.Module, str]:
    """The paper-sized models, from moprl.models if they exist, else torchrl MLPs of the same shape."""
    torch.manual_seed(seed)
    try:
        from moprl.models import DynamicsModel, RewardEnsemble

        dyn = DynamicsModel(OBS_DIM, ACT_DIM, num_cells=512, depth=3, activation=nn.SiLU)
        rew = RewardEnsemble(OBS_DIM, None, num_members=3, num_cells=512, depth=3, activation=nn.SELU)
        source = "moprl.models"
    except ImportError:
        dyn, rew = _FallbackDynamics(), _FallbackReward()
        source = "benchmark-local torchrl MLPs (moprl.models not available)"
    return dyn.eval(), rew.eval(), source


class _FallbackDynamics(nn.Module):
    """s' = s + MLP([s, a]), 3x512 SiLU (only used until moprl.models lands)."""

    obs_dim = OBS_DIM

    def __init__(self) -> None:
        super().__init__()
        from torchrl.modules import MLP

        self.net = MLP(OBS_DIM + ACT_DIM, OBS_DIM, depth=3, num_cells=512, activation_class=nn.SiLU)

    def predict(self, obs, action, generator=None):
        nxt = obs + self.net(torch.cat([obs, action], -1))
        return nxt, torch.zeros_like(nxt)


class _FallbackReward(nn.Module):
    """3 members of 3x512 SELU, state only."""

    num_members, action_dim = 3, None

    def __init__(self) -> None:
        super().__init__()
        from torchrl.modules import MLP

        self.nets = nn.ModuleList(
            MLP(OBS_DIM, 1, depth=3, num_cells=512, activation_class=nn.SELU) for _ in range(3)
        )

    def members(self, obs, action=None):
        return torch.cat([n(obs) for n in self.nets], -1)


class CapturingEnv(LearnedModelEnv):
    """Remembers the actions and rewards of its last rollout (to rebuild stock's final plan)."""

    def rollout(self, *args, **kwargs):
        out = super().rollout(*args, **kwargs)
        self.last_actions = kwargs["policy"].actions
        self.last_reward = out[keys.NEXT_REWARD][..., 0]
        return out


def stock_plan(planner: StockCEMPlanner, env: CapturingEnv, td: TensorDict) -> torch.Tensor:
    """Runs stock CEM and returns its final mean sequence ``[B, H, A]``."""
    planner(td)
    returns = env.last_reward.sum(-1)  # [B, K]
    idx = returns.topk(planner.top_k, dim=-1).indices
    acts = env.last_actions  # [B, K, H, A]
    elites = acts.gather(1, idx[..., None, None].expand(*idx.shape, *acts.shape[-2:]))
    return elites.mean(1)


def timed(fn) -> float:
    t0 = time.perf_counter()
    with torch.no_grad():
        fn()
    return (time.perf_counter() - t0) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--population", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--elites", type=int, default=20)
    parser.add_argument("--calls", type=int, default=10)
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--no-scaling", action="store_true")
    parser.add_argument("--quick", action="store_true", help="3 calls, 4 starts, small scaling table")
    args = parser.parse_args()
    if args.quick:
        args.calls, args.starts = 3, 4
    if args.threads:
        torch.set_num_threads(args.threads)
    # --- seeding, once ---------------------------------------------------------
    torch.manual_seed(args.seed)
    dyn, rew, source = make_models(args.seed)
    spec = Bounded(-F_MAX, F_MAX, shape=(ACT_DIM,))
    env = LearnedModelEnv(dyn, rew, spec, obs_dim=OBS_DIM)
    stock_env = CapturingEnv(dyn, rew, spec, obs_dim=OBS_DIM)  # the same modules
    H, ITERS, K, E = args.horizon, args.iterations, args.population, args.elites
    stock = StockCEMPlanner(stock_env, H, ITERS, K, E)
    gen = torch.Generator().manual_seed(args.seed)

    def ours(dtype: str, **kw) -> CEMPlanner:
        return CEMPlanner(env, H, ITERS, K, E, dtype=dtype, generator=gen, **kw)

    print(
        f"models: {source}; threads={torch.get_num_threads()}; "
        f"cpu capability={torch.backends.cpu.get_cpu_capability()}"
    )
    print(f"settings: population={K} horizon={H} iterations={ITERS} elites={E}")
    g = torch.Generator().manual_seed(1234)
    starts = torch.stack(
        [
            torch.empty(args.starts).uniform_(-0.22, -0.13, generator=g),
            torch.empty(args.starts).uniform_(-0.25, 0.25, generator=g),
        ],
        -1,
    )
    td1 = TensorDict({keys.OBS: starts[:1].clone()}, batch_size=[1])

    # --- probe: which precision is fastest for ours -------------------------------
    probe = {}
    for dtype in ("float32", "bfloat16"):
        p = ours(dtype)
        p(td1.clone())  # warm-up
        probe[dtype] = timed(lambda p=p: p(td1.clone()))
    fastest = min(probe, key=probe.get)
    print("probe ms/call: " + " ".join(f"{k}={v:.0f}" for k, v in probe.items()) + f" -> fastest={fastest}")

    # --- speed: interleaved, median over calls ------------------------------------
    planners = {"stock_fp32": stock, "ours_fp32": ours("float32")}
    if fastest != "float32":
        planners[f"ours_{fastest}"] = ours(fastest)
    times = {k: [] for k in planners}
    for p in planners.values():
        p(td1.clone())
    for _ in range(args.calls):
        for name, p in planners.items():
            times[name].append(timed(lambda p=p: p(td1.clone())))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"\nspeed, B=1, median of {args.calls} calls (ms):")
    for k, v in med.items():
        print(f"  {k:<16}{v:>10.1f}   (min {min(times[k]):.1f}, max {max(times[k]):.1f})")
    ours_best = "ours_fp32" if fastest == "float32" else f"ours_{fastest}"

    # --- recording memory ---------------------------------------------------------------
    print("\nrecording, m_keep=10:")
    for kk in (K, 4 * K):
        p = CEMPlanner(env, H, ITERS, kk, E, dtype=fastest, generator=gen)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        p.record_next_call(10)
        p(td1.clone())
        c = p.pop_candidates()
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(
            f"  population {kk:>5}: {c.shape[-1]} items, {c.bytes() / 1024:.1f} KiB kept; "
            f"peak RSS {rss1 / 1024:.0f} MiB (+{(rss1 - rss0) / 1024:.0f})"
        )

    # --- quality --------------------------------------------------------------------
    tdq = TensorDict({keys.OBS: starts.clone()}, batch_size=[args.starts])
    torch.manual_seed(args.seed)
    plans = {"stock_fp32": stock_plan(stock, stock_env, tdq.clone())}
    plans["ours_fp32"] = ours("float32").plan(tdq.clone())
    if fastest != "float32":
        plans[ours_best] = ours(fastest).plan(tdq.clone())
    rand = torch.empty(args.starts, 256, H, ACT_DIM).uniform_(-F_MAX, F_MAX, generator=g)
    with torch.no_grad():
        r_rand = env.imagine(starts, rand)[1].sum(-1).mean().item()
        ret = {k: env.imagine(starts, v)[1].sum(-1).mean().item() for k, v in plans.items()}
    print(f"\nplan quality: fp32 model return of the executed plan, mean over {args.starts} starts")
    print(f"  random actions  {r_rand:>10.4f}")
    for k, v in ret.items():
        q = (v - r_rand) / (ret["stock_fp32"] - r_rand)
        print(f"  {k:<16}{v:>10.4f}   normalised vs stock {q:.4f}")
    quality = (ret[ours_best] - r_rand) / (ret["stock_fp32"] - r_rand)

    # --- levers -----------------------------------------------------------------------
    print("\nlevers (B=1 unless said):")
    print(f"  tensor fast path, fp32 vs stock: x{med['stock_fp32'] / med['ours_fp32']:.2f}")
    print(f"  bf16 autocast vs fp32 (probe):   x{probe['float32'] / probe['bfloat16']:.2f}")
    nb = 8
    pb = ours(fastest)
    tdb = TensorDict({keys.OBS: starts[:1].expand(nb, 2).clone()}, batch_size=[nb])
    pb(tdb.clone())
    t_batch = timed(lambda: pb(tdb.clone())) / nb
    print(
        f"  batching B={nb} start states:     {t_batch:.1f} ms per state (x{med[ours_best] / t_batch:.2f} vs B=1)"
    )

    # --- scaling ----------------------------------------------------------------------
    if not args.no_scaling:
        reps = 1 if args.quick else 2
        print(f"\nscaling, ours ({fastest}), B=1, median of {reps} (ms per call):")
        grid = [
            ("population", [K // 2, K, 2 * K]),
            ("horizon", [H // 2, H, 2 * H]),
            ("iterations", [max(1, ITERS // 2), ITERS, 2 * ITERS]),
        ]
        for name, values in grid:
            cells = []
            for v in values:
                kk, hh, ii = (
                    (v if name == "population" else K),
                    (v if name == "horizon" else H),
                    (v if name == "iterations" else ITERS),
                )
                p = CEMPlanner(env, hh, ii, kk, min(E, kk), dtype=fastest, generator=gen)
                cells.append(
                    f"{v}:{statistics.median(timed(lambda p=p: p(td1.clone())) for _ in range(reps)):.0f}"
                )
            print(f"  {name:<11}" + "  ".join(cells))

    speedup = med["stock_fp32"] / med[ours_best]
    print(
        f"\nstock_ms={med['stock_fp32']:.1f} ours_ms={med[ours_best]:.1f} speedup={speedup:.2f} quality_ratio={quality:.4f}"
    )


if __name__ == "__main__":
    main()
