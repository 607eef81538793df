"""Agents built from TorchRL parts, shared by the library and the baselines: SAC.

:class:`SACAgent` is used by RND-driven exploration
(:func:`moprl.pretrain.exploration.collect_rnd_sac`) and by the PEBBLE baseline
(:class:`moprl.baselines.PEBBLE`).

Examples:
    >>> from torchrl.data import Bounded
    >>> from moprl.agents import SACAgent
    >>> SACAgent(2, Bounded(-1.0, 1.0, shape=(2,)), num_cells=8, depth=1).num_updates
    0
"""

from __future__ import annotations

from moprl.agents.sac import SACAgent, make_actor, make_qvalue

__all__ = ["SACAgent", "make_actor", "make_qvalue"]
