"""Early termination: falls, time limits and numerical divergence, per world.

A world *falls* when any body is below its height threshold (e.g. the head under 0.15 m;
bodies that may touch the ground, such as the feet, get ``-inf``), counted only once the
episode is ``min_steps`` old so a reference-state init that starts low is not killed at once.
With ``arm`` set, a body's threshold counts only once that body has been above it in the episode
(``armed``, cleared at resets by :func:`disarm_reset_worlds`): a start from a crawl, its head under
train-llc's 0.5 m, is not a fall until the head has risen above 0.5 m and come down again.
A world *diverges* when its joint coordinates or rates are not finite, a rate exceeds
``max_joint_speed`` or the root leaves ``max_root_distance``; it is reset instead of crashing
the run, and counted in ``divergence_count``.
"""

from __future__ import annotations

import warp as wp

__all__ = ["evaluate_termination", "launch_termination", "disarm_reset_worlds"]


@wp.kernel
def evaluate_termination(
    body_pos: wp.array2d[wp.vec3],
    body_min_height: wp.array[wp.float32],
    joint_q: wp.array2d[wp.float32],
    joint_qd: wp.array2d[wp.float32],
    max_episode_length: int,
    min_steps: int,
    max_joint_speed: float,
    max_root_distance: float,
    arm: int,
    armed: wp.array2d[wp.bool],
    episode_length: wp.array[wp.int32],
    terminated: wp.array[wp.bool],
    truncated: wp.array[wp.bool],
    diverged: wp.array[wp.bool],
    divergence_count: wp.array[wp.int32],
):
    """Advance episode_length by one step and flag terminated / truncated / diverged worlds."""
    w = wp.tid()
    steps = episode_length[w] + 1
    episode_length[w] = steps
    bad = bool(False)
    for i in range(joint_q.shape[1]):
        if not wp.isfinite(joint_q[w, i]):
            bad = True
    for i in range(joint_qd.shape[1]):
        s = joint_qd[w, i]
        if not wp.isfinite(s) or wp.abs(s) > max_joint_speed:
            bad = True
    root = body_pos[w, 0]
    if not wp.isfinite(wp.length(root)) or wp.length(root) > max_root_distance:
        bad = True
    fall = bool(False)
    for b in range(body_min_height.shape[0]):
        below = body_pos[w, b][2] < body_min_height[b]
        counts = True
        if arm != 0:
            if not below:
                armed[w, b] = True
            counts = armed[w, b]
        if steps >= min_steps and below and counts:
            fall = True
    term = fall or bad
    terminated[w] = term
    truncated[w] = (not term) and steps >= max_episode_length
    diverged[w] = bad
    if bad:
        wp.atomic_add(divergence_count, 0, 1)


@wp.kernel
def disarm_reset_worlds(reset_mask: wp.array[wp.bool], armed: wp.array2d[wp.bool]):
    """armed[w, :] = False for the worlds reset this step (their new episode has not been above any threshold)."""
    w, b = wp.tid()
    if reset_mask[w]:
        armed[w, b] = False


def launch_termination(
    body_pos, body_min_height, joint_q, joint_qd, *, max_episode_length: int, min_steps: int,
    max_joint_speed: float, max_root_distance: float, episode_length, terminated, truncated, diverged,
    divergence_count, armed=None, arm: bool | None = None, device=None,
) -> None:
    """Evaluate termination for all worlds; body_pos (num_worlds, num_bodies) in canonical order. ``armed``
    (num_worlds, num_bodies) bool: the armed rule's state (module docstring), used where ``arm`` (default: an
    ``armed`` given); else every threshold counts. Inside a CUDA graph pass an array either way (none is made here)."""
    device = device or body_pos.device
    arm = armed is not None if arm is None else arm
    if armed is None:
        armed = wp.zeros((1, 1), dtype=wp.bool, device=device)  # not read
    wp.launch(
        evaluate_termination,
        dim=body_pos.shape[0],
        inputs=[body_pos, body_min_height, joint_q, joint_qd, max_episode_length, min_steps,
                max_joint_speed, max_root_distance, int(arm), armed],
        outputs=[episode_length, terminated, truncated, diverged, divergence_count],
        device=device,
    )
