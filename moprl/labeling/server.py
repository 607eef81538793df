"""The labeling server: the app of :mod:`moprl.labeling.app`, served by uvicorn in a background thread.

:class:`LabelingServer` binds ``127.0.0.1`` by default. Every request needs
the token (:func:`load_or_create_token` keeps it in the run folder, so a tab
opened before a restart keeps working); serving another address without a
token is refused. To label on a remote machine, forward the port:
``ssh -L 8765:127.0.0.1:8765 host``, then open the printed URL locally.

The library prints nothing: :attr:`LabelingServer.url` is for the caller (the
recipe prints ``label at <url>``).

Examples:
    >>> import tempfile, urllib.request
    >>> from moprl.domains import make_domain
    >>> from moprl.labeling import LabelingServer, QueryQueue, QueryRenderer
    >>> from moprl.preferences.dataset import PreferenceDataset
    >>> with tempfile.TemporaryDirectory() as d:
    ...     queue = QueryQueue(f"{d}/labeling", PreferenceDataset(f"{d}/preferences"), run="demo")
    ...     with LabelingServer(queue, QueryRenderer(make_domain("maze_lowdim")), port=0, token="t0k") as server:
    ...         with urllib.request.urlopen(server.url.replace("/?", "/api/status?")) as r:
    ...             r.status, server.url.startswith("http://127.0.0.1:")
    (200, True)
"""

from __future__ import annotations

import ipaddress
import os
import secrets
import socket
import threading
import time
from pathlib import Path
from typing import Any

from moprl.labeling.queue import QueryQueue
from moprl.labeling.render import QueryRenderer

__all__ = ["LabelingServer", "is_loopback", "load_or_create_token"]


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``127.0.0.0/8``, ``::1`` or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def load_or_create_token(path: str | os.PathLike) -> str:
    """The token stored at ``path``, or a new random one written there (mode 0600, atomically).

    Examples:
        >>> import tempfile
        >>> from moprl.labeling import load_or_create_token
        >>> with tempfile.TemporaryDirectory() as d:
        ...     load_or_create_token(f"{d}/token") == load_or_create_token(f"{d}/token")
        True
    """
    path = Path(path)
    if path.exists():
        token = path.read_text().strip()
        if token:
            return token
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return token


class LabelingServer:
    """The labeling app served in a background thread (uvicorn).

    Args:
        queue: the run's query queue.
        renderer: what the page shows of a query.
        host: the address to bind (``127.0.0.1``; another one needs a token).
        port: the port (0: a free one; :attr:`port` tells which).
        token: the secret every request needs (``None``: none, loopback only).
        title: the page's title.

    Raises:
        ValueError: a non-loopback ``host`` without a token.
    """

    def __init__(self, queue: QueryQueue, renderer: QueryRenderer, host: str = "127.0.0.1", port: int = 8765,
                 token: str | None = None, title: str = "moprl labeling") -> None:
        if token is None and not is_loopback(host):
            raise ValueError(f"refusing to serve {host!r} without a token: anyone who reaches it could label; "
                             "give a token, or bind 127.0.0.1 and forward the port (ssh -L)")
        if token is not None and (not isinstance(token, str) or len(token) < 3 or not token.isprintable()
                                  or any(c in token for c in "&#?/ ")):
            raise ValueError("token must be a printable string of at least 3 characters, without '&#?/ '")
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port < 65536:
            raise ValueError(f"port must be an int in [0, 65535], got {port!r}")
        self.queue, self.renderer, self.host, self.token = queue, renderer, host, token
        self._port = port
        self.title = title
        self._server: Any = None
        self._bound: int | None = None
        self._subscribed = False
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The bound port (the one asked for until :meth:`start`)."""
        return self._bound if self._bound is not None else self._port

    @property
    def url(self) -> str:
        """The page's URL, with the token."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    def start(self, timeout_s: float = 20.0) -> str:
        """Starts serving; returns :attr:`url` once the socket listens.

        Raises:
            OSError: the server did not start (e.g. the port is taken).
        """
        import uvicorn

        from moprl.labeling.app import make_app

        if self._thread is not None:
            return self.url
        # bound here, so that a taken port fails in the caller's thread (SO_REUSEADDR: a restart may
        # take the port again at once; Linux still refuses a port that a live server listens on)
        sock = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self._port))
            sock.listen(64)
        except OSError as err:
            sock.close()
            raise OSError(f"the labeling server did not start on {self.host}:{self._port}: {err}") from err
        self._bound = int(sock.getsockname()[1])
        self._stopping = threading.Event()
        config = uvicorn.Config(make_app(self.queue, self.renderer, self.token, self.title, self._stopping),
                                host=self.host,
                                port=self._bound, log_level="error", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [sock]}, name="moprl-labeling",
                                        daemon=True)
        self._thread.start()
        if not self._subscribed:  # frames are rendered as soon as a query is queued, not when first asked for
            self.queue.on_submit(self.renderer.prepare)
            self._subscribed = True
        deadline = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self._thread, server, self._server = None, self._server, None
                server.should_exit = True
                sock.close()
                raise OSError(f"the labeling server did not start on {self.host}:{self._bound}")
            time.sleep(0.01)
        return self.url

    def stop(self) -> None:
        """Stops serving (and the render thread)."""
        if self._thread is not None:
            self._stopping.set()
            self._server.should_exit = True
            self.queue.wake()  # a page's long poll returns now
            self._thread.join(timeout=10)
            self._thread = self._server = None
        self.renderer.close()

    def __enter__(self) -> LabelingServer:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
