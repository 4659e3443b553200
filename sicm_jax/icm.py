"""S-ICM (paper, Sec. II.A): a forward model F(s||g, a) -> s'||g whose prediction error
is an intrinsic reward r_i = clip(0.5 ||F(s_t||g, a_t) - s_{t+1}||g||^2, 0, eta).

It only needs (s||g, a, s'||g) and returns a reward and a loss, so it plugs into any
off-policy learner. It works on the normalised inputs the learner sees, so the error
is in units of the data's spread and eta (0.05 / 0.8) has the same meaning on every
task. r_i carries no gradient; F is trained on the same minibatch, at the same time."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from sicm_jax.networks import ForwardModel
from sicm_jax.optim import apply_if_finite, pmean_tree


@struct.dataclass
class ICMState:
    params: dict
    opt_state: optax.OptState


class SICM:
    def __init__(
        self, obs_goal_size: int, action_size: int, eta: float, hidden: int = 256, lr: float = 1e-3
    ):
        self.net = ForwardModel(out=obs_goal_size, hidden=hidden)
        self.obs_goal_size, self.action_size, self.eta = obs_goal_size, action_size, eta
        self.tx = optax.adam(lr)

    def init(self, key: jax.Array) -> ICMState:
        params = self.net.init(key, jnp.zeros(self.obs_goal_size), jnp.zeros(self.action_size))
        return ICMState(params=params, opt_state=self.tx.init(params))

    def prediction_error(
        self, params: dict, x: jax.Array, a: jax.Array, x_next: jax.Array
    ) -> jax.Array:
        """0.5 ||F(x, a) - x'||^2 per transition."""
        return 0.5 * jnp.sum((self.net.apply(params, x, a) - x_next) ** 2, axis=-1)

    def intrinsic_reward(
        self, params: dict, x: jax.Array, a: jax.Array, x_next: jax.Array
    ) -> jax.Array:
        err = jax.lax.stop_gradient(self.prediction_error(params, x, a, x_next))
        return jnp.clip(err, 0.0, self.eta)

    def loss(self, params: dict, x: jax.Array, a: jax.Array, x_next: jax.Array) -> jax.Array:
        """L_F, the mean prediction error over the minibatch."""
        return jnp.mean(self.prediction_error(params, x, a, x_next))

    def update(
        self,
        state: ICMState,
        x: jax.Array,
        a: jax.Array,
        x_next: jax.Array,
        axis_name: str | None = None,
    ) -> tuple[ICMState, dict[str, jax.Array]]:
        loss, grads = jax.value_and_grad(self.loss)(state.params, x, a, x_next)
        if axis_name is not None:
            grads, loss = pmean_tree((grads, loss), axis_name)
        params, opt_state, finite = apply_if_finite(self.tx, state.params, state.opt_state, grads)
        return ICMState(params=params, opt_state=opt_state), {
            "forward_loss": loss,
            "nan_updates": 1.0 - finite,
        }

    def bonus(
        self,
        state: ICMState,
        x: jax.Array,
        a: jax.Array,
        x_next: jax.Array,
        reward: jax.Array,
        axis_name: str | None = None,
    ) -> tuple[ICMState, jax.Array, dict[str, jax.Array], jax.Array]:
        """The trainer's reward hook for one minibatch: reward + r_i, r_i from the
        forward model as it was before this minibatch trains it. Returns (state,
        reward, metrics, nan_updates: 1 if the forward model's step was skipped)."""
        r_i = self.intrinsic_reward(state.params, x, a, x_next)
        state, m = self.update(state, x, a, x_next, axis_name)
        reward = reward + r_i
        metrics = {"intrinsic_reward": jnp.mean(r_i), "forward_loss": m["forward_loss"]}
        return state, reward, metrics, m["nan_updates"]


def no_bonus(
    state: None,
    x: jax.Array,
    a: jax.Array,
    x_next: jax.Array,
    reward: jax.Array,
    axis_name: str | None = None,
) -> tuple[None, jax.Array, dict[str, jax.Array], float]:
    """The reward hook without S-ICM: the reward as it is, nothing trained."""
    return state, reward, {}, 0.0
