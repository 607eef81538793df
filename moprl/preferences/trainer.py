"""Training of a :class:`~moprl.models.RewardEnsemble` (or a sequence reward) from labelled preference pairs.

A :class:`~moprl.models.SequenceRewardEnsemble` trains here unchanged: it has
the same ``members`` / ``members_each`` contract (per-step member rewards of
whole segments); only the observation's shape (``obs_shape``, frames
``[N, 2, H, C, H', W']`` kept in uint8) differs.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.models import RewardEnsemble
    >>> from moprl.preferences.trainer import RewardTrainer
    >>> g = torch.Generator().manual_seed(0)
    >>> obs = torch.rand(40, 2, 5, 1, generator=g)
    >>> label = (obs[:, 0].sum((-1, -2)) > obs[:, 1].sum((-1, -2))).float()
    >>> pairs = TensorDict({keys.OBS: obs, keys.PREF_LABEL: label,
    ...                     keys.PREF_MASK: torch.ones(40, dtype=torch.bool)}, [40])
    >>> _ = torch.manual_seed(0)
    >>> trainer = RewardTrainer(RewardEnsemble(1, num_cells=16, depth=1), lr=1e-2, epochs=20, generator=g)
    >>> trainer.train(pairs)["train/accuracy"] > 0.8
    True
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from moprl.models.dynamics import check_positive_int
from moprl.models.normalizer import check_finite_rows
from moprl.models.reward import RewardEnsemble
from moprl.models.sequence_reward import SequenceRewardEnsemble
from moprl.objectives.bradley_terry import _REWARD_MODELS, BradleyTerryLoss, _obs_shape

__all__ = ["RewardTrainer"]


class RewardTrainer:
    """Bradley-Terry training of every ensemble member on its own bootstrap resample (or on every pair).

    Each call to :meth:`train` drops the skipped pairs (mask False), holds out
    ``holdout_fraction`` of the answered pairs for evaluation, draws for every
    member a bootstrap resample (with replacement, of the training-set size;
    with ``bootstrap=False`` every member trains on every training pair, in its
    own order, so the members differ by their initial weights and minibatches),
    and runs ``epochs`` passes of minibatches of ``batch_size`` pairs. At each
    step member ``k`` sees only its own minibatch
    (:class:`~moprl.objectives.BradleyTerryLoss` with
    ``per_member_batches=True``), so the members are trained independently.
    The Adam optimiser is kept across calls (:meth:`state_dict` /
    :meth:`load_state_dict` for checkpoints).

    Args:
        reward_model: the ensemble to train.
        lr: Adam learning rate (authors: 2e-4).
        batch_size: pairs per member per step (authors: 10).
        epochs: passes over each member's resample per call.
        l2_penalty: weight of the penalty on squared outputs.
        weight_decay: Adam weight decay.
        holdout_fraction: answered pairs held out for ``eval/accuracy`` (in ``[0, 1)``).
        label_noise: the chance in ``[0, 1)`` that the fit assumes an answer is random
            (:class:`~moprl.objectives.BradleyTerryLoss`; 0: plain Bradley-Terry).
        generator: the generator of the split, the resamples and the minibatch order.
        bootstrap: each member on its own bootstrap resample (``True``, the default) or on
            every training pair (``False``: with few labels a resample leaves out about a
            third of them).

    Examples:
        >>> from moprl.models import RewardEnsemble
        >>> trainer = RewardTrainer(RewardEnsemble(2, num_cells=8, depth=1))
        >>> sorted(trainer.state_dict())
        ['num_updates', 'optimizer']
    """

    def __init__(
        self,
        reward_model: RewardEnsemble | SequenceRewardEnsemble,
        lr: float = 2e-4,
        batch_size: int = 10,
        epochs: int = 50,
        l2_penalty: float = 0.0,
        weight_decay: float = 0.0,
        holdout_fraction: float = 0.0,
        generator: torch.Generator | None = None,
        label_noise: float = 0.0,
        bootstrap: bool = True,
    ) -> None:
        if not isinstance(reward_model, _REWARD_MODELS):
            raise ValueError(
                f"reward_model must be a RewardEnsemble or SequenceRewardEnsemble, got {type(reward_model).__name__}"
            )
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        check_positive_int(batch_size, "batch_size")
        check_positive_int(epochs, "epochs")
        if not l2_penalty >= 0:
            raise ValueError(f"l2_penalty must be >= 0, got {l2_penalty}")
        if not weight_decay >= 0:
            raise ValueError(f"weight_decay must be >= 0, got {weight_decay}")
        if not 0.0 <= holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction must be in [0, 1), got {holdout_fraction}")
        self.reward_model = reward_model
        self.lr = lr
        self.batch_size = batch_size
        self.epochs = epochs
        self.l2_penalty = l2_penalty
        self.weight_decay = weight_decay
        self.holdout_fraction = holdout_fraction
        self.generator = generator
        self.bootstrap = bool(bootstrap)
        self.loss = BradleyTerryLoss(reward_model, l2_penalty=l2_penalty, per_member_batches=True,
                                     label_noise=label_noise)
        self.eval_loss = BradleyTerryLoss(reward_model, l2_penalty=0.0, label_noise=label_noise)
        self.optimizer = torch.optim.Adam(reward_model.parameters(), lr=lr, weight_decay=weight_decay)
        self.num_updates = 0

    def set_keys(self, **kwargs: Any) -> None:
        """Change the pairs' keys (``obs``, ``action``, ``label``, ``mask``) of both losses."""
        self.loss.set_keys(**kwargs)
        self.eval_loss.set_keys(**kwargs)

    # -------------------------------------------------------------- data
    def _tensors(self, pairs: TensorDictBase) -> dict[str, torch.Tensor]:
        """Read obs/action/label/mask as tensors with a leading pair dim ``[N]``."""
        if not isinstance(pairs, TensorDictBase):
            raise TypeError(f"pairs must be a TensorDictBase, got {type(pairs).__name__}")
        k = self.loss.tensor_keys
        obs = pairs.get(k.obs, None)
        if obs is None:
            raise KeyError(f"the pairs have no key {k.obs!r}")
        obs_shape = _obs_shape(self.reward_model)
        if obs.ndim != 3 + len(obs_shape) or obs.shape[1] != 2 or tuple(obs.shape[3:]) != obs_shape:
            raise ValueError(
                f"{k.obs!r} must be shaped [N, 2, H, {', '.join(map(str, obs_shape))}], got {tuple(obs.shape)}"
            )
        n, horizon = obs.shape[0], obs.shape[2]
        # uint8 frames stay uint8 (the model scales them): no float copy of the whole data set
        out = {"obs": obs if len(obs_shape) > 1 and obs.dtype == torch.uint8 else obs.float()}
        if self.reward_model.uses_action:
            action = pairs.get(k.action, None)
            if action is None:
                raise KeyError(f"the pairs have no key {k.action!r}")
            out["action"] = action.float()
        out["label"] = self.loss._read_pair_vector(
            pairs, k.label, obs.shape[:1], horizon, torch.float32
        ).float()
        out["mask"] = self.loss._read_pair_vector(pairs, k.mask, obs.shape[:1], horizon, torch.bool)
        answered = out["mask"]
        check_finite_rows(**{repr(name): v[answered] for name, v in out.items() if name != "mask"})
        return {name: v[answered] for name, v in out.items()} | {
            "num_skipped": torch.tensor(n - int(answered.sum()))
        }

    def _td(self, t: dict[str, torch.Tensor], idx: torch.Tensor) -> TensorDict:
        k = self.loss.tensor_keys
        content = {
            k.obs: t["obs"][idx],
            k.label: t["label"][idx],
            k.mask: torch.ones(idx.shape, dtype=torch.bool),
        }
        if "action" in t:
            content[k.action] = t["action"][idx]
        return TensorDict(content, batch_size=idx.shape)

    # ------------------------------------------------------------- train
    def train(self, pairs: TensorDictBase) -> dict[str, float]:
        """Train every member on its own bootstrap resample of ``pairs``.

        Args:
            pairs: ``N`` pairs: obs ``[N, 2, H, obs_dim]`` (``[N, 2, H, *obs_shape]`` for a
                sequence reward) (+ action), label
                ``[N]`` in {0, 0.5, 1}, mask ``[N]`` bool. The tensordict's
                batch may be ``[N]`` or ``[N, 2, H]``.

        Returns:
            ``train/loss`` (BT + L2, summed over members, mean over the last
            epoch), ``train/accuracy`` (ensemble accuracy on the training
            pairs), ``train/num_pairs``, and with a held-out split
            ``eval/loss`` and ``eval/accuracy``.
        """
        t = self._tensors(pairs)
        n = t["obs"].shape[0]
        if n == 0:
            raise ValueError("no answered pairs to train on (every pair is masked)")
        perm = torch.randperm(n, generator=self.generator)
        n_hold = int(round(self.holdout_fraction * n))
        if n_hold >= n:
            n_hold = n - 1
        hold_idx, train_idx = perm[:n_hold], perm[n_hold:]
        n_train = train_idx.numel()
        num_members = self.reward_model.num_members
        # one bootstrap resample per member, fixed for this call (or every pair for every member)
        boot = (train_idx[torch.randint(n_train, (num_members, n_train), generator=self.generator)]
                if self.bootstrap else train_idx.expand(num_members, n_train))

        self.reward_model.train()
        last_epoch_loss = math.nan
        for _ in range(self.epochs):
            orders = torch.stack(
                [boot[m][torch.randperm(n_train, generator=self.generator)] for m in range(num_members)]
            )
            total, steps = 0.0, 0
            for i in range(0, n_train, self.batch_size):
                idx = orders[:, i : i + self.batch_size]  # [E, b]
                out = self.loss(self._td(t, idx))
                loss = out["loss_bt"] + out["loss_l2"]
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                self.num_updates += 1
                total += float(loss.detach())
                steps += 1
            last_epoch_loss = total / steps
        self.reward_model.eval()
        metrics = {
            "train/loss": last_epoch_loss,
            "train/accuracy": self._accuracy_and_loss(t, train_idx)[0],
            "train/num_pairs": float(n_train),
        }
        if n_hold > 0:
            acc, loss = self._accuracy_and_loss(t, hold_idx)
            metrics["eval/accuracy"] = acc
            metrics["eval/loss"] = loss
        return metrics

    @torch.no_grad()
    def _accuracy_and_loss(self, t: dict[str, torch.Tensor], idx: torch.Tensor) -> tuple[float, float]:
        out = self.eval_loss(self._td(t, idx))
        return float(out["accuracy"]), float(out["loss_bt"])

    @torch.no_grad()
    def evaluate(self, pairs: TensorDictBase) -> dict[str, float]:
        """Ensemble accuracy and BT loss on ``pairs`` (answered ones only; ties count in the loss only).

        Returns:
            ``eval/accuracy``, ``eval/loss`` and ``eval/num_pairs``.
        """
        t = self._tensors(pairs)
        n = t["obs"].shape[0]
        if n == 0:
            return {"eval/accuracy": math.nan, "eval/loss": 0.0, "eval/num_pairs": 0.0}
        was_training = self.reward_model.training
        self.reward_model.eval()
        acc, loss = self._accuracy_and_loss(t, torch.arange(n))
        self.reward_model.train(was_training)
        return {"eval/accuracy": acc, "eval/loss": loss, "eval/num_pairs": float(n)}

    # ------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The optimiser's state and the update count (the model saves itself)."""
        return {"optimizer": self.optimizer.state_dict(), "num_updates": self.num_updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = int(state["num_updates"])
