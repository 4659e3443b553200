"""Our JAX rotation helpers against Gymnasium-Robotics' numpy ones (the observation's
`object_rot` convention)."""

import jax.numpy as jnp
import numpy as np
from gymnasium_robotics.utils import rotations as ref

from envs.rotations import euler_to_quat, mat_to_euler, quat_to_mat


def _random_quats(n=500, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quat_to_mat_matches_gymnasium():
    q = _random_quats()
    np.testing.assert_allclose(np.asarray(quat_to_mat(jnp.asarray(q))), ref.quat2mat(q), atol=1e-6)


def test_mat_to_euler_matches_gymnasium():
    m = ref.quat2mat(_random_quats(seed=1))
    np.testing.assert_allclose(
        np.asarray(mat_to_euler(jnp.asarray(m))), ref.mat2euler(m), atol=2e-5
    )


def test_euler_to_quat_inverts_mat_to_euler_and_matches_gymnasium():
    e = ref.mat2euler(ref.quat2mat(_random_quats(seed=2)))
    q = np.asarray(euler_to_quat(jnp.asarray(e)))
    np.testing.assert_allclose(
        np.abs((q * ref.euler2quat(e)).sum(axis=1)), 1.0, atol=1e-5
    )  # same rotation
    np.testing.assert_allclose(np.asarray(mat_to_euler(quat_to_mat(jnp.asarray(q)))), e, atol=2e-5)
