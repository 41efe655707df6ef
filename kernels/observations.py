"""Humanoid state gathering and AMP-style observations.

Two kernels, so the same observation code serves the simulator and the motion data:

- :func:`gather_humanoid_state` reads Newton's per-world arrays (simulator order) into the
  canonical humanoid state (MJCF body and DOF order): root pose and *origin* velocity, joint
  angles and rates, body positions.
- :func:`compute_humanoid_observations` turns a canonical state (from the simulator or from
  :class:`anyskill.motion.MotionLib`) into one observation row per world, laid out as AMP does:

  ============================  ==================================================
  root height                   1
  root rotation, heading-free   6 (tangent / normal columns of the rotation)
  root linear velocity          3 (heading frame)
  root angular velocity         3 (heading frame)
  joint rotations               6 per 3-DOF joint (intrinsic XYZ Euler -> rotation),
                                1 per hinge
  joint velocities              one per DOF
  key body positions            3 per key body, relative to the root, heading frame
  ============================  ==================================================

The discriminator's per-step features are these rows (AMP uses the same vector).
"""

from __future__ import annotations

import warp as wp

__all__ = [
    "gather_humanoid_state",
    "step_root_velocity",
    "set_flags",
    "clear_masked",
    "compute_humanoid_observations",
    "observation_size",
    "velocity_columns",
    "launch_gather_humanoid_state",
    "launch_humanoid_observations",
]


def _joint_rotation_size(joint_dof_counts: list[int]) -> int:
    """Columns of the joint rotations: 6 per 3-DOF joint, 1 per hinge."""
    return sum(6 if n == 3 else 1 for n in joint_dof_counts)


def observation_size(joint_dof_counts: list[int], num_dofs: int, num_key_bodies: int) -> int:
    """Length of one observation row for joints with the given DOF counts (1 or 3 each)."""
    return 1 + 6 + 3 + 3 + _joint_rotation_size(joint_dof_counts) + num_dofs + 3 * num_key_bodies


def velocity_columns(joint_dof_counts: list[int], num_dofs: int) -> tuple[slice, slice]:
    """The row's velocity columns: (root linear + angular velocity, joint velocities)."""
    joint_obs = _joint_rotation_size(joint_dof_counts)
    return slice(7, 13), slice(13 + joint_obs, 13 + joint_obs + num_dofs)


@wp.func
def heading_inverse(q: wp.quat) -> wp.quat:
    """Rotation about +z that undoes the yaw of ``q`` (yaw of its x axis)."""
    x = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    heading = wp.atan2(x[1], x[0])
    return wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), -heading)


@wp.func
def euler_xyz_to_quat(a0: float, a1: float, a2: float) -> wp.quat:
    """Intrinsic XYZ Euler angles (a D6 / stacked-hinge joint) -> quaternion Rx(a0) Ry(a1) Rz(a2)."""
    qx = wp.quat_from_axis_angle(wp.vec3(1.0, 0.0, 0.0), a0)
    qy = wp.quat_from_axis_angle(wp.vec3(0.0, 1.0, 0.0), a1)
    qz = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), a2)
    return qx * qy * qz


@wp.kernel
def gather_humanoid_state(
    body_q: wp.array2d[wp.transform],
    body_qd: wp.array2d[wp.spatial_vector],
    body_com: wp.array2d[wp.vec3],
    joint_q: wp.array2d[wp.float32],
    joint_qd: wp.array2d[wp.float32],
    body_index: wp.array[wp.int32],
    dof_q_index: wp.array[wp.int32],
    dof_qd_index: wp.array[wp.int32],
    root_pos: wp.array[wp.vec3],
    root_rot: wp.array[wp.quat],
    root_lin_vel: wp.array[wp.vec3],
    root_ang_vel: wp.array[wp.vec3],
    dof_pos: wp.array2d[wp.float32],
    dof_vel: wp.array2d[wp.float32],
    body_pos: wp.array2d[wp.vec3],
):
    """Simulator arrays (Newton order) -> canonical state. Root linear velocity is the pelvis origin's [m/s]."""
    w = wp.tid()
    for b in range(body_index.shape[0]):
        body_pos[w, b] = wp.transform_get_translation(body_q[w, body_index[b]])
    r = body_index[0]
    X = body_q[w, r]
    q = wp.transform_get_rotation(X)
    v_com = wp.spatial_top(body_qd[w, r])
    omega = wp.spatial_bottom(body_qd[w, r])
    root_pos[w] = wp.transform_get_translation(X)
    root_rot[w] = q
    root_lin_vel[w] = v_com - wp.cross(omega, wp.quat_rotate(q, body_com[w, r]))
    root_ang_vel[w] = omega
    for i in range(dof_q_index.shape[0]):
        dof_pos[w, i] = joint_q[w, dof_q_index[i]]
        dof_vel[w, i] = joint_qd[w, dof_qd_index[i]]


@wp.kernel
def step_root_velocity(
    prev_root_pos: wp.array[wp.vec3],
    prev_root_rot: wp.array[wp.quat],
    root_pos: wp.array[wp.vec3],
    root_rot: wp.array[wp.quat],
    from_step: wp.array[wp.bool],
    inv_dt: float,
    root_lin_vel: wp.array[wp.vec3],
    root_ang_vel: wp.array[wp.vec3],
):
    """Where ``from_step``: the root's velocity over the last control step, (p - p_prev) / dt and the rotation
    vector of q q_prev^-1 over dt (world frame), in place of the instantaneous one; as
    ``anyskill.motion.root_velocity_differences(..., backward=True)`` measures the clips'."""
    w = wp.tid()
    if not from_step[w]:
        return
    root_lin_vel[w] = (root_pos[w] - prev_root_pos[w]) * inv_dt
    dq = wp.normalize(root_rot[w] * wp.quat_inverse(prev_root_rot[w]))
    if dq[3] < 0.0:
        dq = wp.quat(-dq[0], -dq[1], -dq[2], -dq[3])
    v = wp.vec3(dq[0], dq[1], dq[2])
    n = wp.length(v)
    scale = 2.0 / wp.max(dq[3], 1e-8)
    if n >= 1e-8:
        scale = 2.0 * wp.atan2(n, dq[3]) / n
    root_ang_vel[w] = v * (scale * inv_dt)


@wp.kernel
def set_flags(flags: wp.array[wp.bool], value: wp.bool):
    """flags[w] = value (a kernel, not ``fill_``, so that it is captured with the control step's graph)."""
    flags[wp.tid()] = value


@wp.kernel
def clear_masked(mask: wp.array[wp.bool], flags: wp.array[wp.bool]):
    """flags[w] = False where mask[w]."""
    w = wp.tid()
    if mask[w]:
        flags[w] = False


@wp.kernel
def compute_humanoid_observations(
    root_pos: wp.array[wp.vec3],
    root_rot: wp.array[wp.quat],
    root_lin_vel: wp.array[wp.vec3],
    root_ang_vel: wp.array[wp.vec3],
    dof_pos: wp.array2d[wp.float32],
    dof_vel: wp.array2d[wp.float32],
    body_pos: wp.array2d[wp.vec3],
    joint_dof_start: wp.array[wp.int32],
    joint_dof_count: wp.array[wp.int32],
    key_body_index: wp.array[wp.int32],
    obs: wp.array2d[wp.float32],
):
    """One AMP observation row per world (layout in the module docstring)."""
    w = wp.tid()
    q = root_rot[w]
    h_inv = heading_inverse(q)
    local_rot = h_inv * q
    tan = wp.quat_rotate(local_rot, wp.vec3(1.0, 0.0, 0.0))
    nrm = wp.quat_rotate(local_rot, wp.vec3(0.0, 0.0, 1.0))
    v = wp.quat_rotate(h_inv, root_lin_vel[w])
    av = wp.quat_rotate(h_inv, root_ang_vel[w])
    k = int(0)
    obs[w, k] = root_pos[w][2]
    k += 1
    for c in range(3):
        obs[w, k + c] = tan[c]
        obs[w, k + 3 + c] = nrm[c]
        obs[w, k + 6 + c] = v[c]
        obs[w, k + 9 + c] = av[c]
    k += 12
    for j in range(joint_dof_start.shape[0]):
        s = joint_dof_start[j]
        if joint_dof_count[j] == 3:
            jq = euler_xyz_to_quat(dof_pos[w, s], dof_pos[w, s + 1], dof_pos[w, s + 2])
            jt = wp.quat_rotate(jq, wp.vec3(1.0, 0.0, 0.0))
            jn = wp.quat_rotate(jq, wp.vec3(0.0, 0.0, 1.0))
            for c in range(3):
                obs[w, k + c] = jt[c]
                obs[w, k + 3 + c] = jn[c]
            k += 6
        else:
            obs[w, k] = dof_pos[w, s]
            k += 1
    for i in range(dof_vel.shape[1]):
        obs[w, k + i] = dof_vel[w, i]
    k += dof_vel.shape[1]
    p0 = root_pos[w]
    for b in range(key_body_index.shape[0]):
        rel = wp.quat_rotate(h_inv, body_pos[w, key_body_index[b]] - p0)
        for c in range(3):
            obs[w, k + c] = rel[c]
        k += 3


def launch_gather_humanoid_state(
    body_q, body_qd, body_com, joint_q, joint_qd, body_index, dof_q_index, dof_qd_index,
    root_pos, root_rot, root_lin_vel, root_ang_vel, dof_pos, dof_vel, body_pos, *, device=None,
) -> None:
    """Gather the canonical state of all worlds; simulator arrays shaped (num_worlds, per-world count)."""
    wp.launch(
        gather_humanoid_state,
        dim=body_q.shape[0],
        inputs=[body_q, body_qd, body_com, joint_q, joint_qd, body_index, dof_q_index, dof_qd_index],
        outputs=[root_pos, root_rot, root_lin_vel, root_ang_vel, dof_pos, dof_vel, body_pos],
        device=device or body_q.device,
    )


def launch_humanoid_observations(
    root_pos, root_rot, root_lin_vel, root_ang_vel, dof_pos, dof_vel, body_pos,
    joint_dof_start, joint_dof_count, key_body_index, obs, *, device=None,
) -> None:
    """Write observation rows ``obs`` (num_worlds, observation_size) from a canonical state."""
    wp.launch(
        compute_humanoid_observations,
        dim=obs.shape[0],
        inputs=[root_pos, root_rot, root_lin_vel, root_ang_vel, dof_pos, dof_vel, body_pos,
                joint_dof_start, joint_dof_count, key_body_index],
        outputs=[obs],
        device=device or obs.device,
    )
