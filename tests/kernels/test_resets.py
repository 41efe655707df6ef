"""The reset kernel on a synthetic two-clip motion table (CPU), against numpy."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from anyskill.kernels import resets

DEV = "cpu"
D = 2  # DOFs


def _table():
    """Clip 0: 3 frames at 10 fps, weight 0.25; clip 1: 2 frames at 5 fps, weight 0.75. Values linear in time."""
    fps = np.array([10.0, 5.0], np.float32)
    frames = np.array([3, 2], np.int32)
    start = np.array([0, 3], np.int32)
    f = 5
    root_pos = np.zeros((f, 3), np.float32)
    root_pos[:, 0] = [0.0, 0.1, 0.2, 5.0, 6.0]
    root_pos[:, 2] = 1.0
    root_rot = np.tile(np.array([0, 0, 0, 1], np.float32), (f, 1))
    lin = np.zeros((f, 3), np.float32)
    lin[:, 0] = 1.0
    ang = np.zeros((f, 3), np.float32)
    ang[:, 2] = 2.0
    dof = np.stack([np.array([0.0, 0.1, 0.2, 1.0, 1.5]), np.array([3.0, 3.1, 3.2, 0.0, 0.0])], 1).astype(np.float32)
    dof_next = np.concatenate([dof[1:3], dof[2:3], dof[4:5], dof[4:5]]).astype(np.float32)
    dof_vel = np.ones((f, D), np.float32)
    a = lambda x, dt=wp.float32: wp.array(x, dtype=dt, device=DEV)  # noqa: E731
    return [a(np.array([0.25, 1.0], np.float32)), a(start, wp.int32), a(frames, wp.int32), a(fps),
            a((frames - 1) / fps), a(root_pos, wp.vec3), a(root_rot, wp.quat), a(lin, wp.vec3), a(ang, wp.vec3),
            a(dof), a(dof_next), a(dof_vel), a(np.array([0.0, 0.0], np.float32))]


def _run(n, done, *, prob=1.0, seed=1, com=(0.0, 0.0, 0.0), center=0):
    q = wp.array(np.full((n, 7 + D), 9.0, np.float32), dtype=wp.float32, device=DEV)
    qd = wp.array(np.full((n, 6 + D), 9.0, np.float32), dtype=wp.float32, device=DEV)
    ep = wp.array(np.full(n, 7, np.int32), dtype=wp.int32, device=DEV)
    out = dict(reset_mask=wp.zeros(n, dtype=wp.bool, device=DEV), reset_clip=wp.full(n, -2, dtype=wp.int32, device=DEV),
               reset_time=wp.zeros(n, dtype=wp.float32, device=DEV))
    b = lambda x: wp.array(np.asarray(x, bool), dtype=wp.bool, device=DEV)  # noqa: E731
    wp.launch(
        resets.reset_worlds, dim=n,
        inputs=[b(done), b(np.zeros(n)), b(np.zeros(n)), 1, seed, wp.zeros(1, dtype=wp.int32, device=DEV), prob, center, 0.9,
                *_table(), 0, 0, 0, wp.array([7, 8], dtype=wp.int32, device=DEV), wp.array([6, 7], dtype=wp.int32, device=DEV),
                wp.array(np.tile(np.array(com, np.float32), (n, 1, 1)), dtype=wp.vec3, device=DEV)],
        outputs=[q, qd, ep, out["reset_mask"], out["reset_clip"], out["reset_time"]], device=DEV,
    )
    return q.numpy(), qd.numpy(), ep.numpy(), {k: v.numpy() for k, v in out.items()}


class TestResetWorlds:
    def test_only_finished_worlds_change(self):
        q, qd, ep, out = _run(4, [True, False, True, False])
        assert out["reset_mask"].tolist() == [True, False, True, False]
        assert ep.tolist() == [0, 7, 0, 7]
        assert (q[[1, 3]] == 9.0).all() and (qd[[1, 3]] == 9.0).all()

    def test_clips_follow_the_weights(self):
        _, _, _, out = _run(4000, np.ones(4000))
        share = np.mean(out["reset_clip"] == 1)
        assert share == pytest.approx(0.75, abs=0.03)

    def test_state_is_the_lerp_between_neighbouring_frames(self):
        q, qd, _, out = _run(64, np.ones(64))
        for w in range(64):
            clip, t = out["reset_clip"][w], out["reset_time"][w]
            if clip == 0:
                x = t * 10.0
                np.testing.assert_allclose(q[w, 0], 0.1 * x, atol=1e-5)  # root x moves 0.1 per frame
                np.testing.assert_allclose(q[w, 7], 0.1 * x, atol=1e-5)
                np.testing.assert_allclose(q[w, 8], (3.0 + 0.1 * x + np.pi) % (2 * np.pi) - np.pi, atol=1e-5)  # wrapped into [-pi, pi)
            else:
                x = t * 5.0
                np.testing.assert_allclose(q[w, 0], 5.0 + x, atol=1e-5)
                np.testing.assert_allclose(q[w, 7], 1.0 + 0.5 * x, atol=1e-5)
            np.testing.assert_allclose(q[w, 3:7], [0, 0, 0, 1], atol=1e-6)
            np.testing.assert_allclose(qd[w, 6:8], 1.0, atol=1e-6)

    def test_centred_starts_keep_height_rotation_and_joints(self):
        q, qd, _, out = _run(16, np.ones(16))
        qc, qdc, _, outc = _run(16, np.ones(16), center=1)
        assert (out["reset_clip"] == outc["reset_clip"]).all() and (out["reset_time"] == outc["reset_time"]).all()
        assert np.abs(q[:, :2]).max() > 0.1 and (qc[:, :2] == 0).all()
        np.testing.assert_array_equal(qc[:, 2:], q[:, 2:])
        np.testing.assert_array_equal(qdc, qd)

    def test_root_velocity_is_converted_to_the_centre_of_mass(self):
        _, qd, _, _ = _run(2, [True, True], com=(0.1, 0.0, 0.0))
        # v_com = v_origin + w x r = (1, 0, 0) + (0, 0, 2) x (0.1, 0, 0) = (1, 0.2, 0)
        np.testing.assert_allclose(qd[:, :3], [[1.0, 0.2, 0.0]] * 2, atol=1e-6)
        np.testing.assert_allclose(qd[:, 3:6], [[0.0, 0.0, 2.0]] * 2, atol=1e-6)

    def test_rest_pose_when_reference_init_is_off(self):
        q, qd, _, out = _run(3, [True, True, True], prob=0.0)
        assert (out["reset_clip"] == -1).all()
        np.testing.assert_allclose(q[:, :7], [[0, 0, 0.9, 0, 0, 0, 1]] * 3, atol=1e-7)
        assert (q[:, 7:] == 0).all() and (qd == 0).all()


class TestZeroMaskedRows:
    def test_zeroes_only_masked_rows(self):
        vals = wp.array(np.ones((3, 4), np.float32), dtype=wp.float32, device=DEV)
        wp.launch(resets.zero_masked_rows, dim=(3, 4), inputs=[wp.array([True, False, True], dtype=wp.bool, device=DEV), vals], device=DEV)
        assert vals.numpy().sum(axis=1).tolist() == [0.0, 4.0, 0.0]


class TestWorldMaskToArticulations:
    def test_every_articulation_of_a_masked_world_is_selected(self):
        art_world = wp.array([0, 0, 1, 1, 2, 2], dtype=wp.int32, device=DEV)
        out = wp.zeros(6, dtype=wp.bool, device=DEV)
        wp.launch(resets.world_mask_to_articulations, dim=6,
                  inputs=[wp.array([True, False, True], dtype=wp.bool, device=DEV), art_world], outputs=[out], device=DEV)
        assert out.numpy().tolist() == [True, True, False, False, True, True]
