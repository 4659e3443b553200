"""Reproduce the paper's Table I: training episodes each method needs to reach a test
success rate (Reach 100%, Push 100%, PickAndPlace 97.5%; mean over seeds).

Runs (or collects, if already finished) the grid of experiments/table1.json, one
multi-seed program per env and method (or, with --by-seed, one per seed), resumably: re-running picks up every
run where it stopped. A run stops once its mean-over-seeds test success has held the
threshold for --patience (2) consecutive test rounds, or at its epochs (the paper's,
or --epochs). Then writes a markdown table with the paper's numbers beside ours (the
crossing of the mean-over-seeds curve, and the median and range of the seeds' own
crossings), the ratios S-ICM/HER and PER/HER, and the compute time per method.

    python benchmarks/table1.py                                  # the full paper grid
    python benchmarks/table1.py --envs reach --epochs 10         # partial: labelled so
    python benchmarks/table1.py --collect-only                   # just rebuild the table
    python benchmarks/table1.py --envs pick_and_place --seeds 3 --by-seed   # a seed at a time
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import envs  # noqa: F401  (XLA flags and log level: before JAX loads)

# isort: split

import argparse
import json
import os
import platform
import sys
import time

from sicm_jax import cli
from sicm_jax import experiments as ex

METHODS = ("ddpg_her", "ddpg_her_per", "ddpg_her_sicm")
NAMES = {"ddpg_her": "DDPG+HER", "ddpg_her_per": "DDPG+HER+PER", "ddpg_her_sicm": "DDPG+HER+S-ICM"}
ENV_NAMES = {"reach": "Reach", "push": "Push", "pick_and_place": "Pick&Place"}
# Success levels below the paper's thresholds, read from the same logs: where no method
# reaches a threshold within its cap (Push's 100%), these still say which learns sooner.
LEVELS = (0.5, 0.9, 0.95)


def _fmt(n):
    return f"{n:,}" if n is not None else "not reached"


def seed_summary(crossings: list[int | None]) -> dict:
    """Median and range of the seeds' own crossings; a seed that never crossed counts
    as later than every crossing (so the median is None if half or more never did)."""
    reached = sorted(c for c in crossings if c is not None)
    n = len(crossings)
    ranked = reached + [None] * (n - len(reached))
    if n == 0:
        median = None
    elif n % 2:
        median = ranked[n // 2]
    else:
        lo, hi = ranked[n // 2 - 1], ranked[n // 2]
        median = None if lo is None or hi is None else (lo + hi) / 2
    return {
        "seeds_reached": len(reached),
        "seeds": n,
        "median": median,
        "min": reached[0] if reached else None,
        "max": reached[-1] if reached else None,
    }


def _seed_cell(s: dict) -> str:
    if not s["seeds_reached"]:
        return f"0/{s['seeds']} seeds"
    med = f"{s['median']:,.0f}" if s["median"] is not None else "not reached"
    return f"{med} ({s['min']:,}-{s['max']:,}), {s['seeds_reached']}/{s['seeds']} seeds"


def has_runs(root: str, experiment: dict, env: str) -> bool:
    """Whether any of the experiment's runs on `env` has a log under root."""
    return any(
        ex.read_log(ex.run_dir(root, r)) is not None for r in experiment["runs"] if r["env"] == env
    )


def build_table(
    root: str,
    experiment: dict,
    budget: ex.Budget,
    envs_: list[str],
    budgeted: list[str] | None = None,
) -> tuple[str, dict]:
    """The markdown table and its data for `envs_`; the budget (a partial grid's caps)
    applies to the `budgeted` envs (default: all of them), the others as planned."""
    thresholds = experiment["thresholds"]
    budgeted = envs_ if budgeted is None else budgeted
    data: dict = {}
    for r in experiment["runs"]:
        if r["env"] not in envs_:
            continue
        if r["env"] in budgeted:
            r = budget.apply(r)
        log = ex.read_log(ex.run_dir(root, r))
        entry = {"planned": r, "partial": ex.is_partial(r)}
        if log is None and ex.is_sharded(root, r):  # by seed, some seeds still to run
            entry["seeds_done"] = ex.seeds_done(root, r)
        if log is not None:
            rows = log["rows"]
            cfg = log["config"]
            seeds = ex.seed_crossings(rows, thresholds[r["env"]])
            rounds, _ = ex.test_rounds(rows)
            entry.update(
                epochs_done=len(rows),
                epochs_planned=cfg["epochs"],
                stopped=rows[-1].get("stopped"),
                seeds=cfg["seeds"],
                episodes_done=rows[-1]["episodes"],
                test_resolution_episodes=int(rounds[0]),  # training episodes per test round
                final_success=rows[-1]["test_success_mean"],
                episodes_to_threshold=ex.episodes_to_threshold(rows, thresholds[r["env"]]),
                episodes_to_threshold_interpolated=ex.episodes_to_threshold(
                    rows, thresholds[r["env"]], interpolate=True
                ),
                seed_crossings=seeds,
                seed_crossing_summary=seed_summary(seeds),
                levels={
                    f"{level:g}": {
                        "episodes": ex.episodes_to_threshold(rows, level),
                        "seed_crossing_summary": seed_summary(ex.seed_crossings(rows, level)),
                    }
                    for level in LEVELS
                },
                **ex.compute_seconds(rows),
            )
        data.setdefault(r["env"], {})[r["method"]] = entry

    lines = [
        "| method | "
        + " | ".join(
            f"{ENV_NAMES[e]} ({thresholds[e]:.1%}) paper | ours | ours, per seed" for e in data
        )
        + " |",
        "|---|" + "---:|---:|---:|" * len(data),
    ]
    for m in METHODS:
        cells = []
        for e in data:
            d = data[e].get(m, {})
            ours, per_seed = "not run", ""
            if "seeds_done" in d:
                ours = f"running by seed, {d['seeds_done']} of {d['planned']['seeds']} done"
            if "epochs_done" in d and d["episodes_to_threshold"] is not None:
                ours = f"{d['episodes_to_threshold']:,} ({d['episodes_to_threshold_interpolated']:,.0f})"
            if "epochs_done" in d and d["episodes_to_threshold"] is None:
                ours = f"not reached in {d['episodes_done']:,} (final {d['final_success']:.1%})"
            if "epochs_done" in d:
                per_seed = _seed_cell(d["seed_crossing_summary"])
            cells += [_fmt(ex.PAPER_TABLE1[e][m]), ours, per_seed]
        lines.append(f"| {NAMES[m]} | " + " | ".join(cells) + " |")

    def ratio(e, a, b, paper):
        if paper:
            return ex.PAPER_TABLE1[e][a] / ex.PAPER_TABLE1[e][b]
        x, y = (
            data[e].get(a, {}).get("episodes_to_threshold"),
            data[e].get(b, {}).get("episodes_to_threshold"),
        )
        return x / y if x and y else None

    r_fmt = lambda v: f"{v:.2f}" if v is not None else "n/a"  # noqa: E731
    ratios = [
        "",
        "| ratio of episodes | " + " | ".join("paper | ours" for _ in data) + " |",
        "|---|" + "---:|---:|" * len(data),
    ]
    for a, b in (("ddpg_her_sicm", "ddpg_her"), ("ddpg_her_per", "ddpg_her")):
        ratios.append(
            f"| {NAMES[a]} / {NAMES[b]} | "
            + " | ".join(
                f"{r_fmt(ratio(e, a, b, True))} | {r_fmt(ratio(e, a, b, False))}" for e in data
            )
            + " |"
        )
    lines += ratios
    timing = [
        "",
        "| compute per epoch (s, all seeds, fastest epoch) | "
        + " | ".join(ENV_NAMES[e] for e in data)
        + " |",
        "|---|" + "---:|" * len(data),
    ]
    for m in METHODS:
        timing.append(
            f"| {NAMES[m]} | "
            + " | ".join(
                f"{data[e][m]['per_epoch_s']:.0f}" if "per_epoch_s" in data[e].get(m, {}) else "n/a"
                for e in data
            )
            + " |"
        )
    sicm_vs_per = []
    for e in data:
        s, p = (
            data[e].get("ddpg_her_sicm", {}).get("per_epoch_s"),
            data[e].get("ddpg_her_per", {}).get("per_epoch_s"),
        )
        sicm_vs_per.append(f"{s / p:.2f}" if s and p else "n/a")
    timing.append("| S-ICM time / PER time (paper: ~0.6) | " + " | ".join(sicm_vs_per) + " |")
    timing += [
        "",
        "Each run's fastest epoch (test rounds and checkpoints included) on whatever machine, "
        "code and contention it ran with: a record of the campaign, not a comparison of the "
        "methods, which `benchmarks/train_throughput.py` times side by side in one process.",
    ]
    lines += timing
    lines += level_table(data)
    partial = any(d["partial"] for env in data.values() for d in env.values())
    done = all(
        "epochs_done" in d and (d["epochs_done"] >= d["epochs_planned"] or d["stopped"])
        for env in data.values()
        for d in env.values()
    )
    status = []
    if partial:
        status.append(
            "**PARTIAL**: fewer epochs and/or seeds than the paper's (25 epochs Reach, 200 Push/PickAndPlace, 5 seeds); "
            "see the per-run budget below."
        )
    if not done:
        status.append(
            "**INCOMPLETE**: some runs of the grid have not run, or not finished their planned epochs."
        )
    budget_lines = [
        "",
        "| env | method | seeds | epochs done / planned | episodes | test every (episodes) | final test success | stopped |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for e in data:
        for m, d in data[e].items():
            if "epochs_done" in d:
                budget_lines.append(
                    f"| {e} | {m} | {d['seeds']} | {d['epochs_done']} / {d['epochs_planned']} | {d['episodes_done']:,} | {d['test_resolution_episodes']:,} | {d['final_success']:.3f} | {'threshold held' if d['stopped'] else '-'} |"
                )
            elif "seeds_done" in d:
                n = d["planned"]["seeds"]
                budget_lines.append(
                    f"| {e} | {m} | {n} | by seed: {d['seeds_done']} of {n} seeds done | - | - | - | - |"
                )
            else:
                budget_lines.append(f"| {e} | {m} | - | not run | - | - | - | - |")
    text = "\n".join([*status, "", *lines, *budget_lines]) + "\n"
    return text, data


def level_table(data: dict) -> list[str]:
    """Markdown lines: per env and method, the first test round whose mean-over-seeds
    success reaches each of LEVELS, with the seeds' median and how many crossed, and
    each method's episodes over DDPG+HER's at each level."""
    if not any("levels" in d for env in data.values() for d in env.values()):
        return []
    names = [f"{level:.0%}" for level in LEVELS]
    lines = [
        "",
        "Below the thresholds (the same test rounds): episodes at the first round whose mean "
        "over seeds reaches each level; in brackets the seeds' own median and how many crossed; "
        "then the ratio to DDPG+HER's episodes.",
        "",
        "| env | method | "
        + " | ".join(names)
        + " | "
        + " | ".join(f"/ HER, {n}" for n in names)
        + " |",
        "|---|---|" + "---:|" * (2 * len(LEVELS)),
    ]
    for e in data:
        her = data[e].get("ddpg_her", {}).get("levels")
        for m in METHODS:
            d = data[e].get(m, {})
            if "levels" not in d:
                continue
            cells, ratios = [], []
            for level in LEVELS:
                at = d["levels"][f"{level:g}"]
                s = at["seed_crossing_summary"]
                med = f"{s['median']:,.0f}" if s["median"] is not None else "-"
                if at["episodes"] is None:
                    cells.append(
                        f"not in {d['episodes_done']:,} ({med}, {s['seeds_reached']}/{s['seeds']})"
                    )
                else:
                    cells.append(f"{at['episodes']:,} ({med}, {s['seeds_reached']}/{s['seeds']})")
                base = her[f"{level:g}"]["episodes"] if her else None
                ratios.append(f"{at['episodes'] / base:.2f}" if at["episodes"] and base else "n/a")
            lines.append(f"| {ENV_NAMES[e]} | {NAMES[m]} | " + " | ".join(cells + ratios) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--experiment", default="table1")
    p.add_argument("--envs", nargs="+", default=list(ENV_NAMES), choices=list(ENV_NAMES))
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--epochs", type=int, default=None, help="cap epochs per run (partial grid)")
    p.add_argument("--seeds", type=int, default=None, help="cap seeds per run (partial grid)")
    p.add_argument(
        "--patience",
        type=int,
        default=2,
        help="stop a run once the threshold held this many consecutive test rounds",
    )
    cli.add_by_seed_option(p)
    p.add_argument(
        "--no-stop", action="store_true", help="run every planned epoch, even past the threshold"
    )
    p.add_argument("--root", default="results", help="where runs/ and the tables go")
    p.add_argument(
        "--collect-only", action="store_true", help="do not train, only rebuild the table"
    )
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    experiment = ex.load_experiment(args.experiment)
    budget = ex.Budget(epochs=args.epochs, seeds=args.seeds)
    selected = [
        budget.apply(r)
        for r in experiment["runs"]
        if r["env"] in args.envs and r["method"] in args.methods
    ]
    cli.check_only_seeds(p, args.only_seed, [ex.run_config(r).seeds for r in selected])
    t0 = time.time()
    refused = 0
    if not args.collect_only:
        # JAX and MuJoCo load here, once the arguments are known to be good
        from sicm_jax.runner import run_cell

        try:
            for r in selected:
                stop = {} if args.no_stop else ex.stop_options(experiment, r, args.patience)
                refused += not run_cell(
                    r, stop, args.root, args.quiet, args.by_seed, args.only_seed
                )
        except cli.RunInterrupted as e:  # saved at a chunk boundary: the same command resumes
            command = ["python", "benchmarks/table1.py", *(sys.argv[1:] if argv is None else argv)]
            return cli.report_interrupt(e, command)
    # The table shows every env with runs under ROOT, not only those run now, so that
    # running the grid one env at a time never drops the rows already there.
    shown = [e for e in ENV_NAMES if e in args.envs or has_runs(args.root, experiment, e)]
    text, data = build_table(args.root, experiment, budget, shown, budgeted=args.envs)
    header = (
        f"# Table I reproduction\n\nCommand: `python benchmarks/table1.py {' '.join(argv if argv is not None else sys.argv[1:])}`  \n"
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, no GPU; written {time.strftime('%Y-%m-%d %H:%M')}.  \n"
        "Episodes are training episodes (400 per epoch: the paper's 4 workers x 100), "
        "taken at the first test round whose mean test success over seeds reaches the threshold "
        "(resolution: the runs' test rounds, every test_every cycles; see the budget table); "
        "in brackets, the crossing interpolated linearly between that round and the previous one. "
        "Per seed: the median of the seeds' own first crossings, their range, and how many seeds crossed. "
        f"Runs stop once the mean has held the threshold for {args.patience} consecutive test rounds"
        f"{' (disabled: --no-stop)' if args.no_stop else ''}.\n\n"
    )
    os.makedirs(args.root, exist_ok=True)
    with open(os.path.join(args.root, "table1.md"), "w") as f:
        f.write(header + text)
    with open(os.path.join(args.root, "table1.json"), "w") as f:
        json.dump({"budget": vars(budget), "data": data, "seconds": time.time() - t0}, f, indent=2)
    print(header + text)
    return 2 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
