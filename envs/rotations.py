"""Rotation helpers in JAX, matching the conventions Gymnasium-Robotics uses in observations."""

from __future__ import annotations

import jax.numpy as jnp

_EPS4 = 4.0 * float(jnp.finfo(jnp.float32).eps)


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion; normalises first, as MuJoCo does."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def mat_to_euler(mat: jnp.ndarray) -> jnp.ndarray:
    """Euler angles with the same axis order and sign convention as
    `gymnasium_robotics.utils.rotations.mat2euler` (the `object_rot` observation)."""
    cy = jnp.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    regular = cy > _EPS4
    ez = jnp.where(
        regular,
        -jnp.arctan2(mat[..., 0, 1], mat[..., 0, 0]),
        -jnp.arctan2(-mat[..., 1, 0], mat[..., 1, 1]),
    )
    ey = -jnp.arctan2(-mat[..., 0, 2], cy)
    ex = jnp.where(regular, -jnp.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return jnp.stack([ex, ey, ez], axis=-1)


def _axis_quat(angle: jnp.ndarray, axis: int) -> jnp.ndarray:
    half = angle / 2
    parts = [jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.zeros_like(half)]
    parts[1 + axis] = jnp.sin(half)
    return jnp.stack(parts, axis=-1)


def quat_mul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def euler_to_quat(euler: jnp.ndarray) -> jnp.ndarray:
    """Inverse of `mat_to_euler`: the rotation is Rx(e0) @ Ry(e1) @ Rz(e2)."""
    qx = _axis_quat(euler[..., 0], 0)
    qy = _axis_quat(euler[..., 1], 1)
    qz = _axis_quat(euler[..., 2], 2)
    return quat_mul(quat_mul(qx, qy), qz)
