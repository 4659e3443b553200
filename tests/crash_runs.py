"""The CLI run that the crash, resume and multi-process tests all compare with: Reach,
PER + S-ICM, 2 seeds, 2 workers, 4 short epochs with TensorBoard events, run as a
subprocess (`python -m sicm_jax.run`), and how to read what it wrote."""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from handwritten import read_scalars

ARGS = [
    "env=reach",
    "schedule=ci",
    "method=ddpg_her_per_sicm",
    "seeds=2",
    "n_workers=2",
    "epochs=4",
    "n_cycles=4",
    "test_every=2",
    "chunk_cycles=1",
    "buffer_size=20000",
    "quiet=true",
    "tensorboard=true",
]
TIMING = ("wall_time_s", "env_steps_per_s")


def cli_command(out: str) -> list[str]:
    return [sys.executable, "-m", "sicm_jax.run", *ARGS, f"out_dir={out}"]


def run_cli(out: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        cli_command(out),
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, **(env or {})},
    )


def metric_rows(out: str) -> list[dict]:
    with open(os.path.join(out, "metrics.jsonl")) as f:
        return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in f]


def policy_arrays(out: str) -> dict[str, np.ndarray]:
    arrays = {}
    for seed in (0, 1):
        with np.load(os.path.join(out, f"policy_seed{seed}.npz")) as z:
            arrays.update({f"{seed}/{k}": z[k] for k in z.files})
    return arrays


def count_lines(path: str) -> int:
    with open(path) as f:
        return f.read().count("\n")


def events_mirror_metrics(out: str) -> None:
    (events,) = glob.glob(os.path.join(out, "tensorboard", "events.out.tfevents.*"))
    points = [(tag, step) for tag, step, _ in read_scalars(events)]
    assert len(points) == len(set(points))  # no epoch twice after the resumes
    got = {(tag, step): v for tag, step, v in read_scalars(events)}
    rows = metric_rows(out)
    assert sorted({s for t, s in points if t == "train/critic_loss"}) == [
        r["episodes"] for r in rows
    ]
    for row in rows:
        for test in row["tests"]:
            assert got["test_success/mean", test["episodes"]] == pytest.approx(
                np.mean(test["test_success"]), abs=1e-6
            )
