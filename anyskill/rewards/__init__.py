"""Reward models that score the humanoid against a text: CLIP on renders, the offline pose scorer, reward variants."""

from .offline_scorer import (MINILM_PACKAGE, HashingEmbedder, MiniLMEncoder, MiniLMNotInstalled, OfflineScorer,
                             TextEmbedder, minilm_available, minilm_model_dir)  # fmt: skip
from .pose_captioner import BODY_NAMES, Phrase, PoseCaptioner, PoseQuantities, pose_quantities
from .select import SCORER_KINDS, build_scorer
from .variants import VARIANTS, make_text_reward

__all__ = ["MINILM_PACKAGE", "HashingEmbedder", "MiniLMEncoder", "MiniLMNotInstalled", "OfflineScorer", "TextEmbedder",
           "minilm_available", "minilm_model_dir", "BODY_NAMES", "Phrase", "PoseCaptioner", "PoseQuantities",
           "pose_quantities", "SCORER_KINDS", "build_scorer", "VARIANTS", "make_text_reward"]  # fmt: skip
