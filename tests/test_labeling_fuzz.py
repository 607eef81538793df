"""Fuzzing the labeling API from its OpenAPI schema (hypothesis).

Every operation the schema lists is called with path, query and body values drawn from the schema's own
types (valid ones, and junk of any JSON type in their place). Whatever comes in, the app answers 200, 404 or
422 (never a server error), its JSON parses, an answer is stored only by a 200 that says ``new``, and the
dataset holds each query once. Without the token every request is a 401.
"""

from __future__ import annotations

import json
import tempfile
from urllib.parse import quote

import pytest
import torch

from moprl import keys
from moprl.domains import make_domain
from moprl.labeling import QueryQueue, QueryRenderer
from moprl.preferences.dataset import PreferenceDataset

pytest.importorskip("fastapi", reason="the labeling app needs the [web] extra")
hypothesis = pytest.importorskip("hypothesis", reason="the fuzz test needs hypothesis (the [test] extra)")
from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.configuration import set_hypothesis_home_dir  # noqa: E402
from test_labeling import TOKEN, maze_pairs  # noqa: E402

from moprl.labeling import make_app  # noqa: E402

set_hypothesis_home_dir(tempfile.mkdtemp(prefix="hypothesis-"))  # its caches go there, not into the checkout

# JSON can't carry inf or nan (the client refuses to encode them), so the junk values are finite
_LEAF = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20)
JSON = st.recursive(_LEAF,
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                    max_leaves=6)


def _value(schema: dict, components: dict, name: str = "", ids: list[str] | None = None):
    """A strategy of values for ``schema``: mostly valid, sometimes junk of another type."""
    if "$ref" in schema:
        schema = components[schema["$ref"].rsplit("/", 1)[-1]]
    if "anyOf" in schema:
        return st.one_of([_value(s, components, name, ids) for s in schema["anyOf"]])
    kind = schema.get("type")
    if name == "query_id":
        valid = st.sampled_from(ids) | st.from_regex(r"\Ademo-e[0-9]{1,3}-q[0-9]{1,3}\Z")
    elif "enum" in schema:
        valid = st.sampled_from(schema["enum"])
    elif "const" in schema:
        valid = st.just(schema["const"])
    elif kind == "string":
        valid = st.text(min_size=schema.get("minLength", 0), max_size=min(schema.get("maxLength", 70), 70))
    elif kind == "integer":
        valid = st.integers(min_value=schema.get("minimum", -(2**40)), max_value=2**40)
    elif kind == "number":
        if name == "wait_s":  # a real long poll would only make the test slow
            valid = st.floats(0, 0.02)
        else:
            valid = st.floats(min_value=900.0, max_value=2e9) | st.sampled_from([1000.0, 1000.5])
    elif kind == "object" and "properties" in schema:
        props = {k: _value(v, components, k, ids) for k, v in schema["properties"].items()}
        valid = st.fixed_dictionaries({}, optional=props) | st.fixed_dictionaries(props)
    else:
        valid = JSON
    return valid if name == "wait_s" else st.one_of(valid, valid, valid, JSON)  # mostly valid, sometimes junk


def _operations(app) -> list[tuple[str, str, dict]]:
    schema = app.openapi()
    return [(path, method, op) for path, item in schema["paths"].items() for method, op in item.items()]


def _setup():
    folder = tempfile.mkdtemp()
    queue = QueryQueue(f"{folder}/labeling", PreferenceDataset(f"{folder}/preferences"), run="demo")
    ids = queue.submit(maze_pairs(4))
    gate = make_app(queue, QueryRenderer(make_domain("maze_lowdim")), token=TOKEN)
    return queue, ids, gate


QUEUE, IDS, GATE = _setup()
CLIENT = TestClient(GATE)
OPS = _operations(GATE.app)
COMPONENTS = GATE.app.openapi()["components"]["schemas"]


@st.composite
def requests(draw):
    path, method, op = draw(st.sampled_from(OPS))
    url, params = path, {}
    for p in op.get("parameters", []):
        value = draw(_value(p["schema"], COMPONENTS, p["name"], IDS))
        if p["in"] == "path":
            url = url.replace("{" + p["name"] + "}", quote(str(value), safe="") or "x")
        elif draw(st.booleans()):
            params[p["name"]] = value if isinstance(value, (str, int, float)) else json.dumps(value)
    body = None
    if "requestBody" in op:
        ref = op["requestBody"]["content"]["application/json"]["schema"]
        body = draw(_value(ref, COMPONENTS, "", IDS))
    return method, url, params, body


def test_the_schema_lists_every_api_operation():
    assert {(p, m) for p, m, _ in OPS} == {
        ("/api/status", "get"), ("/api/queries", "get"), ("/api/queries/{query_id}", "get"),
        ("/api/queries/{query_id}/frames/{side}", "get"), ("/api/queries/{query_id}/answer", "post")}


VALID = ("post", f"/api/queries/{IDS[0]}/answer", {},
         {"choice": "tie", "labeler": "fuzz", "shown_at": 1000.0, "answered_at": 1000.5})


# database=None: nothing is written into the checkout (.hypothesis/)
@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(requests())
@example(VALID)
@example(VALID)  # twice: the second returns the stored answer and writes nothing
def test_fuzzed_requests_get_200_404_or_422_and_store_each_answer_once(request):
    method, url, params, body = request
    before = len(QUEUE.dataset)
    kwargs = {"params": params, "headers": {"Authorization": f"Bearer {TOKEN}"}}
    if method == "post":
        kwargs["json"] = body
    res = CLIENT.request(method.upper(), url, **kwargs)
    assert res.status_code in (200, 404, 422), (res.status_code, url, params, body, res.text[:300])
    if res.headers.get("content-type", "").startswith("application/json"):
        data = res.json()
    written = len(QUEUE.dataset) - before
    if method == "post" and res.status_code == 200:
        assert written == int(data["new"]) and data["query_id"] in IDS
        assert data["choice"] in ("left", "right", "tie", "skip")
    else:
        assert written == 0
    stored = QUEUE.dataset.query_ids()
    assert len(stored) == len(QUEUE.dataset) == QUEUE.num_answered
    assert len(QUEUE.pending_ids()) + QUEUE.num_answered == len(IDS)


@settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(requests(), st.sampled_from([{}, {"Authorization": "Bearer nope"}, {"X-Moprl-Token": TOKEN[:-1]}]))
def test_without_the_token_every_fuzzed_request_is_refused(request, headers):
    method, url, params, body = request
    before = len(QUEUE.dataset)
    res = CLIENT.request(method.upper(), url, params={k: v for k, v in params.items() if k != "token"},
                         headers=headers, **({"json": body} if method == "post" else {}))
    assert res.status_code == 401 and len(QUEUE.dataset) == before


def test_the_stored_answers_are_well_formed_after_fuzzing():
    pairs = QUEUE.dataset.as_tensordict()
    assert len(pairs) >= 1  # at least the explicit example's answer
    assert pairs[keys.QUERY_ID][:, 0].eq(0).all() and torch.isin(pairs[keys.PREF_LABEL], torch.tensor([0.0, 0.5, 1.0])).all()
