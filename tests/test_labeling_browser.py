"""The labeling page in a real browser (headless Chromium through Playwright): click and keys, kill and resume.

Needs Debian's ``chromium`` (``apt-get install chromium``; ``.ci/run`` installs it) and the ``[web]`` and
``[test]`` extras (FastAPI, uvicorn, Playwright; no browser download: Playwright drives the system Chromium).
Under ``CI=true`` a missing browser fails; elsewhere these tests skip, saying how to install it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.preferences.dataset import PreferenceDataset

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_labeling import TOKEN, maze_pairs  # noqa: E402

HOW = ("the browser tests need Debian's chromium and Playwright: `sudo apt-get install chromium` and "
       "`pip install -e '.[web,test]'` (no `playwright install`: the system Chromium is used)")


def chromium_path() -> str | None:
    """The system Chromium: ``$MOPRL_CHROMIUM``, else ``chromium`` or ``chromium-browser`` on the PATH."""
    import shutil

    given = os.environ.get("MOPRL_CHROMIUM")
    if given:
        return given if os.access(given, os.X_OK) else None
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _missing(why: str):
    if os.environ.get("CI") == "true":
        pytest.fail(f"{why}; under CI the browser tests must run: {HOW}")
    pytest.skip(f"{why}: {HOW}")


@pytest.fixture(scope="module")
def chromium() -> str:
    """The system Chromium's path, with Playwright and the [web] extra importable (else skip; under CI: fail)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        _missing("playwright is not installed")
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError:
        _missing("the [web] extra is not installed")
    path = chromium_path()
    if path is None:
        _missing("no chromium on the PATH")
    return path


@pytest.fixture(scope="module")
def browser(chromium):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, headless=True)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1100, "height": 760})
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda err: errors.append(str(err)))
    yield pg
    context.close()
    assert not errors, errors


def _start_labeling(pg, url: str, name: str = "alice") -> None:
    pg.goto(url)
    pg.fill("#name-input", name)
    pg.click("#name-form button[type=submit]")


def _current(pg) -> str:
    pg.wait_for_selector("#stage[data-query-id]", timeout=15_000)
    return pg.get_attribute("#stage", "data-query-id")


def _answer(pg, how: str) -> str:
    """Answers the shown query by ``how`` (a key name, or ``click:<choice>``) and waits until it is stored."""
    qid = _current(pg)
    done = len(pg.evaluate("window.moprlLog"))
    if how.startswith("click:"):
        pg.click(f"button.choose[data-choice={how[6:]}]")
    else:
        pg.keyboard.press(how)
    pg.wait_for_function(f"window.moprlLog.length > {done}", timeout=15_000)
    # the page moves on: the next query, or the idle note
    pg.wait_for_function(f"document.querySelector('#stage').dataset.queryId !== {qid!r}", timeout=15_000)
    return qid


def test_a_person_labels_five_pairs_by_click_and_by_each_key(tmp_path, page):
    from moprl.domains import make_domain
    from moprl.labeling import LabelingServer, QueryQueue, QueryRenderer

    queue = QueryQueue(tmp_path / "labeling", PreferenceDataset(tmp_path / "preferences"), run="demo")
    queue.submit(maze_pairs(5))
    t0 = time.time()
    with LabelingServer(queue, QueryRenderer(make_domain("maze_lowdim")), port=0, token=TOKEN) as server:
        _start_labeling(page, server.url)
        assert _current(page) == "demo-e0-q0"
        assert page.inner_text("#st-pending") == "5" and page.inner_text("#st-answered") == "0"
        assert page.inner_text("#st-episode") == "0" and page.inner_text("#st-name") == "alice"
        assert page.locator("#left svg .start").count() == 1 and page.locator("#left svg .goal").count() == 1
        answered = [_answer(page, how) for how in ("click:left", "ArrowRight", "ArrowDown", "Space", "ArrowLeft")]
        assert answered == [f"demo-e0-q{i}" for i in range(5)]
        page.wait_for_selector("#idle:not([hidden])")
        assert "planning" in page.inner_text("#idle")
        page.wait_for_function("document.querySelector('#st-answered').textContent === '5'")
        # it refreshes by itself: the next episode's queries appear without a reload
        queue.submit(maze_pairs(1, episode=1, seed=1))
        assert _current(page) == "demo-e1-q0" and page.inner_text("#st-episode") == "1"
    t1 = time.time()

    stored = PreferenceDataset(tmp_path / "preferences")  # read back from disk
    pairs = stored.as_tensordict()
    assert pairs[keys.PREF_LABEL].tolist() == [1.0, 0.0, 0.5, 0.5, 1.0]
    assert pairs[keys.PREF_MASK].tolist() == [True, True, True, False, True]
    assert pairs[keys.QUERY_ID].tolist() == [[0, i] for i in range(5)]
    assert stored.labeler_ids == ["alice"] and pairs[keys.PREF_SOURCE].tolist() == [1] * 5
    shown, answered_at = pairs[keys.PREF_SHOWN_TIME], pairs[keys.PREF_TIME]
    assert bool(((t0 <= shown) & (shown <= answered_at) & (answered_at <= t1)).all())
    assert torch.equal(pairs[keys.OBS], maze_pairs(5)[keys.OBS])


SERVER = textwrap.dedent("""
    import sys, time, torch
    from moprl.domains import make_domain
    from moprl.labeling import LabelingServer, QueryQueue, QueryRenderer, load_or_create_token
    from moprl.preferences.dataset import PreferenceDataset
    sys.path.insert(0, sys.argv[3])
    from test_labeling import maze_pairs
    folder, port = sys.argv[1], int(sys.argv[2])
    queue = QueryQueue(f"{folder}/labeling", PreferenceDataset(f"{folder}/preferences"), run="demo")
    queue.submit(maze_pairs(5))  # the same queries again after a restart: the answered ones are not shown
    server = LabelingServer(queue, QueryRenderer(make_domain("maze_lowdim")), port=port,
                            token=load_or_create_token(f"{folder}/labeling/token"))
    url = server.start()
    open(f"{folder}/url.txt", "w").write(url)
    while True:
        time.sleep(1)
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(tmp_path: Path, port: int) -> tuple[subprocess.Popen, str]:
    (tmp_path / "url.txt").unlink(missing_ok=True)
    script = tmp_path / "serve.py"
    script.write_text(SERVER)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path), str(port), str(ROOT / "tests")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120  # a loaded 2-core machine takes a while to import torch
    while not (tmp_path / "url.txt").exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"the server did not start: {proc.stdout.read().decode()[-2000:]}")
        time.sleep(0.05)
    return proc, (tmp_path / "url.txt").read_text()


def test_killing_the_server_mid_labeling_loses_and_doubles_nothing_and_the_open_tab_goes_on(tmp_path, page):
    port = _free_port()
    proc, url = _serve(tmp_path, port)
    try:
        _start_labeling(page, url)
        first = [_answer(page, how) for how in ("ArrowLeft", "ArrowRight")]
        os.kill(proc.pid, signal.SIGKILL)  # mid-labeling: the third query is on the screen
        proc.wait()
        third = _current(page)
        done = len(page.evaluate("window.moprlLog"))
        page.keyboard.press("ArrowDown")  # answered while the server is down: the page keeps it and retries
        page.wait_for_selector("#message:has-text('connection lost')", timeout=15_000)

        proc, url_again = _serve(tmp_path, port)  # the same command again: same folder, port and token
        assert url_again == url
        page.wait_for_function(f"window.moprlLog.length > {done}", timeout=20_000)
        page.wait_for_function(f"document.querySelector('#stage').dataset.queryId !== {third!r}", timeout=15_000)
        rest = [_answer(page, how) for how in ("Space", "click:left")]
        page.wait_for_selector("#idle:not([hidden])")
    finally:
        proc.kill()
        proc.wait()
    assert first + [third] + rest == [f"demo-e0-q{i}" for i in range(5)]
    pairs = PreferenceDataset(tmp_path / "preferences").as_tensordict()
    assert pairs[keys.QUERY_ID].tolist() == [[0, i] for i in range(5)]  # each once, in the order answered
    assert pairs[keys.PREF_LABEL].tolist() == [1.0, 0.0, 0.5, 0.5, 1.0]
    assert pairs[keys.PREF_MASK].tolist() == [True, True, True, False, True]
    assert not list((tmp_path / "labeling" / "pending").glob("*.pt"))


@pytest.mark.slow
def test_a_scripted_person_in_the_browser_gives_the_synthetic_run(tmp_path, chromium, load_benchmark):
    from test_mop_rl import TINY

    bench = load_benchmark("browser_labeling")
    tiny = [o for o in TINY if o.split("=")[0] not in ("logger", "progress", "threads")]
    argv, out = ["--runs-root", str(tmp_path), "--threads", "1", "--chromium", chromium, *tiny], {}
    # a thread of its own: Playwright's sync API allows one instance per thread (the page fixture's may be open)
    worker = threading.Thread(target=lambda: out.update(res=bench.main(argv)))
    worker.start()
    worker.join()
    res = out["res"]
    assert res["identical_to_synthetic"], res["differences"]
    assert res["browser_labels"] == 5 and not res["ground_truth_leaks"], res["ground_truth_leaks"]
    assert res["episodes_with_queries"] == 3 and res["stall_s_per_episode"] < 1.0
    assert 0 < res["label_latency_ms_p50"] < 1000


def _image_maze_pairs(n: int, horizon: int = 4) -> TensorDict:
    """Maze-Image pairs as the loop hands them over: rendered frames of an agent moving right or down."""
    from moprl.domains import make_domain

    env = make_domain("maze_image").make_env(seed=0)
    try:
        def frame(x: float, y: float) -> torch.Tensor:
            return env.reset(TensorDict({keys.STATE: torch.tensor([x, y])}, []))[keys.OBS]

        paths = [[(-0.25 + 0.04 * t, 0.1 * i) for t in range(horizon)] for i in range(n)], \
                [[(-0.2, 0.2 - 0.1 * i - 0.04 * t) for t in range(horizon)] for i in range(n)]
        obs = torch.stack([torch.stack([torch.stack([frame(x, y) for x, y in paths[side][i]]) for side in (0, 1)])
                           for i in range(n)])  # [n, 2, H, 1, 64, 64] uint8
    finally:
        env.close()
    return TensorDict({
        keys.OBS: obs,
        keys.ACTION: torch.zeros(n, 2, horizon, 2),
        keys.START_OBS: obs[:, :, :1].expand(obs.shape).clone(),
        keys.REWARD_HAT: torch.zeros(n, 2, horizon),
        keys.MODEL_RETURN: torch.zeros(n, 2),
        keys.INFO_GAIN: torch.arange(n, dtype=torch.float32),
        keys.QUERY_ID: torch.stack([torch.zeros(n, dtype=torch.long), torch.arange(n)], -1),
    }, [n])


def _canvas_sum(pg, side: str) -> int:
    """The sum of the red channel of the side's frame canvas (0 until the strip is drawn)."""
    return pg.evaluate(f"""() => {{
        const c = document.querySelector('#{side} canvas'); if (!c || !c.width) return 0;
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let s = 0;
        for (let i = 0; i < d.length; i += 4) s += d[i] * (i % 997 + 1); return s; }}""")


def test_a_person_sees_the_predicted_frames_animated_and_the_click_is_stored(tmp_path, page):
    from moprl.domains import make_domain
    from moprl.labeling import LabelingServer, QueryQueue, QueryRenderer

    pairs = _image_maze_pairs(2)
    queue = QueryQueue(tmp_path / "labeling", PreferenceDataset(tmp_path / "preferences"), run="img")
    queue.submit(pairs)
    renderer = QueryRenderer(make_domain("maze_image"), frame_size=128)
    with LabelingServer(queue, renderer, port=0, token=TOKEN) as server:
        _start_labeling(page, server.url)
        assert _current(page) == "img-e0-q0"
        page.wait_for_selector("#left canvas[data-loaded='1']", timeout=15_000)
        page.wait_for_selector("#right canvas[data-loaded='1']", timeout=15_000)
        assert page.evaluate("document.querySelector('#left canvas').width") == 128
        # the strip plays: the drawn frame changes while the page animates, on both sides
        seen = {"left": set(), "right": set()}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and min(len(v) for v in seen.values()) < 2:
            for side in seen:
                seen[side].add(_canvas_sum(page, side))
            page.wait_for_timeout(100)
        assert all(len(v) >= 2 and 0 not in v for v in seen.values()), seen
        assert "imagined frames" in page.inner_text("#left")
        assert [_answer(page, how) for how in ("click:right", "click:left")] == ["img-e0-q0", "img-e0-q1"]
    renderer.close()
    stored = PreferenceDataset(tmp_path / "preferences").as_tensordict()
    assert stored[keys.PREF_LABEL].tolist() == [0.0, 1.0]
    assert torch.equal(stored[keys.OBS], pairs[keys.OBS]) and stored[keys.OBS].dtype == torch.uint8
