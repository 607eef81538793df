"""What the labeling page shows of a query: the domain's rendering of each imagined trajectory, cached.

Rendering is the domain's job (:meth:`~moprl.domains.Domain.render_trajectory`);
:class:`QueryRenderer` calls it on both trajectories of a pair, with the start
state prepended as step 0 (``start_included``; the page marks it), and caches
the result per query. A domain that also has ``render_frames(states, size)``
(Hopper: MuJoCo frames of the predicted states, the paper's Fig. 4) gets each
trajectory's frames rendered once, on one render thread of its own (a MuJoCo
GL context belongs to the thread that made it), and served as one PNG strip
per trajectory that the page animates.

Only the domain's view reaches the page: no reward, no model return, no
information gain, no ground truth (the view is made from the states alone).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.domains import make_domain
    >>> from moprl.labeling.render import QueryRenderer
    >>> pair = TensorDict({keys.OBS: torch.full((2, 3, 2), 0.1), keys.START_OBS: torch.zeros(2, 2)}, [])
    >>> view = QueryRenderer(make_domain("maze_lowdim")).view("q", pair)
    >>> view["steps"], view["start_included"], view["left"]["view"], view["left"]["path"][0]
    (3, True, 'maze', [0.0, 0.0])
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase

from moprl import keys

__all__ = ["SIDES", "QueryRenderer", "encode_png"]

#: The two trajectories of a pair as the page names them: ``left`` is the first (label 1 prefers it).
SIDES = ("left", "right")


def encode_png(rgb: np.ndarray) -> bytes:
    """An 8-bit RGB(A) image ``[H, W, 3|4]`` as PNG bytes (zlib only, no imaging library).

    Examples:
        >>> import numpy as np
        >>> from moprl.labeling.render import encode_png
        >>> encode_png(np.zeros((2, 3, 3), np.uint8))[:8]
        b'\\x89PNG\\r\\n\\x1a\\n'
    """
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4):
        raise ValueError(f"an image must be shaped [H, W, 3|4], got {rgb.shape}")
    h, w, c = rgb.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, w * c)], 1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2 if c == 3 else 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")


class QueryRenderer:
    """Renders queries through a domain, once each.

    Args:
        domain: a :class:`~moprl.domains.Domain` (``render_trajectory``; optionally ``render_frames``).
        obs_key: the pairs' observation key (``[2, H, *obs_shape]`` in one pair).
        start_key: the pairs' start-state key (``[2, D]`` or ``[2, H, D]``); ``None`` or absent: no start.
        frame_size: the side of a frame in pixels (domains with frames).
        cache_size: queries kept in the cache (oldest dropped first).
    """

    def __init__(self, domain: Any, obs_key: NestedKey = keys.OBS, start_key: NestedKey | None = keys.START_OBS,
                 frame_size: int = 160, cache_size: int = 256) -> None:
        self.domain = domain
        self.obs_key = obs_key
        self.start_key = start_key
        self.frame_size = int(frame_size)
        self.cache_size = int(cache_size)
        self._render_frames = getattr(domain, "render_frames", None)
        self._views: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self._frames: OrderedDict[str, Future] = OrderedDict()
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None

    @property
    def has_frames(self) -> bool:
        """Whether the domain renders frames (then :meth:`frames_png` serves them)."""
        return callable(self._render_frames)

    def trajectory(self, pair: TensorDictBase, side: str) -> tuple[torch.Tensor, bool]:
        """The states a side shows, ``[H(+1), ...]``, and whether step 0 is the start state."""
        j = SIDES.index(side)
        obs = pair.get(self.obs_key)[j].detach().to("cpu", torch.float32)
        if self.start_key is None or self.start_key not in pair.keys(include_nested=True):
            return obs, False
        start = pair.get(self.start_key)[j].detach().to("cpu", torch.float32)
        if start.ndim == obs.ndim:  # per-step layout: the start is repeated along H
            start = start[0]
        return torch.cat([start.reshape(1, *obs.shape[1:]), obs], 0), True

    def view(self, qid: str, pair: TensorDictBase) -> dict[str, Any]:
        """What the page draws of query ``qid``: ``{"steps", "start_included", "frames", "left", "right"}``.

        ``steps`` is the imagined horizon ``H``; each side is the domain's rendering of
        ``H + 1`` states when ``start_included`` (step 0 is the start state).
        """
        with self._lock:
            hit = self._views.get(qid)
            if hit is not None:
                self._views.move_to_end(qid)
                return hit
        out: dict[str, Any] = {"steps": int(pair.get(self.obs_key).shape[1]), "frames": self.has_frames}
        for side in SIDES:
            states, with_start = self.trajectory(pair, side)
            out[side] = self.domain.render_trajectory(states)
            out["start_included"] = with_start
        with self._lock:
            self._views[qid] = out
            while len(self._views) > self.cache_size:
                self._views.popitem(last=False)
        return out

    def prepare(self, qid: str, pair: TensorDictBase) -> None:
        """Starts rendering ``qid``'s frames in the background (a no-op without frames or when cached)."""
        if self.has_frames:
            self._frames_future(qid, pair)

    def _frames_future(self, qid: str, pair: TensorDictBase) -> Future:
        with self._lock:
            fut = self._frames.get(qid)
            if fut is None:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="moprl-render")
                fut = self._pool.submit(self._render_pair, pair)
                self._frames[qid] = fut
                while len(self._frames) > self.cache_size:
                    self._frames.popitem(last=False)
            else:
                self._frames.move_to_end(qid)
            return fut

    def _render_pair(self, pair: TensorDictBase) -> dict[str, bytes]:
        out = {}
        for side in SIDES:
            states, _ = self.trajectory(pair, side)
            frames = np.asarray(self._render_frames(states, size=self.frame_size), dtype=np.uint8)
            if frames.ndim != 4:
                raise ValueError(f"render_frames must return frames [T, H, W, 3], got {frames.shape}")
            out[side] = encode_png(np.concatenate(list(frames), axis=1))  # one strip: frame t at x = t * W
        return out

    def frames_png(self, qid: str, pair: TensorDictBase, side: str, timeout_s: float = 60.0) -> bytes:
        """The PNG strip of one side's frames (frame ``t`` at ``x = t * frame_size``), rendered once.

        Raises:
            LookupError: the domain renders no frames.
        """
        if not self.has_frames:
            raise LookupError(f"domain {getattr(self.domain, 'name', self.domain)!r} renders no frames")
        return self._frames_future(qid, pair).result(timeout=timeout_s)[side]

    def close(self) -> None:
        """Stops the render thread."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
