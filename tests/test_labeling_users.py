"""Two people label for two runs on one maze world at the same time, in a real browser: no label crosses over.

Each run (user B and user C of :data:`moprl.domains.maze.MAZE_USERS`) has its own query queue, preference
dataset, labeling server, URL and token; each person has a browser context of their own. The browser fixtures
and the page helpers are the ones of ``tests/test_labeling_browser.py`` (skips without Chromium; under CI fails).
"""

from __future__ import annotations

import sys
import urllib.error
import urllib.request
from pathlib import Path

import torch

from moprl import keys
from moprl.domains import make_domain
from moprl.preferences.dataset import PreferenceDataset

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_labeling_browser as browser_tests  # noqa: E402
from test_labeling import maze_pairs  # noqa: E402
from test_labeling_browser import _answer, _current, _start_labeling  # noqa: E402

# the browser tests' fixtures, shared (not copied): the system Chromium, one browser per module
chromium, browser = browser_tests.chromium, browser_tests.browser

#: what each answer stores: (label, mask)
STORED = {"click:left": (1.0, True), "ArrowLeft": (1.0, True), "click:right": (0.0, True), "ArrowRight": (0.0, True),
          "ArrowDown": (0.5, True), "Space": (0.5, False)}


def _status(url: str, token: str) -> int:
    base = url.split("?", 1)[0]
    try:
        with urllib.request.urlopen(f"{base}api/status?token={token}", timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as err:
        return err.code


def test_two_people_label_two_runs_at_once_and_each_dataset_holds_only_its_persons_labels(tmp_path, browser):
    from moprl.labeling import LabelingServer, QueryQueue, QueryRenderer

    world = make_domain("maze_lowdim", stepping="coarse")
    people = {  # run -> (person, user, token, episode of the first queries, answers in order)
        "run_b": ("alice", "B", "tok-alice-b", 3, ["click:left", "ArrowRight", "ArrowDown", "Space", "ArrowLeft"]),
        "run_c": ("bob", "C", "tok-bob-c", 5, ["ArrowRight", "click:left", "Space", "ArrowLeft", "click:right"]),
    }
    queues, servers, pages, contexts, pairs, errors = {}, {}, {}, [], {}, []
    try:
        for i, (run, (person, user, token, episode, answers)) in enumerate(people.items()):
            folder = tmp_path / run
            queues[run] = QueryQueue(folder / "labeling", PreferenceDataset(folder / "preferences"), run=run)
            pairs[run] = maze_pairs(len(answers), episode=episode, seed=10 + i)
            queues[run].submit(pairs[run])
            servers[run] = LabelingServer(queues[run], QueryRenderer(world.for_user(user)), port=0, token=token)
            servers[run].start()
            context = browser.new_context(viewport={"width": 1100, "height": 760})
            contexts.append(context)
            pages[run] = context.new_page()
            pages[run].on("pageerror", lambda err: errors.append(str(err)))
            _start_labeling(pages[run], servers[run].url, name=person)
        assert servers["run_b"].port != servers["run_c"].port
        # a token opens only its own run's page and API
        assert _status(servers["run_b"].url, "tok-alice-b") == 200 and _status(servers["run_b"].url, "tok-bob-c") == 401
        assert _status(servers["run_c"].url, "tok-alice-b") == 401

        for run, (_person, user, _token, episode, _answers) in people.items():
            pg = pages[run]
            assert _current(pg) == f"{run}-e{episode}-q0"
            goal = [float(pg.get_attribute("#left svg .goal", c)) for c in ("cx", "cy")]
            assert goal == list(world.for_user(user).layout.goal)  # each page draws its own user's goal

        # the two people answer in turns, each on their own page
        order = {run: [] for run in people}
        for step in range(5):
            for run, (_person, _user, _token, _episode, answers) in people.items():
                order[run].append(_answer(pages[run], answers[step]))
        # new queries reach only their own run's page, while both are open
        queues["run_b"].submit(maze_pairs(1, episode=4, seed=20))
        queues["run_c"].submit(maze_pairs(1, episode=6, seed=21))
        assert _current(pages["run_b"]) == "run_b-e4-q0" and _current(pages["run_c"]) == "run_c-e6-q0"
        order["run_b"].append(_answer(pages["run_b"], "ArrowLeft"))
        order["run_c"].append(_answer(pages["run_c"], "ArrowRight"))
    finally:
        for context in contexts:
            context.close()
        for server in servers.values():
            server.stop()

    assert not errors, errors
    last = {"run_b": (4, "ArrowLeft"), "run_c": (6, "ArrowRight")}
    for run, (person, _user, _token, episode, answers) in people.items():
        assert order[run] == [f"{run}-e{episode}-q{i}" for i in range(5)] + [f"{run}-e{last[run][0]}-q0"]
        stored = PreferenceDataset(tmp_path / run / "preferences")  # read back from disk
        got = stored.as_tensordict()
        want = [STORED[a] for a in [*answers, last[run][1]]]
        assert got[keys.QUERY_ID].tolist() == [[episode, i] for i in range(5)] + [[last[run][0], 0]]
        assert got[keys.PREF_LABEL].tolist() == [w[0] for w in want]
        assert got[keys.PREF_MASK].tolist() == [w[1] for w in want]
        assert stored.labeler_ids == [person]
        assert torch.equal(got[keys.OBS][:5], pairs[run][keys.OBS])  # the pairs this run asked, no other's
