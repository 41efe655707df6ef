"""CALM's losses and style reward, as pure functions of logits and latents.

- ternary discriminator loss: real clip windows with their own latent are real (1); policy
  windows with the latent the policy was given, and real windows with the latent of a
  *different* clip, are fake (0);
- optionally a fourth, fake class: the clips played slower (``CALM.slow_clip_weight``);
- gradient penalty on the real inputs only, and AMP's weight penalties on D (logit layer, all layers);
- encoder alignment (two windows of one clip map close) and uniformity (latents spread over
  the sphere), as in Wang & Isola (2020);
- style reward -log(1 - D) = softplus(logit), computed stably from the logit.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["ternary_discriminator_loss", "fake_loss", "gradient_penalty", "discriminator_weight_penalties", "alignment_loss",
           "uniformity_loss", "style_reward"]


def ternary_discriminator_loss(logit_real: Tensor, logit_policy: Tensor, logit_mismatch: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
    """BCE with real -> 1, policy and mismatched -> 0; the two fake terms weigh half each. Returns (loss, accuracies)."""
    real = F.binary_cross_entropy_with_logits(logit_real, torch.ones_like(logit_real))
    # no mismatched pairs (every rolled pair from one clip: a one-clip library) -> no term, not a NaN
    loss = real + 0.5 * (fake_loss(logit_policy) + fake_loss(logit_mismatch))
    with torch.no_grad():
        acc = {
            "acc_real": (logit_real > 0).float().mean(),
            "acc_policy": (logit_policy < 0).float().mean(),
            "acc_mismatch": (logit_mismatch < 0).float().mean() if logit_mismatch.numel() else torch.ones_like(real),
        }
    return loss, acc


def fake_loss(logit: Tensor) -> Tensor:
    """BCE with every sample labelled fake (0); zero for an empty batch."""
    if not logit.numel():
        return logit.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logit, torch.zeros_like(logit))


def gradient_penalty(logit_real: Tensor, real_inputs: Tensor) -> Tensor:
    """mean ||d logit / d input||^2 over the real samples; ``real_inputs`` must require grad."""
    (grad,) = torch.autograd.grad(logit_real.sum(), real_inputs, create_graph=True)
    return grad.flatten(1).pow(2).sum(-1).mean()


def discriminator_weight_penalties(net: torch.nn.Module) -> tuple[Tensor, Tensor]:
    """(sum of squared weights of the last linear layer (AMP's logit regulariser), sum over all linear layers' weights)."""
    weights = [m.weight for m in net.modules() if isinstance(m, torch.nn.Linear)]
    return weights[-1].pow(2).sum(), sum(w.pow(2).sum() for w in weights)


def alignment_loss(z_a: Tensor, z_b: Tensor) -> Tensor:
    """mean ||z_a - z_b||^2 for latents of two windows of the same clip (B, D)."""
    return (z_a - z_b).pow(2).sum(-1).mean()


def uniformity_loss(z: Tensor, t: float = 2.0) -> Tensor:
    """log mean_{i != j} exp(-t ||z_i - z_j||^2) over a batch of unit latents (B, D)."""
    sq = torch.pdist(z, p=2).pow(2)
    return torch.log(torch.exp(-t * sq).mean() + 1e-12)


def style_reward(logit: Tensor) -> Tensor:
    """-log(1 - sigmoid(logit)) without the overflow of 1 - D near 1."""
    return F.softplus(logit)
