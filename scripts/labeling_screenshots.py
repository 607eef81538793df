"""Screenshots of the labeling page for the docs: ``docs/assets/labeling_<domain>.png``.

Serves each domain's page on a tiny query queue in a temporary folder and photographs it in headless
Chromium (Playwright driving Debian's ``chromium``). With ``--run RUN_DIR`` the page of ``--run-domain``
(default ``maze_lowdim``) shows a pair that a MoP-RL run really asked (imagined trajectories from its
``preferences/``); otherwise the pairs are real trajectories of each env (a scripted controller against random
actions from the same start), standing in for imagined ones: the page draws any states the same way.
Not run by the tests (they leave the checkout clean).

Usage:
    python scripts/labeling_screenshots.py [--out docs/assets] [--run RUN_DIR] [--chromium PATH]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from moprl import keys  # noqa: E402
from moprl.domains import make_domain  # noqa: E402
from moprl.labeling import LabelingServer, QueryQueue, QueryRenderer  # noqa: E402
from moprl.preferences.dataset import PreferenceDataset  # noqa: E402

HORIZON = 20  # steps of each trajectory shown


def rollout_pair(domain, seed: int, horizon: int) -> TensorDict:
    """One pair [1]: the domain's reference (or a steady) policy and random actions from the same start."""
    from torchrl.envs.utils import RandomPolicy

    trajs, start = [], None
    for k, policy_name in enumerate(("reference", "random")):
        env = domain.make_env(seed=seed)  # the same start
        torch.manual_seed(seed + 17 * k)  # two random trajectories differ where there is no reference
        policy = domain.reference_policy() if policy_name == "reference" else None
        if policy is None:
            policy = RandomPolicy(env.action_spec)
        td = env.rollout(horizon, policy, break_when_any_done=False)
        start = td.get(keys.OBS)[0]
        trajs.append(td.get(keys.NEXT_OBS).float())
        env.close()
    obs = torch.stack(trajs)[None]  # [1, 2, H, D]
    return TensorDict({keys.OBS: obs, keys.START_OBS: start.float().expand(1, 2, -1).clone(),
                       keys.QUERY_ID: torch.tensor([[3, 0]])}, [1])


def asked_pair(run_dir: Path, index: int) -> TensorDict:
    """Pair ``index`` that a run asked, as its queue held it (no label)."""
    stored = PreferenceDataset(Path(run_dir) / "preferences").as_tensordict(sources=["synthetic", "human"])
    pair = stored[index:index + 1]
    return pair.select(*[k for k in (keys.OBS, keys.ACTION, keys.START_OBS, keys.QUERY_ID) if k in pair.keys()])


def shoot(name: str, out: Path, chromium: str, seed: int = 0, pair: TensorDict | None = None) -> Path:
    from playwright.sync_api import sync_playwright

    domain = make_domain(name, horizon=HORIZON)
    folder = Path(tempfile.mkdtemp(prefix=f"labeling-{name}-"))
    try:
        queue = QueryQueue(folder / "labeling", PreferenceDataset(folder / "preferences"), run="seed0")
        queue.submit(pair if pair is not None else rollout_pair(domain, seed, HORIZON))
        queue.loop_state = "waiting"
        with LabelingServer(queue, QueryRenderer(domain, frame_size=200), port=0, token="docs") as server:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=chromium, headless=True)
                page = browser.new_page(viewport={"width": 1100, "height": 860})
                page.add_init_script("localStorage.setItem('moprl.labeler', 'alice')")
                page.goto(server.url)
                page.wait_for_selector("#stage[data-query-id]")
                if callable(getattr(domain, "render_frames", None)):  # MuJoCo frames, from the render thread
                    page.wait_for_selector("#right canvas[data-loaded]", timeout=120_000)
                time.sleep(0.14 * HORIZON * 0.6)  # the animation part-way along
                path = out / f"labeling_{name}.png"
                page.screenshot(path=str(path), full_page=True)
                browser.close()
        return path
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(ROOT / "docs" / "assets"))
    p.add_argument("--chromium", default=shutil.which("chromium") or shutil.which("chromium-browser"))
    p.add_argument("--domains", nargs="*", default=["maze_lowdim", "hopper", "itch"])
    p.add_argument("--run", default=None, help="a MoP-RL run folder: its domain's page shows a pair it asked")
    p.add_argument("--run-domain", default="maze_lowdim", help="the domain of --run")
    p.add_argument("--pair", type=int, default=40, help="which of its pairs")
    args = p.parse_args()
    if not args.chromium:
        raise SystemExit("no chromium: apt-get install chromium (or --chromium PATH)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.domains:
        pair = asked_pair(Path(args.run), args.pair) if args.run and name == args.run_domain else None
        print(shoot(name, out, args.chromium, pair=pair))


if __name__ == "__main__":
    main()
