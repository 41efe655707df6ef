"""Observation kernels against a plain numpy reference (CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from anyskill.kernels import observations as ok
from tests.numpy_quaternions import qaxis, qmul, qrot

DEV = "cpu"


# ----------------------------------------------------------------------------- numpy reference (xyzw)
def reference_obs(root_pos, root_rot, v, w, dof_pos, dof_vel, body_pos, dof_counts, key_ids):
    x = qrot(root_rot, np.array([1.0, 0, 0]))
    h_inv = qaxis([0, 0, 1], -np.arctan2(x[1], x[0]))
    local = qmul(h_inv, root_rot)
    row = [root_pos[2:3], qrot(local, np.array([1.0, 0, 0])), qrot(local, np.array([0, 0, 1.0])), qrot(h_inv, v), qrot(h_inv, w)]
    s = 0
    for c in dof_counts:
        if c == 3:
            jq = qmul(qmul(qaxis([1, 0, 0], dof_pos[s]), qaxis([0, 1, 0], dof_pos[s + 1])), qaxis([0, 0, 1], dof_pos[s + 2]))
            row += [qrot(jq, np.array([1.0, 0, 0])), qrot(jq, np.array([0, 0, 1.0]))]
        else:
            row.append(dof_pos[s : s + 1])
        s += c
    row.append(dof_vel)
    row += [qrot(h_inv, body_pos[k] - root_pos) for k in key_ids]
    return np.concatenate(row)


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.fixture
def case():
    rng = np.random.default_rng(3)
    n, dof_counts, key_ids, nb = 4, [3, 1, 3], [2, 3], 4
    d = sum(dof_counts)
    return dict(
        n=n, dof_counts=dof_counts, key_ids=key_ids,
        root_pos=rng.normal(size=(n, 3)), root_rot=np.stack([random_quat(rng) for _ in range(n)]),
        v=rng.normal(size=(n, 3)), w=rng.normal(size=(n, 3)),
        dof_pos=rng.uniform(-2, 2, size=(n, d)), dof_vel=rng.normal(size=(n, d)), body_pos=rng.normal(size=(n, nb, 3)),
    )


def run_obs(c):
    f = lambda x, dt=wp.float32: wp.array(np.ascontiguousarray(x, dtype=np.float32), dtype=dt, device=DEV)  # noqa: E731
    size = ok.observation_size(c["dof_counts"], c["dof_pos"].shape[1], len(c["key_ids"]))
    obs = wp.zeros((c["n"], size), dtype=wp.float32, device=DEV)
    starts = np.cumsum([0] + c["dof_counts"])[:-1]
    ok.launch_humanoid_observations(
        f(c["root_pos"], wp.vec3), f(c["root_rot"], wp.quat), f(c["v"], wp.vec3), f(c["w"], wp.vec3),
        f(c["dof_pos"]), f(c["dof_vel"]), f(c["body_pos"], wp.vec3),
        wp.array(starts.astype(np.int32), dtype=wp.int32, device=DEV),
        wp.array(np.array(c["dof_counts"], np.int32), dtype=wp.int32, device=DEV),
        wp.array(np.array(c["key_ids"], np.int32), dtype=wp.int32, device=DEV), obs,
    )
    return obs.numpy()


class TestObservations:
    def test_size_of_the_amp_humanoid_is_105(self):
        assert ok.observation_size([3, 3, 3, 1, 3, 1, 3, 1, 3, 3, 1, 3], 28, 4) == 105

    def test_matches_numpy_reference(self, case):
        got = run_obs(case)
        for i in range(case["n"]):
            want = reference_obs(*(case[k][i] for k in ("root_pos", "root_rot", "v", "w", "dof_pos", "dof_vel", "body_pos")),
                                 case["dof_counts"], case["key_ids"])
            np.testing.assert_allclose(got[i], want, atol=2e-5)

    def test_upright_still_humanoid_hand_computed(self, case):
        case["root_rot"][:] = [0, 0, 0, 1]
        case["v"][:] = 0
        case["w"][:] = 0
        case["dof_pos"][:] = 0
        got = run_obs(case)[0]
        assert got[0] == pytest.approx(case["root_pos"][0, 2], abs=1e-6)
        np.testing.assert_allclose(got[1:7], [1, 0, 0, 0, 0, 1], atol=1e-6)
        np.testing.assert_allclose(got[7:13], 0, atol=1e-7)
        np.testing.assert_allclose(got[13:19], [1, 0, 0, 0, 0, 1], atol=1e-6)  # first 3-DOF joint at zero

    def test_invariant_to_heading(self, case):
        base = run_obs(case)
        yaw = qaxis([0, 0, 1], 1.1)
        case["root_rot"] = np.stack([qmul(yaw, q) for q in case["root_rot"]])
        for k in ("v", "w"):
            case[k] = np.stack([qrot(yaw, x) for x in case[k]])
        case["body_pos"] = np.stack([[case["root_pos"][i] + qrot(yaw, p - case["root_pos"][i]) for p in case["body_pos"][i]]
                                     for i in range(case["n"])])
        np.testing.assert_allclose(run_obs(case), base, atol=2e-5)


class TestGather:
    def test_gather_permutes_by_index_and_converts_com_to_origin_velocity(self):
        rng = np.random.default_rng(4)
        n, nb, coords, dofs = 3, 3, 9, 8
        body_index = np.array([2, 0, 1], np.int32)  # canonical body 0 (root) is simulator body 2
        q_index, qd_index = np.array([7, 8], np.int32), np.array([6, 7], np.int32)
        body_q = np.zeros((n, nb, 7), np.float32)
        body_q[:, :, :3] = rng.normal(size=(n, nb, 3))
        body_q[:, :, 3:] = np.stack([[random_quat(rng) for _ in range(nb)] for _ in range(n)])
        body_qd = rng.normal(size=(n, nb, 6)).astype(np.float32)
        com = rng.normal(size=(n, nb, 3)).astype(np.float32) * 0.1
        jq, jqd = rng.normal(size=(n, coords)).astype(np.float32), rng.normal(size=(n, dofs)).astype(np.float32)
        outs = dict(root_pos=wp.zeros(n, dtype=wp.vec3, device=DEV), root_rot=wp.zeros(n, dtype=wp.quat, device=DEV), root_lin_vel=wp.zeros(n, dtype=wp.vec3, device=DEV),
                    root_ang_vel=wp.zeros(n, dtype=wp.vec3, device=DEV), dof_pos=wp.zeros((n, 2), dtype=wp.float32, device=DEV),
                    dof_vel=wp.zeros((n, 2), dtype=wp.float32, device=DEV), body_pos=wp.zeros((n, nb), dtype=wp.vec3, device=DEV))
        i32 = lambda x: wp.array(x, dtype=wp.int32, device=DEV)  # noqa: E731
        ok.launch_gather_humanoid_state(
            wp.array(body_q, dtype=wp.transform, device=DEV), wp.array(body_qd, dtype=wp.spatial_vector, device=DEV),
            wp.array(com, dtype=wp.vec3, device=DEV), wp.array(jq, dtype=wp.float32, device=DEV),
            wp.array(jqd, dtype=wp.float32, device=DEV), i32(body_index), i32(q_index), i32(qd_index), **outs,
        )
        r = 2
        np.testing.assert_allclose(outs["root_pos"].numpy(), body_q[:, r, :3], atol=1e-6)
        np.testing.assert_allclose(outs["root_rot"].numpy(), body_q[:, r, 3:], atol=1e-6)
        np.testing.assert_allclose(outs["body_pos"].numpy(), body_q[:, body_index, :3], atol=1e-6)
        np.testing.assert_allclose(outs["dof_pos"].numpy(), jq[:, q_index])
        np.testing.assert_allclose(outs["dof_vel"].numpy(), jqd[:, qd_index])
        for w in range(n):
            omega = body_qd[w, r, 3:]
            v_origin = body_qd[w, r, :3] - np.cross(omega, qrot(body_q[w, r, 3:], com[w, r]))
            np.testing.assert_allclose(outs["root_lin_vel"].numpy()[w], v_origin, atol=1e-5)
            np.testing.assert_allclose(outs["root_ang_vel"].numpy()[w], omega, atol=1e-6)
