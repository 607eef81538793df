"""The online loop with a person's labeler: labeler=web in waiting and non-waiting mode, kill and rerun.

A scripted person answers through the JSON API with SyntheticLabeler's rule (the browser version, which
reads the page's drawing instead, is benchmarks/browser_labeling.py and its test).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.envs.ground_truth import maze_reward
from moprl.preferences.dataset import PreferenceDataset
from moprl.preferences.labelers import SyntheticLabeler

pytest.importorskip("fastapi", reason="labeler=web needs the [web] extra: pip install -e '.[web]'")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY, _cfg, _run  # noqa: E402

IGNORED = (keys.PREF_TIME, keys.PREF_SHOWN_TIME, keys.PREF_SOURCE, keys.PREF_LABELER)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ApiPerson(threading.Thread):
    """Answers the pending queries of the page at ``port``, oldest first, with the synthetic rule on the drawn path."""

    def __init__(self, port: int, token_file: Path) -> None:
        super().__init__(daemon=True)
        self.port, self.token_file = port, token_file
        self.rule = SyntheticLabeler(maze_reward)
        self.answered: list[str] = []  # acknowledged by the server
        self.done = threading.Event()

    def _call(self, path: str, body: dict | None = None):
        token = self.token_file.read_text().strip()
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", headers={
            "Authorization": f"Bearer {token}", "Content-Type": "application/json"},
            data=None if body is None else json.dumps(body).encode())
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read())

    def run(self) -> None:
        while not self.done.is_set():
            try:
                self.answer_first()
            except OSError:  # not up yet, or killed mid-request
                time.sleep(0.05)
            time.sleep(0.02)

    def answer_first(self) -> None:
        for qid in [q["id"] for q in self._call("/api/status")["queries"]][:1]:
            view = self._call(f"/api/queries/{qid}")
            obs = torch.tensor([[view[s]["path"][1:] for s in ("left", "right")]], dtype=torch.float32)
            out = self.rule.label(TensorDict({keys.OBS: obs}, [1]))
            label, mask = float(out[keys.PREF_LABEL][0]), bool(out[keys.PREF_MASK][0])
            choice = "skip" if not mask else {1.0: "left", 0.0: "right", 0.5: "tie"}[label]
            now = time.time()
            self._call(f"/api/queries/{qid}/answer", {"choice": choice, "labeler": "api-person",
                                                       "shown_at": now, "answered_at": now})
            self.answered.append(qid)


def _same_pairs(a_dir: Path, b_dir: Path) -> None:
    a = PreferenceDataset(a_dir / "preferences").as_tensordict()
    b = PreferenceDataset(b_dir / "preferences").as_tensordict()
    assert a.batch_size == b.batch_size and a.batch_size[0] > 0
    names = {k for k in a.keys(True, True) if k not in IGNORED}
    assert names == {k for k in b.keys(True, True) if k not in IGNORED}
    for key in names:
        assert torch.equal(a.get(key), b.get(key)), f"dataset {key} differs"


def _history(run_dir: Path) -> list[dict]:
    res = json.loads((run_dir / "results.json").read_text())
    return [{k: v for k, v in h.items() if not k.startswith("time/")} for h in res["history"]]


def test_a_person_answering_with_the_synthetic_rule_gives_the_synthetic_run(tmp_path):
    port = _free_port()
    web_dir = tmp_path / "web"
    person = ApiPerson(port, web_dir / "labeling" / "token")
    person.start()
    web = _run(_cfg(web_dir, "labeler=web", f"labeler.port={port}"))
    person.done.set()
    syn = _run(_cfg(tmp_path / "syn"))
    assert web["num_queries"] == syn["num_queries"] == 5 and web["num_labels"] == syn["num_labels"]
    assert person.answered == [f"web-e{e}-q{i}" for e, i in ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0))]
    _same_pairs(tmp_path / "syn", web_dir)
    assert _history(tmp_path / "syn") == _history(web_dir)
    assert PreferenceDataset(web_dir / "preferences").labeler_ids == ["api-person"]


def test_not_waiting_the_synthetic_run_is_unchanged_and_a_web_run_goes_on_planning(tmp_path):
    waiting = _run(_cfg(tmp_path / "wait"))
    polled = _run(_cfg(tmp_path / "poll", "+labeler.wait=false"))
    _same_pairs(tmp_path / "wait", tmp_path / "poll")
    assert _history(tmp_path / "wait") == _history(tmp_path / "poll") and polled["num_queries"] == 5

    nobody = _run(_cfg(tmp_path / "web", "labeler=web", "labeler.wait=false", "labeler.port=0"))
    # nobody answered: the loop planned on, the queries count as asked (the budget is exact) and wait on disk
    assert nobody["episodes"] == 3 and nobody["num_queries"] == 5 and nobody["num_labels"] == 0
    assert len(list((tmp_path / "web" / "labeling" / "pending").glob("*.pt"))) == 5
    assert len(PreferenceDataset(tmp_path / "web" / "preferences")) == 0
    assert waiting["episodes"] == 3


HARNESS = """
import os, signal
from moprl.labeling import queue as q
kill_after = int(os.environ["KILL_AFTER_ANSWERS"])
record = q.QueryQueue._record
def record_then_die(self, *a, **k):
    out = record(self, *a, **k)
    if len(self._events) == kill_after:
        os.kill(os.getpid(), signal.SIGKILL)
    return out
q.QueryQueue._record = record_then_die
from moprl_recipes.mop_rl.main import main
main()
"""


@pytest.mark.slow
def test_killing_the_recipe_mid_episode_and_rerunning_shows_the_unanswered_queries_again(tmp_path):
    port = _free_port()
    run_dir, script = tmp_path / "web", tmp_path / "harness.py"
    script.write_text(HARNESS)
    args = [sys.executable, str(script), *TINY, f"run_dir={run_dir}", f"worlds_dir={run_dir}/worlds",
            "labeler=web", f"labeler.port={port}"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), WANDB_MODE="offline")

    person = ApiPerson(port, run_dir / "labeling" / "token")
    person.start()
    # killed right after its 3rd answer was stored: episode 1's second query was never answered
    out = subprocess.run(args, env=dict(env, KILL_AFTER_ANSWERS="3"), cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
    assert f"label at http://127.0.0.1:{port}/?token=" in out.stderr
    assert sorted(p.stem for p in (run_dir / "labeling" / "pending").glob("*.pt")) == ["web-e1-q1"]
    before = {p.name: p.read_bytes() for p in (run_dir / "preferences").glob("chunk-*.pt")}
    assert len(before) == 3

    out = subprocess.run(args, env=dict(env, KILL_AFTER_ANSWERS="-1"), cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    person.done.set()
    assert out.returncode == 0, out.stderr[-3000:]
    assert "resumed from checkpoint ckpt-000001 (episode 1)" in out.stderr
    # the same queries under the same ids; the answered ones were not asked again (the kill cut the
    # acknowledgement of e1-q0, which was stored: a page would post it again and get the stored answer)
    assert person.answered == ["web-e0-q0", "web-e0-q1", "web-e1-q1", "web-e2-q0"]
    for name, data in before.items():
        assert (run_dir / "preferences" / name).read_bytes() == data
    stored = PreferenceDataset(run_dir / "preferences").as_tensordict()
    assert stored[keys.QUERY_ID].tolist() == [[0, 0], [0, 1], [1, 0], [1, 1], [2, 0]]  # each once

    syn = _run(_cfg(tmp_path / "syn"))
    _same_pairs(tmp_path / "syn", run_dir)
    assert _history(tmp_path / "syn") == _history(run_dir) and syn["num_queries"] == 5


def test_labeler_web_config_errors(tmp_path):
    from moprl_recipes import factories as F

    F.validate_mop_rl(_cfg(tmp_path, "labeler=web"))
    for extra, match in ((["labeler.host=0.0.0.0", "labeler.token=false"], "labeler.token=false serves"),
                         (["labeler.timeout_s=-1"], "labeler.timeout_s"), (["labeler.port=70000"], "labeler.port"),
                         (["labeler.wait=maybe"], "labeler.wait")):
        with pytest.raises(F.ConfigError, match=match):
            F.validate_mop_rl(_cfg(tmp_path, "labeler=web", *extra))
    with pytest.raises(F.ConfigError, match="labeler.kind must be one of"):  # PEBBLE's loop labels synthetically
        F.validate_common(_cfg(tmp_path, "labeler=web"))
