"""Sim-to-sim transfer: exported policies in our MJX env and in Gymnasium-Robotics'
FetchX-v4 (native MuJoCo), on the same initial conditions.

For each episode i, FetchX-v4 is reset with seed `seed + i`; our env is reset to that
episode's goal and object position (`reset_to`), so the two success rates are paired.
The policy runs through `sicm_jax.deploy.Policy` (numpy) in both. Prints a table and
writes JSON, with each episode that succeeds in one env only: its index, its final
distance from the goal in both envs and, for the block tasks, the goal's height and
the block's initial distance from the goal. The paired counts alone do not say whether
the envs disagree on close calls either side of the 5 cm threshold or far apart.
`failure_modes.py --sim mjx` sorts our env's misses as it sorts FetchX-v4's.

    python benchmarks/transfer.py results/runs/push/ddpg_her_sicm/policy_seed0 [...] \
        [--episodes 100] [--out benchmarks/results/transfer.json]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import sys

import _policy_args
import numpy as np
import report
from _mjx_rollout import initial_conditions, rollouts

from sicm_jax.deploy import run_gymnasium


def paired(
    ours: np.ndarray,
    theirs: np.ndarray,
    first: list[dict],
    seed: int,
    has_block: bool,
    final_distances: tuple[np.ndarray, np.ndarray],
) -> dict:
    """The paired counts of one policy's episodes (success [episodes] in our env and in
    FetchX-v4, from the same initial observations `first`, episode i reset with seed
    `seed + i`), and the episodes on which the two envs disagree: each with its final
    distance from the goal in both envs (`final_distances`: ours, theirs), so a reader
    sees whether the two ended either side of the 5 cm threshold or far apart; for the
    block tasks also the goal's height above the block's resting place (0: a goal on
    the table) and the block's initial distance from the goal."""
    ours, theirs = np.asarray(ours, bool), np.asarray(theirs, bool)
    disagree = []
    for i in np.flatnonzero(ours != theirs):
        goal = np.asarray(first[i]["desired_goal"], np.float64)
        row = {
            "episode": int(i),
            "seed": seed + int(i),
            "succeeds_in": "mjx" if ours[i] else "gymnasium",
            "goal": [float(x) for x in goal],
            "final_distance_mjx": float(final_distances[0][i]),
            "final_distance_gymnasium": float(final_distances[1][i]),
        }
        if has_block:
            block = np.asarray(first[i]["observation"][3:6], np.float64)
            row["goal_height"] = float(goal[2] - block[2])
            row["initial_distance"] = float(np.linalg.norm(goal[:2] - block[:2]))
        disagree.append(row)
    return {
        "both": int(np.sum(ours & theirs)),
        "mjx_only": int(np.sum(ours & ~theirs)),
        "gymnasium_only": int(np.sum(~ours & theirs)),
        "neither": int(np.sum(~ours & ~theirs)),
        "disagreements": disagree,
    }


def main(argv: list[str] | None = None) -> int:
    args = _policy_args.parse(__doc__, "benchmarks/results/transfer.json", 100, argv)
    policies = _policy_args.load_all(args.policies)
    if policies is None:
        return 2
    rows = []
    for path, policy in policies:
        task = envs.canonical_name(policy.env)
        env_id = envs.gym_id(task)
        first = initial_conditions(env_id, args.episodes, args.seed)
        mjx = rollouts(policy, task, first)
        ours = mjx["success"]
        our_distances = np.linalg.norm(mjx["achieved_goal"][:, -1] - mjx["desired_goal"], axis=-1)
        stock = run_gymnasium(policy, env_id, args.episodes, args.seed)
        theirs = np.array(stock["successes"])
        distances = (our_distances, np.array(stock["final_distances"]))
        rows.append(
            {
                "policy": path,
                "env": env_id,
                "episodes": args.episodes,
                "mjx_success": float(ours.mean()),
                "gymnasium_success": float(theirs.mean()),
                "gap_points": float(100 * (ours.mean() - theirs.mean())),
                **paired(ours, theirs, first, args.seed, task != "reach", distances),
            }
        )
    lines = [
        "| policy | env | episodes | MJX success | FetchX-v4 success | gap (points) | paired: both / MJX only / FetchX-v4 only |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['env']} | {r['episodes']} | {r['mjx_success']:.2f} | "
            f"{r['gymnasium_success']:.2f} | {r['gap_points']:+.0f} | "
            f"{r['both']} / {r['mjx_only']} / {r['gymnasium_only']} |"
        )
    for r in rows:
        for d in r["disagreements"]:
            where = "MJX" if d["succeeds_in"] == "mjx" else "FetchX-v4"
            block = (
                f"; goal {round(100 * d['goal_height'])} cm above the block's rest, "
                f"block {round(100 * d['initial_distance'])} cm from it"
                if "goal_height" in d
                else ""
            )
            lines.append(
                f"- {r['policy']} episode {d['episode']} (seed {d['seed']}): succeeds in "
                f"{where} only{block}; ends {100 * d['final_distance_mjx']:.1f} cm from the "
                f"goal in MJX, {100 * d['final_distance_gymnasium']:.1f} cm in FetchX-v4"
            )
    report.save("transfer.py", argv, args.out, rows, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
