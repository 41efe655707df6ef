"""CALM pieces on the CPU: losses against hand values, encoder/discriminator, pre-reset pairing, a tiny run."""

from __future__ import annotations

import json
import math

import pytest
import torch
import torch.nn.functional as F

from anyskill.envs import EnvConfig, HumanoidEnv, LatentEnv
from anyskill.learning import calm_losses as L
from anyskill.learning.networks import ConditionalDiscriminator, FeatureNormalizer, MotionEncoder
from anyskill.motion import MotionLib
from anyskill.sim import SimConfig


@pytest.fixture(scope="module")
def motion_lib():
    return MotionLib(device="cpu", clips=["h_amp_humanoid_walk.npz", "h_t_Crawling.npz", "h_t_Mma_Kick.npz"])


class TestLosses:
    def test_style_reward_is_minus_log_one_minus_d(self):
        logit = torch.tensor([-3.0, 0.0, 2.0, 40.0])
        expected = -torch.log(1 - torch.sigmoid(logit[:3].double())).float()
        torch.testing.assert_close(L.style_reward(logit)[:3], expected)
        assert torch.isfinite(L.style_reward(logit)).all() and L.style_reward(logit)[3] == pytest.approx(40.0)

    def test_gradient_penalty_of_a_linear_discriminator_is_the_weight_norm(self):
        w = torch.tensor([1.0, -2.0, 3.0])
        real = torch.randn(5, 3, requires_grad=True)
        assert L.gradient_penalty(real @ w, real).item() == pytest.approx(14.0)

    def test_gradient_penalty_only_sees_real_inputs(self):
        d = torch.nn.Linear(3, 1)
        real = torch.randn(4, 3, requires_grad=True)
        fake = torch.randn(4, 3) * 100
        gp = L.gradient_penalty(d(real).squeeze(-1), real)
        d(fake)  # fake samples never enter the penalty's graph
        assert gp.item() == pytest.approx(d.weight.pow(2).sum().item(), rel=1e-5)

    def test_discriminator_weight_penalties_hand_values(self):
        net = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.ReLU(), torch.nn.Linear(2, 1))
        with torch.no_grad():
            net[0].weight.fill_(1.0)
            net[2].weight.fill_(2.0)
        logit, decay = L.discriminator_weight_penalties(net)
        assert logit.item() == pytest.approx(8.0) and decay.item() == pytest.approx(12.0)  # 2 * 2^2; 4 * 1 + 8

    def test_alignment_and_uniformity_hand_values(self):
        a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
        b = torch.tensor([[0.0, 1.0], [0.0, 1.0]])
        assert L.alignment_loss(a, b).item() == pytest.approx(1.0)  # (2 + 0) / 2
        # two orthogonal unit vectors: squared distance 2 -> log exp(-4) = -4
        assert L.uniformity_loss(a).item() == pytest.approx(-4.0, abs=1e-5)

    def test_ternary_loss_is_low_when_all_three_are_classified_right(self):
        good, _ = L.ternary_discriminator_loss(torch.full((8,), 8.0), torch.full((8,), -8.0), torch.full((8,), -8.0))
        bad, acc = L.ternary_discriminator_loss(torch.full((8,), -8.0), torch.full((8,), 8.0), torch.full((8,), 8.0))
        assert good.item() < 1e-3 < 10.0 < bad.item()
        assert acc["acc_real"] == 0 and acc["acc_policy"] == 0 and acc["acc_mismatch"] == 0

    def test_ternary_loss_without_mismatched_pairs_is_the_other_two_terms(self):
        # a one-clip library: every rolled pair is of the same clip, so no mismatch term (not a NaN)
        real, policy = torch.full((4,), 1.0, requires_grad=True), torch.full((4,), -2.0)
        loss, acc = L.ternary_discriminator_loss(real, policy, torch.zeros(0))
        want = torch.nn.functional.softplus(torch.tensor(-1.0)) + 0.5 * torch.nn.functional.softplus(torch.tensor(-2.0))
        torch.testing.assert_close(loss.detach(), want)
        loss.backward()
        assert torch.isfinite(real.grad).all() and acc["acc_mismatch"] == 1


class TestNetworks:
    def test_encoder_outputs_unit_latents(self):
        norm = FeatureNormalizer(torch.zeros(7), torch.ones(7))
        z = MotionEncoder(norm, window=4, latent_dim=16, hidden_dims=(32,))(torch.randn(5, 4, 7) * 10)
        assert z.shape == (5, 16)
        torch.testing.assert_close(z.norm(dim=-1), torch.ones(5))

    def test_discriminator_loss_moves_the_right_way_on_a_tiny_batch(self):
        torch.manual_seed(0)
        norm = FeatureNormalizer(torch.zeros(3), torch.ones(3))
        d = ConditionalDiscriminator(norm, window=2, latent_dim=4, hidden_dims=(32,))
        opt = torch.optim.Adam(d.parameters(), lr=1e-2)
        z = F.normalize(torch.randn(16, 4), dim=-1)
        real, fake = torch.randn(16, 2, 3) + 1.0, torch.randn(16, 2, 3) - 1.0
        losses = []
        for _ in range(30):
            loss, _ = L.ternary_discriminator_loss(d(real, z), d(fake, z), d(real, torch.roll(z, 1, 0)))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        assert losses[-1] < 0.7 * losses[0]
        assert (d(real, z) > d(fake, z)).float().mean() > 0.9

    def test_discriminator_learns_to_tell_own_latent_from_another_clips(self):
        """The mismatch term is the only one that needs z: the same windows, right vs wrong latent."""
        torch.manual_seed(0)
        norm = FeatureNormalizer(torch.zeros(3), torch.ones(3))
        d = ConditionalDiscriminator(norm, window=2, latent_dim=16, hidden_dims=(64, 64))
        opt = torch.optim.Adam(d.parameters(), lr=1e-3)
        clips = torch.arange(32) % 4  # four "clips", each its own window pattern and latent
        z = F.normalize(torch.randn(4, 16), dim=-1)[clips]
        real = torch.randn(4, 2, 3)[clips] + 0.05 * torch.randn(32, 2, 3)
        wrong = torch.roll(z, 1, 0)
        for _ in range(150):
            loss, acc = L.ternary_discriminator_loss(d(real, z), d(real + 3.0, z), d(real, wrong))
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert acc["acc_real"] > 0.9 and acc["acc_mismatch"] > 0.9

    def test_gradient_penalty_is_taken_on_normalised_inputs(self):
        """With features of std 0.01, a penalty on raw inputs would be 10^4 times the normalised one."""
        norm = FeatureNormalizer(torch.zeros(3), torch.full((3,), 0.01))
        d = ConditionalDiscriminator(norm, window=1, latent_dim=4, hidden_dims=(8,))
        x = d.normalize(torch.randn(5, 1, 3) * 0.01).requires_grad_(True)
        gp_norm = L.gradient_penalty(d.logit(x, F.normalize(torch.ones(5, 4), dim=-1)), x)
        raw = (torch.randn(5, 1, 3) * 0.01).requires_grad_(True)
        gp_raw = L.gradient_penalty(d(raw, F.normalize(torch.ones(5, 4), dim=-1)), raw)
        assert x.shape == (5, 3)
        assert gp_raw.item() > 1e3 * gp_norm.item() > 0


class TestLatentEnv:
    def test_windows_at_an_episode_boundary_end_in_the_pre_reset_state(self, motion_lib):
        base = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=3, device="cpu"), episode_length=4), motion_lib=motion_lib)
        env = LatentEnv(base, latent_dim=8, disc_window=3)
        for step in range(4):
            z_before = env.latents.clone()
            _, _, dones, extras = env.step(torch.zeros(3, env.num_actions))
        assert dones.all()
        w = extras["disc_windows"]
        torch.testing.assert_close(w[:, -1], extras["observations_before_reset"])
        assert not torch.allclose(w[:, -1], base.obs_t)  # the post-reset state is not in the window
        torch.testing.assert_close(extras["latents"], z_before)  # the latent the policy acted with
        assert extras["disc_valid"].all()
        # the next episode's history starts from its own reset state
        torch.testing.assert_close(env.history, base.obs_t[:, None].expand(-1, 3, -1))
        _, _, _, extras = env.step(torch.zeros(3, env.num_actions))
        assert not extras["disc_valid"].any()

    def test_a_reference_start_begins_with_its_clips_preceding_frames(self, motion_lib):
        from anyskill.learning.motion_features import MotionFeatures

        base = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=6, device="cpu"), reset_mode="reference"), motion_lib=motion_lib)
        env = LatentEnv(base, latent_dim=8, disc_window=4)
        mf = MotionFeatures(motion_lib, base, device="cpu")
        env.reference_rows = mf.rows_before
        env.reset()
        clips, times = base.reset_clip_t.long(), base.reset_time_t
        assert (clips >= 0).all()
        end = torch.ceil(times * motion_lib.fps[clips] - 1e-4).long()  # first frame at or after the start
        for w in range(6):
            c, e = int(clips[w]), int(end[w])
            have = min(e, 3)
            assert int(env.history_len[w]) == 1 + have
            torch.testing.assert_close(env.history[w, -1], base.obs_t[w])
            if have:  # the frames just before the start, oldest first
                torch.testing.assert_close(env.history[w, 3 - have:3], mf.features[int(mf.clip_start[c]) + e - have:int(mf.clip_start[c]) + e])
            torch.testing.assert_close(env.history[w, :3 - have], base.obs_t[w].expand(3 - have, -1))
        # the same clip's start state and frames: a window through a start is a stretch of the motion
        first = mf.rows_before(torch.tensor([0]), torch.tensor([2.0 / 30]), 3)
        assert first[1].tolist() == [2] and torch.equal(first[0][0, 0], first[0][0, 1])  # frame 0 repeated before the clip
        _, _, dones, extras = env.step(torch.zeros(6, env.num_actions))
        assert not dones.any() and extras["disc_valid"].tolist() == [1 + min(int(e), 3) + 1 >= 4 for e in end]

    def test_a_latent_changes_exactly_when_its_timer_runs_out_or_the_world_resets(self):
        """Mid-episode a world keeps its latent until its timer (drawn in latent_steps_min..max) reaches 0, then draws
        a new one and a new timer; a done world (here: time-outs) and a reset draw a new latent at once."""
        lo, hi = 2, 4
        base = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=3, device="cpu"), episode_length=9, reset_mode="default"))
        env = LatentEnv(base, latent_dim=8, disc_window=3, latent_steps_min=lo, latent_steps_max=hi, seed=1)
        assert ((env.latent_timer >= lo) & (env.latent_timer <= hi)).all()
        expirations = resets = 0
        for _ in range(12):
            z0, t0 = env.latents.clone(), env.latent_timer.clone()
            _, _, dones, extras = env.step(torch.zeros(3, env.num_actions))
            torch.testing.assert_close(extras["latents"], z0)  # the step acted with the old latents
            changed = (env.latents != z0).any(-1)
            expired = (t0 == 1) & ~dones
            assert torch.equal(changed[~dones], expired[~dones])
            assert changed[dones].all()
            fresh = expired | dones
            assert torch.equal(env.latent_timer[~fresh], t0[~fresh] - 1)
            assert ((env.latent_timer[fresh] >= lo) & (env.latent_timer[fresh] <= hi)).all()
            torch.testing.assert_close(env.latents.norm(dim=-1), torch.ones(3))
            expirations, resets = expirations + int(expired.sum()), resets + int(dones.sum())
        assert expirations >= 3 and resets == 3  # every world expired mid-episode and timed out once
        z0 = env.latents.clone()
        env.reset()
        assert (env.latents != z0).any(-1).all()
        assert ((env.latent_timer >= lo) & (env.latent_timer <= hi)).all()
        default = LatentEnv(base, latent_dim=8, disc_window=3)  # the defaults: 30..150 control steps
        assert ((default.latent_timer >= 30) & (default.latent_timer <= 150)).all()

    def test_observation_carries_the_latent(self, motion_lib):
        base = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=2, device="cpu")), motion_lib=motion_lib)
        env = LatentEnv(base, latent_dim=8, disc_window=3)
        obs = env.get_observations()["policy"]
        assert obs.shape == (2, base.num_obs + 8)
        torch.testing.assert_close(obs[:, -8:].norm(dim=-1), torch.ones(2))


def _tiny_llc_config(*, num_envs: int, hidden: int, window_buffer: int):
    """The LLC task's config with networks and batches small enough for a CPU test (4 steps per iteration)."""
    from anyskill.tasks.llc_calm import make_config

    env_cfg, latent_cfg, train_cfg = make_config(num_envs=num_envs, device="cpu")
    train_cfg["num_steps_per_env"] = 4
    for part in ("actor", "critic"):
        train_cfg[part]["hidden_dims"] = [hidden]
    train_cfg["algorithm"].update(encoder_hidden_dims=[16], discriminator_hidden_dims=[16], discriminator_batch_size=8,
                                  discriminator_updates=1, policy_window_buffer=window_buffer)
    return env_cfg, latent_cfg, train_cfg


class TestEvaluationWindows:
    def test_fewer_worlds_play_the_first_windows_of_more(self, motion_lib):
        """The fall-rate episodes of a 64-world (CPU) evaluation are the first 64 of a 256-world (GPU) one."""
        from anyskill.learning.evaluate_llc import EVAL_WINDOW_POOL, evaluation_windows
        from anyskill.learning.motion_features import MotionFeatures

        feats = MotionFeatures(motion_lib, HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu")), motion_lib=motion_lib))
        small, clips_s, starts_s = evaluation_windows(feats, 16, 8)
        large, clips_l, starts_l = evaluation_windows(feats, 64, 8)
        assert small.shape == (16, 8, feats.num_features)
        assert torch.equal(clips_s, clips_l[:16]) and torch.equal(starts_s, starts_l[:16]) and torch.equal(small, large[:16])
        torch.testing.assert_close(large, feats.windows(clips_l, starts_l, 8))
        assert len(set(clips_l.tolist())) == 3  # drawn from every clip, not one
        assert (starts_l >= 0).all() and (starts_l + 8 <= feats.clip_num_frames[clips_l]).all()  # whole windows
        more = evaluation_windows(feats, EVAL_WINDOW_POOL + 8, 8)[1]
        assert more.shape == (EVAL_WINDOW_POOL + 8,)


class TestSlowedClips:
    def test_the_velocity_columns_hold_the_clips_velocities(self, motion_lib):
        """Joint rates are the clips' DOF velocities; the root's two 3-vectors keep their norms (heading frame)."""
        from anyskill.learning.motion_features import MotionFeatures

        feats = MotionFeatures(motion_lib, HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu")), motion_lib=motion_lib))
        root, joints = feats.velocity_columns
        frames = motion_lib.all_frames()
        assert (root.stop - root.start, joints.stop - joints.start) == (6, frames.dof_vel.shape[1])
        torch.testing.assert_close(feats.features[:, joints], frames.dof_vel.float(), atol=1e-5, rtol=1e-5)
        for cols, vel in ((slice(root.start, root.start + 3), frames.root_lin_vel), (slice(root.start + 3, root.stop), frames.root_ang_vel)):
            torch.testing.assert_close(feats.features[:, cols].norm(dim=-1), vel.float().norm(dim=-1), atol=1e-4, rtol=1e-4)

    def test_a_slowed_clip_is_the_clip_at_rate_one_a_still_pose_at_zero_and_interpolated_between(self, motion_lib):
        from anyskill.learning.motion_features import MotionFeatures

        feats = MotionFeatures(motion_lib, HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu")), motion_lib=motion_lib))
        clips, starts = torch.tensor([0, 1, 2]), torch.tensor([3, 10, 20])
        torch.testing.assert_close(feats.slowed_windows(clips, starts, 10, torch.ones(3)), feats.windows(clips, starts, 10))
        moving = torch.ones(feats.num_features, dtype=torch.bool)
        for cols in feats.velocity_columns:
            moving[cols] = False
        still = feats.slowed_windows(clips, starts, 10, torch.zeros(3))
        assert (still[..., ~moving] == 0).all()
        torch.testing.assert_close(still[..., moving], feats.windows(clips, starts, 1)[..., moving].expand(-1, 10, -1))
        half = feats.slowed_windows(clips, starts, 10, torch.full((3,), 0.5))
        clip = feats.windows(clips, starts, 5)
        torch.testing.assert_close(half[:, 0::2, moving], clip[..., moving])
        torch.testing.assert_close(half[:, 1::2, moving][:, :4], 0.5 * (clip[:, :-1] + clip[:, 1:])[..., moving])
        torch.testing.assert_close(half[:, 0::2, ~moving], 0.5 * clip[..., ~moving])

    def test_d_learns_slowed_clips_are_fake_only_when_they_weigh(self, motion_lib):
        from anyskill.learning import AtomicRunner

        def train(weight: float) -> dict:
            torch.manual_seed(0)
            env_cfg, latent_cfg, train_cfg = _tiny_llc_config(num_envs=2, hidden=16, window_buffer=8)
            train_cfg["algorithm"].update(discriminator_hidden_dims=[64], discriminator_batch_size=64,
                                          discriminator_learning_rate=1e-3, discriminator_updates=40, slow_clip_weight=weight)
            runner = AtomicRunner(LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg), train_cfg, log_dir=None,
                                  device="cpu")
            runner.alg.calm_update()
            return runner.alg.calm_update()

        off, on = train(0.0), train(1.0)
        # off: logged, not learned: D is never told slowed clips are fake, and pays them as it pays the clips
        assert off["acc_slow"] < 0.5 and on["acc_slow"] > 0.9
        assert on["style_slow"] < 0.5 * off["style_slow"]
        assert on["acc_real"] > 0.8  # and the clips themselves still pass as real


def test_the_shipped_llc_records_the_clips_it_learned_and_an_older_export_reads_as_unlifted(tmp_path):
    """An LLC is evaluated and driven on its own data: the shipped one learned the clips lifted onto their soles;
    an export written before MotionLib lifted them (no ``ground_clearance`` key) loads as unlifted."""
    from anyskill.learning.frozen_llc import FrozenLLC
    from anyskill.asset import load_humanoid_spec
    from anyskill.paths import REPO_ROOT

    shipped = REPO_ROOT / "models" / "llc_default.pt"
    assert FrozenLLC(shipped).ground_clearance == pytest.approx(load_humanoid_spec().foot_clearance(), abs=1e-6)
    blob = torch.load(shipped, map_location="cpu", weights_only=False)
    del blob["ground_clearance"]
    torch.save(blob, tmp_path / "old.pt")
    assert FrozenLLC(tmp_path / "old.pt").ground_clearance == 0.0
    assert FrozenLLC(shipped).root_velocity == FrozenLLC(tmp_path / "old.pt").root_velocity == "data"  # the data's


def test_an_llc_refuses_an_env_of_other_observations_dofs_or_control_rate(tmp_path):
    """check_env names the mismatch: the observation count, the DOF order or count, the control rate."""
    from anyskill.learning.frozen_llc import FrozenLLC
    from anyskill.paths import REPO_ROOT

    shipped = REPO_ROOT / "models" / "llc_default.pt"
    env = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu"), reset_mode="default"))
    FrozenLLC(shipped).check_env(env)  # the env it was trained for passes
    three_keys = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu"), reset_mode="default",
                                       key_bodies=("right_hand", "left_hand", "right_foot")))
    with pytest.raises(ValueError, match=f"expects {env.num_obs} observations, the env gives {three_keys.num_obs}"):
        FrozenLLC(shipped).check_env(three_keys)
    fast = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu", control_hz=60), reset_mode="default"))
    with pytest.raises(ValueError, match="LLC runs at 30 Hz, the env at 60 Hz"):
        FrozenLLC(shipped).check_env(fast)

    def edited(name, **changes):
        blob = torch.load(shipped, map_location="cpu", weights_only=False)
        blob.update(changes)
        torch.save(blob, tmp_path / name)
        return FrozenLLC(tmp_path / name)

    names = list(env.spec.dof_names)
    swapped = names[:3] + [names[4], names[3]] + names[5:]
    with pytest.raises(ValueError, match=f"DOFs differ from the env's at 3: '{names[4]}' vs '{names[3]}'"):
        edited("swapped.pt", dof_names=swapped).check_env(env)
    with pytest.raises(ValueError, match=f"DOFs differ from the env's \\({len(names) - 1} vs {len(names)}\\)"):
        edited("short.pt", dof_names=names[:-1]).check_env(env)
    with pytest.raises(ValueError, match="LLC runs at 60 Hz, the env at 30 Hz"):
        edited("hz.pt", control_hz=60).check_env(env)


def test_body_speed_is_the_mean_speed_of_the_bodies_between_frames():
    from anyskill.learning.evaluate_llc import body_speed

    t = torch.arange(4.0)[:, None, None]  # 4 frames, 2 bodies: one at 0.1 m a frame along x, one at 0.2 m along y
    pos = torch.cat([torch.cat([0.1 * t, 0 * t, 0 * t], -1), torch.cat([0 * t, 0.2 * t, 0 * t], -1)], 1)
    torch.testing.assert_close(body_speed(pos, 30.0), torch.full((3,), 0.15 * 30))
    assert body_speed(pos[:, None].expand(4, 5, 2, 3), 30.0).shape == (3, 5)
    torch.testing.assert_close(body_speed(pos, 30.0, span=3), torch.full((1,), 0.15 * 30))
    still = torch.zeros(4, 2, 3)
    still[..., 2] = 0.01 * (-1) ** t[..., 0]  # standing still, +-1 cm up and down every frame (PD jitter)
    torch.testing.assert_close(body_speed(still, 30.0), torch.full((3,), 0.02 * 30))  # one frame counts the jitter
    torch.testing.assert_close(body_speed(still, 30.0, span=2), torch.zeros(2))  # two frames do not


class TestTinyTraining:
    def test_two_iterations_write_a_checkpoint_that_reloads_to_identical_actions(self, motion_lib, tmp_path):
        from anyskill.learning import latest_checkpoint, train_llc
        from anyskill.tasks.llc_calm import make_config

        env_cfg, latent_cfg, train_cfg = make_config(num_envs=4, device="cpu")
        train_cfg["num_steps_per_env"] = 8
        train_cfg["save_interval"] = 1
        for part in ("actor", "critic"):
            train_cfg[part]["hidden_dims"] = [32, 32]
        a = train_cfg["algorithm"]
        a.update(encoder_hidden_dims=[32], discriminator_hidden_dims=[32], discriminator_batch_size=16, discriminator_updates=2,
                 policy_window_buffer=64)
        runner = train_llc(env_cfg, latent_cfg, train_cfg, tmp_path, iterations=2, motion_lib=motion_lib, progress=False)
        ckpt = latest_checkpoint(tmp_path)
        assert ckpt is not None and ckpt.name == "model_1.pt"
        obs = runner.env.get_observations()
        policy = runner.get_inference_policy()
        with torch.no_grad():
            before = policy(obs).clone()
            z_before = runner.alg.encoder(torch.ones(1, a["encoder_window"], runner.env.env.num_obs))
        for p in list(policy.parameters()) + list(runner.alg.encoder.parameters()):
            p.data.add_(1.0)  # spoil the weights, then reload
        runner.load(str(ckpt))
        with torch.no_grad():
            torch.testing.assert_close(runner.get_inference_policy()(obs), before)
            torch.testing.assert_close(runner.alg.encoder(torch.ones(1, a["encoder_window"], runner.env.env.num_obs)), z_before)
        assert math.isfinite(runner.alg.style_reward(runner.env.history, runner.env.latents).mean().item())

        from anyskill.learning.evaluate_llc import evaluate_llc

        metrics = evaluate_llc(runner, tmp_path / "eval", episode_seconds=0.5, fidelity_seconds=1.0, num_videos=2, run_dir=tmp_path)
        assert metrics["num_clips"] == 3 and 0.0 <= metrics["fall_rate"] <= 1.0 and 0.0 <= metrics["fall_rate_matched"] <= 1.0
        assert len(metrics["episode_fell"]) == runner.env.num_envs and set(metrics["episode_fell"]) <= {0, 1}
        assert metrics["fall_rate"] == pytest.approx(sum(metrics["episode_fell"]) / runner.env.num_envs)
        assert set(metrics["episode_clip"]) <= set(motion_lib.clip_names)
        fall_s = metrics["episode_fall_seconds"]  # when each fallen episode fell, None for the rest
        assert [s is not None for s in fall_s] == [bool(f) for f in metrics["episode_fell"]]
        assert all(0.0 < s <= 0.5 for s in fall_s if s is not None)
        assert metrics["latent_hold_seconds"] == pytest.approx(latent_cfg["latent_steps_max"] / 30)
        assert metrics["fall_rate_within_latent_hold"] == metrics["fall_rate"]  # 0.5 s episodes end within the hold
        base = runner.env.env  # the recorded starts are the ones the episodes' counter draws
        base.restart_reset_sampling(0)
        base.reset()
        assert metrics["episode_start_clip"] == [motion_lib.clip_names[int(c)] for c in base.reset_clip_t.cpu().numpy()]
        assert metrics["episode_start_seconds"] == pytest.approx(base.reset_time_t.cpu().numpy().tolist(), abs=1e-4)
        lengths = {name: float(t) for name, t in zip(motion_lib.clip_names, motion_lib.durations.tolist())}
        assert all(0.0 <= t <= lengths[c] for c, t in zip(metrics["episode_start_clip"], metrics["episode_start_seconds"]))
        assert metrics["fall_rate"] <= metrics["down_rate"] <= 1.0 and metrics["fall_rate_matched"] <= metrics["down_rate_matched"]
        assert 0.0 <= metrics["top1_retrieval"] <= metrics["top5_retrieval"] == 1.0  # 3 clips: the commanded one is always in the top 5
        per_clip = metrics["per_clip"]
        assert [c["clip"] for c in per_clip] == list(motion_lib.clip_names) and all(1 <= c["rank"] <= 3 for c in per_clip)
        assert metrics["top1_retrieval"] == pytest.approx(sum(c["rank"] == 1 for c in per_clip) / 3)
        assert metrics["top1_retrieval_falls_as_miss"] == pytest.approx(sum(c["rank"] == 1 and not c["fell"] for c in per_clip) / 3)
        assert metrics["top5_retrieval_falls_as_miss"] == pytest.approx(1 - metrics["fidelity_fall_rate"])
        assert metrics["fidelity_down_rate"] == sum(c["ended_down"] for c in per_clip) / 3 >= metrics["fidelity_fall_rate"]
        stood = [c["speed_ratio"] for c in per_clip if not c["fell"]]
        assert all(r >= 0 for r in stood) and metrics["frozen_clips"] == sum(r < 0.5 for r in stood)
        assert metrics["clip_speed"] > 0.1 and (metrics["late_speed"] >= 0 or metrics["fall_rate"] == 1.0)
        for name in ("eval.json", "llc_grid.gif", "curves.png"):
            assert (tmp_path / "eval" / name).stat().st_size > 0

        from anyskill.learning.frozen_llc import FrozenLLC, export_llc

        path = export_llc(runner, tmp_path / "llc.pt")
        llc = FrozenLLC(path)
        llc.check_env(runner.env.env)
        assert llc.ground_clearance == motion_lib.ground_clearance == pytest.approx(0.05)  # the clips it learned
        assert llc.motion_options == motion_lib.motion_options == {"ground_clearance": motion_lib.ground_clearance,
                                                                    "root_velocity": "data"}
        assert json.loads((tmp_path / "config.json").read_text())["motion"] == motion_lib.motion_options
        obs = runner.env.get_observations()
        with torch.no_grad():
            want = runner.get_inference_policy()(obs)
        got = llc.act(obs["policy"][:, : llc.num_obs], obs["policy"][:, llc.num_obs :])
        torch.testing.assert_close(got, want, atol=2e-2, rtol=2e-2)  # float16 weights
        assert llc.latents.shape[1] == llc.latent_dim == 64 and set(llc.latent_clip.tolist()) == {0, 1, 2}
        torch.testing.assert_close(llc.latents.norm(dim=-1), torch.ones(len(llc.latents)))

        # the exported file is measured the same way (eval-llc on a shipped LLC), and refuses other clips
        from anyskill.learning.evaluate_llc import frozen_llc_runner

        frozen_runner = frozen_llc_runner(path, env_cfg, latent_cfg, motion_lib)
        again = evaluate_llc(frozen_runner, tmp_path / "eval_frozen", episode_seconds=0.5, fidelity_seconds=1.0, num_videos=2,
                             action_std=0.05)  # actions sampled as in training
        assert metrics["action_std"] == 0.0 and again["action_std"] == 0.05
        assert again["num_clips"] == 3 and again["top5_retrieval"] == 1.0 and 0.0 <= again["fall_rate"] <= 1.0
        assert (tmp_path / "eval_frozen" / "llc_grid.gif").stat().st_size > 0
        with pytest.raises(ValueError, match="clips"):
            frozen_llc_runner(path, env_cfg, latent_cfg, MotionLib(device="cpu", clips=["h_amp_humanoid_walk.npz"]))

    def test_d_sees_the_policys_latents_as_the_current_encoder_puts_them(self, motion_lib):
        from anyskill.learning import AtomicRunner

        env_cfg, latent_cfg, train_cfg = _tiny_llc_config(num_envs=3, hidden=16, window_buffer=12)
        runner = AtomicRunner(LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg), train_cfg, log_dir=None,
                              device="cpu")
        env, alg = runner.env, runner.alg
        enc = lambda src: alg.encoder(alg.motion.windows(src[:, 0], src[:, 1], alg.encoder.window))  # noqa: E731
        with torch.no_grad():
            assert (env.latent_source[:, 0] >= 0).all()
            torch.testing.assert_close(env.latents, enc(env.latent_source))  # each world's z is E of its window
            obs = env.get_observations()
            for _ in range(4):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
            idx = torch.arange(alg._policy_sources.shape[0])
            stored = alg._policy_latents[idx].clone()
            for p in alg.encoder.parameters():
                p.add_(0.05 * torch.randn_like(p))  # E moves on, as it does between rollouts
            now = alg._policy_latent_now(idx)
            torch.testing.assert_close(now, enc(alg._policy_sources[idx]))
            assert not torch.allclose(now, stored, atol=1e-3)

    def test_the_replay_gives_d_half_its_policy_windows_from_earlier_rollouts(self, motion_lib):
        from anyskill.learning import AtomicRunner

        env_cfg, latent_cfg, train_cfg = _tiny_llc_config(num_envs=3, hidden=16, window_buffer=12)
        train_cfg["algorithm"]["policy_replay_size"] = 16  # 2 windows a rollout (it spans 8)
        runner = AtomicRunner(LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg), train_cfg, log_dir=None,
                              device="cpu")
        env, alg = runner.env, runner.alg
        valid = torch.arange(alg._policy_windows.shape[0])
        with torch.no_grad():
            assert alg._policy_batch(valid, 8)[0].shape[0] == 8 and alg._replay_count == 0  # nothing replayed yet
            obs = env.get_observations()
            for _ in range(4):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
        alg.calm_update()
        assert alg._replay_count == 2
        first = alg._policy_windows.clone()
        stored = alg._replay_windows[:2]
        assert all((first == w).all((1, 2)).any() for w in stored)  # copies of this rollout's windows
        alg._policy_windows.fill_(1e3)  # the next rollout, told apart by its value
        with torch.no_grad():
            windows, latents = alg._policy_batch(valid, 8)
        assert (windows[:4] == 1e3).all() and not (windows[4:] == 1e3).any()
        assert all((stored == w).all((1, 2)).any() for w in windows[4:])
        torch.testing.assert_close(latents.norm(dim=-1), torch.ones(8))
        for _ in range(9):
            alg._store_replay(valid)
        assert alg._replay_count == 16 and alg._replay_next == (2 + 9 * 2) % 16

    def test_hard_start_mining_counts_each_ended_episode_by_its_start_clip_and_sets_the_start_weights(self, motion_lib, tmp_path):
        from anyskill.learning import AtomicRunner

        env_cfg, latent_cfg, train_cfg = _tiny_llc_config(num_envs=4, hidden=16, window_buffer=16)
        env_cfg.episode_length = 2  # an episode ends (a time-out) every other step
        train_cfg["algorithm"]["hard_start_share"] = 0.5
        runner = AtomicRunner(LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg), train_cfg, log_dir=None,
                              device="cpu")
        env, alg, mining = runner.env, runner.alg, runner.alg.start_mining
        ended = torch.zeros(motion_lib.num_clips, dtype=torch.float64)
        with torch.no_grad():
            obs = env.get_observations()
            for _ in range(4):
                started = env.env.reset_clip_t.long().clone()  # each world's current episode's start clip
                obs, rewards, dones, extras = env.step(alg.act(obs))
                assert torch.equal(extras["episode_start_clip"], started)
                assert (extras["episode_steps"][dones] == 2).all() and (extras["episode_steps"] <= 2).all()
                ended.index_add_(0, started, dones.double())
                alg.process_env_step(obs, rewards, dones, extras)
        assert ended.sum() == 8 and torch.equal(mining._new_episodes, ended) and mining._new_falls.sum() == 0
        stats = alg._update_start_weights()
        rates = (0.0 + 5 * 0.1) / (ended + 5)  # no falls: the prior, shrunk by the episodes seen
        base = motion_lib.weights.double()
        want = 0.5 * base + 0.5 * base * rates / (base * rates).sum()
        torch.testing.assert_close(mining.weights(), want)
        torch.testing.assert_close(env.env._motion_tensors["clip_cdf"], (want.cumsum(0) / want.sum()).float())
        assert stats["start_fall_rate_max"] == pytest.approx(float(rates.max()))
        # a clip whose episodes fall gets more of the starts; the counts decay once per update
        mining.record(torch.tensor([0, 0, 1]), torch.tensor([True, True, True]), torch.tensor([True, True, False]))
        # a fall at the first step the rule is checked is the start state's, not counted
        mining.record(torch.tensor([1, 2]), torch.tensor([True, True]), torch.tensor([True, False]), torch.tensor([2, 2]), 2)
        mining.update()
        w = mining.weights()
        assert w[0] / base[0] > w[1] / base[1] and w[0] / base[0] > 1.0 and float(w.sum()) == pytest.approx(1.0)
        torch.testing.assert_close(mining.episodes, 0.9 * ended + torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64))
        torch.testing.assert_close(mining.falls, torch.tensor([2.0, 0.0, 0.0], dtype=torch.float64))
        saved = alg.save()  # the counts go into the checkpoint and come back with the start weights
        alg.start_mining.episodes.zero_()
        alg.start_mining.falls.zero_()
        env.env.set_start_weights(base)
        alg.load(saved, None, strict=True)
        torch.testing.assert_close(alg.start_mining.weights(), w)
        torch.testing.assert_close(env.env._motion_tensors["clip_cdf"], (w.cumsum(0) / w.sum()).float())
        with pytest.raises(ValueError, match="hard_start_share"):
            train_cfg["algorithm"]["hard_start_share"] = 1.5
            AtomicRunner(LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg), train_cfg, log_dir=None, device="cpu")

    def test_a_new_run_starts_from_an_exported_llc(self, motion_lib, tmp_path):
        from anyskill.learning import AtomicRunner, train_llc
        from anyskill.learning.frozen_llc import FrozenLLC, export_llc, warm_start_from_export

        def tiny(hidden=32):
            return _tiny_llc_config(num_envs=2, hidden=hidden, window_buffer=16)

        def fresh_runner(cfgs):
            env_cfg, latent_cfg, train_cfg = cfgs
            return AtomicRunner(LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg), train_cfg, log_dir=None,
                                device="cpu")

        source = fresh_runner(tiny())
        with torch.no_grad():
            for p in source.alg.get_policy().parameters():
                p.add_(0.1 * torch.randn_like(p))
            norm = source.alg.actor.obs_normalizer
            norm.train()
            norm.update(3.0 + 2.0 * torch.randn(8, norm._mean.shape[-1]))  # statistics a run would have gathered
        path = export_llc(source, tmp_path / "llc.pt")
        target = fresh_runner(tiny())
        obs = target.env.get_observations()
        windows = torch.randn(3, target.alg.encoder.window, target.env.env.num_obs)
        llc = FrozenLLC(path)
        with torch.no_grad():
            want_actions = llc.act(obs["policy"][:, : llc.num_obs], obs["policy"][:, llc.num_obs :])
            want_z = llc.encoder(windows)
            assert not torch.allclose(target.get_inference_policy()(obs), want_actions, atol=1e-3)
        warm_start_from_export(target, path)
        with torch.no_grad():
            torch.testing.assert_close(target.get_inference_policy()(obs), want_actions)
            torch.testing.assert_close(target.alg.encoder(windows), want_z)
        a_norm, c_norm = target.alg.actor.obs_normalizer, target.alg.critic.obs_normalizer
        torch.testing.assert_close(c_norm._mean, a_norm._mean)
        assert int(c_norm.count) == int(a_norm.count) > 0
        with pytest.raises(ValueError, match="actor mlp"):
            warm_start_from_export(fresh_runner(tiny(hidden=24)), path)
        # a fixed action std is the run's own choice, not the export's: the weights come over, the std stays
        quiet_cfg = tiny()
        quiet_cfg[2]["actor"]["distribution_cfg"]["init_std"] = 0.02
        quiet = fresh_runner(quiet_cfg)
        warm_start_from_export(quiet, path)
        with torch.no_grad():
            torch.testing.assert_close(quiet.get_inference_policy()(obs), want_actions)
        torch.testing.assert_close(quiet.alg.actor.distribution.std_param, torch.full((llc.num_actions,), 0.02))
        assert not torch.allclose(target.alg.actor.distribution.std_param, quiet.alg.actor.distribution.std_param)

        # the latents training starts with come from the loaded encoder (not the untrained one CALM attached
        # with), and the episode lengths are spread
        seen = {}

        def look(self, n, init_at_random_ep_len=False):
            env, alg = self.env, self.alg
            src = env.latent_source
            with torch.no_grad():
                z = alg.encoder(alg.motion.windows(src[:, 0], src[:, 1], alg.encoder.window))
            seen.update(gap=float((z - env.latents).abs().max()), spread=init_at_random_ep_len)

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(AtomicRunner, "learn", look)
            train_llc(*tiny(), tmp_path / "look", iterations=1, motion_lib=motion_lib, progress=False, init_from=path)
        assert seen["gap"] < 1e-5 and seen["spread"]

        run = tmp_path / "run"
        runner = train_llc(*tiny(), run, iterations=1, motion_lib=motion_lib, progress=False, init_from=path)
        assert runner.current_learning_iteration == 0 and (run / "model_0.pt").is_file()
        assert json.loads((run / "config.json").read_text())["init_from"] == str(path)
        with pytest.raises(ValueError, match="resume"):
            train_llc(*tiny(), run, iterations=1, motion_lib=motion_lib, progress=False, init_from=path, resume=True)

        # a warm-up holds the exported policy (weights and normaliser) while critic and D learn, then lets it go
        def states(r):
            return {name: {k: v.clone() for k, v in m.state_dict().items()} for name, m in
                    (("actor", r.alg.actor), ("critic", r.alg.critic), ("disc", r.alg.discriminator))}

        def same(a, b):
            return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

        held_cfg = tiny()
        held_cfg[2]["algorithm"]["policy_warmup_updates"] = 2
        start = fresh_runner(tiny())
        warm_start_from_export(start, path)
        before = states(start)
        run = tmp_path / "held"
        after = states(train_llc(*held_cfg, run, iterations=2, motion_lib=motion_lib, progress=False, init_from=path))
        assert same(after["actor"], before["actor"])
        assert not same(after["critic"], before["critic"]) and not same(after["disc"], before["disc"])
        resumed = train_llc(*held_cfg, run, iterations=1, motion_lib=motion_lib, progress=False, resume=True)
        assert resumed.alg.policy_warmup_updates == 0 and not same(states(resumed)["actor"], before["actor"])
        with pytest.raises(ValueError, match="policy_warmup_updates"):
            bad = tiny()
            bad[2]["algorithm"]["policy_warmup_updates"] = -1
            fresh_runner(bad)

    def test_a_slim_checkpoint_carries_the_run_to_another_folder_and_resumes_it(self, motion_lib, tmp_path):
        """What a GPU session brings back to continue a run (``slim-llc``): all four networks, no optimiser states."""
        import shutil

        from anyskill.learning import AtomicRunner, latest_checkpoint, slim_checkpoint, train_llc

        cfgs = _tiny_llc_config(num_envs=2, hidden=32, window_buffer=16)
        full = train_llc(*cfgs, tmp_path / "full", iterations=2, motion_lib=motion_lib, progress=False)
        ckpt = latest_checkpoint(tmp_path / "full")
        moved = tmp_path / "moved"
        moved.mkdir()
        shutil.copy(tmp_path / "full" / "config.json", moved)
        slim = slim_checkpoint(ckpt, moved / ckpt.name)
        blob = torch.load(slim, map_location="cpu", weights_only=False)
        assert blob["slim"] and not {"optimizer_state_dict", "calm_optimizer_state_dict"} & blob.keys()
        assert blob["critic_state_dict"]["mlp.0.weight"].dtype == torch.float16
        assert blob["actor_state_dict"]["obs_normalizer._mean"].dtype == torch.float32  # statistics keep their precision
        assert slim.stat().st_size < ckpt.stat().st_size / 3

        def nets(r):
            return {name: {k: v.float().clone() for k, v in m.state_dict().items()} for name, m in
                    (("actor", r.alg.actor), ("critic", r.alg.critic), ("encoder", r.alg.encoder), ("disc", r.alg.discriminator))}

        want, seen = nets(full), {}
        with pytest.MonkeyPatch.context() as mp:  # the state the resumed run starts its first update from
            mp.setattr(AtomicRunner, "learn", lambda self, n, init_at_random_ep_len=False: seen.update(nets(self)))
            train_llc(*cfgs, moved, iterations=1, motion_lib=motion_lib, progress=False, resume=True)
        fresh = nets(AtomicRunner(LatentEnv(HumanoidEnv(cfgs[0], motion_lib=motion_lib), **cfgs[1]), cfgs[2], log_dir=None,
                                  device="cpu"))
        for name in want:
            for k in want[name]:
                torch.testing.assert_close(seen[name][k], want[name][k], atol=2e-3, rtol=2e-3)  # float16 weights
            assert any(not torch.allclose(fresh[name][k], want[name][k], atol=1e-2) for k in want[name]), name
        from anyskill.learning.evaluate_llc import load_llc_runner

        loaded = load_llc_runner(slim, *cfgs, motion_lib)  # export-llc and eval-llc take a slim checkpoint as it is
        for k, v in loaded.alg.actor.state_dict().items():
            torch.testing.assert_close(v.float(), want["actor"][k], atol=2e-3, rtol=2e-3)
        resumed = train_llc(*cfgs, moved, iterations=1, motion_lib=motion_lib, progress=False, resume=True)
        assert resumed.current_learning_iteration == full.current_learning_iteration + 1
        assert "optimizer_state_dict" in torch.load(latest_checkpoint(moved), map_location="cpu", weights_only=False)
        with pytest.raises(ValueError, match=r"llc\.pt: not a train-llc checkpoint \(no critic_state_dict"):
            from anyskill.learning.frozen_llc import export_llc

            slim_checkpoint(export_llc(full, tmp_path / "llc.pt"), tmp_path / "x.pt")

    def test_ctrl_c_saves_the_last_finished_update_and_resume_takes_it_up(self, motion_lib, tmp_path, monkeypatch):
        from anyskill.learning import CALM, latest_checkpoint, train_llc
        from anyskill.tasks.llc_calm import make_config

        env_cfg, latent_cfg, train_cfg = make_config(num_envs=2, device="cpu")
        train_cfg["num_steps_per_env"] = 4  # save_interval stays 50: only model_0 would be saved on the way
        for part in ("actor", "critic"):
            train_cfg[part]["hidden_dims"] = [16]
        train_cfg["algorithm"].update(encoder_hidden_dims=[16], discriminator_hidden_dims=[16], discriminator_batch_size=8,
                                      discriminator_updates=1, policy_window_buffer=16)
        update = CALM.update

        def third_update_interrupted(self):
            if self.updates_done == 2:
                raise KeyboardInterrupt
            return update(self)

        monkeypatch.setattr(CALM, "update", third_update_interrupted)
        with pytest.raises(KeyboardInterrupt):
            train_llc(env_cfg, latent_cfg, train_cfg, tmp_path, iterations=5, motion_lib=motion_lib, progress=False)
        assert latest_checkpoint(tmp_path).name == "model_1.pt"  # two updates finished
        monkeypatch.setattr(CALM, "update", update)
        runner = train_llc(env_cfg, latent_cfg, train_cfg, tmp_path, iterations=1, motion_lib=motion_lib, progress=False,
                           resume=True)  # fmt: skip
        assert runner.current_learning_iteration == 2 and latest_checkpoint(tmp_path).name == "model_2.pt"
