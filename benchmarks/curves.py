"""Fig. 3 / Fig. 4 style learning curves (mean test success vs training episodes, one
std over seeds shaded): runs the experiment's grid resumably (or only collects it),
then draws one PNG per experiment with sicm_jax.plot. The figures' experiments
(fig3_*, fig4) share Table I's caps, test resolution and stop rule
(experiments/README.md), so a run that Table I and a figure both hold is one run.

    python benchmarks/curves.py fig3_reach                  # the experiment's caps
    python benchmarks/curves.py fig3_push --epochs 10 --seeds 3 --methods ddpg_her ddpg_her_sicm
    python benchmarks/curves.py fig3_reach --collect-only
    python benchmarks/curves.py clip_push                  # runs with a "name" are labelled by it
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import os
import sys

import numpy as np

from sicm_jax import cli
from sicm_jax import experiments as ex
from sicm_jax.plot import plot


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "experiment",
        help="fig3_reach, fig3_push, fig3_pick_and_place, fig4, clip_push (experiments/*.json)",
    )
    p.add_argument("--methods", nargs="+", default=None, help="subset of the experiment's methods")
    p.add_argument("--epochs", type=int, default=None, help="cap epochs per run (partial)")
    p.add_argument("--seeds", type=int, default=None, help="cap seeds per run (partial)")
    p.add_argument("--root", default="results")
    p.add_argument(
        "--patience",
        type=int,
        default=2,
        help="an experiment with thresholds (fig3_*, fig4): stop a run once its threshold "
        "held this many consecutive test rounds, as benchmarks/table1.py does",
    )
    cli.add_by_seed_option(p)
    p.add_argument(
        "--no-stop", action="store_true", help="run every planned epoch, even past the threshold"
    )
    p.add_argument("--collect-only", action="store_true")
    p.add_argument("--out", default=None, help="the PNG (default ROOT/EXPERIMENT.png)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument(
        "--thresholds",
        type=float,
        nargs="*",
        default=[0.5, 0.9],
        help="print each run's first test round at these success levels (default 0.5 0.9)",
    )
    p.add_argument(
        "--plateau",
        type=int,
        nargs=2,
        action="append",
        default=[],
        metavar=("FROM", "TO"),
        help="print each run's mean test success over its test rounds between FROM and TO "
        "training episodes (repeatable)",
    )
    args = p.parse_args(argv)
    for first, last in args.plateau:
        if not 0 <= first <= last:
            p.error(f"--plateau {first} {last}: needs 0 <= FROM <= TO")
    experiment = ex.load_experiment(args.experiment)
    budget = ex.Budget(epochs=args.epochs, seeds=args.seeds)
    runs = [
        budget.apply(r)
        for r in experiment["runs"]
        if args.methods is None or r["method"] in args.methods
    ]
    cli.check_only_seeds(p, args.only_seed, [ex.run_config(r).seeds for r in runs])
    refused = 0
    if not args.collect_only:
        # JAX and MuJoCo load here, once the arguments are known to be good
        from sicm_jax.runner import run_cell

        try:
            for r in runs:
                stop = {} if args.no_stop else ex.stop_options(experiment, r, args.patience)
                refused += not run_cell(
                    r, stop, args.root, args.quiet, args.by_seed, args.only_seed
                )
        except cli.RunInterrupted as e:  # saved at a chunk boundary: the same command resumes
            command = ["python", "benchmarks/curves.py", *(sys.argv[1:] if argv is None else argv)]
            return cli.report_interrupt(e, command)
    done = [r for r in runs if ex.read_log(ex.run_dir(args.root, r)) is not None]
    dirs = [ex.run_dir(args.root, r) for r in done]
    labels = [r.get("name") for r in done]
    if not dirs:
        print("error: no finished run to plot", file=sys.stderr)
        return 2
    partial = any(ex.is_partial(r) for r in runs)
    env = runs[0]["env"]
    title = f"{experiment['name']}: MJX Fetch {env}" + ("\n(PARTIAL budget)" if partial else "")
    png = args.out or os.path.join(args.root, f"{experiment['name']}.png")
    out = plot(dirs, png, title, labels)
    print(f"wrote {out}")
    for r, d in zip(done, dirs):
        rows = ex.read_log(d)["rows"]
        final = rows[-1]["test_success"]
        print(
            f"{ex.run_name(r)}: {rows[-1]['episodes']:,} episodes, final test success "
            f"{np.mean(final):.3f} +- {np.std(final):.3f} over {len(final)} seeds "
            f"({' / '.join(f'{100 * s:.0f}' for s in final)}%)"
        )
        for threshold in args.thresholds:
            print(f"  {crossings_line(rows, threshold)}")
        for first, last in args.plateau:
            print(f"  {plateau_line(rows, first, last)}")
    return 2 if refused else 0


def crossings_line(rows: list[dict], threshold: float) -> str:
    """The first test round (training episodes before it) at which each seed, and the
    mean over seeds, reached `threshold`; "never" within the logged rounds."""
    name = lambda e: "never" if e is None else f"{int(e):,}"  # noqa: E731
    seeds = " / ".join(name(e) for e in ex.seed_crossings(rows, threshold))
    mean = name(ex.episodes_to_threshold(rows, threshold))
    return f">= {100 * threshold:g}%: per seed {seeds}; mean over seeds {mean}"


def plateau_line(rows: list[dict], first: int, last: int) -> str:
    """Mean test success over the test rounds between `first` and `last` episodes."""
    level = ex.plateau(rows, first, last)
    if level is None:
        return f"{first:,}-{last:,} episodes: no test round"
    seeds = " / ".join(f"{100 * s:.1f}" for s in level["per_seed"])
    rounds = f"{level['rounds']} test round" + ("s" if level["rounds"] > 1 else "")
    return (
        f"{first:,}-{last:,} episodes: mean test success {100 * level['mean']:.1f}% "
        f"+- {100 * level['std_over_seeds']:.1f} over seeds ({seeds}%), "
        f"{rounds} at {level['from_episodes']:,}-{level['to_episodes']:,}"
    )


if __name__ == "__main__":
    sys.exit(main())
