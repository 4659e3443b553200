"""`make_train(config) -> train(key)`: an off-policy learner (DDPG, TD3, SAC) with HER,
PER and S-ICM as one jitted program.

One *cycle* = rollouts of a batch of vmapped envs for one episode (lax.scan over
time), buffer insert, normaliser update, a lax.scan over `n_batches` minibatch updates
(the sampler picks transitions, HER relabels them, S-ICM adds its intrinsic reward and
trains its forward model, the learner updates, the sampler takes back |TD|), then the
learner's end-of-cycle hook (DDPG's target update). An *epoch* is a scan over
`n_cycles` cycles followed by deterministic test episodes. `train` scans epochs, so
`jax.jit(jax.vmap(train))(keys)` runs several seeds in one program. The runner's
programs take their seeds through `over_seeds` (one after another on the CPU).

With `n_workers > 1` each host device is one worker of the original MPI code: its own
envs, buffer and sum-tree; gradients and normaliser statistics are averaged across
devices, so parameters stay identical everywhere. The devices may belong to several
processes (`sicm_jax.distributed`): the same program over a global mesh. Where the
state lives on the devices, and the wrapping of a one-worker cycle over them, is
`sicm_jax.sharding`'s.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

import envs
from envs import parallel
from sicm_jax import buffer as buffer_lib
from sicm_jax import her, learners, per, samplers, sharding
from sicm_jax import normalizer as norm
from sicm_jax.config import TrainConfig
from sicm_jax.icm import SICM, ICMState, no_bonus
from sicm_jax.optim import pmean_tree
from sicm_jax.program_cache import Program
from sicm_jax.rollout import run_episodes

AXIS = parallel.AXIS


@struct.dataclass
class TrainState:
    learner: Any  # the learner's own state (learners.DDPGState, TD3State, SACState)
    icm: ICMState | None
    obs_norm: norm.NormState
    goal_norm: norm.NormState
    buffer: buffer_lib.Buffer  # leading axis: worker
    # The sampler's state (leading axis: worker): PER's sum-tree, None for uniform.
    # Named `tree` as before samplers existed, so earlier checkpoints restore.
    tree: per.SumTree | None
    key: jax.Array
    epoch: jax.Array
    updates: jax.Array
    episodes: jax.Array
    env_nan_resets: jax.Array
    nan_updates: jax.Array


class Trainer:
    """The pieces of a run. `make_train(config)` returns `trainer.train`; `init` and
    `epoch` are also exposed (jittable) for loops that checkpoint between epochs."""

    def __init__(self, config: TrainConfig, env: Any | None = None, capacity: int | None = None):
        """`capacity`: episode slots per worker to allocate instead of `allocated_episodes`
        (restoring a checkpoint written with another allocation)."""
        cfg = config.resolve()
        self.config = cfg
        self.env = env if env is not None else envs.make(cfg.env)
        # Traces go to disk only for a trainer built from its config alone (the key of
        # `program`); an env passed in may be anything (a test's fault injection).
        self.store_programs = env is None
        env = self.env
        self.horizon = env.episode_length
        self.n_workers = cfg.n_workers
        # Across processes (sicm_jax.distributed) every process owns n_workers / P of them.
        sharded = self.n_workers > 1 or jax.process_count() > 1
        if sharded:
            parallel.worker_devices(self.n_workers)  # enough devices, in every process
        self.local_envs = cfg.n_envs // self.n_workers
        self.local_batch = cfg.batch_size // self.n_workers
        self.local_test = cfg.n_test_episodes // self.n_workers
        # Episode slots per worker when full (buffer_size), and what is allocated.
        self.max_capacity = max(1, cfg.buffer_size // self.horizon // self.n_workers)
        if self.max_capacity < self.local_envs:
            raise ValueError("buffer_size too small for one cycle of episodes per worker")
        if capacity is None:
            capacity = self.allocated_episodes(cfg.epochs)
        if not self.local_envs <= capacity <= self.max_capacity:
            raise ValueError(
                f"capacity must be in [{self.local_envs}, {self.max_capacity}] episodes, got {capacity}"
            )
        self.local_capacity = capacity
        self._init_seeds: Program | None = None
        self.obs_goal_size = env.observation_dim + env.goal_size
        self.learner = learners.make(cfg, self.obs_goal_size, env.action_size)
        self.sampler = samplers.make(cfg, self.horizon)
        self.sicm = (
            SICM(self.obs_goal_size, env.action_size, cfg.eta, cfg.forward_hidden, cfg.forward_lr)
            if cfg.icm
            else None
        )
        # The minibatch's reward hook: S-ICM's bonus (and its forward model's step), or none.
        self.bonus = self.sicm.bonus if self.sicm is not None else no_bonus
        self._axis = AXIS if sharded else None
        self._cycle = sharding.over_workers(self._cycle_local, self.n_workers, sharded)
        self._test = sharding.over_workers(self._test_local, self.n_workers, sharded)

    def _worker_key(self, key: jax.Array) -> jax.Array:
        return sharding.worker_key(key, self._axis)

    # --------------------------------------------------------------- inputs
    def obs_goal(self, state: TrainState, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """Learner input: normalised, clipped o || g."""
        c = self.config
        o = norm.normalize(state.obs_norm, jnp.clip(obs, -c.clip_obs, c.clip_obs), c.norm_clip)
        g = norm.normalize(state.goal_norm, jnp.clip(goal, -c.clip_obs, c.clip_obs), c.norm_clip)
        return jnp.concatenate([o, g], axis=-1)

    # ----------------------------------------------------------------- init
    def init(self, key: jax.Array) -> TrainState:
        env = self.env
        k_learner, k_icm, k_run = jax.random.split(key, 3)
        buf = buffer_lib.init(
            self.local_capacity, self.horizon, env.observation_dim, env.goal_size, env.action_size
        )
        tree = self.sampler.init(self.local_capacity * self.horizon)
        stack = lambda x: jax.tree.map(
            lambda a: jnp.broadcast_to(a, (self.n_workers,) + a.shape), x
        )  # noqa: E731
        zero = jnp.zeros((), jnp.int32)
        return TrainState(
            learner=self.learner.init(k_learner),
            icm=self.sicm.init(k_icm) if self.sicm else None,
            obs_norm=norm.init(env.observation_dim),
            goal_norm=norm.init(env.goal_size),
            buffer=stack(buf),
            tree=stack(tree),
            key=k_run,
            epoch=zero,
            updates=zero,
            episodes=zero,
            env_nan_resets=zero,
            nan_updates=zero,
        )

    # ---------------------------------------------------------------- cycle
    def _cycle_local(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One cycle, as the paper's algorithm box: collect an episode per env, store
        the episodes, update the normalisers, then n_batches minibatch steps."""
        c = self.config
        key, k_cycle = jax.random.split(state.key)
        k_roll, k_norm, k_upd, k_buf = jax.random.split(self._worker_key(k_cycle), 4)
        episodes, info = self._collect(state, k_roll)
        state = self._store(state, episodes, k_buf)
        state = self._normalise(state, episodes, k_norm)
        (learner, icm, tree, n), metrics = jax.lax.scan(
            functools.partial(self._minibatch_step, state),
            (state.learner, state.icm, state.tree, state.updates),
            jax.random.split(k_upd, c.n_batches),
        )
        learner = self.learner.end_cycle(learner)
        # Averages over the cycle's updates; a skipped (non-finite) update's loss is left
        # out of them, and counted in nan_updates instead.
        metrics = jax.tree.map(jnp.nanmean, metrics)
        metrics["nan_updates"] = metrics["nan_updates"] * c.n_batches
        train_success = jnp.mean(info["success"])
        env_nans = jnp.sum(info["nan_resets"])
        if self._axis is not None:
            train_success = jax.lax.pmean(train_success, self._axis)
            env_nans = jax.lax.psum(env_nans, self._axis)
        if self._axis is not None:
            metrics = pmean_tree(metrics, self._axis)
        metrics.update(train_success=train_success, env_nan_resets=env_nans)
        state = state.replace(
            learner=learner,
            icm=icm,
            tree=tree,
            key=key,
            updates=n,
            episodes=state.episodes + c.n_envs,
            env_nan_resets=state.env_nan_resets + env_nans,
            nan_updates=state.nan_updates + metrics["nan_updates"].astype(jnp.int32),
        )
        return state, metrics

    def _collect(self, state: TrainState, key: jax.Array) -> tuple[dict, dict]:
        """One episode in each of this worker's envs, acting with the learner's
        exploration on the normalised o || g: (episodes, info)."""

        def explore(obs, k):
            x = self.obs_goal(state, obs["observation"], obs["desired_goal"])
            return self.learner.explore(state.learner, x, k)

        return run_episodes(self.env, explore, key, self.local_envs)

    def _store(self, state: TrainState, episodes: dict, key: jax.Array) -> TrainState:
        """The episodes into the replay buffer (a full one overwrites random slots, as
        the original `replay_buffer.py`), their transitions into the sampler."""
        buf, slots = buffer_lib.add(state.buffer, episodes, key)
        new = (slots[:, None] * self.horizon + jnp.arange(self.horizon)[None]).reshape(-1)
        return state.replace(buffer=buf, tree=self.sampler.insert(state.tree, new))

    def _normalise(self, state: TrainState, episodes: dict, key: jax.Array) -> TrainState:
        """The normalisers' statistics from all the new transitions, HER-relabelled, as
        the original code does."""
        c = self.config
        fresh = buffer_lib.Buffer(data=episodes, size=jnp.asarray(self.local_envs))
        sample = her.sample(
            fresh, key, self.local_envs * self.horizon, c.future_p, self.env.compute_reward
        )
        obs_norm = norm.update(
            state.obs_norm, jnp.clip(sample["obs"], -c.clip_obs, c.clip_obs), c.norm_eps, self._axis
        )
        goal_norm = norm.update(
            state.goal_norm,
            jnp.clip(sample["goal"], -c.clip_obs, c.clip_obs),
            c.norm_eps,
            self._axis,
        )
        return state.replace(obs_norm=obs_norm, goal_norm=goal_norm)

    def _sample(
        self, state: TrainState, tree: Any, keys: tuple[jax.Array, jax.Array], n: jax.Array
    ) -> tuple[dict, jax.Array, jax.Array, tuple]:
        """A minibatch before the reward hook: the sampler's transitions from
        `state.buffer` (after `n` updates: PER's beta), HER-relabelled, and the learner's
        inputs o || g and o' || g: (relabelled, x, x_next, (episode, step, weight)).
        `keys`: the sampler's and the relabelling's."""
        c = self.config
        k_idx, k_rel = keys
        ep, t, weight = self.sampler.sample(state.buffer, tree, k_idx, self.local_batch, n)
        b = her.relabel(state.buffer, k_rel, ep, t, c.future_p, self.env.compute_reward)
        x = self.obs_goal(state, b["obs"], b["goal"])
        x_next = self.obs_goal(state, b["next_obs"], b["goal"])
        return b, x, x_next, (ep, t, weight)

    def _minibatch_step(
        self, state: TrainState, carry: tuple, key: jax.Array
    ) -> tuple[tuple, dict[str, jax.Array]]:
        """One minibatch: the sampler picks transitions, HER relabels them, the reward
        hook adds its bonus (S-ICM's, or none), the learner updates, the sampler takes
        back |TD|. `state` is the cycle's, after storing and normalising."""
        learner, icm, tree, n = carry
        k_idx, k_rel = jax.random.split(key)
        k_learn = jax.random.fold_in(key, 1)  # apart from k_idx, k_rel: DDPG unchanged
        b, x, x_next, (ep, t, weight) = self._sample(state, tree, (k_idx, k_rel), n)
        metrics = {"extrinsic_reward": jnp.mean(b["reward"]), **self.sampler.metrics(n)}
        icm, reward, m_bonus, nan_bonus = self.bonus(
            icm, x, b["action"], x_next, b["reward"], self._axis
        )
        metrics.update(m_bonus)
        batch = {
            "obs": x,
            "action": b["action"],
            "reward": reward,
            "next_obs": x_next,
            "weight": weight,
        }
        learner, m, td = self.learner.update(learner, batch, k_learn, n, self._axis)
        tree = self.sampler.update_priorities(tree, ep, t, td)
        metrics.update(m, nan_updates=m["nan_updates"] + nan_bonus, her_fraction=jnp.mean(b["her"]))
        return (learner, icm, tree, n + 1), metrics

    # ----------------------------------------------------------------- test
    def _test_local(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        key, k_test = jax.random.split(state.key)

        def greedy(obs, _):
            return self.learner.act(
                state.learner, self.obs_goal(state, obs["observation"], obs["desired_goal"])
            )

        _, info = run_episodes(self.env, greedy, self._worker_key(k_test), self.local_test)
        success = jnp.mean(info["success"])
        nans = jnp.sum(info["nan_resets"])
        if self._axis is not None:
            success, nans = jax.lax.pmean(success, self._axis), jax.lax.psum(nans, self._axis)
        return state.replace(key=key), {
            "test_success": success,
            "test_nan_resets": nans,
            "episodes": state.episodes,  # training episodes so far
        }

    # ---------------------------------------------------------------- epoch
    def cycles(self, state: TrainState, n: int) -> tuple[TrainState, dict[str, jax.Array]]:
        """n training cycles; metrics stacked over cycles."""
        return jax.lax.scan(lambda s, _: self._cycle(s), state, None, length=n)

    def test(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One test round: n_test_episodes deterministic episodes (success = is_success at
        the last step), and the training episodes run so far."""
        return self._test(state)

    def end_epoch(
        self, state: TrainState, cycles: dict[str, jax.Array], tests: dict[str, jax.Array]
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        """Count the epoch and reduce the cycles' metrics (means; sums for NaN counts).

        `tests` holds the epoch's test rounds stacked on the last axis; `test_success` is
        the last one's (at the epoch's end), `round_test_success` / `round_episodes` all
        of them, with the training episodes run before each."""
        metrics = {k: jnp.mean(v, axis=-1) for k, v in cycles.items()}
        metrics["env_nan_resets"] = jnp.sum(cycles["env_nan_resets"], axis=-1)
        metrics["nan_updates"] = jnp.sum(cycles["nan_updates"], axis=-1)
        metrics["test_success"] = tests["test_success"][..., -1]
        metrics["test_nan_resets"] = jnp.sum(tests["test_nan_resets"], axis=-1)
        metrics["round_test_success"] = tests["test_success"]
        metrics["round_episodes"] = tests["episodes"]
        state = state.replace(epoch=state.epoch + 1)
        metrics.update(
            epoch=state.epoch, episodes=state.episodes, env_steps=state.episodes * self.horizon
        )
        return state, metrics

    def epoch(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """n_cycles training cycles with a test round after every test_every of them."""
        c = self.config

        def segment(s, _):
            s, cycles = self.cycles(s, c.test_every)
            s, test = self.test(s)
            return s, (cycles, test)

        state, (cycles, tests) = jax.lax.scan(segment, state, None, length=c.test_rounds_per_epoch)
        cycles = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), cycles)
        tests = jax.tree.map(lambda x: jnp.moveaxis(x, 0, -1), tests)
        return self.end_epoch(state, cycles, tests)

    def allocated_episodes(self, epochs: int) -> int:
        """Episode slots per worker to allocate for a run of `epochs`: the capacity
        (buffer_size), or all the run will ever insert if that is fewer. A buffer that
        never fills behaves exactly like a larger one, and this keeps memory and
        checkpoints proportional to the run (see `grow`)."""
        c = self.config
        return min(self.max_capacity, epochs * c.n_cycles * self.local_envs)

    def grow(self, state: TrainState) -> TrainState:
        """A (seeds-stacked) state with a smaller, never-overflowed buffer, re-allocated
        to this trainer's capacity: what a run extended to more epochs resumes from.
        Exact: the buffer's slots beyond its size are never read, and the sum-tree is
        rebuilt bit-for-bit (samplers' grow)."""
        old = state.buffer.capacity
        if old == self.local_capacity:
            return state
        if old > self.local_capacity:
            raise ValueError(f"cannot shrink a buffer of {old} episodes to {self.local_capacity}")
        # old < local_capacity <= max_capacity: it was allocated for fewer epochs than
        # it would take to fill, so it has never overflowed.
        buffer = buffer_lib.grow(state.buffer, self.local_capacity)
        tree = self.sampler.grow(state.tree, self.local_capacity * self.horizon)
        return self.place(state.replace(buffer=buffer, tree=tree), seed_axis=True)

    def place(self, state: TrainState, seed_axis: bool = False) -> TrainState:
        """Put a state where `epoch` expects it (per-worker parts split over devices),
        so that the first call of a jitted `epoch` compiles once, not twice."""
        if self._axis is None:
            return state
        return sharding.place(state, self.n_workers, seed_axis)

    def replicate(self, tree: Any) -> Any:
        """Host values (e.g. metrics read back from disk) as arrays replicated over the
        workers' mesh, so they mix with the run's own outputs, also across processes."""
        if self._axis is None:
            return tree
        return sharding.replicate(tree, self.n_workers)

    def init_seeds(self) -> TrainState:
        """Initial states of all the config's seeds, stacked on a leading seed axis and
        placed on the workers' devices: the layout runs are trained and checkpointed in."""
        if self._init_seeds is None:
            self._init_seeds = self.program("init_seeds", over_seeds(self.init))
        return self.place(self._init_seeds(seed_keys(self.config)), seed_axis=True)

    def program(self, name: str, fn: Callable, reads_replay: bool = True) -> Program:
        """`jax.jit(fn)` for a function of this trainer, its trace kept on disk for the
        next process (`program_cache`), keyed by the config and buffer allocation that
        `fn` closes over. `reads_replay=False`: `fn` never reads the replay buffer or
        the sampler, and is called on `without_replay(state)`, so its program and key
        do not depend on the allocation (an extended run, whose buffer grew, reuses
        it). Set `store_programs = False` before the first call on a trainer whose
        parts you replace (the key cannot see them)."""
        key = self.program_key(with_capacity=reads_replay)
        return Program(fn, name, key, "default" if self.store_programs else None)

    def program_key(self, with_capacity: bool = True) -> dict[str, Any]:
        """What the stored programs depend on: the config without the fields that no
        program reads (so a run resumed with another cap or stop rule, or a new base
        seed, reads the same programs), PER's beta horizon, and the buffer allocation
        (for programs that read the buffer)."""
        config = {k: v for k, v in self.config.to_dict().items() if k not in UNTRACED_FIELDS}
        beta_updates = self.config.beta_updates if self.config.per else None
        capacity = self.local_capacity if with_capacity else None
        return {"config": config, "beta_updates": beta_updates, "capacity": capacity}

    def train(self, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        """The whole run: metrics have a leading epoch axis."""
        return jax.lax.scan(
            lambda s, _: self.epoch(s), self.init(key), None, length=self.config.epochs
        )

    def policy_params(self, state: TrainState) -> dict[str, Any]:
        """What deployment needs: the learner's deterministic policy (a ReLU MLP with a
        tanh output) and the normaliser statistics."""
        return {
            "actor": self.learner.policy_params(state.learner),
            "obs_norm": state.obs_norm,
            "goal_norm": state.goal_norm,
        }


# Config fields no stored program reads (tests/test_program_cache.py checks that two
# trainers differing only in them trace the same programs): the runner's cap and stop
# rule, the base seed (the seeds' keys are arguments), and PER's beta horizon as
# written (`beta_updates`, what the sampler uses, is keyed instead).
UNTRACED_FIELDS = ("epochs", "seed", "stop_at_success", "stop_patience", "per_beta_updates")


def without_replay(state: TrainState) -> TrainState:
    """`state` without its replay buffer and sampler state: what the test round and the
    epoch's end take (`Trainer.program(..., reads_replay=False)`), so that their
    programs are the same for every buffer allocation."""
    return state.replace(buffer=None, tree=None)


def with_replay(light: TrainState, full: TrainState) -> TrainState:
    """`light` (a `without_replay` state, updated) with `full`'s buffer and sampler."""
    return light.replace(buffer=full.buffer, tree=full.tree)


def seed_batching(how: str | None = None) -> str:
    """The layout `over_seeds` uses: `how`, else SICM_SEED_BATCHING, else the backend's."""
    return (
        how
        or os.environ.get("SICM_SEED_BATCHING")
        or ("map" if jax.default_backend() == "cpu" else "vmap")
    )


def over_seeds(fn: Callable, how: str | None = None) -> Callable:
    """`fn` over a leading seed axis of every argument and output, in one program.

    "vmap" batches the seeds into each op; "map" runs them one after another
    (`lax.map`), each seed with the unbatched program. On the CPU "map" (the default
    there) runs a Push paper cycle of 5 seeds as fast as "vmap" (5.7 vs 6.2 s,
    benchmarks/train_throughput.py) and compiles faster, as JAX traces and XLA compiles
    one seed's program rather than a batched one (the quickstart's first cycle: 21.7 s
    instead of 29.0 with no cache, benchmarks/compile_time.py); accelerators want the
    batched ops, so "vmap" is the default elsewhere. Both compute the same per seed, up
    to the rounding of batched versus unbatched matmuls; `SICM_SEED_BATCHING=vmap` runs
    the seeds as the runner did before this default (2026-12-17)."""
    how = seed_batching(how)
    if how == "vmap":
        return jax.vmap(fn)
    if how == "map":
        return functools.wraps(fn)(lambda *args: jax.lax.map(lambda a: fn(*a), args))
    raise ValueError(f"over_seeds (SICM_SEED_BATCHING): 'vmap' or 'map', got {how!r}")


def make_train(config: TrainConfig, env: Any | None = None) -> Callable[[jax.Array], tuple]:
    """purejaxrl style: returns `train(key)`, pure and jittable; `train.trainer` holds
    the parts (init, epoch) for loops that stop between epochs."""
    trainer = Trainer(config, env)
    train = functools.wraps(trainer.train)(lambda key: trainer.train(key))
    train.trainer = trainer
    return train


def seed_keys(config: TrainConfig) -> jax.Array:
    """Keys of the config's seeds: seed, seed+1, ..., seed+seeds-1 (each also runnable alone)."""
    return jnp.stack([jax.random.PRNGKey(config.seed + i) for i in range(config.seeds)])


__all__ = ["TrainState", "Trainer", "make_train", "seed_keys"]
