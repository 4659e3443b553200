"""The finger-block contact impedance of Push, chosen by measurement: for each candidate
`solimp` (dmin, dmax) of the two finger-block pairs, the block's error one step and 5
steps ahead from FetchPush-v4's own states (`envs/parity.py`: scripted controller +
N(0, 0.2) action noise, steps where its block moved), on several disjoint sets of
episodes, so a choice that only fits one set's few worst steps shows as such.

The stock parameters mixed on the pair give dmin/dmax 0.945 / 0.97; `envs/xmls/push.xml`
uses 0.85 / 0.9: the lowest one-step p99, averaged over the sets and on its worst set,
with a mean within 0.005 mm of the lowest.

    python benchmarks/fit_contact.py [--sets 3] [--episodes 40]
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import sys
from typing import TYPE_CHECKING

import numpy as np
import report

from sicm_jax import cli

if TYPE_CHECKING:
    import mujoco

STOCK = (0.945, 0.97)
CANDIDATES = (STOCK, (0.9, 0.95), (0.85, 0.9), (0.8, 0.85))


def finger_block_pairs(model: mujoco.MjModel) -> list[int]:
    import mujoco

    def name(g: int) -> str:
        return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""

    pairs = []
    for i in range(model.npair):
        names = (name(model.pair_geom1[i]), name(model.pair_geom2[i]))
        if "object0" in names and any("finger_link" in n for n in names):
            pairs.append(i)
    return pairs


def with_finger_block_impedance(env, dmin: float, dmax: float):
    """The same env with solimp dmin/dmax on its finger-block pairs (width, midpoint and
    power unchanged)."""
    import jax.numpy as jnp

    pairs = finger_block_pairs(env.mj_model)
    if len(pairs) != 2:
        raise ValueError(f"expected the 2 finger-block pairs, found {len(pairs)}")
    solimp = np.array(env.mj_model.pair_solimp)
    solimp[pairs, :2] = (dmin, dmax)
    return env.with_model(env.mjx_model.replace(pair_solimp=jnp.asarray(solimp)))


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", default="push", choices=["push"])
    p.add_argument("--sets", type=int, default=3, help="disjoint episode sets (seeds 0..)")
    p.add_argument("--episodes", type=int, default=40, help="episodes per set")
    p.add_argument("--out", default="benchmarks/results/fit_contact_push.json")
    args = p.parse_args(argv)
    from envs import parity, scripted  # only now: a bad flag costs no JAX start-up

    base = envs.make(args.task)
    now = tuple(
        float(x) for x in base.mj_model.pair_solimp[finger_block_pairs(base.mj_model)[0], :2]
    )
    controller = parity.jax_controller(scripted.CONTROLLERS[args.task])
    sets = [
        parity.noisy_scripted_episodes(args.task, controller, args.episodes, seed=s)
        for s in range(args.sets)
    ]
    rows = []
    for dmin, dmax in CANDIDATES:
        env = with_finger_block_impedance(base, dmin, dmax)
        for s, episodes in enumerate(sets):
            summary = parity.summary_mm(parity.block_errors(env, episodes, horizon=5))
            rows.append(
                {"dmin": dmin, "dmax": dmax, "set": s, "episodes": args.episodes, **summary}
            )
            print(
                f"solimp {dmin} {dmax}, set {s}: one step {summary['one_step_mean']:.2f} / "
                f"{summary['one_step_p99']:.2f} mm",
                flush=True,
            )
    lines = [
        f"finger-block solimp dmin/dmax in envs/xmls/{base.config.scene}.xml: {now[0]} / {now[1]}"
        f" (stock mixed: {STOCK[0]} / {STOCK[1]})",
        "",
        "| solimp dmin / dmax | set | block moving steps | one step: mean / p99 / max (mm) | 5 steps open loop: mean / p99 (mm) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['dmin']} / {r['dmax']} | {r['set']} | {r['moving_steps']} | "
            f"{r['one_step_mean']:.2f} / {r['one_step_p99']:.2f} / {r['one_step_max']:.1f} | "
            f"{r['open_loop_mean']:.2f} / {r['open_loop_p99']:.1f} |"
        )
    for dmin, dmax in CANDIDATES:
        mine = [r for r in rows if (r["dmin"], r["dmax"]) == (dmin, dmax)]
        lines.append(
            f"{dmin} / {dmax}: mean over sets {np.mean([r['one_step_mean'] for r in mine]):.3f} mm, "
            f"p99 {np.mean([r['one_step_p99'] for r in mine]):.2f} mm (worst set "
            f"{max(r['one_step_p99'] for r in mine):.2f})"
        )
    report.save("fit_contact.py", argv, args.out, rows, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
