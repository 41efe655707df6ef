"""State projection: collecting pairs, fitting the MLP, drift checks."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from anyskill.rewards.state_projection import CollectingScorer, ProjectionScorer, fit_state_projection


class LinearScorer:
    """A stand-in 'renderer + encoder': feature = normalize(W obs)."""

    def __init__(self, num_obs=6, dim=4):
        self.w = torch.randn(num_obs, dim, generator=torch.Generator().manual_seed(0))
        self.calls = 0

    def agent_features(self, env):
        self.calls += 1
        return F.normalize(env.obs_t @ self.w, dim=-1)

    def text_features(self, texts):
        return torch.ones(len(texts), self.w.shape[1])


def fake_env(n=32, seed=0):
    return SimpleNamespace(obs_t=torch.randn(n, 6, generator=torch.Generator().manual_seed(seed)))


class TestStateProjection:
    def test_collecting_scorer_keeps_the_pairs_it_scored(self):
        real = LinearScorer()
        col = CollectingScorer(real, capacity=50)
        envs = [fake_env(seed=s) for s in range(3)]
        for e in envs:
            out = col.agent_features(e)
            torch.testing.assert_close(out, real.agent_features(e))
        obs, feats = col.pairs()
        assert obs.shape == (50, 6) and col.count == 96  # a ring buffer of 50 of the 96 seen
        torch.testing.assert_close(feats, F.normalize(obs @ real.w, dim=-1))

    def test_fit_learns_the_features_and_the_scorer_checks_drift(self):
        torch.manual_seed(0)
        real = LinearScorer()
        obs = torch.randn(4000, 6)
        model, stats = fit_state_projection(obs, F.normalize(obs @ real.w, dim=-1), epochs=40, batch_size=256, hidden_dims=(64, 64))
        assert stats["val_cosine"] > 0.95 and stats["val_mse"] < 0.1
        scorer = ProjectionScorer(model, real, check_every=2)
        env = fake_env(64, seed=9)
        real.calls = 0
        scorer.agent_features(env)
        assert real.calls == 0 and scorer.drift_cosine is None  # no rendering on ordinary steps
        feats = scorer.agent_features(env)
        assert real.calls == 1 and scorer.drift_cosine > 0.9
        torch.testing.assert_close(feats.norm(dim=-1), torch.ones(64))

    def test_too_few_pairs_is_refused(self):
        with pytest.raises(ValueError, match="at least 2"):
            fit_state_projection(torch.zeros(1, 6), torch.zeros(1, 4))

    def test_drift_checks_feed_a_refit_that_follows_the_policys_states(self):
        """Fitted on one region of states, the MLP is wrong in another; the checks' real features
        go to the collector and a refit from the old model closes most of the gap."""
        torch.manual_seed(0)
        real = LinearScorer()
        warm = torch.randn(2000, 6) * 0.3 + torch.tensor([2.0, 0, 0, 0, 0, 0])  # the warm-up's states
        col = CollectingScorer(real, capacity=10_000)
        col.add(warm, real.agent_features(SimpleNamespace(obs_t=warm)))
        model, _ = fit_state_projection(*col.pairs(), epochs=30, batch_size=256, hidden_dims=(64, 64))
        scorer = ProjectionScorer(model, real, check_every=1, collector=col)
        moved = [SimpleNamespace(obs_t=torch.randn(256, 6) * 0.3 + torch.tensor([-2.0, 1.0, 0, 0, 0, 0])) for _ in range(8)]
        for env in moved:
            scorer.agent_features(env)
        before = scorer.drift_cosine
        assert col.count == 2000 + 8 * 256  # every checked state was kept
        refit, _ = fit_state_projection(*col.pairs(), init=model, epochs=30, batch_size=256)
        scorer.projection = refit
        scorer.agent_features(moved[0])
        assert before < 0.9 and scorer.drift_cosine > before + 0.05 and scorer.drift_cosine > 0.9
        assert torch.equal(refit.mean, model.mean)  # a refit keeps the first fit's observation statistics
