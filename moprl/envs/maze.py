"""The Maze domain (Maze-LowDim and Maze-Image) on MuJoCo, as a dm_control task.

The agent is a cylinder on two slide joints, pushed by two motors, in a square
arena with two interior walls. Each has an opening, and the agent must pass
both to reach the goal in the bottom-right corner. One env step is
*quasi-static*: the joint velocities are zeroed, the action is held for a fixed
physical duration, and the velocities are zeroed again, so the state is the
2-D position alone.

The domain follows the dm_control convention that MuJoCo users know:

* :class:`MazePhysics`, a :class:`dm_control.mujoco.Physics` built from our MJCF
  (:func:`maze_mjcf`);
* :class:`MazeTask`, a :class:`dm_control.suite.base.Task` that samples the
  start, applies the action and reports the observation and the true reward;
* :func:`make_dm_env`, a :class:`dm_control.rl.control.Environment`.

:class:`MazeEnv` exposes it to TorchRL. It is a thin :class:`~torchrl.envs.EnvBase`
around the dm_control environment rather than TorchRL's ``DMControlWrapper``,
because the wrapper (1) reports dm_control's float64 arrays under the task's
observation names instead of moprl's keys, (2) renders pixels through
dm_control's pixel wrapper with shadows and multisampling on (30 ms a frame
against 0.7 ms here) and in RGB, and (3) has no way to reset to a given state
or to expose the true state beside the pixels for evaluation.

Examples:
    >>> from moprl.envs import MazeEnv
    >>> env = MazeEnv(seed=0, stepping="coarse")
    >>> td = env.rollout(3)
    >>> td["observation"].shape, td["next", "reward"].shape
    (torch.Size([3, 2]), torch.Size([3, 1]))
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded

from moprl import keys
from moprl.envs.dm_base import DMControlTimeLimitEnv
from moprl.envs.ground_truth import (
    MAZE_GATES,
    MAZE_GOAL,
    MAZE_SUCCESS_DIST,
    MAZE_WALLS,
    maze_gates,
    maze_path_cost_xy,
    maze_success,
)
from moprl.envs.maze_controller import MazeWaypointController  # noqa: F401 (its home before it moved)
from moprl.envs.specs import time_limit_done_spec

# Headless rendering: dm_control reads MUJOCO_GL when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from dm_control import mujoco as dm_mujoco  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import base  # noqa: E402

ARENA_HALF = 0.3
WALL_HALF_THICKNESS = 0.01
#: The agent cylinder's radius.
AGENT_RADIUS = 0.04
#: The paper's wall layout: (x of the wall, opening low y, opening high y).
PAPER_WALLS: tuple[tuple[float, float, float], ...] = MAZE_WALLS
#: The paper's start region (x_low, x_high, y_low, y_high).
PAPER_START: tuple[float, float, float, float] = (-0.22, -0.13, -0.25, 0.25)
#: The physics versions (:class:`MazeEnv`'s ``physics_version``): 1 threw the agent after wall contacts
#: (docs/components/envs.md, "The maze's physics"); 2, the default, fixes it. 1 is kept to reproduce earlier results.
PHYSICS_VERSIONS = (1, 2)
#: Version 2's bound on the settling substeps that push the agent out of a wall before an action.
SETTLE_SUBSTEPS = 10
#: Version 2 settles penetrations deeper than this (m) before applying an action.
SETTLE_DEPTH = 1e-4
#: Stepping modes: (number of MuJoCo steps, MuJoCo timestep in seconds).
STEPPING: dict[str, tuple[int, float]] = {"faithful": (500, 0.002), "coarse": (100, 0.01)}


def maze_mjcf(
    walls: Sequence[tuple[float, float, float]] = PAPER_WALLS,
    agent_radius: float = AGENT_RADIUS,
    timestep: float = 0.002,
    goal: tuple[float, float] = MAZE_GOAL,
    physics_version: int = 2,
) -> str:
    """The MJCF of the maze.

    Args:
        walls: one ``(x, opening_low, opening_high)`` per interior wall. Each wall
            is a thin vertical box at ``x`` spanning the arena, with a gap
            between ``opening_low`` and ``opening_high`` in y.
        agent_radius: the radius of the cylinder agent.
        timestep: the MuJoCo timestep.
        goal: where the goal marker is drawn (visual only).
        physics_version: 2, frictionless contacts (``condim="1"``); 1, the earlier pyramidal
            cones with zero friction (``condim="3"``), whose corner contacts could bounce.

    Returns:
        The MJCF document as a string.

    Examples:
        >>> "wall0_low" in maze_mjcf()
        True
    """
    h = ARENA_HALF
    t = WALL_HALF_THICKNESS
    wall_geoms = []
    for i, (x, lo, hi) in enumerate(walls):
        for name, y0, y1 in (("low", -h, lo), ("high", hi, h)):
            if y1 - y0 <= 1e-6:
                continue
            wall_geoms.append(
                f'<geom name="wall{i}_{name}" type="box" pos="{x} {(y0 + y1) / 2} 0.05" '
                f'size="{t} {(y1 - y0) / 2} 0.05" material="wall"/>'
            )
    bounds = "\n    ".join(
        f'<geom name="bound_{n}" type="plane" pos="{px} {py} 0.05" zaxis="{zx} {zy} 0" '
        f'size="{h} 0.05 0.01" material="wall"/>'
        for n, px, py, zx, zy in (
            ("left", -h, 0, 1, 0),
            ("right", h, 0, -1, 0),
            ("bottom", 0, -h, 0, 1),
            ("top", 0, h, 0, -1),
        )
    )
    walls_xml = "\n    ".join(wall_geoms)
    return f"""
<mujoco model="moprl_maze">
  <option timestep="{timestep}" gravity="0 0 -9.81" integrator="Euler"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="256" offheight="256"/>
    <headlight ambient="0.9 0.9 0.9" diffuse="0 0 0" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="floor" rgba="0.1 0.1 0.1 1"/>
    <material name="wall" rgba="0.5 0.5 0.5 1"/>
    <material name="agent" rgba="1 1 1 1"/>
    <material name="goal" rgba="0.3 0.3 0.3 1"/>
  </asset>
  <default>
    <geom contype="1" conaffinity="1" friction="0 0 0" condim="{3 if physics_version == 1 else 1}"/>
  </default>
  <worldbody>
    <camera name="top" mode="fixed" pos="0 0 1" xyaxes="1 0 0 0 1 0" projection="orthographic"
            fovy="{2 * h}"/>
    <geom name="floor" type="plane" size="{h} {h} 0.01" material="floor" contype="0" conaffinity="0"/>
    <geom name="goal" type="cylinder" pos="{goal[0]} {goal[1]} 0.001" size="0.02 0.001"
          material="goal" contype="0" conaffinity="0"/>
    {bounds}
    {walls_xml}
    <body name="agent" pos="0 0 0.05">
      <joint name="x" type="slide" axis="1 0 0" range="-{h} {h}" limited="true" damping="0.01"/>
      <joint name="y" type="slide" axis="0 1 0" range="-{h} {h}" limited="true" damping="0.01"/>
      <geom name="agent" type="cylinder" size="{agent_radius} 0.04" mass="0.402" material="agent"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="0.05"/>
    <motor name="fy" joint="y" gear="0.05"/>
  </actuator>
</mujoco>
"""


class MazePhysics(dm_mujoco.Physics):
    """Physics of the maze, with accessors for the agent's position."""

    def position(self) -> np.ndarray:
        """The agent's (x, y)."""
        return self.data.qpos[:2].copy()

    def set_position(self, xy: np.ndarray) -> None:
        """Places the agent at ``xy`` at rest."""
        with self.reset_context():
            self.data.qpos[:2] = xy
            self.data.qvel[:] = 0.0

    def deepest_penetration(self) -> float:
        """How deep (m) the agent is inside a wall or an arena bound (0 when it is not)."""
        agent = self.model.name2id("agent", "geom")
        depth = 0.0
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.geom1 == agent or c.geom2 == agent:
                depth = max(depth, -float(c.dist))
        return depth

    def touches_wall(self) -> bool:
        """Whether the agent is in contact with a wall or the arena bounds."""
        return self.deepest_penetration() > 0.0


class MazeTask(base.Task):
    """The maze task: start sampling, quasi-static stepping and the true reward.

    Args:
        f_max: actions are clipped to ``[-f_max, f_max]``.
        start_region: ``(x_low, x_high, y_low, y_high)`` of the uniform start.
        goal: the goal position (the reward's; it does not change the dynamics).
        random: a seed or :class:`numpy.random.RandomState`.
        gates: the walls' pass points of the reward (:func:`maze_gates`; default: the paper's).
        physics_version: 2 (the default) recomputes the contacts after zeroing the velocities and first
            settles the agent out of any wall it sank into; 1 (earlier results) did neither, so a
            contact's stale velocity kicked the agent away, up to 0.4 m in one step.
    """

    def __init__(
        self,
        f_max: float = 2.0,
        start_region: tuple[float, float, float, float] = PAPER_START,
        goal: tuple[float, float] = MAZE_GOAL,
        random: int | np.random.RandomState | None = None,
        gates: Sequence[tuple[float, float]] = MAZE_GATES,
        physics_version: int = 2,
    ) -> None:
        _check_physics_version(physics_version)
        self.physics_version = physics_version
        self.f_max = float(f_max)
        self.start_region = start_region
        self.goal = goal
        self.gates = tuple(tuple(float(v) for v in g) for g in gates)
        self._reset_to: np.ndarray | None = None
        super().__init__(random=random)

    def reset_to(self, xy: np.ndarray | None) -> None:
        """Makes the next episode start at ``xy`` (once) instead of a random start."""
        self._reset_to = None if xy is None else np.asarray(xy, dtype=np.float64)

    def initialize_episode(self, physics: MazePhysics) -> None:
        if self._reset_to is not None:
            physics.set_position(self._reset_to)
            self._reset_to = None
            return
        x0, x1, y0, y1 = self.start_region
        for _ in range(1000):
            xy = np.array([self.random.uniform(x0, x1), self.random.uniform(y0, y1)])
            physics.set_position(xy)
            if not physics.touches_wall():
                return
        raise RuntimeError(f"no start position off the walls in start_region={self.start_region}")

    def before_step(self, action: np.ndarray, physics: MazePhysics) -> None:
        physics.data.qvel[:] = 0.0
        if self.physics_version >= 2:
            # dm_control's step starts with mj_step2 on the fields mj_step1 computed at the end of the
            # previous step, when the agent still moved: a contact's reference acceleration from that
            # velocity would push the agent out at up to 0.25 m/s. Recompute them at rest, and first
            # let the contacts push the agent out of a wall it sank into, with no force and no speed kept.
            physics.set_control(np.zeros(2))
            physics.forward()
            for _ in range(SETTLE_SUBSTEPS):
                if physics.deepest_penetration() <= SETTLE_DEPTH:
                    break
                physics.step()
                physics.data.qvel[:] = 0.0
                physics.forward()
        # no forward() after this: mj_step2 computes the actuation, and everything after it, itself
        # (bit for bit the same states as with one, over 1,200 bang-bang and random steps)
        physics.set_control(np.clip(action, -self.f_max, self.f_max))

    def after_step(self, physics: MazePhysics) -> None:
        physics.data.qvel[:] = 0.0

    def get_observation(self, physics: MazePhysics) -> dict[str, np.ndarray]:
        return {"position": physics.position()}

    def get_reward(self, physics: MazePhysics) -> float:
        x, y = physics.position()
        return -maze_path_cost_xy(x, y, self.gates, self.goal)


def make_dm_env(
    f_max: float = 2.0,
    stepping: Literal["faithful", "coarse"] = "faithful",
    walls: Sequence[tuple[float, float, float]] = PAPER_WALLS,
    start_region: tuple[float, float, float, float] = PAPER_START,
    goal: tuple[float, float] = MAZE_GOAL,
    agent_radius: float = AGENT_RADIUS,
    horizon: int = 30,
    seed: int | None = None,
    physics_version: int = 2,
) -> control.Environment:
    """Builds the maze as a :class:`dm_control.rl.control.Environment` (``physics_version``: :class:`MazeTask`).

    Examples:
        >>> env = make_dm_env(seed=0, stepping="coarse")
        >>> ts = env.reset()
        >>> ts.observation["position"].shape
        (2,)
    """
    n_sub, dt = STEPPING[stepping]
    _check_physics_version(physics_version)
    physics = MazePhysics.from_xml_string(maze_mjcf(walls, agent_radius, dt, goal, physics_version))
    task = MazeTask(f_max=f_max, start_region=start_region, goal=goal, random=seed, gates=maze_gates(walls),
                    physics_version=physics_version)
    # The episode's end is handled by MazeEnv (truncation at ``horizon``); dm_control's
    # own time limit would silently reset the physics when a rollout steps past it.
    del horizon
    return control.Environment(physics, task, time_limit=float("inf"), n_sub_steps=n_sub)


def _check_physics_version(version: object) -> None:
    if isinstance(version, bool) or version not in PHYSICS_VERSIONS:
        raise ValueError(f"physics_version must be one of {PHYSICS_VERSIONS}, got {version!r}")


def _check_interval(name: str, lo: float, hi: float, bound: float = ARENA_HALF) -> None:
    if not (-bound <= lo < hi <= bound):
        raise ValueError(f"{name} must satisfy -{bound} <= low < high <= {bound}, got ({lo}, {hi})")


class MazeEnv(DMControlTimeLimitEnv):
    """Maze-LowDim / Maze-Image as a TorchRL environment.

    The observation is the agent's position ``[2]`` (``from_pixels=False``) or a
    ``[1, size, size]`` uint8 grayscale top-down frame (``from_pixels=True``),
    in which case the true position is also written under ``keys.STATE`` for
    evaluation. ``("next", "reward")`` is the hidden ground-truth reward of the
    next position: the negated :func:`~moprl.envs.ground_truth.maze_path_cost` of
    the walls' gates (:func:`maze_gates`) and the goal, which for the paper's walls
    and goal is :func:`~moprl.envs.ground_truth.maze_reward`. Episodes
    last ``horizon`` steps and end with ``truncated``; there is no early
    termination.

    The frame's rows run from y = +0.3 (top row) to y = -0.3 (bottom row) and
    its columns from x = -0.3 to x = +0.3. (The authors' images were flipped
    vertically by mujoco_py's buffer order; ours are not.)

    Args:
        f_max: the action bound; actions are clipped to ``[-f_max, f_max]``.
        stepping: ``"faithful"`` (500 MuJoCo steps of 2 ms per env step, as the
            paper) or ``"coarse"`` (100 steps of 10 ms: 4.7x faster, within
            1.5 cm of faithful, mostly at wall contacts).
        from_pixels: observe frames instead of positions.
        image_size: the frame's side in pixels.
        walls: one ``(x, opening_low, opening_high)`` per interior wall; the
            default is the paper's layout.
        start_region: ``(x_low, x_high, y_low, y_high)``; starts touching a wall
            are resampled.
        goal: the goal (the reward's, the success rule's and the marker's; not the dynamics').
        agent_radius: the cylinder's radius.
        horizon: the episode length.
        physics_version: 2 (the default), contacts that neither bounce nor kick the agent after a
            step pressed against a wall; 1, the physics of results made before 2026-12-23, which
            could throw the agent up to 0.4 m in one step out of a corner (:class:`MazeTask`).
        seed: the seed of the start distribution.
        obs_key: where the observation goes.
        state_key: where the true position goes when ``from_pixels=True``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> env = MazeEnv(seed=0, stepping="coarse")
        >>> td = env.reset(TensorDict({"observation": torch.tensor([0.0, 0.1])}, []))
        >>> td["observation"]
        tensor([0.0000, 0.1000])
        >>> td = env.rand_step(td)
        >>> bool(env.action_spec.is_in(td["action"]))
        True
    """

    def __init__(
        self,
        f_max: float = 2.0,
        stepping: Literal["faithful", "coarse"] = "faithful",
        from_pixels: bool = False,
        image_size: int = 64,
        walls: Sequence[tuple[float, float, float]] = PAPER_WALLS,
        start_region: tuple[float, float, float, float] = PAPER_START,
        goal: tuple[float, float] = MAZE_GOAL,
        agent_radius: float = AGENT_RADIUS,
        horizon: int = 30,
        physics_version: int = 2,
        seed: int | None = None,
        obs_key: str = keys.OBS,
        state_key: str = keys.STATE,
    ) -> None:
        if not (isinstance(f_max, (int, float)) and np.isfinite(f_max) and f_max > 0):
            raise ValueError(f"f_max must be a positive finite number, got {f_max!r}")
        if stepping not in STEPPING:
            raise ValueError(f"stepping must be one of {sorted(STEPPING)}, got {stepping!r}")
        if not isinstance(from_pixels, bool):
            raise ValueError(f"from_pixels must be a bool, got {from_pixels!r}")
        if not (isinstance(image_size, int) and 8 <= image_size <= 256):
            raise ValueError(f"image_size must be an int in [8, 256], got {image_size!r}")
        if not (isinstance(horizon, int) and horizon > 0):
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        _check_physics_version(physics_version)
        if not (0 < agent_radius < 0.1):
            raise ValueError(f"agent_radius must be in (0, 0.1), got {agent_radius!r}")
        walls = tuple(tuple(float(v) for v in w) for w in walls)
        for i, w in enumerate(walls):
            if len(w) != 3:
                raise ValueError(f"walls[{i}] must be (x, opening_low, opening_high), got {w}")
            if not -ARENA_HALF < w[0] < ARENA_HALF:
                raise ValueError(f"walls[{i}] x must lie inside the arena (-0.3, 0.3), got {w[0]}")
            _check_interval(f"walls[{i}] opening", w[1], w[2])
        maze_gates(walls)  # two walls at one x have no rooms between them
        if len(start_region) != 4:
            raise ValueError(f"start_region must be (x_low, x_high, y_low, y_high), got {start_region}")
        _check_interval("start_region x", start_region[0], start_region[1])
        _check_interval("start_region y", start_region[2], start_region[3])
        if len(goal) != 2 or not all(-ARENA_HALF <= g <= ARENA_HALF for g in goal):
            raise ValueError(f"goal must be (x, y) inside the arena [-0.3, 0.3]^2, got {goal}")
        super().__init__(batch_size=torch.Size([]))
        self.f_max = float(f_max)
        self.stepping = stepping
        self.from_pixels = from_pixels
        self.image_size = image_size
        self.horizon = horizon
        self.physics_version = physics_version
        self.goal = tuple(float(g) for g in goal)
        self.obs_key = obs_key
        self.state_key = state_key
        self._dm_env = make_dm_env(
            f_max, stepping, walls, start_region, self.goal, agent_radius, horizon, seed, physics_version
        )
        self._camera = None
        self._make_specs()

    # ----------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        h = ARENA_HALF
        pos_spec = Bounded(-h, h, shape=(2,), dtype=torch.float32)
        obs = {}
        if self.from_pixels:
            obs[self.obs_key] = Bounded(
                0, 255, shape=(1, self.image_size, self.image_size), dtype=torch.uint8
            )
            obs[self.state_key] = pos_spec
        else:
            obs[self.obs_key] = pos_spec
        self.observation_spec = Composite(obs)
        self.action_spec = Bounded(-self.f_max, self.f_max, shape=(2,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.full_done_spec = time_limit_done_spec()

    # ------------------------------------------------------------- internals
    physics: MazePhysics  # the underlying physics (DMControlTimeLimitEnv.physics)

    def render_frame(self) -> np.ndarray:
        """Renders the current top-down grayscale frame ``[size, size]`` (uint8)."""
        if self._camera is None:
            self._camera = dm_mujoco.Camera(
                self.physics, height=self.image_size, width=self.image_size, camera_id="top"
            )
        rgb = self._camera.render(render_flag_overrides={"shadow": False, "skybox": False})
        gray = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        return np.clip(gray + 0.5, 0, 255).astype(np.uint8)

    def _observe(self, ts: object = None) -> TensorDict:
        pos = torch.as_tensor(self.physics.position(), dtype=torch.float32)
        out = {}
        if self.from_pixels:
            out[self.obs_key] = torch.from_numpy(self.render_frame()).unsqueeze(0)
            out[self.state_key] = pos
        else:
            out[self.obs_key] = pos
        return TensorDict(out, batch_size=[])

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        start = None
        if tensordict is not None:
            key = self.state_key if self.from_pixels else self.obs_key
            if key in tensordict.keys():
                start = tensordict.get(key)
                if start.shape != (2,) or not torch.isfinite(start).all():
                    raise ValueError(f"reset state under {key!r} must be a finite [2] tensor, got {start}")
                start = start.detach().cpu().double().numpy()
        self._dm_env.task.reset_to(start)
        return self._reset_output(self._dm_env.reset())

    # ----------------------------------------------------------- utilities
    def success(self, final_positions: torch.Tensor) -> torch.Tensor:
        """The success rule applied to final positions ``[..., 2]``."""
        return maze_success(final_positions, self.goal, MAZE_SUCCESS_DIST)
