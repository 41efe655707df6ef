"""Text rewards from agent and text features, for the ablation table; chosen by name.

Every variant maps agent features (N, D) and one text feature (D,) (both from the same model:
CLIP or the offline scorer) to a reward per world (N,). Stateful variants keep per-world
history and forget it for reset worlds (``reset(mask)``, a (N,) bool mask).

- ``cosine`` (ours): cos(f_agent, f_text);
- ``projection`` (VLM-RMs, Rocamonde et al. 2023): 1 - 1/2 ||(a P + (1 - a) I)(f_agent - f_text)||^2 with P the
  projection onto the direction from a baseline prompt's feature to the text's;
- ``clip_s`` (CLIPScore, Hessel et al. 2021): w * max(cos, 0), w = 2.5;
- ``avgpool`` (VideoCLIP-like): cos of the mean of the agent's last ``window`` features;
- ``velocity_bonus``: cos + w_vel * min(|root horizontal speed| / v_ref, 1);
- ``ground_prior`` (offline scorer only): cos against the text feature with each ground-posture posecode
  (:data:`GROUND_POSTURES`) the text does not ask for set to -eps |f_text|: a text that names no lying,
  sitting, kneeling or crawling asks to stay on the feet (the scorer as shipped gives a humanoid lying on its
  back with its arms towards the sky 41.6 for "raise two arms", above standing with the arms forward, 26.2).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["Cosine", "Projection", "ClipS", "AvgPool", "VelocityBonus", "GroundPrior", "GROUND_POSTURES", "VARIANTS",
           "ground_posecodes", "with_ground_prior", "make_text_reward"]

GROUND_POSTURES = ("kneeling on the floor", "sitting on the floor", "in a push-up position", "lying on the floor",
                   "on hands and knees")
"""The offline scorer's posecodes (canonical phrases) of a body on the ground, for ``ground_prior``."""


def _cos(agent: Tensor, text: Tensor) -> Tensor:
    return F.normalize(agent, dim=-1) @ F.normalize(text, dim=-1)


class Cosine:
    """cos(f_agent, f_text)."""

    def __call__(self, agent: Tensor, text: Tensor, *, root_lin_vel: Tensor | None = None) -> Tensor:
        return _cos(agent, text)

    def reset(self, mask: Tensor) -> None:
        pass


class Projection(Cosine):
    """VLM-RMs' goal-baseline projection reward; ``baseline`` is the feature (D,) of a neutral prompt."""

    def __init__(self, baseline: Tensor, alpha: float = 0.5):
        self.baseline, self.alpha = F.normalize(baseline, dim=-1), alpha

    def __call__(self, agent: Tensor, text: Tensor, *, root_lin_vel: Tensor | None = None) -> Tensor:
        g = F.normalize(text, dim=-1)
        d = F.normalize(g - self.baseline.to(g), dim=-1)
        x = F.normalize(agent, dim=-1) - g
        along = (x @ d)[:, None] * d
        y = self.alpha * along + (1.0 - self.alpha) * x
        return 1.0 - 0.5 * y.pow(2).sum(-1)


class ClipS(Cosine):
    """CLIPScore: w * max(cos, 0)."""

    def __init__(self, weight: float = 2.5):
        self.weight = weight

    def __call__(self, agent: Tensor, text: Tensor, *, root_lin_vel: Tensor | None = None) -> Tensor:
        return self.weight * _cos(agent, text).clamp_min(0.0)


class AvgPool(Cosine):
    """cos of the mean agent feature over the last ``window`` calls (per world)."""

    def __init__(self, window: int = 8):
        self.window, self.history, self.count = window, None, None

    def __call__(self, agent: Tensor, text: Tensor, *, root_lin_vel: Tensor | None = None) -> Tensor:
        agent = F.normalize(agent, dim=-1)
        if self.history is None or self.history.shape[0] != agent.shape[0]:
            # first called in rsl-rl's inference-mode rollout; buffers made there could not be reset
            # outside it (the evaluation resets under no_grad), so they are made as normal tensors
            with torch.inference_mode(False):
                self.history = torch.zeros(agent.shape[0], self.window, agent.shape[1], device=agent.device)
                self.count = torch.zeros(agent.shape[0], dtype=torch.long, device=agent.device)
        self.history.copy_(torch.cat([self.history[:, 1:], agent[:, None]], dim=1))
        self.count.add_(1).clamp_(max=self.window)
        mean = self.history.sum(1) / self.count[:, None]
        return _cos(mean, text)

    def reset(self, mask: Tensor) -> None:
        if self.history is not None:
            self.history.masked_fill_(mask[:, None, None], 0.0)
            self.count.masked_fill_(mask, 0)


class VelocityBonus(Cosine):
    """cos + w_vel * min(horizontal root speed / v_ref, 1); needs ``root_lin_vel`` (N, 3) [m/s]."""

    def __init__(self, weight: float = 0.1, reference_speed: float = 1.0):
        self.weight, self.reference_speed = weight, reference_speed

    def __call__(self, agent: Tensor, text: Tensor, *, root_lin_vel: Tensor | None = None) -> Tensor:
        if root_lin_vel is None:
            raise ValueError("velocity_bonus needs root_lin_vel")
        speed = root_lin_vel[:, :2].norm(dim=-1)
        return _cos(agent, text) + self.weight * (speed / self.reference_speed).clamp(max=1.0)


def ground_posecodes(scorer) -> Tensor:
    """Indices of :data:`GROUND_POSTURES` in an offline scorer's posecode space (``ground_prior`` reads it)."""
    phrases = getattr(getattr(scorer, "captioner", None), "phrases", None)
    if phrases is None or getattr(scorer, "space", None) != "posecode":
        raise ValueError("--reward ground_prior needs the offline scorer in its posecode space (--scorer offline)")
    missing = [n for n in GROUND_POSTURES if n not in phrases]
    if missing:
        raise ValueError(f"--reward ground_prior: the scorer has no posecode {missing}")
    return torch.tensor([list(phrases).index(n) for n in GROUND_POSTURES])


def with_ground_prior(text: Tensor, ground: Tensor, eps: float) -> Tensor:
    """``text`` (D,) with each posecode of ``ground`` it does not ask for (relevance <= 0) at -eps |text|."""
    g = ground.to(text.device)
    return text.index_put((g,), torch.where(text[g] <= 0, -eps * text.norm(), text[g]))


class GroundPrior(Cosine):
    """cos(f_agent, f_text') with f_text' = :func:`with_ground_prior` (f_text, ``ground``, ``eps``); ``ground``:
    :func:`ground_posecodes` of the offline scorer."""

    def __init__(self, ground: Tensor, eps: float = 0.3):
        self.ground, self.eps = ground, eps

    def __call__(self, agent: Tensor, text: Tensor, *, root_lin_vel: Tensor | None = None) -> Tensor:
        return _cos(agent, with_ground_prior(text, self.ground, self.eps))


VARIANTS = {"cosine": Cosine, "projection": Projection, "clip_s": ClipS, "avgpool": AvgPool, "velocity_bonus": VelocityBonus,
            "ground_prior": GroundPrior}


def make_text_reward(name: str, **kwargs) -> Cosine:
    """The variant called ``name`` (one of ``VARIANTS``), built with ``kwargs``."""
    if name not in VARIANTS:
        raise ValueError(f"unknown text reward {name!r}; choose one of {sorted(VARIANTS)}")
    return VARIANTS[name](**kwargs)
