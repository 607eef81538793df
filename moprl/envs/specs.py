"""Spec pieces shared by moprl's own envs.

Examples:
    >>> from moprl.envs.specs import time_limit_done_spec
    >>> sorted(time_limit_done_spec().keys())
    ['done', 'terminated', 'truncated']
"""

from __future__ import annotations

import torch
from torchrl.data import Categorical, Composite

from moprl import keys

__all__ = ["time_limit_done_spec"]


def time_limit_done_spec() -> Composite:
    """``done``, ``terminated`` and ``truncated`` flags ``[1]`` (bool) of an env that only ends at its horizon."""
    return Composite(
        {k: Categorical(2, shape=(1,), dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}
    )
