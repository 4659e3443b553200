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
    cli.add_summary_options(p, thresholds=[0.5, 0.9])
    args = p.parse_args(argv)
    cli.check_plateaus(p, args.plateau)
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
    if args.only_seed and not args.collect_only and len(done) < len(runs):
        # A session's share of a cell: drawing the figure now would leave its unfinished
        # cells out, over the figure drawn when every cell had run.
        left = ", ".join(ex.run_name(r) for r in runs if r not in done)
        print(
            f"not plotted: {left} still has seeds to run; once every cell has run, "
            "--collect-only draws the figure"
        )
        return 2 if refused else 0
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
        print(ex.summary(ex.run_name(r), ex.read_log(d)["rows"], args.thresholds, args.plateau))
    return 2 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
