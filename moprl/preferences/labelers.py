"""Labelers: who answers preference queries.

A labeler takes a *pairs* TensorDict (batch ``[N]``, ``OBS [N, 2, H, *obs_shape]``,
``ACTION [N, 2, H, A]``; index 0 of the pair dim is the first trajectory; see
:mod:`moprl.preferences.query`) and returns it with two per-pair entries:

* ``PREF_LABEL`` ``[N]`` float32: 1.0 = first preferred, 0.0 = second, 0.5 = tie;
* ``PREF_MASK`` ``[N]`` bool: ``False`` = unanswered (skipped); the label of an
  unanswered pair is 0.5 and must be ignored.

Nothing else is added: the returned pairs hold only what a person could give,
and they are what the dataset stores and the reward trainer reads. What a
labeler knows of the ground truth (a :class:`SyntheticLabeler`'s true and
perceived returns) goes to a separate *audit record*, which
:meth:`Labeler.pop_audit` hands over for :class:`~moprl.preferences.audit.AuditLog`
and which no training code reads.

:class:`Labeler` is the interface; a human labeling page
(:class:`~moprl.labeling.WebLabeler`) implements the same ``label(pairs)``
method, which waits for the answers. Its other form does not wait:
:meth:`Labeler.submit` hands pairs over and :meth:`Labeler.poll` collects the
answers that have arrived (the loop's ``wait_for_labels=False``). A labeler
that answers at once, like :class:`SyntheticLabeler`, gets both from the base
class: ``submit`` labels the pairs, ``poll`` hands them over, so either mode
runs without a person and gives the same labels. :class:`SyntheticLabeler` answers with the domain's
ground-truth reward applied to the *imagined* states and actions (the states
the model predicted, which is what a person would be shown), with the B-Pref
teacher models of irrationality:

* **myopic** (``gamma``): step ``t`` of ``H`` is weighted ``γ^(H−1−t)``, so
  the last steps count most; the *perceived* return is
  ``R = Σ_t γ^(H−1−t) r_t``.
* **threshold** (``mode``): when ``|R_1 − R_2| < threshold`` the pair is either
  skipped (``"skip"``, the paper: mask False, counted in ``num_skipped``) or
  labelled a tie (``"tie"``, the authors' code: label 0.5, mask True).
  With ``β = inf``, an exact tie ``R_1 == R_2`` that passes the threshold
  is labelled 0.5 (a Boltzmann teacher flips a fair coin instead).
* **Boltzmann** (``beta``): ``P(first) = σ(β (R_1 − R_2))``; ``β = inf`` is
  a perfectly rational teacher (label 1 when ``R_1 > R_2``), ``β = 0`` a coin.
* **mistakes** (``eps_mistake``): each non-tie answer is flipped with
  probability ε.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.preferences.labelers import SyntheticLabeler
    >>> obs = torch.tensor([[1.0, 0.0], [0.0, 0.0], [2.0, 2.0]]).view(3, 1, 2, 1).expand(3, 2, 2, 1).clone()
    >>> obs[:, 1] = 1.0  # second trajectory: reward 1 per step, return 2
    >>> pairs = TensorDict({keys.OBS: obs}, batch_size=[3])
    >>> lab = SyntheticLabeler(lambda s, a: s[..., 0], mode="skip", threshold=0.5)
    >>> out = lab.label(pairs)
    >>> out[keys.PREF_LABEL].tolist(), out[keys.PREF_MASK].tolist()
    ([0.0, 0.0, 1.0], [True, True, True])
    >>> keys.TRUE_RETURN in out.keys()  # the ground truth stays with the labeler ...
    False
    >>> lab.pop_audit()[keys.TRUE_RETURN][:, 0]  # ... in the audit record
    tensor([1., 0., 4.])
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from typing import Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from moprl import keys

__all__ = [
    "PERCEIVED_RETURN",
    "Labeler",
    "SyntheticLabeler",
    "myopic_weights",
]

PERCEIVED_RETURN = keys.PERCEIVED_RETURN

LabelMode = Literal["skip", "tie"]

RewardFn = Callable[[torch.Tensor, "torch.Tensor | None"], torch.Tensor]


class Labeler(abc.ABC):
    """The labeler interface: pairs in, labels with a mask out.

    Subclasses implement :meth:`label`. A synthetic labeler answers at once; a
    human labeling page may answer some pairs and leave the rest masked.
    :meth:`label` adds the label and mask and nothing else; ground-truth
    diagnostics, if a labeler has any, are handed over by :meth:`pop_audit`.

    Attributes:
        source: where labels come from: ``"synthetic"``, ``"human"`` or ``"drex"``
            (the sources :class:`~moprl.preferences.dataset.PreferenceDataset` knows).
        labeler_id: who answered (e.g. ``"synthetic"``, a user name).
        num_asked: pairs received so far.
        num_answered: pairs answered (mask True) so far.
        num_skipped: pairs left unanswered so far.
        num_ties: answered pairs labelled 0.5 so far.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.preferences.labelers import Labeler
        >>> class AlwaysFirst(Labeler):
        ...     source = "human"
        ...     def label(self, pairs):
        ...         out = self._prepare(pairs)
        ...         label = torch.ones(out.batch_size)
        ...         return self._finish(out, label, torch.ones(out.batch_size, dtype=torch.bool))
        >>> lab = AlwaysFirst(labeler_id="alice")
        >>> out = lab.label(TensorDict({keys.OBS: torch.zeros(2, 2, 3, 1)}, [2]))
        >>> out[keys.PREF_LABEL].tolist(), lab.stats()["num_answered"]
        ([1.0, 1.0], 2)
    """

    source: str = "synthetic"

    def __init__(
        self,
        labeler_id: str,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        label_key: NestedKey = keys.PREF_LABEL,
        mask_key: NestedKey = keys.PREF_MASK,
    ) -> None:
        if not isinstance(labeler_id, str) or not labeler_id:
            raise ValueError(f"labeler_id must be a non-empty str, got {labeler_id!r}")
        self.labeler_id = labeler_id
        self.obs_key = obs_key
        self.action_key = action_key
        self.label_key = label_key
        self.mask_key = mask_key
        self.num_asked = 0
        self.num_answered = 0
        self.num_skipped = 0
        self.num_ties = 0
        self._ready: list[TensorDictBase] = []

    @abc.abstractmethod
    def label(self, pairs: TensorDictBase) -> TensorDictBase:
        """Answers the queries.

        Args:
            pairs: a pairs TensorDict, batch ``[N]``, ``OBS [N, 2, H, ...]``.

        Returns:
            The pairs (a shallow copy) with ``PREF_LABEL [N]`` (float32) and
            ``PREF_MASK [N]`` (bool) set.
        """

    def __call__(self, pairs: TensorDictBase) -> TensorDictBase:
        return self.label(pairs)

    # ------------------------------------------------------- not waiting: submit, then poll
    def submit(self, pairs: TensorDictBase) -> None:
        """Hands pairs over without waiting for their answers; :meth:`poll` collects them.

        The default labels them at once with :meth:`label` and keeps them for
        :meth:`poll` (a labeler that answers at once needs nothing more). A
        labeler with a person behind it queues them instead.

        Args:
            pairs: a pairs TensorDict, batch ``[N]``.
        """
        self._ready.append(self.label(pairs))

    def poll(self) -> TensorDictBase | None:
        """The labelled pairs whose answers arrived since the last call, in the order they were submitted.

        Returns:
            A pairs TensorDict ``[K]`` with ``PREF_LABEL`` and ``PREF_MASK`` (a skipped
            pair is an asked pair without a label, mask False), or ``None`` when none arrived.
        """
        ready, self._ready = self._ready, []
        if not ready:
            return None
        return ready[0] if len(ready) == 1 else torch.cat(ready, 0)

    @property
    def num_outstanding(self) -> int:
        """Pairs submitted whose answers have not arrived yet (0 for a labeler that answers at once)."""
        return 0

    def pop_audit(self) -> TensorDictBase | None:
        """Hands over (and forgets) the audit record of the pairs labelled since the last call.

        The record is for diagnostics only (e.g. an
        :class:`~moprl.preferences.audit.AuditLog`); no training code reads it.

        Returns:
            ``None``: this labeler knows no ground truth (a person). Labelers
            that do (:class:`SyntheticLabeler`) return a TensorDict with one
            row per pair, in the order the pairs were labelled.
        """
        return None

    def stats(self) -> dict[str, int]:
        """The counters, for logging.

        Returns:
            ``num_asked``, ``num_answered``, ``num_skipped`` and ``num_ties``.
        """
        return {
            "num_asked": self.num_asked,
            "num_answered": self.num_answered,
            "num_skipped": self.num_skipped,
            "num_ties": self.num_ties,
        }

    def reset_stats(self) -> None:
        """Sets every counter back to 0."""
        self.num_asked = self.num_answered = self.num_skipped = self.num_ties = 0

    # ----------------------------------------------------------- for subclasses
    def _prepare(self, pairs: TensorDictBase) -> TensorDictBase:
        """Checks the pairs layout and returns a shallow copy to write labels into."""
        if not isinstance(pairs, TensorDictBase):
            raise TypeError(f"pairs must be a TensorDict, got {type(pairs)}")
        if pairs.batch_dims != 1:
            raise ValueError(f"pairs must have batch [N], got {tuple(pairs.batch_size)}")
        if self.obs_key not in pairs.keys(include_nested=True):
            raise KeyError(f"pairs lack the observation key {self.obs_key!r}")
        obs = pairs.get(self.obs_key)
        if obs.ndim < 3 or obs.shape[1] != 2:
            raise ValueError(
                f"pairs key {self.obs_key!r} must be shaped [N, 2, H, *obs_shape], got {tuple(obs.shape)}"
            )
        return pairs.copy()

    def _finish(self, out: TensorDictBase, label: torch.Tensor, mask: torch.Tensor) -> TensorDictBase:
        """Writes labels and mask and updates the counters."""
        n = out.batch_size[0]
        label = label.to(torch.float32).reshape(n)
        mask = mask.to(torch.bool).reshape(n)
        label = torch.where(mask, label, torch.full_like(label, 0.5))
        out.set(self.label_key, label)
        out.set(self.mask_key, mask)
        self.num_asked += n
        self.num_answered += int(mask.sum())
        self.num_skipped += int((~mask).sum())
        self.num_ties += int((mask & (label == 0.5)).sum())
        return out


def myopic_weights(horizon: int, gamma: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """B-Pref's myopic weights ``γ^(H−1−t)`` for ``t = 0 … H−1`` (the last step weighs 1).

    Args:
        horizon: ``H``.
        gamma: the discount, in ``(0, 1]``.
        dtype: the dtype of the result.

    Returns:
        ``[H]`` weights.

    Examples:
        >>> from moprl.preferences.labelers import myopic_weights
        >>> myopic_weights(3, 0.5)
        tensor([0.2500, 0.5000, 1.0000])
    """
    t = torch.arange(horizon, dtype=torch.float64)
    return (gamma ** (horizon - 1 - t)).to(dtype)


class SyntheticLabeler(Labeler):
    """Answers queries with the ground-truth reward on the imagined trajectories.

    Args:
        reward_fn: ``reward_fn(obs [..., H, *obs_shape], action [..., H, A] | None) -> [..., H]``,
            e.g. :func:`moprl.envs.ground_truth.maze_reward`. Called once on
            the whole ``[N, 2, H, ...]`` batch.
        mode: what to do with a pair whose perceived-return difference is
            below ``threshold``: ``"skip"`` (mask False, the paper) or ``"tie"``
            (label 0.5, the authors' code).
        threshold: the indifference threshold on ``|R_1 − R_2|`` (≥ 0; 0 never
            skips).
        beta: Boltzmann rationality (``inf`` = perfectly rational, ≥ 0).
        eps_mistake: probability of flipping a non-tie answer, in ``[0, 1]``.
        gamma: myopic discount in ``(0, 1]`` (1 = not myopic).
        generator: a ``torch.Generator``, an int seed, or ``None`` (torch's
            global RNG); used only when ``beta`` is finite or ``eps_mistake > 0``.
        obs_key: the pairs' observation key.
        action_key: the pairs' action key (passed to ``reward_fn`` when present).
        labeler_id: recorded with each label.
        true_return_key: the audit record's key of the true returns.
        perceived_return_key: the audit record's key of the perceived returns.

    :meth:`label` writes the label and mask only. The ground truth behind them
    goes to the audit record that :meth:`pop_audit` returns: ``TRUE_RETURN
    [N, 2]`` (the undiscounted true return of each trajectory) and
    :data:`PERCEIVED_RETURN` ``[N, 2]`` (the γ-weighted return the decision
    used; equal to it when ``gamma = 1``), one row per labelled pair.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.envs.ground_truth import maze_reward
        >>> from moprl.preferences.labelers import SyntheticLabeler
        >>> near, far = torch.full((3, 2), 0.25), torch.zeros(3, 2)
        >>> near[:, 1] = -0.25  # the goal
        >>> pairs = TensorDict({keys.OBS: torch.stack([torch.stack([near, far])] * 2)}, [2])
        >>> lab = SyntheticLabeler(maze_reward, mode="tie", threshold=0.005)
        >>> lab.label(pairs)[keys.PREF_LABEL]
        tensor([1., 1.])
        >>> lab.stats()
        {'num_asked': 2, 'num_answered': 2, 'num_skipped': 0, 'num_ties': 0}
        >>> audit = lab.pop_audit()  # the ground truth, kept apart from the pairs
        >>> audit.batch_size, audit[keys.TRUE_RETURN].shape, lab.pop_audit().batch_size
        (torch.Size([2]), torch.Size([2, 2]), torch.Size([0]))
    """

    source = "synthetic"

    def __init__(
        self,
        reward_fn: RewardFn,
        mode: LabelMode = "skip",
        threshold: float = 0.0,
        beta: float = float("inf"),
        eps_mistake: float = 0.0,
        gamma: float = 1.0,
        generator: torch.Generator | int | None = None,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        labeler_id: str = "synthetic",
        true_return_key: NestedKey = keys.TRUE_RETURN,
        perceived_return_key: NestedKey = PERCEIVED_RETURN,
    ) -> None:
        super().__init__(labeler_id=labeler_id, obs_key=obs_key, action_key=action_key)
        if not callable(reward_fn):
            raise ValueError("reward_fn must be callable: reward_fn(obs, action) -> [..., H]")
        if mode not in ("skip", "tie"):
            raise ValueError(f"mode must be 'skip' or 'tie', got {mode!r}")
        if not (isinstance(threshold, (int, float)) and threshold >= 0 and math.isfinite(threshold)):
            raise ValueError(f"threshold must be a finite float >= 0, got {threshold!r}")
        if not (isinstance(beta, (int, float)) and beta >= 0 and not math.isnan(beta)):
            raise ValueError(f"beta must be >= 0 (inf = rational), got {beta!r}")
        if not (isinstance(eps_mistake, (int, float)) and 0.0 <= eps_mistake <= 1.0):
            raise ValueError(f"eps_mistake must be in [0, 1], got {eps_mistake!r}")
        if not (isinstance(gamma, (int, float)) and 0.0 < gamma <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        if generator is not None and not isinstance(generator, (torch.Generator, int)):
            raise ValueError(
                f"generator must be a torch.Generator, an int seed or None, got {type(generator)}"
            )
        self.reward_fn = reward_fn
        self.mode: LabelMode = mode
        self.threshold = float(threshold)
        self.beta = float(beta)
        self.eps_mistake = float(eps_mistake)
        self.gamma = float(gamma)
        self.generator = torch.Generator().manual_seed(generator) if isinstance(generator, int) else generator
        self.true_return_key = true_return_key
        self.perceived_return_key = perceived_return_key
        self._audit: list[TensorDict] = []

    def returns(self, pairs: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The true and the perceived (γ-weighted) returns of each trajectory.

        Args:
            pairs: a pairs TensorDict (batch ``[N]``).

        Returns:
            ``(true_return, perceived_return)``, each ``[N, 2]``.
        """
        obs = pairs.get(self.obs_key)
        action = pairs.get(self.action_key) if self.action_key in pairs.keys(include_nested=True) else None
        if action is not None and action.shape[:3] != obs.shape[:3]:
            raise ValueError(
                f"pairs key {self.action_key!r} must be shaped [N, 2, H, A] matching {self.obs_key!r} "
                f"{tuple(obs.shape[:3])}, got {tuple(action.shape)}"
            )
        with torch.no_grad():
            rewards = self.reward_fn(obs, action)
        if not isinstance(rewards, torch.Tensor) or rewards.shape != obs.shape[:3]:
            shape = tuple(rewards.shape) if isinstance(rewards, torch.Tensor) else type(rewards)
            raise ValueError(
                f"reward_fn must return per-step rewards [N, 2, H] = {tuple(obs.shape[:3])}, got {shape}"
            )
        rewards = rewards.to(torch.float64)
        weights = myopic_weights(rewards.shape[-1], self.gamma, dtype=torch.float64).to(rewards.device)
        return rewards.sum(-1), (rewards * weights).sum(-1)

    def label(self, pairs: TensorDictBase) -> TensorDictBase:
        """Labels every pair (see the module docstring for the teacher model).

        Args:
            pairs: a pairs TensorDict, batch ``[N]``, ``OBS [N, 2, H, ...]``.

        Returns:
            The pairs with ``PREF_LABEL`` and ``PREF_MASK`` set (the returns go
            to the audit record, see :meth:`pop_audit`).
        """
        out = self._prepare(pairs)
        true_ret, perceived = self.returns(out)
        diff = perceived[:, 0] - perceived[:, 1]
        n = diff.shape[0]
        small = diff.abs() < self.threshold
        exact_tie = diff == 0
        if math.isinf(self.beta):
            label = (diff > 0).to(torch.float64)
        else:
            p_first = torch.sigmoid(self.beta * diff)
            u = torch.rand(n, generator=self.generator, dtype=torch.float64).to(diff.device)
            label = (u < p_first).to(torch.float64)
        if self.eps_mistake > 0:
            u = torch.rand(n, generator=self.generator, dtype=torch.float64).to(diff.device)
            flip = u < self.eps_mistake
            label = torch.where(flip, 1.0 - label, label)
        tie = exact_tie if math.isinf(self.beta) else torch.zeros_like(exact_tie)
        if self.mode == "tie":
            tie = tie | small
            mask = torch.ones(n, dtype=torch.bool, device=diff.device)
        else:
            mask = ~small
        label = torch.where(tie, torch.full_like(label, 0.5), label)
        record = TensorDict(batch_size=[n])
        record.set(self.true_return_key, true_ret.to("cpu", torch.float32))
        record.set(self.perceived_return_key, perceived.to("cpu", torch.float32))
        self._audit.append(record)
        return self._finish(out, label, mask)

    def pop_audit(self) -> TensorDictBase:
        """The true and perceived returns of the pairs labelled since the last call (then forgotten).

        Returns:
            A TensorDict, batch ``[N]`` (all pairs labelled since the last call,
            in order; ``[0]`` if none), with ``TRUE_RETURN [N, 2]`` and
            :data:`PERCEIVED_RETURN` ``[N, 2]`` (float32, CPU).
        """
        pending, self._audit = self._audit, []
        if not pending:
            empty = TensorDict(batch_size=[0])
            empty.set(self.true_return_key, torch.zeros(0, 2))
            empty.set(self.perceived_return_key, torch.zeros(0, 2))
            return empty
        return torch.cat(pending, 0)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(mode={self.mode!r}, threshold={self.threshold}, beta={self.beta}, "
            f"eps_mistake={self.eps_mistake}, gamma={self.gamma}, labeler_id={self.labeler_id!r})"
        )
