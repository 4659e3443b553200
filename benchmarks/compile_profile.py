"""Where a pytest run's JAX time goes: tracing, lowering and XLA compiling, per test and
per test file, summed over every process the tests run in, the subprocesses they start
included (the CLI, crash and multi-process tests train in subprocesses).

    python benchmarks/compile_profile.py                          # the suite, as the README runs it
    python benchmarks/compile_profile.py -- tests/test_train.py   # pytest's arguments after --
    SICM_NO_COMPILATION_CACHE=1 python benchmarks/compile_profile.py   # cold

How: a `sitecustomize` module in a temporary folder put first on PYTHONPATH, so every
Python process of the run loads it, registers a listener for JAX's compile-duration
events (jax.monitoring) as soon as JAX is imported, and appends its events to one file
when it exits; a pytest plugin from that folder names the running test in the
environment, which the subprocesses inherit. A process that dies by a signal
(the crash tests' SIGKILLs) writes nothing, so those are missing. The listener itself
costs nearly nothing, but the seconds are those of a run in which everything else ran
too: compare tests of one run, and time the suite with test_suite_time.py.

It also lists XLA's real compiles by program (name and persistent-cache key; reads from
the cache left out): how often and in how many processes each was compiled, so a
program compiled twice that one fixture or the suite's cache could have shared shows.
"""

from __future__ import annotations

import _checkout  # noqa: F401  (this checkout's code, not an installed copy)

# isort: split

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time

import report

from sicm_jax import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "compile_s",
}
TEST_ENV = "SICM_PROFILE_TEST"
OUT_ENV = "SICM_PROFILE_OUT"

SITECUSTOMIZE = f'''
import atexit, fcntl, importlib.abc, importlib.machinery, json, os, sys
import threading, time
_OUT, _events, _programs = os.environ.get("{OUT_ENV}"), [], []
_last = threading.local()  # (module name, cache key) of the program being compiled

def _listener(event, duration, **kw):
    _events.append([event, duration, os.environ.get("{TEST_ENV}", "")])

def _dump():
    try:
        if _events or _programs:
            with open(_OUT, "a") as f:
                fcntl.flock(f, fcntl.LOCK_EX)  # processes end together: one line each
                f.write(json.dumps({{"worker": os.environ.get("PYTEST_XDIST_WORKER"),
                                     "argv0": sys.argv[0], "events": _events,
                                     "programs": _programs}}) + "\\n")
    except Exception:
        pass  # a process under a file-size limit (the full-disk test): its events are lost

def _watch_compiler(compiler):
    # XLA's real compiles, one record per program: JAX's compile-duration event also
    # counts the programs read from the persistent cache, and names no program
    # (private JAX functions, jaxlib 0.9.2's: where they are missing, no records)
    resolve = getattr(compiler, "_resolve_compilation_strategy", None)
    compile_ = getattr(compiler, "backend_compile_and_load", None)
    if resolve is None or compile_ is None:
        return
    def resolve_and_remember(*a, **kw):
        out = resolve(*a, **kw)  # (cache key or None, options)
        _last.program = (kw.get("module_name", a[6] if len(a) > 6 else "?"), out[0])
        return out
    def timed_compile(*args, **kwargs):
        name, key = getattr(_last, "program", ("?", None))
        t0 = time.perf_counter()
        try:
            return compile_(*args, **kwargs)
        finally:
            _programs.append([name, key, time.perf_counter() - t0,
                              os.environ.get("{TEST_ENV}", "")])
    compiler._resolve_compilation_strategy = resolve_and_remember
    compiler.backend_compile_and_load = timed_compile

_HOOKS = {{"jax.monitoring": lambda m: m.register_event_duration_secs_listener(_listener),
          "jax._src.compiler": _watch_compiler}}

class _AfterJaxLoads(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name not in _HOOKS:
            return None
        hook = _HOOKS.pop(name)
        if not _HOOKS:
            sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        run = spec.loader.exec_module
        def exec_module(module):
            run(module)
            hook(module)
        spec.loader.exec_module = exec_module
        return spec

if _OUT:
    atexit.register(_dump)
    sys.meta_path.insert(0, _AfterJaxLoads())
'''

PLUGIN = f'''
import os, pytest

@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    os.environ["{TEST_ENV}"] = item.nodeid
    yield
    os.environ["{TEST_ENV}"] = ""
'''


def aggregate(lines: list[dict]) -> dict[str, dict]:
    """Per test: seconds of tracing, lowering and compiling, how many programs compiled,
    and how many processes (the pytest worker and its subprocesses) reported them.
    Events outside any test (imports, collection) count under "(no test)"."""
    tests: dict[str, dict] = collections.defaultdict(
        lambda: {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0, "compiles": 0, "processes": 0}
    )
    for line in lines:
        seen = set()
        for event, seconds, test in line["events"]:
            field = EVENTS.get(event)
            if field is None:
                continue
            row = tests[test or "(no test)"]
            row[field] += seconds
            row["compiles"] += field == "compile_s"
            seen.add(test or "(no test)")
        for test in seen:
            tests[test]["processes"] += 1
    return dict(tests)


def programs(lines: list[dict]) -> list[dict]:
    """XLA's real compiles (persistent-cache reads left out), one row per program: its
    name, its persistent-cache key (None where the cache was off, so such compiles are
    told apart by name only), how often and in how many processes it was compiled, the
    seconds, and the tests that compiled it (the first 5, and how many). A program
    compiled more than once with the same key is work that a shared cache or a shared
    fixture could have saved."""
    rows: dict[tuple, dict] = {}
    for process, line in enumerate(lines):
        for name, key, seconds, test in line.get("programs", []):
            row = rows.setdefault(
                (name, key),
                {
                    "program": name,
                    "key": key,
                    "compiles": 0,
                    "compile_s": 0.0,
                    "first_s": seconds,
                    "processes": set(),
                    "tests": [],
                },
            )
            row["compiles"] += 1
            row["compile_s"] += seconds
            row["processes"].add(process)
            if (test or "(no test)") not in row["tests"]:
                row["tests"].append(test or "(no test)")
    out = []
    for row in rows.values():
        row["repeat_s"] = row["compile_s"] - row.pop("first_s")
        row["processes"] = len(row["processes"])
        row["n_tests"], row["tests"] = len(row["tests"]), row["tests"][:5]  # the first 5
        out.append(row)
    return sorted(out, key=lambda r: (-r["repeat_s"], -r["compile_s"]))


def _kept(row: dict) -> bool:
    """A program the JSON lists: 1 s or more, or compiled again for 0.1 s or more (a
    suite compiles thousands of small eager programs; the rest are summed apart)."""
    return row["compile_s"] >= 1.0 or row["repeat_s"] >= 0.1


def _programs_table(rows: list[dict], top: int) -> list[str]:
    total = sum(r["compile_s"] for r in rows)
    repeats = [r for r in rows if r["key"] is not None and r["compiles"] > 1]
    lines = [
        f"{sum(r['compiles'] for r in rows)} XLA compiles of {len(rows)} programs, "
        f"{total:.0f} s; compiled again with the same cache key: {len(repeats)} programs, "
        f"{sum(r['repeat_s'] for r in repeats):.0f} s of repeats",
        "",
        "| program | cache key | compiles | processes | compile s | repeats s | tests |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for r in rows[:top]:
        tests = ", ".join(t.split("::")[-1] for t in r["tests"][:3])
        more = f" (+{r['n_tests'] - 3})" if r["n_tests"] > 3 else ""
        lines.append(
            f"| {r['program']} | {(r['key'] or 'none')[-12:]} | {r['compiles']} "
            f"| {r['processes']} | {r['compile_s']:.1f} | {r['repeat_s']:.1f} | {tests}{more} |"
        )
    return lines


def by_file(tests: dict[str, dict]) -> dict[str, dict]:
    files: dict[str, dict] = {}
    for test, row in tests.items():
        f = files.setdefault(test.split("::")[0], dict.fromkeys(row, 0))
        for k, v in row.items():
            f[k] += v
    return files


def _table(rows: dict[str, dict], name: str, top: int) -> list[str]:
    lines = [
        f"| {name} | compile s | trace s | lower s | programs compiled | processes |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    order = sorted(rows.items(), key=lambda kv: -(kv[1]["compile_s"] + kv[1]["trace_s"]))
    for key, r in order[:top]:
        lines.append(
            f"| {key} | {r['compile_s']:.1f} | {r['trace_s']:.1f} | {r['lower_s']:.1f} "
            f"| {r['compiles']} | {r['processes']} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ours, pytest_args = (
        (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    )
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--out", default=os.path.join(ROOT, "benchmarks", "results", "compile_profile.json")
    )
    p.add_argument("--top", type=int, default=30, help="rows of the per-test table")
    args = p.parse_args(ours)
    with tempfile.TemporaryDirectory() as tmp:
        with open(os.path.join(tmp, "sitecustomize.py"), "w") as f:
            f.write(SITECUSTOMIZE)
        with open(os.path.join(tmp, "sicm_profile_plugin.py"), "w") as f:
            f.write(PLUGIN)
        events = os.path.join(tmp, "events.jsonl")
        env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
        env[OUT_ENV] = events
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [tmp, env.get("PYTHONPATH")]))
        env["PYTEST_ADDOPTS"] = " ".join(
            filter(None, [env.get("PYTEST_ADDOPTS"), "-p sicm_profile_plugin"])
        )
        t0 = time.time()
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", *pytest_args], cwd=ROOT, env=env
        )
        wall = time.time() - t0
        lines = []
        if os.path.exists(events):
            with open(events) as f:
                lines = [json.loads(line) for line in f]
    tests = aggregate(lines)
    files = by_file(tests)
    compiled = programs(lines)
    total = {k: sum(r[k] for r in tests.values()) for k in ("trace_s", "lower_s", "compile_s")}
    table = [
        f"pytest -q {' '.join(pytest_args)}: exit {proc.returncode} in {wall / 60:.1f} min; "
        f"{len(lines)} processes reported; seconds summed over them: compile "
        f"{total['compile_s']:.0f}, trace {total['trace_s']:.0f}, lower {total['lower_s']:.0f}",
        "",
        *_table(files, "file", len(files)),
        "",
        *_table(tests, "test", args.top),
        "",
        *_programs_table(compiled, args.top),
    ]
    report.save(
        "compile_profile.py",
        argv,
        args.out,
        [{"test": t, **r} for t, r in sorted(tests.items())],
        table,
        wall_s=wall,
        returncode=proc.returncode,
        processes=len(lines),
        cold=os.environ.get("SICM_NO_COMPILATION_CACHE") == "1",
        programs=[r for r in compiled if _kept(r)],
        other_programs={
            "programs": sum(not _kept(r) for r in compiled),
            "compile_s": sum(r["compile_s"] for r in compiled if not _kept(r)),
        },
    )
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
