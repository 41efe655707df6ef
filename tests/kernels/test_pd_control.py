"""PD kernels against numpy references (CPU)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from anyskill.kernels import pd_control

DEV = "cpu"


def _arr(x, dtype=wp.float32):
    return wp.array(np.ascontiguousarray(x), dtype=dtype, device=DEV)


class TestActionOffsetScale:
    def test_knee_range_hand_computed(self):
        offset, scale = pd_control.action_offset_scale(np.array([0.0]), np.array([math.radians(160.0)]))
        assert offset[0] == pytest.approx(math.radians(80.0))
        assert scale[0] == pytest.approx(math.radians(112.0))  # 0.7 x 160 deg

    def test_symmetric_range_has_zero_offset(self):
        offset, scale = pd_control.action_offset_scale(np.array([-1.0]), np.array([1.0]), range_scale=0.5)
        assert offset[0] == 0.0 and scale[0] == pytest.approx(1.0)


class TestPDTargets:
    def test_targets_match_numpy_and_land_on_coordinate_indices(self):
        rng = np.random.default_rng(1)
        n, d, coords = 5, 4, 9
        actions = rng.uniform(-2.0, 2.0, size=(n, d)).astype(np.float32)  # includes out-of-range actions
        offset = rng.normal(size=d).astype(np.float32)
        scale = rng.uniform(0.1, 2.0, size=d).astype(np.float32)
        q_index = np.array([8, 2, 5, 7], dtype=np.int32)
        target = wp.zeros((n, coords), dtype=wp.float32, device=DEV)
        pd_control.launch_pd_targets(_arr(actions), _arr(offset), _arr(scale), _arr(q_index, wp.int32), target)
        expected = np.zeros((n, coords), dtype=np.float32)
        expected[:, q_index] = offset + scale * np.clip(actions, -1.0, 1.0)
        np.testing.assert_allclose(target.numpy(), expected, rtol=1e-6, atol=1e-6)


class TestPDTorques:
    def test_torques_match_numpy_including_the_torque_limit(self):
        rng = np.random.default_rng(2)
        n, d, coords, dofs = 6, 3, 8, 7
        actions = rng.uniform(-1.5, 1.5, size=(n, d)).astype(np.float32)
        offset = rng.normal(size=d).astype(np.float32)
        scale = rng.uniform(0.1, 2.0, size=d).astype(np.float32)
        q_index = np.array([7, 1, 4], dtype=np.int32)
        qd_index = np.array([6, 0, 3], dtype=np.int32)
        ke = np.array([500.0, 50.0, 5.0], np.float32)
        kd = np.array([50.0, 5.0, 0.5], np.float32)
        limit = np.array([100.0, 1e6, 1.0], np.float32)
        q = rng.normal(size=(n, coords)).astype(np.float32)
        qd = rng.normal(size=(n, dofs)).astype(np.float32)
        f = wp.zeros((n, dofs), dtype=wp.float32, device=DEV)
        pd_control.launch_pd_torques(
            _arr(actions), _arr(offset), _arr(scale), _arr(q_index, wp.int32), _arr(qd_index, wp.int32),
            _arr(ke), _arr(kd), _arr(limit), _arr(q), _arr(qd), f,
        )
        tau = ke * (offset + scale * np.clip(actions, -1, 1) - q[:, q_index]) - kd * qd[:, qd_index]
        expected = np.zeros((n, dofs), np.float32)
        expected[:, qd_index] = np.clip(tau, -limit, limit)
        np.testing.assert_allclose(f.numpy(), expected, rtol=1e-5, atol=1e-4)
        assert np.abs(f.numpy()[:, 0]).max() <= 1e6 and np.abs(f.numpy()[:, 3]).max() <= 1.0 + 1e-6
