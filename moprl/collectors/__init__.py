"""Collectors: real transitions and planner candidates into TorchRL replay buffers."""

from __future__ import annotations

from moprl.collectors.planning import CandidateRecorder, PlanningCollector

__all__ = ["CandidateRecorder", "PlanningCollector"]
