"""Where and with what a run computed: one line in `out_dir/starts.jsonl` each time a run
starts or resumes (sicm_jax.runner).

Why: a run is deterministic on one machine, not across CPU kinds (an AVX2 and an
AVX-512 CPU round matrix products differently, and training amplifies it), nor across
jax/XLA versions or XLA flags. A committed log that does not say what computed it
cannot be checked by rerunning it; with these lines it can, and a resume on another
machine kind is visible in the log (and said when it happens, `resume_note`).

Standard library only, apart from the JAX facts the caller passes in."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
from typing import Any

STARTS_FILE = "starts.jsonl"
CODE_DIRS = ("sicm_jax", "envs")  # what computes a run, besides its config
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint", "numpy")
# The CPU features that decide which kernels XLA's CPU backend emits (hence how a run rounds).
VECTOR_FEATURES = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
# Environment variables that change the numbers a run computes.
NUMERIC_ENV = ("XLA_FLAGS", "SICM_SEED_BATCHING", "JAX_ENABLE_X64", "JAX_DEFAULT_MATMUL_PRECISION")


def cpu() -> dict[str, Any]:
    """Model, vendor, vector features and core count of this machine's CPU (from
    /proc/cpuinfo where there is one; elsewhere only what `platform` knows)."""
    info: dict[str, Any] = {"machine": platform.machine(), "cores": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        info.update(model=platform.processor() or None, vendor=None, vector_features=None)
        return info
    fields: dict[str, str] = {}
    for line in text.splitlines():
        name, sep, value = line.partition(":")
        if sep and name.strip() not in fields:
            fields[name.strip()] = value.strip()
    flags = set(fields.get("flags", "").split())
    info.update(
        model=fields.get("model name"),
        vendor=fields.get("vendor_id"),
        vector_features=[f for f in VECTOR_FEATURES if f in flags],
    )
    return info


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages whose code computes a run (None: absent)."""
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _git(root: str, *args: str) -> str | None:
    try:
        res = subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def code() -> dict[str, Any]:
    """The sicm_jax code that runs: its git commit and whether the code's tracked files
    (sicm_jax/, envs/; not the logs a run in the checkout appends to) differ from it,
    when it runs from a git checkout; else the installed package's version."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is not None and os.path.realpath(top) == os.path.realpath(root):
        commit = _git(root, "rev-parse", "HEAD")
        status = _git(root, "status", "--porcelain", "--untracked-files=no", "--", *CODE_DIRS)
        if commit is not None:
            return {"commit": commit, "modified": None if status is None else bool(status)}
    try:
        return {"version": importlib.metadata.version("sicm_jax")}
    except importlib.metadata.PackageNotFoundError:
        return {"version": None}


def start_record(
    epoch: int, cycle: int, devices: list[dict[str, Any]], processes: int
) -> dict[str, Any]:
    """One starts.jsonl line: when, from where in the run (`epoch` epochs done and
    `cycle` cycles into the next; 0, 0 for a fresh start), on which machine, devices,
    code, packages and numeric settings."""
    return {
        "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "after_epoch": epoch,
        "after_cycle": cycle,
        "cpu": cpu(),
        "devices": devices,
        "processes": processes,
        "python": platform.python_version(),
        "packages": package_versions(),
        "code": code(),
        "env": {k: os.environ[k] for k in NUMERIC_ENV if k in os.environ},
        "argv": sys.argv,
    }


def _rounding_kind(record: dict[str, Any]) -> tuple:
    """What decides a run's rounding: CPU model and features, devices, jax versions, flags."""
    packages = record.get("packages", {})
    return (
        record.get("cpu", {}).get("model"),
        tuple(record.get("cpu", {}).get("vector_features") or ()),
        tuple(d.get("kind") for d in record.get("devices", [])),
        packages.get("jax"),
        packages.get("jaxlib"),
        record.get("env", {}).get("XLA_FLAGS"),
    )


def resume_note(previous: dict[str, Any] | None, now: dict[str, Any]) -> str | None:
    """A note when a run resumes where it rounds differently from its last start (other
    CPU model or features, devices, jax/jaxlib or XLA_FLAGS); None when it does not, or
    when the run has no earlier start on record."""
    if previous is None:
        return None
    names = ("CPU", "CPU features", "devices", "jax", "jaxlib", "XLA_FLAGS")
    pairs = zip(names, _rounding_kind(previous), _rounding_kind(now))
    changed = [name for name, a, b in pairs if a != b]
    if not changed:
        return None
    return (
        f"note: this run last started on other {', '.join(changed)} "
        f"({previous.get('cpu', {}).get('model')}, jax {previous.get('packages', {}).get('jax')}; "
        f"now {now.get('cpu', {}).get('model')}, jax {now.get('packages', {}).get('jax')}): "
        "from here its numbers are not bit-identical to an uninterrupted run's "
        f"({STARTS_FILE} records each start)"
    )


def read_starts(out_dir: str) -> list[dict[str, Any]]:
    """The run's starts.jsonl lines, oldest first; a line cut short by a crash is skipped."""
    path = os.path.join(out_dir, STARTS_FILE)
    if not os.path.exists(path):
        return []
    records = []
    with open(path) as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


def append_start(out_dir: str, record: dict[str, Any]) -> None:
    """Add `record` as a line of out_dir/starts.jsonl, on disk before training goes on."""
    path = os.path.join(out_dir, STARTS_FILE)
    with open(path, "a") as f:
        if f.tell() and not _ends_with_newline(path):
            f.write("\n")  # after a line a crash cut short
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _ends_with_newline(path: str) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"
