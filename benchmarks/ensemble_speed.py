"""Time three ways to run an ensemble of MLPs at moprl's sizes.

Implementations compared (same maths, same parameters):

* ``loop``: a python loop over an ``nn.ModuleList`` of ``torchrl.modules.MLP``
  members, outputs stacked.
* ``EnsembleModule``: ``tensordict.nn.EnsembleModule`` around a
  ``TensorDictModule`` (it vmaps over stacked parameters internally).
* ``vmap``: ``torch.vmap`` over ``TensorDict.from_modules(*members)`` with a
  meta-device copy of one member as the functional call target.

Cases: the reward ensemble (3 members, 3x512 SELU, state-only input, 6000 rows
= 200 candidates x 30 steps), fp32 and bf16 autocast; the dynamics model
(3x512 SiLU, (s, a) -> delta s) at E=1 and E=5 with 200 rows (one planner
step of a population of 200) and 6000 rows. Forward timings run under
``torch.no_grad()`` (the planner hot path); ``fwd+bwd`` is one training step:
the reward trainer's 10 pairs x 2 x 30 steps = 600 rows, the dynamics
trainer's 256-row batch.

Usage::

    python benchmarks/ensemble_speed.py [--threads 2] [--repeats 5]

It prints one table row per (case, implementation) with the median time in
milliseconds and the winner of each case.

Measured 2026-12-13 on the 2-core dev machine, shared with other jobs
(load average ~5), torch 2.13.0+cpu, tensordict 0.14.3::

    torch 2.13.0+cpu, threads=1, cpus=2, median of 5 interleaved runs (ms)
    case                                      loop  EnsembleModule            vmap          winner
    ----------------------------------------------------------------------------------------------
    reward E=3 fwd 6000 fp32               1628.64         1942.70         1881.07            loop
    reward E=3 fwd 6000 bf16               6535.83         7833.39         7966.58            loop
    reward E=3 fwd+bwd 10x2x30              336.88          352.53          368.56            loop
    dyn E=1 fwd 200 fp32                     14.44           16.29           16.45            loop
    dyn E=1 fwd 6000 fp32                   375.79          406.24          392.23            loop
    dyn E=5 fwd 200 fp32                     63.86           68.60           64.22            loop
    dyn E=5 fwd 200 bf16                    452.42          437.71          438.64  EnsembleModule
    dyn E=5 fwd 6000 fp32                  2053.01         2369.76         2235.55            loop
    dyn E=5 fwd+bwd 256                     256.13          287.65          280.82            loop
    wins: loop=8, EnsembleModule=1, vmap=0

    torch 2.13.0+cpu, threads=2, cpus=2, median of 5 interleaved runs (ms)
    case                                      loop  EnsembleModule            vmap          winner
    ----------------------------------------------------------------------------------------------
    reward E=3 fwd 6000 fp32               1491.24         1523.45         1597.55            loop
    reward E=3 fwd 6000 bf16               7996.30         8288.25         8121.54            loop
    reward E=3 fwd+bwd 10x2x30              692.47          605.58          552.86            vmap
    dyn E=1 fwd 200 fp32                     55.46           35.55           12.42            vmap
    dyn E=1 fwd 6000 fp32                   447.73          512.09          504.21            loop
    dyn E=5 fwd 200 fp32                    798.60          200.50          197.35            vmap
    dyn E=5 fwd 200 bf16                   1283.66          840.61          846.54  EnsembleModule
    dyn E=5 fwd 6000 fp32                  2347.01         2313.72         2357.27  EnsembleModule
    dyn E=5 fwd+bwd 256                    2347.51          568.29          587.93  EnsembleModule
    wins: loop=3, EnsembleModule=3, vmap=3

Decision: the python **loop** (``moprl.models.dynamics.MLPEnsemble``). At one
thread it won 8 of 9 cases, by 5-15 %; at two threads on the loaded machine
most cases ran slower than at one thread and the winners look like noise
(the loop's 4-10x outliers there are thread contention). The loop
also makes "member k on its own batch" (bootstrap training) trivial. bf16
autocast is 4-5x *slower* than fp32 on this CPU (no native bf16 matmul), so
the planner should stay in fp32 here.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time
from contextlib import nullcontext

import torch
from tensordict import TensorDict
from tensordict.nn import EnsembleModule, TensorDictModule
from torch import nn
from torchrl.modules import MLP


def make_members(num: int, in_dim: int, out_dim: int, act: type[nn.Module]) -> list[nn.Module]:
    return [
        MLP(in_features=in_dim, out_features=out_dim, depth=3, num_cells=512, activation_class=act)
        for _ in range(num)
    ]


def loop_impl(members: list[nn.Module]):
    mods = nn.ModuleList(members)

    def fn(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(x) for m in mods], 0)

    return fn, list(mods.parameters())


def ensemble_module_impl(members: list[nn.Module]):
    tdm = TensorDictModule(copy.deepcopy(members[0]), in_keys=["x"], out_keys=["y"])
    ens = EnsembleModule(tdm, num_copies=len(members))
    # copy the members' weights in so every implementation computes the same function
    stacked = TensorDict.from_modules(*members)
    ens.params_td["module"].data.update_(stacked.data)

    def fn(x: torch.Tensor) -> torch.Tensor:
        td = TensorDict({"x": x}, batch_size=x.shape[:-1])
        return ens(td)["y"]

    return fn, list(ens.parameters())


def vmap_impl(members: list[nn.Module]):
    params = TensorDict.from_modules(*members, as_module=True)
    base = copy.deepcopy(members[0]).to("meta")

    def call(p, x):
        with p.to_module(base):
            return base(x)

    vcall = torch.vmap(call, (0, None), randomness="same")

    def fn(x: torch.Tensor) -> torch.Tensor:
        return vcall(params, x)

    return fn, list(params.parameters())


IMPLS = {"loop": loop_impl, "EnsembleModule": ensemble_module_impl, "vmap": vmap_impl}


def run_once(fn, x: torch.Tensor, autocast: bool, backward: bool, params) -> float:
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else nullcontext()
    t0 = time.perf_counter()
    with ctx:
        if backward:
            y = fn(x)
            loss = y.float().pow(2).mean()
            loss.backward()
            for p in params:
                p.grad = None
        else:
            with torch.no_grad():
                fn(x)
    return time.perf_counter() - t0


def bench_interleaved(
    impls: dict, x: torch.Tensor, repeats: int, autocast: bool, backward: bool
) -> dict[str, float]:
    """Median ms per implementation; implementations alternate within each repeat so that
    load from other processes on the machine hits them alike."""
    for fn, params in impls.values():  # warm-up
        run_once(fn, x, autocast, backward, params)
    times: dict[str, list[float]] = {k: [] for k in impls}
    for _ in range(repeats):
        for k, (fn, params) in impls.items():
            times[k].append(run_once(fn, x, autocast, backward, params))
    return {k: statistics.median(v) * 1e3 for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    cases = [
        # name, E, in, out, activation, rows, autocast, backward
        ("reward E=3 fwd 6000 fp32", 3, 2, 1, nn.SELU, 6000, False, False),
        ("reward E=3 fwd 6000 bf16", 3, 2, 1, nn.SELU, 6000, True, False),
        ("reward E=3 fwd+bwd 10x2x30", 3, 2, 1, nn.SELU, 600, False, True),
        ("dyn E=1 fwd 200 fp32", 1, 4, 2, nn.SiLU, 200, False, False),
        ("dyn E=1 fwd 6000 fp32", 1, 4, 2, nn.SiLU, 6000, False, False),
        ("dyn E=5 fwd 200 fp32", 5, 4, 2, nn.SiLU, 200, False, False),
        ("dyn E=5 fwd 200 bf16", 5, 4, 2, nn.SiLU, 200, True, False),
        ("dyn E=5 fwd 6000 fp32", 5, 4, 2, nn.SiLU, 6000, False, False),
        ("dyn E=5 fwd+bwd 256", 5, 4, 2, nn.SiLU, 256, False, True),
    ]
    print(
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, cpus={os.cpu_count()}, median of {args.repeats} interleaved runs (ms)"
    )
    header = f"{'case':<30}" + "".join(f"{k:>16}" for k in IMPLS) + f"{'winner':>16}"
    print(header)
    print("-" * len(header))
    wins: dict[str, int] = {k: 0 for k in IMPLS}
    for name, num, din, dout, act, rows, ac, bwd in cases:
        members = make_members(num, din, dout, act)
        x = torch.randn(rows, din)
        impls = {}
        ref = None
        for key, make in IMPLS.items():
            fn, params = make(members)
            with torch.no_grad():
                y = fn(x[:8])
            if ref is None:
                ref = y
            else:
                torch.testing.assert_close(y, ref)
            impls[key] = (fn, params)
        res = bench_interleaved(impls, x, args.repeats, ac, bwd)
        best = min(res, key=res.get)
        wins[best] += 1
        print(f"{name:<30}" + "".join(f"{res[k]:>16.2f}" for k in IMPLS) + f"{best:>16}")
    print("wins: " + ", ".join(f"{k}={v}" for k, v in wins.items()))


if __name__ == "__main__":
    main()
