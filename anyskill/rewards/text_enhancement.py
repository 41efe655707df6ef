"""Text enhancement: filter, de-duplicate, score and rewrite instructions into short pose descriptions.

AnySkill rewrites a user's instruction with an LLM into one static pose ("kick" -> "left leg
forward, right leg retreats"), because a vision-language reward scores a single frame. No LLM is
at hand here, so the rewrite uses what the offline scorer already knows: each clause is matched by
the sentence encoder to the posecode phrases and to the activity lexicon. A clause close to an
activity ("swing a golf club") becomes that activity's posecode phrases ("holding both hands
together off to one side, twisting the shoulders away from the hips, leaning forward"); a clause
that names a pose itself ("raise your left arm") is kept as written; a clause close to neither
("with style") is dropped. The ``score`` in [0, 1] says how much of the instruction maps to
posecodes (the mean over clauses of each clause's best cosine, rescaled), so a list of
instructions can be ranked and the ones the reward cannot see filtered out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import torch

from .instruction_text import OPPOSITE, named_directions, split_clauses
from .offline_scorer import OfflineScorer

__all__ = ["EnhancedText", "enhance_instructions"]


@dataclass
class EnhancedText:
    """One instruction after enhancement; ``kept`` is False with a ``reason`` when it was filtered."""

    original: str
    text: str  # the rewrite ("" when nothing of it maps to a pose)
    score: float  # pose content in [0, 1]
    kept: bool
    reason: str | None = None
    duplicate_of: int | None = None  # index of the earlier instruction it repeats

    def as_dict(self) -> dict:
        return asdict(self)


def _clause_rewrite(scorer: OfflineScorer, clause: str, emb: torch.Tensor, whole_dirs: list[str],
                    pose_threshold: float, max_phrases: int) -> tuple[str, float]:  # fmt: skip
    """(rewrite of one clause, its best cosine to a posecode or an activity)."""
    pose_cos = float((emb @ scorer.phrase_embeddings.T).max())
    act_cos, k = (float(v) for v in scorer.best_activity(emb[None])) if scorer.activities else (-1.0, 0)
    if act_cos >= scorer.activity_threshold and act_cos >= pose_cos:
        dirs = named_directions(clause) or whole_dirs
        names, out = scorer.captioner.phrases, []
        for code in scorer.activities[int(k)]["posecodes"]:
            side = scorer.captioner.directions[names.index(code)]
            if side is not None and any(OPPOSITE[d] == side for d in dirs):
                continue  # the text names the other side
            if side is not None and not dirs and any(scorer.captioner.directions[names.index(c)] == OPPOSITE[side] for c in out):
                continue  # no side named: one side of a left/right pair is enough
            out.append(code)
        return ", ".join(out[:max_phrases]), act_cos
    if pose_cos >= pose_threshold:
        return clause.strip(), pose_cos
    return "", max(pose_cos, act_cos)


@torch.no_grad()
def enhance_instructions(texts: Sequence[str], scorer: OfflineScorer | None = None, *, pose_threshold: float = 0.45,
                         min_score: float = 0.2, duplicate_cosine: float = 0.92, max_words: int = 25,
                         max_phrases: int = 3) -> list[EnhancedText]:  # fmt: skip
    """Enhance every instruction of ``texts`` (in order).

    Filtered (``kept`` False): empty texts, texts over ``max_words`` words (a single pose needs few),
    texts whose ``score`` is under ``min_score`` (no clause maps to a pose), and rewrites within
    cosine ``duplicate_cosine`` of an earlier kept one (``duplicate_of``). ``pose_threshold`` is the
    cosine a clause needs to a posecode phrase to be kept as written; activities use the scorer's
    ``activity_threshold``. Scores rescale a clause's best cosine c as (c - 0.2) / 0.8, clipped to [0, 1].
    """
    scorer = scorer if scorer is not None else OfflineScorer()
    out: list[EnhancedText] = []
    kept_emb: list[tuple[int, torch.Tensor]] = []
    for original in texts:
        words = original.split()
        if not words:
            out.append(EnhancedText(original, "", 0.0, False, "empty"))
            continue
        if len(words) > max_words:
            out.append(EnhancedText(original, "", 0.0, False, f"longer than {max_words} words"))
            continue
        clauses = split_clauses(original)
        embs = scorer.text_embeddings(clauses)
        whole = named_directions(original)
        parts, cos = zip(*(_clause_rewrite(scorer, c, e, whole, pose_threshold, max_phrases) for c, e in zip(clauses, embs)))
        score = sum(min(max((c - 0.2) / 0.8, 0.0), 1.0) for c in cos) / len(cos)
        text = ", ".join(dict.fromkeys(p for p in parts if p))
        if not text or score < min_score:
            out.append(EnhancedText(original, text, round(score, 3), False, "names no pose the scorer knows"))
            continue
        e = scorer.text_embeddings([text])[0]
        dup = next((i for i, prev in kept_emb if float(e @ prev) >= duplicate_cosine), None)
        if dup is not None:
            out.append(EnhancedText(original, text, round(score, 3), False, f"repeats instruction {dup}", dup))
            continue
        kept_emb.append((len(out), e))
        out.append(EnhancedText(original, text, round(score, 3), True))
    return out
