"""The CALM motion encoder and conditional discriminator (plain torch modules).

Both read windows of per-step features (``MotionFeatures`` / env observation rows), normalised
with fixed statistics of the motion data (buffers, saved with the weights).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["mlp", "FeatureNormalizer", "MotionEncoder", "ConditionalDiscriminator"]


def mlp(in_dim: int, hidden_dims: tuple[int, ...] | list[int], out_dim: int, activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden_dims]
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), activation()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


class FeatureNormalizer(nn.Module):
    """(x - mean) / std per feature, with statistics fixed from the motion data."""

    def __init__(self, mean: Tensor, std: Tensor):
        super().__init__()
        self.register_buffer("mean", mean.detach().clone().float())
        self.register_buffer("std", std.detach().clone().float())

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std


class MotionEncoder(nn.Module):
    """A window of motion features (B, window, F) -> a latent on the unit sphere (B, latent_dim)."""

    def __init__(self, normalizer: FeatureNormalizer, window: int, latent_dim: int = 64, hidden_dims=(1024, 1024, 512)):
        super().__init__()
        self.normalizer = normalizer
        self.window = window
        self.latent_dim = latent_dim
        self.net = mlp(window * normalizer.mean.numel(), hidden_dims, latent_dim)

    def forward(self, windows: Tensor) -> Tensor:
        x = self.normalizer(windows).flatten(1)
        return F.normalize(self.net(x), dim=-1)


class ConditionalDiscriminator(nn.Module):
    """D(s_{t-K+1..t} | z): a window of features (B, K, F) and a latent (B, latent_dim) -> a logit (B,).

    The unit latent enters scaled by sqrt(latent_dim), so its components have unit variance like
    the normalised features beside it; unscaled (components ~0.125 next to ~1000 unit-scale
    inputs) D learned to tell a clip's own latent from another's far more slowly (CPU experiment
    in docs/gpu.md), and the policy got no reason to follow z.
    """

    def __init__(self, normalizer: FeatureNormalizer, window: int, latent_dim: int = 64, hidden_dims=(1024, 1024, 512)):
        super().__init__()
        self.normalizer = normalizer
        self.window = window
        self.latent_scale = math.sqrt(latent_dim)
        self.net = mlp(window * normalizer.mean.numel() + latent_dim, hidden_dims, 1)

    def normalize(self, windows: Tensor) -> Tensor:
        """(B, K, F) raw windows -> (B, K * F) normalised inputs (where the gradient penalty is taken)."""
        return self.normalizer(windows).flatten(1)

    def logit(self, x: Tensor, z: Tensor) -> Tensor:
        """Logits (B,) of normalised windows ``x`` (B, K * F) under unit latents ``z``."""
        return self.net(torch.cat([x, z * self.latent_scale], dim=-1)).squeeze(-1)

    def forward(self, windows: Tensor, z: Tensor) -> Tensor:
        return self.logit(self.normalize(windows), z)
