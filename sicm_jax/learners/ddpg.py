"""DDPG (Lillicrap et al. 2016) with the original HER code's choices: the target clipped
to [-1/(1-gamma), clip_upper] (`base.clip_target`), actor loss -Q + action_l2 * ||a||^2,
Adam for both, polyak-averaged targets updated once per cycle (`end_cycle`), and the
HER code's exploration (Gaussian noise, random actions)."""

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
)
from sicm_jax.networks import Actor, Critic
from sicm_jax.optim import pmean_tree


@struct.dataclass
class DDPGState:
    actor: dict
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState


class DDPG:
    name = "ddpg"

    def __init__(
        self,
        obs_goal_size: int,
        action_size: int,
        *,
        hidden: Sequence[int] = (256, 256, 256),
        gamma: float = 0.98,
        polyak: float = 0.95,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        action_l2: float = 1.0,
        noise_eps: float = 0.2,
        random_eps: float = 0.3,
        clip_upper: float = 0.0,
    ):
        self.actor_net = Actor(action_size=action_size, hidden=tuple(hidden))
        self.critic_net = Critic(hidden=tuple(hidden))
        self.obs_goal_size, self.action_size = obs_goal_size, action_size
        self.gamma, self.polyak, self.action_l2 = gamma, polyak, action_l2
        self.noise_eps, self.random_eps = noise_eps, random_eps
        self.clip_upper = check_clip_upper(clip_upper)
        self.actor_tx, self.critic_tx = optax.adam(actor_lr), optax.adam(critic_lr)

    def init(self, key: jax.Array) -> DDPGState:
        k_a, k_c = jax.random.split(key)
        x, a = jnp.zeros(self.obs_goal_size), jnp.zeros(self.action_size)
        actor = self.actor_net.init(k_a, x)
        critic = self.critic_net.init(k_c, x, a)
        return DDPGState(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
        )

    # ------------------------------------------------------------- acting
    def act(self, state: DDPGState, obs_goal: jax.Array) -> jax.Array:
        """Deterministic policy (test rollouts, deployment)."""
        return self.actor_net.apply(state.actor, obs_goal)

    def explore(self, state: DDPGState, obs_goal: jax.Array, key: jax.Array) -> jax.Array:
        """pi + N(0, noise_eps), clipped; with probability random_eps a uniform action."""
        return perturb(self.act(state, obs_goal), key, self.noise_eps, self.random_eps)

    def policy_params(self, state: DDPGState) -> dict:
        return state.actor

    # ----------------------------------------------------------- learning
    def target_q(self, state: DDPGState, batch: Batch) -> jax.Array:
        next_a = self.actor_net.apply(state.target_actor, batch["next_obs"])
        next_q = self.critic_net.apply(state.target_critic, batch["next_obs"], next_a)
        return clip_target(batch["reward"] + self.gamma * next_q, self.gamma, self.clip_upper)

    def critic_loss(self, critic: dict, state: DDPGState, batch: Batch) -> tuple[jax.Array, tuple]:
        q = self.critic_net.apply(critic, batch["obs"], batch["action"])
        td = self.target_q(state, batch) - q
        return jnp.mean(batch["weight"] * td**2), (q, td)

    def actor_loss(self, actor: dict, state: DDPGState, batch: Batch) -> jax.Array:
        a = self.actor_net.apply(actor, batch["obs"])
        q = self.critic_net.apply(state.critic, batch["obs"], a)
        # mean over batch *and* action dims, as the original code's reduce_mean(pi^2)
        return -jnp.mean(q) + self.action_l2 * jnp.mean(a**2)

    def update(
        self,
        state: DDPGState,
        batch: Batch,
        key: jax.Array | None = None,
        step: jax.Array | None = None,
        axis_name: str | None = None,
    ) -> tuple[DDPGState, Metrics, jax.Array]:
        """One critic and one actor step from the same batch and the same parameters
        (as the original code); DDPG needs neither the key nor the step. Returns
        (state, metrics, |TD error| per sample)."""
        (c_loss, (q, td)), c_grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critic, state, batch
        )
        a_loss, a_grads = jax.value_and_grad(self.actor_loss)(state.actor, state, batch)
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q)}
        if axis_name is not None:  # one all-reduce for the whole update
            metrics, c_grads, a_grads = pmean_tree((metrics, c_grads, a_grads), axis_name)
        critic, critic_opt, skip_c = gradient_step(
            self.critic_tx, state.critic, state.critic_opt, c_grads, None
        )
        actor, actor_opt, skip_a = gradient_step(
            self.actor_tx, state.actor, state.actor_opt, a_grads, None
        )
        metrics["nan_updates"] = skip_c + skip_a
        state = state.replace(
            critic=critic, critic_opt=critic_opt, actor=actor, actor_opt=actor_opt
        )
        return state, metrics, jnp.abs(td)

    def end_cycle(self, state: DDPGState) -> DDPGState:
        """target <- polyak * target + (1 - polyak) * online, once per cycle."""
        return state.replace(
            target_actor=polyak(state.target_actor, state.actor, self.polyak),
            target_critic=polyak(state.target_critic, state.critic, self.polyak),
        )
