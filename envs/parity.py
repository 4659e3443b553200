"""How the block moves in our MJX envs compared with Gymnasium-Robotics' FetchX-v4.

The reference episodes are FetchX-v4's own: a scripted controller plus Gaussian action
noise, so the fingers push, grasp and carry the block (contact-heavy). From each logged
state we set our env with `state_from_obs`, replay FetchX-v4's actions open loop and
compare the block:

- one step ahead: position and velocity error on steps where FetchX-v4's block moved;
- `horizon` steps ahead (open loop): position error after the last step;
- grasp and lift (PickAndPlace): the block's height track over each lift, replayed open
  loop from the state just before the block leaves the table.

Used by `tests/test_parity.py` (bounds) and `benchmarks/env_parity.py` (the numbers);
its `simulator` (one compiled program per task) runs every replay of our env in the
tests (`tests/conftest.py`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs import reference, scripted

MOVED = 1e-3  # m: a step "moves the block" if FetchX-v4's block moved more than this
LIFT_START = 0.005  # m above its resting height: the block has left the table
LIFT_PEAK = 0.02  # m: an episode counts as a lift once the block rises this far
LIFT_LEAD = 2  # replay from this many steps before the block leaves the table
LIFT_STEPS = 15  # and follow the height for this many steps
HELD_FINGER = 0.04  # m: a finger opened further than this has let go (fully open: 0.05)
OBS_KEYS = ("observation", "achieved_goal", "desired_goal")


def noisy_scripted_episodes(
    task: str,
    controller: Callable[[dict], np.ndarray],
    n: int,
    seed: int = 0,
    sigma: float = 0.2,
) -> dict[str, np.ndarray]:
    """n FetchX-v4 episodes of `controller` (numpy obs dict -> action) plus N(0, sigma)
    action noise, stacked: observation [n, 51, 25], actions [n, 50, 4], ..."""
    stock = reference.make_stock(task)
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        noise = rng.normal(0.0, sigma, (50, 4))

        def policy(obs, t, noise=noise):
            return np.clip(np.asarray(controller(obs)) + noise[t], -1.0, 1.0)

        episodes.append(reference.rollout(stock, 7000 + 100 * seed + i, policy))
    return {k: np.stack([e[k] for e in episodes]) for k in episodes[0]}


# Every replay of our env in the tests and here is one compiled program per task (MJX
# programs take 10-20 s each to compile): SIM_BATCH episodes of SIM_STEPS steps, each
# step optionally re-seeded from a logged observation first, its action either given or
# the task's scripted controller's (closed loop). Open loop from a state is no
# re-seeding; one step or `horizon` steps ahead from logged states pack several windows
# into each episode, re-seeded at each window's start.
SIM_BATCH, SIM_STEPS = 16, 50


def _as_stepped(state):
    """`state` with the info keys `env.step` adds, so that a scan carries one structure."""
    return state.replace(info={"nan_reset": jnp.zeros((), jnp.float32), **state.info})


@functools.cache
def simulator(env):
    """jit(vmap): (states, seed_obs, reseed, actions, closed_loop) -> per step (obs,
    reward, is_success, nan_resets). Where `reseed[b, t]`, step t starts from
    `state_from_obs(seed_obs[b, t])` instead of where episode b had got to; episodes
    with `closed_loop[b]` take the task's scripted controller's actions."""
    controller = scripted.CONTROLLERS[env.config.scene]

    def episode(state, seed_obs, reseed, actions, closed_loop):
        def body(s, x):
            obs, fresh, action = x
            seeded = _as_stepped(env.state_from_obs(obs))
            s = jax.tree.map(lambda a, b: jnp.where(fresh, a, b), seeded, s)
            s = env.step(s, jnp.where(closed_loop, controller(s.obs), action))
            return s, (s.obs, s.reward, s.info["is_success"], s.metrics["nan_resets"])

        return jax.lax.scan(body, _as_stepped(state), (seed_obs, reseed, actions))[1]

    return jax.jit(jax.vmap(episode))


@functools.cache
def _start_states(env):
    """Any valid states of SIM_BATCH episodes (re-seeded before they matter)."""
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), SIM_BATCH))


def _simulate(
    env, states, seed_obs: dict, reseed: np.ndarray, actions: np.ndarray, closed_loop=False
):
    """`simulator(env)` over any number of episodes (rows), SIM_BATCH at a time; a short
    last batch is filled with copies of its first row. Returns numpy arrays."""
    n = reseed.shape[0]
    outs = []
    for lo in range(0, n, SIM_BATCH):
        rows = np.arange(lo, lo + SIM_BATCH)
        rows = np.where(rows < n, rows, lo)
        out = simulator(env)(
            jax.tree.map(lambda x, r=rows: x[r], states),
            {k: v[rows] for k, v in seed_obs.items()},
            reseed[rows],
            actions[rows],
            np.full(SIM_BATCH, closed_loop),
        )
        keep = min(SIM_BATCH, n - lo)
        outs.append(jax.tree.map(lambda x, k=keep: np.asarray(x)[:k], out))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)


def replay(env, states, actions: np.ndarray):
    """Open loop from batched `states` with `actions` [n, T <= SIM_STEPS, 4]: per step
    (obs, reward, is_success, nan_resets), each [n, T, ...]."""
    actions = np.asarray(actions, np.float32)
    n, t = actions.shape[:2]
    padded = np.zeros((n, SIM_STEPS, actions.shape[2]), np.float32)
    padded[:, :t] = actions
    out = _simulate(env, states, _no_seeds(states, n), np.zeros((n, SIM_STEPS), bool), padded)
    return jax.tree.map(lambda x: x[:, :t], out)


def scripted_rollout(env, states):
    """SIM_STEPS steps of the task's scripted controller from batched `states`: per step
    (obs, reward, is_success, nan_resets), each [n, SIM_STEPS, ...]."""
    n = jax.tree.leaves(states)[0].shape[0]
    actions = np.zeros((n, SIM_STEPS, env.action_size), np.float32)
    seeds, reseed = _no_seeds(states, n), np.zeros((n, SIM_STEPS), bool)
    return _simulate(env, states, seeds, reseed, actions, closed_loop=True)


def _no_seeds(states, n: int) -> dict[str, np.ndarray]:
    """Placeholder observations for episodes that are never re-seeded."""
    return jax.tree.map(lambda x: np.zeros((n, SIM_STEPS, *x.shape[1:]), np.float32), states.obs)


def open_loop(env, obs: dict[str, np.ndarray], actions: np.ndarray) -> dict[str, np.ndarray]:
    """From each of n logged observations `obs` [n, ...], the `horizon` actions
    `actions` [n, horizon, 4] replayed open loop: our observation dict after each step,
    [n, horizon, ...]. SIM_STEPS // horizon windows share an episode of the simulator."""
    actions = np.asarray(actions, np.float32)
    n, horizon = actions.shape[:2]
    if not 1 <= horizon <= SIM_STEPS:
        raise ValueError(f"horizon must be in [1, {SIM_STEPS}], got {horizon}")
    per_row = SIM_STEPS // horizon
    rows = -(-n // per_row)
    item = np.arange(rows * per_row).reshape(rows, per_row)
    item = np.where(item < n, item, 0)  # a short last row repeats the first window
    starts = horizon * np.arange(per_row)
    steps = (starts[:, None] + np.arange(horizon)).ravel()  # [per_row * horizon]
    seed_obs = {}
    for k, v in obs.items():
        full = np.zeros((rows, SIM_STEPS, *v.shape[1:]), np.float32)
        full[:, starts] = v[item]
        seed_obs[k] = full
    reseed = np.zeros((rows, SIM_STEPS), bool)
    reseed[:, starts] = True
    acts = np.zeros((rows, SIM_STEPS, actions.shape[2]), np.float32)
    acts[:, steps] = actions[item].reshape(rows, per_row * horizon, -1)
    states = jax.tree.map(lambda x: x[np.arange(rows) % SIM_BATCH], _start_states(env))
    out_obs = _simulate(env, states, seed_obs, reseed, acts)[0]
    # windows row by row are the items in order: the first n are ours
    return {
        k: v[:, steps].reshape(rows * per_row, horizon, *v.shape[2:])[:n]
        for k, v in out_obs.items()
    }


def _obs_at(episodes: dict, e: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
    return {k: episodes[k][e, t].astype(np.float32) for k in OBS_KEYS}


def _block_velocity(obs: np.ndarray, dt: float) -> np.ndarray:
    """World block velocity (m/s) from the observation (object_velp is relative to the
    gripper, per control step)."""
    return (obs[..., 14:17] + obs[..., 20:23]) / dt


def block_errors(env, episodes: dict, horizon: int = 5) -> dict[str, np.ndarray]:
    """Errors from every logged state (t <= T - horizon), replayed `horizon` steps.

    Returns per-start arrays: `pos_1` and `vel_1` (one step ahead, m and m/s), `pos_h`
    (after `horizon` steps, m), `moved_1`/`moved_h` (FetchX-v4's block moved over that
    span) and `block_step` (FetchX-v4's block displacement in one step, m)."""
    obs = episodes["observation"]
    n_ep, t_max = obs.shape[0], obs.shape[1] - 1
    e, t = (a.ravel() for a in np.meshgrid(np.arange(n_ep), np.arange(t_max - horizon + 1)))
    actions = np.stack([episodes["actions"][e, t + k] for k in range(horizon)], 1)
    ours = open_loop(env, _obs_at(episodes, e, t), actions)["observation"]
    real = np.stack([obs[e, t + 1 + k] for k in range(horizon)], 1)
    start = obs[e, t, 3:6]
    dt = env.config.ctrl_dt
    return {
        "pos_1": np.linalg.norm(ours[:, 0, 3:6] - real[:, 0, 3:6], axis=-1),
        "vel_1": np.linalg.norm(
            _block_velocity(ours[:, 0], dt) - _block_velocity(real[:, 0], dt), axis=-1
        ),
        "pos_h": np.linalg.norm(ours[:, -1, 3:6] - real[:, -1, 3:6], axis=-1),
        "moved_1": np.linalg.norm(real[:, 0, 3:6] - start, axis=-1) > MOVED,
        "moved_h": np.linalg.norm(real[:, -1, 3:6] - start, axis=-1) > MOVED,
        "block_step": np.linalg.norm(real[:, 0, 3:6] - start, axis=-1),
    }


def lift_windows(episodes: dict, rest_z: float) -> list[tuple[int, int]]:
    """(episode, start step) of every grasp-and-lift: the block leaves the table (rises
    LIFT_START above its resting height) and then rises at least LIFT_PEAK within
    LIFT_STEPS steps while both fingers stay closed on it from then on (no finger opens past
    HELD_FINGER; with action noise the fingers sometimes flick the block up instead).
    The replay starts LIFT_LEAD steps before it leaves the table."""
    o = episodes["observation"]
    z, fingers = o[:, :, 5], o[:, :, 9:11]
    windows = []
    for i in range(z.shape[0]):
        for t in range(LIFT_LEAD, z.shape[1] - LIFT_STEPS):
            onset = z[i, t] <= rest_z + LIFT_START < z[i, t + 1]
            t0 = t - LIFT_LEAD + 1
            span = slice(t0, t0 + LIFT_STEPS + 1)
            held = fingers[i, t + 1 : t0 + LIFT_STEPS + 1].max() < HELD_FINGER
            if onset and held and z[i, span].max() >= rest_z + LIFT_PEAK:
                windows.append((i, t0))
    return windows


def lift_height_errors(env, episodes: dict) -> dict[str, np.ndarray]:
    """Block height over each lift, ours vs FetchX-v4, replayed open loop for LIFT_STEPS
    steps. Returns `max_err` per lift (m), `rise` (FetchX-v4's height gain over the
    window, m), and the two tracks [n_lifts, LIFT_STEPS]."""
    windows = lift_windows(episodes, env.config.height_offset)
    if not windows:
        raise ValueError("no lifts in these episodes: need a grasping controller")
    e = np.array([w[0] for w in windows])
    t = np.array([w[1] for w in windows])
    actions = np.stack([episodes["actions"][e, t + k] for k in range(LIFT_STEPS)], 1)
    ours = open_loop(env, _obs_at(episodes, e, t), actions)["observation"][:, :, 5]
    real = np.stack([episodes["observation"][e, t + 1 + k, 5] for k in range(LIFT_STEPS)], 1)
    return {
        "max_err": np.abs(ours - real).max(axis=1),
        "rise": real.max(axis=1) - episodes["observation"][e, t, 5],
        "ours": ours,
        "theirs": real,
    }


def summary_mm(errors: dict[str, np.ndarray]) -> dict[str, float]:
    """Mean / p99 / max in mm of the one-step and horizon errors on moving steps."""
    p1, ph = errors["pos_1"][errors["moved_1"]], errors["pos_h"][errors["moved_h"]]
    v1 = errors["vel_1"][errors["moved_1"]]
    mm = lambda x: float(1e3 * x)  # noqa: E731
    return {
        "moving_steps": int(errors["moved_1"].sum()),
        "block_step_mean": mm(errors["block_step"][errors["moved_1"]].mean()),
        "one_step_mean": mm(p1.mean()),
        "one_step_p99": mm(np.quantile(p1, 0.99)),
        "one_step_max": mm(p1.max()),
        "one_step_vel_mean_mm_s": mm(v1.mean()),
        "one_step_vel_p99_mm_s": mm(np.quantile(v1, 0.99)),
        "open_loop_mean": mm(ph.mean()),
        "open_loop_p99": mm(np.quantile(ph, 0.99)),
    }


def jax_controller(controller) -> Callable[[dict], np.ndarray]:
    """A numpy-in, numpy-out version of one of `envs.scripted`'s controllers."""
    act = jax.jit(controller)
    return lambda obs: np.asarray(act({k: jnp.asarray(v, jnp.float32) for k, v in obs.items()}))
