"""Per-world resets on the device: reference-state init from motion frames, or the rest pose.

:func:`reset_worlds` runs over all worlds and rewrites the joint coordinates and rates of those
that finished (terminated or truncated, or flagged by ``force``), so resets need no host
round trip and sit inside the env's CUDA graph. With probability ``reference_prob`` a world
starts from a motion frame: a clip drawn by its sampling weight (inverse CDF over
``clip_cdf``), a time uniform in the clip, and the state blended between the two nearest
frames exactly as :meth:`anyskill.motion.MotionLib.state_at` does (positions and rates
lerped, the root rotation slerped, joint angles lerped towards the next frame's nearest
equivalent, then wrapped into their joint-range window), optionally moved horizontally to the
world origin (``center_xy``). Otherwise it starts upright at rest.
Body poses follow from Newton's FK over ``reset_mask``.
"""

from __future__ import annotations

import warp as wp

__all__ = ["reset_worlds", "zero_masked_rows", "advance_counter", "world_mask_to_articulations"]


@wp.func
def wrap_around(a: float, center: float) -> float:
    """The 2 pi representative of angle ``a`` in [center - pi, center + pi)."""
    x = a - center + wp.pi
    return x - 2.0 * wp.pi * wp.floor(x / (2.0 * wp.pi)) - wp.pi + center


@wp.func
def slerp_shortest(q0: wp.quat, q1: wp.quat, t: float) -> wp.quat:
    """Spherical interpolation along the shorter arc (q and -q are the same rotation)."""
    d = wp.dot(q0, q1)
    if d < 0.0:
        q1 = -q1
        d = -d
    if d > 0.9995:
        return wp.normalize(q0 * (1.0 - t) + q1 * t)
    theta = wp.acos(d)
    s = wp.sin(theta)
    return q0 * (wp.sin((1.0 - t) * theta) / s) + q1 * (wp.sin(t * theta) / s)


@wp.kernel
def reset_worlds(
    terminated: wp.array[wp.bool],
    truncated: wp.array[wp.bool],
    force: wp.array[wp.bool],
    use_done_flags: int,
    seed: int,
    counter: wp.array[wp.int32],
    reference_prob: float,
    center_xy: int,
    default_root_height: float,
    clip_cdf: wp.array[wp.float32],
    clip_start: wp.array[wp.int32],
    clip_num_frames: wp.array[wp.int32],
    clip_fps: wp.array[wp.float32],
    clip_duration: wp.array[wp.float32],
    frame_root_pos: wp.array[wp.vec3],
    frame_root_rot: wp.array[wp.quat],
    frame_root_lin_vel: wp.array[wp.vec3],
    frame_root_ang_vel: wp.array[wp.vec3],
    frame_dof_pos: wp.array2d[wp.float32],
    frame_dof_next: wp.array2d[wp.float32],
    frame_dof_vel: wp.array2d[wp.float32],
    dof_center: wp.array[wp.float32],
    root_q_start: int,
    root_qd_start: int,
    root_body: int,
    dof_q_index: wp.array[wp.int32],
    dof_qd_index: wp.array[wp.int32],
    body_com: wp.array2d[wp.vec3],
    joint_q: wp.array2d[wp.float32],
    joint_qd: wp.array2d[wp.float32],
    episode_length: wp.array[wp.int32],
    reset_mask: wp.array[wp.bool],
    reset_clip: wp.array[wp.int32],
    reset_time: wp.array[wp.float32],
):
    """Reset finished worlds in place; ``reset_clip`` is -1 for a rest-pose start. Root velocity in
    the frames is the pelvis origin's; Newton's free joint takes the centre of mass's."""
    w = wp.tid()
    do = force[w]
    if use_done_flags != 0:
        do = do or terminated[w] or truncated[w]
    reset_mask[w] = do
    if not do:
        return
    rng = wp.rand_init(seed, w + joint_q.shape[0] * counter[0])
    root_pos = wp.vec3(0.0, 0.0, default_root_height)
    root_rot = wp.quat_identity()
    v = wp.vec3(0.0)
    av = wp.vec3(0.0)
    num_clips = clip_cdf.shape[0]
    clip = int(-1)
    t = float(0.0)
    if num_clips > 0 and wp.randf(rng) < reference_prob:
        u = wp.randf(rng)
        clip = num_clips - 1
        for c in range(num_clips - 1, -1, -1):
            if u <= clip_cdf[c]:
                clip = c
        t = wp.randf(rng) * clip_duration[clip]
        n = clip_num_frames[clip]
        x = t * clip_fps[clip]
        f0 = wp.min(int(wp.floor(x)), n - 1)
        alpha = wp.clamp(x - float(f0), 0.0, 1.0)
        g0 = clip_start[clip] + f0
        g1 = clip_start[clip] + wp.min(f0 + 1, n - 1)
        root_pos = wp.lerp(frame_root_pos[g0], frame_root_pos[g1], alpha)
        if center_xy != 0:  # at the world origin, the clip's heading kept
            root_pos = wp.vec3(0.0, 0.0, root_pos[2])
        root_rot = slerp_shortest(frame_root_rot[g0], frame_root_rot[g1], alpha)
        v = wp.lerp(frame_root_lin_vel[g0], frame_root_lin_vel[g1], alpha)
        av = wp.lerp(frame_root_ang_vel[g0], frame_root_ang_vel[g1], alpha)
        for i in range(dof_q_index.shape[0]):
            a = wp.lerp(frame_dof_pos[g0, i], frame_dof_next[g0, i], alpha)
            joint_q[w, dof_q_index[i]] = wrap_around(a, dof_center[i])
            joint_qd[w, dof_qd_index[i]] = wp.lerp(frame_dof_vel[g0, i], frame_dof_vel[g1, i], alpha)
    else:
        for i in range(dof_q_index.shape[0]):
            joint_q[w, dof_q_index[i]] = 0.0
            joint_qd[w, dof_qd_index[i]] = 0.0
    for c in range(3):
        joint_q[w, root_q_start + c] = root_pos[c]
    for c in range(4):
        joint_q[w, root_q_start + 3 + c] = root_rot[c]
    v_com = v + wp.cross(av, wp.quat_rotate(root_rot, body_com[w, root_body]))
    for c in range(3):
        joint_qd[w, root_qd_start + c] = v_com[c]
        joint_qd[w, root_qd_start + 3 + c] = av[c]
    episode_length[w] = 0
    reset_clip[w] = clip
    reset_time[w] = t


@wp.kernel
def zero_masked_rows(mask: wp.array[wp.bool], values: wp.array2d[wp.float32]):
    """values[w, :] = 0 where mask[w] (e.g. the solver's warm start of reset worlds)."""
    w, i = wp.tid()
    if mask[w]:
        values[w, i] = 0.0


@wp.kernel
def restore_masked_columns(
    mask: wp.array[wp.bool],
    columns: wp.array[wp.int32],
    initial: wp.array[wp.float32],
    values: wp.array2d[wp.float32],
):
    """values[w, columns[k]] = initial[k] where mask[w]: scene objects back to their authored state."""
    w, k = wp.tid()
    if mask[w]:
        values[w, columns[k]] = initial[k]


@wp.kernel
def advance_counter(counter: wp.array[wp.int32]):
    """counter[0] += 1: a fresh random stream for the next reset launch (graph-safe)."""
    counter[0] = counter[0] + 1


@wp.kernel
def world_mask_to_articulations(
    world_mask: wp.array[wp.bool],
    articulation_world: wp.array[wp.int32],
    articulation_mask: wp.array[wp.bool],
):
    """articulation_mask[a] = world_mask[articulation_world[a]] (Newton's FK masks articulations, not worlds)."""
    a = wp.tid()
    w = articulation_world[a]
    articulation_mask[a] = w >= 0 and world_mask[w]
