"""Quaternion / Euler helpers: hand-computed rotations, round trips, branches, batching."""

from __future__ import annotations

import math

import pytest
import torch

from anyskill import rotations as r

torch.set_num_threads(1)
D = torch.float64
X, Y, Z = (torch.tensor(v, dtype=D) for v in ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)))
S = math.sqrt(0.5)


def random_quats(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return r.quat_normalize(torch.randn(n, 4, generator=g, dtype=D))


def same_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle [rad] between rotations (sign-invariant)."""
    return r.quat_angle(r.quat_mul(a, r.quat_conjugate(b)))


def test_axis_angle_90_about_z_is_hand_computed_and_maps_x_to_y():
    q = r.quat_from_axis_angle(Z, torch.tensor(math.pi / 2, dtype=D))
    torch.testing.assert_close(q, torch.tensor([0, 0, S, S], dtype=D))
    torch.testing.assert_close(r.quat_rotate(q, X), Y)
    torch.testing.assert_close(r.quat_to_matrix(q), torch.tensor([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]], dtype=D))


def test_mul_applies_right_factor_first():
    qx = r.quat_from_axis_angle(X, torch.tensor(math.pi / 2, dtype=D))
    qz = r.quat_from_axis_angle(Z, torch.tensor(math.pi / 2, dtype=D))
    # Rz then Rx: x -> y -> z.
    torch.testing.assert_close(r.quat_rotate(r.quat_mul(qx, qz), X), Z)
    twice = r.quat_mul(qz, qz)
    assert float(same_rotation(twice, r.quat_from_axis_angle(Z, torch.tensor(math.pi, dtype=D)))) < 1e-12


def test_rotate_matches_matrix_and_conjugate_inverts_batched():
    q = random_quats(24).reshape(2, 3, 4, 4)
    v = torch.randn(2, 3, 4, 3, dtype=D)
    torch.testing.assert_close(r.quat_rotate(q, v), (r.quat_to_matrix(q) @ v[..., None])[..., 0])
    torch.testing.assert_close(r.quat_rotate(r.quat_conjugate(q), r.quat_rotate(q, v)), v)
    ident = r.quat_mul(q, r.quat_conjugate(q))
    torch.testing.assert_close(ident, r.quat_identity((2, 3, 4), dtype=D).expand_as(ident))
    assert r.quat_rotate(q[0, 0, 0], v).shape == v.shape  # one rotation broadcast over many vectors


def test_slerp_ends_midpoint_and_shorter_arc():
    q0 = r.quat_identity((), dtype=D)
    q1 = r.quat_from_axis_angle(Z, torch.tensor(math.pi / 2, dtype=D))
    torch.testing.assert_close(r.slerp(q0, q1, 0.0), q0)
    torch.testing.assert_close(r.slerp(q0, q1, 1.0), q1)
    half = r.quat_from_axis_angle(Z, torch.tensor(math.pi / 4, dtype=D))
    torch.testing.assert_close(r.slerp(q0, q1, 0.5), half)
    assert float(same_rotation(r.slerp(q0, -q1, 0.5), half)) < 1e-12  # -q1 is the same rotation
    torch.testing.assert_close(r.slerp(q1, q1, torch.tensor(0.3, dtype=D)), q1)  # identical ends: no NaN


def test_euler_xyz_is_intrinsic_rx_ry_rz():
    a = torch.tensor([0.3, -0.7, 1.1], dtype=D)
    qx, qy, qz = (r.quat_from_axis_angle(ax, a[i]) for i, ax in enumerate((X, Y, Z)))
    torch.testing.assert_close(r.euler_xyz_to_quat(a), r.quat_mul(r.quat_mul(qx, qy), qz))
    # Rx(90) Ry(90): z -> (Ry) x -> (Rx) x; y -> (Ry) y -> (Rx) z.
    m = r.quat_to_matrix(r.euler_xyz_to_quat(torch.tensor([math.pi / 2, math.pi / 2, 0.0], dtype=D)))
    torch.testing.assert_close(m @ Z, X)
    torch.testing.assert_close(m @ Y, Z)


def test_euler_matches_scipy_intrinsic_xyz():
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    a = torch.tensor([[0.3, -0.7, 1.1], [-2.5, 1.2, 3.0]], dtype=D)
    expected = torch.as_tensor(rotation.from_euler("XYZ", a.numpy()).as_quat())
    assert float(same_rotation(r.euler_xyz_to_quat(a), expected).max()) < 1e-12


def test_euler_round_trip_both_branches_and_gimbal_lock():
    q = random_quats(500, seed=1)
    e = r.quat_to_euler_xyz(q)
    assert float(e[:, 1].abs().max()) <= math.pi / 2
    assert float(same_rotation(r.euler_xyz_to_quat(e), q).max()) < 1e-9
    other = r.euler_xyz_other_branch(e)
    assert float(same_rotation(r.euler_xyz_to_quat(other), q).max()) < 1e-9
    assert float(other[:, 1].abs().min()) >= math.pi / 2 - 1e-12
    lock = r.euler_xyz_to_quat(torch.tensor([[0.4, math.pi / 2, -0.9], [1.0, -math.pi / 2, 0.5]], dtype=D))
    assert float(same_rotation(r.euler_xyz_to_quat(r.quat_to_euler_xyz(lock)), lock).max()) < 1e-6


def test_pick_branch_prefers_the_triple_inside_the_limits():
    inside = torch.tensor([-0.2, -2.0, -1.4], dtype=D)  # |a1| > pi/2: the non-principal branch
    principal = r.quat_to_euler_xyz(r.euler_xyz_to_quat(inside))
    assert float(principal[1].abs()) <= math.pi / 2
    lower, upper = torch.tensor([-1.0, -3.0, -1.6], dtype=D), torch.tensor([1.0, 1.0, 1.6], dtype=D)
    torch.testing.assert_close(r.euler_xyz_pick_branch(principal, lower, upper), inside)
    free = torch.tensor([-4.0] * 3, dtype=D), torch.tensor([4.0] * 3, dtype=D)
    torch.testing.assert_close(r.euler_xyz_pick_branch(principal, *free), principal)  # tie: principal


def test_branch_path_switch_cost_trades_violation_for_continuity():
    # Frame 1's principal a0 = 2.5 is 1.5 rad over its limit, its other branch (-0.64, pi, pi) is inside:
    # a per-frame choice flips there and back; a switch cost of 1/rad keeps the principal branch.
    e = torch.tensor([[[0.5, 0.0, 0.0]], [[2.5, 0.0, 0.0]], [[0.5, 0.0, 0.0]]], dtype=D)
    lower, upper = torch.tensor([[-1.0, -1.0, -1.0]], dtype=D), torch.tensor([[1.0, 4.0, 4.0]], dtype=D)
    flip = r.euler_xyz_branch_path(e, lower, upper, switch_cost=0.0)
    torch.testing.assert_close(flip[1, 0], r.euler_xyz_other_branch(e[1, 0]))
    steady = r.euler_xyz_branch_path(e, lower, upper, switch_cost=1.0)
    torch.testing.assert_close(steady, e)


def test_limit_violation_linear_and_circular():
    lo, hi = torch.tensor(-1.0, dtype=D), torch.tensor(1.0, dtype=D)
    a = torch.tensor([0.0, 1.5, -2.0, 6.0], dtype=D)
    torch.testing.assert_close(r.limit_violation(a, lo, hi), torch.tensor([0, 0.5, 1.0, 5.0], dtype=D))
    torch.testing.assert_close(r.limit_violation(a, lo, hi, circular=True)[3], torch.tensor(0.0, dtype=D))


def test_wrap_to_pi_range():
    w = r.wrap_to_pi(torch.tensor([math.pi, -math.pi, 3 * math.pi + 0.1, -0.1], dtype=D))
    torch.testing.assert_close(w, torch.tensor([-math.pi, -math.pi, -math.pi + 0.1, -0.1], dtype=D))


def test_twist_angle_ignores_swing():
    ty = r.quat_from_axis_angle(Y, torch.tensor(0.7, dtype=D))
    assert float(r.quat_twist_angle(ty, Y)) == pytest.approx(0.7)
    assert float(r.quat_twist_angle(-ty, Y)) == pytest.approx(0.7)
    swing = r.quat_from_axis_angle(X, torch.tensor(0.4, dtype=D))
    assert float(r.quat_twist_angle(swing, Y)) == pytest.approx(0.0)


def test_exp_map_hand_computed_round_trip_and_small_angles():
    q = r.quat_from_axis_angle(Z, torch.tensor(math.pi / 2, dtype=D))
    torch.testing.assert_close(r.quat_to_exp_map(q), torch.tensor([0, 0, math.pi / 2], dtype=D))
    torch.testing.assert_close(r.quat_to_exp_map(-q), torch.tensor([0, 0, math.pi / 2], dtype=D))
    qs = random_quats(200, seed=2)
    assert float(same_rotation(r.exp_map_to_quat(r.quat_to_exp_map(qs)), qs).max()) < 1e-9
    tiny = torch.tensor([1e-9, -2e-9, 0.0], dtype=D)
    torch.testing.assert_close(r.quat_to_exp_map(r.exp_map_to_quat(tiny)), tiny)
    torch.testing.assert_close(r.exp_map_to_quat(torch.zeros(3, dtype=D)), r.quat_identity((), dtype=D))


def test_tan_norm_is_rotated_x_then_z():
    torch.testing.assert_close(r.quat_to_tan_norm(r.quat_identity((), dtype=D)), torch.tensor([1.0, 0, 0, 0, 0, 1], dtype=D))
    q = r.quat_from_axis_angle(Z, torch.tensor(math.pi / 2, dtype=D))
    torch.testing.assert_close(r.quat_to_tan_norm(q), torch.tensor([0, 1.0, 0, 0, 0, 1], dtype=D))
    assert r.quat_to_tan_norm(random_quats(6).reshape(2, 3, 4)).shape == (2, 3, 6)


def test_heading_ignores_pitch_and_roll_and_inverse_faces_x():
    yaw = r.quat_from_axis_angle(Z, torch.tensor(0.5, dtype=D))
    tilt = r.quat_from_axis_angle(Y, torch.tensor(0.3, dtype=D))
    q = r.quat_mul(yaw, tilt)
    assert float(r.calc_heading(q)) == pytest.approx(0.5)
    torch.testing.assert_close(r.calc_heading_quat(q), yaw)
    assert float(r.calc_heading(r.quat_mul(r.calc_heading_quat_inv(q), q))) == pytest.approx(0.0, abs=1e-12)
