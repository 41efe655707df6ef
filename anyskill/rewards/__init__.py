"""Reward models that score the humanoid against a text instruction (issue 4)."""

from .offline_scorer import (MINILM_PACKAGE, HashingEmbedder, MiniLMEncoder, MiniLMNotInstalled, OfflineScorer,
                             TextEmbedder, minilm_available, minilm_model_dir)  # fmt: skip
from .pose_captioner import BODY_NAMES, Phrase, PoseCaptioner, PoseQuantities, pose_quantities

__all__ = ["MINILM_PACKAGE", "HashingEmbedder", "MiniLMEncoder", "MiniLMNotInstalled", "OfflineScorer", "TextEmbedder",
           "minilm_available", "minilm_model_dir", "BODY_NAMES", "Phrase", "PoseCaptioner", "PoseQuantities",
           "pose_quantities"]  # fmt: skip
