"""Wall time of the README's test command (`python -m pytest -q`), run as a fresh
process from the repository root: with the machine's compilation cache as it is
(warm once the suite has run on this machine), with a new empty cache (what a fresh
machine or CI with a cold cache sees: it compiles everything once, and fills the cache
as it goes), or cold (`SICM_NO_COMPILATION_CACHE=1`: nothing compiled before is read;
tests/suite_cache.py gives the suite and its subprocesses a new cache of their own).
Saves the total, the pass/fail counts and the slowest tests.

    python benchmarks/test_suite_time.py                 # the cache as it is
    python benchmarks/test_suite_time.py --cache empty   # a cold start
    python benchmarks/test_suite_time.py --cache warm    # a cold start, then warm: the same new cache
    python benchmarks/test_suite_time.py --cache none
    python benchmarks/test_suite_time.py --workers 0     # in one process, no pytest-xdist

The README's command runs pytest-xdist workers (`-n auto`: one per core, at most 4;
tests/conftest.py schedules them); `--workers N` passes `-n N` instead.
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping

import report

from sicm_jax import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def worker_timeline(path: str, t0: float) -> dict:
    """Per pytest-xdist worker (tests/conftest.py writes the lines): seconds from the
    suite's start to its first test and past its last, the seconds its tests ran, and
    its files in the order it ran them, each with its start and seconds. A worker that
    ends long before the last shows a schedule that could be balanced better."""
    if not os.path.exists(path):
        return {}
    spans: dict[str, dict] = {}
    starts: dict[tuple[str, str], float] = {}
    with open(path) as f:
        for line in f:
            worker, event, when, test = line.split(maxsplit=3)
            test, when = test.strip(), float(when) - t0
            if event == "start":
                starts[worker, test] = when
                continue
            began = starts.pop((worker, test), when)
            w = spans.setdefault(worker, {"first_s": began, "last_s": when, "tests_s": 0.0})
            w["first_s"], w["last_s"] = min(w["first_s"], began), max(w["last_s"], when)
            w["tests_s"] += when - began
            files = w.setdefault("files", {})
            name = test.split("::")[0]
            entry = files.setdefault(name, {"start_s": round(began, 1), "s": 0.0})
            entry["s"] = round(entry["s"] + when - began, 1)
    for w in spans.values():
        for k in ("first_s", "last_s", "tests_s"):
            w[k] = round(w[k], 1)
    return dict(sorted(spans.items()))


def suite_env(cache: str, environ: Mapping[str, str], tmp: str) -> dict[str, str]:
    """The suite's environment for `--cache` mode `cache`: this process's, less what
    importing sicm_jax here put in it. That import points JAX_COMPILATION_CACHE_DIR at
    the machine's cache; handed down, the suite would read that cache in every mode
    (a `none` run measured that way was warm). `tmp`: where an empty cache goes."""
    env = {k: v for k, v in environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    if cache == "as-is":
        return env
    env = {k: v for k, v in env.items() if not k.startswith("JAX_COMPILATION")}
    env.pop("SICM_COMPILATION_CACHE", None)
    env.pop("SICM_NO_COMPILATION_CACHE", None)
    if cache in ("empty", "warm"):
        env["SICM_COMPILATION_CACHE"] = os.path.join(tmp, "xla")
    else:
        env["SICM_NO_COMPILATION_CACHE"] = "1"
    return env


def run_suite(env: dict[str, str], workers: list[str]) -> dict:
    """One `python -m pytest -q` in a fresh process: wall time, counts, the slowest
    tests, and each test file's seconds (its tests' setup, call and teardown summed:
    `--durations=0` reports them all)."""
    timeline = tempfile.NamedTemporaryFile(suffix=".timeline", delete=False).name
    t0 = time.time()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--durations=0", *workers],
        cwd=ROOT,
        # wide "terminal": pytest cuts each short-summary line to the width, message first
        env={**env, "SICM_TEST_TIMELINE": timeline, "COLUMNS": "1000"},
        capture_output=True,
        text=True,
    )
    wall = time.time() - t0
    spans = worker_timeline(timeline, t0)
    os.unlink(timeline)
    text = proc.stdout + proc.stderr
    counts = {
        k: int(n)
        for n, k in re.findall(
            r"(\d+) (passed|failed|skipped|errors?|deselected)", text.splitlines()[-1]
        )
    }
    durations = re.findall(r"^(\d+\.\d+)s (call|setup|teardown)\s+(\S+)", text, re.M)
    files: dict[str, float] = {}
    for s, _, test in durations:
        name = test.split("::")[0]
        files[name] = files.get(name, 0.0) + float(s)
    # pytest's short summary (-ra): which tests failed or errored, and why, in one line each
    failures = re.findall(r"^(?:FAILED|ERROR) (.+)$", text, re.M)
    return {
        "wall_s": wall,
        "returncode": proc.returncode,
        **counts,
        "slowest": [{"s": float(s), "when": w, "test": t} for s, w, t in durations[:25]],
        "files": dict(sorted(files.items(), key=lambda kv: -kv[1])),
        "workers": spans,
        "failures": failures,
        "summary": text.splitlines()[-1],
        # what a failure printed (tracebacks and captured output), to read afterwards
        "output_tail": text[-30_000:] if proc.returncode else "",
    }


def save(argv, out: str, cache: str, row: dict, workers: list[str], name: str) -> None:
    counts = {
        k: v for k, v in row.items() if k in ("passed", "failed", "skipped", "error", "errors")
    }
    lines = [
        f"python -m pytest -q {' '.join(workers)}, compilation cache {cache}: "
        f"{row['wall_s'] / 60:.1f} min, exit {row['returncode']}, {counts}",
        "",
        "| seconds | phase | test |",
        "|---:|---|---|",
        *[f"| {t['s']} | {t['when']} | {t['test']} |" for t in row["slowest"]],
        "",
        "| seconds (a worker's: setup + call + teardown of its tests) | file |",
        "|---:|---|",
        *[f"| {s:.1f} | {f} |" for f, s in row["files"].items()],
        "",
        "| worker | first test starts (s) | last test ends (s) | its tests' seconds |",
        "|---|---:|---:|---:|",
        *[
            f"| {w} | {v['first_s']} | {v['last_s']} | {v['tests_s']} |"
            for w, v in row["workers"].items()
        ],
        *(["", "failed:", *row["failures"]] if row["failures"] else []),
    ]
    report.save(
        "test_suite_time.py",
        argv,
        out,
        [{"cache": cache, **row}],
        lines,
        summary=row["summary"],
        xdist_workers=name,
    )


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--cache", choices=["as-is", "empty", "warm", "none"], default="as-is")
    p.add_argument("--workers", default=None, help="pytest -n: a count, or auto (the default)")
    p.add_argument(
        "--out",
        default=None,
        help="default benchmarks/results/test_suite_{cache}[_n{workers}].json "
        "(--cache warm: also the _empty file of its first run)",
    )
    args = p.parse_args(argv)

    def out_for(cache: str) -> str:
        name = cache if args.workers is None else f"{cache}_n{args.workers}"
        default = os.path.join(ROOT, "benchmarks", "results", f"test_suite_{name}.json")
        return args.out if args.out and cache == args.cache else default

    workers = [] if args.workers is None else ["-n", args.workers]
    name = args.workers or f"auto: {max(1, min(os.cpu_count() or 1, 4))}"
    with tempfile.TemporaryDirectory() as tmp:
        env = suite_env(args.cache, os.environ, tmp)
        if args.cache == "warm":  # the same new cache twice: filled, then warm
            first = run_suite(env, workers)
            save(argv, out_for("empty"), "empty", first, workers, name)
            if first["returncode"] != 0:
                return first["returncode"]
        row = run_suite(env, workers)
    save(argv, out_for(args.cache), args.cache, row, workers, name)
    return row["returncode"]


if __name__ == "__main__":
    sys.exit(main())
