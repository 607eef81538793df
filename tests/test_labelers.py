"""Tests for moprl.preferences.labelers (SyntheticLabeler and the Labeler interface)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.envs.ground_truth import maze_reward
from moprl.preferences.labelers import PERCEIVED_RETURN, Labeler, SyntheticLabeler, myopic_weights


def first_coord(obs: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
    """Per-step reward = the first coordinate of the state."""
    return obs[..., 0]


def pairs_from_rewards(r_first: torch.Tensor, r_second: torch.Tensor) -> TensorDict:
    """Pairs whose per-step reward under ``first_coord`` is given: [N, H] each."""
    obs = torch.stack([r_first, r_second], 1).unsqueeze(-1)  # [N, 2, H, 1]
    return TensorDict({keys.OBS: obs}, batch_size=[obs.shape[0]])


def pairs_with_diff(diffs: torch.Tensor, h: int = 2) -> TensorDict:
    """Pairs whose true-return difference R1 - R2 equals ``diffs``."""
    n = diffs.shape[0]
    first = torch.zeros(n, h)
    first[:, -1] = diffs
    return pairs_from_rewards(first, torch.zeros(n, h))


def test_rational_labels_and_returns():
    pairs = pairs_from_rewards(
        torch.tensor([[1.0, 2.0], [0.0, 0.0]]), torch.tensor([[0.5, 0.5], [1.0, -0.5]])
    )
    lab = SyntheticLabeler(first_coord)
    out = lab.label(pairs)
    assert out[keys.PREF_LABEL].dtype == torch.float32
    assert out[keys.PREF_MASK].dtype == torch.bool
    assert out[keys.PREF_LABEL].tolist() == [1.0, 0.0]
    assert out[keys.PREF_MASK].tolist() == [True, True]
    # the pairs hold the label and mask only; the returns go to the audit record
    assert keys.TRUE_RETURN not in out.keys() and PERCEIVED_RETURN not in out.keys()
    assert set(out.keys()) == {keys.OBS, keys.PREF_LABEL, keys.PREF_MASK}
    audit = lab.pop_audit()
    assert audit.batch_size == (2,) and audit[keys.TRUE_RETURN].tolist() == [[3.0, 1.0], [0.0, 0.5]]
    assert audit[keys.TRUE_RETURN].dtype == torch.float32
    # input not modified in place; obs carried over
    assert keys.PREF_LABEL not in pairs.keys()
    assert torch.equal(out[keys.OBS], pairs[keys.OBS])
    assert lab.source == "synthetic" and lab.labeler_id == "synthetic"
    assert isinstance(lab, Labeler)


def test_skip_mode_counts():
    # |diff| = 0.0, 0.05, 0.1, 0.3, -0.02, -0.5 with threshold 0.1 -> 3 skipped (0.0, 0.05, -0.02)
    diffs = torch.tensor([0.0, 0.05, 0.1, 0.3, -0.02, -0.5])
    lab = SyntheticLabeler(first_coord, mode="skip", threshold=0.1)
    out = lab.label(pairs_with_diff(diffs))
    assert out[keys.PREF_MASK].tolist() == [False, False, True, True, False, True]
    assert out[keys.PREF_LABEL].tolist() == [0.5, 0.5, 1.0, 1.0, 0.5, 0.0]
    assert lab.num_skipped == 3 and lab.num_answered == 3 and lab.num_asked == 6
    # counters accumulate over calls
    lab.label(pairs_with_diff(torch.tensor([0.01, 2.0])))
    assert lab.stats() == {"num_asked": 8, "num_answered": 4, "num_skipped": 4, "num_ties": 0}
    lab.reset_stats()
    assert lab.stats()["num_asked"] == 0


def test_tie_mode_labels_half():
    diffs = torch.tensor([0.0, 0.004, -0.003, 0.006, -1.0])
    lab = SyntheticLabeler(first_coord, mode="tie", threshold=0.005)
    out = lab.label(pairs_with_diff(diffs))
    assert out[keys.PREF_MASK].all()
    assert out[keys.PREF_LABEL].tolist() == [0.5, 0.5, 0.5, 1.0, 0.0]
    assert lab.stats() == {"num_asked": 5, "num_answered": 5, "num_skipped": 0, "num_ties": 3}


def test_zero_threshold_never_skips_exact_tie_is_half():
    lab = SyntheticLabeler(first_coord, mode="skip", threshold=0.0)
    out = lab.label(pairs_with_diff(torch.tensor([0.0, 1e-6])))
    assert out[keys.PREF_MASK].all()
    assert out[keys.PREF_LABEL].tolist() == [0.5, 1.0]
    assert lab.num_skipped == 0 and lab.num_ties == 1


def test_boltzmann_rate_within_tolerance():
    n = 20_000
    beta = 2.0
    diffs = torch.cat([torch.full((n,), 0.5), torch.full((n,), -0.25)])
    lab = SyntheticLabeler(first_coord, beta=beta, generator=0)
    label = lab.label(pairs_with_diff(diffs))[keys.PREF_LABEL]
    for part, d in ((label[:n], 0.5), (label[n:], -0.25)):
        p = 1.0 / (1.0 + math.exp(-beta * d))  # 0.731059 and 0.377541
        sigma = math.sqrt(p * (1 - p) / n)  # ~0.0031 and ~0.0034
        assert abs(part.mean().item() - p) < 4 * sigma
        assert set(part.unique().tolist()) <= {0.0, 1.0}


def test_beta_zero_is_a_coin():
    n = 20_000
    label = SyntheticLabeler(first_coord, beta=0.0, generator=1).label(
        pairs_with_diff(torch.full((n,), 5.0))
    )[keys.PREF_LABEL]
    assert abs(label.mean().item() - 0.5) < 4 * math.sqrt(0.25 / n)


def test_mistake_rate_within_tolerance():
    n = 20_000
    eps = 0.2
    diffs = torch.cat([torch.full((n // 2,), 1.0), torch.full((n // 2,), -1.0)])
    out = SyntheticLabeler(first_coord, eps_mistake=eps, generator=2).label(pairs_with_diff(diffs))
    correct = torch.cat([torch.ones(n // 2), torch.zeros(n // 2)])
    wrong = (out[keys.PREF_LABEL] != correct).float().mean().item()
    assert abs(wrong - eps) < 4 * math.sqrt(eps * (1 - eps) / n)  # sigma ~0.0028
    assert out[keys.PREF_MASK].all()


def test_boltzmann_and_mistakes_combined():
    n = 20_000
    beta, eps, d = 1.0, 0.1, 1.0
    out = SyntheticLabeler(first_coord, beta=beta, eps_mistake=eps, generator=3).label(
        pairs_with_diff(torch.full((n,), d))
    )
    p = 1.0 / (1.0 + math.exp(-beta * d))
    expected = (1 - eps) * p + eps * (1 - p)  # 0.9 * 0.731059 + 0.1 * 0.268941 = 0.684847
    assert abs(out[keys.PREF_LABEL].mean().item() - expected) < 4 * math.sqrt(expected * (1 - expected) / n)


def test_mistakes_do_not_touch_ties_or_skips():
    diffs = torch.tensor([0.0] * 100 + [0.001] * 100)
    out = SyntheticLabeler(first_coord, mode="tie", threshold=0.01, eps_mistake=1.0, generator=0).label(
        pairs_with_diff(diffs)
    )
    assert (out[keys.PREF_LABEL] == 0.5).all() and out[keys.PREF_MASK].all()
    lab = SyntheticLabeler(first_coord, mode="skip", threshold=0.01, eps_mistake=1.0, generator=0)
    out = lab.label(pairs_with_diff(diffs))
    assert (~out[keys.PREF_MASK]).all() and lab.num_skipped == 200


def test_myopic_weighting_hand_case():
    # H = 3, gamma = 0.5: weights [0.25, 0.5, 1.0]
    assert myopic_weights(3, 0.5).tolist() == [0.25, 0.5, 1.0]
    first = torch.tensor([[4.0, 0.0, 0.0]])  # true return 4.0, perceived 4 * 0.25 = 1.0
    second = torch.tensor([[0.0, 0.0, 1.5]])  # true return 1.5, perceived 1.5 * 1.0 = 1.5
    pairs = pairs_from_rewards(first, second)
    teacher = SyntheticLabeler(first_coord, gamma=0.5)
    myopic = teacher.label(pairs)
    audit = teacher.pop_audit()
    assert audit[keys.TRUE_RETURN].tolist() == [[4.0, 1.5]]
    assert audit[PERCEIVED_RETURN].tolist() == [[1.0, 1.5]]
    assert myopic[keys.PREF_LABEL].tolist() == [0.0]  # the myopic teacher prefers the late reward
    farsighted = SyntheticLabeler(first_coord, gamma=1.0).label(pairs)
    assert farsighted[keys.PREF_LABEL].tolist() == [1.0]
    # the threshold applies to the perceived difference (0.5 here, 2.5 undiscounted)
    lab = SyntheticLabeler(first_coord, gamma=0.5, mode="skip", threshold=0.6)
    assert lab.label(pairs)[keys.PREF_MASK].tolist() == [False]


def test_maze_reward_on_imagined_states():
    h = 4
    at_goal = torch.tensor([0.25, -0.25]).expand(h, 2)
    at_start = torch.tensor([-0.2, 0.2]).expand(h, 2)
    obs = torch.stack([torch.stack([at_start, at_goal]), torch.stack([at_goal, at_start])])  # [2, 2, H, 2]
    pairs = TensorDict({keys.OBS: obs, keys.ACTION: torch.zeros(2, 2, h, 2)}, [2])
    lab = SyntheticLabeler(maze_reward, mode="tie", threshold=0.005)
    out = lab.label(pairs)
    assert out[keys.PREF_LABEL].tolist() == [0.0, 1.0]
    assert lab.pop_audit()[keys.TRUE_RETURN][0, 1].item() == pytest.approx(0.0)


def test_action_passed_to_reward_fn():
    seen = {}

    def action_reward(obs, action):
        seen["action"] = action
        return -action.pow(2).sum(-1)

    act = torch.zeros(3, 2, 5, 2)
    act[:, 0] = 1.0  # first trajectory has costly actions
    pairs = TensorDict({keys.OBS: torch.zeros(3, 2, 5, 2), keys.ACTION: act}, [3])
    out = SyntheticLabeler(action_reward).label(pairs)
    assert seen["action"] is not None and seen["action"].shape == (3, 2, 5, 2)
    assert out[keys.PREF_LABEL].tolist() == [0.0, 0.0, 0.0]


def test_seeded_reproducible():
    diffs = torch.linspace(-1, 1, 500)
    a = SyntheticLabeler(first_coord, beta=1.0, eps_mistake=0.1, generator=5).label(pairs_with_diff(diffs))
    b = SyntheticLabeler(first_coord, beta=1.0, eps_mistake=0.1, generator=5).label(pairs_with_diff(diffs))
    assert torch.equal(a[keys.PREF_LABEL], b[keys.PREF_LABEL])


def test_reward_fn_shape_error():
    lab = SyntheticLabeler(lambda o, a: o.sum((-1, -2)))
    with pytest.raises(ValueError, match=r"\[N, 2, H\]"):
        lab.label(pairs_with_diff(torch.zeros(2)))


def test_pairs_layout_errors():
    lab = SyntheticLabeler(first_coord)
    with pytest.raises(ValueError, match=keys.OBS):
        lab.label(TensorDict({keys.OBS: torch.zeros(3, 3, 2, 1)}, [3]))
    with pytest.raises(KeyError, match=keys.OBS):
        lab.label(TensorDict({"other": torch.zeros(3, 2, 2, 1)}, [3]))
    with pytest.raises(ValueError, match="batch"):
        lab.label(TensorDict({keys.OBS: torch.zeros(3, 2, 2, 1)}, [3, 2]))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"mode": "ask"}, "mode"),
        ({"threshold": -1.0}, "threshold"),
        ({"beta": -0.1}, "beta"),
        ({"eps_mistake": 1.5}, "eps_mistake"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": 1.1}, "gamma"),
        ({"labeler_id": ""}, "labeler_id"),
        ({"generator": "x"}, "generator"),
    ],
)
def test_constructor_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        SyntheticLabeler(first_coord, **kwargs)


def test_human_style_labeler_interface():
    class PartialHuman(Labeler):
        """Answers the first pair only, as a labeling page might."""

        source = "human"

        def label(self, pairs):
            out = self._prepare(pairs)
            n = out.batch_size[0]
            mask = torch.zeros(n, dtype=torch.bool)
            mask[0] = True
            return self._finish(out, torch.ones(n), mask)

    lab = PartialHuman(labeler_id="alice")
    out = lab(pairs_with_diff(torch.zeros(3)))
    assert out[keys.PREF_MASK].tolist() == [True, False, False]
    assert out[keys.PREF_LABEL].tolist() == [1.0, 0.5, 0.5]  # unanswered labels read 0.5
    assert lab.stats() == {"num_asked": 3, "num_answered": 1, "num_skipped": 2, "num_ties": 0}
    with pytest.raises(TypeError):
        Labeler(labeler_id="x")  # abstract


def test_audit_record_accumulates_in_order_and_is_popped_once():
    lab = SyntheticLabeler(first_coord, mode="skip", threshold=0.1, true_return_key="t", perceived_return_key="p")
    empty = lab.pop_audit()
    assert empty.batch_size == (0,) and empty["t"].shape == (0, 2)
    first, second = pairs_with_diff(torch.tensor([1.0, 0.0625])), pairs_with_diff(torch.tensor([-2.0]))
    for pairs in (first, second):
        out = lab.label(pairs)
        assert set(out.keys()) == {keys.OBS, keys.PREF_LABEL, keys.PREF_MASK}
    audit = lab.pop_audit()
    # one row per pair asked (skipped ones too), in the order they were labelled
    assert audit.batch_size == (3,) and audit["t"][:, 0].tolist() == [1.0, 0.0625, -2.0]
    assert torch.equal(audit["t"], audit["p"])  # gamma = 1: perceived = true
    assert lab.pop_audit().batch_size == (0,)  # handed over once


def test_labels_do_not_depend_on_the_audit_record():
    diffs = torch.linspace(-1, 1, 50)
    a = SyntheticLabeler(first_coord, beta=1.0, eps_mistake=0.1, generator=7)
    b = SyntheticLabeler(first_coord, beta=1.0, eps_mistake=0.1, generator=7)
    la = a.label(pairs_with_diff(diffs))
    a.pop_audit()[keys.TRUE_RETURN].fill_(float("nan"))  # poisoning what was handed over ...
    lb = b.label(pairs_with_diff(diffs))
    assert torch.equal(la[keys.PREF_LABEL], lb[keys.PREF_LABEL])
    assert torch.equal(a.label(pairs_with_diff(diffs))[keys.PREF_LABEL], b.label(pairs_with_diff(diffs))[keys.PREF_LABEL])
    assert not a.pop_audit()[keys.TRUE_RETURN].isnan().any()  # ... touches nothing the labeler keeps


def test_a_human_labeler_has_no_audit_record():
    class Human(Labeler):
        source = "human"

        def label(self, pairs):
            out = self._prepare(pairs)
            return self._finish(out, torch.ones(out.batch_size), torch.ones(out.batch_size, dtype=torch.bool))

    lab = Human(labeler_id="bob")
    lab.label(pairs_with_diff(torch.zeros(2)))
    assert lab.pop_audit() is None
