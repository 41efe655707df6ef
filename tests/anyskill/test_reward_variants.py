"""Text-reward variants against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from anyskill.rewards.variants import VARIANTS, make_text_reward

TEXT = torch.tensor([1.0, 0.0, 0.0])
AGENT = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])


class TestVariants:
    def test_cosine(self):
        torch.testing.assert_close(make_text_reward("cosine")(AGENT, TEXT), torch.tensor([1.0, 0.0, -1.0, math.sqrt(0.5)]))

    def test_clip_s_clamps_negatives_and_scales(self):
        torch.testing.assert_close(make_text_reward("clip_s")(AGENT, TEXT), torch.tensor([2.5, 0.0, 0.0, 2.5 * math.sqrt(0.5)]))

    def test_projection_full_alpha_keeps_only_the_goal_direction(self):
        r = make_text_reward("projection", baseline=torch.tensor([0.0, 1.0, 0.0]), alpha=1.0)(AGENT, TEXT)
        # d = normalize(g - b) = (1, -1, 0)/sqrt2; x = s - g; r = 1 - 1/2 (x.d)^2
        x = torch.nn.functional.normalize(AGENT, dim=-1) - TEXT
        d = torch.tensor([1.0, -1.0, 0.0]) / math.sqrt(2)
        torch.testing.assert_close(r, 1 - 0.5 * (x @ d) ** 2)
        assert r[0] == pytest.approx(1.0)

    def test_projection_zero_alpha_is_the_l2_reward(self):
        r = make_text_reward("projection", baseline=torch.tensor([0.0, 1.0, 0.0]), alpha=0.0)(AGENT, TEXT)
        cos = torch.tensor([1.0, 0.0, -1.0, math.sqrt(0.5)])
        torch.testing.assert_close(r, cos)  # 1 - 1/2 |s - g|^2 = cos for unit vectors

    def test_avgpool_averages_over_the_window_and_forgets_on_reset(self):
        reward = make_text_reward("avgpool", window=2)
        a = torch.tensor([[1.0, 0.0, 0.0]])
        b = torch.tensor([[0.0, 1.0, 0.0]])
        assert reward(a, TEXT).item() == pytest.approx(1.0)
        assert reward(b, TEXT).item() == pytest.approx(math.sqrt(0.5))  # mean of a and b
        assert reward(b, TEXT).item() == pytest.approx(0.0)  # a left the window
        reward.reset(torch.tensor([True]))
        assert reward(a, TEXT).item() == pytest.approx(1.0)
        two = make_text_reward("avgpool", window=2)  # a reset forgets only the masked worlds
        two(torch.cat([b, b]), TEXT)
        two.reset(torch.tensor([True, False]))
        torch.testing.assert_close(two(torch.cat([a, a]), TEXT), torch.tensor([1.0, math.sqrt(0.5)]))

    def test_avgpool_started_in_inference_mode_resets_outside_it(self):
        # rsl-rl's rollout runs under inference_mode, train-text's evaluation resets under no_grad
        reward = make_text_reward("avgpool", window=2)
        a = torch.tensor([[1.0, 0.0, 0.0]])
        with torch.inference_mode():
            reward(a, TEXT)
        with torch.no_grad():
            reward.reset(torch.tensor([True]))
            assert reward(a, TEXT).item() == pytest.approx(1.0)

    def test_velocity_bonus_caps_at_the_reference_speed(self):
        vel = torch.tensor([[0.5, 0.0, 9.0], [3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        r = make_text_reward("velocity_bonus", weight=0.2, reference_speed=1.0)(AGENT, TEXT, root_lin_vel=vel)
        torch.testing.assert_close(r, torch.tensor([1.1, 0.2, -1.0, math.sqrt(0.5)]))
        with pytest.raises(ValueError, match="root_lin_vel"):
            make_text_reward("velocity_bonus")(AGENT, TEXT)

    def test_ground_prior_counts_an_unasked_ground_posture_against_the_pose(self):
        # posecodes: 0 arms up (asked), 1 lying (a ground posture, not asked), 2 sitting (a ground posture, asked)
        text = torch.tensor([0.8, 0.0, 0.6])
        agent = torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        r = make_text_reward("ground_prior", ground=torch.tensor([1, 2]), eps=0.5)(agent, text)
        prior = torch.tensor([0.8, -0.5, 0.6]) / math.sqrt(1.25)  # lying at -eps |text|; sitting, asked, kept
        torch.testing.assert_close(r, torch.nn.functional.normalize(agent, dim=-1) @ prior)
        assert r[1] < 0.8 / math.sqrt(2)  # arms up while lying: below its plain cosine
        assert r[0] == pytest.approx(0.8 / math.sqrt(1.25))  # no ground posture: the cosine, times |text| / |prior|

    def test_the_ground_prior_refuses_a_scorer_without_the_posecode_space(self):
        from anyskill.rewards.offline_scorer import HashingEmbedder, OfflineScorer
        from anyskill.rewards.variants import GROUND_POSTURES, ground_posecodes

        with pytest.raises(ValueError, match="offline scorer in its posecode space"):
            ground_posecodes(object())
        with pytest.raises(ValueError, match="offline scorer in its posecode space"):
            ground_posecodes(OfflineScorer(embedder=HashingEmbedder(dim=16), space="embedding"))
        scorer = OfflineScorer(embedder=HashingEmbedder(dim=16))
        assert [scorer.captioner.phrases[i] for i in ground_posecodes(scorer)] == list(GROUND_POSTURES)

    def test_unknown_name_lists_the_choices(self):
        with pytest.raises(ValueError, match="cosine"):
            make_text_reward("nope")
        assert set(VARIANTS) == {"cosine", "projection", "clip_s", "avgpool", "velocity_bonus", "ground_prior"}
