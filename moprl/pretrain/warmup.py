"""A collector policy whose first steps are held random actions (a warm-up), then a learned policy's.

TorchRL's collectors take uniform random actions for their first ``init_random_frames``
(``env.rand_action``), one draw per step. On a small arena a uniform walk stays near the start;
:class:`HeldRandomWarmup` draws through :class:`~moprl.pretrain.exploration.HeldRandomPolicy`
instead, so that each draw is held for ``repeat`` steps and the same steps travel further. Give
it to the collector in place of the policy, with ``init_random_frames=0``, and call
:meth:`~HeldRandomWarmup.restart` once the collector is built: TorchRL's collector calls its policy
once while it is built, to learn the policy's outputs, and that call is no step.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> from torchrl.data import Bounded
    >>> from moprl.pretrain.warmup import HeldRandomWarmup
    >>> actor = TensorDictModule(lambda o: torch.zeros(2), in_keys=["observation"], out_keys=["action"])
    >>> pi = HeldRandomWarmup(actor, Bounded(-1.0, 1.0, shape=(2,)), frames=4, repeat=2, episode_length=4)
    >>> acts = [pi(TensorDict({"observation": torch.zeros(2)}, []))["action"] for _ in range(5)]
    >>> bool((acts[0] == acts[1]).all()), bool((acts[1] == acts[2]).all()), bool((acts[4] == 0).all())
    (True, False, True)
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from moprl import keys
from moprl.pretrain.exploration import HeldRandomPolicy

__all__ = ["HeldRandomWarmup"]


class HeldRandomWarmup(TensorDictModuleBase):
    """``policy``'s outputs with held random actions for the first ``frames`` steps, then ``policy``'s own.

    During the warm-up the policy still runs, so every step carries the same keys (the collector's
    buffers are built from them); only the action is replaced. The hold restarts every
    ``episode_length`` steps, at each episode's start (the collector gathers whole episodes).

    Args:
        policy: the learned policy (a ``TensorDictModuleBase``); its ``in_keys``/``out_keys`` are this module's.
        action_spec: the spec the random actions are drawn from (the env's action spec).
        frames: warm-up steps (>= 0; 0: ``policy`` from the first step).
        repeat: steps each random draw is held for (>= 1; 1: one draw per step, as TorchRL's warm-up).
        episode_length: steps per episode, where the hold restarts (>= 1).
        action_key: where the action goes.
    """

    def __init__(self, policy: TensorDictModuleBase, action_spec: TensorSpec, frames: int, repeat: int,
                 episode_length: int, action_key: str = keys.ACTION) -> None:
        for name, value, low in (("frames", frames, 0), ("repeat", repeat, 1), ("episode_length", episode_length, 1)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        super().__init__()
        self.policy = policy
        self.in_keys, self.out_keys = list(policy.in_keys), list(policy.out_keys)
        self.random = HeldRandomPolicy(action_spec, action_key=action_key, repeat=repeat)
        self.frames, self.episode_length, self.action_key = frames, episode_length, action_key
        self.steps = 0

    def restart(self) -> None:
        """Counts the next call as the warm-up's first step (and starts a new hold)."""
        self.steps = 0
        self.random.reset()

    @property
    def frames_left(self) -> int:
        """Warm-up steps still to take."""
        return max(0, self.frames - self.steps)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        if self.steps < self.frames:
            if self.steps % self.episode_length == 0:
                self.random.reset()
            tensordict.set(self.action_key, self.random(tensordict.empty()).get(self.action_key))
        self.steps += 1
        return tensordict
