"""Small rigid-body helpers on MuJoCo's (w, x, y, z) quaternions: pure functions
of JAX or NumPy arrays (:mod:`quadteam.arrays`)."""

from __future__ import annotations

from quadteam.arrays import Array, namespace


def quat_to_mat(q: Array) -> Array:
    """Rotation matrix ``[..., 3, 3]`` of unit quaternions ``[..., 4]`` (w, x, y, z)."""
    jp = namespace(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jp.stack([jp.stack(r, axis=-1) for r in rows], axis=-2)


def quat_to_euler(q: Array) -> Array:
    """ZYX Euler angles (roll, pitch, yaw) ``[..., 3]`` of quaternions ``[..., 4]``."""
    jp = namespace(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = jp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jp.arcsin(jp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jp.stack([roll, pitch, yaw], axis=-1)


def tilt(q: Array) -> Array:
    """Angle (rad) between a body's z axis and world z, ``[...]``."""
    jp = namespace(q)
    x, y = q[..., 1], q[..., 2]
    return jp.arccos(jp.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))


def to_local(rot: Array, v: Array) -> Array:
    """World vectors ``[..., 3]`` in the frame of rotations ``[..., 3, 3]``."""
    jp = namespace(rot, v)
    return jp.einsum("...ji,...j->...i", rot, v)


def to_world(rot: Array, v: Array) -> Array:
    """Local vectors ``[..., 3]`` in the world frame."""
    jp = namespace(rot, v)
    return jp.einsum("...ij,...j->...i", rot, v)
