"""How exported Push / PickAndPlace policies fail: each failed episode of Gymnasium-
Robotics' own FetchX-v4 (native MuJoCo, the env the paper trained in) sorted into one
failure mode, and success by the block's initial distance from the goal and by the
goal's height (PickAndPlace's goals in the air); each miss's goal height and how high
the block went. What a test success rate alone does not say: whether the misses are
out of time, knocked off the table, never touched, or passed through the goal and left
it.

Episode i is reset with seed `seed + i`, as `benchmarks/transfer.py` and
`python -m sicm_jax.deploy` do, so the episodes are the same for every policy. With
`--sim mjx` the same episodes run in our MJX env instead (reset to FetchX-v4's goal and
block position, as transfer.py does) and its misses are sorted the same way: whether
the two simulators' misses are of one kind.

    python benchmarks/failure_modes.py results/v2/runs/push/ddpg_her_sicm/policy_seed{0,1,2,3,4} \
        [--episodes 200] [--sim gymnasium|mjx] [--out benchmarks/results/failure_modes.json]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import sys

import _policy_args
import numpy as np
import report
from _mjx_rollout import initial_conditions, rollouts

import envs
from envs.reference import make_gym
from sicm_jax.deploy import Policy

# The tasks' success distance (reference.md: 5 cm between block and goal).
THRESHOLD = 0.05
MOVED = 0.005  # a block displaced by more than this has been touched
FELL = 0.05  # ... and one this far below its resting height has left the table
MODES = ("fell", "untouched", "reached_then_left", "short", "far")
DISTANCE_BINS = (0.0, 0.1, 0.2, 0.3, 1.0)  # the block's initial xy distance to the goal (m)
# the goal's height above the block's resting place (m): on the table (Push; PickAndPlace
# half the time), then PickAndPlace's air goals, up to 0.45 m (reference.md)
HEIGHT_BINS = (-1.0, 0.01, 0.15, 0.3, 1.0)


def failure_mode(block: np.ndarray, goal: np.ndarray, threshold: float = THRESHOLD) -> str:
    """One failed episode's mode, from its block positions [steps + 1, 3] (the reset's
    first) and its goal [3]: off the table; never moved; within the threshold at some
    step but not at the end; ended within twice the threshold (out of time); or ended
    farther (pushed the wrong way)."""
    distance = np.linalg.norm(block - goal, axis=-1)
    if block[-1, 2] < block[0, 2] - FELL:
        return "fell"
    if np.max(np.linalg.norm(block[:, :2] - block[0, :2], axis=-1)) <= MOVED:
        return "untouched"
    if np.any(distance[1:] < threshold):
        return "reached_then_left"
    return "short" if distance[-1] < 2 * threshold else "far"


def binned(values: np.ndarray, success: np.ndarray, edges: tuple) -> list[dict]:
    """Success per bin [lo, hi) of `values`, for the bins that hold episodes."""
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (values >= lo) & (values < hi)
        if inside.any():
            bins.append(
                {
                    "from_m": lo,
                    "to_m": hi,
                    "episodes": int(inside.sum()),
                    "success": float(success[inside].mean()),
                }
            )
    return bins


def _pooled_table(rows: list[dict], key: str, title: str, label: str) -> list[str]:
    """The policies' bins of `key` pooled: episodes and success per bin."""
    pooled: dict[tuple, list] = {}
    for r in rows:
        for b in r[key]:
            pooled.setdefault((b["from_m"], b["to_m"]), []).append((b["episodes"], b["success"]))
    lines = ["", title, "", f"| {label} | episodes | success |", "|---|---:|---:|"]
    for (lo, hi), parts in sorted(pooled.items()):
        n = sum(k for k, _ in parts)
        s = sum(k * v for k, v in parts) / n
        lines.append(f"| {max(lo, 0.0):.2f}-{hi:.2f} | {n} | {s:.3f} |")
    return lines


def rollout(policy: Policy, env, seed: int) -> dict:
    """One closed-loop episode: success, the block's path, the goal."""
    obs, _ = env.reset(seed=seed)
    blocks = [obs["observation"][3:6].copy()]
    goal = obs["desired_goal"].copy()
    info = {}
    for _ in range(env.spec.max_episode_steps):
        action = policy(
            obs["observation"].astype(np.float32), obs["desired_goal"].astype(np.float32)
        )
        obs, _, _, _, info = env.step(action)
        blocks.append(obs["observation"][3:6].copy())
    return {"success": bool(info["is_success"]), "block": np.array(blocks), "goal": goal}


def mjx_episodes(policy: Policy, task: str, episodes: int, seed: int) -> list[dict]:
    """The episodes of `rollout`, in our MJX env from FetchX-v4's initial conditions."""
    first = initial_conditions(envs.gym_id(task), episodes, seed)
    got = rollouts(policy, task, first)
    return [
        {"success": bool(s), "block": obs[:, 3:6], "goal": goal}
        for s, obs, goal in zip(got["success"], got["observation"], got["desired_goal"])
    ]


def _sim_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sim",
        choices=("gymnasium", "mjx"),
        default="gymnasium",
        help="run the episodes in FetchX-v4 (default) or in our MJX env",
    )


def main(argv: list[str] | None = None) -> int:
    args = _policy_args.parse(
        __doc__, "benchmarks/results/failure_modes.json", 200, argv, _sim_option
    )
    policies = _policy_args.load_all(args.policies)
    if policies is None:
        return 2
    rows = []
    for path, policy in policies:
        task = envs.canonical_name(policy.env)
        if task == "reach":
            print(f"error: {path} is a Reach policy: there is no block to follow", file=sys.stderr)
            return 2
        if args.sim == "mjx":
            episodes = mjx_episodes(policy, task, args.episodes, args.seed)
        else:
            env = make_gym(envs.gym_id(task))
            episodes = [rollout(policy, env, args.seed + i) for i in range(args.episodes)]
            env.close()
        start = np.array([np.linalg.norm(e["block"][0, :2] - e["goal"][:2]) for e in episodes])
        height = np.array([e["goal"][2] - e["block"][0, 2] for e in episodes])
        success = np.array([e["success"] for e in episodes], np.float64)
        modes = {m: 0 for m in MODES}
        failed = []
        for i, e in enumerate(episodes):
            if not e["success"]:
                mode = failure_mode(e["block"], e["goal"])
                modes[mode] += 1
                failed.append(
                    {
                        "episode": args.seed + i,
                        "mode": mode,
                        "final_distance": float(np.linalg.norm(e["block"][-1] - e["goal"])),
                        "goal_height": float(height[i]),
                        "max_lift": float(np.max(e["block"][:, 2] - e["block"][0, 2])),
                    }
                )
        rows.append(
            {
                "policy": path,
                "env": envs.gym_id(task),
                "sim": args.sim,
                "episodes": args.episodes,
                "seed": args.seed,  # episode i is reset with seed + i
                "success": float(success.mean()),
                "modes": modes,
                "by_initial_distance": binned(start, success, DISTANCE_BINS),
                "by_goal_height": binned(height, success, HEIGHT_BINS),
                "failed": failed,
            }
        )
    lines = [
        f"| policy | env | sim | episodes | success | {' | '.join(MODES)} |",
        "|---|---|---|---:|---:|" + "---:|" * len(MODES),
    ]
    for r in rows:
        counts = " | ".join(str(r["modes"][m]) for m in MODES)
        lines.append(
            f"| {r['policy']} | {r['env']} | {r['sim']} | {r['episodes']} | "
            f"{r['success']:.3f} | {counts} |"
        )
    lines += _pooled_table(
        rows,
        "by_initial_distance",
        "success by the block's initial distance to the goal (all policies pooled)",
        "initial distance (m)",
    )
    lines += _pooled_table(
        rows,
        "by_goal_height",
        "success by the goal's height above the block's resting place (all policies pooled)",
        "goal height (m)",
    )
    report.save("failure_modes.py", argv, args.out, rows, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
