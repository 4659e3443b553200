"""TensorBoard event files mirroring a run's metrics.jsonl (`tensorboard=true`).

metrics.jsonl stays the record; the events are a view of it, written with tensorboardX
(a maintained writer that needs no TensorFlow). Each start rewrites them from the
history it resumes from, so a run that crashed and resumed shows every epoch once.
The x axis is training episodes (all a seed's workers), as in the paper's figures:

    test_success/mean, test_success/seed{k}   every test round
    train/{metric}                            mean over seeds, every epoch
    perf/wall_time_s, perf/env_steps_per_s    every epoch

`tensorboard --logdir {out_dir}/tensorboard` shows them.
"""

from __future__ import annotations

import glob
import os
from typing import Any

import numpy as np

PERF = ("wall_time_s", "env_steps_per_s")
SKIP = {"epoch", "episodes", "env_steps", "tests", "test_success", "stopped"} | set(PERF)


class TensorBoardLog:
    def __init__(self, out_dir: str, history: list[dict[str, Any]], seed: int = 0):
        from tensorboardX import SummaryWriter

        self.directory = os.path.join(out_dir, "tensorboard")
        os.makedirs(self.directory, exist_ok=True)
        for path in glob.glob(os.path.join(self.directory, "events.out.tfevents.*")):
            os.remove(path)  # rewritten from the history below: no epoch twice
        self.seed = seed
        self.writer = SummaryWriter(self.directory, flush_secs=30)
        for row in history:
            self.write(row)

    def write(self, row: dict[str, Any]) -> None:
        """One metrics.jsonl row: its test rounds, its per-epoch metrics."""
        add = self.writer.add_scalar
        for test in row.get("tests", []):
            success = test["test_success"]
            add("test_success/mean", float(np.mean(success)), test["episodes"])
            for k, v in enumerate(success):
                add(f"test_success/seed{self.seed + k}", float(v), test["episodes"])
        step = row["episodes"]
        for key, value in sorted(row.items()):
            if key in SKIP or not isinstance(value, list):
                continue
            finite = [v for v in value if np.isfinite(v)]
            add(f"train/{key}", float(np.mean(finite)) if finite else float("nan"), step)
        for key in PERF:
            if key in row:
                add(f"perf/{key}", float(row[key]), step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
