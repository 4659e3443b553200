"""How long a fresh process takes to import what every run imports, step by step:
numpy, ml_dtypes, jax (which imports both), MJX, and the runner; and the same with
other versions of a library, installed into a temporary directory and put first on
the path (the reference, side by side in one run). Every import costs each process:
`python -m sicm_jax.run`, each test that starts one, every multi-process worker.

    python benchmarks/import_time.py                                  # what is installed
    python benchmarks/import_time.py --compare ml_dtypes==0.7.0       # and with 0.7.0 first
    python benchmarks/import_time.py --compare ml_dtypes==0.7.0 --repeats 7

Each cell is the median over `--repeats` fresh processes of the time to import that
module after the ones above it (seconds, wall clock, from Python's own start).
"""

from __future__ import annotations

import _checkout  # this checkout's code, not an installed copy (and its ROOT)

# isort: split

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

import report

from sicm_jax import cli

MODULES = ("numpy", "ml_dtypes", "jax", "mujoco.mjx", "sicm_jax.runner")
_CHILD = """
import importlib, json, sys, time
times, versions = {}, {}
for name in sys.argv[1:]:
    t = time.perf_counter()
    importlib.import_module(name)
    times[name] = time.perf_counter() - t
for lib in ("numpy", "ml_dtypes", "jax"):
    versions[lib] = sys.modules[lib].__version__
print(json.dumps({"times": times, "versions": versions}))
"""


def measure(path: str | None, repeats: int) -> dict:
    """Median import times over `repeats` fresh processes; `path` goes first on
    PYTHONPATH (another version of a library), after this checkout."""
    env = dict(os.environ)
    parts = [_checkout.ROOT] + ([path] if path else []) + [env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(p for p in parts if p)
    runs = []
    for _ in range(repeats):
        child = subprocess.run(
            [sys.executable, "-c", _CHILD, *MODULES], env=env, capture_output=True, text=True
        )
        if child.returncode != 0:
            raise SystemExit(f"import failed:\n{child.stderr[-3000:]}")
        runs.append(json.loads(child.stdout.strip().splitlines()[-1]))
    times = {m: statistics.median(r["times"][m] for r in runs) for m in MODULES}
    return {"versions": runs[0]["versions"], "times": times, "total": sum(times.values())}


def install(spec: str, into: str) -> str:
    """`pip install --target` one requirement (no dependencies) into a new folder."""
    target = os.path.join(into, spec.replace("=", "_").replace("<", "_").replace(">", "_"))
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", target, spec],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        last = [line for line in done.stderr.splitlines() if line.strip()][-1:] or ["?"]
        raise SystemExit(f"error: could not install {spec}: {last[0]}")
    return target


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--compare", nargs="*", default=[], help="requirements to measure instead, one at a time"
    )
    p.add_argument("--repeats", type=int, default=5, help="fresh processes per variant")
    p.add_argument("--out", default="benchmarks/results/import_time.json")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        variants = [("installed", None)] + [(s, install(s, tmp)) for s in args.compare]
        for name, path in variants:
            got = measure(path, args.repeats)
            rows.append({"variant": name, **got})
            print(f"{name}: {got['total']:.2f} s  {got['versions']}", flush=True)
    lines = [
        f"Import times in a fresh process, s (median of {args.repeats}); each module after "
        "the ones to its left",
        "",
        "| variant | numpy, ml_dtypes, jax | " + " | ".join(MODULES) + " | total |",
        "|---|---|" + "---:|" * (len(MODULES) + 1),
    ]
    for r in rows:
        v = r["versions"]
        cells = " | ".join(f"{r['times'][m]:.2f}" for m in MODULES)
        lines.append(
            f"| {r['variant']} | {v['numpy']}, {v['ml_dtypes']}, {v['jax']} | {cells} | "
            f"{r['total']:.2f} |"
        )
    print()
    report.save("import_time.py", argv, args.out, rows, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
