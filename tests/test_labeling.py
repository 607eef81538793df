"""The labeling page's library part: the query queue, the WebLabeler, the app's API and its security."""

from __future__ import annotations

import json
import math
import threading
import time

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.domains import make_domain
from moprl.labeling import QueryQueue, QueryRenderer, WebLabeler
from moprl.preferences.dataset import PreferenceDataset
from moprl.preferences.labelers import SyntheticLabeler

fastapi = pytest.importorskip("fastapi", reason="the labeling app needs the [web] extra: pip install -e '.[web]'")
from fastapi.testclient import TestClient  # noqa: E402

from moprl.labeling import LabelingServer, make_app  # noqa: E402

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def maze_pairs(n: int = 5, horizon: int = 6, episode: int = 0, seed: int = 0) -> TensorDict:
    """Pairs as the loop hands them over: states, actions, start states, the model's guesses and query ids."""
    g = torch.Generator().manual_seed(seed)
    obs = (torch.rand(n, 2, horizon, 2, generator=g) - 0.5) * 0.55
    return TensorDict({
        keys.OBS: obs,
        keys.ACTION: torch.rand(n, 2, horizon, 2, generator=g),
        keys.START_OBS: obs[:, :, :1].expand(n, 2, horizon, 2) * 0.5,
        keys.REWARD_HAT: torch.rand(n, 2, horizon, generator=g) + 7.0,
        keys.MODEL_RETURN: torch.rand(n, 2, generator=g) + 11.0,
        keys.INFO_GAIN: torch.rand(n, generator=g) + 13.0,
        keys.QUERY_ID: torch.stack([torch.full((n,), episode), torch.arange(n)], -1),
    }, [n])


@pytest.fixture
def queue(tmp_path):
    return QueryQueue(tmp_path / "labeling", PreferenceDataset(tmp_path / "preferences"), run="demo")


@pytest.fixture
def client(queue):
    return TestClient(make_app(queue, QueryRenderer(make_domain("maze_lowdim")), token=TOKEN))


def _body(choice="left", labeler="alice", shown_at=1000.0, answered_at=1001.0, **extra):
    return {"choice": choice, "labeler": labeler, "shown_at": shown_at, "answered_at": answered_at, **extra}


def _chunks(tmp_path):
    return sorted(p.name for p in (tmp_path / "preferences").glob("chunk-*.pt"))


# ------------------------------------------------------------------------------ queue and persistence
def test_each_answer_is_stored_once_with_its_id_labeler_and_times(tmp_path, queue):
    ids = queue.submit(maze_pairs(4))
    assert ids == [f"demo-e0-q{i}" for i in range(4)] and queue.pending_ids() == ids
    for qid, choice in zip(ids, ("left", "right", "tie", "skip"), strict=True):
        ans, new = queue.answer(qid, choice, "alice", shown_at=100.0, answered_at=101.5)
        assert new and ans.recorded_at >= 101.5
    assert _chunks(tmp_path) == [f"chunk-{i:08d}.pt" for i in range(4)]  # each on disk before answer() returned
    again, new = queue.answer(ids[0], "right", "bob", shown_at=200.0, answered_at=201.0)  # a second tab
    assert not new and again.choice == "left" and again.labeler_id == "alice"
    assert len(_chunks(tmp_path)) == 4  # nothing written

    stored = PreferenceDataset(tmp_path / "preferences").as_tensordict()
    assert stored[keys.PREF_LABEL].tolist() == [1.0, 0.0, 0.5, 0.5]
    assert stored[keys.PREF_MASK].tolist() == [True, True, True, False]
    assert stored[keys.QUERY_ID].tolist() == [[0, 0], [0, 1], [0, 2], [0, 3]]
    assert stored[keys.PREF_SOURCE].tolist() == [1] * 4  # "human"
    assert stored[keys.PREF_TIME].tolist() == [101.5] * 4 and stored[keys.PREF_SHOWN_TIME].tolist() == [100.0] * 4
    assert PreferenceDataset(tmp_path / "preferences").labeler_ids == ["alice"]
    assert torch.equal(stored[keys.OBS], maze_pairs(4)[keys.OBS])  # what was shown is what is stored


def test_a_restart_shows_the_same_pending_queries_under_the_same_ids(tmp_path, queue):
    ids = queue.submit(maze_pairs(3))
    queue.answer(ids[1], "right", "alice", 1.0, 2.0)
    again = QueryQueue(tmp_path / "labeling", PreferenceDataset(tmp_path / "preferences"), run="demo")
    assert again.pending_ids() == [ids[0], ids[2]]
    assert again.get_answer(ids[1]).choice == "right" and again.num_answered == 1
    assert torch.equal(again.pair(ids[2])[keys.OBS], maze_pairs(3)[2][keys.OBS])
    assert again.submit(maze_pairs(3)) == ids and again.pending_ids() == [ids[0], ids[2]]  # resubmitting adds nothing
    ans, new = again.answer(ids[1], "left", "bob", 3.0, 4.0)
    assert not new and ans.choice == "right" and ans.recorded_at is None  # read back from the dataset


def test_a_crash_between_the_dataset_write_and_the_pending_file_removal_loses_and_doubles_nothing(tmp_path, queue):
    ids = queue.submit(maze_pairs(2))
    pending_file = tmp_path / "labeling" / "pending" / f"{ids[0]}.pt"
    saved = pending_file.read_bytes()
    queue.answer(ids[0], "tie", "alice", 1.0, 2.0)
    pending_file.write_bytes(saved)  # as if killed right after the dataset write
    again = QueryQueue(tmp_path / "labeling", PreferenceDataset(tmp_path / "preferences"), run="demo")
    assert again.pending_ids() == [ids[1]] and not pending_file.exists()
    assert len(PreferenceDataset(tmp_path / "preferences")) == 1


def test_the_dataset_refuses_a_query_id_it_holds(tmp_path):
    ds = PreferenceDataset(tmp_path / "p")
    pairs = maze_pairs(2)
    pairs.set(keys.PREF_LABEL, torch.ones(2))
    pairs.set(keys.PREF_MASK, torch.ones(2, dtype=torch.bool))
    ds.append(pairs, "synthetic", "synthetic")
    assert ds.query_ids() == {(0, 0): 0, (0, 1): 1}
    with pytest.raises(ValueError, match="query ids must be new"):
        ds.append(pairs[:1], "synthetic", "synthetic")
    assert PreferenceDataset(tmp_path / "p").query_ids() == {(0, 0): 0, (0, 1): 1}


# ------------------------------------------------------------------------------ the labeler's two modes
def _answer_in_thread(queue, choices, delay=0.0):
    def person():
        for choice in choices:
            while not queue.pending_ids():
                time.sleep(0.005)
            time.sleep(delay)
            queue.answer(queue.pending_ids()[0], choice, "alice", time.time(), time.time())

    t = threading.Thread(target=person, daemon=True)
    t.start()
    return t


def test_waiting_label_blocks_until_answered_and_a_timeout_skips_the_rest(queue):
    lab = WebLabeler(queue, timeout_s=0.5)
    _answer_in_thread(queue, ["right"])
    out = lab.label(maze_pairs(3))
    assert out[keys.PREF_LABEL].tolist() == [0.0, 0.5, 0.5] and out[keys.PREF_MASK].tolist() == [True, False, False]
    assert lab.stats() == {"num_asked": 3, "num_answered": 1, "num_skipped": 2, "num_ties": 0}
    assert lab.last_wait_s >= 0.5 and queue.num_pending == 0 and lab.num_outstanding == 0
    assert queue.dataset.labeler_ids == ["alice", "timeout"] and len(queue.dataset) == 3
    assert lab.pop_audit() is None  # a person knows no ground truth


def test_submit_and_poll_hand_over_what_has_arrived(queue):
    lab = WebLabeler(queue)
    lab.submit(maze_pairs(3))
    assert lab.poll() is None and lab.num_outstanding == 3
    ids = queue.pending_ids()
    queue.answer(ids[2], "left", "alice", 1.0, 2.0)
    queue.answer(ids[0], "skip", "alice", 1.0, 2.0)
    got = lab.poll()
    assert got[keys.QUERY_ID].tolist() == [[0, 2], [0, 0]]  # in answer order
    assert got[keys.PREF_MASK].tolist() == [True, False] and lab.num_outstanding == 1
    assert lab.poll() is None and lab.stats()["num_asked"] == 2


def test_the_synthetic_labeler_submits_and_polls_the_labels_it_would_give():
    from moprl.envs.ground_truth import maze_reward

    pairs = maze_pairs(6)
    waiting = SyntheticLabeler(maze_reward).label(pairs)
    lab = SyntheticLabeler(maze_reward)
    lab.submit(pairs[:4])
    lab.submit(pairs[4:])
    polled = lab.poll()
    assert torch.equal(polled[keys.PREF_LABEL], waiting[keys.PREF_LABEL]) and lab.poll() is None
    assert lab.num_outstanding == 0 and lab.pop_audit().batch_size == (6,)


# ------------------------------------------------------------------------------ the API
def test_every_request_needs_the_token(client, queue):
    [qid] = queue.submit(maze_pairs(1))
    for path in ("/", "/static/app.js", "/static/style.css", "/api/status", "/api/queries", f"/api/queries/{qid}",
                 "/api/openapi.json", "/favicon.ico", "/nothing"):
        assert client.get(path).status_code == 401, path
        assert client.get(path, headers={"Authorization": "Bearer wrong"}).status_code == 401, path
    assert client.post(f"/api/queries/{qid}/answer", json=_body()).status_code == 401
    assert queue.num_answered == 0
    assert client.get(f"/api/status?token={TOKEN}").status_code == 200
    assert client.get("/api/status", headers={"X-Moprl-Token": TOKEN}).status_code == 200
    page = client.get(f"/?token={TOKEN}")
    assert page.status_code == 200 and f"static/app.js?token={TOKEN}" in page.text
    assert "http" not in page.text.replace("http-equiv", "")  # no CDN: nothing loads from elsewhere
    assert client.get(f"/static/app.js?token={TOKEN}").headers["content-type"].startswith("text/javascript")


def test_unknown_ids_give_404_malformed_bodies_422_and_no_request_names_a_file(client, queue):
    [qid] = queue.submit(maze_pairs(1))
    for bad in ("demo-e0-q9", "other-e0-q0", "..%2F..%2Fpending%2Fdemo-e0-q0", "pending/demo-e0-q0.pt",
                "%2Fetc%2Fpasswd", "demo-e0-q0.pt"):
        assert client.get(f"/api/queries/{bad}", headers=AUTH).status_code == 404, bad
        assert client.post(f"/api/queries/{bad}/answer", json=_body(), headers=AUTH).status_code == 404, bad
    for name in ("../queue.py", "..%2Fqueue.py", "index.html", "%2Fetc%2Fpasswd", "app.js.map"):
        assert client.get(f"/static/{name}", headers=AUTH).status_code == 404, name
    assert client.get(f"/api/queries/{qid}/frames/left", headers=AUTH).status_code == 404  # the maze has no frames
    assert client.get(f"/api/queries/{qid}/frames/up", headers=AUTH).status_code == 422
    for body in (_body(choice="up"), _body(labeler=""), _body(labeler="../x"), _body(labeler="a" * 65),
                 _body(shown_at=5.0, answered_at=4.0), _body(extra=1), {"choice": "left"},
                 _body(answered_at="soon"), _body(shown_at=-1.0), _body(answered_at=1e300)):
        assert client.post(f"/api/queries/{qid}/answer", json=body, headers=AUTH).status_code == 422, body
    for raw in ("not json", '{"choice": "left", "labeler": "a", "shown_at": NaN, "answered_at": 1}'):
        res = client.post(f"/api/queries/{qid}/answer", content=raw, headers={**AUTH, "Content-Type": "application/json"})
        assert res.status_code == 422, raw
    assert queue.num_answered == 0 and queue.pending_ids() == [qid]


def test_a_repeated_post_returns_the_stored_answer_and_writes_nothing(tmp_path, client, queue):
    [qid] = queue.submit(maze_pairs(1))
    first = client.post(f"/api/queries/{qid}/answer", json=_body("right"), headers=AUTH).json()
    assert first["new"] and first["label"] == 0.0 and first["labeler"] == "alice"
    second = client.post(f"/api/queries/{qid}/answer", json=_body("left", "bob"), headers=AUTH).json()
    assert not second["new"] and {k: v for k, v in second.items() if k != "new"} == {
        k: v for k, v in first.items() if k != "new"}
    assert len(_chunks(tmp_path)) == 1
    view = client.get(f"/api/queries/{qid}", headers=AUTH).json()
    assert view["answer"]["choice"] == "right"
    status = client.get("/api/status", headers=AUTH).json()
    assert status["pending"] == 0 and status["answered"] == 1 and status["loop"] == "planning"


def test_the_page_receives_what_a_person_sees_and_no_ground_truth(client, queue):
    from moprl.envs.ground_truth import maze_reward

    pairs = maze_pairs(3, horizon=4)
    ids = queue.submit(pairs)
    lab = SyntheticLabeler(maze_reward)
    lab.label(pairs)
    truth = lab.pop_audit()
    texts = [client.get(path, headers=AUTH).text for path in ("/api/status", "/api/queries")]
    views = [client.get(f"/api/queries/{q}", headers=AUTH).json() for q in ids]
    texts += [json.dumps(v) for v in views]
    forbidden_keys = {"reward", "reward_hat", "true_return", "perceived_return", "model_return", "info_gain",
                      "query_score", "return", "label"}

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                assert k not in forbidden_keys, k
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    for v in views:
        walk({k: v[k] for k in v if k != "answer"})
        assert set(v["left"]) == {"domain", "view", "steps", "arena", "walls", "goal", "start_region",
                                  "agent_radius", "path"}
    for value in [*truth[keys.TRUE_RETURN].flatten().tolist(), *pairs[keys.REWARD_HAT].flatten().tolist(),
                  *pairs[keys.MODEL_RETURN].flatten().tolist(), *pairs[keys.INFO_GAIN].tolist()]:
        for text in texts:
            assert repr(float(value)) not in text and repr(float(torch.tensor(value, dtype=torch.float32))) not in text
    # the path is the start state, then the H imagined states, at full float32 precision
    v = views[0]
    assert v["steps"] == 4 and v["start_included"] and len(v["left"]["path"]) == 5
    assert torch.equal(torch.tensor(v["left"]["path"][1:], dtype=torch.float32), pairs[keys.OBS][0, 0])
    assert torch.equal(torch.tensor(v["right"]["path"][0]), pairs[keys.START_OBS][0, 1, 0])


def test_the_server_binds_loopback_by_default_and_refuses_another_host_without_a_token(queue):
    renderer = QueryRenderer(make_domain("maze_lowdim"))
    with pytest.raises(ValueError, match="without a token"):
        LabelingServer(queue, renderer, host="0.0.0.0", token=None)
    server = LabelingServer(queue, renderer, port=0, token=TOKEN)
    assert server.host == "127.0.0.1"
    with server:
        assert server.url == f"http://127.0.0.1:{server.port}/?token={TOKEN}" and server.port > 0
        taken = LabelingServer(queue, renderer, port=server.port, token=TOKEN)
        with pytest.raises(OSError, match="did not start"):
            taken.start(timeout_s=5)


def test_hopper_frames_come_from_mujoco_once_per_query(tmp_path):
    hopper = make_domain("hopper", horizon=5)
    queue = QueryQueue(tmp_path / "labeling", PreferenceDataset(tmp_path / "preferences"), run="demo")
    obs = torch.zeros(1, 2, 3, 11)
    obs[..., 0] = 1.25
    obs[0, 1, :, 1] = torch.tensor([0.5, 1.5, 3.0])  # the second trajectory turns its torso
    [qid] = queue.submit(TensorDict({keys.OBS: obs, keys.QUERY_ID: torch.tensor([[0, 0]])}, [1]))
    renderer = QueryRenderer(hopper, frame_size=64)
    client = TestClient(make_app(queue, renderer, token=TOKEN))
    view = client.get(f"/api/queries/{qid}", headers=AUTH).json()
    assert view["frames"] and view["left"]["view"] == "mujoco" and not view["start_included"]
    strips = {side: client.get(f"/api/queries/{qid}/frames/{side}", headers=AUTH) for side in ("left", "right")}
    for res in strips.values():
        assert res.status_code == 200 and res.headers["content-type"] == "image/png"
        assert res.content[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = int.from_bytes(res.content[16:20], "big"), int.from_bytes(res.content[20:24], "big")
        assert (width, height) == (3 * 64, 64)  # one 64-pixel frame per step, side by side
    assert strips["left"].content != strips["right"].content
    calls = []
    renderer._render_frames = lambda states, size: calls.append(1)  # cached: not rendered again
    assert client.get(f"/api/queries/{qid}/frames/left", headers=AUTH).content == strips["left"].content
    assert not calls
    renderer.close()
    assert math.isfinite(view["left"]["height"][0])
