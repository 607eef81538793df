"""TorchRL ``LossModule`` objectives of moprl's learned models."""

from __future__ import annotations

from moprl.objectives.bradley_terry import BradleyTerryLoss
from moprl.objectives.dynamics import DynamicsLoss

__all__ = ["BradleyTerryLoss", "DynamicsLoss"]
