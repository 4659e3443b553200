"""Wall time of the README's test command (`python -m pytest -q`), run as a fresh
process from the repository root: with the machine's compilation cache as it is
(warm once the suite has run on this machine), with a new empty cache (what a fresh
machine or CI with a cold cache sees: it compiles everything once, and fills the cache
as it goes), or cold (`SICM_NO_COMPILATION_CACHE=1`: nothing compiled before is read;
tests/suite_cache.py gives the suite and its subprocesses a new cache of their own).
Saves the total, the pass/fail counts, every test's seconds, and every Python process
the suite started (its command, wall and CPU seconds: where the ~25 training
subprocesses' time goes).

    python benchmarks/test_suite_time.py                 # the cache as it is
    python benchmarks/test_suite_time.py --cache empty   # a cold start
    python benchmarks/test_suite_time.py --cache warm    # a cold start, then warm: the same new cache
    python benchmarks/test_suite_time.py --cache none
    python benchmarks/test_suite_time.py --workers 0     # in one process, no pytest-xdist
    python benchmarks/test_suite_time.py --cache none --tests tests/test_parity.py --out X.json

The README's command runs pytest-xdist workers (`-n auto`: one per core, at most 4;
tests/conftest.py schedules them); `--workers N` passes `-n N` instead.
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping

import report

from sicm_jax import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_spans(path: str) -> list[tuple[str, str, float, float]]:
    """(worker, test, start, end) per finished test, from the timeline tests/conftest.py
    writes (a start and an end line per test); [] without one."""
    if not os.path.exists(path):
        return []
    spans, starts = [], {}
    with open(path) as f:
        for line in f:
            worker, event, when, test = line.split(maxsplit=3)
            test = test.strip()
            if event == "start":
                starts[worker, test] = float(when)
            else:
                spans.append((worker, test, starts.pop((worker, test), float(when)), float(when)))
    return spans


def worker_timeline(path: str, t0: float) -> dict:
    """Per pytest-xdist worker (tests/conftest.py writes the lines): seconds from the
    suite's start to its first test and past its last, the seconds its tests ran, and
    its files in the order it ran them, each with its start and seconds. A worker that
    ends long before the last shows a schedule that could be balanced better."""
    spans: dict[str, dict] = {}
    for worker, test, began, when in test_spans(path):
        began, when = began - t0, when - t0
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


def read_cpu_times() -> tuple[float, float, float]:
    """(busy, steal, total) CPU seconds of the whole machine since boot (/proc/stat's
    first line; busy is user, nice, system, irq and softirq)."""
    with open("/proc/stat") as f:
        fields = [float(x) for x in f.readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0.0] * 8)[:8]
    tick = os.sysconf("SC_CLK_TCK")
    busy = user + nice + system + irq + softirq
    return busy / tick, steal / tick, (busy + idle + iowait + steal) / tick


def sample_cpu(stop: threading.Event, samples: list, period_s: float = 0.5) -> None:
    """Until `stop`: (time, busy, steal, total) every `period_s` (a background thread)."""
    while True:
        samples.append((time.time(), *read_cpu_times()))
        if stop.wait(period_s):
            samples.append((time.time(), *read_cpu_times()))
            return


def idle_by_test(samples: list, timeline: str, cores: int) -> dict:
    """How much of the machine the suite left unused, and during which tests: each
    sampling interval's idle core-seconds (cores not busy, steal excluded) shared out
    among the tests running then (per the timeline conftest.py writes). Returns the
    totals and the tests with the most idle core-seconds during them."""
    spans = [(began, ended, test) for _, test, began, ended in test_spans(timeline)]
    idle: dict[str, float] = {}
    total_idle = total_steal = 0.0
    for (t0, b0, s0, _), (t1, b1, s1, _) in zip(samples, samples[1:]):
        dt = t1 - t0
        free = max(0.0, cores * dt - (b1 - b0) - (s1 - s0))
        total_idle += free
        total_steal += s1 - s0
        running = [test for a, b, test in spans if a < t1 and b > t0]
        for test in running or ["(no test running)"]:
            idle[test] = idle.get(test, 0.0) + free / max(1, len(running))
    top = sorted(idle.items(), key=lambda kv: -kv[1])[:25]
    wall = samples[-1][0] - samples[0][0] if len(samples) > 1 else 0.0
    return {
        "cores": cores,
        "wall_s": round(wall, 1),
        "idle_core_s": round(total_idle, 1),
        "steal_core_s": round(total_steal, 1),
        "busy_fraction": round(1 - total_idle / (cores * wall), 3) if wall else None,
        "idle_during": [{"test": t, "idle_core_s": round(v, 1)} for t, v in top],
    }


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


# Imported at start-up by every Python process the suite starts (its directory leads
# PYTHONPATH): at exit it appends its command, wall and CPU seconds to SICM_PROCESS_LOG.
_PROCESS_LOGGER = """
import atexit, json, os, resource, sys, time
_start = time.time()

def _log():
    usage = resource.getrusage(resource.RUSAGE_SELF)
    line = {"pid": os.getpid(), "ppid": os.getppid(), "argv": sys.argv[:6],
            "start": round(_start, 2), "wall_s": round(time.time() - _start, 2),
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 2)}
    with open(os.environ["SICM_PROCESS_LOG"], "a") as f:
        f.write(json.dumps(line) + "\\n")

if os.environ.get("SICM_PROCESS_LOG"):
    atexit.register(_log)
"""


def process_logger(directory: str, env: Mapping[str, str]) -> dict[str, str]:
    """The environment variables that make every Python process started with them log
    itself into `directory`/processes.jsonl (a sitecustomize.py written there, which
    shadows any other sitecustomize on the path for the suite's run)."""
    with open(os.path.join(directory, "sitecustomize.py"), "w") as f:
        f.write(_PROCESS_LOGGER)
    return {
        "PYTHONPATH": os.pathsep.join(filter(None, [directory, env.get("PYTHONPATH")])),
        "SICM_PROCESS_LOG": os.path.join(directory, "processes.jsonl"),
    }


def process_kind(argv: list[str]) -> str:
    """A process's kind from its command: the script or module file it ran (`python -m
    sicm_jax.run` is sicm_jax/run.py, pytest's controller pytest/__main__.py), or
    `python -c` (pytest-xdist's workers, and the tests' small scripts)."""
    if not argv or not argv[0]:
        return "?"
    if argv[0] == "-c":
        return "python -c"
    return "/".join(os.path.normpath(argv[0]).split(os.sep)[-2:])


def process_summary(path: str) -> dict:
    """Per kind of process (pytest's own included): how many ran, their wall and CPU
    seconds summed. Kinds ordered by CPU seconds."""
    kinds: dict[str, dict] = {}
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                p = json.loads(line)
                k = kinds.setdefault(process_kind(p["argv"]), {"n": 0, "wall_s": 0.0, "cpu_s": 0.0})
                k["n"] += 1
                k["wall_s"] = round(k["wall_s"] + p["wall_s"], 1)
                k["cpu_s"] = round(k["cpu_s"] + p["cpu_s"], 1)
    return dict(sorted(kinds.items(), key=lambda kv: -kv[1]["cpu_s"]))


def run_suite(env: dict[str, str], workers: list[str]) -> dict:
    """One `python -m pytest -q` in a fresh process: wall time, counts, the slowest
    tests, and each test file's seconds (its tests' setup, call and teardown summed:
    `--durations=0` reports them all)."""
    timeline = tempfile.NamedTemporaryFile(suffix=".timeline", delete=False).name
    logger = tempfile.mkdtemp(prefix="sicm-process-log-")
    samples: list = []
    stop = threading.Event()
    sampler = threading.Thread(target=sample_cpu, args=(stop, samples), daemon=True)
    sampler.start()
    t0 = time.time()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--durations=0", *workers],
        cwd=ROOT,
        # wide "terminal": pytest cuts each short-summary line to the width, message first
        env={
            **env,
            "SICM_TEST_TIMELINE": timeline,
            "COLUMNS": "1000",
            **process_logger(logger, env),
        },
        capture_output=True,
        text=True,
    )
    wall = time.time() - t0
    stop.set()
    sampler.join()
    spans = worker_timeline(timeline, t0)
    usage = idle_by_test(samples, timeline, os.cpu_count() or 1)
    os.unlink(timeline)
    processes = process_summary(os.path.join(logger, "processes.jsonl"))
    shutil.rmtree(logger, ignore_errors=True)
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
        "tests": [{"s": float(s), "when": w, "test": t} for s, w, t in durations],
        "processes": processes,
        "cpu_usage": usage,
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
        "| processes the suite ran (pytest's own too) | count | wall s | CPU s |",
        "|---|---:|---:|---:|",
        *[
            f"| {k} | {v['n']} | {v['wall_s']} | {v['cpu_s']} |"
            for k, v in row["processes"].items()
        ],
        "",
        f"the machine's {row['cpu_usage']['cores']} cores were busy "
        f"{row['cpu_usage']['busy_fraction']} of the time "
        f"({row['cpu_usage']['idle_core_s']} idle core-seconds, "
        f"{row['cpu_usage']['steal_core_s']} stolen by the hypervisor); idle during:",
        "",
        "| idle core-seconds (shared among the tests running) | test |",
        "|---:|---|",
        *[f"| {x['idle_core_s']} | {x['test']} |" for x in row["cpu_usage"]["idle_during"]],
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


def out_path(cache: str, asked: str, out: str | None, workers: str | None) -> str:
    """Where the run with `cache` saves, for a `--cache asked` call with `--out out`.
    `--cache warm` saves its first (empty-cache) run too: beside `out`, named as `out`
    with `warm` read `empty` (or `_empty` added), so a named measurement never
    overwrites the default file of another one."""
    name = cache if workers is None else f"{cache}_n{workers}"
    default = os.path.join(ROOT, "benchmarks", "results", f"test_suite_{name}.json")
    if not out:
        return default
    if cache == asked:
        return out
    head, base = os.path.split(out)
    stem, ext = os.path.splitext(base)
    renamed = stem.replace(asked, cache) if asked in stem else f"{stem}_{cache}"
    return os.path.join(head, renamed + (ext or ".json"))


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--cache", choices=["as-is", "empty", "warm", "none"], default="as-is")
    p.add_argument("--workers", default=None, help="pytest -n: a count, or auto (the default)")
    p.add_argument(
        "--tests",
        nargs="+",
        default=[],
        metavar="PATH",
        help="only these test files or node ids (to compare two versions of a few files)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="default benchmarks/results/test_suite_{cache}[_n{workers}].json "
        "(--cache warm: also its first run's, named as OUT with warm read empty)",
    )
    args = p.parse_args(argv)

    workers = ([] if args.workers is None else ["-n", args.workers]) + args.tests
    missing = [t for t in args.tests if not os.path.exists(os.path.join(ROOT, t.split("::")[0]))]
    if missing:
        p.error(f"no such test file under {ROOT}: {', '.join(missing)}")
    name = args.workers or f"auto: {max(1, min(os.cpu_count() or 1, 4))}"
    with tempfile.TemporaryDirectory() as tmp:
        env = suite_env(args.cache, os.environ, tmp)
        if args.cache == "warm":  # the same new cache twice: filled, then warm
            first = run_suite(env, workers)
            save(
                argv,
                out_path("empty", args.cache, args.out, args.workers),
                "empty",
                first,
                workers,
                name,
            )
            if first["returncode"] != 0:
                return first["returncode"]
        row = run_suite(env, workers)
    save(
        argv,
        out_path(args.cache, args.cache, args.out, args.workers),
        args.cache,
        row,
        workers,
        name,
    )
    return row["returncode"]


if __name__ == "__main__":
    sys.exit(main())
