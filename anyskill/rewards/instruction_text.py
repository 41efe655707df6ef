"""Reading an instruction before it is matched to posecodes: clauses and the directions they name.

A sentence encoder gives one vector per text, so a compound instruction ("balance on your left
leg with arms spread") is matched to whichever part dominates it. Splitting it into clauses and
matching each one lets every body part it names count. Sentence encoders also barely separate
"left" from "right", so the side words are read off the text instead.
"""

from __future__ import annotations

import re

__all__ = ["OPPOSITE", "check_instruction", "split_clauses", "signed_clauses", "named_directions", "named_vertical", "mirror_sides"]

OPPOSITE = {"left": "right", "right": "left", "forward": "backward", "backward": "forward"}
_DIRECTION_WORDS = {"left": {"left"}, "right": {"right"}, "forward": {"forward", "forwards", "ahead", "front"},
                    "backward": {"backward", "backwards", "back"}}  # fmt: skip
_VERTICAL_WORDS = {"up": {"up", "upward", "upwards", "overhead", "above", "high", "higher", "sky", "ceiling", "raise",
                          "raised", "raising", "lift", "lifted", "lifting", "wave", "waves", "waving", "waved"},
                   "down": {"down", "downward", "downwards", "floor", "ground", "low", "lower", "lowered"}}  # fmt: skip
_OFF_THE_GROUND = re.compile(r"\boff the (ground|floor)\b")
_UP_AND_DOWN = re.compile(r"\b(up and down|down and up)\b")  # back and forth, not a height
_UP_COMPOUND = re.compile(r"\b[a-z]+-(up|down)s?\b")  # "push-up", "sit-ups", "touch-down": nouns, not directions
_PUNCT = re.compile(r"[,;:.!?]")  # always a clause boundary
_LINK = re.compile(r"\b(and|or|but|while|then|with|whilst|without)\b")  # a boundary unless a single word follows
_NEGATION_START = re.compile(r"(?:please\s+)?(?:try\s+)?(?:do\s+not|don'?t|never|not|no|avoid|without)\b\s*(?:to\b\s*)?(?:ever\b\s*)?",
                             re.IGNORECASE)  # a clause that starts so rules out what follows ("try not to fall")


def check_instruction(text: str, count_tokens=None, context: int | None = None, model: str = "the text encoder") -> None:
    """Refuse an empty text, and one longer than ``model`` reads (``count_tokens(text)`` tokens
    against ``context``), which would otherwise be cut silently; the error names the text."""
    if not text or not text.strip():
        raise ValueError("the instruction text is empty")
    if count_tokens is not None and context is not None:
        n = count_tokens(text)
        if n > context:
            raise ValueError(f"text {text[:40]!r}... has {n} tokens, more than {model}'s context of {context}")


def _words(text: str) -> list[str]:
    return "".join(c if c.isalpha() else " " for c in text.lower()).split()


def split_clauses(text: str) -> list[str]:
    """Clauses of an instruction: split at punctuation, at "with", "while", "then", "but" and at
    "and" / "or", except where what follows the word is a single word, which stays with the clause
    before it ("hands and knees", "up and down", "a tennis smash with arm"). What a text rules out
    is dropped: the clause after "without" ("shuffle sideways without turning") and clauses that
    start with a negation ("..., don't bend your knees"); a sentence encoder would match them to
    the very posecodes they exclude (:func:`signed_clauses` keeps them, marked). A text that only
    rules things out is returned whole."""
    return [c for c, negated in signed_clauses(text) if not negated] or [text]


def signed_clauses(text: str) -> list[tuple[str, bool]]:
    """(clause, negated) for each clause of :func:`split_clauses`'s split, in order, the ruled-out ones
    included with their negation taken off ("don't bend your knees" -> ("bend your knees", True),
    "... without turning" -> ("turning", True)), so a scorer can count them against the pose."""
    out = []
    for part in _PUNCT.split(text):
        pieces = _LINK.split(part)  # [clause, link word, clause, ...]
        merged: list[list] = []  # [clause, negated]
        for i in range(0, len(pieces), 2):
            p = pieces[i].strip()
            negation = _NEGATION_START.match(p.replace("\u2019", "'"))
            if i > 0 and pieces[i - 1] == "without":
                merged.append([p, True])  # a single word after it stays in the ruled-out clause
            elif negation:
                merged.append([p[negation.end():].strip(), True])
            elif merged and len(_words(p)) < 2:
                merged[-1][0] = f"{merged[-1][0]} {pieces[i - 1]} {p}".strip()
            else:
                merged.append([p, False])
        out += [(c, neg) for c, neg in merged if _words(c)]
    return out


def named_directions(text: str) -> list[str]:
    """Directions the text names without their opposite ("left" xor "right", "forward" xor "backward").

    "back" counts as backward only as a movement word, not as the body part ("arch your back")."""
    words = _words(text)
    named = set()
    for d, ws in _DIRECTION_WORDS.items():
        for i, w in enumerate(words):
            if w in ws and not (w == "back" and i > 0 and words[i - 1] in {"your", "the", "his", "her", "my", "a"}):
                named.add(d)
    return [d for d in named if OPPOSITE[d] not in named]


def named_vertical(text: str) -> str | None:
    """"up" or "down" where the text names one and not the other ("hands up", "sit down"; "off the
    ground" and waving are up; "push-up" and "up and down" name none), else None. Sentence encoders
    put "hands up" next to "hands on the ground", and "wave hands" next to "hands touching the floor"."""
    words = set(_words(_OFF_THE_GROUND.sub(" up ", _UP_COMPOUND.sub(" ", _UP_AND_DOWN.sub(" ", text.lower())))))
    named = [d for d, ws in _VERTICAL_WORDS.items() if words & ws]
    return named[0] if len(named) == 1 else None


_SIDE = re.compile(r"\b(left|right)\b", re.IGNORECASE)


def mirror_sides(text: str) -> str:
    """The text with "left" and "right" swapped (whole words, keeping their case): the mirror image's words."""
    def swap(m: re.Match) -> str:
        word = m.group(0)
        other = OPPOSITE[word.lower()]
        return other.upper() if word.isupper() else other.capitalize() if word[0].isupper() else other

    return _SIDE.sub(swap, text)
