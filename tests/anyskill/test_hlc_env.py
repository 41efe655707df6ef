"""HLCEnv with a stand-in LLC and scorer (CPU): action rate, reward formula, early termination."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from anyskill.envs import EnvConfig, HumanoidEnv
from anyskill.envs.hlc_env import HLCConfig, HLCEnv
from anyskill.sim import SimConfig

N, D = 3, 8


class CountingLLC:
    """Zero actions; counts calls and remembers the latents it was given."""

    latent_dim = D

    def __init__(self):
        self.calls, self.seen = 0, []
        self.latents = F.normalize(torch.eye(D), dim=-1)  # the LLC's latent set: the axes
        self.latent_clip = torch.arange(D) // 2  # two latents per "clip"
        self.clip_names = [f"clip{c}" for c in range(D // 2)]

    def act(self, obs, z):
        self.calls += 1
        self.seen.append(z.clone())
        return torch.zeros(obs.shape[0], 28)


class HeadHeightScorer:
    """Agent feature = (head height, 1); text feature (1, 0): cosine grows with the head height."""

    def __init__(self, values=None):
        self.values = values

    def agent_features(self, env):
        if self.values is not None:
            return self.values.pop(0)
        h = env.body_pos_t[:, 2, 2]
        return torch.stack([h, torch.ones_like(h)], dim=-1)

    def text_features(self, texts):
        return torch.tensor([[1.0, 0.0]]).expand(len(texts), 2)


@pytest.fixture
def base():
    """No fall termination, so only the HLC's own rules end episodes here."""
    return HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=N, device="cpu"), reset_mode="default", min_body_height={}))


class TestHLCEnv:
    def test_one_action_drives_five_llc_steps_with_a_unit_latent(self, base):
        llc = CountingLLC()
        env = HLCEnv(base, llc, HeadHeightScorer(), "stand tall")
        env.step(torch.full((N, D), 3.0))
        assert llc.calls == 5 and env.max_episode_length == 60
        torch.testing.assert_close(llc.seen[0].norm(dim=-1), torch.ones(N))

    def test_random_episode_lengths_reach_the_humanoid_env_that_times_episodes_out(self, base):
        env = HLCEnv(base, CountingLLC(), HeadHeightScorer(), "stand tall")
        env.episode_length_buf = torch.tensor([0, 7, 59])  # what rsl-rl's init_at_random_ep_len writes
        assert base.episode_length_buf.tolist() == [0, 35, 295]  # LLC steps
        _, _, done, extras = env.step(torch.ones(N, D))
        assert done.tolist() == [False, False, True] and extras["time_outs"].tolist() == [False, False, True]
        # the HLC's own counter counts on from the values written; the timed-out world starts again at 0
        assert env.episode_length_buf.tolist() == [1, 8, 0]

    def test_manifold_temperature_hands_the_llc_a_soft_nearest_latent(self, base):
        llc = CountingLLC()  # latents: the D axes
        action = torch.zeros(N, D)
        action[:, 3], action[:, 5] = 1.0, 0.5  # nearest axis: 3
        HLCEnv(base, llc, HeadHeightScorer(), "x").step(action)
        torch.testing.assert_close(llc.seen[-1], F.normalize(action, dim=-1))  # off: z itself, as the paper
        HLCEnv(base, llc, HeadHeightScorer(), "x", HLCConfig(manifold_temperature=0.01)).step(action)
        torch.testing.assert_close(llc.seen[-1], llc.latents[3].expand(N, D), atol=1e-6, rtol=0)
        HLCEnv(base, llc, HeadHeightScorer(), "x", HLCConfig(manifold_temperature=1.0)).step(action)
        z = llc.seen[-1]  # a blend, pulled towards both axes the action leans on
        torch.testing.assert_close(z.norm(dim=-1), torch.ones(N))
        assert (z[:, 3] > z[:, 5]).all() and (z[:, 5] > z[:, 0]).all()

    def test_reward_is_text_similarity_plus_latent_prior(self, base):
        llc = CountingLLC()
        cfg = HLCConfig(w_text=2.0, w_latent=0.5, latent_candidates=D)
        env = HLCEnv(base, llc, HeadHeightScorer(), "stand tall", cfg)
        action = torch.zeros(N, D)
        action[:, 0] = 1.0  # exactly an LLC latent: the prior term is exp(0) = 1
        _, reward, _, extras = env.step(action)
        h = base.body_pos_t[:, 2, 2]
        sim = h / torch.sqrt(h**2 + 1.0)
        torch.testing.assert_close(reward, 2.0 * sim + 0.5, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(extras["log"]["/similarity"], sim.mean(), atol=1e-5, rtol=1e-5)
        # an action off the LLC's latent set: z_hat is the nearest of latent_candidates latents drawn from the
        # set. The set holds each axis 64 times and 512 are drawn, so axis 0 (nearest to z) is drawn for every
        # world but with probability (7/8)^512 ~ 1e-30: z_hat is the nearest latent of the whole set
        off = CountingLLC()
        off.latents = off.latents.repeat(64, 1)
        cfg = HLCConfig(w_text=2.0, w_latent=0.5, latent_candidates=len(off.latents))
        env = HLCEnv(base, off, HeadHeightScorer(), "stand tall", cfg)
        action = torch.zeros(N, D)
        action[:, 0], action[:, 1] = 4.0, 3.0  # unit z = (0.8, 0.6, 0, ...)
        _, reward, done, _ = env.step(action)
        assert not done.any()
        z = F.normalize(action, dim=-1)
        z_hat = off.latents[torch.cdist(z, off.latents).argmin(dim=-1)]
        torch.testing.assert_close(z_hat, off.latents[0].expand(N, D))
        prior = torch.exp(-4.0 * (z - z_hat).norm(dim=-1))  # exp(-4 sqrt(0.4)) ~ 0.08
        torch.testing.assert_close(prior, torch.full((N,), math.exp(-4.0 * math.sqrt(0.4))))
        h = base.body_pos_t[:, 2, 2]
        torch.testing.assert_close(reward, 2.0 * h / torch.sqrt(h**2 + 1.0) + 0.5 * prior, atol=1e-5, rtol=1e-5)

    def test_a_named_text_reward_variant_replaces_the_cosine(self, base):
        from anyskill.rewards.variants import make_text_reward

        cfg = HLCConfig(w_text=1.0, w_latent=0.0)
        env = HLCEnv(base, CountingLLC(), HeadHeightScorer(), "stand tall", cfg, text_reward=make_text_reward("clip_s"))
        _, reward, _, _ = env.step(torch.ones(N, D))
        h = base.body_pos_t[:, 2, 2]
        torch.testing.assert_close(reward, 2.5 * (h / torch.sqrt(h**2 + 1.0)), atol=1e-5, rtol=1e-5)
        # the similarity that the drop rule, the policy selection and scores.json read stays the plain cosine,
        # so runs trained on different variants are scored by one measure (scripts/reward_ablation.sh)
        torch.testing.assert_close(env.similarity, h / torch.sqrt(h**2 + 1.0), atol=1e-5, rtol=1e-5)

    def test_eight_successive_drops_reset_the_world(self, base):
        falling = [torch.tensor([[10.0 - k, 1.0]] * N) for k in range(20)]  # similarity drops every step
        env = HLCEnv(base, CountingLLC(), HeadHeightScorer(list(falling)), "x", HLCConfig(drop_reset_prob=1.0))
        dones = []
        for _ in range(8):
            _, _, done, extras = env.step(torch.ones(N, D))
            dones.append(done.clone())
        assert not any(d.any() for d in dones[:7]) and dones[7].all()
        assert not extras["fell"].any() and not extras["time_outs"].any()  # cut by the rule, not a fall
        assert (env.drop_count == 0).all() and (env.episode_length_buf == 0).all()

    def test_a_cut_world_is_scored_once_per_step_and_starts_counting_afresh(self, base):
        """The rule's reset does not score every world again (a render + encode on a GPU): the cut
        world's first step compares with nothing, so its count restarts one step later."""
        falling = [torch.tensor([[10.0 - k, 1.0]] * N) for k in range(20)]
        scorer = HeadHeightScorer(list(falling))
        env = HLCEnv(base, CountingLLC(), scorer, "x", HLCConfig(drop_reset_prob=1.0))
        left = len(scorer.values)
        for _ in range(8):
            env.step(torch.ones(N, D))
        assert len(scorer.values) == left - 8  # one scoring per step, the cut step included
        env.step(torch.ones(N, D))
        assert (env.drop_count == 0).all()  # the step after the cut is no drop
        env.step(torch.ones(N, D))
        assert (env.drop_count == 1).all()

    def test_no_similarity_reset_without_early_termination(self, base):
        falling = [torch.tensor([[10.0 - k, 1.0]] * N) for k in range(20)]
        env = HLCEnv(base, CountingLLC(), HeadHeightScorer(list(falling)), "x", HLCConfig(early_termination=False))
        assert not any(env.step(torch.ones(N, D))[2].any() for _ in range(9))

    def test_a_low_head_ends_the_episode_without_text_reward_or_alive_bonus(self):
        # zero LLC actions: the PD targets sit mid-range and the humanoid collapses within ~2 s
        base = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=N, device="cpu"), reset_mode="default", min_body_height={"head": 0.15}))
        cfg = HLCConfig(early_termination=False, w_latent=0.0, alive_bonus=0.3)
        env = HLCEnv(base, CountingLLC(), HeadHeightScorer(), "x", cfg)
        fell = torch.zeros(N, dtype=torch.bool)
        for _ in range(20):
            _, reward, done, extras = env.step(torch.ones(N, D))
            up = ~extras["fell"] & ~fell
            torch.testing.assert_close(reward[up], env.similarity[up] + 0.3)  # cosine + the bonus while up
            fell |= extras["fell"]
            assert torch.equal(extras["fell"], done & ~extras["time_outs"])
            if done.all():
                break
        assert done.all() and fell.all()  # a fall in any of the 5 LLC steps counts, not just in the last
        torch.testing.assert_close(reward, torch.zeros(N))  # the reset state earns nothing, nor does the fall

    def test_empty_text_is_refused(self, base):
        with pytest.raises(ValueError, match="empty"):
            HLCEnv(base, CountingLLC(), HeadHeightScorer(), "   ")


def test_llc_action_noise_is_off_by_default_and_seeded_when_on(base):
    """--llc-action-std: noise of that std on the LLC's actions, its own stream (the same for the same seed)."""
    def actions_sent(cfg):
        sent, step = [], base.step
        base.step = lambda a: (sent.append(a.clone()), step(a))[1]
        try:
            HLCEnv(base, CountingLLC(), HeadHeightScorer(), "x", cfg).step(torch.ones(N, D))
        finally:
            base.step = step
        return torch.stack(sent)

    assert (actions_sent(HLCConfig()) == 0).all()  # the stand-in LLC's mean actions, untouched
    noisy = actions_sent(HLCConfig(llc_action_std=0.05))
    assert noisy.shape == (5, N, 28) and 0.04 < float(noisy.std()) < 0.06 and abs(float(noisy.mean())) < 0.01
    torch.testing.assert_close(actions_sent(HLCConfig(llc_action_std=0.05)), noisy)
    assert not torch.allclose(actions_sent(HLCConfig(llc_action_std=0.05, seed=1)), noisy)
    with pytest.raises(ValueError, match="llc_action_std"):
        HLCEnv(base, CountingLLC(), HeadHeightScorer(), "x", HLCConfig(llc_action_std=-0.1))
