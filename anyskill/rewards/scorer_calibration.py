"""A per-posecode correction of the offline scorer, fitted to the labelled (frame, instruction) sets.

The scorer's hand-written parts (posecode thresholds, the weight of each posecode in the agent
feature, one relevance threshold for every posecode) were tuned by eye, one miss at a time. Two
small vectors fix what is systematic in what is left: how much each posecode counts in the agent
feature (``log_weight``: its weight times exp(log_weight)), and how readily MiniLM's match of a text
to each posecode counts (``text_bias``, added to the posecode's z-score before the threshold; MiniLM
puts some posecodes near many texts and others near few). A posecode and its mirror image share
their two numbers (the captioner is left/right symmetric, and stays so), fitted on the 421 pairs
with an L2 pull to zero (no change), settings chosen by leave-one-set-out cross-validation
(``scripts/fit_scorer_calibration.py``, which writes :data:`~.offline_scorer.CALIBRATION_PATH`).

The loss is the one CLIP was trained with: within each labelled set, a softmax over the set's
instructions for each frame, and over its frames for each instruction (temperature ``tau``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping, Sequence

import torch
from torch import Tensor

from ..atomic_io import read_json_entry

__all__ = ["load_calibration", "fit_calibration", "calibration_record", "mirror_groups"]


def load_calibration(source: str | Path | Mapping, phrases: Sequence[str]) -> tuple[Tensor, Tensor]:
    """(log_weight, text_bias), each (P,) in ``phrases``' order, from a calibration file or dict.

    Posecodes the file does not name get 0 (no change: e.g. a scene's object phrases); a name the
    captioner does not have means the file is stale, and is refused by name."""
    try:
        where, table = read_json_entry(source, "posecodes", dict, "scorer calibration")
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{e} (calibration=None scores without one)") from None
    unknown = sorted(set(table) - set(phrases))
    if unknown:
        raise ValueError(f"{where}: posecodes the captioner does not have: {unknown[:5]} "
                         f"(refit with scripts/fit_scorer_calibration.py)")  # fmt: skip
    out = torch.zeros(2, len(phrases))
    for j, name in enumerate(phrases):
        entry = table.get(name, {})
        for i, key in enumerate(("log_weight", "text_bias")):
            value = entry.get(key, 0.0)
            if not isinstance(value, (int, float)) or value != value:
                raise ValueError(f"{where}: posecodes[{name!r}].{key} must be a number, got {value!r}")
            out[i, j] = float(value)
    return out[0], out[1]


def mirror_groups(phrases: Sequence[str]) -> Tensor:
    """(P,) group index shared by each posecode and its mirror image ("... left arm ..." and "... right
    arm ..."), so a fitted calibration stays left/right symmetric as the captioner is."""
    def key(name: str) -> str:
        return re.sub(r"\b(left|right)\b", "<side>", name)

    keys = list(dict.fromkeys(key(n) for n in phrases))
    return torch.tensor([keys.index(key(n)) for n in phrases])


def _set_loss(scorer, active: Tensor, terms: Sequence[tuple[Tensor, Tensor]], log_weight: Tensor, bias: Tensor,
              tau: float) -> Tensor:  # fmt: skip
    agent = scorer.features_from_activations(active, scorer.base_weights * log_weight.exp())
    text = torch.stack([scorer.clause_vector(emb, keep, bias) for emb, keep in terms])
    text = torch.nn.functional.normalize(text, dim=-1, eps=1e-8)
    sim = agent @ text.T / tau
    target = torch.arange(sim.shape[0], device=sim.device)
    return torch.nn.functional.cross_entropy(sim, target) + torch.nn.functional.cross_entropy(sim.T, target)


def fit_calibration(scorer, sets: Mapping[str, tuple[Tensor, Sequence[str]]], *, l2: float = 0.03, tau: float = 0.1,
                    steps: int = 300, lr: float = 0.03) -> tuple[Tensor, Tensor, list[float]]:  # fmt: skip
    """Fit (log_weight, text_bias) on labelled sets {name: (activations (K, P), K instructions)}.

    ``scorer`` is an :class:`~.offline_scorer.OfflineScorer` in posecode space (its prior applies; its own
    calibration, if any, does not: the fit starts from the captioner's weights and no text bias);
    ``activations`` are its captioner's for each set's frames, row i labelled with instruction i.
    Mirror-image posecodes share their values (:func:`mirror_groups`). Full-batch Adam from zero, so
    the result is deterministic. Returns the two vectors and the loss at each step."""
    if scorer.space != "posecode":
        raise ValueError("the calibration is fitted in posecode space")
    groups = mirror_groups(scorer.captioner.phrases).to(scorer.device)
    G = int(groups.max()) + 1
    w_group = torch.zeros(G, device=scorer.device, requires_grad=True)
    b_group = torch.zeros(G, device=scorer.device, requires_grad=True)
    opt = torch.optim.Adam([w_group, b_group], lr=lr)
    data = [(a.to(scorer.device).float(), [scorer.clause_terms(t) for t in texts]) for a, texts in sets.values()]
    history = []
    for _ in range(steps):
        log_weight, bias = w_group[groups], b_group[groups]
        loss = sum(_set_loss(scorer, a, terms, log_weight, bias, tau) for a, terms in data)
        loss = loss / len(sets) + l2 * (log_weight.square().sum() + bias.square().sum())
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
    return w_group.detach()[groups], b_group.detach()[groups], history


def calibration_record(phrases: Sequence[str], log_weight: Tensor, text_bias: Tensor, **about) -> dict:
    """The JSON object :func:`load_calibration` reads (``about``: how it was fitted, kept as is)."""
    table = {name: {"log_weight": round(float(w), 4), "text_bias": round(float(b), 4)}
             for name, w, b in zip(phrases, log_weight.tolist(), text_bias.tolist())}  # fmt: skip
    return {**about, "posecodes": table}
