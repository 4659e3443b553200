"""What every learner shares: the protocol the trainer calls, the batch it sees, and
small pure helpers (exploration noise, polyak averaging, the target clip, a guarded
gradient step) so that DDPG, TD3 and SAC differ only in their losses.

A learner sees batches, never buffers: {"obs", "action", "reward", "next_obs",
"weight"}, with obs already normalised and concatenated with the goal, the reward
already including S-ICM's bonus, and "weight" PER's importance weights (ones without
PER). It returns |TD error| per sample, which PER turns into priorities."""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp
import optax

from sicm_jax.optim import apply_if_finite, pmean_tree

Batch = dict[str, jax.Array]
Metrics = dict[str, jax.Array]


class Learner(Protocol):
    """An off-policy actor-critic behind HER, PER and S-ICM.

    `update` is one minibatch step; `step` counts the updates before it (TD3's policy
    delay). `end_cycle` runs once after each cycle's updates (DDPG's per-cycle target
    update, as in the original HER code; a no-op for learners that update their targets
    inside `update`). `policy_params` is the deterministic policy as a ReLU MLP whose
    tanh is the action: what `sicm_jax.export` writes and `sicm_jax.deploy` runs."""

    name: str

    def init(self, key: jax.Array) -> Any: ...

    def act(self, state: Any, obs_goal: jax.Array) -> jax.Array: ...

    def explore(self, state: Any, obs_goal: jax.Array, key: jax.Array) -> jax.Array: ...

    def update(
        self,
        state: Any,
        batch: Batch,
        key: jax.Array,
        step: jax.Array,
        axis_name: str | None = None,
    ) -> tuple[Any, Metrics, jax.Array]: ...

    def end_cycle(self, state: Any) -> Any: ...

    def policy_params(self, state: Any) -> dict: ...


def perturb(a: jax.Array, key: jax.Array, noise_eps: float, random_eps: float) -> jax.Array:
    """The original HER code's exploration on top of a learner's own action: add
    N(0, noise_eps) and clip to [-1, 1]; with probability random_eps replace the whole
    action by a uniform one."""
    k_noise, k_rand, k_u = jax.random.split(key, 3)
    a = jnp.clip(a + noise_eps * jax.random.normal(k_noise, a.shape), -1.0, 1.0)
    random = jax.random.uniform(k_u, a.shape, minval=-1.0, maxval=1.0)
    use_random = jax.random.uniform(k_rand, a.shape[:-1] + (1,)) < random_eps
    return jnp.where(use_random, random, a)


def polyak(target: Any, online: Any, keep: float) -> Any:
    """target <- keep * target + (1 - keep) * online."""
    return jax.tree.map(lambda t, o: keep * t + (1 - keep) * o, target, online)


def clip_target(y: jax.Array, gamma: float, upper: float) -> jax.Array:
    """The HER code's return clip, the same for every learner: [-1/(1-gamma), upper]
    (upper 0 as the original's clip_pos_returns; eta/(1-gamma) keeps S-ICM's bonus)."""
    return jax.lax.stop_gradient(jnp.clip(y, -1.0 / (1.0 - gamma), upper))


def check_clip_upper(upper: float) -> float:
    if not upper >= 0.0:  # also rejects NaN
        raise ValueError(f"clip_upper must be in [0, inf], got {upper}")
    return upper


def gradient_step(
    tx: optax.GradientTransformation,
    params: Any,
    opt_state: optax.OptState,
    grads: Any,
    axis_name: str | None,
    when: jax.Array | bool = True,
) -> tuple[Any, optax.OptState, jax.Array]:
    """Average gradients over workers, then one optax step, taken only if every gradient
    is finite (and `when`); otherwise parameters and optimiser state are kept. Returns
    (params, opt_state, 1. if skipped for non-finite gradients else 0.)."""
    if axis_name is not None:
        grads = pmean_tree(grads, axis_name)
    new_params, new_opt, finite = apply_if_finite(tx, params, opt_state, grads)
    if when is True:
        return new_params, new_opt, 1.0 - finite
    keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(when, n, o), new, old)  # noqa: E731
    skipped = jnp.where(when, 1.0 - finite, 0.0)
    return keep(new_params, params), keep(new_opt, opt_state), skipped


def twin_init(critic_net: Any, key: jax.Array, x: jax.Array, a: jax.Array) -> dict:
    """Two independently initialised critics, {"q1", "q2"} (TD3, SAC)."""
    k_1, k_2 = jax.random.split(key)
    return {"q1": critic_net.init(k_1, x, a), "q2": critic_net.init(k_2, x, a)}


def twin_q(
    critic_net: Any, critic: dict, x: jax.Array, a: jax.Array
) -> tuple[jax.Array, jax.Array]:
    return critic_net.apply(critic["q1"], x, a), critic_net.apply(critic["q2"], x, a)


def twin_critic_loss(
    critic_net: Any, critic: dict, batch: Batch, y: jax.Array
) -> tuple[jax.Array, tuple[jax.Array, jax.Array, jax.Array]]:
    """Both critics regress on the same target y, weighted by PER's importance weights:
    mean(w ((y - Q1)^2 + (y - Q2)^2)). Aux: (Q1, y - Q1, y - Q2)."""
    q1, q2 = twin_q(critic_net, critic, batch["obs"], batch["action"])
    td1, td2 = y - q1, y - q2
    return jnp.mean(batch["weight"] * (td1**2 + td2**2)), (q1, td1, td2)
