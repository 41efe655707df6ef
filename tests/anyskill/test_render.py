"""BatchRenderer on a small CPU HumanoidSim: output contract, symmetry, tracking, poses, scenes, bench."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import warp as wp

from anyskill.render import BatchRenderer, CameraConfig, ShadingConfig, render_motion
from anyskill.sim import HumanoidSim, SimConfig

N = 3
SYMMETRIC_LIGHT = ShadingConfig(light_dir=(0.6, 0.0, 1.0))  # in the humanoid's plane of symmetry (y = 0)


@pytest.fixture(scope="module")
def sim():
    return HumanoidSim(SimConfig(num_worlds=N, device="cpu"))


def set_root(sim, root_pos, yaw, pitch=0.0, dof_pos=None):
    """Put world i at root position root_pos[i] with heading yaw[i] [rad] (and pitch about y), joints at rest."""
    n = sim.num_worlds
    root_pos = torch.as_tensor(root_pos, dtype=torch.float32)
    yaw = torch.as_tensor(yaw, dtype=torch.float32)
    qz = torch.stack([torch.zeros(n), torch.zeros(n), torch.sin(yaw / 2), torch.cos(yaw / 2)], -1)
    qy = torch.tensor([0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)]).expand(n, 4)
    from anyskill.rotations import quat_mul

    zeros3, d = torch.zeros(n, 3), len(sim.spec.dof_names)
    dof = torch.zeros(n, d) if dof_pos is None else dof_pos
    sim.set_joint_state(torch.arange(n), root_pos, quat_mul(qz, qy), zeros3, zeros3, dof, torch.zeros(n, d))


def rest(sim):
    set_root(sim, [[0.0, 0.0, 0.89]] * sim.num_worlds, [0.0] * sim.num_worlds)


def pixel_of(camera_pose, point, width, height, fov_deg):
    """Numpy pinhole projection (column, row) of a world point with a camera pose (p, q xyzw), looks along -z."""
    p, q = camera_pose[:3].astype(np.float64), camera_pose[3:].astype(np.float64)
    x, y, z, w = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    c = R.T @ (point - p)
    t = math.tan(math.radians(fov_deg) / 2)
    u, v = c[0] / -c[2] / (t * width / height), c[1] / -c[2] / t
    return (u + 1) / 2 * width, (1 - v) / 2 * height


class TestOutput:
    def test_shape_range_device_and_zero_copy(self, sim):
        rest(sim)
        r = BatchRenderer(sim, CameraConfig(width=40, height=32))
        img = r.render()
        assert img.shape == (N, 32, 40, 3) and img.dtype == torch.float32 and img.device.type == "cpu"
        assert 0.0 <= float(img.min()) and float(img.max()) <= 1.0
        assert img.data_ptr() == r._buffers["image"].ptr  # a view of the Warp output, no copy
        assert r.hit_shape.shape == (N, 32, 40)
        assert r.shape_count == r.humanoid_shape_count == 18  # the ground plane is not a shape

    def test_uint8_option(self, sim):
        rest(sim)
        f = BatchRenderer(sim, CameraConfig(width=24, height=24)).render().clone()
        u = BatchRenderer(sim, CameraConfig(width=24, height=24, uint8=True)).render()
        assert u.dtype == torch.uint8
        assert (u.float() - f * 255).abs().max() <= 0.5 + 1e-3

    def test_sky_on_top_ground_at_the_bottom_humanoid_in_the_middle(self, sim):
        rest(sim)
        r = BatchRenderer(sim, CameraConfig(width=64, height=64))
        img = r.render()[0]
        sky, ground = img[0].mean(0), img[-1].mean(0)
        assert sky[2] > sky[0] + 0.1  # blue sky
        assert abs(float(ground[0] - ground[2])) < 0.1  # grey ground
        rows = (r.hit_shape[0] >= 0).any(1).nonzero()[:, 0]
        assert 25 < len(rows) < 45 and rows.min() > 5 and rows.max() < 58  # the humanoid, whole, in the middle

    def test_unknown_target_body_is_an_error(self, sim):
        with pytest.raises(ValueError, match="target_body"):
            BatchRenderer(sim, CameraConfig(target_body="tail"))

    def test_silhouette_mode_is_the_hit_mask(self, sim):
        rest(sim)
        r = BatchRenderer(sim, CameraConfig(width=48, height=48), ShadingConfig(silhouette=True))
        img = r.render()
        assert set(torch.unique(img).tolist()) == {0.0, 1.0}
        assert torch.equal(img[..., 0] == 1.0, r.hit_shape >= 0)


class TestSymmetry:
    def test_rest_pose_seen_from_the_front_is_mirror_symmetric(self, sim):
        """The humanoid is symmetric under y -> -y; the camera at (3, 0, 1) is in that plane, so is the light."""
        rest(sim)
        r = BatchRenderer(sim, CameraConfig(width=96, height=96), SYMMETRIC_LIGHT)
        img = r.render()[0].numpy()
        mirror = img[:, ::-1]
        diff = np.abs(img - mirror).max(-1)
        assert diff.mean() < 2e-3
        assert (diff > 0.05).mean() < 0.002
        hit = r.hit_shape[0].numpy() >= 0
        assert (hit != hit[:, ::-1]).mean() < 0.002
        # and it is not trivially symmetric: turning the humanoid breaks it
        set_root(sim, [[0.0, 0.0, 0.89]] * N, [0.6] * N)
        turned = r.render()[0].numpy()
        assert np.abs(turned - turned[:, ::-1]).max(-1).mean() > 10 * diff.mean()


class TestTracking:
    @pytest.mark.parametrize("follow", [False, True])
    def test_tracked_pelvis_is_at_the_image_centre(self, sim, follow):
        res, fov = 65, 45.0
        set_root(sim, [[0.0, 0.0, 0.89], [1.2, 0.7, 0.95], [-0.8, -1.1, 0.7]], [0.0, 0.5, -0.4], pitch=0.2)
        r = BatchRenderer(sim, CameraConfig(width=res, height=res, fov_deg=fov, follow=follow))
        r.render()
        body_q = wp.to_torch(sim.views.body_q).numpy()
        pelvis = int(sim.body_index_np[0])
        pelvis_shapes = [i for i, b in enumerate(r.shape_body_names) if b == "pelvis"]
        for w in range(N):
            u, v = pixel_of(r.camera_pose[w].numpy(), body_q[w, pelvis, :3].astype(np.float64), res, res, fov)
            assert u == pytest.approx(res / 2, abs=1e-3) and v == pytest.approx(res / 2, abs=1e-3)
            assert int(r.hit_shape[w, res // 2, res // 2]) in pelvis_shapes
            eye = np.array(CameraConfig().offset) + (np.r_[body_q[w, pelvis, :2], 0.0] if follow else 0.0)
            np.testing.assert_allclose(r.camera_pose[w, :3].numpy(), eye, atol=1e-5)

    def test_other_target_body(self, sim):
        rest(sim)
        r = BatchRenderer(sim, CameraConfig(width=33, height=33, target_body="right_hand"))
        r.render()
        assert r.shape_body_names[int(r.hit_shape[0, 16, 16])] == "right_hand"  # the hand sphere is at its origin

    def test_render_poses_matches_render(self, sim):
        set_root(sim, [[0.0, 0.0, 0.89], [1.2, 0.7, 0.95], [-0.8, -1.1, 0.7]], [0.0, 0.5, -0.4])
        r = BatchRenderer(sim, CameraConfig(width=40, height=40))
        want = r.render().clone()
        sim_q = wp.to_torch(sim.views.body_q).clone()
        canonical = sim_q[:, torch.as_tensor(sim.body_index_np).long()]  # (N, 15, 7) in spec.body_names order
        torch.testing.assert_close(r.render_poses(canonical), want)
        torch.testing.assert_close(r.render_poses(sim_q, order="sim"), want)
        two = r.render_poses(canonical[:2])
        assert two.shape[0] == 2
        torch.testing.assert_close(two, want[:2])
        with pytest.raises(ValueError, match="body_q"):
            r.render_poses(sim_q[:, :4])


class TestCulling:
    """Screen-space culling skips work, never pixels: the image is the same with it on or off."""

    def _pose(self, sim, seed):
        g = torch.Generator().manual_seed(seed)
        d = len(sim.spec.dof_names)
        dof = (torch.rand(N, d, generator=g) * 2 - 1) * 1.2
        # a standing humanoid, one leaning over and turned, one right in front of the eye (3, 0, 1)
        set_root(sim, [[0.0, 0.0, 0.89], [0.6, -0.9, 0.6], [2.55, 0.1, 0.95]], [0.3, 2.0, -0.7], pitch=0.6, dof_pos=dof)

    @pytest.mark.parametrize("light", [(0.55, 0.35, 1.0), (-0.9, 0.6, 0.25)])
    def test_same_image_and_hits_with_and_without(self, sim, light):
        cam = CameraConfig(width=48, height=40, fov_deg=60.0)
        on = BatchRenderer(sim, cam, ShadingConfig(light_dir=light, supersample=2, cull=True))
        off = BatchRenderer(sim, cam, ShadingConfig(light_dir=light, supersample=2, cull=False))
        for seed in range(3):
            self._pose(sim, seed)
            want, want_hit = off.render().clone(), off.hit_shape.clone()
            torch.testing.assert_close(on.render(), want, atol=0, rtol=0)
            assert torch.equal(on.hit_shape, want_hit)
            assert (want_hit >= 0).any()

    def test_bounds_leave_most_pixels_and_ground_out(self, sim):
        rest(sim)
        r = BatchRenderer(sim, CameraConfig(width=64, height=64))
        r.render()
        shape_rect, shadow_box, row_mask, col_mask = r._buffers["bounds"]
        rect = wp.to_torch(shape_rect)[:, : r.shape_count]  # (N, S, 4) rows, columns
        rows = torch.arange(64.0)[:, None, None, None]
        cols = torch.arange(64.0)[None, :, None, None]
        inside = (rows >= rect[..., 0]) & (rows <= rect[..., 1]) & (cols >= rect[..., 2]) & (cols <= rect[..., 3])
        assert inside.float().mean() < 0.1  # (pixel, shape) pairs left to test, of all
        # the pixel masks hold the same (pixel, shape) pairs: bit s of row word & column word
        both = wp.to_torch(row_mask)[:, :, None, 0].long() & wp.to_torch(col_mask)[:, None, :, 0].long()  # (N, H, W)
        bits = (both[..., None] >> torch.arange(r.shape_count)) & 1  # (N, H, W, S)
        assert torch.equal(bits.permute(1, 2, 0, 3).bool(), inside)
        hit = r.hit_shape.permute(1, 2, 0)  # (H, W, N)
        for s in range(r.shape_count):  # every pixel a shape covers is inside its rectangle
            assert inside[..., s][hit == s].all()
        box = wp.to_torch(shadow_box)  # (N, 4) x, y [m]: around the humanoid, not the floor
        assert ((box[:, 1] - box[:, 0]) < 4.0).all() and ((box[:, 3] - box[:, 2]) < 4.0).all()


class TestRenderMotion:
    def test_frames_batched_through_the_sim_match_single_renders(self, sim):
        t = 5
        frames = SimpleNamespace(
            root_pos=torch.tensor([[0.1 * k, 0.0, 0.89] for k in range(t)]),
            root_rot=torch.tensor([[0.0, 0.0, math.sin(0.2 * k), math.cos(0.2 * k)] for k in range(t)]),
            root_lin_vel=torch.zeros(t, 3), root_ang_vel=torch.zeros(t, 3),
            dof_pos=torch.zeros(t, 28), dof_vel=torch.zeros(t, 28),
        )  # fmt: skip
        cam = CameraConfig(width=32, height=32)
        out = render_motion(frames, camera=cam, sim=sim)  # 3 worlds: batches of 3 + 2 frames
        assert out.shape == (t, 32, 32, 3) and out.dtype == torch.uint8
        r = BatchRenderer(sim, CameraConfig(width=32, height=32, uint8=True))
        for k in (0, 4):
            set_root(sim, frames.root_pos[k].expand(N, 3), [0.4 * k] * N)
            assert torch.equal(r.render()[0], out[k])


class TestSceneShapes:
    def test_static_and_dynamic_scene_shapes_are_drawn(self, tmp_path):
        pxr = pytest.importorskip("pxr")
        from pxr import Gf, Usd, UsdGeom, UsdPhysics

        path = tmp_path / "scene.usda"
        stage = Usd.Stage.CreateNew(str(path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        UsdGeom.Xform.Define(stage, "/scene")
        box = UsdGeom.Cube.Define(stage, "/scene/box")  # static collider (no body)
        box.CreateSizeAttr(1.0)
        box.AddTranslateOp().Set(Gf.Vec3d(0.8, -0.6, 0.25))
        box.AddScaleOp().Set(Gf.Vec3f(0.5, 0.5, 0.5))
        UsdPhysics.CollisionAPI.Apply(box.GetPrim())
        ball = UsdGeom.Xform.Define(stage, "/scene/ball")  # a rigid body with a sphere
        ball.AddTranslateOp().Set(Gf.Vec3d(0.8, 0.6, 0.15))
        UsdPhysics.RigidBodyAPI.Apply(ball.GetPrim())
        sphere = UsdGeom.Sphere.Define(stage, "/scene/ball/geom")
        sphere.CreateRadiusAttr(0.15)
        UsdPhysics.CollisionAPI.Apply(sphere.GetPrim())
        stage.GetRootLayer().Save()
        del pxr

        scene_sim = HumanoidSim(SimConfig(num_worlds=2, device="cpu", scene_paths=(str(path),)))
        res, fov = 64, 45.0
        r = BatchRenderer(scene_sim, CameraConfig(width=res, height=res, fov_deg=fov))
        img = r.render()
        assert r.shape_count == r.humanoid_shape_count + 2
        box_id, ball_id = r.shape_labels.index("box"), r.shape_labels.index("geom")
        for w in range(2):
            cam = r.camera_pose[w].numpy()
            for sid, centre in ((box_id, [0.8, -0.6, 0.25]), (ball_id, [0.8, 0.6, 0.15])):
                u, v = pixel_of(cam, np.array(centre), res, res, fov)
                assert int(r.hit_shape[w, int(v), int(u)]) == sid
        np.testing.assert_allclose(img[0].numpy(), img[1].numpy())
        # reference poses (canonical order) draw the humanoid alone
        canonical = wp.to_torch(scene_sim.views.body_q)[:, torch.as_tensor(scene_sim.body_index_np).long()]
        r.render_poses(canonical)
        assert int(r.hit_shape.max()) < r.humanoid_shape_count


class TestRenderMotionCommand:
    def test_writes_a_gif_of_the_first_frames(self, tmp_path):
        import imageio.v2 as imageio

        from anyskill.cli import main
        from anyskill.paths import DataNotFoundError, data_root

        try:
            data_root()
        except DataNotFoundError as exc:
            pytest.skip(str(exc))
        out = tmp_path / "walk.gif"
        main(["render-motion", "h_amp_humanoid_walk", "--out", str(out), "--frames", "3", "--batch", "2",
              "--size", "32", "--supersample", "1", "--device", "cpu"])  # fmt: skip
        frames = imageio.mimread(out)
        assert len(frames) == 3 and frames[0].shape[:2] == (32, 32)
        assert not np.array_equal(frames[0], frames[2])  # the humanoid moved
