"""The reward ensemble's forward pass three ways, against a plain fp32 matmul measured in the same run.

Implementations (same parameters, same maths, under ``torch.no_grad()`` as the planner calls it):

* ``loop``: ``moprl.models.dynamics.MLPEnsemble``, a python loop over ``torchrl.modules.MLP``
  members, outputs stacked (what ``RewardEnsemble.members`` ran before this benchmark);
* ``vmap``: ``torch.vmap`` of ``torch.func.functional_call`` over the members' stacked
  parameters (``torch.func.stack_module_state``);
* ``bmm``: the members' weights stacked per call into ``[E, in, out]`` and one
  ``torch.baddbmm`` per layer for all members at once (the first layer, whose input every
  member shares, as one matmul against the concatenated weights), activations in place;
* ``einsum``: the same stacked weights through ``torch.einsum`` per layer;
* ``shipped``: ``RewardEnsemble.members`` as it is now (its planning fast path).

Cases: the maze sizes, rows = population 200 x horizon 20 or 30 states, ``E`` = 3 or 5
members of 2 or 3 hidden layers of 64, 128 or 256 SELU units, state-only input (2-D), and
the paper's 3 x 3 x 512. GFLOP/s count the matmuls' multiply-adds (2 flops each). The
roofline is a plain fp32 ``torch.mm`` measured in the same run: at each case's layer shape
(``rows x width x width``) and a square 2048 GEMM.

Usage::

    python benchmarks/ensemble_speed.py [--threads 1] [--repeats 7] [--quick] [--write]

``--write`` stores ``docs/results/ensemble_speed.json`` and renders its table into
``docs/benchmarks.md`` (section ``ensemble_speed``); ``--render`` only re-renders from the
JSON. The last line is ``wins: loop=… vmap=… bmm=… einsum=…  shipped_vs_loop=×…``.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.doc_sections import write_section  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "ensemble_speed.json"
PAGES = (ROOT / "docs" / "benchmarks.md",)
SECTION = "ensemble_speed"
IMPLS = ("loop", "vmap", "bmm", "einsum", "shipped")


def make_reward(members: int, width: int, depth: int):
    from moprl.models import RewardEnsemble

    return RewardEnsemble(2, None, num_members=members, num_cells=width, depth=depth, activation=nn.SELU).eval()


def _linears(ens) -> list[list[nn.Linear]]:
    """Per layer, the members' ``nn.Linear`` modules."""
    per_member = [[m for m in member if isinstance(m, nn.Linear)] for member in ens.members]
    return [list(layer) for layer in zip(*per_member, strict=True)]


def loop_impl(ens):
    return lambda x: ens(x)


def vmap_impl(ens):
    params, buffers = torch.func.stack_module_state(list(ens.members))
    base = copy.deepcopy(ens.members[0]).to("meta")

    def call(p, b, x):
        return torch.func.functional_call(base, (p, b), (x,))

    vcall = torch.vmap(call, in_dims=(0, 0, None))
    return lambda x: vcall(params, buffers, x)


def bmm_impl(ens):
    layers = _linears(ens)

    def fn(x: torch.Tensor) -> torch.Tensor:
        e, n = len(layers[0]), x.shape[0]
        first = layers[0]
        w0 = torch.cat([lin.weight for lin in first], 0)  # [E*w, in]
        b0 = torch.cat([lin.bias for lin in first], 0)
        h = torch.addmm(b0, x, w0.t()).view(n, e, -1).transpose(0, 1)  # [E, N, w]
        for layer in layers[1:]:
            torch.selu_(h) if h.is_contiguous() else (h := torch.selu(h))
            w = torch.stack([lin.weight for lin in layer], 0).transpose(1, 2)  # [E, in, out]
            b = torch.stack([lin.bias for lin in layer], 0).unsqueeze(1)
            h = torch.baddbmm(b, h, w)
        return h

    return fn


def einsum_impl(ens):
    layers = _linears(ens)

    def fn(x: torch.Tensor) -> torch.Tensor:
        h = None
        for i, layer in enumerate(layers):
            w = torch.stack([lin.weight for lin in layer], 0)  # [E, out, in]
            b = torch.stack([lin.bias for lin in layer], 0).unsqueeze(1)
            h = torch.einsum("ni,eoi->eno", x, w) + b if i == 0 else torch.einsum("eni,eoi->eno", torch.selu(h), w) + b
        return h

    return fn


def shipped_impl(reward):
    return lambda x: reward.members(x).movedim(-1, 0).unsqueeze(-1)


def timed(fn, x) -> float:
    t0 = time.perf_counter()
    with torch.no_grad():
        fn(x)
    return (time.perf_counter() - t0) * 1e3


def interleaved(fns: dict, x: torch.Tensor, repeats: int) -> dict[str, float]:
    """Median ms of each; they alternate within each repeat so that load on the machine hits them alike."""
    for fn in fns.values():
        timed(fn, x)
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            times[k].append(timed(fn, x))
    return {k: statistics.median(v) for k, v in times.items()}


def matmul_gflops(m: int, k: int, n: int, repeats: int) -> float:
    a, b = torch.randn(m, k), torch.randn(k, n)
    ms = interleaved({"mm": lambda _: torch.mm(a, b)}, a, repeats)["mm"]
    return 2 * m * k * n / ms / 1e6


def case_flops(members: int, width: int, depth: int, rows: int, in_dim: int = 2) -> float:
    return 2.0 * members * rows * (in_dim * width + (depth - 1) * width * width + width)


def run_case(members: int, width: int, depth: int, rows: int, repeats: int) -> dict:
    reward = make_reward(members, width, depth)
    ens = reward.net
    fns = {"loop": loop_impl(ens), "vmap": vmap_impl(ens), "bmm": bmm_impl(ens), "einsum": einsum_impl(ens),
           "shipped": shipped_impl(reward)}
    x = torch.randn(rows, 2)
    with torch.no_grad():
        ref = fns["loop"](x[:64])
        for k, fn in fns.items():
            torch.testing.assert_close(fn(x[:64]), ref, rtol=1e-4, atol=1e-5, msg=lambda m, k=k: f"{k}: {m}")
    ms = interleaved(fns, x, repeats)
    flops = case_flops(members, width, depth, rows)
    return {"name": f"E={members} {depth}x{width} rows={rows}", "members": members, "depth": depth, "width": width,
            "rows": rows, "gflop": flops / 1e9, "ms": ms, "gflops": {k: flops / v / 1e6 for k, v in ms.items()},
            "roofline_layer_gflops": matmul_gflops(rows, width, width, repeats),
            "winner": min((k for k in ms if k != "shipped"), key=ms.get)}


def cases(quick: bool) -> list[tuple[int, int, int, int]]:
    if quick:
        return [(3, 256, 2, 4000), (5, 64, 3, 6000)]
    grid = [(e, w, d, r) for r in (4000, 6000) for e in (3, 5) for d in (2, 3) for w in (64, 128, 256)]
    return grid + [(3, 512, 3, 6000)]


def render(record: dict) -> str:
    """The table of ``docs/benchmarks.md``'s ``ensemble_speed`` section, from the JSON."""
    cols = [k for k in IMPLS if k in record["cases"][0]["ms"]]
    lines = [
        f"`python benchmarks/ensemble_speed.py --write` ({rio.provenance_text(record['provenance'])}; "
        f"torch threads {record['threads']}, median of {record['repeats']} interleaved calls). "
        f"Each cell: ms per forward call (GFLOP/s). Plain fp32 matmul roofline: "
        f"{record['roofline_square_gflops']:.0f} GFLOP/s on a square 2048 GEMM; the last column is "
        "`torch.mm` at the case's own layer shape (rows × width × width).",
        "",
        "| case | GFLOP | " + " | ".join(cols) + " | matmul at layer shape | fastest |",
        "|---|---" + "|---" * len(cols) + "|---|---|",
    ]
    for c in record["cases"]:
        cells = " | ".join(f"{c['ms'][k]:.1f} ({c['gflops'][k]:.0f})" for k in cols)
        lines.append(f"| {c['name']} | {c['gflop']:.2f} | {cells} | {c['roofline_layer_gflops']:.0f} | "
                     f"{c['winner']} |")
    wins = record["wins"]
    lines += ["", "Fastest per case: " + ", ".join(f"{k} {v}" for k, v in wins.items()) + ". "
              f"`RewardEnsemble.members` (shipped) against the loop: median ×{record['shipped_vs_loop']:.2f}. "
              + record["decision"]]
    return "\n".join(lines)


def write_pages(record: dict) -> None:
    for page in PAGES:
        write_section(page, SECTION, render(record))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--quick", action="store_true", help="two cases, 3 repeats")
    parser.add_argument("--write", action="store_true", help="write the JSON and docs/benchmarks.md's section")
    parser.add_argument("--render", action="store_true", help="only re-render the section from the JSON")
    args = parser.parse_args()
    if args.render:
        write_pages(rio.json.loads(RESULTS.read_text()))
        return
    if args.quick:
        args.repeats = 3
    torch.set_num_threads(args.threads)
    # --- seeding, once ---------------------------------------------------------
    torch.manual_seed(0)
    t0 = time.perf_counter()
    square = matmul_gflops(2048, 2048, 2048, max(3, args.repeats // 2))
    print(f"torch {torch.__version__}, threads={torch.get_num_threads()}, "
          f"capability={torch.backends.cpu.get_cpu_capability()}; fp32 mm 2048^3: {square:.0f} GFLOP/s")
    print(f"{'case':<28}{'GFLOP':>7}" + "".join(f"{k:>16}" for k in IMPLS) + f"{'mm@layer':>10}  winner")
    rows = []
    for spec in cases(args.quick):
        c = run_case(*spec, repeats=args.repeats)
        rows.append(c)
        print(f"{c['name']:<28}{c['gflop']:>7.2f}"
              + "".join(f"{c['ms'][k]:>9.1f} ({c['gflops'][k]:>3.0f})" for k in IMPLS)
              + f"{c['roofline_layer_gflops']:>10.0f}  {c['winner']}")
    wins = {k: sum(c["winner"] == k for c in rows) for k in IMPLS if k != "shipped"}
    shipped = statistics.median(c["ms"]["loop"] / c["ms"]["shipped"] for c in rows)
    best = max(wins, key=wins.get)
    decision = (f"Fastest in most cases: `{best}`. " + (
        "Stacking the members' weights buys nothing at these sizes (each member's matmuls are already "
        "large), so `RewardEnsemble.members` keeps the loop for planning and training alike."
        if best == "loop" else
        f"`RewardEnsemble.members` still runs the loop: rerun on an idle machine before shipping `{best}`."))
    record = {"provenance": rio.provenance(), "threads": torch.get_num_threads(), "repeats": args.repeats,
              "wall_clock_s": time.perf_counter() - t0, "roofline_square_gflops": square, "cases": rows,
              "wins": wins, "shipped_vs_loop": shipped, "decision": decision}
    if args.write:
        rio.write_json(RESULTS, record)
        write_pages(record)
        print(f"wrote {RESULTS.relative_to(ROOT)} and the '{SECTION}' section of docs/benchmarks.md")
    print("wins: " + " ".join(f"{k}={v}" for k, v in wins.items()) + f"  shipped_vs_loop=x{shipped:.2f}")


if __name__ == "__main__":
    main()
