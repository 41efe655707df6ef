"""Actions -> PD targets, and explicit PD torques.

Actions live in [-1, 1] per actuated DOF (canonical MJCF order). As in AMP, each hinge maps
``a`` to ``offset + scale * a`` with ``offset`` the middle of the joint range and ``scale``
0.7 x the range, so the target can reach a little past each limit (the limit itself stops the
joint). The targets go to the solver's joint-space PD actuators (damping integrated implicitly;
the default) or, with :func:`launch_pd_torques`, become explicit torques
``clamp(ke (q* - q) - kd qd, -tau_max, tau_max)``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = [
    "action_offset_scale",
    "compute_pd_targets",
    "compute_pd_torques",
    "launch_pd_targets",
    "launch_pd_torques",
]


def action_offset_scale(lower: np.ndarray, upper: np.ndarray, range_scale: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """(offset, scale) per DOF [rad] from joint limits [rad], AMP's rule for hinges."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    return 0.5 * (lower + upper), range_scale * (upper - lower)


@wp.kernel
def compute_pd_targets(
    actions: wp.array2d[wp.float32],
    action_offset: wp.array[wp.float32],
    action_scale: wp.array[wp.float32],
    dof_q_index: wp.array[wp.int32],
    joint_target_q: wp.array2d[wp.float32],
):
    """joint_target_q[w, dof_q_index[i]] = offset[i] + scale[i] * clamp(actions[w, i], -1, 1).

    ``joint_target_q`` is laid out like ``joint_q`` (coordinates), hence the coordinate index.
    """
    w, i = wp.tid()
    a = wp.clamp(actions[w, i], -1.0, 1.0)
    joint_target_q[w, dof_q_index[i]] = action_offset[i] + action_scale[i] * a


@wp.kernel
def compute_pd_torques(
    actions: wp.array2d[wp.float32],
    action_offset: wp.array[wp.float32],
    action_scale: wp.array[wp.float32],
    dof_q_index: wp.array[wp.int32],
    dof_qd_index: wp.array[wp.int32],
    dof_ke: wp.array[wp.float32],
    dof_kd: wp.array[wp.float32],
    dof_effort_limit: wp.array[wp.float32],
    joint_q: wp.array2d[wp.float32],
    joint_qd: wp.array2d[wp.float32],
    joint_f: wp.array2d[wp.float32],
):
    """Explicit PD: joint_f[w, qd] = clamp(ke (target - q) - kd qd, +-limit) [N m]."""
    w, i = wp.tid()
    a = wp.clamp(actions[w, i], -1.0, 1.0)
    target = action_offset[i] + action_scale[i] * a
    qi = dof_q_index[i]
    di = dof_qd_index[i]
    tau = dof_ke[i] * (target - joint_q[w, qi]) - dof_kd[i] * joint_qd[w, di]
    lim = dof_effort_limit[i]
    joint_f[w, di] = wp.clamp(tau, -lim, lim)


def launch_pd_targets(
    actions: wp.array2d,
    action_offset: wp.array,
    action_scale: wp.array,
    dof_q_index: wp.array,
    joint_target_q: wp.array2d,
    *,
    device=None,
) -> None:
    """Write PD targets for all worlds. actions: (num_worlds, num_dofs); joint_target_q: (num_worlds, coords_per_world)."""
    wp.launch(
        compute_pd_targets,
        dim=actions.shape,
        inputs=[actions, action_offset, action_scale, dof_q_index],
        outputs=[joint_target_q],
        device=device or actions.device,
    )


def launch_pd_torques(
    actions: wp.array2d,
    action_offset: wp.array,
    action_scale: wp.array,
    dof_q_index: wp.array,
    dof_qd_index: wp.array,
    dof_ke: wp.array,
    dof_kd: wp.array,
    dof_effort_limit: wp.array,
    joint_q: wp.array2d,
    joint_qd: wp.array2d,
    joint_f: wp.array2d,
    *,
    device=None,
) -> None:
    """Write explicit PD torques for all worlds into joint_f (num_worlds, dofs_per_world)."""
    wp.launch(
        compute_pd_torques,
        dim=actions.shape,
        inputs=[actions, action_offset, action_scale, dof_q_index, dof_qd_index, dof_ke, dof_kd, dof_effort_limit, joint_q, joint_qd],
        outputs=[joint_f],
        device=device or actions.device,
    )
