"""Maze-Image world-model quality (issue #24): the agent's position read from predicted frames, open loop.

One seed's run (:func:`run_seed`):

1. **Collect** random-action trajectories on ``maze_image`` at the authors' exploration bound
   (``f_max`` 0.3, ``MazeImage.exploration_f_max``) with :func:`moprl.pretrain.exploration.collect_random`
   (TorchRL's collector, memmap storage, uint8 frames), seeded with the seed; and held-out test
   trajectories seeded with the split's evaluation seed plus the seed (10000 + k tuning, 20000 + k held-out).
2. **Fit** a :class:`moprl.models.latent.LatentVideoModel` (TorchRL's RSSM parts) on the training frames.
3. **Evaluate** open loop: the model filters each test trajectory's first frame and imagines the next
   30 from the actions alone (``predict``: the prior's means, and once with one prior sample). The
   labeler's agent finder (``MazeImage.score.positions``, the authors' pixel rule) reads the agent in each
   predicted frame, compared with the true position (the env's ``state``) in world units and pixels. A
   frame without a visible agent is counted (the "found" rate) and scored at the finder's fallback, the
   arena's centre, never dropped (the error over found frames is recorded beside it). The baseline copies
   the last seen frame; the pixel error is the RMSE in grey levels against the true frame.
4. **Costs**: ms per ``decode`` (one frame; a batch of kept candidates), ms per ``imagine`` call of a CEM
   population (200 x horizon 20, ``planner/cem``), s per fit step, and each phase's wall clock.

Seeds follow ``benchmarks/results_io.py``: tuning seeds choose the settings; held-out seeds run once each
with the frozen settings (``--reattempt`` for another attempt; every attempt is logged). The page
``docs/results/video_model_quality.md`` is written from ``docs/results/video_model_quality.json`` alone,
with the dated analysis ``benchmarks/analysis/video_model_quality.md`` appended.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/video_model_quality.py --seeds 0        # tuning
    OMP_NUM_THREADS=1 python benchmarks/video_model_quality.py --seeds 100      # held-out, once
    python benchmarks/video_model_quality.py --render

Final line (means over the split's seeds, world units)::

    video_pos_err_1=… video_pos_err_10=… video_pos_err_30=… copy_pos_err_1=… copy_pos_err_10=… copy_pos_err_30=… split=…
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402
from benchmarks import video_model_quality_page as page  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "video_model_quality.json"
RESULTS_MD = ROOT / "docs" / "results" / "video_model_quality.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "video_model_quality.md"
DEFAULT_OUT = Path.home() / "runs" / "video_quality"
SCRIPT, HORIZONS, PREDICTORS, PREDICTOR_TEXT = page.SCRIPT, page.HORIZONS, page.PREDICTORS, page.PREDICTOR_TEXT


class Settings(NamedTuple):
    """What one seed's run does (the frozen config of the held-out rows; a NamedTuple, as the page tests load
    this script without registering it as a module, which a dataclass needs)."""

    train_trajectories: int = 400
    test_trajectories: int = 100
    image_size: int = 64
    stepping: str = "coarse"
    channels: int = 16
    belief_dim: int = 100
    state_dim: int = 10
    hidden_dim: int = 100
    epochs: int = 30
    batch_size: int = 16
    chunk_len: int | None = 16
    lr: float = 1e-3
    free_nats: float = 3.0
    kl_weight: float = 1.0
    foreground_weight: float = 20.0
    context: int = 1
    population: int = 200
    plan_horizon: int = 20
    decode_batch: int = 200
    threads: int = 1


#: Why the defaults above were chosen (written into the JSON and shown on the page).
CHOICE = ("The smaller model (channels 16, belief 100, state 10) trains at about a third of the default's cost per "
          "step; 16-frame windows (chunk_len) halve it again, and 400 training trajectories for 24 epochs "
          "(600 steps of 16 windows) keep one seed's collect + fit + evaluate within 15 minutes on this 2-core "
          "machine shared with two other jobs (threads=1). Chosen on tuning seed 0 from its wall clock. "
          "foreground_weight 20: on tuning seed 0 the plain ELBO (0, with KL weight 1 or 0.1) drew no agent in "
          "any predicted frame, and 20 did (the tuning records).")


ABOUT = {"task": "Maze-Image: open-loop video prediction of random-action trajectories", "horizons": list(HORIZONS),
         "predictors": PREDICTOR_TEXT,
         "position_error": "Euclidean distance between the agent's position read from a frame by the labeler's "
                           "finder and the true position (world units; the arena is 0.6 wide)",
         "missing": "a frame in which the finder sees no agent counts at the finder's fallback, the arena's centre "
                    "(never dropped); the found rate is reported beside it",
         "pixel_error": "RMSE of the frame in grey levels (0-255)"}


def empty_table() -> dict:
    return {"schema": 1, "about": ABOUT, "split": rio.SPLIT_RECORD, "stats": rio.STATS_RECORD, "choice": None,
            "tuning": {"runs": []}, "heldout": {"frozen": None, "attempts": []}}


# ------------------------------------------------------------------------------------------- data


def collect(maze, n: int, seed: int):
    """``n`` random trajectories as uint8 frames ``[n, T + 1, 1, S, S]``, actions ``[n, T, 2]``, states ``[n, T + 1, 2]``."""
    import torch

    from moprl import keys
    from moprl.pretrain.exploration import collect_random

    buffer, steps = collect_random(lambda: maze.make_env(seed=seed), num_trajectories=n, seed=seed)
    t = maze.episode_length
    data = buffer[:].reshape(n, t)
    ids = data.get(keys.TRAJ_IDS)
    if not (ids == ids[:, :1]).all():
        raise RuntimeError("the buffer does not hold whole trajectories in order")
    frames = torch.cat([data.get(keys.OBS)[:, :1], data.get((keys.NEXT, keys.OBS))], 1).contiguous()
    states = torch.cat([data.get(keys.STATE)[:, :1], data.get((keys.NEXT, keys.STATE))], 1).clone()
    if frames.dtype != torch.uint8:
        raise RuntimeError(f"frames must stay uint8, got {frames.dtype}")
    return frames, data.get(keys.ACTION).clone(), states, int(steps)


# ------------------------------------------------------------------------------------------- metrics


def position_errors(finder, frames, states, mpp: float) -> dict:
    """Per step ``k`` (1-based), the finder's error on ``frames [N, K, 1, S, S]`` against ``states [N, K, 2]``."""
    xy, seen = finder(frames)
    err = (xy - states).norm(dim=-1)  # [N, K]; a missing frame counts at the finder's fallback
    out = {}
    for k in range(1, frames.shape[1] + 1):
        e, s = err[:, k - 1], seen[:, k - 1]
        found = e[s]
        out[str(k)] = {"err": float(e.mean()), "err_px": float(e.mean()) / mpp, "median": float(e.median()),
                       "err_found": float(found.mean()) if found.numel() else None,
                       "found": float(s.float().mean()), "missing": int((~s).sum()), "n": int(s.numel())}
    return out


def pixel_rmse(pred, true) -> dict:
    """Per step, the RMSE in grey levels of uint8 frames ``[N, K, 1, S, S]`` (converted batch by batch)."""
    return {str(k + 1): float((pred[:, k].float() - true[:, k].float()).pow(2).mean().sqrt())
            for k in range(pred.shape[1])}


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - t))
    return sorted(times)[len(times) // 2]


def planning_costs(model, start, st: Settings, generator) -> dict:
    """ms per decode (one frame; a batch of kept candidates), per imagine call of a CEM population, per observe."""
    import torch

    one = start[:1]
    batch = start[torch.arange(st.decode_batch) % start.shape[0]]
    pop = start[torch.arange(st.population) % start.shape[0]]
    actions = torch.rand(st.population, st.plan_horizon, model.action_dim, generator=generator) * 0.6 - 0.3
    before = model.frames_decoded
    costs = {
        "decode_ms_one_frame": _median_ms(lambda: model.decode(one), 20),
        "decode_batch": st.decode_batch,
        "decode_ms_per_frame_in_batch": _median_ms(lambda: model.decode(batch), 5) / st.decode_batch,
        "imagine_population": st.population, "imagine_horizon": st.plan_horizon,
        "imagine_ms_sampled": _median_ms(lambda: model.imagine(pop, actions, generator=generator), 5),
        "imagine_ms_mean": _median_ms(lambda: model.imagine(pop, actions, sample=False), 5),
    }
    model.frames_decoded = before
    return costs


# ------------------------------------------------------------------------------------------- one seed


def _timed(phases: dict, name: str, fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, its wall clock stored as ``phases[name]``."""
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    phases[name] = time.perf_counter() - t
    return out


def run_seed(seed: int, st: Settings, run_dir: Path, log=print) -> dict:
    """One seed's collect, fit, evaluate and costs; writes ``run_dir/results.json`` and ``model.pt``."""
    import torch

    from moprl.domains import make_domain
    from moprl.models.latent import LatentVideoModel

    torch.set_num_threads(st.threads)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    maze = make_domain("maze_image", stepping=st.stepping, image_size=st.image_size)
    explore = make_domain("maze_image", stepping=st.stepping, image_size=st.image_size, f_max=maze.exploration_f_max)
    test_seed = rio.eval_seed_for(seed) + seed
    phases, t0 = {}, time.perf_counter()

    frames, actions, _, steps_train = _timed(phases, "collect_train", collect, explore, st.train_trajectories, seed)
    log(f"seed {seed}: collected {st.train_trajectories} training trajectories in {phases['collect_train']:.0f} s")
    test_frames, test_actions, test_states, steps_test = _timed(phases, "collect_test", collect, explore,
                                                                st.test_trajectories, test_seed)

    torch.manual_seed(seed)  # the model's initial weights: seeded once, here
    model = LatentVideoModel(2, st.image_size, channels=st.channels, belief_dim=st.belief_dim,
                             state_dim=st.state_dim, hidden_dim=st.hidden_dim, free_nats=st.free_nats,
                             kl_weight=st.kl_weight, foreground_weight=st.foreground_weight)
    history = _timed(phases, "fit", model.fit, frames, actions, epochs=st.epochs, batch_size=st.batch_size, lr=st.lr,
                     chunk_len=st.chunk_len, generator=torch.Generator().manual_seed(seed))
    fit_steps = st.epochs * math.ceil(st.train_trajectories / st.batch_size)
    log(f"seed {seed}: fit {fit_steps} steps in {phases['fit']:.0f} s, loss {history[0]:.1f} -> {history[-1]:.1f}")
    model.save(run_dir / "model.pt")

    t = time.perf_counter()
    c = st.context
    true, true_states = test_frames[:, c:], test_states[:, c:]
    preds = {"model": model.predict(test_frames, test_actions, context=c, sample=False),
             "model_sampled": model.predict(test_frames, test_actions, context=c, sample=True,
                                            generator=torch.Generator().manual_seed(seed + 1)),
             "copy_last": test_frames[:, c - 1:c].expand_as(true),
             "true_frames": true}
    cam = maze.score.camera
    mpp = cam.metres_per_pixel if cam is not None else 2 * maze.layout.arena_half / st.image_size
    position = {name: position_errors(maze.score.positions, p, true_states, mpp) for name, p in preds.items()}
    pixels = {name: pixel_rmse(p, true) for name, p in preds.items() if name != "true_frames"}
    phases["evaluate"] = time.perf_counter() - t

    costs = _timed(phases, "costs", planning_costs, model, model.observe(test_frames[:, :1])[:, -1], st,
                   torch.Generator().manual_seed(seed + 2))
    costs["fit_s_per_step"] = phases["fit"] / fit_steps
    phases["total"] = time.perf_counter() - t0
    record = {"seed": int(seed), "test_seed": int(test_seed), "run_dir": str(run_dir.absolute()),
              "settings": st._asdict(), "env_steps": {"train": steps_train, "test": steps_test},
              "fit": {"steps": fit_steps, "loss_per_epoch": [round(v, 3) for v in history]},
              "metres_per_pixel": mpp, "position": position, "pixel_rmse": pixels, "costs": costs,
              "phases_s": phases}
    rio.write_json(run_dir / "results.json", record)
    return record


# ------------------------------------------------------------------------------------------- summaries


def seed_means(records: Sequence[dict], predictor: str, what: str = "err") -> dict[str, float | None]:
    """The mean over seeds of ``position[predictor][k][what]`` at each horizon."""
    out = {}
    for k in HORIZONS:
        vals = [r["position"][predictor][str(k)][what] for r in records if str(k) in r["position"][predictor]]
        vals = [v for v in vals if v is not None]
        out[str(k)] = sum(vals) / len(vals) if vals else None
    return out


def final_line(records: Sequence[dict], split: str) -> str:
    means = {"video": seed_means(records, "model"), "copy": seed_means(records, "copy_last")}
    return (" ".join(f"{name}_pos_err_{k}={'nan' if m[str(k)] is None else format(m[str(k)], '.4f')}"
                     for name, m in means.items() for k in HORIZONS)
            + f" split={split} seeds={','.join(str(r['seed']) for r in records)}")


#: What a record made before a setting existed ran with (the model's behaviour at the time).
SETTINGS_BEFORE = page.SETTINGS_BEFORE


def changed_settings(record: dict) -> dict:
    """The settings in which a record differs from the current defaults (:class:`Settings`)."""
    return page.changed_settings(record, Settings()._asdict())


def reported(table: dict) -> tuple[str, list[dict]]:
    """The split the page leads with (held-out once any attempt finished) and its per-seed records: on the
    tuning seeds, the runs with the current settings (all runs if none has them)."""
    held = rio.reported_attempts(table.get("heldout"))
    if held:
        return "heldout", [a["result"] for a in held.values()]
    runs = sorted(table.get("tuning", {}).get("runs", []), key=lambda r: r["seed"])
    return "tuning", [r for r in runs if not changed_settings(r)] or runs


# ------------------------------------------------------------------------------------------- the page


def render(table: dict, analysis: str | None = None) -> str:
    """The page, from the results file alone (and the dated analysis, appended as it is)."""
    return page.render(table, analysis, Settings()._asdict())


def write_page(table: dict, results_md: Path = RESULTS_MD, analysis_md: Path = ANALYSIS_MD) -> None:
    results_md.write_text(render(table, analysis_md.read_text() if analysis_md.exists() else None))


# ------------------------------------------------------------------------------------------- running


def _end(results_json: Path, results_md: Path | None, rec: dict, status, wall: float, **kw) -> None:
    """Ends a held-out attempt in the results file (and rewrites the page)."""
    with rio.locked_json(results_json, empty_table()) as table:
        rio.end_attempt(rio.find_attempt(table["heldout"], rec["seed"], rec["attempt"]), status, wall_clock_s=wall,
                        **kw)
        if results_md is not None:
            write_page(table, results_md)


def run(seeds: Sequence[int], st: Settings, out: Path, results_json: Path = RESULTS_JSON,
        results_md: Path | None = RESULTS_MD, reattempt: bool = False) -> tuple[str, list[dict]]:
    """Runs each seed (tuning: recorded with its settings; held-out: one logged attempt); returns
    ``(split, this invocation's records)``."""
    split = rio.check_split(seeds)
    settings = st._asdict()
    frozen = {"script": SCRIPT, "settings": settings}
    done = []
    for seed in seeds:
        prov = rio.provenance()
        if split == "heldout":
            with rio.locked_json(results_json, empty_table()) as table:
                attempt = len(rio.attempts_of(table["heldout"], seed)) + 1
                run_dir = rio.attempt_run_dir(out, seed, attempt)
                rio.check_fresh(run_dir)
                rec = rio.begin_attempt(table["heldout"], seed, run_dir, frozen, prov, reattempt=reattempt)
                table["choice"] = {"settings": settings, "why": CHOICE}
            t = time.perf_counter()
            try:
                result = run_seed(seed, st, run_dir)
            except BaseException as exc:  # the attempt is logged as failed whatever stopped it
                _end(results_json, results_md, rec, "failed", time.perf_counter() - t,
                     error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}")
                raise
            _end(results_json, results_md, rec, "finished", time.perf_counter() - t, result=result)
        else:
            result = run_seed(seed, st, Path(out) / "tuning" / f"seed{seed}")
            result.update(command=prov["command"], provenance=prov)
            with rio.locked_json(results_json, empty_table()) as table:
                runs = table["tuning"]["runs"]
                runs[:] = [r for r in runs if (r["seed"], r["settings"]) != (seed, settings)] + [result]
                if results_md is not None:
                    write_page(table, results_md)
        done.append(result)
        print(f"seed {seed}: " + final_line([result], split), flush=True)
    return split, done


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    for name, default in Settings._field_defaults.items():  # one option per setting; --chunk-len none: whole
        kind = (lambda v: None if v.lower() == "none" else int(v)) if name == "chunk_len" else type(default)
        parser.add_argument(f"--{name.replace('_', '-')}", type=kind, default=default)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="run folders: OUT/seed<k> (held-out), "
                        "OUT/tuning/seed<k>")
    parser.add_argument("--json", type=Path, default=RESULTS_JSON, help="the results file")
    parser.add_argument("--page", type=Path, default=RESULTS_MD, help="the page written from it")
    parser.add_argument("--reattempt", action="store_true", help="held-out seeds: allow another attempt")
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the results file")
    args = parser.parse_args(argv)
    if args.render:
        table = json.loads(args.json.read_text())
        write_page(table, args.page)
        split, records = reported(table)
        if records:
            print(final_line(records, split))
        return
    st = Settings(**{name: getattr(args, name) for name in Settings._fields})
    split, _ = run(args.seeds, st, args.out, args.json, args.page, args.reattempt)
    table = json.loads(args.json.read_text())
    records = ([a["result"] for a in rio.reported_attempts(table["heldout"]).values()] if split == "heldout" else
               [r for r in table["tuning"]["runs"] if r["settings"] == st._asdict()])
    print(final_line(sorted(records, key=lambda r: r["seed"]), split))


if __name__ == "__main__":
    main()
