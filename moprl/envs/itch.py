"""Itch scratching: a simplified MuJoCo version of Assistive Gym's ScratchItch, as a dm_control task.

A scratcher tip (a small sphere on three slide joints, driven by position
servos) moves above a fixed capsule forearm. An *itch* is a spot on the arm's
surface, drawn at each reset along the arm (±``itch_along`` m from its centre)
and around it (±``itch_around`` degrees from the top). Touch sensors sit at
the itch zone (a sphere of radius :data:`ITCH_RADIUS` around the itch, on the
arm) and at the tip. The agent must bring the tip onto the itch and press
gently: the ground truth (:func:`moprl.envs.ground_truth.itch_reward`) pays a
bonus for contact within 2.5 cm of the itch with a force below 10 N.

The structure mirrors :mod:`moprl.envs.maze`: :class:`ItchPhysics`
(a :class:`dm_control.mujoco.Physics` from :func:`itch_mjcf`), :class:`ItchTask`
(a :class:`dm_control.suite.base.Task`), :func:`make_itch_dm_env`, and the thin
TorchRL env :class:`ItchScratchEnv`.

The observation is the paper's reduced state ``[4]``: the tip's position
minus the itch's (3, metres, world frame) and the contact force at the itch
(1, newtons, the itch touch sensor). An action ``a ∈ [-1, 1]^3`` sets the servo
targets to the tip's current position plus ``step_size * a`` (3 cm by default).

Examples:
    >>> from moprl.envs import ItchScratchEnv
    >>> env = ItchScratchEnv(seed=0, horizon=5)
    >>> td = env.rollout(5)
    >>> td["observation"].shape, td["next", "reward"].shape
    (torch.Size([5, 4]), torch.Size([5, 1]))
"""

from __future__ import annotations

import math
import os

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded

from moprl import keys
from moprl.envs.dm_base import DMControlTimeLimitEnv
from moprl.envs.ground_truth import ITCH_RADIUS, itch_reward
from moprl.envs.specs import time_limit_done_spec

os.environ.setdefault("MUJOCO_GL", "egl")

from dm_control import mujoco as dm_mujoco  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import base  # noqa: E402

__all__ = ["ItchPhysics", "ItchScratchEnv", "ItchTask", "itch_mjcf", "make_itch_dm_env"]

#: The forearm capsule (Assistive Gym's forearm): cylinder length and radius, metres.
ARM_LENGTH = 0.257
ARM_RADIUS = 0.033
#: The scratcher tip's sphere radius.
TIP_RADIUS = 0.01
#: The tip's workspace, per axis, relative to the arm's centre (the arm lies along x).
WORKSPACE: tuple[tuple[float, float], ...] = ((-0.25, 0.25), (-0.2, 0.2), (-0.12, 0.35))
#: Servo-target displacement per unit action (m): the tip moves about 3 cm per step.
STEP_SIZE = 0.03
#: Position-servo stiffness (N/m) and the joint damping that makes it critically damped.
SERVO_KP = 400.0
TIP_MASS = 0.05
SERVO_DAMPING = 2.0 * math.sqrt(SERVO_KP * TIP_MASS)


def itch_mjcf(timestep: float = 0.002, kp: float = SERVO_KP) -> str:
    """The MJCF of the itch-scratching scene.

    The arm is a fixed capsule along x at the origin. The itch zone is a site
    ``itch`` on the arm body (moved at reset) with a touch sensor; the tip is
    a sphere on slide joints ``tx``, ``ty``, ``tz`` (gravity compensated),
    driven by position actuators, with its own touch sensor.

    Args:
        timestep: the MuJoCo timestep.
        kp: the servo stiffness (N/m); the joint damping is set for critical damping.

    Returns:
        The MJCF document as a string.

    Examples:
        >>> 'name="itch"' in itch_mjcf()
        True
    """
    half = ARM_LENGTH / 2
    damping = 2.0 * math.sqrt(kp * TIP_MASS)
    joints = "\n      ".join(
        f'<joint name="t{ax}" type="slide" axis="{vec}" range="{lo} {hi}" limited="true" '
        f'damping="{damping:.4f}"/>'
        for ax, vec, (lo, hi) in zip("xyz", ("1 0 0", "0 1 0", "0 0 1"), WORKSPACE, strict=True)
    )
    actuators = "\n    ".join(
        f'<position name="servo_{ax}" joint="t{ax}" kp="{kp}" ctrlrange="{lo} {hi}" ctrllimited="true"/>'
        for ax, (lo, hi) in zip("xyz", WORKSPACE, strict=True)
    )
    return f"""
<mujoco model="moprl_itch">
  <option timestep="{timestep}" gravity="0 0 -9.81" integrator="implicitfast"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="320" offheight="240"/>
  </visual>
  <asset>
    <material name="skin" rgba="0.85 0.7 0.6 1"/>
    <material name="itch" rgba="0.9 0.1 0.1 0.5"/>
    <material name="tip" rgba="0.2 0.3 0.9 1"/>
  </asset>
  <worldbody>
    <light pos="0 0 1" dir="0 0 -1"/>
    <camera name="side" mode="fixed" pos="0 -0.7 0.25" xyaxes="1 0 0 0 0.3 1"/>
    <body name="arm" pos="0 0 0">
      <geom name="arm" type="capsule" fromto="-{half} 0 0 {half} 0 0" size="{ARM_RADIUS}" material="skin"/>
      <site name="itch" type="sphere" pos="0 0 {ARM_RADIUS}" size="{ITCH_RADIUS}" material="itch"/>
    </body>
    <body name="tip" pos="0 0 0" gravcomp="1">
      {joints}
      <geom name="tip" type="sphere" size="{TIP_RADIUS}" mass="{TIP_MASS}" material="tip"/>
      <site name="tip_touch" type="sphere" size="{TIP_RADIUS * 1.3}" rgba="0 0 0 0"/>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
  <sensor>
    <touch name="itch_touch" site="itch"/>
    <touch name="tip_touch" site="tip_touch"/>
  </sensor>
</mujoco>
"""


class ItchPhysics(dm_mujoco.Physics):
    """Physics of the itch scene, with accessors for the tip, the itch and the touch sensors."""

    def tip_position(self) -> np.ndarray:
        """The tip's centre (world frame)."""
        return self.data.qpos[:3].copy()

    def itch_position(self) -> np.ndarray:
        """The itch's centre on the arm's surface (world frame)."""
        return self.model.site_pos[self.model.name2id("itch", "site")].copy()

    def itch_force(self) -> float:
        """The normal contact force summed over the itch zone (N)."""
        return float(self.named.data.sensordata["itch_touch"][0])

    def tip_force(self) -> float:
        """The normal contact force on the tip (N)."""
        return float(self.named.data.sensordata["tip_touch"][0])

    def place(self, itch: np.ndarray, tip: np.ndarray) -> None:
        """Moves the itch site to ``itch`` and the tip to ``tip`` at rest, servo targets on the tip."""
        with self.reset_context():
            self.model.site_pos[self.model.name2id("itch", "site")] = itch
            self.data.qpos[:3] = tip
            self.data.qvel[:] = 0.0
            self.data.ctrl[:] = tip


class ItchTask(base.Task):
    """The itch task: itch and tip sampling, relative servo targets and the true reward.

    Args:
        step_size: servo-target displacement per unit action (m).
        itch_along: half-range of the itch position along the arm (m).
        itch_around: half-range of the itch angle around the arm from the top (degrees).
        start_height: ``(low, high)`` of the tip's start height above the itch (m).
        random: a seed or :class:`numpy.random.RandomState`.
    """

    def __init__(
        self,
        step_size: float = STEP_SIZE,
        itch_along: float = 0.1,
        itch_around: float = 60.0,
        start_height: tuple[float, float] = (0.1, 0.2),
        random: int | np.random.RandomState | None = None,
    ) -> None:
        self.step_size = float(step_size)
        self.itch_along = float(itch_along)
        self.itch_around = float(itch_around)
        self.start_height = (float(start_height[0]), float(start_height[1]))
        self._last_action = np.zeros(3)
        super().__init__(random=random)

    def initialize_episode(self, physics: ItchPhysics) -> None:
        u = self.random.uniform(-self.itch_along, self.itch_along)
        theta = math.radians(self.random.uniform(-self.itch_around, self.itch_around))
        itch = np.array([u, ARM_RADIUS * math.sin(theta), ARM_RADIUS * math.cos(theta)])
        height = self.random.uniform(*self.start_height)
        physics.place(itch, itch + np.array([0.0, 0.0, height]))
        self._last_action = np.zeros(3)

    def before_step(self, action: np.ndarray, physics: ItchPhysics) -> None:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._last_action = a
        physics.set_control(physics.tip_position() + self.step_size * a)

    def get_observation(self, physics: ItchPhysics) -> dict[str, np.ndarray]:
        d = physics.tip_position() - physics.itch_position()
        return {"state": np.concatenate([d, [physics.itch_force()]])}

    def get_reward(self, physics: ItchPhysics) -> float:
        state = torch.as_tensor(self.get_observation(physics)["state"])
        return float(itch_reward(state, torch.as_tensor(self._last_action)))


def make_itch_dm_env(
    step_size: float = STEP_SIZE,
    itch_along: float = 0.1,
    itch_around: float = 60.0,
    start_height: tuple[float, float] = (0.1, 0.2),
    substeps: int = 25,
    timestep: float = 0.002,
    seed: int | None = None,
) -> control.Environment:
    """Builds the itch task as a :class:`dm_control.rl.control.Environment`.

    Examples:
        >>> env = make_itch_dm_env(seed=0)
        >>> env.reset().observation["state"].shape
        (4,)
    """
    physics = ItchPhysics.from_xml_string(itch_mjcf(timestep))
    task = ItchTask(step_size, itch_along, itch_around, start_height, random=seed)
    # the horizon is ItchScratchEnv's (truncation), as for the maze
    return control.Environment(physics, task, time_limit=float("inf"), n_sub_steps=substeps)


def _check_pos(name: str, value, maximum: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value <= maximum):
        raise ValueError(f"{name} must be a number in (0, {maximum}], got {value!r}")
    return float(value)


class ItchScratchEnv(DMControlTimeLimitEnv):
    """The itch-scratching task as a TorchRL environment.

    ``observation`` ``[4]`` is ``(tip − itch, itch contact force)``; ``action``
    ``[3]`` in ``[-1, 1]`` moves the servo targets; ``("next", "reward")`` is
    the hidden ground truth :func:`~moprl.envs.ground_truth.itch_reward` of the
    next observation and the action (the candidate-item convention: the
    reward of step ``t`` is ``r(OBS[t+1], ACTION[t])``). Episodes last
    ``horizon`` steps and end with ``truncated``; there is no early
    termination. The tip's own touch force is written under ``tip_force_key``
    for diagnostics (not part of the state).

    Args:
        horizon: the episode length (the authors': 200).
        step_size: servo-target displacement per unit action, in (0, 0.1] m.
        itch_along: half-range of the itch along the arm, in (0, ARM_LENGTH / 2] m.
        itch_around: half-range of the itch angle around the arm, in (0, 90] degrees.
        start_height: ``(low, high)`` of the tip's start above the itch, ``0 < low <= high <= 0.3``.
        substeps: MuJoCo steps per env step.
        timestep: the MuJoCo timestep, in (0, 0.01] s.
        seed: the seed of the itch and start draws.
        obs_key: where the observation goes.
        tip_force_key: where the tip's touch force goes (``None``: not written).

    Examples:
        >>> import torch
        >>> env = ItchScratchEnv(seed=0)
        >>> td = env.reset()
        >>> bool(0.1 <= td["observation"][2] <= 0.2), float(td["observation"][3])
        (True, 0.0)
        >>> td = env.step(td.set("action", torch.tensor([0.0, 0.0, -1.0])))
        >>> round(float(td["next", "observation"][2] - td["observation"][2]), 2)
        -0.03
    """

    def __init__(
        self,
        horizon: int = 200,
        step_size: float = STEP_SIZE,
        itch_along: float = 0.1,
        itch_around: float = 60.0,
        start_height: tuple[float, float] = (0.1, 0.2),
        substeps: int = 25,
        timestep: float = 0.002,
        seed: int | None = None,
        obs_key: str = keys.OBS,
        tip_force_key: str | None = keys.TIP_FORCE,
    ) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a positive int, got {substeps!r}")
        step_size = _check_pos("step_size", step_size, 0.1)
        itch_along = _check_pos("itch_along", itch_along, ARM_LENGTH / 2)
        itch_around = _check_pos("itch_around", itch_around, 90.0)
        timestep = _check_pos("timestep", timestep, 0.01)
        try:
            lo, hi = (float(v) for v in start_height)
        except (TypeError, ValueError):
            raise ValueError(f"start_height must be (low, high), got {start_height!r}") from None
        if not 0 < lo <= hi <= 0.3:
            raise ValueError(f"start_height must satisfy 0 < low <= high <= 0.3, got {start_height!r}")
        super().__init__(batch_size=torch.Size([]))
        self.horizon = horizon
        self.obs_key = obs_key
        self.tip_force_key = tip_force_key
        self._dm_env = make_itch_dm_env(step_size, itch_along, itch_around, (lo, hi), substeps, timestep, seed)
        self._steps = 0
        self._camera = None
        obs = {obs_key: Unbounded(shape=(4,), dtype=torch.float32)}
        if tip_force_key is not None:
            obs[tip_force_key] = Unbounded(shape=(1,), dtype=torch.float32)
        self.observation_spec = Composite(obs)
        self.action_spec = Bounded(-1.0, 1.0, shape=(3,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.full_done_spec = time_limit_done_spec()

    physics: ItchPhysics  # the underlying physics (DMControlTimeLimitEnv.physics)

    def render_frame(self, height: int = 240, width: int = 320) -> np.ndarray:
        """An RGB frame ``[height, width, 3]`` (uint8) from the side camera."""
        if self._camera is None or (self._camera.height, self._camera.width) != (height, width):
            self._camera = dm_mujoco.Camera(self.physics, height=height, width=width, camera_id="side")
        return self._camera.render()

    def _observe(self, ts) -> TensorDict:
        out = {self.obs_key: torch.as_tensor(ts.observation["state"], dtype=torch.float32)}
        if self.tip_force_key is not None:
            out[self.tip_force_key] = torch.tensor([self.physics.tip_force()], dtype=torch.float32)
        return TensorDict(out, batch_size=[])

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        return self._reset_output(self._dm_env.reset())


class ItchReachController(torch.nn.Module):
    """A reference proportional controller: drive the tip onto the itch and press lightly.

    ``action = clip(gain * (target - d) / step_size, ±1)`` with ``target = (0, 0, press)``
    relative to the itch; a slightly negative ``press`` puts the servo target
    just inside the skin, which holds a gentle contact force. It reads the
    true state, so it is a reference, not a learning component.

    Args:
        gain: the proportional gain (1 reaches the target in one step when close).
        step_size: the env's ``step_size``.
        press: the target height of the tip centre relative to the itch (m).
        obs_key: the state key.
        action_key: where the action is written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> ctrl = ItchReachController()
        >>> ctrl(TensorDict({"observation": torch.tensor([0.0, 0.0, 0.15, 0.0])}, []))["action"]
        tensor([ 0.,  0., -1.])
    """

    def __init__(
        self,
        gain: float = 1.0,
        step_size: float = STEP_SIZE,
        press: float = 0.0,
        obs_key: str = keys.OBS,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__()
        self.gain = _check_pos("gain", gain, 100.0)
        self.step_size = _check_pos("step_size", step_size, 0.1)
        self.press = float(press)
        self.obs_key, self.action_key = obs_key, action_key

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        d = tensordict.get(self.obs_key)[..., :3]
        target = torch.zeros_like(d)
        target[..., 2] = self.press
        a = (self.gain * (target - d) / self.step_size).clamp(-1.0, 1.0)
        tensordict.set(self.action_key, a)
        return tensordict
