"""Checkpoint and exact resume of the PEBBLE loop.

:class:`ResumablePEBBLE` is the part of :class:`~moprl.baselines.pebble.PEBBLE`
that writes and reads its checkpoints, in MoP-RL's format
(:class:`~moprl.algorithms.checkpoint.CheckpointDir`: one atomic folder per
checkpoint, a manifest of sizes and digests, a ``LATEST`` marker, a fallback
past damaged ones). A checkpoint holds:

* the counters (episodes, env steps, queries, labels, reward updates, SAC updates);
* the SAC agent (actor, critics, target critics, temperature, the three Adam states);
* the reward ensemble (with its input normaliser) and its trainer's Adam state;
* the unsupervised phase's state: the running mean/std of the state entropy
  and every state the k-NN estimate compares with;
* every labelled pair the reward is fitted on;
* the replay buffer (every transition with its learned reward) and, with a
  recent-episode query pool, that pool's buffer;
* every generator the loop draws from (the replay and segment samplers', the
  reward trainer's, the labeler's), which of them the shared storage samples
  with, and torch's, numpy's and Python's global RNG states.

The env is made anew at a resume with ``seed = env_seed + episode`` (the
per-episode seeding of :class:`~moprl.envs.episode_seed.EpisodeSeed` makes
its starts those of the uninterrupted run), and the collector's random
warm-up is shortened by the steps already taken. So a run killed after
checkpoint ``k`` and resumed goes on exactly as the uninterrupted run
(one process, the same thread count): ``tests/test_pebble_resume.py``.

Labels are never lost: the dataset is written as each session's labels
arrive. Labels written after the checkpoint (a session that ran before the
kill) stay in the dataset, join the reward's training set and count towards
the budget.

Examples:
    >>> from moprl.baselines.pebble_resume import ResumablePEBBLE
    >>> sorted(n for n in vars(ResumablePEBBLE) if not n.startswith("_"))
    ['resume', 'save_checkpoint', 'state_dict']
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from moprl import keys
from moprl.algorithms.checkpoint import CheckpointDir
from moprl.algorithms.resume import host_rng_state, set_host_rng_state

__all__ = ["ResumablePEBBLE"]

_PAIR_KEYS = (keys.OBS, keys.ACTION, keys.PREF_LABEL, keys.PREF_MASK)


class ResumablePEBBLE:
    """Checkpoints of a loop that owns the attributes :class:`~moprl.baselines.pebble.PEBBLE` sets.

    A mixin with no state of its own beyond ``resumed_from`` and ``_host_rng_to_restore``.
    """

    # ------------------------------------------------------------ generators
    def _generators(self) -> dict[str, torch.Generator]:
        """Every generator whose stream the loop draws from, by owner."""
        owners = {"reward_trainer": self.reward_trainer, "labeler": self.labeler}
        gens = {name: g for name, owner in owners.items()
                if isinstance(g := getattr(owner, "generator", None), torch.Generator)}
        gens.update(self._sampler_rngs)
        return gens

    def _storage_rng_owner(self) -> str | None:
        """Which sampler generator the main storage draws its SAC minibatches with (TorchRL sets the
        storage's generator to that of the last buffer made on it)."""
        used = self.buffer.storage._rng
        return next((name for name, g in self._sampler_rngs.items() if g is used), None)

    # ----------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume, as plain containers (``weights_only``-loadable)."""
        pairs = torch.cat(self._pairs, 0).select(*_PAIR_KEYS).to_dict() if self._pairs else None
        return {
            "episode": self.episode,
            "env_steps": self.env_steps,
            "num_queries": self.num_queries,
            "num_labels": self.num_labels,
            "num_reward_updates": self.num_reward_updates,
            "labels_in_dataset": len(self.dataset) if self.dataset is not None else 0,
            "agent": self.agent.state_dict(),
            "reward_model": self.reward_model.state_dict(),
            "reward_trainer": self.reward_trainer.state_dict(),
            "entropy_stats": self.entropy_stats.state_dict(),
            "states": self._states,
            "pairs": pairs,
            "num_pairs": int(sum(p.batch_size[0] for p in self._pairs)),
            "rng": {"generators": {name: g.get_state() for name, g in self._generators().items()},
                    "storage_rng": self._storage_rng_owner(),
                    "host": self._host_rng_to_restore or host_rng_state()},
        }

    def _buffers(self) -> dict[str, Any]:
        out = {"transitions": self.buffer}
        if self.segments.storage is not self.buffer.storage:  # a recent-episode query pool of its own
            out["query_pool"] = self.segments
        return {name: rb for name, rb in out.items() if len(rb) > 0}

    def save_checkpoint(self) -> None:
        """Writes a checkpoint atomically (see :class:`~moprl.algorithms.checkpoint.CheckpointDir`)."""
        if self.checkpoints is None:
            raise RuntimeError("no checkpoint_dir was given")
        self.checkpoints.save(self.episode, self.state_dict(), buffers=self._buffers())

    def resume(self) -> bool:
        """Restores the latest checkpoint, if any (damaged ones are moved aside and the next newest used).

        Call it before the first :meth:`train_episode`. Labels the dataset holds
        beyond the checkpoint's are kept, join the reward's training set and
        count towards the query budget.

        Returns:
            Whether a checkpoint was found.

        Raises:
            NoValidCheckpointError: there are checkpoints, but none loads.
            RuntimeError: the loop has already collected an episode.
        """
        if self.checkpoints is None:
            return False
        if self.collector is not None:
            raise RuntimeError("resume() must come before the first train_episode()")

        def read_buffers(_state: dict, path) -> None:
            CheckpointDir.load_buffer(path, "transitions", self.buffer)
            if self.segments.storage is not self.buffer.storage:
                CheckpointDir.load_buffer(path, "query_pool", self.segments)

        state, path = self.checkpoints.load_latest(check=read_buffers, set_aside=True)
        if state is None:
            return False
        self.resumed_from = path
        self.episode, self.env_steps = int(state["episode"]), int(state["env_steps"])
        self.num_queries, self.num_labels = int(state["num_queries"]), int(state["num_labels"])
        self.num_reward_updates = int(state["num_reward_updates"])
        self.agent.load_state_dict(state["agent"])
        self.reward_model.load_state_dict(state["reward_model"])
        self.reward_trainer.load_state_dict(state["reward_trainer"])
        self.entropy_stats.load_state_dict(state["entropy_stats"])
        self._states = state["states"]
        self._pairs = [] if state["pairs"] is None else [
            TensorDict(state["pairs"], batch_size=[int(state["num_pairs"])])]
        if self.dataset is not None and len(self.dataset) > int(state["labels_in_dataset"]):
            extra = self.dataset.as_tensordict()[int(state["labels_in_dataset"]):].select(*_PAIR_KEYS)
            self._pairs.append(extra)
            self.num_queries += extra.batch_size[0]
            self.num_labels += int(extra.get(keys.PREF_MASK).sum())
        rng = state["rng"]
        # TorchRL's loads() gives each loaded buffer a generator of its own: wire the loop's back
        self.buffer.set_rng(self._sampler_rngs["buffer"])
        self.segments.set_rng(self._sampler_rngs["segments"])
        if rng["storage_rng"] is not None:
            self.buffer.storage._rng = self._sampler_rngs[rng["storage_rng"]]
        gens = self._generators()
        missing = sorted(set(gens) - set(rng["generators"]))
        if missing:
            raise ValueError(f"the checkpoint holds no state for the generators {missing}; was it written by "
                             "a run with another set-up?")
        for name, g in gens.items():
            g.set_state(rng["generators"][name])
        # the host RNGs go on from the checkpoint once the collector is made (its set-up draws from
        # them, as the uninterrupted run's did before its first episode)
        self._host_rng_to_restore = rng["host"]
        return True

    def _restore_host_rng(self) -> None:
        if self._host_rng_to_restore is not None:
            set_host_rng_state(self._host_rng_to_restore)
            self._host_rng_to_restore = None
