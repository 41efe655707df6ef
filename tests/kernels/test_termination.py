"""Termination kernel on hand-built cases (CPU)."""

from __future__ import annotations

import numpy as np
import warp as wp

from anyskill.kernels import termination

DEV = "cpu"


def _run(heights, q, qd, steps, *, min_steps=2, max_len=10, max_speed=50.0, root_x=None, max_dist=100.0, armed=None):
    n = len(steps)
    body_pos = np.zeros((n, 3, 3), np.float32)
    body_pos[:, :, 2] = heights
    if root_x is not None:
        body_pos[:, 0, 0] = root_x
    out = {k: wp.zeros(n, dtype=wp.bool, device=DEV) for k in ("terminated", "truncated", "diverged")}
    count = wp.zeros(1, dtype=wp.int32, device=DEV)
    ep = wp.array(np.array(steps, np.int32), dtype=wp.int32, device=DEV)
    termination.launch_termination(
        wp.array(body_pos, dtype=wp.vec3, device=DEV),
        wp.array(np.array([-np.inf, -np.inf, 0.15], np.float32), dtype=wp.float32, device=DEV),  # head = body 2
        wp.array(np.asarray(q, np.float32), dtype=wp.float32, device=DEV),
        wp.array(np.asarray(qd, np.float32), dtype=wp.float32, device=DEV),
        max_episode_length=max_len, min_steps=min_steps, max_joint_speed=max_speed, max_root_distance=max_dist,
        episode_length=ep, divergence_count=count, armed=armed, **out,
    )
    return {k: v.numpy().tolist() for k, v in out.items()}, ep.numpy().tolist(), int(count.numpy()[0])


class TestTermination:
    def test_fall_time_limit_and_divergence(self):
        heights = [
            [0.9, 0.1, 1.3],  # standing (a foot low is fine)
            [0.3, 0.1, 0.10],  # head under 0.15 m -> fall
            [0.3, 0.1, 0.10],  # same, but only 0 steps old -> not yet counted
            [0.9, 0.1, 1.3],  # time limit reached
            [0.9, 0.1, 1.3],  # NaN coordinate -> diverged
            [0.9, 0.1, 1.3],  # too fast -> diverged
        ]
        q = np.zeros((6, 4))
        q[4, 2] = np.nan
        qd = np.zeros((6, 3))
        qd[5, 1] = 80.0
        flags, ep, count = _run(heights, q, qd, steps=[3, 3, 0, 9, 3, 3])
        assert ep == [4, 4, 1, 10, 4, 4]
        assert flags["terminated"] == [False, True, False, False, True, True]
        assert flags["truncated"] == [False, False, False, True, False, False]
        assert flags["diverged"] == [False, False, False, False, True, True]
        assert count == 2

    def test_an_armed_rule_counts_a_body_only_once_it_has_been_above_its_height(self):
        """A crawl start (head under its threshold from the first step) is no fall until the head has risen above
        the threshold and come down again; the same worlds without arming fall at once."""
        low, high = [0.3, 0.1, 0.10], [0.9, 0.1, 1.3]
        zeros = np.zeros((2, 2))
        armed = wp.zeros((2, 3), dtype=wp.bool, device=DEV)
        flags, _, _ = _run([low, low], zeros, zeros, steps=[3, 3])
        assert flags["terminated"] == [True, True]
        flags, _, _ = _run([low, high], zeros, zeros, steps=[3, 3], armed=armed)
        assert flags["terminated"] == [False, False] and armed.numpy()[:, 2].tolist() == [False, True]
        flags, _, _ = _run([low, low], zeros, zeros, steps=[4, 4], armed=armed)  # world 1's head came down: a fall
        assert flags["terminated"] == [False, True]
        flags, _, _ = _run([high, high], zeros, zeros, steps=[5, 0], armed=armed)  # world 0 stood up; world 1 reset
        wp.launch(termination.disarm_reset_worlds, dim=(2, 3), inputs=[wp.array([False, True], dtype=wp.bool, device=DEV),
                                                                       armed], device=DEV)
        assert armed.numpy()[:, 2].tolist() == [True, False]
        flags, _, _ = _run([low, low], zeros, zeros, steps=[6, 3], armed=armed)
        assert flags["terminated"] == [True, False]

    def test_a_fall_at_the_time_limit_is_a_termination_not_a_timeout(self):
        flags, _, _ = _run([[0.3, 0.1, 0.1]], np.zeros((1, 2)), np.zeros((1, 2)), steps=[9])
        assert flags["terminated"] == [True] and flags["truncated"] == [False]

    def test_a_far_or_nan_root_and_a_nan_rate_diverge(self):
        """A root beyond max_root_distance (or not finite) and a NaN joint rate (not caught by the speed test:
        NaN > max is false) diverge, terminate and are counted; a root just inside the distance does not."""
        q, qd = np.zeros((5, 4)), np.zeros((5, 3))
        qd[3, 0] = np.nan
        root_x = [99.0, 101.0, np.nan, 0.0, 0.0]
        flags, _, count = _run([[0.9, 0.1, 1.3]] * 5, q, qd, steps=[3] * 5, root_x=root_x, max_dist=100.0)
        assert flags["diverged"] == [False, True, True, True, False]
        assert flags["terminated"] == [False, True, True, True, False]
        assert flags["truncated"] == [False] * 5
        assert count == 3
