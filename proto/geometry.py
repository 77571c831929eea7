"""Rotations in the conventions of ``pickgraph.proto.world``: unit quaternions (w, x, y, z), the
world's z axis up. The one place for quaternion arithmetic that plugins and the policy share.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def quaternion_to_matrix(quaternion: ArrayLike) -> FloatArray:
    """Rotation matrix of a unit quaternion (w, x, y, z), batched ``(..., 4) -> (..., 3, 3)``."""
    w, x, y, z = np.moveaxis(np.asarray(quaternion, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def matrix_to_quaternion(rotation: ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) with w >= 0 of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: ``4 q_i² = t_i`` (``t_0 = 1 + tr R`` and so on) and the off-diagonal sums and
    differences give ``4 q_i q_j``; dividing by the largest ``4 q_i`` is well conditioned.
    """
    r = np.asarray(rotation, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    wx, wy, wz = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    xy, xz, yz = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    t = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    candidates = np.stack(
        [
            np.stack([t[..., 0], wx, wy, wz], -1),
            np.stack([wx, t[..., 1], xy, xz], -1),
            np.stack([wy, xy, t[..., 2], yz], -1),
            np.stack([wz, xz, yz, t[..., 3]], -1),
        ],
        -2,
    )
    largest = np.argmax(t, axis=-1)
    chosen = np.take_along_axis(candidates, largest[..., None, None], axis=-2)[..., 0, :]
    quaternion = chosen / (2.0 * np.sqrt(np.take_along_axis(t, largest[..., None], axis=-1)))
    return np.where(quaternion[..., :1] < 0, -quaternion, quaternion)


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """The rotation by ``yaw`` radians about the world's z axis."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def wrap_quarter_turn(angle: float) -> float:
    """``angle`` modulo pi/2 into ``[-pi/4, pi/4)``."""
    return (angle + math.pi / 4) % (math.pi / 2) - math.pi / 4
