"""Training of the dynamics model from a replay buffer of real transitions.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.models import DynamicsModel, DynamicsTrainer
    >>> g = torch.Generator().manual_seed(0)
    >>> obs, act = torch.rand(200, 2, generator=g), torch.rand(200, 2, generator=g) - 0.5
    >>> data = TensorDict({keys.OBS: obs, keys.ACTION: act, keys.NEXT_OBS: obs + 0.1 * act}, [200])
    >>> model = DynamicsModel(2, 2, num_cells=32, depth=2)
    >>> trainer = DynamicsTrainer(model, epochs=20, batch_size=32, generator=g)
    >>> metrics = trainer.train(data)
    >>> metrics["val/one_step_rmse"] < metrics["val/zero_delta_rmse"]
    True
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import ReplayBuffer

from moprl.models.dynamics import DynamicsModel, check_positive_int
from moprl.models.normalizer import check_features, check_finite_rows
from moprl.objectives.dynamics import DynamicsLoss

__all__ = ["DynamicsTrainer", "read_all"]

logger = logging.getLogger(__name__)

_EVAL_CHUNK = 8192


def read_all(data: ReplayBuffer | TensorDictBase) -> TensorDictBase:
    """Every item of a replay buffer (or a tensordict) as an in-memory tensordict with one batch dim.

    Args:
        data: a TorchRL replay buffer (any storage) or a tensordict.

    Returns:
        A tensordict with batch ``[N]`` (leading dims of the storage flattened).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> read_all(TensorDict({"x": torch.zeros(3, 4, 2)}, [3, 4])).batch_size
        torch.Size([12])
    """
    if isinstance(data, ReplayBuffer):
        if len(data) == 0:
            raise ValueError("the replay buffer is empty")
        td = data[:]
    elif isinstance(data, TensorDictBase):
        td = data
    else:
        raise TypeError(f"expected a ReplayBuffer or a TensorDictBase, got {type(data).__name__}")
    if td.batch_dims == 0:
        raise ValueError("the transitions need at least one batch dim")
    td = td.reshape(-1) if td.batch_dims > 1 else td
    return td.to_tensordict() if not isinstance(td, TensorDict) or td.is_memmap() else td


class DynamicsTrainer:
    """Fit a :class:`~moprl.models.DynamicsModel` to real transitions.

    :meth:`train` reads every transition ``(obs, action, next obs)`` (keys from
    the model), refuses rows with NaN or inf (with their count), fits the
    model's normaliser on the training split, splits train/validation
    (``1 - val_fraction`` / ``val_fraction``, shuffled with ``generator``),
    trains with AdamW on :class:`~moprl.objectives.DynamicsLoss` and stops
    early when the validation loss has not improved for ``patience`` epochs,
    restoring the best weights. The optimiser is kept across calls.

    The authors used lr 1e-3, 100 epochs, batch 32 (Maze). Batch 32 over 27k
    transitions costs ~850 steps an epoch; on a few CPU cores a larger batch
    (256) with the same lr converges in far less wall time, and the
    benchmark uses it.

    Args:
        model: the model to train.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        epochs: the maximum number of epochs.
        batch_size: minibatch size.
        val_fraction: the held-out fraction in ``[0, 1)``; 0 disables early stopping.
        patience: epochs without validation improvement before stopping.
        generator: the generator of the split and the minibatch order.
        progress: called as ``progress(epoch, metrics)`` after every epoch.
        restart: every :meth:`train` call starts from freshly drawn weights (seeded from
            ``generator``) and a fresh optimiser, instead of fine-tuning the last fit; the
            normaliser is refitted either way.
        val_horizon: ``None`` (default): the validation split is drawn anew over transitions at
            every call and scored by the one-step loss. An int ``H >= 1``: the split holds whole
            trajectories (runs of rows where each row's observation is the previous row's next
            observation), the same ones at every call (a trajectory's draw does not change as
            data arrives), and it is scored by the ``H``-step open-loop mean squared error from
            every start that leaves ``H`` steps, in original units: what a planner's rollouts
            see. The weights the call starts from compete with every epoch, so a refit that
            does not lower that error leaves the model as it was (``train/best_epoch`` -1).

    Examples:
        >>> from moprl.models import DynamicsModel
        >>> trainer = DynamicsTrainer(DynamicsModel(2, 2, num_cells=8, depth=1), epochs=1)
        >>> trainer.batch_size
        32
    """

    def __init__(
        self,
        model: DynamicsModel,
        lr: float = 1e-3,
        weight_decay: float = 1e-4,
        epochs: int = 100,
        batch_size: int = 32,
        val_fraction: float = 0.1,
        patience: int = 5,
        generator: torch.Generator | None = None,
        progress: Callable[[int, dict], None] | None = None,
        restart: bool = False,
        val_horizon: int | None = None,
    ) -> None:
        if not isinstance(model, DynamicsModel):
            raise ValueError(f"model must be a DynamicsModel, got {type(model).__name__}")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        if not weight_decay >= 0:
            raise ValueError(f"weight_decay must be >= 0, got {weight_decay}")
        check_positive_int(epochs, "epochs")
        check_positive_int(batch_size, "batch_size")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        check_positive_int(patience, "patience")
        if val_horizon is not None:
            check_positive_int(val_horizon, "val_horizon")
            if not val_fraction > 0:
                raise ValueError("val_horizon needs a validation split: val_fraction > 0")
        self.model = model
        self.lr = lr
        self.weight_decay = weight_decay
        self.epochs = epochs
        self.batch_size = batch_size
        self.val_fraction = val_fraction
        self.patience = patience
        self.generator = generator
        self.progress = progress
        self.restart = bool(restart)
        self.val_horizon = val_horizon
        # the seed of the trajectory split: drawn once, so a trajectory keeps its side at every call
        self._split_seed = (int(torch.randint(2**62, (1,), generator=generator))
                            if val_horizon is not None else None)
        self.loss_module = DynamicsLoss(model)
        self.loss_module.set_keys(obs=model.obs_key, action=model.action_key, next_obs=model.out_key)
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)

    # -------------------------------------------------------------- data
    def _tensors(
        self, data: ReplayBuffer | TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        td = read_all(data)
        m = self.model
        out = []
        for key, dim in ((m.obs_key, m.obs_dim), (m.action_key, m.action_dim), (m.out_key, m.obs_dim)):
            value = td.get(key, None)
            if value is None:
                raise KeyError(f"the transitions have no key {key!r}")
            check_features(value, key, dim)
            out.append(value.reshape(-1, dim).float())
        obs, act, nxt = out
        check_finite_rows(**{repr(m.obs_key): obs, repr(m.action_key): act, repr(m.out_key): nxt})
        return obs, act, nxt

    def _batch(self, obs: torch.Tensor, act: torch.Tensor, nxt: torch.Tensor) -> TensorDict:
        m = self.model
        return TensorDict({m.obs_key: obs, m.action_key: act, m.out_key: nxt}, batch_size=[obs.shape[0]])

    @torch.no_grad()
    def _evaluate(self, obs: torch.Tensor, act: torch.Tensor, nxt: torch.Tensor) -> dict[str, float]:
        n = obs.shape[0]
        loss_sum, sq_sum, zero_sum = 0.0, 0.0, 0.0
        for i in range(0, n, _EVAL_CHUNK):
            o, a, x = obs[i : i + _EVAL_CHUNK], act[i : i + _EVAL_CHUNK], nxt[i : i + _EVAL_CHUNK]
            loss_sum += float(self.loss_module(self._batch(o, a, x))["loss_dynamics"]) * o.shape[0]
            pred, _ = self.model.predict(o, a)
            sq_sum += float((pred - x).pow(2).sum())
            zero_sum += float((o - x).pow(2).sum())
        denom = n * self.model.obs_dim
        return {
            "loss": loss_sum / n,
            "one_step_rmse": math.sqrt(sq_sum / denom),
            "zero_delta_rmse": math.sqrt(zero_sum / denom),
        }

    # ------------------------------------------------------------- train
    def train(self, buffer: ReplayBuffer | TensorDictBase) -> dict[str, float]:
        """Train on every transition in ``buffer`` (see the class docstring).

        Args:
            buffer: a replay buffer or tensordict of transitions.

        Returns:
            ``train/loss`` (mean over the best epoch), ``val/loss``,
            ``val/one_step_rmse`` (original units), ``val/zero_delta_rmse``
            (predicting no change), ``train/epochs`` and ``train/best_epoch``;
            with ``val_horizon`` also ``val/open_loop_rmse`` (the ``val_horizon``-step
            open-loop error that chose the weights). Without a validation split the
            ``val/`` figures are computed on the training data.
        """
        obs, act, nxt = self._tensors(buffer)
        if self.restart:
            self._restart()
        n = obs.shape[0]
        windows = None
        if self.val_horizon is None:
            perm = torch.randperm(n, generator=self.generator)
            n_val = int(round(self.val_fraction * n))
            if self.val_fraction > 0 and n_val == 0 and n > 1:
                n_val = 1
            val_idx, train_idx = perm[:n_val], perm[n_val:]
        else:
            val_idx, train_idx, windows = self._trajectory_split(obs, nxt)
            n_val = val_idx.numel()
        if train_idx.numel() == 0:
            raise ValueError(
                f"{n} transitions leave nothing to train on with val_fraction={self.val_fraction}"
            )
        t_obs, t_act, t_nxt = obs[train_idx], act[train_idx], nxt[train_idx]
        v_obs, v_act, v_nxt = (obs[val_idx], act[val_idx], nxt[val_idx]) if n_val else (t_obs, t_act, t_nxt)
        if windows is None:
            def score() -> float:
                return self._evaluate(v_obs, v_act, v_nxt)["loss"]
            best_val, best_state = math.inf, None
        else:
            def score() -> float:
                return self._open_loop_mse(obs, act, nxt, windows)
            # the weights this call starts from (with their normaliser) are a candidate too
            best_val = score() if self.model.input_normalizer.fitted else math.inf
            best_state = copy.deepcopy(self.model.state_dict()) if math.isfinite(best_val) else None
        self.model.fit_normalizer(t_obs, t_act, t_nxt)
        best_epoch, best_train, epoch = self._epochs(t_obs, t_act, t_nxt, score, best_val, best_state,
                                                     early_stop=bool(n_val))
        self.model.eval()
        val = self._evaluate(v_obs, v_act, v_nxt)
        out = {
            "train/loss": best_train,
            "val/loss": val["loss"],
            "val/one_step_rmse": val["one_step_rmse"],
            "val/zero_delta_rmse": val["zero_delta_rmse"],
            "train/epochs": float(epoch + 1),
            "train/best_epoch": float(best_epoch),
        }
        if windows is not None:
            out["val/open_loop_rmse"] = math.sqrt(score())
        return out

    def _epochs(self, t_obs, t_act, t_nxt, score, best_val, best_state, early_stop):
        """The epochs of one call; the best-scoring weights are restored. Returns
        ``(best epoch (-1: the starting weights), its train loss, the last epoch)``."""
        self.model.train()
        best_epoch, best_train, since_best = -1, math.nan, 0
        n_train = t_obs.shape[0]
        epoch = -1
        for epoch in range(self.epochs):
            order = torch.randperm(n_train, generator=self.generator)
            total, count = 0.0, 0
            for i in range(0, n_train, self.batch_size):
                idx = order[i : i + self.batch_size]
                loss = self.loss_module(self._batch(t_obs[idx], t_act[idx], t_nxt[idx]))["loss_dynamics"]
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                total += float(loss.detach()) * idx.numel()
                count += idx.numel()
            train_loss = total / count
            self.model.eval()
            val_loss = score()
            self.model.train()
            metrics = {"train/loss": train_loss, "val/loss": val_loss, "epoch": epoch}
            if self.progress is not None:
                self.progress(epoch, metrics)
            logger.debug("dynamics epoch %d: %s", epoch, metrics)
            if val_loss < best_val:
                best_val, best_epoch, best_train = val_loss, epoch, train_loss
                best_state = copy.deepcopy(self.model.state_dict())
                since_best = 0
            else:
                since_best += 1
                if early_stop and since_best >= self.patience:
                    break
        if best_state is not None:
            self.model.load_state_dict(best_state)
        self.model.eval()
        return best_epoch, best_train, epoch

    def _trajectory_split(self, obs: torch.Tensor, nxt: torch.Tensor):
        """Whole trajectories to validation (``val_fraction`` of them, by a draw fixed per trajectory
        index), and the ``[W, val_horizon]`` row windows of the validation trajectories."""
        n, h = obs.shape[0], self.val_horizon
        cont = torch.zeros(n, dtype=torch.bool)
        cont[1:] = (obs[1:] == nxt[:-1]).all(-1)
        seg = torch.cumsum(~cont, 0) - 1  # each row's trajectory index
        draws = torch.rand(int(seg[-1]) + 1, generator=torch.Generator().manual_seed(self._split_seed))
        val_rows = draws[seg] < self.val_fraction
        if not val_rows.any():  # too few trajectories for the fraction: the last one
            val_rows = seg == seg[-1]
        starts = torch.arange(max(n - h + 1, 0))
        ok = (seg[starts] == seg[starts + h - 1]) & val_rows[starts]
        windows = starts[ok].unsqueeze(1) + torch.arange(h)
        if windows.shape[0] == 0:
            raise ValueError(f"no validation trajectory has {h} steps (val_horizon={h})")
        return val_rows.nonzero().squeeze(1), (~val_rows).nonzero().squeeze(1), windows

    @torch.no_grad()
    def _open_loop_sq(self, start: torch.Tensor, actions: torch.Tensor, targets: torch.Tensor,
                      generator: torch.Generator | None = None) -> float:
        """Summed squared error of the model's open-loop rollouts from ``start`` ``[B, obs]`` under
        ``actions`` ``[B, H, act]`` against ``targets`` ``[B, H, obs]`` (original units)."""
        s, sq = start.float(), 0.0
        for t in range(actions.shape[1]):
            s, _ = self.model.predict(s, actions[:, t].float(), generator=generator)
            sq += float((s - targets[:, t].float()).pow(2).sum())
        return sq

    def _open_loop_mse(self, obs, act, nxt, windows: torch.Tensor) -> float:
        """Mean squared ``H``-step open-loop error over ``windows`` (rows ``[W, H]``), original units."""
        total = 0.0
        for i in range(0, windows.shape[0], _EVAL_CHUNK):
            w = windows[i : i + _EVAL_CHUNK]
            total += self._open_loop_sq(obs[w[:, 0]], act[w], nxt[w])
        return total / (windows.numel() * self.model.obs_dim)

    def _restart(self) -> None:
        """Fresh weights (torch's default initialisation, seeded from the trainer's generator) and optimiser."""
        seed = int(torch.randint(2**62, (1,), generator=self.generator))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for module in self.model.modules():
                if module is not self.model and hasattr(module, "reset_parameters"):
                    module.reset_parameters()
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=self.lr, weight_decay=self.weight_decay)

    def state_dict(self) -> dict[str, Any]:
        """The optimiser's state (the model saves itself), for checkpoints of online refits."""
        out = {"optimizer": self.optimizer.state_dict()}
        if self._split_seed is not None:
            out["split_seed"] = self._split_seed
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.optimizer.load_state_dict(state["optimizer"])
        if self._split_seed is not None and "split_seed" in state:
            self._split_seed = int(state["split_seed"])

    @torch.no_grad()
    def open_loop_rmse(
        self,
        trajectories: TensorDictBase,
        horizon: int,
        generator: torch.Generator | None = None,
    ) -> float:
        """H-step open-loop error on whole trajectories, in original units.

        From each trajectory's first observation, the model is rolled out for
        ``horizon`` steps with the recorded actions, feeding back its own
        predictions. The RMSE is taken over trajectories, steps and features
        against the recorded next observations.

        Args:
            trajectories: batch ``[N, T]`` (``T >= horizon``) with the model's
                observation, action and next-observation keys.
            horizon: the number of steps.
            generator: used by ``propagation="random"``.

        Returns:
            The RMSE.
        """
        check_positive_int(horizon, "horizon")
        if trajectories.batch_dims != 2:
            raise ValueError(f"trajectories must have batch [N, T], got {list(trajectories.batch_size)}")
        if trajectories.batch_size[1] < horizon:
            raise ValueError(
                f"horizon={horizon} exceeds the trajectories' length {trajectories.batch_size[1]}"
            )
        m = self.model
        obs = trajectories.get(m.obs_key)
        act = trajectories.get(m.action_key)
        nxt = trajectories.get(m.out_key)
        check_features(obs, m.obs_key, m.obs_dim, min_batch_dims=2)
        check_features(act, m.action_key, m.action_dim, min_batch_dims=2)
        check_features(nxt, m.out_key, m.obs_dim, min_batch_dims=2)
        was_training = m.training
        m.eval()
        sq = self._open_loop_sq(obs[:, 0], act[:, :horizon], nxt[:, :horizon], generator)
        m.train(was_training)
        return math.sqrt(sq / (obs.shape[0] * horizon * m.obs_dim))
