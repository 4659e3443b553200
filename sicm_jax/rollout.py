"""Episodes of a batch of vmapped envs (lax.scan over time), in the buffer's layout."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from envs.batched import all_batched
from sicm_jax.buffer import Episodes

# (obs dict with a leading env axis, key) -> actions [n_envs, action_size]
ActFn = Callable[[dict[str, jax.Array], jax.Array], jax.Array]


def run_episodes(
    env, act: ActFn, key: jax.Array, n_envs: int
) -> tuple[Episodes, dict[str, jax.Array]]:
    """Reset n_envs envs and run one episode each (env.episode_length steps).

    Returns the episodes and per-env info: `success` (is_success at the last step, the
    paper's test metric) and `nan_resets` (non-finite simulations the env had to reset)."""
    k_reset, k_act = jax.random.split(key)
    state = all_batched(jax.vmap(env.reset)(jax.random.split(k_reset, n_envs)))

    def step(s, k):
        a = act(s.obs, k)
        nxt = jax.vmap(env.step)(s, a)
        return nxt, (s.obs, a)

    final, (obs, actions) = jax.lax.scan(step, state, jax.random.split(k_act, env.episode_length))
    # Time-major [T, n, ...] -> episode-major [n, T, ...]; append the final observation.
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
    episodes = Episodes(
        obs=jnp.concatenate([tm(obs["observation"]), final.obs["observation"][:, None]], axis=1),
        achieved_goal=jnp.concatenate(
            [tm(obs["achieved_goal"]), final.obs["achieved_goal"][:, None]], axis=1
        ),
        goal=tm(obs["desired_goal"]),
        action=tm(actions),
    )
    info = {"success": final.info["is_success"], "nan_resets": final.metrics["nan_resets"]}
    return episodes, info
