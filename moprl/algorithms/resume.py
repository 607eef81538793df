"""Checkpoint and exact resume of the MoP-RL loop: what a checkpoint holds, and how a resume restores it.

:class:`ResumableLoop` is the part of :class:`~moprl.algorithms.MoPRL` that
writes and reads its checkpoints: the models, the optimisers, the counters,
every generator the loop draws from and torch's, numpy's and Python's global
RNG states. A run killed after checkpoint ``k`` and resumed goes on exactly as
the uninterrupted run (single backend, same thread count):
``tests/test_resume_exact.py``.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

from moprl.algorithms.checkpoint import CheckpointDir, NoValidCheckpointError

__all__ = ["NoValidCheckpointError", "ResumableLoop", "host_rng_state", "set_host_rng_state"]


def _module_state(module: Any) -> dict[str, Any] | None:
    return None if module is None else module.state_dict()


def host_rng_state() -> dict[str, Any]:
    """torch's, numpy's and Python's global RNG states, as ``weights_only``-loadable containers."""
    name, keys_, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"name": name, "keys": torch.from_numpy(keys_.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": {"version": version, "internal": list(internal), "gauss_next": gauss_next},
    }


def set_host_rng_state(state: dict[str, Any]) -> None:
    """Restores what :func:`host_rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))


class ResumableLoop:
    """Checkpoints of a loop that owns the attributes :class:`~moprl.algorithms.MoPRL` sets.

    A mixin: it reads the loop's models, trainers, buffers, counters and
    generators, and has no state of its own beyond ``_rng_to_restore`` (the
    generator states to apply once the collector exists).
    """

    # ----------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume, as plain containers."""
        return {
            "episode": self.episode,
            "real_episodes": self.real_episodes,
            "env_steps": self.env_steps,
            "model_steps": self.model_steps,
            "counters": dict(self._counters),
            "reward_model": self.reward_model.state_dict(),
            "reward_trainer": self.reward_trainer.state_dict(),
            "rnd": _module_state(self.rnd),
            "dynamics": _module_state(self.dynamics),
            "dynamics_trainer": self.dynamics_trainer.state_dict() if self.dynamics_update_every else None,
            "rnd_optimizer": None if self.rnd is None else self.rnd.optimizer.state_dict(),
            "rng": self._rng_state(),
            "num_labels_at_checkpoint": len(self.dataset),
            "queries_asked": self._queries_asked,
            "pairs_at_last_fit": self._pairs_at_last_fit,
        }

    def _generators(self) -> dict[str, torch.Generator]:
        """Every generator whose stream the loop draws from, by owner (shared ones once per owner)."""
        owners = {"t_keep": self, "planner": self.planner, "query": self.query_selector, "labeler": self.labeler,
                  "reward_trainer": self.reward_trainer, "dynamics_trainer": self.dynamics_trainer}
        return {name: g for name, owner in owners.items()
                if isinstance(g := getattr(owner, "generator", None), torch.Generator)}

    def _rng_state(self) -> dict[str, Any]:
        """The generators' and the host RNGs' states (a pending restore, if the collector is not made yet)."""
        if self._rng_to_restore is not None:
            return self._rng_to_restore
        return {"generators": {name: g.get_state() for name, g in self._generators().items()},
                "host": host_rng_state()}

    def _set_rng_state(self, state: dict[str, Any]) -> None:
        gens = self._generators()
        missing = sorted(set(gens) - set(state["generators"]))
        if missing:
            raise ValueError(f"the checkpoint holds no state for the generators {missing}; was it written by "
                             "a run with another set-up?")
        for name, g in gens.items():
            g.set_state(state["generators"][name])
        set_host_rng_state(state["host"])

    def save_checkpoint(self) -> None:
        """Writes a checkpoint atomically (see :class:`CheckpointDir`)."""
        if self.checkpoints is None:
            raise RuntimeError("no checkpoint_dir was given")
        self.checkpoints.save(
            self.episode,
            self.state_dict(),
            buffers={name: rb for name, rb in (("transitions", self.transitions), ("candidates", self.candidates))
                     if len(rb) > 0},
        )

    def resume(self) -> bool:
        """Restores the latest checkpoint, if any. Labels in the dataset are kept.

        Labels written after the checkpoint (by an episode that crashed before it
        finished) stay in the dataset and count towards the query budget.

        A checkpoint that does not load (a cut ``state.pt``, a damaged buffer
        folder) is moved aside, kept, and the next newest one is used; see
        :attr:`resumed_from` and ``self.checkpoints.skipped``. The generators,
        the host RNGs and the optimisers are restored too, so that the resumed
        run goes on exactly as the uninterrupted one (single backend, same
        thread count).

        Returns:
            Whether a checkpoint was found.

        Raises:
            NoValidCheckpointError: there are checkpoints, but none loads.
        """
        if self.checkpoints is None:
            return False

        def read_buffers(_state: dict, path) -> None:
            CheckpointDir.load_buffer(path, "transitions", self.transitions)
            CheckpointDir.load_buffer(path, "candidates", self.candidates)

        state, path = self.checkpoints.load_latest(check=read_buffers, set_aside=True)
        if state is None:
            return False
        self.resumed_from = path
        self.episode = int(state["episode"])
        self.real_episodes = int(state.get("real_episodes", self.episode))
        self.env_steps = int(state["env_steps"])
        self.model_steps = int(state["model_steps"])
        self._pairs_at_last_fit = int(state.get("pairs_at_last_fit", -1))
        # checkpoints written before the loop counted its queries: what the dataset holds
        self._queries_asked = int(state.get("queries_asked", self.dataset.counts().get(self.labeler.source, 0)))
        self._counters = {k: int(v) for k, v in state["counters"].items()}
        # checkpoints written before episode ids were counted: the single backend used ids 0..episodes-1
        self._counters.setdefault("next_episode_id", self.real_episodes)
        self.reward_model.load_state_dict(state["reward_model"])
        self.reward_trainer.load_state_dict(state["reward_trainer"])
        if self.rnd is not None and state["rnd"] is not None:
            self.rnd.load_state_dict(state["rnd"])
        if self.dynamics is not None and state["dynamics"] is not None:
            self.dynamics.load_state_dict(state["dynamics"])
        if self.dynamics_update_every and state.get("dynamics_trainer") is not None:
            self.dynamics_trainer.load_state_dict(state["dynamics_trainer"])
        if self.rnd is not None and state.get("rnd_optimizer") is not None:
            self.rnd.optimizer.load_state_dict(state["rnd_optimizer"])
        if "rng" in state:
            # the generators go on from where the checkpoint left them, once the collector is made
            # (its dry run draws from the planner's stream, as it did at the uninterrupted run's start)
            self._rng_to_restore = state["rng"]
            if self._collector is not None:
                self._set_rng_state(self._rng_to_restore)
                self._rng_to_restore = None
        else:  # a checkpoint written before every generator was saved
            self.generator.set_state(state["generator"])
            torch.set_rng_state(state["torch_rng"])
        return True
