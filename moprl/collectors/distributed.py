"""Planning collection on many workers, on TorchRL's multi-process, torch.distributed and Ray engines.

:func:`make_planning_collector` returns a TorchRL collector for one of four
backends:

``single``
    :class:`~moprl.collectors.PlanningCollector`, one env in this process.
``multiprocess``
    :class:`~torchrl.collectors.MultiSyncCollector` (``sync=True``) or
    :class:`~torchrl.collectors.MultiAsyncCollector`, one worker process per env.
``distributed``
    :class:`~torchrl.collectors.distributed.DistributedCollector` with
    ``launcher="mp"`` and the ``gloo`` backend on this machine (or
    ``launcher="submitit"`` on Slurm).
``ray``
    :class:`~torchrl.collectors.distributed.RayCollector`, one Ray actor per env
    (a local ``ray.init`` or an existing cluster).

**Data path.** Every worker runs a plain :class:`torchrl.collectors.Collector`
whose policy is an :class:`EmittingCandidateRecorder`: the planner, plus the
``t_keep`` bookkeeping of :class:`~moprl.collectors.CandidateRecorder`. Instead
of writing to a buffer from inside the worker, it puts the candidates recorded
at a real step into that step of the batch (``keys.CANDIDATES``, with
``keys.CANDIDATE_MASK`` true at ``t_keep``). On the multi-process and Ray
backends ``CANDIDATES`` is a non-tensor entry (a
:class:`~tensordict.NonTensorStack`) holding the ``[M]`` recorded items at
``t_keep`` and ``None`` at every other step, so a batch carries only the
candidates that exist (one episode: ~28 kB instead of ~800 kB at the recipe's
defaults). The batch travels to the main process through the engine's own
transport (pickled through a queue with its tensors in shared memory, or the
Ray object store; the workers' collectors run with ``use_buffers=False``, as
the payload's size varies). The ``distributed`` backend receives every batch
into a fixed buffer shaped once from a dummy batch (TorchRL's
``DistributedCollector``, gloo), so there the recorder emits the dense layout:
``[M]`` items at every step, zeros where nothing was recorded. In the main
process a :class:`CandidateSink`, installed as the collector's
``postproc``, moves the recorded candidates into the one candidate buffer and
the real steps into the one transitions buffer. The main process is the only
writer, so a worker that dies mid-collection cannot leave a half-written item:
its batch never arrives, and the buffers keep only whole batches.

**Ids.** Each worker's env carries a :class:`WorkerIdTransform` that writes
``keys.WORKER_ID`` into every step. The sink gives every episode a global
``EPISODE_ID`` (one per ``(worker, trajectory)`` pair, also written into each
step of the returned batch) and every planning call a global ``START_ID``
(candidates with the same ``START_ID`` share their start state), so neither
collides across workers. The recorder reseeds its generators from ``seed`` and
its worker id, so workers do not plan with the same noise.

**Weights.** The collector plans with a private copy of the planner. After an
update of the reward, dynamics or RND model, :func:`push_planner_weights` sends
the live planner's parameters and buffers to every worker through the engine's
weight-sync scheme (``collector.update_policy_weights_(weights)``). The version
counter :attr:`EmittingCandidateRecorder.policy_version` is a registered buffer,
so it travels with the weights and lands in every candidate as
``keys.POLICY_VERSION``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, Literal

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase

from moprl.collectors.candidates import (
    _SEED_STRIDE,
    CandidateSink,
    EmittingCandidateRecorder,
    WorkerIdTransform,
    _WorkerEnvFactory,
)
from moprl.collectors.planning import PlanningCollector

__all__ = [
    "BACKENDS",
    "CandidateSink",
    "EmittingCandidateRecorder",
    "WorkerIdTransform",
    "make_planning_collector",
    "push_planner_weights",
]

Backend = Literal["single", "multiprocess", "distributed", "ray"]
#: The backends :func:`make_planning_collector` knows.
BACKENDS: tuple[str, ...] = ("single", "multiprocess", "distributed", "ray")
# DistributedCollector and RayCollector loop `while frames < total_frames` (no -1 = endless)
_ENDLESS = 2**62


def _exit_code(proc: Any) -> int | None:
    try:
        return proc.exitcode
    except ValueError:  # already closed
        return None


class _NamedWorkerFaults:
    """Turns any error of a multi-process collector with a dead worker into one that names it.

    TorchRL notices a dead worker and raises ``RuntimeError("... worker i ...")``,
    but on a loaded machine its clean-up can instead fail with ``ValueError:
    Cannot close a process while it is still running`` (it waits only 0.1 s for
    the terminated workers). Either way the caller gets a ``RuntimeError`` naming
    every worker that is gone, with its exit code, and no worker is left running.
    """

    procs: list

    def iterator(self):  # noqa: D102
        try:
            yield from super().iterator()
        except Exception as err:
            dead = [(i, _exit_code(p)) for i, p in enumerate(getattr(self, "procs", []))
                    if _exit_code(p) not in (None, 0)]
            if not dead:
                raise
            for p in self.procs:  # leave nothing running behind the error
                if not p._closed and p.is_alive():
                    p.kill()
                    p.join(5)
            names = ", ".join(f"worker {i} (exit code {code})" for i, code in dead)
            raise RuntimeError(f"collector worker died: {names}; rerun to resume from the last checkpoint") from err


class _MultiSync(_NamedWorkerFaults, MultiSyncCollector):
    pass


class _MultiAsync(_NamedWorkerFaults, MultiAsyncCollector):
    pass


def push_planner_weights(collector: Any) -> None:
    """Sends the live planner's weights (and version buffer) to every worker of ``collector``.

    A :class:`~moprl.collectors.PlanningCollector` plans with the live planner
    itself, so there is nothing to send. For the other backends this calls
    ``collector.update_policy_weights_(weights)`` with the parameters and
    buffers of ``collector.recorder`` (see :func:`make_planning_collector`).

    Args:
        collector: a collector made by :func:`make_planning_collector`.
    """
    if isinstance(collector, PlanningCollector):
        return
    recorder = getattr(collector, "recorder", None)
    if recorder is None:
        raise TypeError("collector has no .recorder: make it with make_planning_collector")
    collector.update_policy_weights_(TensorDict.from_module(recorder).data)


def _check_int(name: str, value: Any, minimum: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


def make_planning_collector(
    backend: Backend,
    make_env: Callable[..., EnvBase],
    planner: TensorDictModuleBase,
    *,
    candidates: ReplayBuffer,
    transitions: ReplayBuffer | None = None,
    episode_length: int,
    m_keep: int = 10,
    keep_steps: int = 1,
    num_workers: int = 1,
    frames_per_batch: int | None = None,
    sync: bool = True,
    seed: int = 0,
    env_seed: int = 0,
    generator: torch.Generator | None = None,
    counters: dict[str, int] | None = None,
    ray_init_config: dict[str, Any] | None = None,
    ray_remote_config: dict[str, Any] | None = None,
    launcher: Literal["mp", "submitit", "submitit_delayed"] = "mp",
    slurm_kwargs: dict[str, Any] | None = None,
    tcp_port: int | None = None,
) -> Any:
    """Makes an endless planning collector on one of :data:`BACKENDS`.

    Every worker plays ``frames_per_batch`` real steps per batch (by default
    ``episode_length``: one whole episode) with a copy of ``planner``. With
    ``sync=True`` one batch holds one such chunk from each worker, stacked
    ``[num_workers, frames_per_batch]``; with ``sync=False`` each batch comes
    from whichever worker finished first (``[frames_per_batch]``) while the
    others keep collecting. Candidates and transitions from every worker land
    in ``candidates`` and ``transitions``; see the module docstring.

    The returned collector has two extra attributes: ``recorder`` (the
    recorder around the live ``planner``: bump its ``policy_version`` and call
    :func:`push_planner_weights` after each model update) and, except for
    ``single``, ``sink`` (the :class:`CandidateSink` with the id counters).

    Args:
        backend: ``"single"``, ``"multiprocess"``, ``"distributed"`` or ``"ray"``.
        make_env: ``make_env(seed=...)`` makes one real env (picklable for the
            multi-worker backends).
        planner: the live planner (a :class:`~moprl.planning.CEMPlanner`).

    Keyword Args:
        candidates: the candidate buffer (read by the query selector).
        transitions: the transitions buffer (``None``: not stored).
        episode_length: ``T``, the range of ``t_keep``.
        m_keep: trajectories kept per CEM iteration at ``t_keep``.
        keep_steps: ``t_keep`` steps drawn per episode (the paper: 1; see
            :class:`~moprl.collectors.CandidateRecorder`).
        num_workers: envs (and planners) working at once; 1 for ``single``.
        frames_per_batch: real steps per worker and batch (default ``episode_length``).
        sync: stack one chunk of every worker per batch (``True``) or serve
            the first one ready (``False``); ignored by ``single``.
        seed: the base seed of the workers' ``t_keep`` and planner generators.
        env_seed: worker ``i``'s env is ``make_env(seed=env_seed + i * 1000003)``.
        generator: the ``t_keep`` generator of the ``single`` backend.
        counters: id counters to resume from (``next_start_id``,
            ``next_episode_id``, ``policy_version``).
        ray_init_config: kwargs of ``ray.init`` (``address`` to join a running
            cluster; default: a local one with ``num_workers`` CPUs).
        ray_remote_config: the resources of each Ray actor (default 1 CPU,
            no GPU, 1 GiB).
        launcher: the ``distributed`` backend's launcher (``"mp"``: this machine).
        slurm_kwargs: submitit's Slurm parameters for ``launcher="submitit"``.
        tcp_port: the ``distributed`` backend's rendezvous port (default: 10003
            or ``$TCP_PORT``).

    Returns:
        A TorchRL collector (iterate it, ``shutdown()`` it).

    Examples:
        >>> import functools, torch
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from moprl.envs import MazeEnv
        >>> from moprl.planning import CEMPlanner
        >>> from moprl.testing import make_toy_model_env
        >>> cands = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
        >>> col = make_planning_collector("single", functools.partial(MazeEnv, stepping="coarse", horizon=3),
        ...     CEMPlanner(make_toy_model_env(), 3, 2, 16, 4), candidates=cands, episode_length=3, m_keep=2)
        >>> batch = next(iter(col))
        >>> batch.shape, len(cands)
        (torch.Size([3]), 4)
        >>> col.shutdown()
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    _check_int("episode_length", episode_length, 1)
    _check_int("m_keep", m_keep, 1)
    _check_int("num_workers", num_workers, 1)
    fpb = episode_length if frames_per_batch is None else frames_per_batch
    _check_int("frames_per_batch", fpb, 1)
    if not isinstance(sync, bool):
        raise TypeError(f"sync must be a bool, got {sync!r}")
    if candidates is None:
        raise ValueError("candidates must be a replay buffer")
    counters = dict(counters or {})
    if backend == "single":
        if num_workers != 1:
            raise ValueError(f"the single backend runs one worker, got num_workers={num_workers}")
        col = PlanningCollector(
            make_env(seed=env_seed), planner, frames_per_batch=fpb, total_frames=-1,
            candidates=candidates, transitions=transitions, m_keep=m_keep,
            episode_length=episode_length, generator=generator, keep_steps=keep_steps,
        )
        if counters:
            col.recorder.load_counters({"next_start_id": counters.get("next_start_id", 0),
                                        "policy_version": counters.get("policy_version", 0),
                                        "next_episode_id": counters.get("next_episode_id", 0)})
        return col

    # gloo receives into a buffer shaped once from a dummy batch: only a fixed (dense) layout fits it
    # (the sparse layout's collectors run with use_buffers=False, which makes no dry run)
    layout = "dense" if backend == "distributed" else "sparse"
    live = EmittingCandidateRecorder(planner, m_keep, episode_length, keep_steps=keep_steps, seed=seed,
                                     layout=layout, dry_run=layout == "dense")
    live.policy_version = int(counters.get("policy_version", 0))
    # the collector's own copy, in eval mode (RND statistics frozen): only push_planner_weights changes it
    policy = copy.deepcopy(live).eval()
    # torch.Generator objects do not survive torch.multiprocessing's pickler: each worker makes its
    # own from ``seed`` and its worker id on its first call (EmittingCandidateRecorder._maybe_fork)
    policy.generator = None
    if hasattr(policy.planner, "generator"):
        policy.planner.generator = None
    sink = CandidateSink(candidates, transitions, next_start_id=counters.get("next_start_id", 0),
                         next_episode_id=counters.get("next_episode_id", 0))
    env_fns = [_WorkerEnvFactory(make_env, i, env_seed + i * _SEED_STRIDE) for i in range(num_workers)]
    total_fpb = fpb * num_workers if sync else fpb
    worker_kwargs = {"trust_policy": True, "auto_register_policy_transforms": False}
    if layout == "sparse":  # the candidates' size varies from batch to batch: no preallocated buffers
        worker_kwargs["use_buffers"] = False
    if backend == "multiprocess":
        cls = _MultiSync if sync else _MultiAsync
        col = cls(
            env_fns, policy, frames_per_batch=total_fpb, total_frames=-1, collector_class=Collector,
            postproc=sink, num_threads=torch.get_num_threads(), **worker_kwargs,
        )
    elif backend == "distributed":
        from torchrl.collectors.distributed import DistributedCollector

        col = DistributedCollector(
            env_fns, policy, frames_per_batch=total_fpb, total_frames=_ENDLESS, collector_class=Collector,
            collector_kwargs=worker_kwargs, sync=sync, launcher=launcher, backend="gloo",
            tcp_port=tcp_port, postproc=sink, slurm_kwargs=slurm_kwargs,
        )
    else:
        from torchrl.collectors.distributed import RayCollector

        init = {"num_cpus": num_workers} if ray_init_config is None else dict(ray_init_config)
        remote = {"num_cpus": 1, "num_gpus": 0, "memory": 1 << 30}
        remote.update(ray_remote_config or {})
        col = RayCollector(
            env_fns, policy, frames_per_batch=total_fpb, total_frames=_ENDLESS, collector_class=Collector,
            collector_kwargs=worker_kwargs, sync=sync, ray_init_config=init, remote_configs=remote,
            postproc=sink, trust_policy=True,
        )
    col.recorder = live
    col.sink = sink
    return col
