"""Learning curves like the paper's Fig. 3: mean test success vs training episodes,
one standard deviation over seeds shaded, one line per method.

    python -m sicm_jax.plot RUN_DIR [RUN_DIR ...] [--out curves.png] [--title T]
        [--thresholds 0.5 0.9 ...] [--plateau FROM TO]

Runs of the same method and env (several out_dirs of single seeds, or one vmapped
multi-seed run) are pooled per method (or per label, where labels are given). Every
test round is a point (several per epoch with test_every < n_cycles).
"""

from __future__ import annotations

import json
import os
import sys
from collections import defaultdict

import numpy as np

from sicm_jax import cli
from sicm_jax.config import METHODS
from sicm_jax.experiments import read_log, summary, test_rounds


def label(method: str) -> str:
    """ddpg_her_per_sicm -> DDPG+HER+PER+S-ICM (any learner)."""
    words = {"her": "HER", "per": "PER", "sicm": "S-ICM"}
    first, *rest = method.split("_")
    return "+".join([first.upper()] + [words.get(w, w) for w in rest])


LABELS = {m: label(m) for m in METHODS}


def load_run(run_dir: str) -> dict:
    """config + per-seed test success curves [seeds, test rounds] and episode counts."""
    cfg_path, met_path = (
        os.path.join(run_dir, "config.json"),
        os.path.join(run_dir, "metrics.jsonl"),
    )
    if not (os.path.exists(cfg_path) and os.path.exists(met_path)):
        raise FileNotFoundError(
            f"{run_dir} is not a run directory (needs config.json and metrics.jsonl)"
        )
    with open(cfg_path) as f:
        config = json.load(f)
    with open(met_path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    if not rows:
        raise ValueError(f"{run_dir} has no finished epoch yet")
    episodes, success = test_rounds(rows)
    return {"config": config, "episodes": episodes, "success": success.T}  # [seeds, rounds]


def group_by_method(
    runs: list[dict], labels: list[str | None] | None = None
) -> dict[tuple[str, str], dict]:
    """Pool seeds of runs with the same env and method, or label where one is given
    (truncated to common test rounds)."""
    groups: dict[tuple[str, str], list] = defaultdict(list)
    labels = labels or [None] * len(runs)
    for r, label in zip(runs, labels):
        groups[(r["config"]["env"], label or r["config"]["method"])].append(r)
    out = {}
    for key, rs in groups.items():
        n = min(len(r["episodes"]) for r in rs)
        out[key] = {
            "episodes": rs[0]["episodes"][:n],
            "success": np.concatenate([r["success"][:, :n] for r in rs]),
        }
    return out


def plot(
    run_dirs: list[str],
    out: str,
    title: str | None = None,
    labels: list[str | None] | None = None,
) -> str:
    runs = [load_run(d) for d in run_dirs]  # a bad directory fails before matplotlib loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = group_by_method(runs, labels)
    order = lambda m: list(LABELS).index(m) if m in LABELS else len(LABELS)  # noqa: E731
    envs_in = sorted({env for env, _ in groups})
    fig, axes = plt.subplots(1, len(envs_in), figsize=(5.2 * len(envs_in), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs_in):
        for (e, method), g in sorted(groups.items(), key=lambda kv: (order(kv[0][1]), kv[0][1])):
            if e != env:
                continue
            mean, std = g["success"].mean(0), g["success"].std(0)
            label = f"{LABELS.get(method, method)} ({g['success'].shape[0]} seeds)"
            (line,) = ax.plot(g["episodes"], mean, label=label)
            ax.fill_between(
                g["episodes"], mean - std, mean + std, color=line.get_color(), alpha=0.2
            )
        ax.set_title(title or f"MJX Fetch {env}")
        ax.set_xlabel("training episodes")
        ax.set_ylabel("mean test success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(prog="python -m sicm_jax.plot", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--out", default="curves.png")
    p.add_argument("--title", default=None)
    cli.add_summary_options(p, thresholds=[])
    args = p.parse_args(argv)
    cli.check_plateaus(p, args.plateau)
    try:
        path = plot(args.run_dirs, args.out, args.title)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    if args.thresholds or args.plateau:
        for d in args.run_dirs:
            print(summary(d, read_log(d)["rows"], args.thresholds, args.plateau))
    return 0


if __name__ == "__main__":
    sys.exit(main())
