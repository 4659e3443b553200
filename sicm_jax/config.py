"""Training configuration: one frozen dataclass, named presets for the paper's methods,
and schedules (the paper's sample budget, and small ones for CI and laptops).

Single-process stand-in for the paper's 4 MPI workers: the original HER code runs 4
workers with 2 rollouts each per cycle and averages their gradients over 4 x 256
samples, so one cycle here runs `n_envs = 8` episodes and updates on batches of
`batch_size = 1024`. With several host devices (`n_workers`), each device is one such
worker again: its own envs and buffer shard, gradients averaged across devices.
"""

from __future__ import annotations

import dataclasses
from typing import Any

ETA = {"reach": 0.05, "push": 0.8, "pick_and_place": 0.8}  # paper, Sec. III.B
PAPER_EPOCHS = {"reach": 25, "push": 200, "pick_and_place": 200}  # paper, Sec. III.B

# Method names: LEARNER[_her][_per][_sicm], for example ddpg_her_sicm (the paper's),
# td3_her, sac_her_per_sicm. The first word picks the learner (sicm_jax.learners); the
# suffixes switch HER, PER (with HER, as in the paper) and S-ICM on.
LEARNER_NAMES = ("ddpg", "td3", "sac")
_PARTS = [  # the paper's six combinations, in its order
    ("", dict(her=False, per=False, icm=False)),
    ("_sicm", dict(her=False, per=False, icm=True)),
    ("_her", dict(her=True, per=False, icm=False)),
    ("_her_sicm", dict(her=True, per=False, icm=True)),
    ("_her_per", dict(her=True, per=True, icm=False)),
    ("_her_per_sicm", dict(her=True, per=True, icm=True)),
]
METHODS: dict[str, dict[str, bool]] = {
    learner + suffix: parts for learner in LEARNER_NAMES for suffix, parts in _PARTS
}
PAPER_METHODS = tuple(f"ddpg{suffix}" for suffix, _ in _PARTS)

# Each learner's own defaults for the knobs they share (None in TrainConfig): DDPG's are
# the original HER code's (polyak once per cycle); TD3 and SAC average their targets
# every (delayed) update, as their papers do, and SAC explores with its own policy.
LEARNER_DEFAULTS: dict[str, dict[str, float]] = {
    "ddpg": dict(polyak=0.95, action_l2=1.0, noise_eps=0.2, random_eps=0.3),
    "td3": dict(polyak=0.995, action_l2=1.0, noise_eps=0.2, random_eps=0.3),
    "sac": dict(polyak=0.995, action_l2=0.0, noise_eps=0.0, random_eps=0.0),
}

SCHEDULES: dict[str, dict[str, Any]] = {
    # 4 workers x 100 episodes per epoch, 40 batches of 4 x 256 per cycle; each worker
    # tests 10 rollouts x 2 envs (80 test episodes) and keeps 1e6 transitions (4e6).
    "paper": dict(
        n_cycles=50,
        n_envs=8,
        n_batches=40,
        batch_size=1024,
        n_test_episodes=80,
        buffer_size=4_000_000,
    ),
    # A quarter of the paper's epoch with the same update-to-data ratio per episode.
    "small": dict(
        n_cycles=10,
        n_envs=8,
        n_batches=40,
        batch_size=256,
        n_test_episodes=20,
        buffer_size=1_000_000,
    ),
    # Seconds per epoch, for tests.
    "ci": dict(
        n_cycles=5, n_envs=4, n_batches=10, batch_size=128, n_test_episodes=8, buffer_size=1_000_000
    ),
}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Every knob of a run. Derived values (gamma, eta, epochs, the schedule's budget,
    test_every) are resolved by `resolve()` so that a saved config states exactly what
    ran. `per_beta_updates` is the exception: it is fixed when a run starts, so the
    runner (not `resolve`) fills it in before writing config.json."""

    env: str = "push"
    method: str = "ddpg_her_sicm"
    schedule: str = "paper"
    seed: int = 0
    seeds: int = 1
    epochs: int | None = None  # None: the paper's (25 Reach, 200 Push/PickAndPlace)
    # Sample budget (None: from `schedule`).
    n_cycles: int | None = None
    n_envs: int | None = None
    n_batches: int | None = None
    batch_size: int | None = None
    n_test_episodes: int | None = None
    # Cycles between test rounds (None: n_cycles, one round at the end of each epoch).
    test_every: int | None = None
    n_workers: int = 1
    # Replay capacity in transitions over all workers (None: from `schedule`, 4e6 at
    # `paper` = the original code's 1e6 per worker). Full: random slots are overwritten.
    buffer_size: int | None = None
    # Which parts are on (None: from `method`).
    her: bool | None = None
    per: bool | None = None
    icm: bool | None = None
    # The learner (DDPG: the original HER code's values; None: LEARNER_DEFAULTS).
    gamma: float | None = None  # None: 1 - 1/T
    # Target averaging: DDPG once per cycle; TD3 every policy_delay updates; SAC every update.
    polyak: float | None = None
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    action_l2: float | None = None
    # Upper clip of the critic's target (lower: -1/(1-gamma)). 0 as the original code
    # (clip_pos_returns=True); with S-ICM, eta/(1-gamma) keeps the intrinsic bonus.
    clip_return_upper: float = 0.0
    hidden: tuple[int, ...] = (256, 256, 256)
    noise_eps: float | None = None  # exploration: N(0, noise_eps) on the action
    random_eps: float | None = None  # ... and a uniform action with this probability
    # TD3 (Fujimoto et al.'s values): target smoothing noise and clip, in action units.
    td3_policy_noise: float = 0.2
    td3_noise_clip: float = 0.5
    td3_policy_delay: int = 2
    # SAC: temperature learning rate, initial temperature, target entropy (None: -|A|).
    # 0.1, not the usual 1: with rewards of -1/0 a temperature of 1 makes the entropy
    # bonus as large as the reward and the return clip cuts it; on Reach (small
    # schedule) 1.0 reached 90% test success after 5 epochs, 0.1 100% after 1.
    sac_alpha_lr: float = 1e-3
    sac_init_alpha: float = 0.1
    sac_target_entropy: float | None = None
    # HER
    replay_k: int = 4
    # Normaliser
    clip_obs: float = 200.0
    norm_eps: float = 0.01
    norm_clip: float = 5.0
    # S-ICM
    eta: float | None = None  # None: the paper's value for the env
    forward_hidden: int = 256
    forward_lr: float = 1e-3
    # PER
    per_alpha: float = 0.6
    per_beta0: float = 0.4
    per_eps: float = 1e-6
    # Updates over which beta anneals from per_beta0 to 1. None: the whole run as planned
    # when it starts (epochs x n_cycles x n_batches); the runner writes that number into
    # config.json, so a run extended later with a larger `epochs` keeps its schedule.
    per_beta_updates: int | None = None
    # Stop once the mean-over-seeds test success has been >= stop_at_success for
    # stop_patience consecutive test rounds (checked at epoch ends; None: never).
    stop_at_success: float | None = None
    stop_patience: int = 2

    def resolve(self) -> TrainConfig:
        """Fill every None from the env/method/schedule, then validate."""
        import envs

        env = envs.canonical_name(self.env)
        if self.method not in METHODS:
            raise ValueError(
                f"unknown method {self.method!r}: methods are LEARNER[_her][_per][_sicm] "
                f"(PER with HER), valid learners: {', '.join(LEARNER_NAMES)}; "
                "e.g. ddpg_her_sicm, td3_her, sac_her_per_sicm"
            )
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.schedule!r}; valid: {', '.join(SCHEDULES)}")
        fill: dict[str, Any] = {"env": env}
        defaults = {**METHODS[self.method], **SCHEDULES[self.schedule]}
        defaults.update(LEARNER_DEFAULTS[self.learner])
        for k, v in defaults.items():
            if getattr(self, k) is None:
                fill[k] = v
        if self.epochs is None:
            fill["epochs"] = PAPER_EPOCHS[env]
        if self.eta is None:
            fill["eta"] = ETA[env]
        if self.gamma is None:
            fill["gamma"] = 1.0 - 1.0 / envs.default_config(env).episode_length
        if self.test_every is None:
            fill["test_every"] = fill.get("n_cycles", self.n_cycles)
        cfg = dataclasses.replace(self, **fill)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        positive_int = (
            "seeds",
            "epochs",
            "n_cycles",
            "n_envs",
            "n_batches",
            "batch_size",
            "n_workers",
            "test_every",
            "buffer_size",
            "stop_patience",
            "td3_policy_delay",
        )
        for name in positive_int:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if (
            not isinstance(self.seed, int)
            or isinstance(self.seed, bool)
            or not (0 <= self.seed and self.seed + self.seeds <= 2**31)
        ):
            raise ValueError(f"seed must be an integer in [0, 2**31 - seeds], got {self.seed!r}")
        if not isinstance(self.n_test_episodes, int) or self.n_test_episodes < 1:
            raise ValueError(
                f"n_test_episodes must be a positive integer, got {self.n_test_episodes!r}"
            )
        for name in ("n_envs", "batch_size", "n_test_episodes"):
            if getattr(self, name) % self.n_workers:
                raise ValueError(
                    f"{name}={getattr(self, name)} must divide among n_workers={self.n_workers}"
                )
        if self.n_cycles % self.test_every:
            divisors = [d for d in range(1, self.n_cycles + 1) if self.n_cycles % d == 0]
            raise ValueError(
                f"test_every={self.test_every} must divide n_cycles={self.n_cycles} "
                f"(valid: {', '.join(map(str, divisors))})"
            )
        if self.buffer_size < self.n_envs * 50:
            raise ValueError(
                f"buffer_size={self.buffer_size} must hold at least one cycle of episodes "
                f"(>= n_envs x 50 = {self.n_envs * 50})"
            )
        if not self.clip_return_upper >= 0.0:  # also rejects NaN; inf = no upper clip
            raise ValueError(f"clip_return_upper must be in [0, inf], got {self.clip_return_upper}")
        if self.per_beta_updates is not None and (
            not isinstance(self.per_beta_updates, int)
            or isinstance(self.per_beta_updates, bool)
            or self.per_beta_updates < 1
        ):
            raise ValueError(
                f"per_beta_updates must be a positive integer or None, got {self.per_beta_updates!r}"
            )
        if self.stop_at_success is not None and not 0.0 < self.stop_at_success <= 1.0:
            raise ValueError(
                f"stop_at_success must be in (0, 1] or None, got {self.stop_at_success}"
            )
        if not (self.eta is None or self.eta >= 0):
            raise ValueError(f"eta must be >= 0, got {self.eta}")
        if not (self.gamma is None or 0.0 < self.gamma < 1.0):
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma}")
        for name in ("polyak", "random_eps"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in (
            "actor_lr",
            "critic_lr",
            "forward_lr",
            "clip_obs",
            "norm_eps",
            "norm_clip",
            "per_eps",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("sac_alpha_lr", "sac_init_alpha"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.sac_target_entropy is not None and not self.sac_target_entropy < float("inf"):
            raise ValueError(f"sac_target_entropy must be finite, got {self.sac_target_entropy}")
        for name in ("noise_eps", "action_l2", "per_alpha", "td3_policy_noise", "td3_noise_clip"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.per_beta0 <= 1.0:
            raise ValueError(f"per_beta0 must be in [0, 1], got {self.per_beta0}")
        if self.replay_k < 0:
            raise ValueError(f"replay_k must be >= 0, got {self.replay_k}")
        if not self.hidden or any(h < 1 for h in self.hidden) or self.forward_hidden < 1:
            raise ValueError("hidden layer sizes must be positive")

    @property
    def learner(self) -> str:
        """The learner the method names: its first word (ddpg, td3, sac)."""
        return self.method.split("_")[0]

    @property
    def future_p(self) -> float:
        """Fraction of relabelled goals: 1 - 1/(1+k), 0.8 for k=4; 0 without HER."""
        return (1.0 - 1.0 / (1.0 + self.replay_k)) if self.her else 0.0

    @property
    def episodes_per_epoch(self) -> int:
        return self.n_cycles * self.n_envs

    @property
    def test_rounds_per_epoch(self) -> int:
        return self.n_cycles // self.test_every

    @property
    def beta_updates(self) -> int:
        """The PER beta horizon: `per_beta_updates`, or the whole run as now planned."""
        if self.per_beta_updates is not None:
            return self.per_beta_updates
        return self.epochs * self.n_cycles * self.n_batches

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        if "hidden" in d:
            d["hidden"] = tuple(d["hidden"])
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}")
        return cls(**d)


def preset(
    method: str, env: str = "push", schedule: str = "paper", **overrides: Any
) -> TrainConfig:
    """A resolved config for one of the paper's methods: `preset("ddpg_her", "reach")`."""
    return TrainConfig(env=env, method=method, schedule=schedule, **overrides).resolve()
