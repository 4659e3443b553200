"""Fit the gripper's stand-in dynamics (weld stiffness/damping, slide damping, gravity
compensation) so that open-loop action sequences move our MJX gripper as FetchX-v4's
arm moves its gripper. Prints the fitted values for envs/xmls/*.xml; run it again after
changing sim_dt or the solver settings.

    python benchmarks/fit_gripper.py [--iters 250]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import json
import time

import numpy as np

from envs import reference
from sicm_jax import cli

TASKS = ("reach", "push", "pick_and_place")
BODIES = (
    "robot0:gripper_base",
    "robot0:gripper_link",
    "robot0:r_gripper_finger_link",
    "robot0:l_gripper_finger_link",
)


def stock_episodes(task: str, seed: int) -> list[dict]:
    env = reference.make_stock(task)
    return [
        reference.rollout(env, 1000 * seed + i, pol)
        for i, pol in enumerate(reference.replay_policies(seed, 10))
    ]


def make_error_fn(task: str, episodes: list[dict]):
    """Mean/max grip-site error of open-loop replays, as a jitted function of the params."""
    import jax
    import jax.numpy as jnp

    env = envs.make(task)
    m = env.mj_model
    slide = int(m.jnt_dofadr[m.joint("robot0:grip_slide_x").id])
    bodies = jnp.array([m.body(b).id for b in BODIES])
    goals = jnp.asarray(np.stack([e["desired_goal"][0] for e in episodes]))
    obj = (
        jnp.asarray(np.stack([e["observation"][0, 3:5] for e in episodes]))
        if env.config.has_object
        else None
    )
    actions = jnp.asarray(np.stack([e["actions"] for e in episodes]))
    target = jnp.asarray(np.stack([e["observation"][:, :3] for e in episodes]))

    def errors(params):
        k, b, dx, dy, dz, gc = params
        mx = env.mjx_model
        mx = mx.replace(
            eq_solref=mx.eq_solref.at[0].set(jnp.stack([-k, -b])),
            dof_damping=mx.dof_damping.at[slide : slide + 3].set(
                jnp.maximum(jnp.stack([dx, dy, dz]), 0.0)
            ),
            body_gravcomp=mx.body_gravcomp.at[bodies].set(gc),
        )
        fitted = env.with_model(mx)

        def replay(goal, oxy, acts):
            s = fitted.reset_to(jax.random.PRNGKey(0), goal, oxy)

            def body(s, a):
                s = fitted.step(s, a)
                return s, s.obs["observation"][:3]

            _, grips = jax.lax.scan(body, s, acts)
            return jnp.concatenate([s.obs["observation"][None, :3], grips])

        grips = (
            jax.vmap(replay)(goals, obj, actions)
            if obj is not None
            else jax.vmap(lambda g, a: replay(g, None, a))(goals, actions)
        )
        err = jnp.linalg.norm(grips - target, axis=-1)
        return err.mean(), err.max()

    return jax.jit(errors)


def current_params() -> np.ndarray:
    m = envs.make("reach").mj_model
    slide = int(m.jnt_dofadr[m.joint("robot0:grip_slide_x").id])
    k, b = -m.eq_solref[0]
    damp = m.dof_damping[slide : slide + 3]
    return np.array([k, b, *damp, m.body_gravcomp[m.body(BODIES[0]).id]])


def main() -> None:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--iters", type=int, default=250)
    p.add_argument("--out", default="benchmarks/results/fit_gripper.json")
    args = p.parse_args()
    import jax.numpy as jnp  # only now: a bad flag costs no JAX start-up
    from scipy.optimize import minimize

    t0 = time.time()
    fns = {"train": [], "test": []}
    for task in TASKS:
        fns["train"].append(make_error_fn(task, stock_episodes(task, 1)))
        fns["test"].append(make_error_fn(task, stock_episodes(task, 2)))
    scale = np.array([1000, 100, 1, 1, 1, 0.1])

    def loss(z):
        return 1000 * float(
            np.mean([f(jnp.asarray(z * scale, jnp.float32))[0] for f in fns["train"]])
        )

    x0 = current_params()
    z0 = x0 / scale
    steps = np.array([0.2, 0.1, 0.5, 0.5, 0.5, 0.3])
    simplex = np.vstack([z0] + [z0 + np.eye(6)[i] * steps[i] for i in range(6)])
    res = minimize(
        loss, z0, method="Nelder-Mead", options=dict(maxiter=args.iters, initial_simplex=simplex)
    )
    x = res.x * scale
    report = {"names": ["weld_k", "weld_b", "damping_x", "damping_y", "damping_z", "gravcomp"]}
    for name, params in (("current", x0), ("fitted", x)):
        report[name] = {"params": [float(v) for v in params]}
        for task, f in zip(TASKS, fns["test"]):
            mean, mx = f(jnp.asarray(params, jnp.float32))
            report[name][task] = {"mean_mm": 1000 * float(mean), "max_mm": 1000 * float(mx)}
    report["seconds"] = time.time() - t0
    print(json.dumps(report, indent=2))
    print(
        f'XML: solref="{-x[0]:.0f} {-x[1]:.1f}"  slide damping {np.maximum(x[2:5], 0).round(2)}  gravcomp {x[5]:.3f}'
    )
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
