"""Run Gymnasium-Robotics' own FetchX-v4 envs: the reference our MJX envs are checked
and fitted against. Gymnasium is imported only when these functions are called."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

GYM_IDS = {
    "reach": "FetchReach-v4",
    "push": "FetchPush-v4",
    "pick_and_place": "FetchPickAndPlace-v4",
}


def make_gym(env_id: str, **kwargs):
    """gym.make with Gymnasium-Robotics registered. Its import prints a notice about the
    Adroit envs (irrelevant to Fetch) on stderr; that one line is kept out of our output."""
    import contextlib
    import io

    import gymnasium as gym

    warnings.filterwarnings("ignore", module="gymnasium")
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics
    gym.register_envs(gymnasium_robotics)
    return gym.make(env_id, **kwargs)


def make_stock(task: str):
    """gym.make of the FetchX-v4 id for one of our task names."""
    return make_gym(GYM_IDS[task])


def rollout(
    env, seed: int, policy: Callable[[dict, int], np.ndarray], steps: int = 50
) -> dict[str, np.ndarray]:
    """One episode; returns stacked observations (steps+1), actions, rewards, successes."""
    obs, _ = env.reset(seed=seed)
    out = {k: [v.copy()] for k, v in obs.items()}
    actions, rewards, success = [], [], []
    for t in range(steps):
        a = np.asarray(policy(obs, t), np.float32)
        obs, r, _, _, info = env.step(a)
        for k, v in obs.items():
            out[k].append(v.copy())
        actions.append(a)
        rewards.append(r)
        success.append(info["is_success"])
    res = {k: np.array(v) for k, v in out.items()}
    res.update(actions=np.array(actions), rewards=np.array(rewards), success=np.array(success))
    return res


def replay_policies(seed: int, n: int) -> list[Callable[[dict, int], np.ndarray]]:
    """Open-loop-replayable test motions: n/2 random walks (uniform actions x 0.5) and
    n/2 noisy reaching towards targets in the goal region, with finger commands."""
    rng = np.random.default_rng(seed)
    specs = [rng.uniform(-1, 1, (50, 4)) * 0.5 for _ in range(n // 2)]
    for _ in range(n - n // 2):
        specs.append(
            (rng.uniform([1.2, 0.6, 0.45], [1.48, 0.9, 0.75], (5, 3)), rng.normal(0, 0.2, (50, 4)))
        )

    def policy(spec):
        def act(obs, t):
            if isinstance(spec, tuple):
                targets, noise = spec
                a = np.r_[np.clip((targets[t // 10] - obs["observation"][:3]) * 10, -1, 1), 0.5]
                return np.clip(a + noise[t], -1, 1)
            return spec[t]

        return act

    return [policy(s) for s in specs]


def place_object(env, xy) -> None:
    """Move a FetchX-v4 env's block to (x, y) at its current height (after `reset`)."""
    import mujoco

    m, d = env.unwrapped.model, env.unwrapped.data
    adr = m.jnt_qposadr[m.joint("object0:joint").id]
    d.qpos[adr : adr + 2] = xy
    mujoco.mj_forward(m, d)
