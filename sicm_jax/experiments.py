"""Paper experiment grids (experiments/*.json): run them resumably, one multi-seed
program per (env, method), and read their logs back.

Used by benchmarks/table1.py and benchmarks/curves.py; the results of every run land
in ROOT/runs/{env}/{method}/ (config.json, metrics.jsonl, checkpoints/, policies).
A cell run by seed (`--by-seed`) runs each seed alone in ROOT/runs/{env}/{method}/seed{k}/
and, once every seed has finished, writes the cell's log there from theirs
(`write_cell_log`): a seed is a third to a fifth of the cell, so it fits in one session on
the machine that holds its checkpoints.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sicm_jax import provenance
from sicm_jax.config import PAPER_EPOCHS, TrainConfig

EXPERIMENTS_DIR = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"
)
PAPER_SEEDS = 5

# Test success is logged in float32, where k/80 lands below the exact fraction for some k
# (72/80 = 0.9 is 0.89999998, 76/80 = 0.95 is 0.94999999), and a mean over seeds of such
# values can too ((77 + 77 + 80) / 240 = 0.975 comes out 0.97499999). A fraction of n test
# episodes moves in steps of 1/n, far above this, so the tolerance absorbs rounding only.
SUCCESS_TOLERANCE = 1e-6


def reaches(success: float, threshold: float) -> bool:
    """Whether a logged test success (float32, or a mean of float32s) reaches
    `threshold`, up to rounding (`SUCCESS_TOLERANCE`)."""
    return success >= threshold - SUCCESS_TOLERANCE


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


def shard_run(run: dict[str, Any], k: int) -> dict[str, Any]:
    """Seed k of a run as a run of its own: its key is the one the whole run gives seed
    k (seed + k, `sicm_jax.train.seed_keys`), so it computes what that seed computes in
    the whole run, up to rounding. No stop rule: it watches the mean over seeds, which
    one seed alone cannot see, so `merge_shard_logs` applies it afterwards."""
    return {**run, "seed": run.get("seed", 0) + k, "seeds": 1}


def shard_dir(root: str, run: dict[str, Any], k: int) -> str:
    return os.path.join(run_dir(root, run), f"seed{k}")


def is_sharded(root: str, run: dict[str, Any]) -> bool:
    """Whether the cell runs by seed (its first seed has a directory of its own)."""
    return os.path.isdir(shard_dir(root, run, 0))


def stop_message(rows: list[dict[str, Any]], threshold: float, patience: int) -> str | None:
    """Why a run stops after these rows (the threshold held `patience` consecutive test
    rounds, mean over seeds), or None: the text the runner logs as the last row's `stopped`."""
    i = held_threshold(rows, threshold, patience)
    if i is None:
        return None
    episodes, _ = test_rounds(rows)
    return (
        f"mean test success >= {threshold} for {patience} consecutive test rounds "
        f"(from {int(episodes[i - patience + 1])} to {int(episodes[i])} training episodes)"
    )


_SHARED_FIELDS = ("epoch", "episodes", "env_steps")  # the same in every seed's row


def _merge_rows(parts: list[dict[str, Any]]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for key, value in parts[0].items():
        values = [p.get(key) for p in parts]
        if key in _SHARED_FIELDS:
            if len(set(values)) != 1:
                raise ValueError(f"the seeds' logs disagree on {key!r}: {values}")
            row[key] = value
        elif key == "tests":
            rounds = [[t["episodes"] for t in v] for v in values]
            if any(r != rounds[0] for r in rounds):
                raise ValueError(f"the seeds' test rounds differ in epoch {parts[0]['epoch']}")
            row[key] = [
                {
                    "episodes": t["episodes"],
                    "test_success": [s for v in values for s in v[i]["test_success"]],
                }
                for i, t in enumerate(value)
            ]
        elif key == "test_success_mean":
            continue  # recomputed below, over all the seeds
        elif key == "wall_time_s":  # the seeds ran one after another
            row[key] = float(sum(values))
        elif key == "env_steps_per_s":  # all seeds' env steps over their summed wall time
            walls = [p["wall_time_s"] for p in parts]
            row[key] = float(sum(r * w for r, w in zip(values, walls)) / sum(walls))
        elif isinstance(value, list):  # a per-seed metric
            row[key] = [x for v in values for x in v]
        else:
            raise ValueError(f"cannot merge the seeds' field {key!r} ({value!r})")
    row["test_success_mean"] = float(np.mean(row["test_success"]))
    order = list(parts[0])  # the key order of the runner's rows
    return {k: row[k] for k in order if k in row}


def merge_shard_logs(
    logs: list[dict[str, Any]], stop_at_success: float | None = None, stop_patience: int = 2
) -> dict[str, Any]:
    """One run's log from its seeds' logs (`read_log` of each `shard_run`, in seed
    order): the epochs every seed has, each per-seed field in seed order, the test
    rounds merged, wall times summed (the seeds ran one after another), and the stop rule
    checked after each epoch as the runner checks it, the log ending where a run of all
    the seeds together would have stopped."""
    if not logs:
        raise ValueError("no seed logs to merge")
    config = dict(logs[0]["config"])
    for k, log in enumerate(logs):
        c = log["config"]
        if (
            c["seeds"] != 1
            or c["seed"] != config["seed"] + k
            or {**c, "seed": config["seed"]} != config
        ):
            raise ValueError(
                f"seed log {k} is not a one-seed run of the first's config, seed + {k}"
            )
    config.update(seeds=len(logs), stop_at_success=stop_at_success, stop_patience=stop_patience)
    rows: list[dict[str, Any]] = []
    for parts in zip(*(log["rows"] for log in logs)):
        rows.append(_merge_rows(list(parts)))
        stopped = stop_at_success is not None and stop_message(rows, stop_at_success, stop_patience)
        if stopped:
            rows[-1]["stopped"] = stopped
            break
    return {"config": config, "rows": rows}


def _has_run_its_epochs(log: dict[str, Any] | None) -> bool:
    return log is not None and log["rows"][-1]["epoch"] >= log["config"]["epochs"]


def seeds_done(root: str, run: dict[str, Any]) -> int:
    """How many seeds of a cell run by seed have run their epochs."""
    seeds = run_config(run).seeds
    return sum(_has_run_its_epochs(read_log(shard_dir(root, run, k))) for k in range(seeds))


def write_cell_log(root: str, run: dict[str, Any], stop: dict[str, Any]) -> bool:
    """Once every seed of a cell run by seed has run its epochs, write the cell's
    config.json, metrics.jsonl and env.json from theirs (`merge_shard_logs`, `stop`:
    `stop_options`), where Table I and the figures read a run, and starts.jsonl, every
    seed's starts tagged with its seed; False while any has not."""
    seeds = run_config(run).seeds
    logs = [read_log(shard_dir(root, run, k)) for k in range(seeds)]
    if not all(map(_has_run_its_epochs, logs)):
        return False
    envs = set()
    for k in range(seeds):
        with open(os.path.join(shard_dir(root, run, k), "env.json")) as f:
            envs.add(f.read())
    if len(envs) != 1:
        raise ValueError(f"the seeds of {run_dir(root, run)} ran on different env physics")
    cell = merge_shard_logs(logs, **stop)
    out = run_dir(root, run)
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(cell["config"], f, indent=2)
    with open(os.path.join(out, "metrics.jsonl"), "w") as f:
        f.writelines(json.dumps(row) + "\n" for row in cell["rows"])
    with open(os.path.join(out, "env.json"), "w") as f:
        f.write(envs.pop())
    starts = [
        {"seed": cell["config"]["seed"] + k, **line}
        for k in range(seeds)
        for line in provenance.read_starts(shard_dir(root, run, k))
    ]
    if starts:  # where each seed computed (runs from before starts.jsonl have none)
        with open(os.path.join(out, provenance.STARTS_FILE), "w") as f:
            f.writelines(json.dumps(line) + "\n" for line in starts)
    return True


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
        if reaches(s, threshold):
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
        held = held + 1 if reaches(float(s), threshold) else 0
        if held >= patience:
            return i
    return None


def plateau(rows: list[dict[str, Any]], first: int, last: int) -> dict[str, Any] | None:
    """Mean test success over the test rounds held between `first` and `last` training
    episodes (both included): each seed's mean, and their mean and std (numpy's, ddof=0,
    as the curves' shading). A number for where curves run level, which the first
    crossings do not describe. None if no round falls in the range."""
    episodes, success = test_rounds(rows)
    inside = (episodes >= first) & (episodes <= last)
    if not inside.any():
        return None
    per_seed = success[inside].mean(axis=0)
    return {
        "rounds": int(inside.sum()),
        "from_episodes": int(episodes[inside][0]),
        "to_episodes": int(episodes[inside][-1]),
        "per_seed": [float(s) for s in per_seed],
        "mean": float(per_seed.mean()),
        "std_over_seeds": float(per_seed.std()),
    }


def summary(
    name: str,
    rows: list[dict[str, Any]],
    thresholds: Sequence[float] = (),
    plateaus: Sequence[Sequence[int]] = (),
) -> str:
    """A run's final test success per seed, then a line per threshold
    (`crossings_line`) and per episode range (`plateau_line`): what the curve scripts
    print under a plot."""
    final = rows[-1]["test_success"]
    lines = [
        f"{name}: {rows[-1]['episodes']:,} episodes, final test success "
        f"{np.mean(final):.3f} +- {np.std(final):.3f} over {len(final)} seeds "
        f"({' / '.join(f'{100 * s:.0f}' for s in final)}%)"
    ]
    lines += [f"  {crossings_line(rows, t)}" for t in thresholds]
    lines += [f"  {plateau_line(rows, a, b)}" for a, b in plateaus]
    return "\n".join(lines)


def crossings_line(rows: list[dict], threshold: float, patience: int = 2) -> str:
    """The first test round (training episodes before it) at which each seed, and the
    mean over seeds, reached `threshold`, and the round at which the mean had held it
    for `patience` rounds running (the stop rule, `held_threshold`); "never" within
    the logged rounds."""
    name = lambda e: "never" if e is None else f"{int(e):,}"  # noqa: E731
    seeds = " / ".join(name(e) for e in seed_crossings(rows, threshold))
    mean = name(episodes_to_threshold(rows, threshold))
    stop = held_threshold(rows, threshold, patience)
    held = (
        f"never held {patience} rounds running"
        if stop is None
        else f"held {patience} rounds running first at {name(test_rounds(rows)[0][stop])}"
    )
    return f">= {100 * threshold:g}%: per seed {seeds}; mean over seeds {mean}, {held}"


def plateau_line(rows: list[dict], first: int, last: int) -> str:
    """Mean test success over the test rounds between `first` and `last` episodes."""
    level = plateau(rows, first, last)
    if level is None:
        return f"{first:,}-{last:,} episodes: no test round"
    seeds = " / ".join(f"{100 * s:.1f}" for s in level["per_seed"])
    rounds = f"{level['rounds']} test round" + ("s" if level["rounds"] > 1 else "")
    return (
        f"{first:,}-{last:,} episodes: mean test success {100 * level['mean']:.1f}% "
        f"+- {100 * level['std_over_seeds']:.1f} over seeds ({seeds}%), "
        f"{rounds} at {level['from_episodes']:,}-{level['to_episodes']:,}"
    )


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
