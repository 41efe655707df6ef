"""The vectorized env on Warp's CPU device: reference-state init, stepping, resets, divergence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from anyskill.envs import EnvConfig, HumanoidEnv
from anyskill.kernels import observations as ok
from anyskill.motion import MotionLib
from anyskill.sim import PDMode, SimConfig

N = 8


@pytest.fixture(scope="module")
def motion_lib():
    return MotionLib(device="cpu")


@pytest.fixture(scope="module")
def env(motion_lib):
    return HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=N, device="cpu")), motion_lib=motion_lib)


def _motion_obs(env, st) -> np.ndarray:
    """The observation kernel applied to motion data (the discriminator's 'real' features)."""
    f = lambda x, dt=wp.float32: wp.from_torch(x.float().contiguous(), dtype=dt)  # noqa: E731
    obs = wp.zeros((st.root_pos.shape[0], env.num_obs), dtype=wp.float32, device="cpu")
    ok.launch_humanoid_observations(
        f(st.root_pos, wp.vec3), f(st.root_rot, wp.quat), f(st.root_lin_vel, wp.vec3), f(st.root_ang_vel, wp.vec3),
        f(st.dof_pos), f(st.dof_vel), f(st.body_pos, wp.vec3), env.joint_dof_start, env.joint_dof_count, env.key_body_index, obs,
    )
    return obs.numpy()


class TestReferenceStateInit:
    def test_sim_bodies_equal_motion_fk_after_setting_frames(self, env, motion_lib):
        gen = torch.Generator().manual_seed(0)
        clips = motion_lib.sample_clips(N, generator=gen)
        st = motion_lib.state_at(clips, motion_lib.sample_times(clips, generator=gen))
        env.reset_to(torch.arange(N), st)
        np.testing.assert_allclose(env.body_pos_t.numpy(), st.body_pos.numpy(), atol=1e-3)
        body_q = wp.to_torch(env.sim.views.body_q).numpy()[:, env.sim.body_index_np]
        np.testing.assert_allclose(body_q[:, :, :3], st.body_pos.numpy(), atol=1e-3)

    def test_sim_observations_equal_motion_observations(self, env, motion_lib):
        gen = torch.Generator().manual_seed(1)
        clips = motion_lib.sample_clips(N, generator=gen)
        st = motion_lib.state_at(clips, motion_lib.sample_times(clips, generator=gen))
        env.reset_to(torch.arange(N), st)
        np.testing.assert_allclose(env.obs_t.numpy(), _motion_obs(env, st), atol=2e-3)

    def test_a_reference_start_lands_on_its_feet_without_a_kick(self, env, motion_lib):
        """With the feet inside the floor (the data as it comes, ground_clearance=0) contact throws the root up
        at ~0.7 m/s in the first step; lifted by the foot's clearance it starts level with the reference."""
        names = ["h_t_market_customerbasket_idle_m_clipped.npz", "h_t_stand-idle-to-crouch-idle.npz", "h_amp_humanoid_walk.npz",
                 "h_t_walk_normal_m.npz"]  # standing and walking starts (mid-motion frames kick for other reasons too)
        clips = torch.tensor([motion_lib.clip_names.index(n) for n in names]).repeat(N // 4)
        times = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5])
        off, scale = wp.to_torch(env.action_offset), wp.to_torch(env.action_scale)

        def kick(lift: float) -> float:
            st = motion_lib.state_at(clips, times)
            st.root_pos = st.root_pos + torch.tensor([0.0, 0.0, lift])
            env.reset_to(torch.arange(N), st)
            nxt = motion_lib.state_at(clips, times + 1 / 30)
            env.step(((nxt.dof_pos - off) / scale).clamp(-1, 1))  # PD targets on the reference
            return float((wp.to_torch(env.root_lin_vel)[:, 2] - nxt.root_lin_vel[:, 2]).abs().mean())

        lifted, sunk = kick(0.0), kick(-float(motion_lib.ground_lift.min()))
        assert lifted < 0.5 * sunk and sunk > 0.3, (lifted, sunk)

    def test_device_side_reset_samples_the_motion_lib_state(self, env, motion_lib):
        env.reset()
        clips, times = env.reset_clip_t.long(), env.reset_time_t
        assert (clips >= 0).all()
        st = motion_lib.state_at(clips, times)
        np.testing.assert_allclose(env.body_pos_t.numpy(), st.body_pos.numpy(), atol=1e-3)
        np.testing.assert_allclose(wp.to_torch(env.dof_pos).numpy(), st.dof_pos.numpy(), atol=1e-4)
        np.testing.assert_allclose(wp.to_torch(env.root_lin_vel).numpy(), st.root_lin_vel.numpy(), atol=1e-4)


class TestStepping:
    def test_random_actions_stay_finite_and_shaped(self, env):
        env.reset()
        gen = torch.Generator().manual_seed(2)
        for _ in range(10):
            obs, rew, dones, extras = env.step(torch.rand(N, env.num_actions, generator=gen) * 2 - 1)
        assert obs["policy"].shape == (N, 105) and rew.shape == (N,) and dones.shape == (N,)
        assert torch.isfinite(obs["policy"]).all()
        assert extras["time_outs"].dtype == torch.bool

    def test_time_limit_resets_and_keeps_pre_reset_rows(self, motion_lib):
        cfg = EnvConfig(sim=SimConfig(num_worlds=2, device="cpu"), episode_length=3, reset_mode="default")
        env = HumanoidEnv(cfg)
        for step in range(3):
            obs, _, dones, extras = env.step(torch.zeros(2, env.num_actions))
        assert dones.all() and extras["time_outs"].all()
        assert env.episode_length_buf.tolist() == [0, 0]
        np.testing.assert_allclose(obs["policy"][:, 0].numpy(), cfg.default_root_height, atol=1e-6)  # rest pose
        assert (extras["observations_before_reset"][:, 0] < cfg.default_root_height - 1e-3).all()  # sank while stepping

    def test_an_armed_fall_rule_lets_a_crawl_start_go_on_that_the_plain_rule_ends(self, motion_lib):
        """35% of Low_Crawl's frames have the head under 0.5 m: the plain rule ends those starts at the second
        step, the armed one does not (same seed: the same starts)."""
        crawl = torch.zeros(motion_lib.num_clips, dtype=torch.float64)
        crawl[motion_lib.clip_names.index("h_t_Low_Crawl.npz")] = 1.0
        ended = {}
        for armed in (False, True):
            cfg = EnvConfig(sim=SimConfig(num_worlds=16, device="cpu"), min_body_height={"head": 0.5}, fall_rule_armed=armed)
            env = HumanoidEnv(cfg, motion_lib=motion_lib)
            env.set_start_weights(crawl)
            env.reset()
            low = env.head_height_t < 0.47  # well under: a start at 0.48-0.5 m rises above 0.5 m in a step
            for _ in range(2):
                env.step(torch.zeros(16, env.num_actions))
            ended[armed] = env.terminated_t.clone()
            if armed:
                assert (wp.to_torch(env.fall_armed)[env.head_height_t > 0.5, env.head_index]).all()
        assert 0 < low.sum() < 16
        assert ended[False][low].all() and not ended[True][low].any()

    def test_a_diverged_world_is_reset_and_counted_not_fatal(self, env):
        env.reset()
        before = env.divergence_total()
        wp.to_torch(env.sim.views.joint_q)[1, 10] = float("nan")
        _, _, dones, _ = env.step(torch.zeros(N, env.num_actions))
        assert dones[1] and env.divergence_total() == before + 1
        for _ in range(3):
            obs, _, _, _ = env.step(torch.zeros(N, env.num_actions))
        assert torch.isfinite(obs["policy"]).all()
        assert env.divergence_total() == before + 1

    def test_a_root_beyond_the_max_distance_or_a_nan_rate_is_reset_to_a_finite_state_and_counted(self, env):
        """A world whose root left max_root_distance, or with a NaN joint rate, is flagged diverged and
        terminated, counted once each, and comes back reset near the origin with finite observations."""
        env.reset()
        before = env.divergence_total()
        far = env.cfg.max_root_distance + 500.0
        wp.to_torch(env.sim.views.joint_q)[2, env.sim.root_q_start] += far
        wp.to_torch(env.sim.views.joint_qd)[5, 7] = float("nan")
        obs, _, dones, _ = env.step(torch.zeros(N, env.num_actions))
        hit = torch.zeros(N, dtype=torch.bool)
        hit[[2, 5]] = True
        assert torch.equal(env.diverged_t, hit) and torch.equal(env.terminated_t, hit) and torch.equal(dones, hit)
        assert env.divergence_total() == before + 2
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(env.body_pos_t).all()
        assert (env.body_pos_t[[2, 5], 0, :2].norm(dim=-1) < 50).all()  # back near the motion's start, not far off
        assert torch.isfinite(wp.to_torch(env.sim.views.joint_q)).all() and torch.isfinite(wp.to_torch(env.sim.views.joint_qd)).all()
        assert env.episode_length_buf[hit].tolist() == [0, 0]
        env.step(torch.zeros(N, env.num_actions))
        assert env.divergence_total() == before + 2  # counted once, not again

    def test_start_weights_choose_the_start_clips_and_bad_weights_are_refused(self, env, motion_lib):
        two = torch.zeros(motion_lib.num_clips, dtype=torch.float64)
        two[[3, 7]] = torch.tensor([1.0, 3.0], dtype=torch.float64)
        try:
            env.set_start_weights(two)
            clips = []
            for _ in range(6):
                env.reset()
                clips += env.reset_clip_t.tolist()
            assert set(clips) == {3, 7} and 0.55 < clips.count(7) / len(clips) < 0.95  # 3 to 1, 48 starts
            with pytest.raises(ValueError, match="start weights"):
                env.set_start_weights(torch.ones(motion_lib.num_clips - 1))
            with pytest.raises(ValueError, match="start weights"):
                env.set_start_weights(-two)
        finally:
            env.set_start_weights(motion_lib.weights)
        torch.testing.assert_close(env._motion_tensors["clip_cdf"], motion_lib.frame_table()["clip_cdf"])

    def test_a_reset_by_mask_resets_only_the_masked_worlds(self, env):
        env.reset()
        for _ in range(3):
            env.step(torch.zeros(N, env.num_actions))
        before, steps = env.body_pos_t.clone(), env.episode_length_buf.clone()
        mask = torch.zeros(N, dtype=torch.bool)
        mask[[2, 5]] = True
        env.reset(mask)
        assert (env.episode_length_buf[mask] == 0).all() and torch.equal(env.episode_length_buf[~mask], steps[~mask])
        torch.testing.assert_close(env.body_pos_t[~mask], before[~mask])
        assert not torch.allclose(env.body_pos_t[mask], before[mask])
        env.reset(torch.zeros(N, dtype=torch.bool))  # nobody: nothing moves
        torch.testing.assert_close(env.body_pos_t[~mask], before[~mask])

    def test_implicit_pd_is_stable_under_random_actions(self):
        env = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=4, device="cpu", pd_mode=PDMode.IMPLICIT), reset_mode="default"))
        gen = torch.Generator().manual_seed(3)
        for _ in range(45):
            env.step(torch.rand(4, env.num_actions, generator=gen) * 2 - 1)
        assert env.divergence_total() == 0

    def test_explicit_torques_read_the_state_of_each_substep(self):
        """The solver swaps its two states every substep: the torque kernel must read the one being stepped."""
        env = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=2, device="cpu", pd_mode=PDMode.EXPLICIT), reset_mode="default"))
        sim, seen = env.sim, []
        sim.simulate(pre_substep=lambda: seen.append(sim.latest_views().joint_q.ptr == sim.state_0.joint_q.ptr))
        assert len(seen) == sim.substeps >= 2 and all(seen)
        assert sim.latest_views().joint_q.ptr == sim.views.joint_q.ptr  # whole control steps end in `views`


class TestScenes:
    def test_resets_pose_the_humanoid_of_every_world_with_a_free_scene_object(self, tmp_path, motion_lib):
        from pxr import Gf, Usd, UsdGeom, UsdPhysics

        path = tmp_path / "ball.usda"
        stage = Usd.Stage.CreateNew(str(path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        ball = UsdGeom.Xform.Define(stage, "/ball")  # a free rigid body: a second articulation per world
        ball.AddTranslateOp().Set(Gf.Vec3d(1.0, 0.0, 0.15))
        UsdPhysics.RigidBodyAPI.Apply(ball.GetPrim())
        UsdPhysics.CollisionAPI.Apply(UsdGeom.Sphere.Define(stage, "/ball/geom").GetPrim())
        stage.GetRootLayer().Save()
        env = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=4, device="cpu", scene_paths=(str(path),))), motion_lib=motion_lib)
        assert env.sim.model.articulation_count == 8
        gen = torch.Generator().manual_seed(5)
        clips = motion_lib.sample_clips(4, generator=gen)
        st = motion_lib.state_at(clips, motion_lib.sample_times(clips, generator=gen))
        env.reset_to(torch.arange(4), st)
        np.testing.assert_allclose(env.body_pos_t.numpy(), st.body_pos.numpy(), atol=1e-3)


class TestBadConfig:
    def test_unknown_key_body_is_named(self):
        with pytest.raises(ValueError, match="left_paw"):
            HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu"), key_bodies=("left_paw",), reset_mode="default"))

    def test_reference_reset_without_motions_is_explained(self):
        with pytest.raises(ValueError, match="MotionLib"):
            HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu")))

    def test_missing_asset_names_the_path(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nothere.usda"):
            HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=1, device="cpu", asset_path=str(tmp_path / "nothere.usda")), reset_mode="default"))


class TestStepRootVelocity:
    """On a library with ``root_velocity="step"`` the env measures the simulator's root velocity as the clips' are:
    the root's displacement and turn over the control step, not the instantaneous velocity."""

    @pytest.fixture(scope="class")
    def step_env(self):
        lib = MotionLib(device="cpu", clips=["h_amp_humanoid_walk.npz", "h_t_walk_normal_m.npz"], root_velocity="step")
        return HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=N, device="cpu")), motion_lib=lib), lib

    def test_velocity_over_the_step_and_a_reset_worlds_own(self, step_env, env):
        from anyskill import rotations as rot

        e, lib = step_env
        assert e.step_root_velocity and not env.step_root_velocity
        clips = torch.arange(N) % 2
        times = torch.linspace(0.2, 1.5, N)
        st = lib.state_at(clips, times)
        e.reset_to(torch.arange(N), st)
        np.testing.assert_allclose(e.obs_t.numpy(), _motion_obs(e, st), atol=2e-3)  # just reset: the state's own
        pos0, rot0 = wp.to_torch(e.root_pos).clone(), wp.to_torch(e.root_rot).clone()
        off, scale = wp.to_torch(e.action_offset), wp.to_torch(e.action_scale)
        _, _, dones, _ = e.step(((lib.state_at(clips, times + 1 / 30).dof_pos - off) / scale).clamp(-1, 1))
        assert not bool(dones.any())
        pos1, rot1 = wp.to_torch(e.root_pos), wp.to_torch(e.root_rot)
        lin, ang = wp.to_torch(e.root_lin_vel), wp.to_torch(e.root_ang_vel)
        torch.testing.assert_close(lin, (pos1 - pos0) * 30.0, atol=1e-4, rtol=0)
        turn = rot.quat_to_exp_map(rot.quat_normalize(rot.quat_mul(rot1, rot.quat_conjugate(rot0)))) * 30.0
        torch.testing.assert_close(ang, turn, atol=1e-3, rtol=0)
        assert float((lin - st.root_lin_vel).norm(dim=-1).mean()) > 1e-3  # it moved on from the start's velocity
        # a world reset now starts with its start state's velocity; the others keep the step's
        before = lin.clone()
        e.reset(torch.tensor([0]))
        start = lib.state_at(e.reset_clip_t[:1].long(), e.reset_time_t[:1])
        torch.testing.assert_close(wp.to_torch(e.root_lin_vel)[0], start.root_lin_vel[0], atol=1e-4, rtol=0)
        torch.testing.assert_close(wp.to_torch(e.root_lin_vel)[1:], before[1:])
