"""Plain numpy quaternion references (xyzw) that kernel tests compare against."""

from __future__ import annotations

import numpy as np


def qmul(a, b):
    """Hamilton product a * b of two (4,) xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def qrot(q, v):
    """Rotate the (3,) vector v by the unit quaternion q."""
    qv = np.concatenate([v, [0.0]])
    return qmul(qmul(q, qv), np.array([-q[0], -q[1], -q[2], q[3]]))[:3]


def qaxis(axis, angle):
    """Quaternion of a rotation by ``angle`` [rad] about ``axis`` (unit)."""
    return np.concatenate([np.asarray(axis, float) * np.sin(angle / 2), [np.cos(angle / 2)]])
