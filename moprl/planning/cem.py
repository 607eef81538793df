"""Cross-entropy-method MPC that keeps the candidates the paper queries on.

:class:`CEMPlanner` subclasses TorchRL's
:class:`~torchrl.modules.planners.CEMPlanner` (and so
:class:`~torchrl.modules.planners.MPCPlannerBase`) and adds what MoP-RL
needs: candidate recording from every CEM iteration, an optional warm start,
a minimum std, momentum, batched planning of many start states, the
``action_key`` honoured everywhere, an explicit generator, a precision
option, and iCEM's sample-saving options (coloured noise, elites kept across
iterations and steps, a decaying population, the best plan seen; see
:mod:`moprl.planning.icem`), each off by default.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.testing import make_toy_model_env
    >>> env = make_toy_model_env(goal=(1.0, 0.0))
    >>> planner = CEMPlanner(env, 5, 3, 32, 4, generator=torch.Generator().manual_seed(0))
    >>> td = planner(TensorDict({keys.OBS: torch.zeros(2)}, []))
    >>> bool(td[keys.ACTION][0] > 0.5)  # pushes towards the goal at x = 1
    True
"""

from __future__ import annotations

import contextlib
from typing import Literal

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.envs import EnvBase
from torchrl.modules.planners import CEMPlanner as _TorchRLCEMPlanner

from moprl import keys
from moprl.planning.icem import (
    check_icem_options,
    check_record_sizes,
    coloured_noise,
    population_schedule,
    round_half_up,
)
from moprl.planning.recording import assemble_items, keep_items
from moprl.planning.rollout import rollout_sequences

__all__ = ["CEMPlanner"]

_DTYPES = ("float32", "bfloat16")


class CEMPlanner(_TorchRLCEMPlanner):
    """CEM model-predictive control with candidate recording.

    Each call plans from every start state in the input batch at once. For
    ``optim_steps`` iterations it samples ``num_candidates`` action sequences
    of length ``planning_horizon`` from ``N(mean, std)``, clips them to the
    action spec's bounds, rolls them out in ``env``, ranks them by their summed
    reward and refits ``mean`` and ``std`` on the ``top_k`` elites:
    ``mean <- momentum * mean + (1 - momentum) * elite_mean`` (the same for
    ``std``), then ``std <- max(std, min_std)``. The action is the first step
    of the final mean (with ``momentum=0``, the final elite mean), as in the
    paper. By default the horizon stays fixed near the end of an episode; with
    ``episode_length`` it stops there (see below).

    **Episode end.** With ``episode_length=T``, each start state's planning
    reward is summed over its remaining steps only: step ``k`` of a plan
    from a state at episode step ``t`` (read from ``step_count_key``, as
    TorchRL's :class:`~torchrl.envs.transforms.StepCounter` writes it)
    counts iff ``t + k < T``. With ``planning_horizon >= T`` this is the
    authors' "whole remaining episode" horizon. The recorded candidates keep
    all ``H`` steps; their ``REWARD_HAT`` and ``MODEL_RETURN`` are the masked
    ones the ranking used. Calls that don't record roll out only up to the
    latest episode end in the batch, so plans near the end cost less.

    If ``env`` has an ``imagine(obs0, actions)`` method (as
    :class:`~moprl.envs.model_env.LearnedModelEnv` does), the whole population
    is rolled out on plain tensors; otherwise through ``env.rollout``, like
    the stock planner (rewards after ``done`` are masked).

    **Recording.** After :meth:`record_next_call`, the next call keeps, from
    each iteration ``i``, ``m_keep`` distinct trajectories per start state,
    sampled without replacement: non-elites in iterations ``0 .. I-2``, elites
    in the last one (``min(m_keep, top_k)`` of them; with
    ``m_keep > num_candidates - top_k`` the earlier iterations keep all their
    non-elites). :meth:`pop_candidates` returns them. Memory is bounded by
    ``m_keep * optim_steps`` items per start state, independent of the
    population.

    **iCEM options** (Pinneri et al., 2020; all off by default, and off
    they leave the plans and the random stream exactly as without them):

    * ``noise_beta > 0`` samples the noise with power spectrum ``1/f**beta``
      along the horizon (:func:`~moprl.planning.icem.coloured_noise`, unit
      variance per step, drawn with the planner's generator).
    * ``keep_elites = f > 0`` adds the best ``max(1, round(f * e))`` elites
      of each iteration (``e`` its elites) to the next iteration's fresh
      samples, and the last iteration's, shifted by one step with a fresh
      last step drawn from the first iteration's distribution, to the first
      iteration of the next call (when the batch shape matches; cleared by
      :meth:`reset_warm_start`). Carried sequences are evaluated again, so a
      stochastic model re-scores them.
    * ``population_decay = d > 1`` draws ``max(round(K / d**i),
      min_population)`` fresh samples in iteration ``i``, with the elites a
      fixed fraction ``top_k / K`` of them (at least 2); see
      :func:`~moprl.planning.icem.population_schedule`.
    * ``return_best`` executes the best sequence evaluated in any iteration
      (by the ranked return) instead of the final mean; as in iCEM, the
      last iteration's population also holds its sampling mean (clipped).

    :attr:`model_steps` counts every sequence evaluated, carried ones included.
    With these options each iteration's recording follows the population it
    ranked (fresh samples plus carried elites, ``e_i`` elites); an iteration
    with fewer than ``m_keep`` non-elites keeps all it has. A carried elite
    is a non-elite of a later iteration only once it drops out of the elites,
    so within one call it is recorded at most once with a deterministic
    model; :class:`~moprl.preferences.query.QuerySelector` never pairs two
    identical action sequences either way.

    **Precision.** ``dtype="bfloat16"`` runs the rollouts under
    ``torch.autocast(device_type, dtype=torch.bfloat16)``; states, rewards and
    the CEM statistics stay float32. It pays off only on hardware with fast
    bf16 matmuls (AMX, AVX512-BF16, GPUs); on an AVX2-only CPU it is several
    times *slower* than the default ``"float32"``.

    Args:
        env: the model env (any batch size; not batch-locked).
        planning_horizon: the length ``H`` of the action sequences.
        optim_steps: the number of CEM iterations ``I``.
        num_candidates: the population ``K`` per iteration.
        top_k: the number of elites (``2 <= top_k <= num_candidates``).
        reward_key: the reward key in the rollout (slow path only).
        action_key: the key the planner writes its action to, and the key it
            sets in the env's input during rollouts.

    Keyword Args:
        warm_start: start each call from the previous final mean shifted by
            one step (the last step restarts at the centre of the bounds).
            Reset it with :meth:`reset_warm_start` at each episode start.
        min_std: the floor of the sampling std.
        momentum: the weight of the old statistics in each refit, in ``[0, 1)``.
        init_std: the initial sampling std; ``None`` means 1.0 (as in the
            authors' code and the stock planner).
        dtype: ``"float32"`` or ``"bfloat16"`` (see above).
        generator: the generator for all sampling; ``None`` uses torch's global RNG.
        obs_key: the observation key for the fast path; defaults to
            ``env.obs_key`` or :data:`moprl.keys.OBS`.
        episode_length: the real episode length ``T``; ``None`` (default)
            plans the full horizon at every step.
        step_count_key: where the input holds the episode step ``t``
            (int, ``[*B]`` or ``[*B, 1]``); needed only with ``episode_length``.
        noise_beta: the coloured-noise exponent (``0``: white noise).
        keep_elites: the fraction of elites carried over, in ``[0, 1]``.
        population_decay: the population's decay per iteration, ``>= 1``.
        min_population: the floor of the decayed population,
            ``2 <= min_population <= num_candidates``; ``None`` means
            ``min(2 * top_k, num_candidates)`` (iCEM's floor).
        return_best: execute the best sequence seen instead of the final mean.
        record_population: with ``record_elites``, a recorded call is plain CEM of
            these sizes (centre start, white noise, no carry, final mean), whatever
            the iCEM options, so query candidates are the paper's. ``None``: off.
        record_elites: the elites of such a recorded call.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.testing import make_toy_model_env
        >>> env = make_toy_model_env()
        >>> planner = CEMPlanner(env, 4, 3, 16, 4, generator=torch.Generator().manual_seed(0))
        >>> planner.record_next_call(m_keep=2)
        >>> td = planner(TensorDict({keys.OBS: torch.zeros(5, 2)}, [5]))
        >>> cands = planner.pop_candidates()
        >>> cands.batch_size, cands[keys.OBS].shape
        (torch.Size([5, 6]), torch.Size([5, 6, 4, 2]))
        >>> cands[keys.CEM_ITER][0].tolist(), cands[keys.IS_ELITE][0].tolist()
        ([0, 0, 1, 1, 2, 2], [False, False, False, False, True, True])
        >>> icem = CEMPlanner(env, 8, 3, 32, 4, noise_beta=2.0, keep_elites=0.3, population_decay=2.0,
        ...                   min_population=8, return_best=True, generator=torch.Generator().manual_seed(0))
        >>> icem.population_sizes
        [(32, 4), (16, 2), (8, 2)]
        >>> _ = icem(TensorDict({keys.OBS: torch.zeros(2)}, []))
        >>> icem.model_steps  # 32 + (16 + 1 carried) + (8 + 1 carried + the mean) sequences of 8 steps
        472
        >>> mixed = CEMPlanner(env, 8, 3, 32, 4, keep_elites=0.3, population_decay=2.0, min_population=8,
        ...                    return_best=True, record_population=64, record_elites=8)
        >>> mixed.record_next_call(m_keep=2)
        >>> _ = mixed(TensorDict({keys.OBS: torch.zeros(2)}, []))
        >>> mixed.model_steps  # the recorded call: 3 plain iterations of 64 sequences
        1536
    """

    def __init__(
        self,
        env: EnvBase,
        planning_horizon: int,
        optim_steps: int,
        num_candidates: int,
        top_k: int,
        reward_key: NestedKey = keys.NEXT_REWARD,
        action_key: NestedKey = keys.ACTION,
        *,
        warm_start: bool = False,
        min_std: float = 0.0,
        momentum: float = 0.0,
        init_std: float | None = None,
        dtype: Literal["float32", "bfloat16"] = "float32",
        generator: torch.Generator | None = None,
        obs_key: NestedKey | None = None,
        episode_length: int | None = None,
        step_count_key: NestedKey = keys.STEP_COUNT,
        noise_beta: float = 0.0,
        keep_elites: float = 0.0,
        population_decay: float = 1.0,
        min_population: int | None = None,
        return_best: bool = False,
        record_population: int | None = None,
        record_elites: int | None = None,
    ) -> None:
        if not isinstance(planning_horizon, int) or planning_horizon < 1:
            raise ValueError(f"planning_horizon must be an int >= 1, got {planning_horizon!r}")
        if not isinstance(optim_steps, int) or optim_steps < 1:
            raise ValueError(f"optim_steps must be an int >= 1, got {optim_steps!r}")
        if not isinstance(num_candidates, int) or num_candidates < 2:
            raise ValueError(f"num_candidates must be an int >= 2, got {num_candidates!r}")
        if not isinstance(top_k, int) or not 2 <= top_k <= num_candidates:
            raise ValueError(f"top_k must be an int in [2, num_candidates], got {top_k!r}")
        if min_std < 0:
            raise ValueError(f"min_std must be >= 0, got {min_std}")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {momentum}")
        if init_std is not None and init_std <= 0:
            raise ValueError(f"init_std must be > 0, got {init_std}")
        if dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {_DTYPES}, got {dtype!r}")
        if episode_length is not None and (
            isinstance(episode_length, bool) or not isinstance(episode_length, int) or episode_length < 1
        ):
            raise ValueError(f"episode_length must be None or an int >= 1, got {episode_length!r}")
        check_icem_options(
            num_candidates, noise_beta, keep_elites, population_decay, min_population, return_best
        )
        check_record_sizes(record_population, record_elites)
        super().__init__(
            env,
            planning_horizon=planning_horizon,
            optim_steps=optim_steps,
            num_candidates=num_candidates,
            top_k=top_k,
            reward_key=reward_key,
            action_key=action_key,
        )
        self.action_key = action_key
        self.warm_start = bool(warm_start)
        self.min_std = float(min_std)
        self.momentum = float(momentum)
        self.init_std = 1.0 if init_std is None else float(init_std)
        self.dtype = dtype
        self.generator = generator
        self.obs_key = obs_key if obs_key is not None else getattr(env, "obs_key", keys.OBS)
        self.members_key = getattr(env, "members_key", keys.REWARD_MEMBERS)
        self.episode_length = episode_length
        #: model steps rolled out so far (candidates x steps x iterations, over every call)
        self.model_steps = 0
        self.step_count_key = step_count_key
        self.noise_beta = float(noise_beta)
        self.keep_elites = float(keep_elites)
        self.population_decay = float(population_decay)
        self.min_population = min_population
        self.return_best = bool(return_best)
        #: ``[(fresh samples, elites)]`` per iteration
        self.population_sizes = population_schedule(
            num_candidates, top_k, optim_steps, self.population_decay, min_population
        )
        #: the schedule of a recorded call with ``record_population`` (plain CEM), else ``None``
        self.record_sizes = (
            None if record_population is None else [(record_population, record_elites)] * optim_steps
        )
        full = env.full_action_spec
        spec = full[action_key] if action_key in full.keys(True, True) else env.action_spec
        # MPCPlannerBase projects onto ``self.action_spec``: use the leaf under action_key
        self.action_spec = spec
        if len(spec.shape) != 1:
            raise ValueError(f"the env's action spec must be 1-D [A], got {tuple(spec.shape)}")
        space = getattr(spec, "space", None)
        low = getattr(space, "low", None)
        high = getattr(space, "high", None)
        a = spec.shape[-1]
        low = torch.full((a,), -float("inf")) if low is None else low.detach().float().clone()
        high = torch.full((a,), float("inf")) if high is None else high.detach().float().clone()
        self._low = low.expand(a).clone().to(env.device)
        self._high = high.expand(a).clone().to(env.device)
        centre = torch.where(
            torch.isfinite(low) & torch.isfinite(high), (low + high) / 2, torch.zeros_like(low)
        )
        self._centre = centre.expand(a).clone().to(env.device)
        self._prev_mean: torch.Tensor | None = None
        self._prev_elites: torch.Tensor | None = None
        self._record_m: int | None = None
        self._candidates: TensorDictBase | None = None

    # ------------------------------------------------------------------ public helpers
    def register_collector(self, collector) -> None:
        """A no-op, so that collectors don't store a weakref in the env (which breaks pickling)."""
        return None

    def reset_warm_start(self) -> None:
        """Forgets the previous plan (and carried elites); the next call starts from the centre of the bounds."""
        self._prev_mean = None
        self._prev_elites = None

    def record_next_call(self, m_keep: int) -> None:
        """Arms candidate recording for the next call only.

        Args:
            m_keep: the trajectories kept per CEM iteration and start state.
        """
        if not isinstance(m_keep, int) or m_keep < 1:
            raise ValueError(f"m_keep must be an int >= 1, got {m_keep!r}")
        self._record_m = m_keep
        self._candidates = None

    def pop_candidates(self) -> TensorDictBase | None:
        """Returns the candidates recorded by the last armed call, and forgets them.

        Returns:
            ``None`` if nothing was recorded, else a TensorDict with batch
            ``[*B, M]`` (``B`` the planner's input batch, ``M`` the number of
            kept items per start state, ``m_keep * optim_steps`` unless capped)
            holding, per item: ``OBS [H, D]`` (``OBS[t]`` follows
            ``ACTION[t]``), ``ACTION [H, A]``, ``REWARD_HAT [H]`` (the
            planning reward per step), ``REWARD_MEMBERS [H, E]`` (if the env
            provides them), ``MODEL_RETURN`` (the summed planning reward the
            ranking used), ``CEM_ITER`` (int64), ``IS_ELITE`` (bool) and
            ``START_OBS [D]``. Items are ordered by iteration. Flatten with
            ``td.reshape(-1)`` before extending a buffer.
        """
        out, self._candidates = self._candidates, None
        return out

    def plan(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Runs CEM and returns the whole plan, ``[*B, H, A]``: the final mean (or, with
        ``return_best``, the best sequence seen).

        :meth:`forward` executes its first step. It honours warm start, carried
        elites and recording like a normal call.
        """
        batch = tensordict.batch_size
        n = batch.numel()
        h = self.planning_horizon
        a = self.action_spec.shape[-1]
        device = self._low.device
        record_m, self._record_m = self._record_m, None
        # a recorded call with record_population is a plain CEM call: the paper's candidates
        plain = record_m is not None and self.record_sizes is not None
        schedule = self.record_sizes if plain else self.population_sizes
        keep_elites = 0.0 if plain else self.keep_elites
        return_best = False if plain else self.return_best
        mean = self._centre.expand(n, h, a).clone()
        if (self.warm_start and not plain and self._prev_mean is not None
                and self._prev_mean.shape == (n, h, a)):
            mean[:, :-1] = self._prev_mean[:, 1:]
        std = torch.full((n, h, a), self.init_std, device=device)
        kept: list[dict[str, torch.Tensor]] = []
        fast = callable(getattr(self.env, "imagine", None))
        obs0 = tensordict.get(self.obs_key) if fast else None
        if fast:
            if obs0.shape[: len(batch)] != batch or obs0.ndim != len(batch) + 1:
                raise ValueError(
                    f"{self.obs_key!r} must be shaped [*batch, D] with batch {tuple(batch)}, "
                    f"got {tuple(obs0.shape)}"
                )
            obs0 = obs0.reshape(n, obs0.shape[-1]).float()
        live = self._live_steps(tensordict, n, h, device)
        # steps past every start state's episode end are not rolled out (recording keeps all H)
        h_roll = h if live is None or record_m is not None else max(1, int(live.sum(-1).max()))
        carry = self._shifted_elites(n, h, a, mean, std) if keep_elites > 0 else None
        best_ret = best_act = None
        with torch.no_grad():
            for it, (k_fresh, e) in enumerate(schedule):
                noise = self._noise(n, k_fresh, h, a, device, white=plain)
                actions = torch.clamp(mean.unsqueeze(1) + std.unsqueeze(1) * noise, self._low, self._high)
                if carry is not None:
                    actions = torch.cat([actions, carry], 1)
                if return_best and it == self.optim_steps - 1:  # iCEM: the mean joins the last population
                    actions = torch.cat([actions, torch.clamp(mean, self._low, self._high).unsqueeze(1)], 1)
                self.model_steps += n * actions.shape[1] * h_roll
                with self._precision():
                    if fast:
                        obs, reward, members = self.env.imagine(obs0, actions[..., :h_roll, :])
                    else:
                        obs, reward, members = self._rollout(tensordict, actions[..., :h_roll, :])
                reward = reward.float()
                if live is not None:
                    reward = reward * live[..., :h_roll]
                returns = reward.sum(-1)
                top = returns.topk(e, dim=1)
                elite_idx = top.indices
                elites = actions.gather(1, elite_idx[..., None, None].expand(n, e, h, a))
                if return_best:
                    if best_ret is None:
                        best_ret, best_act = top.values[:, 0], elites[:, 0]
                    else:
                        better = top.values[:, 0] > best_ret
                        best_ret = torch.where(better, top.values[:, 0], best_ret)
                        best_act = torch.where(better[:, None, None], elites[:, 0], best_act)
                new_mean = elites.mean(1)
                new_std = elites.std(1)
                if self.momentum > 0:
                    new_mean = self.momentum * mean + (1 - self.momentum) * new_mean
                    new_std = self.momentum * std + (1 - self.momentum) * new_std
                mean = new_mean
                std = new_std.clamp_min(self.min_std)
                if keep_elites > 0:
                    carry = elites[:, : max(1, round_half_up(keep_elites * e))]
                if record_m is not None:
                    kept.append(
                        keep_items(
                            it,
                            it == self.optim_steps - 1,
                            record_m,
                            elite_idx,
                            obs,
                            actions,
                            reward,
                            members,
                            returns,
                            generator=self.generator,
                            obs_key=self.obs_key,
                            members_key=self.members_key,
                        )
                    )
        if self.warm_start:
            self._prev_mean = mean.detach().clone()
        if self.keep_elites > 0:
            # after a plain recorded call the next call starts from the warm-started mean alone
            self._prev_elites = None if plain else carry.detach().clone()
        if record_m is not None:
            self._candidates = self._assemble(kept, tensordict, batch, obs0)
        if return_best:
            return best_act.reshape(*batch, h, a)
        return mean.reshape(*batch, h, a)

    # ------------------------------------------------------------------ MPCPlannerBase hook
    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Returns the first step of the final mean, ``[*B, A]``."""
        return self.plan(tensordict)[..., 0, :]

    # ------------------------------------------------------------------ internals
    def _noise(self, n: int, k: int, h: int, a: int, device, white: bool = False) -> torch.Tensor:
        """``[n, k, H, A]`` standard noise: white, or coloured along ``H`` with ``noise_beta``."""
        if white or self.noise_beta == 0:
            return torch.randn((n, k, h, a), generator=self.generator, device=device)
        return coloured_noise(
            (n, k, a, h), self.noise_beta, generator=self.generator, device=device
        ).transpose(-1, -2)

    def _shifted_elites(
        self, n: int, h: int, a: int, mean: torch.Tensor, std: torch.Tensor
    ) -> torch.Tensor | None:
        """The previous call's carried elites shifted by one step, with a fresh last step (or ``None``)."""
        prev = self._prev_elites
        if prev is None or prev.shape[0] != n or prev.shape[2:] != (h, a):
            return None
        last = (
            mean[:, None, -1] + std[:, None, -1] * self._noise(n, prev.shape[1], 1, a, mean.device)[:, :, 0]
        )
        return torch.cat([prev[:, :, 1:], torch.clamp(last, self._low, self._high)[:, :, None]], 2)

    def _assemble(
        self, kept: list[dict], tensordict: TensorDictBase, batch: torch.Size, obs0: torch.Tensor | None
    ) -> TensorDictBase:
        if obs0 is None:
            start = tensordict.get(self.obs_key, None)
            obs0 = None if start is None else start.reshape(batch.numel(), -1).float()
        return assemble_items(kept, batch, obs0, self.action_key)

    def _precision(self):
        if self.dtype == "bfloat16":
            return torch.autocast(self._low.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _live_steps(self, tensordict: TensorDictBase, n: int, h: int, device) -> torch.Tensor | None:
        """``[n, 1, H]``: 1.0 where a plan step falls before the episode end, else 0.0 (or ``None``)."""
        if self.episode_length is None:
            return None
        steps = tensordict.get(self.step_count_key, None)
        if steps is None:
            raise KeyError(
                f"episode_length={self.episode_length} needs the episode step under "
                f"{self.step_count_key!r} (add torchrl.envs.StepCounter() to the env); "
                f"the input has {sorted(map(str, tensordict.keys(True, True)))}"
            )
        batch = tensordict.batch_size
        if steps.shape[: len(batch)] != batch or steps[(0,) * len(batch)].numel() != 1:
            raise ValueError(
                f"{self.step_count_key!r} must be shaped [*batch] or [*batch, 1] with batch "
                f"{tuple(batch)}, got {tuple(steps.shape)}"
            )
        remaining = self.episode_length - steps.reshape(n, 1).to(device=device, dtype=torch.long)
        return (torch.arange(h, device=device) < remaining).float().unsqueeze(1)

    def _rollout(
        self, tensordict: TensorDictBase, actions: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor | None]:
        """The generic path through ``env.rollout`` (any EnvBase that takes any batch)."""
        start = tensordict.select(*self.in_keys, strict=False).reshape(actions.shape[0])
        return rollout_sequences(
            self.env, start, actions, self.action_key, self.reward_key, self.obs_key, self.members_key
        )
