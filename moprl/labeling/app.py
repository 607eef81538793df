"""The labeling page's ASGI app: a typed JSON API and the static page (FastAPI).

Routes (every request needs the run's token: ``?token=...``, an
``Authorization: Bearer ...`` header or an ``X-Moprl-Token`` header; a request
without it gets 401):

* ``GET /``: the page (HTML; its script and style sheet are the package's
  ``static/`` files, no CDN, no build step);
* ``GET /static/{name}``: ``app.js`` or ``style.css`` (a fixed list, read once:
  no request names a file);
* ``GET /api/status``: counts, what the loop does, the pending queries; with
  ``?since=<version>&wait_s=<s>`` it answers when something changed (a long poll,
  so that new queries show at once), or after ``wait_s`` (at most 10);
* ``GET /api/queries``: the pending queries, oldest first;
* ``GET /api/queries/{query_id}``: one query's rendering (the domain's view of
  both trajectories, the start state as step 0), and its answer once answered;
* ``GET /api/queries/{query_id}/frames/{side}``: the PNG strip of a side's
  frames (domains that render frames, e.g. Hopper);
* ``POST /api/queries/{query_id}/answer``: ``{"choice", "labeler", "shown_at",
  "answered_at"}``; the answer is in the dataset before the reply. A query is
  answered once: a repeated post returns the stored answer (``"new": false``)
  and writes nothing.

Unknown query ids give 404, malformed bodies 422. The OpenAPI schema is at
``/api/openapi.json``; FastAPI's interactive docs are off (they load from a CDN).

Examples:
    >>> import tempfile, torch
    >>> from fastapi.testclient import TestClient
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.domains import make_domain
    >>> from moprl.labeling import QueryQueue, QueryRenderer, make_app
    >>> from moprl.preferences.dataset import PreferenceDataset
    >>> pairs = TensorDict({keys.OBS: torch.zeros(1, 2, 3, 2), keys.QUERY_ID: torch.tensor([[0, 0]])}, [1])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     queue = QueryQueue(f"{d}/labeling", PreferenceDataset(f"{d}/preferences"), run="demo")
    ...     [qid] = queue.submit(pairs)
    ...     client = TestClient(make_app(queue, QueryRenderer(make_domain("maze_lowdim")), token="secret"))
    ...     client.get("/api/status").status_code, client.get("/api/status?token=secret").json()["pending"]
    ...     body = {"choice": "tie", "labeler": "alice", "shown_at": 1.0, "answered_at": 2.0}
    ...     client.post(f"/api/queries/{qid}/answer", json=body, headers={"X-Moprl-Token": "secret"}).json()["label"]
    (401, 1)
    0.5
"""

from __future__ import annotations

import secrets
import threading
from importlib import resources
from typing import Annotated, Any, Literal
from urllib.parse import parse_qs

from fastapi import FastAPI, HTTPException, Path, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator

from moprl.labeling.queue import Answer, QueryQueue, parse_query_id
from moprl.labeling.render import QueryRenderer

__all__ = ["AnswerIn", "AnswerOut", "QuerySummary", "QueryView", "Status", "make_app"]

STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
NO_STORE = {"Cache-Control": "no-store"}

Time = Annotated[float, Field(gt=0, lt=1e11, allow_inf_nan=False, description="unix time, seconds")]


class QuerySummary(BaseModel):
    """A pending query."""

    id: str
    episode: int
    index: int


class Status(BaseModel):
    """What the page shows in its header."""

    run: str
    domain: str
    loop: Literal["planning", "waiting"] = Field(description="waiting: the loop waits for this episode's answers")
    pending: int = Field(description="queries waiting for an answer")
    answered: int = Field(description="answers stored (skips included)")
    episode: int | None = Field(description="the episode of the oldest pending query")
    queries: list[QuerySummary]
    version: int = Field(description="changes so far: pass it as `since` to wait for the next one")


class AnswerIn(BaseModel):
    """A person's answer to one query."""

    model_config = ConfigDict(extra="forbid")

    choice: Literal["left", "right", "tie", "skip"]
    labeler: str = Field(min_length=1, max_length=64, pattern=r"^[\w][\w .@'-]*$", description="the person's name")
    shown_at: Time
    answered_at: Time

    @model_validator(mode="after")
    def _in_order(self) -> AnswerIn:
        if self.answered_at < self.shown_at:
            raise ValueError("answered_at must not be before shown_at")
        return self


class AnswerOut(BaseModel):
    """A stored answer."""

    query_id: str
    choice: Literal["left", "right", "tie", "skip"]
    label: float | None = Field(description="1 left, 0 right, 0.5 tie, null skipped")
    labeler: str
    shown_at: float | None
    answered_at: float
    recorded_at: float | None = Field(description="when the dataset held it (null: read back after a restart)")
    new: bool = Field(description="false: the query was answered before and nothing was written")


class QueryView(BaseModel):
    """One query as the page draws it."""

    id: str
    episode: int
    index: int
    steps: int = Field(description="the imagined horizon H")
    start_included: bool = Field(description="step 0 of each side is the start state")
    frames: bool = Field(description="each side has a PNG strip of frames at .../frames/{side}")
    left: dict[str, Any] = Field(description="the domain's view of the first trajectory")
    right: dict[str, Any] = Field(description="the domain's view of the second trajectory")
    answer: AnswerOut | None = None


def _answer_out(ans: Answer, new: bool) -> AnswerOut:
    return AnswerOut(query_id=ans.query_id, choice=ans.choice, label=ans.label, labeler=ans.labeler_id,
                     shown_at=ans.shown_at, answered_at=ans.answered_at, recorded_at=ans.recorded_at, new=new)


class TokenGate:
    """ASGI middleware: every HTTP request must carry the token (query ``token``, bearer or ``X-Moprl-Token``).

    It also marks every response ``Cache-Control: no-store`` (unless it says otherwise: answers and counts
    change) and ``X-Content-Type-Options: nosniff``. Pure ASGI (no ``BaseHTTPMiddleware``), so a long poll
    whose client went away ends cleanly.
    """

    def __init__(self, app: Any, token: str | None) -> None:
        self.app = app
        self.token = token

    def _given(self, scope: dict) -> str | None:
        for name, value in scope.get("headers", []):
            if name == b"authorization" and value[:7].lower() == b"bearer ":
                return value[7:].decode("latin-1").strip()
            if name == b"x-moprl-token":
                return value.decode("latin-1").strip()
        found = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token")
        return found[0] if found else None

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and self.token is not None:
            given = self._given(scope)
            if not (given and secrets.compare_digest(given.encode(), self.token.encode())):
                await JSONResponse({"detail": "a valid token is needed: open the URL the recipe printed"},
                                   status_code=401, headers=NO_STORE)(scope, receive, send)
                return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_marked(message: dict) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                if not any(name.lower() == b"cache-control" for name, _ in headers):
                    headers.append((b"cache-control", b"no-store"))
                headers.append((b"x-content-type-options", b"nosniff"))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_marked)


def make_app(queue: QueryQueue, renderer: QueryRenderer, token: str | None, title: str = "moprl labeling",
             stopping: threading.Event | None = None) -> Any:
    """The labeling app of one run.

    Args:
        queue: the run's query queue.
        renderer: renders its queries through the domain.
        token: the secret every request must carry (``None``: none, for a loopback server only;
            :class:`~moprl.labeling.server.LabelingServer` enforces that).
        title: the page's title.
        stopping: set when the server stops: long polls return at once from then on.

    Returns:
        An ASGI app (FastAPI inside the token gate).
    """
    static = {name: (resources.files("moprl.labeling") / "static" / name).read_bytes() for name in STATIC_FILES}
    index = (resources.files("moprl.labeling") / "static" / "index.html").read_text()
    domain = str(getattr(renderer.domain, "name", type(renderer.domain).__name__))
    app = FastAPI(title=title, version="1", docs_url=None, redoc_url=None, openapi_url="/api/openapi.json")

    def summary(qid: str) -> QuerySummary:
        episode, idx = parse_query_id(qid, queue.run)
        return QuerySummary(id=qid, episode=episode, index=idx)

    def known(qid: str):
        pair = queue.pair(qid) if parse_query_id(qid, queue.run) is not None else None
        if pair is None:
            raise HTTPException(404, f"no query {qid!r}")
        return pair

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def page(token: str | None = None) -> HTMLResponse:
        suffix = f"?token={token}" if token else ""  # the gate checked it: the assets carry it too
        html = index.replace("{{TITLE}}", title).replace("{{ASSET_QUERY}}", suffix)
        return HTMLResponse(html, headers=NO_STORE)

    @app.get("/static/{name}", include_in_schema=False)
    def asset(name: str) -> Response:
        if name not in static:
            raise HTTPException(404, "no such file")
        return Response(static[name], media_type=STATIC_FILES[name], headers=NO_STORE)

    @app.get("/api/status", response_model=Status)
    def status(since: Annotated[int | None, Query(ge=0)] = None,
               wait_s: Annotated[float, Query(ge=0, le=10, allow_inf_nan=False)] = 0.0) -> Status:
        version = queue.version
        if since is not None and since == version and wait_s > 0 and not (stopping and stopping.is_set()):
            version = queue.wait_for_change(since, wait_s)
        ids = queue.pending_ids()
        return Status(run=queue.run, domain=domain, loop=queue.loop_state, pending=len(ids),
                      answered=queue.num_answered, episode=summary(ids[0]).episode if ids else None,
                      queries=[summary(q) for q in ids], version=version)

    @app.get("/api/queries", response_model=list[QuerySummary])
    def pending() -> list[QuerySummary]:
        return [summary(q) for q in queue.pending_ids()]

    @app.get("/api/queries/{query_id}", response_model=QueryView, responses={404: {"description": "unknown query"}})
    def query(query_id: Annotated[str, Path(max_length=100)]) -> QueryView:
        pair = known(query_id)
        view = renderer.view(query_id, pair)
        held = queue.get_answer(query_id)
        return QueryView(id=query_id, **summary(query_id).model_dump(exclude={"id"}), steps=view["steps"],
                         start_included=view["start_included"], frames=view["frames"], left=view["left"],
                         right=view["right"], answer=None if held is None else _answer_out(held, False))

    @app.get("/api/queries/{query_id}/frames/{side}", response_class=Response,
             responses={200: {"content": {"image/png": {}}}, 404: {"description": "unknown query or no frames"}})
    def frames(query_id: Annotated[str, Path(max_length=100)], side: Literal["left", "right"]) -> Response:
        pair = known(query_id)
        if not renderer.has_frames:
            raise HTTPException(404, f"domain {domain!r} renders no frames")
        return Response(renderer.frames_png(query_id, pair, side), media_type="image/png",
                        headers={"Cache-Control": "private, max-age=3600"})

    @app.post("/api/queries/{query_id}/answer", response_model=AnswerOut,
              responses={404: {"description": "unknown query"}})
    def answer(query_id: Annotated[str, Path(max_length=100)], body: AnswerIn) -> AnswerOut:
        if parse_query_id(query_id, queue.run) is None:
            raise HTTPException(404, f"no query {query_id!r}")
        try:
            ans, new = queue.answer(query_id, body.choice, body.labeler, body.shown_at, body.answered_at)
        except KeyError:
            raise HTTPException(404, f"no query {query_id!r}") from None
        return _answer_out(ans, new)

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # where and why, without echoing the input (which may not even be JSON: NaN, bytes)
        detail = [{"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", "")),
                   "type": str(e.get("type", ""))} for e in exc.errors()]
        return JSONResponse({"detail": detail}, status_code=422)

    return TokenGate(app, token)
