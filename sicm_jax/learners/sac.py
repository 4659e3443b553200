"""SAC (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications": learned
temperature). A tanh-squashed Gaussian policy, twin critics with the soft clipped
double-Q target r + gamma (min Q'(s', a') - alpha log pi(a'|s')), a' ~ pi(s'), polyak
targets every update, and the temperature tuned so the policy's entropy tracks
`target_entropy` (default -|A|).

Around it the HER code's framework stays as for DDPG: the same return clip
(`base.clip_target`, applied to the soft target), and the same optional exploration
knobs on top of the sampled action (noise_eps, random_eps; 0 by default for SAC, whose
policy explores by itself). Test rollouts and exported policies use the deterministic
tanh(mean)."""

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
from sicm_jax.networks import Critic, GaussianActor
from sicm_jax.optim import pmean_tree

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # as Haarnoja et al.'s reference implementation


@struct.dataclass
class SACState:
    actor: dict
    critic: dict  # {"q1": ..., "q2": ...}
    target_critic: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState


def tanh_gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log pi(tanh(u)) for u ~ N(mean, exp(log_std)): the Gaussian log-density minus the
    tanh Jacobian, log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) (stable form)."""
    z = (u - mean) * jnp.exp(-log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(gauss - log_det, axis=-1)


class SAC:
    name = "sac"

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
        alpha_lr: float = 1e-3,
        init_alpha: float = 0.1,
        target_entropy: float | None = None,
        action_l2: float = 0.0,
        noise_eps: float = 0.0,
        random_eps: float = 0.0,
        clip_upper: float = 0.0,
    ):
        if not init_alpha > 0:
            raise ValueError(f"init_alpha must be > 0, got {init_alpha}")
        self.actor_net = GaussianActor(action_size=action_size, hidden=tuple(hidden))
        self.critic_net = Critic(hidden=tuple(hidden))
        self.obs_goal_size, self.action_size = obs_goal_size, action_size
        self.gamma, self.polyak, self.action_l2 = gamma, polyak, action_l2
        self.noise_eps, self.random_eps = noise_eps, random_eps
        self.clip_upper = check_clip_upper(clip_upper)
        self.init_alpha = init_alpha
        self.target_entropy = float(-action_size if target_entropy is None else target_entropy)
        self.actor_tx, self.critic_tx = optax.adam(actor_lr), optax.adam(critic_lr)
        self.alpha_tx = optax.adam(alpha_lr)

    def init(self, key: jax.Array) -> SACState:
        k_a, k_c = jax.random.split(key)
        x, a = jnp.zeros(self.obs_goal_size), jnp.zeros(self.action_size)
        actor = self.actor_net.init(k_a, x)
        critic = twin_init(self.critic_net, k_c, x, a)
        log_alpha = jnp.log(jnp.asarray(self.init_alpha, jnp.float32))
        return SACState(
            actor=actor,
            critic=critic,
            target_critic=critic,
            log_alpha=log_alpha,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
            alpha_opt=self.alpha_tx.init(log_alpha),
        )

    # ------------------------------------------------------------- acting
    def distribution(self, actor: dict, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean, log_std = self.actor_net.apply(actor, x)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, actor: dict, x: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """a = tanh(mean + std * eps) (reparameterised) and log pi(a)."""
        mean, log_std = self.distribution(actor, x)
        u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        return jnp.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)

    def act(self, state: SACState, obs_goal: jax.Array) -> jax.Array:
        """The deterministic policy tanh(mean) (test rollouts, deployment)."""
        return jnp.tanh(self.distribution(state.actor, obs_goal)[0])

    def explore(self, state: SACState, obs_goal: jax.Array, key: jax.Array) -> jax.Array:
        k_pi, k_perturb = jax.random.split(key)
        a, _ = self.sample(state.actor, obs_goal, k_pi)
        if self.noise_eps == 0.0 and self.random_eps == 0.0:
            return a
        return perturb(a, k_perturb, self.noise_eps, self.random_eps)

    def policy_params(self, state: SACState) -> dict:
        """The mean head as a plain actor: the last layer's first |A| output columns."""
        layers = dict(state.actor["params"]["MLP_0"])
        last = f"Dense_{len(layers) - 1}"
        layers[last] = {
            "kernel": layers[last]["kernel"][:, : self.action_size],
            "bias": layers[last]["bias"][: self.action_size],
        }
        return {"params": {"MLP_0": layers}}

    # ----------------------------------------------------------- learning
    def q(self, critic: dict, x: jax.Array, a: jax.Array) -> tuple[jax.Array, jax.Array]:
        return twin_q(self.critic_net, critic, x, a)

    def target_q(self, state: SACState, batch: Batch, key: jax.Array) -> jax.Array:
        next_a, next_logp = self.sample(state.actor, batch["next_obs"], key)
        q1, q2 = self.q(state.target_critic, batch["next_obs"], next_a)
        alpha = jnp.exp(state.log_alpha)
        y = batch["reward"] + self.gamma * (jnp.minimum(q1, q2) - alpha * next_logp)
        return clip_target(y, self.gamma, self.clip_upper)

    def critic_loss(self, critic: dict, batch: Batch, y: jax.Array) -> tuple[jax.Array, tuple]:
        return twin_critic_loss(self.critic_net, critic, batch, y)

    def actor_loss(
        self, actor: dict, state: SACState, batch: Batch, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        a, logp = self.sample(actor, batch["obs"], key)
        q1, q2 = self.q(state.critic, batch["obs"], a)
        alpha = jax.lax.stop_gradient(jnp.exp(state.log_alpha))
        loss = jnp.mean(alpha * logp - jnp.minimum(q1, q2)) + self.action_l2 * jnp.mean(a**2)
        return loss, logp

    def alpha_loss(self, log_alpha: jax.Array, logp: jax.Array) -> jax.Array:
        """-log alpha (log pi + target_entropy): alpha grows while the entropy is below
        target (as in the authors' code, on log alpha)."""
        return -jnp.mean(log_alpha * jax.lax.stop_gradient(logp + self.target_entropy))

    def update(
        self,
        state: SACState,
        batch: Batch,
        key: jax.Array,
        step: jax.Array | None = None,
        axis_name: str | None = None,
    ) -> tuple[SACState, Metrics, jax.Array]:
        """Critic, actor and temperature steps, all from this call's starting parameters,
        then polyak targets. |TD| for PER: the mean of the two critics'."""
        k_target, k_actor = jax.random.split(key)
        y = self.target_q(state, batch, k_target)
        (c_loss, (q1, td1, td2)), c_grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critic, batch, y
        )
        (a_loss, logp), a_grads = jax.value_and_grad(self.actor_loss, has_aux=True)(
            state.actor, state, batch, k_actor
        )
        t_loss, t_grad = jax.value_and_grad(self.alpha_loss)(state.log_alpha, logp)
        metrics = {
            "critic_loss": c_loss,
            "actor_loss": a_loss,
            "q_mean": jnp.mean(q1),
            "alpha": jnp.exp(state.log_alpha),
            "entropy": -jnp.mean(logp),
            "alpha_loss": t_loss,
        }
        if axis_name is not None:  # one all-reduce for the whole update
            metrics, c_grads, a_grads, t_grad = pmean_tree(
                (metrics, c_grads, a_grads, t_grad), axis_name
            )
        critic, critic_opt, skip_c = gradient_step(
            self.critic_tx, state.critic, state.critic_opt, c_grads, None
        )
        actor, actor_opt, skip_a = gradient_step(
            self.actor_tx, state.actor, state.actor_opt, a_grads, None
        )
        log_alpha, alpha_opt, skip_t = gradient_step(
            self.alpha_tx, state.log_alpha, state.alpha_opt, t_grad, None
        )
        state = SACState(
            actor=actor,
            critic=critic,
            target_critic=polyak(state.target_critic, critic, self.polyak),
            log_alpha=log_alpha,
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            alpha_opt=alpha_opt,
        )
        metrics["nan_updates"] = skip_c + skip_a + skip_t
        return state, metrics, 0.5 * (jnp.abs(td1) + jnp.abs(td2))

    def end_cycle(self, state: SACState) -> SACState:
        return state
