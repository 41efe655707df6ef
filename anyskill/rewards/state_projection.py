"""The state-projection shortcut: an MLP from the humanoid's observation to the scorer's agent feature.

Rendering and encoding every world every step is the cost of the text reward. As in AnySkill,
(state, agent feature) pairs are gathered while the HLC trains with the real scorer
(``CollectingScorer``), an MLP state -> feature is fitted with MSE on unit features
(``fit_state_projection``), and training goes on with ``ProjectionScorer``, which calls the
real scorer only every ``check_every`` steps to measure the drift (mean cosine between the
projected and the real features; logged as ``drift_cosine``). The policy soon visits states the
warm-up never saw, where the MLP is wrong and the policy learns to exploit it, so the real
features of those checks also go into the collector, and training refits the MLP on them every
few iterations (DAgger-style aggregation; ``train_text``'s ``projection_refit_every``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["StateProjection", "CollectingScorer", "ProjectionScorer", "fit_state_projection"]


class StateProjection(nn.Module):
    """obs (N, num_obs) -> unit feature (N, dim), with the observation standardised by fitted statistics."""

    def __init__(self, num_obs: int, dim: int, hidden_dims=(512, 512)):
        super().__init__()
        from ..learning.networks import mlp

        self.register_buffer("mean", torch.zeros(num_obs))
        self.register_buffer("std", torch.ones(num_obs))
        self.net = mlp(num_obs, hidden_dims, dim, nn.ELU)

    def forward(self, obs: Tensor) -> Tensor:
        return F.normalize(self.net((obs - self.mean) / self.std), dim=-1)


class CollectingScorer:
    """Scores with ``scorer`` and keeps up to ``capacity`` (observation, feature) pairs (a ring buffer).
    ``inputs(env)``: the projection's input, default the humanoid observation ``env.obs_t`` (a scene
    adds the object's: pass the HLC's observation)."""

    def __init__(self, scorer, capacity: int = 200_000, inputs=None):
        self.scorer, self.capacity = scorer, capacity
        self.inputs = inputs or (lambda env: env.obs_t)
        self.obs: Tensor | None = None
        self.features: Tensor | None = None
        self.count = 0

    def text_features(self, texts):
        return self.scorer.text_features(texts)

    def agent_features(self, env) -> Tensor:
        feats = self.scorer.agent_features(env)
        self.add(self.inputs(env), feats)
        return feats

    def add(self, obs: Tensor, feats: Tensor) -> None:
        """Keep (observation, unit feature) pairs, overwriting the oldest when full."""
        obs = obs.detach()
        if self.obs is None:  # first called in rsl-rl's inference-mode rollout: buffers made there could not be
            with torch.inference_mode(False):  # written outside it (the policy selection's reset, under no_grad)
                self.obs = torch.zeros(self.capacity, obs.shape[1], device=obs.device)
                self.features = torch.zeros(self.capacity, feats.shape[1], device=obs.device)
        idx = (self.count + torch.arange(obs.shape[0], device=obs.device)) % self.capacity
        self.obs[idx] = obs
        self.features[idx] = F.normalize(feats.detach().float(), dim=-1)
        self.count += obs.shape[0]

    def pairs(self) -> tuple[Tensor, Tensor]:
        """(obs (M, num_obs), features (M, dim)) gathered so far."""
        n = min(self.count, self.capacity)
        return self.obs[:n], self.features[:n]


def fit_state_projection(obs: Tensor, features: Tensor, *, epochs: int = 30, batch_size: int = 4096, lr: float = 1e-3,
                         hidden_dims=(512, 512), val_fraction: float = 0.1, seed: int = 0,
                         init: StateProjection | None = None) -> tuple[StateProjection, dict]:  # fmt: skip
    """Fit a ``StateProjection`` by MSE on unit features; returns it and {train_mse, val_mse, val_cosine}.
    ``init``: continue from a copy of this model (its observation statistics kept) instead of a fresh one."""
    if obs.shape[0] < 2:
        raise ValueError("fit_state_projection needs at least 2 (state, feature) pairs")
    gen = torch.Generator(device="cpu").manual_seed(seed)
    perm = torch.randperm(obs.shape[0], generator=gen).to(obs.device)
    n_val = max(1, int(val_fraction * obs.shape[0]))
    val, train = perm[:n_val], perm[n_val:]
    if init is not None:
        import copy

        model = copy.deepcopy(init).train()
    else:
        model = StateProjection(obs.shape[1], features.shape[1], hidden_dims).to(obs.device)
        model.mean.copy_(obs[train].mean(0))
        model.std.copy_(obs[train].std(0).clamp_min(1e-3))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    last = torch.tensor(float("nan"))
    for _ in range(epochs):
        order = train[torch.randperm(train.numel(), generator=gen).to(obs.device)]
        for i in range(0, order.numel(), batch_size):
            b = order[i : i + batch_size]
            loss = (model(obs[b]) - features[b]).pow(2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            last = loss.detach()  # read once after the loop: a float() per minibatch would wait for the GPU each time
    train_mse = float(last)
    with torch.no_grad():
        pred = model(obs[val])
        stats = {"train_mse": train_mse, "val_mse": float((pred - features[val]).pow(2).sum(-1).mean()),
                 "val_cosine": float((pred * features[val]).sum(-1).mean()), "pairs": int(obs.shape[0])}
    return model.eval(), stats


class ProjectionScorer:
    """Agent features from the projection MLP; the real scorer runs every ``check_every`` calls (0: never) for
    drift, and its features go to ``collector`` (a ``CollectingScorer``, optional) for refits. ``inputs``: as
    :class:`CollectingScorer`'s."""

    def __init__(self, projection: StateProjection, real_scorer, *, check_every: int = 0, collector=None, inputs=None):
        self.projection, self.real, self.check_every, self.collector = projection, real_scorer, check_every, collector
        self.inputs = inputs or (lambda env: env.obs_t)
        self.calls = 0
        self.drift_cosine: float | None = None

    def text_features(self, texts):
        return self.real.text_features(texts)

    @torch.no_grad()
    def agent_features(self, env) -> Tensor:
        obs = self.inputs(env)
        feats = self.projection(obs)
        self.calls += 1
        if self.check_every and self.calls % self.check_every == 0:
            real = F.normalize(self.real.agent_features(env).float(), dim=-1)
            self.drift_cosine = float((feats * real).sum(-1).mean())
            if self.collector is not None:
                self.collector.add(obs, real)
        return feats
