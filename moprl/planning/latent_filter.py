"""Acting from frames: filter the real env's frames into the video model's latent, then plan from it.

In the real Maze-Image env the agent sees a frame ``[1, S, S]`` per step, and
:class:`~moprl.planning.CEMPlanner` plans in a
:class:`~moprl.envs.latent_model_env.LatentModelEnv` from a latent under
:data:`moprl.keys.LATENT` (the planner's start state is read from its env's
``obs_key``). :class:`LatentFilter` is the state estimator between the two: a
TensorDict module that, at each real step, reads the frame, the previous
posterior latent and the previous action and writes the new posterior latent,
exactly what :meth:`~moprl.models.latent.LatentVideoModel.observe` computes
for the whole episode at once. :class:`FilteredPlanner` is the policy
``TensorDictSequential(filter, planner)`` with the planner's recording API, so
that a :class:`~moprl.collectors.PlanningCollector` can record candidates in it.

The filter's recurrent state is carried in the tensordict the way TorchRL's
recurrent modules carry theirs (:class:`~torchrl.modules.LSTMModule`, Dreamer's
policy):

* ``state_key`` (:data:`moprl.keys.FILTER_LATENT`) at the root holds the
  posterior of the *previous* frame; the filter writes this frame's under
  ``("next", state_key)``, and a ``TensorDictPrimer``
  (:meth:`LatentFilter.make_tensordict_primer`) declares it in the env's specs,
  zeroes it at reset and moves it to the root at each step;
* the previous action is the env's own ``action_key`` at the root: TorchRL's
  ``step_mdp`` keeps the action in the root tensordict, so before the policy
  writes a new one it holds the action that led to this frame (as Dreamer's
  policy reads it);
* ``is_init_key`` (TorchRL's :class:`~torchrl.envs.transforms.InitTracker`)
  marks an episode's first frame: there the filter ignores the carried state
  and starts from a zero belief, as ``observe`` does for frame 0.

:meth:`LatentFilter.make_env_transforms` returns both transforms.

Examples:
    >>> import torch
    >>> from torchrl.envs import TransformedEnv
    >>> from moprl import keys
    >>> from moprl.domains import make_domain
    >>> from moprl.models.latent import LatentVideoModel
    >>> maze = make_domain("maze_image", stepping="coarse", image_size=16, horizon=4)
    >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
    >>> filt = LatentFilter(model)
    >>> env = TransformedEnv(maze.make_env(seed=0), filt.make_env_transforms())
    >>> td = env.rollout(4, lambda td: env.rand_action(filt(td)))  # random actions, the filter follows
    >>> td[keys.LATENT].shape
    torch.Size([4, 12])
    >>> batch = model.observe(td[keys.OBS][None], td[keys.ACTION][None])[0]  # the episode at once
    >>> torch.allclose(td[keys.LATENT], batch, atol=1e-5)
    True
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import Unbounded
from torchrl.envs.transforms import Compose, InitTracker, TensorDictPrimer

from moprl import keys
from moprl.models.latent import LatentVideoModel, _to_float, decode_candidates

__all__ = ["FilteredPlanner", "LatentFilter"]


class LatentFilter(TensorDictModuleBase):
    """The video model's posterior, one real step at a time: frames in, latents out.

    At a step with frame ``x_t``, previous posterior ``z_{t-1}`` (under
    ``state_key``) and previous action ``a_{t-1}`` (under ``action_key``):

    * first frame of an episode (``is_init`` True): belief ``h_t = 0``;
    * otherwise ``h_t`` is the prior's GRU step from ``(z_{t-1}, a_{t-1})``;
    * the state ``s_t`` is the posterior's mean given ``h_t`` and the frame's
      embedding (a sample with ``sample=True``);

    and ``z_t = [h_t | s_t]`` is written under ``latent_key`` (what the planner
    reads) and ``("next", state_key)`` (carried to the next step). With
    ``sample=False`` the latents equal ``model.observe(frames, actions)`` on the
    episode's frames and actions (up to float rounding).

    Inputs may have any batch shape ``[*B]`` (frames ``[*B, 1, S, S]`` uint8);
    ``is_init`` may differ across the batch. Without ``state_key`` and
    ``is_init_key`` in the input every frame is taken as an episode start;
    with the state but no ``is_init`` the filter refuses (add an
    :class:`~torchrl.envs.transforms.InitTracker`).

    Args:
        model: the :class:`~moprl.models.latent.LatentVideoModel`.
        sample: sample the posterior state from ``generator`` (default: its mean).
        generator: draws the posterior noise when ``sample``.
        obs_key: the real env's frame key.
        action_key: the action key (read at the root: the previous action).
        latent_key: where the posterior latent goes (the planner's start state).
        state_key: the carried posterior of the previous frame.
        is_init_key: the episode-start marker.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.models.latent import LatentVideoModel
        >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
        >>> filt = LatentFilter(model)
        >>> frames = torch.zeros(3, 1, 16, 16, dtype=torch.uint8)
        >>> td = filt(TensorDict({keys.OBS: frames}, [3]))  # no state: an episode start
        >>> td[keys.LATENT].shape, td["next", keys.FILTER_LATENT].shape
        (torch.Size([3, 12]), torch.Size([3, 12]))
        >>> torch.allclose(td[keys.LATENT], model.observe(frames[:, None])[:, 0])
        True
    """

    def __init__(
        self,
        model: LatentVideoModel,
        *,
        sample: bool = False,
        generator: torch.Generator | None = None,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        latent_key: NestedKey = keys.LATENT,
        state_key: NestedKey = keys.FILTER_LATENT,
        is_init_key: NestedKey = keys.IS_INIT,
    ) -> None:
        super().__init__()
        for attr in ("encoder", "posterior", "step", "split", "latent_dim", "frame_size", "action_dim"):
            if not hasattr(model, attr):
                raise TypeError(f"model must be a LatentVideoModel (it has no {attr!r}), got {type(model).__name__}")
        if latent_key == state_key:
            raise ValueError(f"latent_key and state_key must differ, both are {latent_key!r}")
        self.model = model
        self.sample = bool(sample)
        self.generator = generator
        self.obs_key = obs_key
        self.action_key = action_key
        self.latent_key = latent_key
        self.state_key = state_key
        self.next_state_key = (keys.NEXT, *((state_key,) if isinstance(state_key, str) else state_key))
        self.is_init_key = is_init_key
        self.in_keys = [obs_key, action_key, state_key, is_init_key]
        self.out_keys = [latent_key, self.next_state_key]

    # ------------------------------------------------------------------ env side
    def make_tensordict_primer(self) -> TensorDictPrimer:
        """A ``TensorDictPrimer`` declaring the carried latent ``[D]`` in an env's specs (zeros at reset)."""
        return TensorDictPrimer({self.state_key: Unbounded((self.model.latent_dim,))}, expand_specs=True)

    def make_env_transforms(self) -> Compose:
        """``Compose(InitTracker(), primer)``: what a real env needs for the filter (append to a ``TransformedEnv``)."""
        return Compose(InitTracker(init_key=self.is_init_key), self.make_tensordict_primer())

    # ------------------------------------------------------------------ the filter
    @torch.no_grad()
    def filter_step(
        self, frames: torch.Tensor, prev_latent: torch.Tensor, prev_action: torch.Tensor, is_init: torch.Tensor
    ) -> torch.Tensor:
        """One filtering step on plain tensors: the posterior latents ``[N, D]``.

        Args:
            frames: uint8 ``[N, 1, S, S]``.
            prev_latent: the previous posteriors ``[N, D]`` (ignored where ``is_init``).
            prev_action: the actions that led to ``frames``, ``[N, A]`` (ignored where ``is_init``).
            is_init: bool ``[N]``, True at an episode's first frame.
        """
        model = self.model
        embed = model.encoder(_to_float(frames))
        belief, _ = model.split(model.step(prev_latent.float(), prev_action.float(), sample=False))
        belief = torch.where(is_init[:, None], torch.zeros_like(belief), belief)
        if self.sample:
            noise = torch.randn((frames.shape[0], model.state_dim), generator=self.generator,
                                device=belief.device, dtype=belief.dtype)
        else:
            noise = belief.new_zeros(frames.shape[0], model.state_dim)
        _, _, state = model.posterior(belief, embed, noise=noise)
        return torch.cat([belief, state], -1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``latent_key`` and ``("next", state_key)`` from the frame and the carried state."""
        model = self.model
        s, d, a = model.frame_size, model.latent_dim, model.action_dim
        frames = tensordict.get(self.obs_key, None)
        if frames is None or frames.dtype != torch.uint8 or frames.ndim < 3 or tuple(frames.shape[-3:]) != (1, s, s):
            got = "nothing" if frames is None else f"{frames.dtype} {tuple(frames.shape)}"
            raise ValueError(f"LatentFilter: {self.obs_key!r} must be uint8 frames [*B, 1, {s}, {s}] (the video "
                             f"model's frame size), got {got}")
        lead = frames.shape[:-3]
        if tuple(lead) != tuple(tensordict.batch_size):
            raise ValueError(f"LatentFilter: frames {tuple(frames.shape)} do not match the batch "
                             f"{tuple(tensordict.batch_size)}")
        n = lead.numel()
        prev = tensordict.get(self.state_key, None)
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is None:
            if prev is not None:
                raise KeyError(f"LatentFilter: the input carries {self.state_key!r} but no {self.is_init_key!r}; "
                               f"add torchrl's InitTracker to the env (see make_env_transforms())")
            init = torch.ones(n, dtype=torch.bool, device=frames.device)
        else:
            if is_init.dtype != torch.bool or is_init.numel() != n:
                raise ValueError(f"LatentFilter: {self.is_init_key!r} must be bool [*B] or [*B, 1] with B "
                                 f"{tuple(lead)}, got {is_init.dtype} {tuple(is_init.shape)}")
            init = is_init.reshape(n)
        action = tensordict.get(self.action_key, None)
        if not bool(init.all()):
            missing = [str(k) for k, v in ((self.state_key, prev), (self.action_key, action)) if v is None]
            if missing:
                raise KeyError(f"LatentFilter: a step after an episode start needs the previous {missing} in the "
                               f"input (add make_tensordict_primer() to the env)")
        prev = frames.new_zeros(n, d, dtype=torch.float32) if prev is None else prev.reshape(n, -1)
        action = frames.new_zeros(n, a, dtype=torch.float32) if action is None else action.reshape(n, -1)
        if prev.shape[-1] != d or action.shape[-1] != a:
            raise ValueError(f"LatentFilter: {self.state_key!r} must be [*B, {d}] and {self.action_key!r} "
                             f"[*B, {a}], got {tuple(prev.shape)} and {tuple(action.shape)} (flattened)")
        latent = self.filter_step(frames.reshape(n, 1, s, s), prev, action, init).reshape(*lead, d)
        tensordict.set(self.latent_key, latent)
        tensordict.set(self.next_state_key, latent.clone())
        return tensordict


class FilteredPlanner(TensorDictSequential):
    """``TensorDictSequential(filter, planner)`` with the planner's recording API: a policy acting from frames.

    The filter writes the posterior latent, and the planner (a
    :class:`~moprl.planning.CEMPlanner` over a
    :class:`~moprl.envs.latent_model_env.LatentModelEnv`, whose ``obs_key`` is
    that latent key) plans from it. ``record_next_call``, ``pop_candidates``
    and ``reset_warm_start`` go to the planner, so
    :class:`~moprl.collectors.CandidateRecorder` and
    :class:`~moprl.collectors.PlanningCollector` accept this policy.

    Args:
        latent_filter: the :class:`LatentFilter`.
        planner: the planner.
        frames_key: if given, :meth:`pop_candidates` decodes the kept candidates'
            latents into frames there (:func:`~moprl.models.latent.decode_candidates`:
            only the kept ones, never the population).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from moprl import keys
        >>> from moprl.envs.latent_model_env import LatentModelEnv
        >>> from moprl.models.latent import LatentVideoModel
        >>> from moprl.planning import CEMPlanner
        >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
        >>> reward = TensorDictModule(torch.nn.Linear(12, 1), [keys.LATENT], [keys.REWARD])
        >>> planner = CEMPlanner(LatentModelEnv(model, reward, Bounded(-0.6, 0.6, shape=(2,))), 4, 2, 16, 4)
        >>> policy = FilteredPlanner(LatentFilter(model), planner, frames_key=keys.PIXELS)
        >>> policy.record_next_call(m_keep=2)
        >>> td = policy(TensorDict({keys.OBS: torch.zeros(1, 16, 16, dtype=torch.uint8)}, []))
        >>> td[keys.ACTION].shape, policy.pop_candidates()[keys.PIXELS].shape  # 2 iterations x m_keep 2
        (torch.Size([2]), torch.Size([4, 4, 1, 16, 16]))
    """

    def __init__(self, latent_filter: LatentFilter, planner: TensorDictModuleBase, *,
                 frames_key: NestedKey | None = None) -> None:
        if not isinstance(latent_filter, LatentFilter):
            raise TypeError(f"latent_filter must be a LatentFilter, got {type(latent_filter).__name__}")
        start_key = getattr(planner, "obs_key", None)
        if start_key is not None and start_key != latent_filter.latent_key:
            raise ValueError(f"the planner starts from {start_key!r} but the filter writes {latent_filter.latent_key!r}; "
                             f"plan in a LatentModelEnv with latent_key={latent_filter.latent_key!r}")
        super().__init__(latent_filter, planner)
        self.frames_key = frames_key

    @property
    def latent_filter(self) -> LatentFilter:
        """The filter."""
        return self.module[0]

    @property
    def planner(self) -> TensorDictModuleBase:
        """The planner."""
        return self.module[1]

    @property
    def env(self):
        """The planner's model env (``MoPRL.evaluate`` switches its RND weight off there)."""
        return getattr(self.planner, "env", None)

    @property
    def generator(self) -> torch.Generator | None:
        """The planner's generator (the collectors and the evaluation set it per episode)."""
        return getattr(self.planner, "generator", None)

    @generator.setter
    def generator(self, value: torch.Generator | None) -> None:
        self.planner.generator = value

    @property
    def model_steps(self) -> int:
        """The planner's count of imagined steps."""
        return self.planner.model_steps

    @model_steps.setter
    def model_steps(self, value: int) -> None:
        self.planner.model_steps = value

    def register_collector(self, collector) -> None:
        """A no-op (as :meth:`moprl.planning.CEMPlanner.register_collector`), so the policy stays picklable."""
        return None

    def reset_warm_start(self) -> None:
        """The planner's ``reset_warm_start`` (if it has one)."""
        if hasattr(self.planner, "reset_warm_start"):
            self.planner.reset_warm_start()

    def record_next_call(self, m_keep: int) -> None:
        """Arms the planner's recording for the next call (see :meth:`moprl.planning.CEMPlanner.record_next_call`)."""
        self.planner.record_next_call(m_keep)

    def pop_candidates(self) -> TensorDictBase | None:
        """The planner's recorded candidates (latents under the filter's ``latent_key``), decoded if ``frames_key``."""
        cands = self.planner.pop_candidates()
        if cands is not None and self.frames_key is not None:
            decode_candidates(self.latent_filter.model, cands, latent_key=self.latent_filter.latent_key,
                              frames_key=self.frames_key)
        return cands
