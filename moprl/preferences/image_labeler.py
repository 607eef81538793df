"""The synthetic labeler of Maze-Image: it judges the frames it is shown, and nothing else.

The authors' image labeler scores each frame by where the agent *appears* in
it. :class:`ImageMazeLabeler` does the same in three steps, all on pixels:

1. **Find the agent** (:func:`locate_agent`). ``MazeEnv(from_pixels=True)``
   draws the floor at grey level 23, the goal marker at 69, the walls at 115
   and the agent at 230 (:data:`MAZE_GREYS`; measured on
   :meth:`~moprl.envs.MazeEnv.render_frame`). Each pixel gets a soft weight
   ``clamp((v - low) / (high - low), 0, 1)`` (``low`` 125, just above the
   walls; ``high`` 200, below the agent), the weights are box-filtered over the
   agent's size (5 × 5), the filtered map's peak is the agent's coarse place,
   and the weighted centroid of the pixels within ``window`` (4) pixels of the
   peak is its position. Isolated bright noise pixels do not move the peak and
   blur spreads the weights symmetrically about the centre (measured on
   ``MazeEnv`` frames: within 0.3 px when sharp, within 0.8 px under a
   Gaussian blur of 1.5 px plus pixel noise of std 30). An agent that fades
   gives a smaller peak before it gives a wrong position: when the peak is
   below ``min_peak`` (0.1) the frame shows **no agent** (``visible`` False),
   which is what happens to an agent drawn at 75 % contrast and blurred by
   1.5 px (its centre is then barely brighter than the walls). No frame of
   floor and walls alone under pixel noise of std 20 or 30 was read as an agent.
2. **Pixels to the world** (:class:`TopCamera`): the maze's top camera is
   orthographic and spans the arena ``[-0.3, 0.3]²`` exactly, with image rows
   running from y = +0.3 (row 0) down to y = -0.3 and columns from x = -0.3 to
   +0.3: pixel ``(row, col)`` has its centre at ``x = -0.3 + (col + 0.5) s``,
   ``y = 0.3 - (row + 0.5) s`` with ``s = 0.6 / size``. (World y is up. The
   authors' images were flipped vertically by mujoco_py's buffer order; ours
   are not, so their rule applies in world coordinates as written.)
3. **Score the frames** (:class:`ImageMazeRule`): left of the right wall
   (``x < wall_x``, 0.1) a frame scores its closeness to the point
   ``(0.12, 0.12)`` in the right wall's opening, ``-|p - (0.12, 0.12)|``;
   at or right of it, a large ``bonus`` (1.0, more than any distance in the
   arena, so a frame past the wall beats every frame before it) plus the
   closeness to the goal, ``bonus - |p - goal|``. A frame without a visible
   agent scores per ``missing`` (:class:`ImageMazeScore`): ``"worst"`` (the
   lowest score any visible position can get: a prediction that lost the
   agent is worse than any that kept it) or ``"hold"`` (the last visible
   frame's score; the worst before any).

The trajectory's return is the sum of its frames' scores, and the pair is
decided as :class:`~moprl.preferences.labelers.SyntheticLabeler` decides it
(the same ``mode`` ``"skip"`` / ``"tie"`` with ``threshold``, and the same
Boltzmann, mistake and myopic teacher options). The audit record holds the
frame-rule returns (``TRUE_RETURN``, ``PERCEIVED_RETURN``) and
``AGENT_FOUND`` ``[N, 2]``, the fraction of each trajectory's frames in which
the agent was found.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.preferences.image_labeler import ImageMazeLabeler, TopCamera, draw_agent
    >>> cam = TopCamera()
    >>> frame = draw_agent(torch.tensor([0.0, 0.2]))          # a synthetic 64 x 64 frame
    >>> [round(v, 3) for v in cam.pixel_to_world(torch.tensor([10.1667, 31.5])).tolist()]
    [0.0, 0.2]
    >>> near = draw_agent(torch.tensor([[0.05, 0.1], [0.2, -0.2]]))   # reaches the right room
    >>> far = draw_agent(torch.tensor([[-0.2, 0.0], [-0.25, 0.0]]))   # stays in the start room
    >>> pairs = TensorDict({keys.OBS: torch.stack([near, far])[None]}, [1])
    >>> lab = ImageMazeLabeler()
    >>> lab.label(pairs)[keys.PREF_LABEL].tolist()
    [1.0]
    >>> lab.pop_audit()[keys.AGENT_FOUND].tolist()
    [[1.0, 1.0]]
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDictBase

from moprl import keys
from moprl.preferences.labelers import LabelMode, SyntheticLabeler

__all__ = [
    "MAZE_GREYS",
    "ImageMazeLabeler",
    "ImageMazeRule",
    "ImageMazeScore",
    "TopCamera",
    "draw_agent",
    "locate_agent",
]

#: The grey levels of ``MazeEnv(from_pixels=True)``'s frames (uint8), measured on its ``render_frame``.
MAZE_GREYS: dict[str, int] = {"floor": 23, "goal": 69, "wall": 115, "agent": 230}

MissingMode = Literal["worst", "hold"]


@dataclasses.dataclass(frozen=True)
class TopCamera:
    """The maze's orthographic top camera: pixel centres to world coordinates and back.

    Attributes:
        arena_half: half the side of the square the image spans (the arena's, 0.3).
        size: the image's side in pixels.

    Examples:
        >>> import torch
        >>> cam = TopCamera(size=64)
        >>> cam.world_to_pixel(torch.tensor([-0.3, 0.3])).tolist()  # the top-left corner: row -0.5, col -0.5
        [-0.5, -0.5]
        >>> cam.pixel_to_world(torch.tensor([63.5, 63.5])).tolist()  # the bottom-right corner
        [0.30000001192092896, -0.30000001192092896]
    """

    arena_half: float = 0.3
    size: int = 64

    @property
    def metres_per_pixel(self) -> float:
        """One pixel's side in world units."""
        return 2 * self.arena_half / self.size

    def pixel_to_world(self, rc: torch.Tensor) -> torch.Tensor:
        """Positions ``[..., 2]`` (x, y) of pixel coordinates ``rc [..., 2]`` (row, col; sub-pixel allowed)."""
        s = self.metres_per_pixel
        x = -self.arena_half + (rc[..., 1] + 0.5) * s
        y = self.arena_half - (rc[..., 0] + 0.5) * s
        return torch.stack([x, y], -1)

    def world_to_pixel(self, xy: torch.Tensor) -> torch.Tensor:
        """Pixel coordinates ``[..., 2]`` (row, col) of positions ``xy [..., 2]``."""
        s = self.metres_per_pixel
        col = (xy[..., 0] + self.arena_half) / s - 0.5
        row = (self.arena_half - xy[..., 1]) / s - 0.5
        return torch.stack([row, col], -1)


def _frames_2d(frames: torch.Tensor) -> torch.Tensor:
    """Frames ``[..., 1, S, S]`` or ``[..., S, S]`` as float ``[..., S, S]`` (checked square)."""
    if not isinstance(frames, torch.Tensor) or frames.ndim < 2:
        raise ValueError(f"frames must be a tensor [..., 1, S, S] or [..., S, S], got {getattr(frames, 'shape', frames)}")
    if frames.ndim >= 3 and frames.shape[-3] == 1:
        frames = frames.squeeze(-3)
    if frames.shape[-1] != frames.shape[-2] or frames.shape[-1] < 8:
        raise ValueError(f"frames must be square grayscale images [..., 1, S, S] (S >= 8), got {tuple(frames.shape)}")
    return frames.float()


def locate_agent(frames: torch.Tensor, camera: TopCamera | None = None, *, pixel_scale: float = 255.0,
                 low: float = 125.0, high: float = 200.0, kernel: int = 5, window: int = 4,
                 min_peak: float = 0.1, chunk: int = 4096) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the agent appears in each frame, from the pixels alone (the module's step 1 and 2).

    Args:
        frames: grayscale frames ``[..., 1, S, S]`` or ``[..., S, S]`` (uint8 or float; a dim of 1 before
            the last two is read as the channel).
        camera: the pixel-to-world mapping (default: :class:`TopCamera` of size ``S``).
        pixel_scale: the frames' white level (255 for the env's uint8 frames, 1.0 for frames in ``[0, 1]``);
            ``low`` and ``high`` are on the 0-255 scale.
        low: grey level at which a pixel starts to count as agent (weight 0 at and below it; the walls are 115).
        high: grey level from which a pixel counts fully (weight 1).
        kernel: side of the box filter that finds the agent's coarse place (about its diameter in pixels).
        window: the centroid uses pixels within this many rows and columns of the peak.
        min_peak: the least box-filtered weight that counts as an agent (the filtered map's peak is the
            fraction of the ``kernel²`` box that is agent; a sharp agent gives about 0.9).
        chunk: frames processed at once (bounds the memory).

    Returns:
        ``(xy, visible)``: positions ``[..., 2]`` (x, y; float32) and ``[...]`` bool, where the frames'
        leading dims are ``...``. A frame without a visible agent gets the arena's centre and ``False``.

    Examples:
        >>> import torch
        >>> xy, seen = locate_agent(draw_agent(torch.tensor([[0.2, -0.1], [-0.15, 0.05]])))
        >>> [[round(v, 2) for v in p] for p in xy.tolist()], seen.tolist()  # one pixel is 0.0094
        ([[0.2, -0.1], [-0.15, 0.05]], [True, True])
        >>> locate_agent(torch.zeros(2, 1, 64, 64))[1].tolist()  # empty frames: no agent
        [False, False]
    """
    if not high > low:
        raise ValueError(f"high must exceed low, got low={low}, high={high}")
    if not (isinstance(kernel, int) and kernel >= 1 and kernel % 2 == 1):
        raise ValueError(f"kernel must be an odd int >= 1, got {kernel!r}")
    if not pixel_scale > 0:
        raise ValueError(f"pixel_scale must be > 0, got {pixel_scale!r}")
    img = _frames_2d(frames)
    lead, size = img.shape[:-2], img.shape[-1]
    cam = camera if camera is not None else TopCamera(size=size)
    if cam.size != size:
        raise ValueError(f"the camera is {cam.size} pixels wide but the frames are {size}")
    flat = img.reshape(-1, 1, size, size)
    grid = torch.arange(size, dtype=torch.float32, device=flat.device)
    rcs, seen = [], []
    for part in flat.split(max(1, int(chunk))):
        w = ((part * (255.0 / pixel_scale) - low) / (high - low)).clamp(0.0, 1.0)
        blob = F.avg_pool2d(w, kernel, stride=1, padding=kernel // 2, count_include_pad=True)
        peak, where = blob.flatten(1).max(1)
        pr, pc = (where // size).float(), (where % size).float()
        near_r = ((grid[None, :] - pr[:, None]).abs() <= window).float()  # [n, S]
        near_c = ((grid[None, :] - pc[:, None]).abs() <= window).float()
        local = w[:, 0] * near_r[:, :, None] * near_c[:, None, :]
        mass = local.sum((1, 2)).clamp_min(1e-6)
        row = (local.sum(2) * grid).sum(1) / mass
        col = (local.sum(1) * grid).sum(1) / mass
        vis = peak >= min_peak
        centre = torch.full_like(row, (size - 1) / 2)
        rcs.append(torch.stack([torch.where(vis, row, centre), torch.where(vis, col, centre)], -1))
        seen.append(vis)
    rc = torch.cat(rcs).reshape(*lead, 2)
    return cam.pixel_to_world(rc), torch.cat(seen).reshape(lead)


def draw_agent(xy: torch.Tensor, size: int = 64, radius: float = 0.025, arena_half: float = 0.3) -> torch.Tensor:
    """Synthetic frames ``[..., 1, size, size]`` (uint8): the agent's disc on the floor, no walls (for examples).

    A pixel is agent-grey when its centre lies within ``radius`` of ``xy``; the real frames come from
    ``MazeEnv(from_pixels=True)``.
    """
    cam = TopCamera(arena_half, size)
    idx = torch.arange(size, dtype=torch.float32)
    centres = cam.pixel_to_world(torch.stack(torch.meshgrid(idx, idx, indexing="ij"), -1))  # [S, S, 2]
    inside = ((centres - xy[..., None, None, :].float()) ** 2).sum(-1) <= radius ** 2
    frame = torch.where(inside, MAZE_GREYS["agent"], MAZE_GREYS["floor"]).to(torch.uint8)
    return frame.unsqueeze(-3)


@dataclasses.dataclass(frozen=True)
class ImageMazeRule:
    """The authors' score of one frame's agent position (the module's step 3), in world coordinates.

    Attributes:
        waypoint: the point aimed at before the right wall (in its opening).
        goal: the goal aimed at after it.
        wall_x: the right wall's x: a position with ``x >= wall_x`` is past it.
        bonus: added past the wall; larger than any distance in the arena.
        arena_half: half the arena's side (for :attr:`worst`).

    Examples:
        >>> import torch
        >>> rule = ImageMazeRule()
        >>> [round(v, 3) for v in rule(torch.tensor([[0.05, 0.12], [0.1, 0.12], [0.3, -0.3], [-0.2, 0.0]])).tolist()]
        [-0.07, 0.535, 1.0, -0.342]
        >>> round(rule.worst, 4)
        -0.594
    """

    waypoint: tuple[float, float] = (0.12, 0.12)
    goal: tuple[float, float] = (0.3, -0.3)
    wall_x: float = 0.1
    bonus: float = 1.0
    arena_half: float = 0.3

    def __post_init__(self) -> None:
        if len(self.waypoint) != 2 or len(self.goal) != 2:
            raise ValueError(f"waypoint and goal must be (x, y), got {self.waypoint}, {self.goal}")
        if not (math.isfinite(self.bonus) and self.bonus >= 0):
            raise ValueError(f"bonus must be a finite number >= 0, got {self.bonus!r}")

    def __call__(self, xy: torch.Tensor) -> torch.Tensor:
        """Scores ``[...]`` of positions ``xy [..., 2]``."""
        if xy.ndim < 1 or xy.shape[-1] != 2:
            raise ValueError(f"positions must be shaped [..., 2], got {tuple(xy.shape)}")
        xy = xy.float()
        before = -(xy - xy.new_tensor(self.waypoint)).norm(dim=-1)
        after = self.bonus - (xy - xy.new_tensor(self.goal)).norm(dim=-1)
        return torch.where(xy[..., 0] < self.wall_x, before, after)

    def reward(self, states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """The rule applied to true positions ``[..., T, 2]`` (a ``reward_fn``; the actions are ignored)."""
        return self(states)

    @property
    def worst(self) -> float:
        """The lowest score of a position in the arena: a corner's distance to the waypoint, or past the wall
        the bonus less the farthest corner from the goal, whichever is lower."""
        h = self.arena_half
        corners = [(sx * h, sy * h) for sx in (-1, 1) for sy in (-1, 1)]
        before = max(math.dist(c, self.waypoint) for c in corners if c[0] < self.wall_x)
        after = self.bonus - max(math.dist(c, self.goal) for c in corners + [(self.wall_x, h), (self.wall_x, -h)])
        return float(min(-before, after))


class ImageMazeScore:
    """A ``reward_fn`` over frames: the agent found in each frame (:func:`locate_agent`), scored by the rule.

    It reads the frames only; call it as ``score(frames [..., T, 1, S, S], actions=None) -> [..., T]``.
    :attr:`last_found` keeps the visibility ``[..., T]`` of the last call.

    Args:
        rule: the per-position score (default: :class:`ImageMazeRule`).
        missing: a frame without a visible agent scores ``rule.worst`` (``"worst"``) or the last visible
            frame's score (``"hold"``; ``rule.worst`` before any visible frame).
        camera: the pixel-to-world mapping (default: the top camera of the frames' size).
        **locate: options of :func:`locate_agent` (``pixel_scale``, ``low``, ``high``, ``min_peak``, ...).

    Examples:
        >>> import torch
        >>> frames = draw_agent(torch.tensor([[-0.2, 0.0], [0.2, -0.2]]))
        >>> frames[1] = 0  # the model lost the agent in the second frame
        >>> [round(v, 2) for v in ImageMazeScore(missing="hold")(frames).tolist()]
        [-0.34, -0.34]
        >>> [round(v, 2) for v in ImageMazeScore()(frames).tolist()]
        [-0.34, -0.59]
    """

    def __init__(self, rule: ImageMazeRule | None = None, missing: MissingMode = "worst",
                 camera: TopCamera | None = None, **locate: float) -> None:
        if missing not in ("worst", "hold"):
            raise ValueError(f"missing must be 'worst' or 'hold', got {missing!r}")
        self.rule = rule if rule is not None else ImageMazeRule()
        self.missing: MissingMode = missing
        self.camera = camera
        self.locate = dict(locate)
        locate_agent(torch.zeros(1, 8, 8), **self.locate)  # bad options fail here
        self.last_found: torch.Tensor | None = None

    def positions(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`locate_agent` with this score's options: ``(xy [..., 2], visible [...])``."""
        return locate_agent(frames, self.camera, **self.locate)

    def __call__(self, frames: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        xy, seen = self.positions(frames)
        if seen.ndim < 1:
            raise ValueError(f"frames must hold a time dim [..., T, 1, S, S], got {tuple(frames.shape)}")
        score = self.rule(xy)
        worst = torch.full_like(score, self.rule.worst)
        if self.missing == "hold":
            t = torch.arange(seen.shape[-1], device=seen.device).expand_as(seen)
            last = torch.where(seen, t, torch.full_like(t, -1)).cummax(-1).values  # last visible frame, -1: none
            held = score.gather(-1, last.clamp_min(0))
            score = torch.where(last >= 0, held, worst)
        else:
            score = torch.where(seen, score, worst)
        self.last_found = seen
        return score


class ImageMazeLabeler(SyntheticLabeler):
    """The synthetic labeler of Maze-Image: each trajectory's frames scored by the authors' image rule.

    It is a :class:`~moprl.preferences.labelers.SyntheticLabeler` whose reward is an
    :class:`ImageMazeScore` of the frames under ``obs_key`` (``[N, 2, H, 1, S, S]``): it never reads a
    true state, so it judges predicted frames exactly as it judges real ones. The teacher options
    (``mode``, ``threshold``, ``beta``, ``eps_mistake``, ``gamma``) are the synthetic labeler's; the
    returns are sums of frame scores (one frame scores between about -0.6 and 1).

    Args:
        score: the frame score (default: :class:`ImageMazeScore` with the paper's rule).
        mode: ``"skip"`` (the paper) or ``"tie"`` (the authors' code) below ``threshold``.
        threshold: the indifference threshold on the return difference.
        beta: Boltzmann rationality (``inf``: perfectly rational).
        eps_mistake: probability of flipping an answer.
        gamma: myopic discount.
        generator: the teacher noise's generator or seed.
        obs_key: the pairs' frames key.
        action_key: the pairs' action key (not read by the score).
        labeler_id: recorded with each label.
        found_key: the audit record's key of the fraction of frames with a visible agent, ``[N, 2]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> a = draw_agent(torch.tensor([[-0.2, 0.0], [-0.19, 0.0]]))
        >>> b = draw_agent(torch.tensor([[-0.2, 0.0], [-0.2, 0.0]]))
        >>> lab = ImageMazeLabeler(mode="tie", threshold=0.05)
        >>> lab.label(TensorDict({keys.OBS: torch.stack([a, b])[None]}, [1]))[keys.PREF_LABEL].tolist()
        [0.5]
    """

    def __init__(self, score: ImageMazeScore | None = None, mode: LabelMode = "skip", threshold: float = 0.0,
                 beta: float = float("inf"), eps_mistake: float = 0.0, gamma: float = 1.0,
                 generator: torch.Generator | int | None = None, obs_key: NestedKey = keys.OBS,
                 action_key: NestedKey = keys.ACTION, labeler_id: str = "synthetic-image",
                 found_key: NestedKey = keys.AGENT_FOUND) -> None:
        self.score = score if score is not None else ImageMazeScore()
        super().__init__(self.score, mode=mode, threshold=threshold, beta=beta, eps_mistake=eps_mistake,
                         gamma=gamma, generator=generator, obs_key=obs_key, action_key=action_key,
                         labeler_id=labeler_id)
        self.found_key = found_key

    def label(self, pairs: TensorDictBase) -> TensorDictBase:
        """Labels every pair by its frames (see the module docstring); the audit gets ``found_key`` too."""
        frames = pairs.get(self.obs_key) if self.obs_key in pairs.keys(include_nested=True) else None
        if frames is not None and (frames.ndim < 5 or frames.shape[-1] != frames.shape[-2]):
            raise ValueError(f"pairs key {self.obs_key!r} must hold frames [N, 2, H, 1, S, S], "
                             f"got {tuple(frames.shape)}")
        out = super().label(pairs)
        found = self.score.last_found.float().mean(-1).to("cpu")
        self._audit[-1].set(self.found_key, found)
        return out

    def pop_audit(self) -> TensorDictBase:
        """:meth:`SyntheticLabeler.pop_audit <moprl.preferences.labelers.SyntheticLabeler.pop_audit>`, with
        ``found_key [N, 2]``."""
        out = super().pop_audit()
        if out.batch_size[0] == 0 and self.found_key not in out.keys():
            out.set(self.found_key, torch.zeros(0, 2))
        return out
