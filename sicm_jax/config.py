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

METHODS: dict[str, dict[str, bool]] = {
    "ddpg": dict(her=False, per=False, icm=False),
    "ddpg_sicm": dict(her=False, per=False, icm=True),
    "ddpg_her": dict(her=True, per=False, icm=False),
    "ddpg_her_sicm": dict(her=True, per=False, icm=True),
    "ddpg_her_per": dict(her=True, per=True, icm=False),
    "ddpg_her_per_sicm": dict(her=True, per=True, icm=True),
}

SCHEDULES: dict[str, dict[str, Any]] = {
    # 4 workers x 100 episodes per epoch, 40 batches of 4 x 256 per cycle.
    "paper": dict(n_cycles=50, n_envs=8, n_batches=40, batch_size=1024, n_test_episodes=40),
    # A quarter of the paper's epoch with the same update-to-data ratio per episode.
    "small": dict(n_cycles=10, n_envs=8, n_batches=40, batch_size=256, n_test_episodes=20),
    # Seconds per epoch, for tests.
    "ci": dict(n_cycles=5, n_envs=4, n_batches=10, batch_size=128, n_test_episodes=8),
}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Every knob of a run. Derived values (gamma, eta, epochs) are resolved by
    `resolve()` so that a saved config states exactly what ran."""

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
    n_workers: int = 1
    buffer_size: int = 1_000_000  # transitions, over all workers
    # Which parts are on (None: from `method`).
    her: bool | None = None
    per: bool | None = None
    icm: bool | None = None
    # DDPG (original HER code's values).
    gamma: float | None = None  # None: 1 - 1/T
    polyak: float = 0.95
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    action_l2: float = 1.0
    hidden: tuple[int, ...] = (256, 256, 256)
    noise_eps: float = 0.2
    random_eps: float = 0.3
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

    def resolve(self) -> TrainConfig:
        """Fill every None from the env/method/schedule, then validate."""
        import envs

        env = envs.canonical_name(self.env)
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.schedule!r}; valid: {', '.join(SCHEDULES)}")
        fill: dict[str, Any] = {"env": env}
        for k, v in {**METHODS[self.method], **SCHEDULES[self.schedule]}.items():
            if getattr(self, k) is None:
                fill[k] = v
        if self.epochs is None:
            fill["epochs"] = PAPER_EPOCHS[env]
        if self.eta is None:
            fill["eta"] = ETA[env]
        if self.gamma is None:
            fill["gamma"] = 1.0 - 1.0 / envs.default_config(env).episode_length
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
        )
        for name in positive_int:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.n_test_episodes, int) or self.n_test_episodes < 1:
            raise ValueError(
                f"n_test_episodes must be a positive integer, got {self.n_test_episodes!r}"
            )
        for name in ("n_envs", "batch_size", "n_test_episodes"):
            if getattr(self, name) % self.n_workers:
                raise ValueError(
                    f"{name}={getattr(self, name)} must divide among n_workers={self.n_workers}"
                )
        if self.buffer_size < self.n_envs * 50:
            raise ValueError("buffer_size must hold at least one cycle of episodes")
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
        for name in ("noise_eps", "action_l2", "per_alpha"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.per_beta0 <= 1.0:
            raise ValueError(f"per_beta0 must be in [0, 1], got {self.per_beta0}")
        if self.replay_k < 0:
            raise ValueError(f"replay_k must be >= 0, got {self.replay_k}")
        if not self.hidden or any(h < 1 for h in self.hidden) or self.forward_hidden < 1:
            raise ValueError("hidden layer sizes must be positive")

    @property
    def future_p(self) -> float:
        """Fraction of relabelled goals: 1 - 1/(1+k), 0.8 for k=4; 0 without HER."""
        return (1.0 - 1.0 / (1.0 + self.replay_k)) if self.her else 0.0

    @property
    def episodes_per_epoch(self) -> int:
        return self.n_cycles * self.n_envs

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
