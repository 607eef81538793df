"""Labeling by a person: a web page for the online loop.

* :class:`~moprl.labeling.queue.QueryQueue`: the pending queries (persisted in
  the run folder) and the answers, each written to the preference dataset once;
* :class:`~moprl.labeling.labeler.WebLabeler`: the
  :class:`~moprl.preferences.labelers.Labeler` that waits for (or polls) those answers;
* :class:`~moprl.labeling.render.QueryRenderer`: what the page shows of a query,
  through the domain's ``render_trajectory`` (and ``render_frames``), cached;
* :func:`~moprl.labeling.app.make_app` and
  :class:`~moprl.labeling.server.LabelingServer`: the ASGI app (FastAPI, a typed
  JSON API and a static page with no build step and no CDN) and the uvicorn
  server in a background thread. They need the ``[web]`` extra
  (``pip install moprl[web]``) and are imported on first use.
"""

from __future__ import annotations

from typing import Any

from moprl.labeling.labeler import WebLabeler
from moprl.labeling.queue import CHOICES, Answer, QueryQueue, format_query_id, parse_query_id, run_tag
from moprl.labeling.render import QueryRenderer

__all__ = [
    "CHOICES",
    "Answer",
    "LabelingServer",
    "QueryQueue",
    "QueryRenderer",
    "WebLabeler",
    "format_query_id",
    "load_or_create_token",
    "make_app",
    "parse_query_id",
    "run_tag",
]

_LAZY = {"make_app": "moprl.labeling.app", "LabelingServer": "moprl.labeling.server",
         "load_or_create_token": "moprl.labeling.server"}


def __getattr__(name: str) -> Any:  # the web parts import FastAPI and uvicorn: only when asked for
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
