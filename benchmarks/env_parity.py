"""How closely our MJX Fetch envs follow Gymnasium-Robotics' FetchX-v4, in numbers:
grip-site error one step ahead from FetchX-v4's own states, open-loop drift over
50-step replays, scripted-controller success rates in both, and (Push, PickAndPlace)
the block: position and velocity error one step and 5 steps ahead from FetchX-v4's
states in contact-heavy episodes (scripted controller + N(0, 0.2) action noise), and
the block's height track over grasp-and-lifts (`envs/parity.py`). The tests assert
bounds on the same quantities; this script reports the values (README, envs/README).

    python benchmarks/env_parity.py [--episodes 100] [--contact-episodes 40]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import sys

import numpy as np
import report

from envs import reference
from sicm_jax import cli


def measure(task: str, n_replay: int, n_scripted: int, n_contact: int) -> dict:
    import jax  # here, not at the top: a bad flag costs no JAX start-up
    import jax.numpy as jnp

    from envs import parity, scripted

    env, stock = envs.make(task), reference.make_stock(task)
    episodes = [
        reference.rollout(stock, 500 + i, pol)
        for i, pol in enumerate(reference.replay_policies(5, n_replay))
    ]
    keys = ("observation", "achieved_goal", "desired_goal")
    obs = {k: np.concatenate([e[k][:-1] for e in episodes]).astype(np.float32) for k in keys}
    actions = np.concatenate([e["actions"] for e in episodes])
    nxt = np.concatenate([e["observation"][1:, :3] for e in episodes])
    one = jax.jit(jax.vmap(lambda o, a: env.step(env.state_from_obs(o), a).obs["observation"][:3]))(
        obs, actions
    )
    e1 = np.linalg.norm(np.asarray(one) - nxt, axis=-1)

    first = {k: jnp.asarray(np.stack([e[k][0] for e in episodes]).astype(np.float32)) for k in keys}

    def replay(o0, acts):
        def body(s, a):
            s = env.step(s, a)
            return s, s.obs["observation"][:3]

        s = env.state_from_obs(o0)
        _, grips = jax.lax.scan(body, s, acts)
        return jnp.concatenate([o0["observation"][None, :3], grips])

    grips = jax.jit(jax.vmap(replay))(
        first, jnp.asarray(np.stack([e["actions"] for e in episodes]))
    )
    e_open = np.linalg.norm(
        np.asarray(grips) - np.stack([e["observation"][:, :3] for e in episodes]), axis=-1
    )

    controller = scripted.CONTROLLERS[task]
    act = jax.jit(controller)
    to_j = lambda o: {k: jnp.asarray(v, jnp.float32) for k, v in o.items()}  # noqa: E731
    stock_success = [
        reference.rollout(stock, 2000 + i, lambda o, t: np.asarray(act(to_j(o))))["success"][-1]
        for i in range(n_scripted)
    ]

    def scripted_episode(key):
        def body(s, _):
            s = env.step(s, controller(s.obs))
            return s, s.info["is_success"]

        _, success = jax.lax.scan(body, env.reset(key), None, length=env.episode_length)
        return success[-1]

    ours = jax.jit(jax.vmap(scripted_episode))(jax.random.split(jax.random.PRNGKey(11), n_scripted))
    block = {}
    if env.config.has_object:
        contact = parity.noisy_scripted_episodes(task, parity.jax_controller(controller), n_contact)
        block = parity.summary_mm(parity.block_errors(env, contact))
        block["episodes"] = n_contact
        if task == "pick_and_place":
            lifts = parity.lift_height_errors(env, contact)
            block["lifts"] = len(lifts["max_err"])
            block["lift_height_max_err_mm"] = float(1e3 * lifts["max_err"].max())
            block["lift_rise_median_mm"] = float(1e3 * np.median(lifts["rise"]))
    return {
        "task": task,
        "sim": {
            "sim_dt": env.config.sim_dt,
            "substeps": env.config.n_substeps,
            "solver_iterations": env.config.solver_iterations,
        },
        "one_step_mm": {
            "mean": 1e3 * e1.mean(),
            "p99": 1e3 * np.quantile(e1, 0.99),
            "max": 1e3 * e1.max(),
        },
        "open_loop_mm": {
            "median_episode_mean": 1e3 * np.median(e_open.mean(1)),
            "worst_episode_mean": 1e3 * e_open.mean(1).max(),
            "max": 1e3 * e_open.max(),
        },
        "scripted_success": {
            "gymnasium": float(np.mean(stock_success)),
            "mjx": float(np.mean(ours)),
            "episodes": n_scripted,
        },
        "block": block,
    }


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--tasks", nargs="+", default=list(envs.NAMES))
    p.add_argument("--replays", type=int, default=16)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--contact-episodes", type=int, default=40)
    p.add_argument("--out", default="benchmarks/results/env_parity.json")
    args = p.parse_args(argv)
    rows = [measure(t, args.replays, args.episodes, args.contact_episodes) for t in args.tasks]
    lines = [
        "| task | one step: mean / p99 / max (mm) | open loop 50 steps: median episode mean / worst episode mean / max (mm) | scripted success: FetchX-v4 / ours |",
        "|---|---:|---:|---:|",
    ]
    for r in rows:
        o, ol, s = r["one_step_mm"], r["open_loop_mm"], r["scripted_success"]
        lines.append(
            f"| {r['task']} | {o['mean']:.1f} / {o['p99']:.1f} / {o['max']:.1f} | "
            f"{ol['median_episode_mean']:.1f} / {ol['worst_episode_mean']:.1f} / {ol['max']:.1f} | "
            f"{s['gymnasium']:.2f} / {s['mjx']:.2f} ({s['episodes']} episodes each) |"
        )
    lines += [
        "",
        "| task | block moving steps (episodes) | one step: mean / p99 / max (mm) | one step velocity: mean / p99 (mm/s) | 5 steps open loop: mean / p99 (mm) | lifts: n, max height error (mm) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        b = r["block"]
        if not b:
            continue
        lift = f"{b['lifts']}, {b['lift_height_max_err_mm']:.1f}" if "lifts" in b else "-"
        lines.append(
            f"| {r['task']} | {b['moving_steps']} ({b['episodes']}) | {b['one_step_mean']:.2f} / "
            f"{b['one_step_p99']:.1f} / {b['one_step_max']:.1f} | {b['one_step_vel_mean_mm_s']:.0f} / "
            f"{b['one_step_vel_p99_mm_s']:.0f} | {b['open_loop_mean']:.1f} / {b['open_loop_p99']:.1f} | {lift} |"
        )
    report.save("env_parity.py", argv, args.out, rows, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
