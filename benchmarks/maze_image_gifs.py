"""The Maze-Image GIFs of the docs, from a finished run folder: a query pair of predicted frames and an evaluation rollout.

* ``docs/assets/maze_image_query_pair.gif``: one answered query of the run (its first, unless
  ``--pair``), the two candidates' *decoded* frames side by side (A left, B right), as the synthetic
  labeler judged them and the labeling page animates them;
* ``docs/assets/maze_image_eval.gif``: the run's planner replayed in the real env
  (:func:`moprl_recipes.replay.replay`), the env's own 64 x 64 frames, scaled up (the first episode
  that succeeds, else the first).

Usage:
    python benchmarks/maze_image_gifs.py RUN_DIR [--pair 3] [--episodes 4] [--seed 20000]

Final line: ``query_pair_gif=PATH label=A|B|tie eval_gif=PATH eval_success=...``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "docs" / "assets"


def query_pair_gif(run_dir: Path, path: Path, index: int = 0, size: int = 160, fps: float = 6.0) -> tuple[Path, str]:
    """Writes answered query ``index`` of the run's labels (D-REX pairs left out) as a GIF; returns it and its label."""
    from moprl import keys
    from moprl.preferences.dataset import PreferenceDataset
    from moprl_recipes.domain_config import make_domain
    from moprl_recipes.frames import pair_frames, write_gif
    from moprl_recipes.run_folder import open_run

    run = open_run(run_dir, need_checkpoint=True, allow_unfinished=True)
    pairs = PreferenceDataset(run.path / "preferences").as_tensordict(sources=["synthetic", "human"], answered_only=True)
    if not 0 <= index < len(pairs):
        raise SystemExit(f"{run.path} has {len(pairs)} answered queries; --pair {index} is not one of them")
    domain = make_domain(run.cfg)
    obs, label = pairs[index].get(keys.OBS), float(pairs[index].get(keys.PREF_LABEL))
    a, b = (list(domain.render_frames(obs[i], size=size)) for i in (0, 1))
    name = "tie" if label == 0.5 else ("A" if label > 0.5 else "B")
    return write_gif(path, pair_frames(a, b), fps=fps), name


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--pair", type=int, default=0, help="the answered query shown (in label order)")
    parser.add_argument("--episodes", type=int, default=4, help="evaluation episodes replayed for the rollout GIF")
    parser.add_argument("--seed", type=int, default=None, help="their first env seed (default: the run's eval.seed)")
    parser.add_argument("--out", type=Path, default=ASSETS)
    args = parser.parse_args(argv)
    from moprl_recipes.replay import replay

    pair, label = query_pair_gif(args.run_dir, args.out / "maze_image_query_pair.gif", args.pair)
    res = replay(args.run_dir, episodes=args.episodes, seed=args.seed, gif=args.out / "maze_image_eval.gif",
                 allow_unfinished=True)
    print(f"query_pair_gif={pair} label={label} eval_gif={res['gif']} eval_success={res.get('eval/success_rate')}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
