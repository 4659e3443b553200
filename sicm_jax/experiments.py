"""Paper experiment grids (experiments/*.json): run them resumably, one vmapped
multi-seed program per (env, method), and read their logs back.

Used by benchmarks/table1.py and benchmarks/curves.py; the results of every run land
in ROOT/runs/{env}/{method}/ (config.json, metrics.jsonl, checkpoints/, policies).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from sicm_jax.config import PAPER_EPOCHS, TrainConfig

EXPERIMENTS_DIR = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"
)
PAPER_SEEDS = 5

# Paper, Table I: episodes needed for the threshold success rate.
PAPER_TABLE1 = {
    "reach": {"ddpg_her": 2240, "ddpg_her_per": 1100, "ddpg_her_sicm": 1220},
    "push": {"ddpg_her": 14400, "ddpg_her_per": 10600, "ddpg_her_sicm": 8500},
    "pick_and_place": {"ddpg_her": 38200, "ddpg_her_per": 19600, "ddpg_her_sicm": 19500},
}


@dataclass
class Budget:
    """Caps for a smaller grid; None keeps the paper's value."""

    epochs: int | None = None
    seeds: int | None = None

    def apply(self, run: dict[str, Any]) -> dict[str, Any]:
        run = dict(run)
        if self.epochs is not None:
            run["epochs"] = min(run.get("epochs", PAPER_EPOCHS[run["env"]]), self.epochs)
        if self.seeds is not None:
            run["seeds"] = min(run.get("seeds", PAPER_SEEDS), self.seeds)
        return run


def load_experiment(name_or_path: str) -> dict[str, Any]:
    path = (
        name_or_path
        if name_or_path.endswith(".json")
        else os.path.join(EXPERIMENTS_DIR, f"{name_or_path}.json")
    )
    if not os.path.exists(path):
        names = sorted(f[:-5] for f in os.listdir(EXPERIMENTS_DIR) if f.endswith(".json"))
        raise FileNotFoundError(f"no experiment {name_or_path!r}; available: {', '.join(names)}")
    with open(path) as f:
        return json.load(f)


def run_name(run: dict[str, Any]) -> str:
    """A run's label and directory name: its optional "name" (variants of one method,
    e.g. two clips), else its method."""
    return run.get("name", run["method"])


def run_config(run: dict[str, Any]) -> TrainConfig:
    return TrainConfig(**{k: v for k, v in run.items() if k != "name"}).resolve()


def stop_options(experiment: dict[str, Any], run: dict[str, Any], patience: int = 2) -> dict:
    """The stop rule of an experiment with `thresholds` (Table I, Figs. 3-4): its task's
    threshold held for `patience` consecutive test rounds (the cap is the run's epochs);
    none for an experiment without. Every script that runs such an experiment adds it,
    so a run two experiments hold (one directory per env and method) is one run."""
    thresholds = experiment.get("thresholds")
    if not thresholds:
        return {}
    return {"stop_at_success": thresholds[run["env"]], "stop_patience": patience}


def run_dir(root: str, run: dict[str, Any]) -> str:
    return os.path.join(root, "runs", run["env"], run_name(run))


def is_partial(run: dict[str, Any]) -> bool:
    cfg = run_config(run)
    return cfg.epochs < PAPER_EPOCHS[cfg.env] or cfg.seeds < PAPER_SEEDS or cfg.schedule != "paper"


def read_log(out_dir: str) -> dict[str, Any] | None:
    """config + metrics rows of a run directory, or None if nothing finished yet."""
    cfg_path, met_path = (
        os.path.join(out_dir, "config.json"),
        os.path.join(out_dir, "metrics.jsonl"),
    )
    if not (os.path.exists(cfg_path) and os.path.exists(met_path)):
        return None
    with open(cfg_path) as f:
        config = json.load(f)
    with open(met_path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return {"config": config, "rows": rows} if rows else None


def test_rounds(rows: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Every test round of a run's metrics rows, in order: (training episodes before
    the round [R], test success [R, seeds]). Rows list their rounds in `tests` (one per
    `test_every` cycles); a row without it (older logs) is one round at its epoch's end."""
    episodes, success = [], []
    for r in rows:
        rounds = r.get("tests") or [{"episodes": r["episodes"], "test_success": r["test_success"]}]
        for t in rounds:
            episodes.append(int(t["episodes"]))
            success.append(np.atleast_1d(np.asarray(t["test_success"], np.float64)))
    if not episodes:
        return np.zeros(0, np.int64), np.zeros((0, 0))
    return np.asarray(episodes), np.stack(success)


def first_crossing(
    episodes: np.ndarray, success: np.ndarray, threshold: float, interpolate: bool = False
) -> float | None:
    """Training episodes at the first test round whose success (one curve) reaches
    `threshold`; None if never. With `interpolate`, placed linearly between that round
    and the one before it (from 0 episodes / 0 success before the first)."""
    prev_eps, prev_s = 0.0, 0.0
    for e, s in zip(episodes, success):
        s = float(s)
        if s >= threshold - 1e-9:
            if not interpolate or s <= prev_s:
                return int(e)
            return prev_eps + (threshold - prev_s) / (s - prev_s) * (float(e) - prev_eps)
        prev_eps, prev_s = float(e), s
    return None


def episodes_to_threshold(
    rows: list[dict[str, Any]], threshold: float, interpolate: bool = False
) -> float | None:
    """Training episodes at the first test round whose test success, averaged over
    seeds, reaches `threshold` (the paper's Table I measure); None if never reached.
    The resolution is the run's test_every (one epoch, 400 episodes, by default)."""
    episodes, success = test_rounds(rows)
    return first_crossing(episodes, success.mean(axis=1), threshold, interpolate)


def seed_crossings(rows: list[dict[str, Any]], threshold: float) -> list[int | None]:
    """Each seed's own first crossing of `threshold` (None: not reached)."""
    episodes, success = test_rounds(rows)
    return [first_crossing(episodes, success[:, k], threshold) for k in range(success.shape[1])]


def held_threshold(rows: list[dict[str, Any]], threshold: float, patience: int) -> int | None:
    """Index of the first test round at which the mean-over-seeds test success has been
    >= threshold for `patience` consecutive rounds (the stop rule); None if never."""
    _, success = test_rounds(rows)
    held = 0
    for i, s in enumerate(success.mean(axis=1) if success.size else []):
        held = held + 1 if s >= threshold - 1e-9 else 0
        if held >= patience:
            return i
    return None


def compute_seconds(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Wall time of the logged epochs. Every epoch of a run does the same work, so the
    fastest one (`per_epoch_s`) is the estimate least disturbed by what else slowed some
    epochs down: the compilation in each process's first epoch, other jobs, a pause."""
    walls = [r["wall_time_s"] for r in rows]
    return {
        "total_s": float(np.sum(walls)),
        "per_epoch_s": float(np.min(walls)) if walls else 0.0,
        "median_epoch_s": float(np.median(walls)) if walls else 0.0,
    }
