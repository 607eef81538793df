"""Preference machinery: query selection, labelers, the persisted dataset, the reward trainer."""

from __future__ import annotations

from moprl.preferences.dataset import SOURCES, PreferenceDataset
from moprl.preferences.image_labeler import ImageMazeLabeler
from moprl.preferences.labelers import Labeler, SyntheticLabeler, myopic_weights
from moprl.preferences.query import QuerySelector, bald_scores, disagreement_scores
from moprl.preferences.trainer import RewardTrainer

__all__ = [
    "SOURCES",
    "ImageMazeLabeler",
    "Labeler",
    "PreferenceDataset",
    "QuerySelector",
    "RewardTrainer",
    "SyntheticLabeler",
    "bald_scores",
    "disagreement_scores",
    "myopic_weights",
]
