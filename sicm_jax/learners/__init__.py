"""Off-policy learners behind one protocol (`base.Learner`): DDPG, TD3, SAC.

Each is one module a newcomer can copy: its state dataclass, losses, update, act and
explore. The trainer only calls the protocol, so HER, PER and S-ICM work unchanged with
each. `make(config, obs_goal_size, action_size)` builds the one a resolved
`TrainConfig` names (the first word of its method: `td3_her_sicm` -> TD3)."""

from __future__ import annotations

from sicm_jax.learners.base import Batch, Learner, Metrics
from sicm_jax.learners.ddpg import DDPG, DDPGState
from sicm_jax.learners.sac import SAC, SACState
from sicm_jax.learners.td3 import TD3, TD3State

LEARNERS = {"ddpg": DDPG, "td3": TD3, "sac": SAC}


def make(config, obs_goal_size: int, action_size: int) -> Learner:
    """The learner of a resolved `TrainConfig`, with its hyperparameters."""
    c = config
    common = dict(
        hidden=c.hidden,
        gamma=c.gamma,
        polyak=c.polyak,
        actor_lr=c.actor_lr,
        critic_lr=c.critic_lr,
        action_l2=c.action_l2,
        noise_eps=c.noise_eps,
        random_eps=c.random_eps,
        clip_upper=c.clip_return_upper,
    )
    if c.learner == "ddpg":
        return DDPG(obs_goal_size, action_size, **common)
    if c.learner == "td3":
        return TD3(
            obs_goal_size,
            action_size,
            **common,
            policy_noise=c.td3_policy_noise,
            noise_clip=c.td3_noise_clip,
            policy_delay=c.td3_policy_delay,
        )
    if c.learner == "sac":
        return SAC(
            obs_goal_size,
            action_size,
            **common,
            alpha_lr=c.sac_alpha_lr,
            init_alpha=c.sac_init_alpha,
            target_entropy=c.sac_target_entropy,
        )
    raise ValueError(f"unknown learner {c.learner!r}; valid: {', '.join(LEARNERS)}")


__all__ = [
    "Batch",
    "DDPG",
    "DDPGState",
    "LEARNERS",
    "Learner",
    "Metrics",
    "SAC",
    "SACState",
    "TD3",
    "TD3State",
    "make",
]
