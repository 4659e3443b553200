"""What every benchmark script does last: print its table and save rows, table and how
they were made (command, machine, time) as JSON under benchmarks/results/."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from typing import Any


def cpu() -> str:
    """The CPU's model name and the vector extensions that decide XLA's speed here
    (sessions may land on different machines: a number means little without it)."""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        return platform.processor() or "unknown"
    model = next(
        (ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("model name")),
        "unknown",
    )
    flags = next(
        (ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith("flags")), []
    )
    ext = [x for x in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if x in flags]
    return f"{model} ({', '.join(ext) or 'no avx2'})"


def save(
    script: str,
    argv: list[str] | None,
    out: str,
    rows: list[dict],
    lines: list[str],
    **meta: Any,
) -> None:
    """Print `lines` and write {"meta", "rows", "table"} to `out` (float-safe)."""
    print("\n".join(lines))
    args = argv if argv is not None else sys.argv[1:]
    info = {
        "command": " ".join(["python", f"benchmarks/{script}", *args]),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "cpu": cpu(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        **meta,
    }
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump({"meta": info, "rows": rows, "table": lines}, f, indent=2, default=float)
    print(f"wrote {out}")
