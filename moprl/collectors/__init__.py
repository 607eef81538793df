"""Collectors: real transitions and planner candidates into TorchRL replay buffers."""

from __future__ import annotations

from moprl.collectors.distributed import (
    BACKENDS,
    CandidateSink,
    EmittingCandidateRecorder,
    WorkerIdTransform,
    make_planning_collector,
    push_planner_weights,
)
from moprl.collectors.model_starts import ModelStartCandidates, select_pairs, spread_indices
from moprl.collectors.planning import CandidateRecorder, PlanningCollector

__all__ = [
    "BACKENDS",
    "CandidateRecorder",
    "CandidateSink",
    "EmittingCandidateRecorder",
    "ModelStartCandidates",
    "PlanningCollector",
    "WorkerIdTransform",
    "make_planning_collector",
    "push_planner_weights",
    "select_pairs",
    "spread_indices",
]
