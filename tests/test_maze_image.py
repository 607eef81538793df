"""Maze-Image: the domain (env, specs, demonstrator, page, plots) and the image labeler on real frames."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import check_env_specs

from moprl import keys
from moprl.domains import DOMAINS, MazeImage, make_domain
from moprl.preferences import ImageMazeLabeler, SyntheticLabeler
from moprl.preferences.image_labeler import MAZE_GREYS, ImageMazeRule, ImageMazeScore, TopCamera, locate_agent

PIXEL = 0.6 / 64  # one pixel's side in world units


@pytest.fixture(scope="module")
def maze() -> MazeImage:
    return make_domain("maze_image", stepping="coarse")


@pytest.fixture(scope="module")
def env(maze):
    e = maze.make_env(seed=0)
    yield e
    e.close()


def _off_walls(gen: torch.Generator, n: int, half: float = 0.27) -> torch.Tensor:
    """``n`` random positions in the arena where the agent's disc touches no wall (as real states)."""
    out = []
    while len(out) < n:
        x, y = ((torch.rand(2, generator=gen) * 2 - 1) * half).tolist()
        clear = all(abs(x - wx) > 0.04 or lo + 0.03 < y < hi - 0.03 for wx, lo, hi in ((-0.1, -0.13, 0.22),
                                                                                       (0.1, 0.03, 0.28)))
        if clear:
            out.append((x, y))
    return torch.tensor(out)


def _frames_at(env, positions: torch.Tensor) -> torch.Tensor:
    """The env's frames ``[..., 1, 64, 64]`` with the agent reset to each position ``[..., 2]``."""
    flat = positions.reshape(-1, 2)
    frames = [env.reset(TensorDict({keys.STATE: p}, []))[keys.OBS] for p in flat]
    return torch.stack(frames).reshape(*positions.shape[:-1], 1, 64, 64)


class _Actions(TensorDictModuleBase):
    """A policy that plays the given actions ``[T, 2]`` in order (zeros when ``None``)."""

    in_keys, out_keys = [keys.OBS], [keys.ACTION]

    def __init__(self, actions: torch.Tensor | None = None) -> None:
        super().__init__()
        self.actions, self.t = actions, 0

    def forward(self, td):
        a = torch.zeros(2) if self.actions is None else self.actions[self.t]
        self.t += 1
        return td.set(keys.ACTION, a)


def _blur(frames: torch.Tensor, sigma: float) -> torch.Tensor:
    r = torch.arange(-3, 4, dtype=torch.float32)
    k = torch.exp(-r ** 2 / (2 * sigma ** 2))
    k = (k[:, None] * k[None, :]) / k.sum() ** 2
    flat = frames.float().reshape(-1, 1, 64, 64)
    return F.conv2d(F.pad(flat, (3, 3, 3, 3), mode="replicate"), k[None, None]).reshape(frames.shape)


# ---------------------------------------------------------------------------------------- the domain
def test_registered_with_the_authors_image_maze(maze, env):
    assert DOMAINS["maze_image"] is MazeImage and isinstance(maze, MazeImage)
    assert maze.layout.goal == (0.3, -0.3) and maze.layout.success_distance == 0.03
    assert maze.layout.agent_radius == 0.025 and maze.layout.start_region[:2] == (-0.3, -0.1)
    assert maze.f_max == 0.6 and maze.exploration_f_max == 0.3 and maze.episode_length == 30
    assert maze.state_key == keys.STATE
    check_env_specs(env)
    spec = maze.observation_spec()
    assert tuple(spec.shape) == (1, 64, 64) and spec.dtype == torch.uint8
    td = env.rollout(4)
    assert td[keys.NEXT, keys.OBS].dtype == torch.uint8 and td[keys.NEXT, keys.OBS].shape == (4, 1, 64, 64)
    assert td[keys.NEXT, keys.STATE].shape == (4, 2)
    assert (td[keys.STATE][:, 0] < -0.1).all()  # the start: left of the first wall
    with pytest.raises(ValueError, match="from_pixels"):
        make_domain("maze_image", from_pixels=False)


def test_frames_hold_the_measured_grey_levels(env):
    frame = _frames_at(env, torch.tensor([[0.2, -0.2]]))[0, 0]
    assert set(frame.unique().tolist()) == set(MAZE_GREYS.values())


def test_camera_mapping_matches_the_render(env):
    # the raw agent pixels' centroid (no labeler machinery) sits where TopCamera puts the true position
    gen = torch.Generator().manual_seed(1)
    pos = _off_walls(gen, 12)
    frames = _frames_at(env, pos)[:, 0].float()
    cam = TopCamera()
    for p, f in zip(pos, frames, strict=True):
        rows, cols = torch.nonzero(f > 200, as_tuple=True)
        want = cam.world_to_pixel(p)
        assert abs(rows.float().mean() - want[0]) < 0.5 and abs(cols.float().mean() - want[1]) < 0.5
        assert (want[0] < 31.5) == bool(p[1] > 0)  # world y up: a position above the centre is in the top rows
    rc = torch.rand(5, 2, generator=gen) * 63
    assert torch.allclose(cam.world_to_pixel(cam.pixel_to_world(rc)), rc, atol=1e-4)


def test_finds_the_agent_within_a_pixel(env):
    gen = torch.Generator().manual_seed(0)
    pos = torch.cat([_off_walls(gen, 60), torch.tensor([[0.275, -0.275], [0.1, 0.15], [-0.1, 0.0],
                                                        [-0.275, 0.275], [-0.14, -0.25]])])
    xy, seen = locate_agent(_frames_at(env, pos))
    err = (xy - pos).norm(dim=-1)
    assert seen.all()
    assert err.max() < PIXEL, f"worst error {err.max() / PIXEL:.2f} px at {pos[err.argmax()].tolist()}"


def test_robust_to_noise_and_blur(env):
    gen = torch.Generator().manual_seed(2)
    pos = _off_walls(gen, 40)
    frames = _frames_at(env, pos).float()
    noise = torch.randn(frames.shape, generator=gen)
    for sigma_blur, sigma_noise in ((1.0, 20.0), (1.5, 30.0)):
        noisy = (_blur(frames, sigma_blur) + sigma_noise * noise).clamp(0, 255)
        xy, seen = locate_agent(noisy)
        err = (xy - pos).norm(dim=-1) / PIXEL
        assert seen.all() and err.median() < 0.5 and err.max() < 1.0, (sigma_blur, sigma_noise, err)
    # the same frames scaled to [0, 1], as a decoder may give them
    xy01, _ = locate_agent(noisy / 255.0, pixel_scale=1.0)
    assert torch.allclose(xy01, xy, atol=1e-4)
    # a fading agent is either found where it is or not found at all, never somewhere else
    for contrast in (0.9, 0.75, 0.5):
        faint = MAZE_GREYS["floor"] + contrast * (_blur(frames, 1.5) - MAZE_GREYS["floor"])
        xy_f, seen_f = locate_agent(faint)
        assert all(e < 1.0 for e in ((xy_f - pos).norm(dim=-1)[seen_f] / PIXEL).tolist())
        assert seen_f.all() if contrast == 0.9 else not seen_f.any()
    # floor and walls alone under noise: no agent
    empty = frames.clone()
    empty[empty > 200] = MAZE_GREYS["floor"]
    assert not locate_agent((_blur(empty, 1.0) + 30.0 * noise).clamp(0, 255))[1].any()


def test_no_agent_visible(env):
    frames = _frames_at(env, torch.tensor([[-0.2, 0.0], [-0.15, 0.0], [0.0, 0.0]]))
    lost = frames.clone()
    lost[1:][lost[1:] > 200] = MAZE_GREYS["floor"]  # the model lost the agent after the first frame
    _, seen = locate_agent(lost)
    assert seen.tolist() == [True, False, False]
    rule = ImageMazeRule()
    worst = ImageMazeScore(rule)(lost)
    held = ImageMazeScore(rule, missing="hold")(lost)
    assert worst[1:].tolist() == [pytest.approx(rule.worst)] * 2
    assert held[1:].tolist() == [pytest.approx(float(held[0]))] * 2
    assert rule.worst <= rule(_off_walls(torch.Generator().manual_seed(3), 200)).min()


# ---------------------------------------------------------------------------------------- the labeler
def test_prefers_the_trajectory_through_the_wall(maze, env):
    td = env.rollout(30, maze.reference_policy(), break_when_any_done=False)  # reaches the goal's room
    still = env.rollout(30, _Actions(), break_when_any_done=False)
    good, bad = td[keys.NEXT, keys.OBS], still[keys.NEXT, keys.OBS]
    pairs = TensorDict({keys.OBS: torch.stack([torch.stack([good, bad]), torch.stack([bad, good])])}, [2])
    lab = ImageMazeLabeler()
    out = lab.label(pairs)
    assert out[keys.PREF_LABEL].tolist() == [1.0, 0.0] and out[keys.PREF_MASK].all()
    assert keys.AGENT_FOUND not in out.keys() and keys.TRUE_RETURN not in out.keys()
    audit = lab.pop_audit()
    assert audit[keys.AGENT_FOUND].min() == 1.0 and audit[keys.TRUE_RETURN].shape == (2, 2)
    # the domain's reward_fn is the same rule: a SyntheticLabeler of it is the image labeler
    assert SyntheticLabeler(maze.reward_fn).label(pairs)[keys.PREF_LABEL].tolist() == [1.0, 0.0]


def test_agrees_with_the_rule_on_true_states(maze, env):
    # random pairs of random-action trajectories from random starts: frames judged against true positions
    gen = torch.Generator().manual_seed(4)
    starts, horizon, n = _off_walls(gen, 80), 8, 40
    frames, states = [], []
    for s in starts:
        td = env.reset(TensorDict({keys.STATE: s}, []))
        actions = (torch.rand(horizon, 2, generator=gen) * 2 - 1) * maze.f_max
        traj = env.rollout(horizon, _Actions(actions), auto_reset=False,
                           tensordict=td, break_when_any_done=False)
        frames.append(traj[keys.NEXT, keys.OBS])
        states.append(traj[keys.NEXT, keys.STATE])
    frames, states = torch.stack(frames).view(n, 2, horizon, 1, 64, 64), torch.stack(states).view(n, 2, horizon, 2)
    by_frames = ImageMazeLabeler().label(TensorDict({keys.OBS: frames}, [n]))[keys.PREF_LABEL]
    truth = SyntheticLabeler(maze.state_reward)
    by_states = truth.label(TensorDict({keys.OBS: states}, [n]))[keys.PREF_LABEL]
    ret = truth.pop_audit()[keys.TRUE_RETURN]
    clear = (ret[:, 0] - ret[:, 1]).abs() > 0.05
    assert clear.sum() >= 30
    assert (by_frames == by_states)[clear].float().mean() >= 0.95
    assert (by_frames == by_states).float().mean() >= 0.9
    # a labeler that read the frames upside down (the authors' flip) would not agree
    flipped = ImageMazeLabeler().label(TensorDict({keys.OBS: frames.flip(-2)}, [n]))[keys.PREF_LABEL]
    assert (flipped == by_states)[clear].float().mean() < 0.9


def test_skip_and_tie_modes(env):
    a = _frames_at(env, torch.tensor([[-0.2, 0.0], [-0.19, 0.0]]))
    b = _frames_at(env, torch.tensor([[-0.2, 0.0], [-0.2, 0.0]]))
    far = _frames_at(env, torch.tensor([[0.2, -0.2], [0.25, -0.25]]))
    pairs = TensorDict({keys.OBS: torch.stack([torch.stack([a, b]), torch.stack([b, far])])}, [2])
    tie = ImageMazeLabeler(mode="tie", threshold=0.05).label(pairs)
    assert tie[keys.PREF_LABEL].tolist() == [0.5, 0.0] and tie[keys.PREF_MASK].all()
    skipper = ImageMazeLabeler(mode="skip", threshold=0.05)
    skip = skipper.label(pairs)
    assert skip[keys.PREF_MASK].tolist() == [False, True] and skipper.stats()["num_skipped"] == 1
    with pytest.raises(ValueError, match="frames"):
        ImageMazeLabeler().label(TensorDict({keys.OBS: torch.zeros(1, 2, 3, 2)}, [1]))
    with pytest.raises(ValueError, match="missing"):
        ImageMazeScore(missing="guess")


# ------------------------------------------------------------------------------- policies, page and plots
def _success_rate(maze, env, policy, episodes: int) -> float:
    ok = [bool(maze.success(env.rollout(30, policy, break_when_any_done=False)[None])[0]) for _ in range(episodes)]
    return sum(ok) / episodes


def test_demonstrator_reaches_the_goal(maze):
    env = maze.make_env(seed=123)
    demo = maze.demonstrator(noise_std=0.05, gain=10.0, generator=torch.Generator().manual_seed(0))
    assert _success_rate(maze, env, demo, 8) >= 0.75  # measured 15/16 over 16 starts
    assert _success_rate(maze, env, maze.reference_policy(), 4) == 1.0
    gen = torch.Generator().manual_seed(0)
    rand = [_Actions((torch.rand(30, 2, generator=gen) * 2 - 1) * maze.f_max) for _ in range(4)]
    assert sum(_success_rate(maze, env, r, 1) for r in rand) == 0.0
    env.close()


def test_page_shows_the_frames(maze, env):
    from PIL import Image

    from moprl.labeling.render import QueryRenderer

    start = _frames_at(env, torch.tensor([[-0.2, 0.0], [-0.2, 0.1]]))
    obs = _frames_at(env, torch.tensor([[[-0.15, 0.0], [-0.05, 0.0]], [[-0.2, 0.15], [-0.2, 0.2]]]))
    pair = TensorDict({keys.OBS: obs, keys.START_OBS: start}, [])
    renderer = QueryRenderer(maze, frame_size=128)
    try:
        view = renderer.view("q0", pair)
        assert view["frames"] and view["start_included"] and view["left"]["view"] == "frames"
        assert view["left"]["steps"] == 3 and "white disc" in view["left"]["caption"]
        strip = np.asarray(Image.open(io.BytesIO(renderer.frames_png("q0", pair, "left"))))
    finally:
        renderer.close()
    assert strip.shape == (128, 3 * 128, 3)
    last = strip[:, 2 * 128:, 0]  # the last frame: the agent at (-0.05, 0.0), scaled by 2
    rows, cols = np.nonzero(last > 200)
    want = TopCamera().world_to_pixel(torch.tensor([-0.05, 0.0])) * 2 + 0.5
    assert abs(rows.mean() - float(want[0])) < 1.5 and abs(cols.mean() - float(want[1])) < 1.5
    with pytest.raises(ValueError, match="frames"):
        maze.render_trajectory(torch.zeros(3, 2))


def test_plots_and_episode_video(maze, tmp_path):
    shot = maze.record_episode(maze.make_env, maze.reference_policy(), 30, seed=5, tries=2, size=96)
    assert shot["success"] and len(shot["frames"]) == 31 and shot["frames"][0].shape == (96, 96, 3)
    env = maze.make_env(seed=1)
    rollout = torch.stack([env.rollout(30, maze.reference_policy(), break_when_any_done=False) for _ in range(2)])
    env.close()
    obs = rollout[keys.NEXT, keys.OBS][:, :10]
    pairs = TensorDict({keys.OBS: obs[None], keys.PREF_LABEL: torch.ones(1), keys.PREF_MASK: torch.ones(1, dtype=bool)},
                       [1])
    written = maze.plot(tmp_path, eval_rollout=rollout, pairs=pairs)
    assert sorted(p.name for p in written) == ["eval_frames.png", "eval_trajectories.png", "query_pairs.png"]
    assert all(p.stat().st_size > 1000 for p in written)


def test_rule_is_the_authors(maze):
    rule = maze.rule
    assert rule.waypoint == (0.12, 0.12) and rule.goal == (0.3, -0.3) and rule.wall_x == 0.1
    xy = torch.tensor([[-0.2, 0.0], [0.05, 0.1], [0.11, 0.1], [0.28, -0.28]])
    s = maze.state_reward(xy)
    assert s[0] < s[1] < s[2] < s[3]  # closer to the opening, then past the wall, then at the goal
    assert float(s[1]) == pytest.approx(-math.dist((0.05, 0.1), (0.12, 0.12)), abs=1e-6)
    assert float(s[2]) == pytest.approx(1.0 - math.dist((0.11, 0.1), (0.3, -0.3)), abs=1e-6)
