"""End to end with a scripted person in the browser: the maze recipe with ``labeler=web``, answered through the page.

Runs the MoP-RL recipe twice with the same seed: once with the in-process synthetic labeler, once with
``labeler=web`` (waiting mode), where a Playwright "person" in headless Chromium answers every query on the
labeling page. The person decides only from what the page draws: it reads each trajectory's coordinates from
the page's SVG (the ``points`` of the drawn path, written at full float32 precision), never from the JSON
API, and answers with :class:`~moprl.preferences.labelers.SyntheticLabeler`'s rule (the synthetic run's
``labeler.*`` settings), by click and by key in turn. Every response the page receives is recorded and
checked for ground truth (no reward, return or score key; none of the synthetic run's true returns).

If the page shows the right pairs in the right order and records the right answers, the two runs' stored
pairs, labels and ``results.json`` histories are equal (labels' source, labeler id, timestamps and the
``time/*`` figures differ by nature). Printed::

    browser_labels=60 identical_to_synthetic=true label_latency_ms_p50=... stall_s_per_episode=... (max ...)
    loop_s=... person_s=... labeling_s=... synthetic_loop_s=... synthetic_labeling_s=... ground_truth_leaks=0

* ``label_latency_ms_p50``: from the answer's click (the page's clock) to the dataset write (the chunk's
  ``created``; same machine, same clock);
* ``stall_s_per_episode``: per episode with queries, how long the loop waited for its answers
  (``time/label_s``) beyond the person's own time (each answer's ``answered_at - shown_at``), the mean
  (and the max beside it): the page's polling, rendering, requests and writes;
* ``loop_s``: the web run's own wall clock (``results.json``'s, less the world phase if it made the world)
  minus the person's time, beside ``synthetic_loop_s``, the synthetic run's; both are dominated by
  planning (collection and evaluation), which the machine's load sways. ``labeling_s``: the part of
  ``loop_s`` spent on the queries (the sum of the stalls), beside the synthetic labeler's
  ``synthetic_labeling_s``.

Measured (seed 0, default maze config, 2-core CPU shared with two other runs, ``threads=1``):
``browser_labels=60 identical_to_synthetic=true label_latency_ms_p50=5.8 stall_s_per_episode=0.351`` (max 0.419
over 15 episodes), ``ground_truth_leaks=0``; ``loop_s=402.6 person_s=3.0 labeling_s=5.3 synthetic_loop_s=478.2``
(``docs/teach.md``).

Usage:
    python benchmarks/browser_labeling.py [--seed 0] [--threads 1] [--runs-root DIR] [KEY=VALUE ...]
    python benchmarks/browser_labeling.py --from-runs SYNTHETIC_RUN WEB_RUN   # the comparison and timings only

KEY=VALUE are recipe overrides for both runs (e.g. the tests' tiny budget). Needs the ``[web]`` extra,
Playwright and Debian's ``chromium`` (``--chromium PATH``).
"""

from __future__ import annotations

import argparse
import json
import os
import queue as queue_mod
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: Keys no response the page receives may hold (at any depth).
FORBIDDEN_KEYS = {"reward", "reward_hat", "true_return", "perceived_return", "model_return", "info_gain",
                  "query_score", "return", "rewards", "returns", "score"}
#: Stored pair keys that differ between a person's and the synthetic labeler's labels by nature.
DIFFERENT_BY_NATURE = ("timestamp", "shown_timestamp", "source", "labeler_id")
KEYS_BY_CHOICE = {"left": "ArrowLeft", "right": "ArrowRight", "tie": "ArrowDown", "skip": " "}

READ_PAGE = """() => {
  const stage = document.querySelector('#stage');
  if (stage.hidden || !stage.dataset.queryId) return null;
  const sides = ['left', 'right'].map((side) => {
    const svg = document.querySelector(`#${side} svg[data-view=maze]`);
    return {start: svg.dataset.startIncluded === '1', points: svg.querySelector('polyline.traj').getAttribute('points')};
  });
  return {id: stage.dataset.queryId, sides};
}"""


def recipe_cmd(overrides: list[str]) -> list[str]:
    return [sys.executable, "-m", "moprl_recipes.mop_rl", *overrides]


def run_dir_of(stdout: str) -> Path:
    m = re.search(r"results=(\S+)/results\.json", stdout)
    if m is None:
        raise RuntimeError(f"no results line in the recipe's output: {stdout[-2000:]}")
    return Path(m.group(1))


class ScriptedPerson:
    """Answers the page's queries from its drawing, with the synthetic labeler's rule."""

    def __init__(self, page: Any, rule: Any) -> None:
        self.page, self.rule = page, rule
        self.answers: list[dict] = []
        self.received: list[tuple[str, bytes]] = []
        page.on("response", self._record)

    def _record(self, response: Any) -> None:
        if "/api/" in response.url:
            try:
                self.received.append((response.url, response.body()))
            except Exception:  # noqa: BLE001 - a response cut by the recipe's exit
                pass

    def read(self) -> tuple[str, Any] | None:
        """The shown query's id and its two trajectories ``[1, 2, H, 2]`` (float32), read from the SVG."""
        import torch

        shown = self.page.evaluate(READ_PAGE)
        if shown is None:
            return None
        sides = []
        for side in shown["sides"]:
            pts = [[float(v) for v in p.split(",")] for p in side["points"].split()]
            sides.append(pts[1:] if side["start"] else pts)  # step 0 is the start state
        return shown["id"], torch.tensor([sides], dtype=torch.float32)

    def decide(self, obs: Any) -> str:
        from tensordict import TensorDict

        from moprl import keys

        out = self.rule.label(TensorDict({keys.OBS: obs}, [1]))
        label, mask = float(out[keys.PREF_LABEL][0]), bool(out[keys.PREF_MASK][0])
        return "skip" if not mask else {1.0: "left", 0.0: "right", 0.5: "tie"}[label]

    def answer_one(self, last: str | None, alive) -> str | None:
        """Waits for a query other than ``last``, answers it and waits for the stored reply; its id, or ``None``."""
        from playwright.sync_api import TimeoutError as PWTimeout

        while alive():
            try:
                self.page.wait_for_function(
                    "(last) => { const s = document.querySelector('#stage');"
                    " return !s.hidden && s.dataset.queryId && s.dataset.queryId !== last; }",
                    arg=last, timeout=500)
                break
            except PWTimeout:
                continue
        else:
            return None
        qid, obs = self.read()
        choice = self.decide(obs)
        done = self.page.evaluate("window.moprlLog.length")
        if len(self.answers) % 2 == 0:
            self.page.click(f"button.choose[data-choice={choice}]")
        else:
            self.page.keyboard.press(KEYS_BY_CHOICE[choice])
        self.page.wait_for_function(f"window.moprlLog.length > {done}", timeout=60_000)
        self.answers.append({"id": qid, "choice": choice})
        return qid


def _drain(stream, sink: list[str], lines: queue_mod.Queue | None = None) -> None:
    for line in stream:
        sink.append(line)
        if lines is not None:
            lines.put(line)


def _url(proc: subprocess.Popen, lines: queue_mod.Queue, err: list[str]) -> str:
    while True:
        try:
            line = lines.get(timeout=1)
        except queue_mod.Empty:
            if proc.poll() is not None:
                raise RuntimeError(f"the web run ended before its URL: {''.join(err)[-3000:]}") from None
            continue
        if line.startswith("label at "):
            return line.split(" ", 2)[2].strip()


def run_web(overrides: list[str], chromium: str, rule: Any, timeout_s: float) -> tuple[Path, float, ScriptedPerson]:
    """The web run with the scripted person; returns its run folder, wall clock and the person.

    The browser is up before the recipe starts, so the person is at the page when the first queries come.
    """
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True)
        page = browser.new_page(viewport={"width": 1100, "height": 760})
        person = ScriptedPerson(page, rule)
        t0 = time.perf_counter()
        proc = subprocess.Popen(recipe_cmd([*overrides, "labeler=web", "labeler.port=0"]), cwd=ROOT, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                env=dict(os.environ, PYTHONPATH=str(ROOT)))
        out, err, lines = [], [], queue_mod.Queue()
        threading.Thread(target=_drain, args=(proc.stdout, out), daemon=True).start()
        threading.Thread(target=_drain, args=(proc.stderr, err, lines), daemon=True).start()
        try:
            page.goto(_url(proc, lines, err))
            page.fill("#name-input", "scripted-person")
            page.click("#name-form button[type=submit]")
            last, deadline = None, time.monotonic() + timeout_s
            while proc.poll() is None and time.monotonic() < deadline:
                last = person.answer_one(last, alive=lambda: proc.poll() is None) or last
            proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        finally:
            if proc.poll() is None:
                proc.kill()
            browser.close()
    if proc.returncode != 0:
        raise RuntimeError(f"the web run failed ({proc.returncode}): {''.join(err)[-3000:]}")
    return run_dir_of("".join(out)), time.perf_counter() - t0, person


def compare(syn_dir: Path, web_dir: Path) -> list[str]:
    """What differs between the two runs' stored pairs, labels and results histories (empty: nothing)."""
    from moprl.preferences.dataset import PreferenceDataset

    a = PreferenceDataset(syn_dir / "preferences").as_tensordict()
    b = PreferenceDataset(web_dir / "preferences").as_tensordict()
    diffs = []
    if a.batch_size != b.batch_size:
        return [f"{a.batch_size[0]} synthetic pairs, {b.batch_size[0]} web pairs"]
    names_a = {k for k in a.keys(True, True) if str(k) not in DIFFERENT_BY_NATURE}
    names_b = {k for k in b.keys(True, True) if str(k) not in DIFFERENT_BY_NATURE}
    if names_a != names_b:
        diffs.append(f"stored keys differ: {sorted(map(str, names_a ^ names_b))}")
    import torch

    diffs += [f"stored {k!r} differs" for k in sorted(names_a & names_b, key=str) if not torch.equal(a.get(k), b.get(k))]
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (syn_dir, web_dir))

    def history(res):
        return [{k: v for k, v in h.items() if not k.startswith("time/")} for h in res["history"]]

    if history(ra) != history(rb):
        diffs.append("results.json history differs")
    for field in ("eval/success_rate", "eval/return", "num_queries", "num_labels", "env_steps", "model_steps"):
        if ra.get(field) != rb.get(field):
            diffs.append(f"results.json {field}: {ra.get(field)} vs {rb.get(field)}")
    return diffs


def ground_truth_leaks(person: ScriptedPerson, syn_dir: Path) -> list[str]:
    """Forbidden keys or true-return values in what the page received."""
    import torch

    from moprl import keys

    truth = []
    for path in sorted((syn_dir / "audit").glob("audit-*.pt")):
        rec = torch.load(path, weights_only=True)
        for key in (keys.TRUE_RETURN, keys.PERCEIVED_RETURN):
            if key in rec:
                truth += [v for v in rec[key].flatten().tolist() if v != 0.0]
    needles = {repr(float(v)) for v in truth} | {repr(float(torch.tensor(v, dtype=torch.float32))) for v in truth}
    leaks = []

    def walk(node, where):
        if isinstance(node, dict):
            for k, v in node.items():
                if k in FORBIDDEN_KEYS:
                    leaks.append(f"{where}: key {k!r}")
                walk(v, where)
        elif isinstance(node, list):
            for v in node:
                walk(v, where)

    for url, body in person.received:
        text = body.decode("utf-8", "replace")
        if body[:8] == b"\x89PNG\r\n\x1a\n":
            continue
        try:
            walk(json.loads(text), url)
        except ValueError:
            leaks.append(f"{url}: not JSON")
        leaks += [f"{url}: a true return {n}" for n in needles if re.search(rf"(?<![\d.]){re.escape(n)}(?!\d)", text)]
    return leaks


def timing(web_dir: Path) -> dict[str, float]:
    """Latency, stall and the person's time, from the web run's chunks and its csv logs."""
    import torch

    from moprl import keys

    latency, person_by_episode = [], {}
    for path in sorted((web_dir / "preferences").glob("chunk-*.pt")):
        blob = torch.load(path, weights_only=True)
        data = blob["data"]
        answered, shown = float(data[keys.PREF_TIME][0]), float(data[keys.PREF_SHOWN_TIME][0])
        latency.append(1000.0 * (float(blob["created"]) - answered))
        episode = int(data[keys.QUERY_ID][0, 0])
        person_by_episode[episode] = person_by_episode.get(episode, 0.0) + (answered - shown)
    waits = {}
    for csv in (web_dir / "logs").glob("*/scalars/time/label_s.csv"):
        for line in csv.read_text().split():
            step, value = line.split(",")
            waits[int(step) - 1] = float(value)  # logged at the episode count after the episode
    stalls = [waits[e] - person_by_episode.get(e, 0.0) for e in sorted(waits) if e in person_by_episode]
    return {"label_latency_ms_p50": statistics.median(latency) if latency else float("nan"),
            "stall_s_per_episode": statistics.mean(stalls) if stalls else float("nan"),
            "stall_s_max": max(stalls) if stalls else float("nan"),
            "person_s": sum(person_by_episode.values()), "episodes_with_queries": float(len(stalls)),
            "stalls_s": stalls, "waits_s": [waits[e] for e in sorted(waits)]}


def run_times(run_dir: Path) -> dict[str, float]:
    """A run's wall clock (``results.json``), its world phase (when it made the world) and its labeling time."""
    sums: dict[str, float] = {}
    for csv in (run_dir / "logs").glob("*/scalars/time/*.csv"):
        sums[csv.stem] = sum(float(line.split(",")[1]) for line in csv.read_text().split())
    wall = float(json.loads((run_dir / "results.json").read_text())["wall_clock_s"])
    return {"wall_s": wall, "world_s": sums.get("exploration_s", 0.0) + sums.get("dynamics_fit_s", 0.0),
            "label_s": sums.get("label_s", 0.0)}


def summary(syn_dir: Path, web_dir: Path) -> dict[str, Any]:
    """What the two run folders show: the differences, the web run's latency and stall, and both runs' times."""
    t, ws, ss = timing(web_dir), run_times(web_dir), run_times(syn_dir)
    return {"identical_to_synthetic": not (diffs := compare(syn_dir, web_dir)), "differences": diffs, **t,
            "loop_s": ws["wall_s"] - ws["world_s"] - t["person_s"], "labeling_s": ws["label_s"] - t["person_s"],
            "synthetic_loop_s": ss["wall_s"] - ss["world_s"], "synthetic_labeling_s": ss["label_s"],
            "synthetic_run": str(syn_dir), "web_run": str(web_dir)}


def _line(res: dict[str, Any]) -> str:
    return (f"identical_to_synthetic={str(res['identical_to_synthetic']).lower()} "
            f"label_latency_ms_p50={res['label_latency_ms_p50']:.1f} stall_s_per_episode={res['stall_s_per_episode']:.3f} "
            f"(max {res['stall_s_max']:.3f}, {int(res['episodes_with_queries'])} episodes) "
            f"loop_s={res['loop_s']:.1f} person_s={res['person_s']:.1f} labeling_s={res['labeling_s']:.1f} "
            f"synthetic_loop_s={res['synthetic_loop_s']:.1f} synthetic_labeling_s={res['synthetic_labeling_s']:.1f}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--runs-root", default=None, help="where both runs go (default: a temporary folder, removed)")
    p.add_argument("--chromium", default=shutil.which("chromium") or shutil.which("chromium-browser"))
    p.add_argument("--timeout-s", type=float, default=7200.0)
    p.add_argument("--from-runs", nargs=2, metavar=("SYNTHETIC_RUN", "WEB_RUN"), default=None,
                   help="compare two finished run folders (no browser): the identity and the timings")
    p.add_argument("overrides", nargs="*", help="recipe overrides for both runs (KEY=VALUE)")
    args = p.parse_args(argv)
    if args.from_runs:
        res = summary(Path(args.from_runs[0]), Path(args.from_runs[1]))
        print(_line(res))
        for d in res["differences"]:
            print(f"  {d}")
        return res
    if not args.chromium:
        raise SystemExit("no chromium: apt-get install chromium (or --chromium PATH)")

    from omegaconf import OmegaConf

    from moprl.preferences.labelers import SyntheticLabeler
    from moprl_recipes import factories as F

    root = Path(args.runs_root) if args.runs_root else Path(tempfile.mkdtemp(prefix="browser-labeling-"))
    common = [f"seed={args.seed}", f"threads={args.threads}", "logger=csv", "progress=false",
              f"runs_root={root}", *args.overrides]
    try:
        out = subprocess.run(recipe_cmd(common), cwd=ROOT, capture_output=True, text=True,
                             env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if out.returncode != 0:
            raise RuntimeError(f"the synthetic run failed: {out.stderr[-3000:]}")
        syn_dir = run_dir_of(out.stdout)
        cfg = OmegaConf.load(syn_dir / "config.yaml")
        lab = cfg.labeler
        rule = SyntheticLabeler(F.make_domain(cfg).reward_fn, mode=lab.mode, threshold=lab.threshold, beta=float(lab.beta),
                                eps_mistake=lab.eps_mistake, gamma=lab.gamma)  # the recipe's rule
        web_dir, _, person = run_web(common, args.chromium, rule, args.timeout_s)
        leaks = ground_truth_leaks(person, syn_dir)
        res = {"browser_labels": len(person.answers), **summary(syn_dir, web_dir), "ground_truth_leaks": leaks}
    finally:
        if not args.runs_root:
            shutil.rmtree(root, ignore_errors=True)
    print(f"browser_labels={res['browser_labels']} {_line(res)} ground_truth_leaks={len(leaks)}")
    for d in res["differences"] + leaks:
        print(f"  {d}")
    return res


if __name__ == "__main__":
    main()
