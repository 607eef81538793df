"""Pushing a learned reward's weights to the envs of a multi-process collector's workers.

A multi-process collector (``MultiSyncCollector``, ``MultiAsyncCollector``,
``Collector(..., num_collectors=n)``) builds one env per worker process, so a
:class:`~moprl.transforms.LearnedRewardTransform` in those envs holds its own
copy of the reward ensemble, and ``update_policy_weights_()`` only reaches the
policy. TorchRL 0.14's weight-sync schemes synchronise any module that a
worker's collector can reach by an attribute path, its *model id*: here
``"env.transform.reward_model"`` (or ``"env.transform[i].reward_model"`` when
the transform is the ``i``-th of a ``Compose``; :func:`reward_model_id` finds
it).

:class:`RewardWeightSyncScheme` is TorchRL's
:class:`~torchrl.weight_update.MultiProcessWeightSyncScheme` (weights copied
through queues, each update acknowledged by every worker) with two changes:

* the sender reads the weights from the reward ensemble it is given, since the
  main process's collector has no env to resolve the model id in, and sends a
  copy (the stock scheme's first sync hands the workers the sender's own
  tensors in shared memory, so later in-place updates would show up in the
  workers before any push);
* the receiver applies them to the worker's transform and stops there. The
  stock scheme then also calls the worker collector's
  ``update_policy_weights_(model_id=...)``, which in 0.14.1 raises for any
  model id but ``"policy"``, so the acknowledgement is never sent.

:func:`reward_weight_sync_schemes` returns the dict to pass as the collector's
``weight_sync_schemes``: the policy's scheme (a collector given a dict syncs
only the models named in it) and the reward's. After each reward update::

    collector.update_policy_weights_(model_id=model_id)  # reads the ensemble, waits for every worker

The workers apply new weights between env steps, so the batch being collected
when they arrive may mix old and new rewards (as with the policy's weights).

Examples:
    >>> from torchrl.envs import Compose, StepCounter, TransformedEnv
    >>> from moprl.envs import MazeEnv
    >>> from moprl.models import RewardEnsemble
    >>> from moprl.transforms import LearnedRewardTransform, reward_model_id, reward_weight_sync_schemes
    >>> reward = RewardEnsemble(2, num_cells=8, depth=1)
    >>> env = TransformedEnv(MazeEnv(seed=0), Compose(StepCounter(), LearnedRewardTransform(reward)))
    >>> model_id = reward_model_id(env)
    >>> model_id
    'env.transform[1].reward_model'
    >>> sorted(reward_weight_sync_schemes(reward, model_id))
    ['env.transform[1].reward_model', 'policy']
"""

from __future__ import annotations

from typing import Any

from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.weight_update import MultiProcessWeightSyncScheme, SharedMemWeightSyncScheme, WeightSyncScheme
from torchrl.weight_update.utils import _resolve_model

from moprl.models.reward import RewardEnsemble
from moprl.transforms.learned_reward import LearnedRewardTransform

__all__ = ["RewardWeightSyncScheme", "reward_model_id", "reward_weight_sync_schemes"]


def reward_model_id(env: EnvBase) -> str:
    """The model id of the reward ensemble of ``env``'s :class:`LearnedRewardTransform`.

    Args:
        env: a :class:`~torchrl.envs.TransformedEnv` built the way each worker builds its env.

    Returns:
        The attribute path from a worker's collector: ``"env.transform.reward_model"``, or
        ``"env.transform[i].reward_model"`` inside a ``Compose``.

    Raises:
        ValueError: ``env`` holds no (or more than one) :class:`LearnedRewardTransform` at its top level.
    """
    if not isinstance(env, TransformedEnv):
        raise ValueError(f"env must be a TransformedEnv holding a LearnedRewardTransform, got {type(env).__name__}")
    transform = env.transform
    if isinstance(transform, LearnedRewardTransform):
        return "env.transform.reward_model"
    if isinstance(transform, Compose):
        found = [i for i, t in enumerate(transform.transforms) if isinstance(t, LearnedRewardTransform)]
        if len(found) == 1:
            return f"env.transform[{found[0]}].reward_model"
        if len(found) > 1:
            raise ValueError(f"env holds {len(found)} LearnedRewardTransforms (at {found}); name one model id yourself")
    raise ValueError("env's transforms hold no LearnedRewardTransform")


class RewardWeightSyncScheme(MultiProcessWeightSyncScheme):
    """TorchRL's multi-process scheme for a reward ensemble inside the workers' envs.

    See the module docstring for what differs from
    :class:`~torchrl.weight_update.MultiProcessWeightSyncScheme`.

    Args:
        reward_model: the main process's ensemble (the one the trainer updates); its weights are sent.
        sync: wait until every worker has applied an update (the default).

    Examples:
        >>> from moprl.models import RewardEnsemble
        >>> scheme = RewardWeightSyncScheme(RewardEnsemble(2, num_cells=8, depth=1))
        >>> scheme.initialized_on_sender, scheme.__getstate__()["_sender_model"] is None
        (False, True)
    """

    def __init__(self, reward_model: RewardEnsemble, sync: bool = True) -> None:
        if not isinstance(reward_model, RewardEnsemble):
            raise ValueError(f"reward_model must be a RewardEnsemble, got {type(reward_model).__name__}")
        super().__init__(strategy="tensordict", sync=sync)
        self._sender_model = reward_model

    def _init_on_sender_impl(
        self, *, model_id: str | None = None, context: Any = None, ctx: Any = None, **kwargs: Any
    ) -> None:
        num_workers = kwargs.pop("num_workers", None)
        if num_workers is None:
            num_workers = getattr(context, "num_workers", None)
        if num_workers is None:
            raise ValueError("RewardWeightSyncScheme needs the number of workers (a multi-process collector's)")
        # a private copy: the workers' ensembles must not alias the main process's (torch shares what it sends)
        weights = TensorDict.from_module(self._sender_model).data.clone()
        device = next(self._sender_model.parameters()).device
        super()._init_on_sender_impl(model_id=model_id, weights=weights, devices=[device] * int(num_workers), ctx=ctx)

    def _init_on_receiver_impl(self, *, model_id: str, context: Any = None, **kwargs: Any) -> None:
        if context is not None:  # resolve the worker's ensemble, then keep no context: no cascade
            kwargs.setdefault("worker_idx", getattr(context, "worker_idx", None))
            kwargs.setdefault("model", _resolve_model(context, model_id))
        super()._init_on_receiver_impl(model_id=model_id, context=None, **kwargs)

    def prepare_weights(self, weights: Any, model_id: str, strategy: Any, context: Any = None) -> Any:
        if weights is None and self._sender_model is not None:
            weights = self._sender_model
        prepared = super().prepare_weights(weights, model_id, strategy, context)
        # a copy per update: a worker changes when the update arrives, never before
        return prepared.data.clone() if isinstance(prepared, TensorDictBase) else prepared

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["_sender_model"] = None  # the workers hold their own ensemble
        return state


def reward_weight_sync_schemes(
    reward_model: RewardEnsemble,
    model_id: str = "env.transform.reward_model",
    policy_scheme: WeightSyncScheme | None = None,
    sync_policy: bool = True,
) -> dict[str, WeightSyncScheme]:
    """The ``weight_sync_schemes`` of a multi-process collector whose envs hold a learned reward.

    Args:
        reward_model: the main process's ensemble.
        model_id: where each worker's ensemble sits (see :func:`reward_model_id`).
        policy_scheme: the policy's scheme; ``None`` uses TorchRL's default
            (:class:`~torchrl.weight_update.SharedMemWeightSyncScheme`).
        sync_policy: include the policy's scheme (``False`` for a policy without parameters, e.g. random actions).

    Returns:
        ``{"policy": ..., model_id: RewardWeightSyncScheme(reward_model)}`` (without ``"policy"`` when
        ``sync_policy`` is false).
    """
    if not isinstance(model_id, str) or not model_id or model_id == "policy":
        raise ValueError(f"model_id must be an attribute path such as 'env.transform.reward_model', got {model_id!r}")
    schemes: dict[str, WeightSyncScheme] = {}
    if sync_policy:
        schemes["policy"] = policy_scheme if policy_scheme is not None else SharedMemWeightSyncScheme()
    schemes[model_id] = RewardWeightSyncScheme(reward_model)
    return schemes

