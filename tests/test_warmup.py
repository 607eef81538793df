"""HeldRandomWarmup: held random actions inside the spec for the warm-up steps, then the policy's own."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded

from moprl.pretrain.warmup import HeldRandomWarmup


def _actor():
    return TensorDictModule(lambda o: torch.full((2,), 0.5) + 0 * o, in_keys=["observation"], out_keys=["action"])


def test_warm_up_actions_are_held_inside_the_spec_then_the_policy_acts():
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    pi = HeldRandomWarmup(_actor(), spec, frames=9, repeat=3, episode_length=6)
    acts = [pi(TensorDict({"observation": torch.zeros(2)}, []))["action"] for _ in range(12)]
    assert all(spec.is_in(a) for a in acts)
    for start in (0, 3, 6):  # held for three steps, then a new draw
        assert torch.equal(acts[start], acts[start + 1]) and torch.equal(acts[start], acts[start + 2])
        assert not torch.equal(acts[start + 2], acts[start + 3])
    assert all(torch.equal(a, torch.full((2,), 0.5)) for a in acts[9:]) and pi.frames_left == 0
    assert pi.in_keys == ["observation"] and pi.out_keys == ["action"]


def test_the_hold_restarts_at_each_episode_start():
    torch.manual_seed(0)
    pi = HeldRandomWarmup(_actor(), Bounded(-1.0, 1.0, shape=(2,)), frames=8, repeat=3, episode_length=4)
    acts = [pi(TensorDict({"observation": torch.zeros(2)}, []))["action"] for _ in range(8)]
    assert torch.equal(acts[2], acts[0]) and not torch.equal(acts[3], acts[2])  # a new draw at step 3
    assert not torch.equal(acts[4], acts[3]) and torch.equal(acts[5], acts[4])  # episode 2 starts at step 4


@pytest.mark.parametrize("kwargs, name", [({"frames": -1}, "frames"), ({"repeat": 0}, "repeat"),
                                          ({"episode_length": 0}, "episode_length")])
def test_bad_arguments_are_refused(kwargs, name):
    opts = dict(frames=2, repeat=2, episode_length=2) | kwargs
    with pytest.raises(ValueError, match=name):
        HeldRandomWarmup(_actor(), Bounded(-1.0, 1.0, shape=(2,)), **opts)
