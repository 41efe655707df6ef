"""Hard-start mining: more reference starts from the clips whose episodes fall.

PHC's hard-negative mining in the form CALM's reference-state init allows. The shipped LLC's falls come
early and from a few clips' frames (README, session 33: 37% of its falls start in four of 93 clips, 26-66%
of those episodes fall); under the library's weights those starts are rare, so training sees few of
them. ``FallWeightedStarts`` counts, per start clip, the episodes that ended and those that fell (decayed
once per update, so the rates follow the policy) and gives the start weights

    p_c = (1 - share) * w_c + share * w_c r_c / sum_k w_k r_k,

``w`` the library's weights and ``r_c`` the clip's fall rate (shrunk towards ``prior_rate`` by
``prior_episodes`` pseudo-episodes, so a clip seen in few episodes is neither dropped nor flooded): a
``share`` of the starts go where the falls come from, the rest as before. Only the start states change;
latents, D's real windows and E's windows keep the library's weights. An episode that ended at the first
step the fall rule is checked (``min_steps``) is not counted: its start state broke the rule (35% of
``Low_Crawl``'s frames and 42% of the push-up's have the head under train-llc's 0.5 m), which says nothing
of the policy, and counting it would send more starts there.
"""

from __future__ import annotations

import torch

__all__ = ["FallWeightedStarts"]


class FallWeightedStarts:
    """Per-clip fall counts of finished episodes -> reference-start weights (see the module docstring)."""

    def __init__(self, base_weights: torch.Tensor, share: float, *, decay: float = 0.9,
                 prior_rate: float = 0.1, prior_episodes: float = 5.0):
        if not 0.0 < share <= 1.0:
            raise ValueError(f"hard start share must be in (0, 1], got {share}")
        if not 0.0 <= decay < 1.0 or not 0.0 < prior_rate <= 1.0 or prior_episodes <= 0:
            raise ValueError(f"need decay in [0, 1), prior_rate in (0, 1], prior_episodes > 0; got {decay}, "
                             f"{prior_rate}, {prior_episodes}")
        self.base = base_weights.double() / base_weights.double().sum()
        self.share, self.decay = share, decay
        self.prior_rate, self.prior_episodes = prior_rate, prior_episodes
        zeros = torch.zeros_like(self.base)
        self.episodes, self.falls = zeros.clone(), zeros.clone()  # decayed totals
        self._new_episodes, self._new_falls = zeros.clone(), zeros.clone()  # since the last update

    def record(self, start_clip: torch.Tensor, ended: torch.Tensor, fell: torch.Tensor,
               steps: torch.Tensor | None = None, min_steps: int = 0) -> None:
        """Count the episodes that ``ended`` this step (N,) bool, by their ``start_clip`` (N,) (-1: not a motion
        frame, skipped), and which of them ``fell``; with ``steps`` (N,), those that fell within ``min_steps``
        steps are skipped. On the device, no host sync."""
        keep = ended & (start_clip >= 0)
        if steps is not None:
            keep = keep & ~(fell & (steps <= min_steps))
        clips = start_clip.clamp_min(0).long()
        self._new_episodes.index_add_(0, clips, keep.double())
        self._new_falls.index_add_(0, clips, (keep & fell).double())

    def fall_rates(self) -> torch.Tensor:
        """(C,) each clip's fall rate per started episode, shrunk towards ``prior_rate``."""
        m = self.prior_episodes
        return (self.falls + m * self.prior_rate) / (self.episodes + m)

    def weights(self) -> torch.Tensor:
        """(C,) start weights (sum 1) from the counts so far."""
        hard = self.base * self.fall_rates()
        return (1.0 - self.share) * self.base + self.share * hard / hard.sum()

    def update(self) -> torch.Tensor:
        """Fold this update's counts into the decayed totals; returns the new start weights."""
        self.episodes.mul_(self.decay).add_(self._new_episodes)
        self.falls.mul_(self.decay).add_(self._new_falls)
        self._new_episodes.zero_()
        self._new_falls.zero_()
        return self.weights()

    def state_dict(self) -> dict:
        return {"episodes": self.episodes.clone(), "falls": self.falls.clone()}

    def load_state_dict(self, state: dict) -> None:
        for key in ("episodes", "falls"):
            if state[key].shape != self.base.shape:
                raise ValueError(f"hard-start counts for {state[key].shape[0]} clips, this library has {self.base.shape[0]}")
            getattr(self, key).copy_(state[key])
