"""Domains: one object per task family, and the registry that names them.

:class:`Domain` is the protocol (see :mod:`moprl.domains.base`); each module
holds one domain and registers it in :data:`DOMAINS` when imported:
:class:`~moprl.domains.maze.MazeLowDim` (``"maze_lowdim"``),
:class:`~moprl.domains.maze_image.MazeImage` (``"maze_image"``),
:class:`~moprl.domains.itch.ItchScratch` (``"itch"``) and
:class:`~moprl.domains.hopper.HopperBackflip` (``"hopper"``). Adding a domain
is one module like these, one recipe config file and its tests
(``docs/domains.md``).
"""

from __future__ import annotations

from moprl.domains.base import DOMAINS, Domain, DomainRegistry, get_domain, make_domain, register_domain
from moprl.domains.hopper import HopperBackflip
from moprl.domains.itch import ItchScratch
from moprl.domains.maze import MazeLayout, MazeLowDim
from moprl.domains.maze_image import MazeImage

__all__ = [
    "DOMAINS",
    "Domain",
    "DomainRegistry",
    "HopperBackflip",
    "ItchScratch",
    "MazeImage",
    "MazeLayout",
    "MazeLowDim",
    "get_domain",
    "make_domain",
    "register_domain",
]
