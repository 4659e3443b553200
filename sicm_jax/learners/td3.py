"""TD3 (Fujimoto et al. 2018): twin critics with the clipped double-Q target, target
policy smoothing (noise N(0, policy_noise) clipped to +-noise_clip, in action units,
actions in [-1, 1]), and a delayed actor: the actor and all targets move every
`policy_delay` updates (targets by polyak averaging), the critics every update.

Around it the HER code's framework stays as for DDPG: the same return clip
(`base.clip_target`), the same action L2 penalty in the actor loss, and the same
exploration (Gaussian noise, random actions) around the deterministic policy."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import optax
from flax import struct

from sicm_jax.learners.base import (
    Batch,
    Metrics,
    check_clip_upper,
    clip_target,
    gradient_step,
    perturb,
    polyak,
    twin_critic_loss,
    twin_init,
    twin_q,
)
from sicm_jax.networks import Actor, Critic
from sicm_jax.optim import pmean_tree


@struct.dataclass
class TD3State:
    actor: dict
    critic: dict  # {"q1": ..., "q2": ...}
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState


class TD3:
    name = "td3"

    def __init__(
        self,
        obs_goal_size: int,
        action_size: int,
        *,
        hidden: Sequence[int] = (256, 256, 256),
        gamma: float = 0.98,
        polyak: float = 0.995,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        action_l2: float = 1.0,
        noise_eps: float = 0.2,
        random_eps: float = 0.3,
        clip_upper: float = 0.0,
        policy_noise: float = 0.2,
        noise_clip: float = 0.5,
        policy_delay: int = 2,
    ):
        if policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {policy_delay}")
        self.actor_net = Actor(action_size=action_size, hidden=tuple(hidden))
        self.critic_net = Critic(hidden=tuple(hidden))
        self.obs_goal_size, self.action_size = obs_goal_size, action_size
        self.gamma, self.polyak, self.action_l2 = gamma, polyak, action_l2
        self.noise_eps, self.random_eps = noise_eps, random_eps
        self.clip_upper = check_clip_upper(clip_upper)
        self.policy_noise, self.noise_clip = policy_noise, noise_clip
        self.policy_delay = policy_delay
        self.actor_tx, self.critic_tx = optax.adam(actor_lr), optax.adam(critic_lr)

    def init(self, key: jax.Array) -> TD3State:
        k_a, k_c = jax.random.split(key)
        x, a = jnp.zeros(self.obs_goal_size), jnp.zeros(self.action_size)
        actor = self.actor_net.init(k_a, x)
        critic = twin_init(self.critic_net, k_c, x, a)
        return TD3State(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
        )

    def act(self, state: TD3State, obs_goal: jax.Array) -> jax.Array:
        return self.actor_net.apply(state.actor, obs_goal)

    def explore(self, state: TD3State, obs_goal: jax.Array, key: jax.Array) -> jax.Array:
        return perturb(self.act(state, obs_goal), key, self.noise_eps, self.random_eps)

    def policy_params(self, state: TD3State) -> dict:
        return state.actor

    def q(self, critic: dict, x: jax.Array, a: jax.Array) -> tuple[jax.Array, jax.Array]:
        return twin_q(self.critic_net, critic, x, a)

    def target_q(self, state: TD3State, batch: Batch, key: jax.Array) -> jax.Array:
        """r + gamma min(Q1', Q2')(s', clip(pi'(s') + clip(eps, +-c), -1, 1)), clipped."""
        next_a = self.actor_net.apply(state.target_actor, batch["next_obs"])
        noise = jnp.clip(
            self.policy_noise * jax.random.normal(key, next_a.shape),
            -self.noise_clip,
            self.noise_clip,
        )
        next_a = jnp.clip(next_a + noise, -1.0, 1.0)
        q1, q2 = self.q(state.target_critic, batch["next_obs"], next_a)
        y = batch["reward"] + self.gamma * jnp.minimum(q1, q2)
        return clip_target(y, self.gamma, self.clip_upper)

    def critic_loss(self, critic: dict, batch: Batch, y: jax.Array) -> tuple[jax.Array, tuple]:
        return twin_critic_loss(self.critic_net, critic, batch, y)

    def actor_loss(self, actor: dict, critic: dict, batch: Batch) -> jax.Array:
        a = self.actor_net.apply(actor, batch["obs"])
        q1 = self.critic_net.apply(critic["q1"], batch["obs"], a)
        return -jnp.mean(q1) + self.action_l2 * jnp.mean(a**2)

    def update(
        self,
        state: TD3State,
        batch: Batch,
        key: jax.Array,
        step: jax.Array,
        axis_name: str | None = None,
    ) -> tuple[TD3State, Metrics, jax.Array]:
        """Critics every call; on calls where step % policy_delay == policy_delay - 1
        (every policy_delay-th update), the actor (on Q1 of the critics before this call's
        step, like DDPG here) and then polyak targets. |TD| for PER: the mean of the two
        critics'."""
        y = self.target_q(state, batch, key)
        (c_loss, (q1, td1, td2)), c_grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critic, batch, y
        )
        a_loss, a_grads = jax.value_and_grad(self.actor_loss)(state.actor, state.critic, batch)
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q1)}
        if axis_name is not None:  # one all-reduce for the whole update
            metrics, c_grads, a_grads = pmean_tree((metrics, c_grads, a_grads), axis_name)
        delayed = (step % self.policy_delay) == self.policy_delay - 1
        critic, critic_opt, skip_c = gradient_step(
            self.critic_tx, state.critic, state.critic_opt, c_grads, None
        )
        actor, actor_opt, skip_a = gradient_step(
            self.actor_tx, state.actor, state.actor_opt, a_grads, None, when=delayed
        )
        keep = jnp.where(delayed, self.polyak, 1.0)
        state = TD3State(
            actor=actor,
            critic=critic,
            target_actor=polyak(state.target_actor, actor, keep),
            target_critic=polyak(state.target_critic, critic, keep),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
        )
        metrics["nan_updates"] = skip_c + skip_a
        return state, metrics, 0.5 * (jnp.abs(td1) + jnp.abs(td2))

    def end_cycle(self, state: TD3State) -> TD3State:
        return state
