"""A real training run on disk: all seeds in one program (`train.over_seeds`), a
progress bar, per-epoch metrics (JSONL) next to the resolved config, orbax checkpoints
every epoch, automatic resume, and the exported policies at the end. The CLI
(`sicm_jax.run`) and the benchmark scripts are thin layers over `run`.

Layout of `out_dir`:
    config.json        the resolved TrainConfig (what ran, every default filled in)
    env.json           the env's fingerprint and settings: a resume on other physics
                       (an edited scene XML, another sim_dt) is refused
    starts.jsonl       one line per start or resume: when, from where in the run, on
                       which CPU and devices, with which code, packages and XLA flags
                       (sicm_jax.provenance; a run rounds per machine kind)
    metrics.jsonl      one line per finished epoch, per-seed values as lists; `tests`
                       lists the epoch's test rounds (one per test_every cycles) with the
                       training episodes before each; `stopped` (last line) says why a
                       run with stop_at_success ended
    checkpoints/       orbax steps, one per epoch: the last keep_checkpoints (2) and the
                       best by mean test success are kept
    partial_epoch/     Ctrl-C's checkpoint inside an epoch, until that epoch is saved
    tensorboard/       TensorBoard events mirroring metrics.jsonl (tensorboard=true)
    policy_seed{k}.npz/.json   exported actor + normaliser per seed (sicm_jax.export)
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from envs import parallel
from sicm_jax import distributed, experiments, export, program_cache, provenance, run_dir
from sicm_jax.checkpoint import Checkpointer, PartialEpoch, best_epoch
from sicm_jax.cli import RunInterrupted
from sicm_jax.config import TrainConfig
from sicm_jax.experiments import stop_message
from sicm_jax.tensorboard_log import TensorBoardLog
from sicm_jax.train import (
    Trainer,
    TrainState,
    make_train,
    over_seeds,
    with_replay,
    without_replay,
)

# Fault injection for the resume tests: exit abruptly after this many cycle chunks.
CRASH_ENV = "SICM_CRASH_AFTER_CHUNKS"
KILL_ENV = "SICM_KILL_DURING"
# benchmarks/compile_time.py: write wall-clock times of the run's milestones (JSON) here.
TIMINGS_ENV = "SICM_TIMINGS"


@dataclasses.dataclass
class RunResult:
    out_dir: str
    config: TrainConfig
    history: list[dict[str, Any]]
    policies: list[str]
    stopped: str | None = None  # why a run with stop_at_success ended
    checkpoints_lost: bool = False  # finished before, its checkpoints no longer on disk


def pin_start(config: TrainConfig, out_dir: str, resuming: bool) -> TrainConfig:
    """The config with what is fixed when a run starts filled in: PER's beta horizon
    (`per_beta_updates`) is the run's planned length when it starts, and stays that on
    every resume, also one that extends `epochs`."""
    if config.per_beta_updates is not None:
        return config
    old = run_dir.saved_config(out_dir) if resuming else None
    if old is not None and old.per_beta_updates is not None:
        return dataclasses.replace(config, per_beta_updates=old.per_beta_updates)
    return dataclasses.replace(config, per_beta_updates=config.beta_updates)


def _record_start(out_dir: str, epoch: int, cycle: int) -> None:
    """A starts.jsonl line for this start (sicm_jax.provenance), and a note on stderr
    when the run resumes where it rounds differently from its last start."""
    kinds = collections.Counter((d.platform, d.device_kind) for d in jax.devices())
    devices = [{"platform": p, "kind": k, "count": n} for (p, k), n in kinds.items()]
    record = provenance.start_record(epoch, cycle, devices, jax.process_count())
    starts = provenance.read_starts(out_dir)
    note = provenance.resume_note(starts[-1] if starts else None, record)
    if note and epoch + cycle > 0:
        print(note, file=sys.stderr)
    provenance.append_start(out_dir, record)


def _check_same_env(out_dir: str, env: Any, saved: bool, verbose: bool) -> dict[str, Any]:
    """The env record of this run (`env.json`: the env's fingerprint and settings), after
    checking that a run which saved anything resumes on the physics it started on: an
    edited scene XML or other env settings would otherwise mix two envs in one run."""
    env = env.unwrapped
    record = {"fingerprint": env.fingerprint(), "config": dataclasses.asdict(env.config)}
    record = json.loads(json.dumps(record))  # tuples as lists, as read back
    path = os.path.join(out_dir, "env.json")
    if not saved:
        return record
    try:
        with open(path) as f:
            old = json.load(f)
    except FileNotFoundError:
        if verbose:
            print(
                f"note: {out_dir} started before runs recorded their env (env.json); "
                f"recording today's ({record['fingerprint']}) without a check",
                file=sys.stderr,
            )
        return record
    if old.get("fingerprint") != record["fingerprint"]:
        changed = sorted(
            k for k, v in record["config"].items() if old.get("config", {}).get(k) != v
        )
        what = f"its settings {', '.join(changed)}" if changed else "its model: envs/xmls or MuJoCo"
        raise ValueError(
            f"{out_dir} holds a run on other env physics: env fingerprint "
            f"{old.get('fingerprint')} when it started, {record['fingerprint']} now ({what} "
            "changed); resume it with the code it started on, or choose another out_dir"
        )
    return record


def count_compiled_chunk(bar: tqdm, n: int) -> None:
    """Count the first chunk, whose time is mostly compilation, on a bar that said
    "compiling": without a rate from it, and with the ETA timed from now, so the bar
    never shows an estimate made from the compile time."""
    if bar.disable:
        return
    bar.n += n
    bar.initial = bar.last_print_n = bar.n
    bar.start_t = bar.last_print_t = bar._time()
    bar.set_postfix_str("")


@contextlib.contextmanager
def uncounted(bar: tqdm):
    """Time the bar leaves out of its rate and ETA: a program's first call in this
    process (its compilation, tens of seconds cold; the test round's and the epoch
    end's come after the first chunk), shown as "compiling" meanwhile; the bar's
    elapsed time then counts the rest alone, as after the first chunk."""
    if bar.disable:
        yield
        return
    postfix = bar.postfix or ""
    bar.set_postfix_str("compiling")
    t = bar._time()
    try:
        yield
    finally:
        dt = bar._time() - t
        bar.start_t += dt  # the rate: cycles over elapsed time without this interval
        bar.last_print_t += dt  # ...and its smoothed form: over updates without it
        bar.set_postfix_str(postfix)


class _Interrupt:
    """The first Ctrl-C (SIGINT) or SIGTERM asks the run to stop at the next chunk
    boundary, where it saves. A second Ctrl-C interrupts at once; more SIGTERMs do not
    (a scheduler may send one to every process and a launcher forward another: the save
    must still happen, and a scheduler that will not wait sends SIGKILL). Only in the
    main thread (signal handlers live there)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None  # the first signal received
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame):
        if self.requested:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            return
        self.signum = signum
        how = "Ctrl-C again" if signum == signal.SIGINT else "Ctrl-C"
        name = signal.Signals(signum).name
        print(
            f"\n{name}: stopping at the next chunk boundary ({how} to abort now)", file=sys.stderr
        )

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _kill_point(epoch: int) -> str | None:
    """`SICM_KILL_DURING=metrics:E` or `checkpoint:E`: where to SIGKILL this process in
    epoch E (crash-consistency tests); None otherwise."""
    spec = os.environ.get(KILL_ENV, "")
    if ":" not in spec:
        return None
    where, _, at = spec.partition(":")
    return where if at.isdigit() and int(at) == epoch else None


def _read_history(path: str, upto_epoch: int, verbose: bool = True) -> list[dict[str, Any]]:
    """Metric lines of epochs <= upto_epoch; later lines (written before a crash that
    lost their checkpoint) are dropped and recomputed identically on resume. A torn
    last line (a kill during its write) is dropped too; a damaged line before the last
    is an error (the file was edited or corrupted, not cut short)."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        lines = [line for line in f.read().split("\n") if line.strip()]
    rows = []
    for i, line in enumerate(lines):
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or not isinstance(row.get("epoch"), int):
                raise ValueError("not an epoch record")
        except ValueError:
            if i == len(lines) - 1:
                if verbose:
                    print(
                        f"{path}: dropping a torn last line (a write was cut short)",
                        file=sys.stderr,
                    )
                break
            raise ValueError(
                f"{path} line {i + 1} is not a metrics record; fix or move the file"
            ) from None
        rows.append(row)
    return [r for r in rows if r["epoch"] <= upto_epoch]


def _write_atomic(path: str, text: str) -> None:
    """Write, flush to disk, then rename: a reader sees the old file or the new one."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_history(path: str, rows: list[dict[str, Any]]) -> None:
    _write_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


def _chunk_sizes(n_cycles: int, chunk: int) -> list[int]:
    sizes = [chunk] * (n_cycles // chunk)
    return sizes + ([n_cycles % chunk] if n_cycles % chunk else [])


def epoch_plan(n_cycles: int, test_every: int, chunk: int) -> list[list[int]]:
    """An epoch as test rounds, each a list of jitted chunks of <= chunk cycles: the
    cycles between two test rounds are split into chunks, never across a round."""
    return [_chunk_sizes(test_every, chunk) for _ in range(n_cycles // test_every)]


def epoch_row(metrics: dict[str, np.ndarray], wall: float, seeds: int) -> dict[str, Any]:
    """One metrics.jsonl line from the vmapped epoch metrics ([seed] arrays; the test
    rounds' [seed, round] arrays become the `tests` list)."""
    per_seed = lambda k: [float(v) for v in np.asarray(metrics[k]).reshape(seeds)]  # noqa: E731
    row: dict[str, Any] = {
        "epoch": int(np.asarray(metrics["epoch"]).reshape(-1)[0]),
        "episodes": int(np.asarray(metrics["episodes"]).reshape(-1)[0]),
        "env_steps": int(np.asarray(metrics["env_steps"]).reshape(-1)[0]),
    }
    rounds = np.asarray(metrics["round_test_success"]).reshape(seeds, -1)
    round_eps = np.asarray(metrics["round_episodes"]).reshape(seeds, -1)[0]
    for k in sorted(metrics):
        if k not in row and not k.startswith("round_"):
            row[k] = per_seed(k)
    row["tests"] = [
        {"episodes": int(e), "test_success": [float(v) for v in rounds[:, i]]}
        for i, e in enumerate(round_eps)
    ]
    row["test_success_mean"] = float(np.mean(row["test_success"]))
    row["wall_time_s"] = wall
    return row


def _saved_allocation(trainer: Trainer, saved: int) -> Trainer:
    """A trainer whose replay allocation is `saved` episode slots (a state saved by a
    run planned for other epochs), to restore into."""
    if saved == trainer.local_capacity:
        return trainer
    resized = Trainer(trainer.config, trainer.env, capacity=saved)
    resized.store_programs = trainer.store_programs  # same env; the key has the capacity
    return resized


def _resume_allocation(trainer: Trainer, saved: int) -> Trainer:
    """The trainer a resumed run continues with: epochs lowered since the state was
    saved keep its larger allocation; raised ones grow it (Trainer.grow, exact)."""
    return _saved_allocation(trainer, saved) if saved > trainer.local_capacity else trainer


def _restore(trainer: Trainer, ckpt: Checkpointer, epoch: int) -> TrainState:
    """The checkpoint of `epoch` as saved: its buffer may be allocated for fewer epochs
    than `trainer`'s (a run extended since), so restore into that allocation."""
    like = _saved_allocation(trainer, ckpt.buffer_capacity(epoch))
    return ckpt.restore(epoch, like.init_seeds())


def load_state(trainer: Trainer, out_dir: str, epoch: int | None = None) -> tuple[TrainState, int]:
    """The seeds-stacked training state that the run in `out_dir` checkpointed at
    `epoch` (default: its last complete checkpoint), and that epoch. Its replay buffer
    has the allocation it was saved with."""
    ckpt = Checkpointer(os.path.join(out_dir, "checkpoints"))
    try:
        epoch = ckpt.latest_epoch() if epoch is None else epoch
        if epoch is None:
            raise FileNotFoundError(f"{out_dir} has no complete checkpoint yet")
        return _restore(trainer, ckpt, epoch), epoch
    finally:
        ckpt.close()


def policy_path(out_dir: str, seed: int) -> str:
    """Where a run exports a seed's policy (`.npz` and `.json` beside each other)."""
    return os.path.join(out_dir, f"policy_seed{seed}")


def _finished_without_checkpoints(
    out_dir: str, config: TrainConfig, metrics_path: str, start: int
) -> RunResult | None:
    """A run whose metrics.jsonl goes on past its latest checkpoint by more than the one
    epoch a crash while saving can leave (checkpoints are saved synchronously, right
    after each metrics line) has lost its checkpoints: a fresh clone of a repository
    that commits the logs but not the checkpoints, or a deleted folder. Resuming would
    drop those epochs and train them again, so: a run the log shows finished (its
    planned epochs, or stopped at its threshold) is returned as it is, nothing rewritten;
    an unfinished one is refused, with what to do. None when the checkpoints are there."""
    recorded = _read_history(metrics_path, sys.maxsize, verbose=False)
    if not recorded or recorded[-1]["epoch"] <= start + 1:
        return None
    config = pin_start(config, out_dir, resuming=True)
    run_dir.check_same_run(out_dir, config)
    last = recorded[-1]["epoch"]
    stopped = stop_reason(recorded, config)  # by today's rule, as a resume decides it
    if stopped or last >= config.epochs:
        policies = [policy_path(out_dir, config.seed + k) for k in range(config.seeds)]
        policies = [p for p in policies if os.path.exists(p + ".npz")]
        return RunResult(
            out_dir=out_dir,
            config=config,
            history=recorded,
            policies=policies,
            stopped=stopped,
            checkpoints_lost=True,
        )
    where = f"its checkpoints stop at epoch {start}" if start else "it has no checkpoints"
    raise ValueError(
        f"{metrics_path} records epochs up to {last} but {where} (a copy of the logs "
        f"without the checkpoints, such as a fresh clone, or a deleted folder), so the run "
        f"cannot resume and going on would train those epochs again over their log; to "
        f"start it again, move {out_dir} (or its metrics.jsonl) away"
    )


def stop_reason(history: list[dict[str, Any]], config: TrainConfig) -> str | None:
    """Why the run should stop now (stop_at_success held for stop_patience consecutive
    test rounds), or None."""
    if config.stop_at_success is None:
        return None
    return stop_message(history, config.stop_at_success, config.stop_patience)


def run(
    config: TrainConfig,
    out_dir: str,
    *,
    quiet: bool = False,
    chunk_cycles: int = 5,
    export_policies: bool = True,
    keep_checkpoints: int = 2,
    tensorboard: bool = False,
    progress_fn: Callable[[int, dict[str, Any]], None] | None = None,
) -> RunResult:
    """Train (or resume) `config` in `out_dir`. Deterministic given the config's seed:
    a run interrupted at any point and re-run with the same arguments ends in the same
    state as an uninterrupted one.

    `keep_checkpoints`: epochs kept on disk, the last ones, besides the best by test.
    `tensorboard`: also write TensorBoard events (`out_dir/tensorboard`).
    `progress_fn(episodes, row)`: called after each epoch is saved, with its training
    episodes so far and its metrics.jsonl row (brax's `progress_fn(num_steps, metrics)`);
    on resume, first once per epoch already run, so a live plot shows the whole run."""
    milestones = {"run_start": time.time()}
    config = config.resolve()
    parallel.worker_devices(config.n_workers)  # enough devices: checked before any write
    # Several processes (sicm_jax.distributed) run this same function; process 0 writes
    # the files, orbax writes checkpoints from all of them.
    primary = distributed.is_primary()
    run_dir.check_usable(out_dir)
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as e:
        raise ValueError(f"cannot create out_dir {out_dir}: {e.strerror}") from None
    run_dir.check_usable(out_dir)  # now a directory: one this process may write in
    ckpt = Checkpointer(os.path.join(out_dir, "checkpoints"), keep=keep_checkpoints)
    start = ckpt.latest_epoch() or 0
    metrics_path = os.path.join(out_dir, "metrics.jsonl")
    try:
        finished = _finished_without_checkpoints(out_dir, config, metrics_path, start)
    except ValueError:
        ckpt.close()
        raise
    if finished is not None:
        ckpt.close()
        if primary:
            print(summary(finished))
        return finished
    config = pin_start(config, out_dir, resuming=start > 0)
    partial = PartialEpoch(os.path.join(out_dir, "partial_epoch"))
    try:
        # Nothing has run yet (no checkpoint): what is fixed at the start is decided anew.
        ignore = frozenset() if start else run_dir.PINNED_AT_START
        run_dir.check_same_run(out_dir, config, ignore=ignore)
        trainer = make_train(config).trainer
        saved = bool(start) or partial.position() is not None
        env_record = _check_same_env(out_dir, trainer.env, saved, verbose=primary)
    except ValueError:
        ckpt.close()
        raise
    history = _read_history(metrics_path, start, verbose=primary)
    distributed.barrier("read the run directory")  # before process 0 rewrites it
    if primary:
        _write_atomic(os.path.join(out_dir, "config.json"), json.dumps(config.to_dict(), indent=2))
        _write_atomic(os.path.join(out_dir, "env.json"), json.dumps(env_record, indent=2))

    stopped = stop_reason(history, config)
    if stopped and "stopped" not in history[-1]:
        history[-1]["stopped"] = stopped
    if primary:
        _write_history(metrics_path, history)

    chunk = max(1, min(chunk_cycles, config.test_every))
    resume_at = partial.position()
    if resume_at is not None and (
        resume_at.get("epoch") != start + 1
        or resume_at.get("chunk_cycles") != chunk
        or stopped
        or start >= config.epochs
    ):  # older than the last epoch checkpoint, cut into other chunks, or not to run
        if primary:
            partial.clear()
        resume_at = None
    parts0: list = []
    tests0: list = []
    if resume_at is not None:  # Ctrl-C saved the state inside epoch start + 1
        saved = resume_at["capacity"]
        like = _saved_allocation(trainer, saved)
        trainer = _resume_allocation(trainer, saved)
        state, parts0, tests0 = partial.restore(like.init_seeds())
        parts0, tests0 = trainer.replicate(parts0), trainer.replicate(tests0)
        state = trainer.grow(state)
    elif start:
        trainer = _resume_allocation(trainer, ckpt.buffer_capacity(start))
        state = trainer.grow(_restore(trainer, ckpt, start))
    else:
        state = trainer.init_seeds()
    if resume_at is not None and primary:
        print(
            f"resuming {out_dir} in epoch {start + 1} after cycle {resume_at['cycles']} of "
            f"{config.n_cycles} (the checkpoint Ctrl-C saved)",
            file=sys.stderr,
        )
    elif start and not stopped and start < config.epochs and primary:
        print(f"resuming {out_dir} after epoch {start}", file=sys.stderr)
    if primary and not stopped and start < config.epochs:
        _record_start(out_dir, start, resume_at["cycles"] if resume_at else 0)
    board = TensorBoardLog(out_dir, history, config.seed) if tensorboard and primary else None
    if progress_fn is not None:
        for row in history:
            progress_fn(row["episodes"], row)

    plan = epoch_plan(config.n_cycles, config.test_every, chunk)
    sizes = {n for chunks in plan for n in chunks}
    # jitted, their traces kept on disk: a resume or the next run skips the tracing
    cycle_fns = {
        n: trainer.program(f"cycles_{n}", over_seeds(lambda s, n=n: trainer.cycles(s, n)))
        for n in sizes
    }
    # the test round and the epoch's end never read the replay buffer: their programs
    # take the state without it, so a run extended to more epochs (a grown buffer)
    # compiles only its cycle programs again
    test_fn = trainer.program("test", over_seeds(trainer.test), reads_replay=False)
    end_fn = trainer.program("end_epoch", over_seeds(trainer.end_epoch), reads_replay=False)
    crash_after = int(os.environ.get(CRASH_ENV, "0"))
    chunks_done = 0
    called: set[str] = set()  # programs called in this process (the first call compiles)

    def compiling(name: str):
        """Around a program's call: its first in this process is left out of the bar's
        rate (the first chunk's is counted by count_compiled_chunk instead)."""
        first = name not in called
        called.add(name)
        return uncounted(bar) if first and chunks_done else contextlib.nullcontext()

    skip = resume_at["chunks"] if resume_at else 0
    chunk_sizes = [n for chunks in plan for n in chunks]  # the epoch's chunks, in order

    bar = tqdm(
        total=config.epochs * config.n_cycles,
        initial=start * config.n_cycles + sum(chunk_sizes[:skip]),
        disable=quiet or not primary,
        unit="cycle",
        desc=f"{config.env} {config.method} x{config.seeds}",
        dynamic_ncols=True,
    )
    if not bar.disable:
        bar.set_postfix_str("compiling")
    interrupt = _Interrupt()
    try:
        for epoch in range(start + 1, (config.epochs if not stopped else start) + 1):
            t0 = time.perf_counter()
            if epoch == start + 1 and resume_at is not None:
                parts, tests, wall0 = parts0, tests0, resume_at["wall_time_s"]
            else:
                parts, tests, wall0, skip = [], [], 0.0, 0
            index = 0  # of the chunk in this epoch
            for r, chunks in enumerate(plan):  # one test round after each group of chunks
                for n in chunks:
                    index += 1
                    if index <= skip:  # ran before the Ctrl-C this run resumes from
                        continue
                    with compiling(f"cycles_{n}"):
                        state, m = cycle_fns[n](state)
                    if chunks_done == 0:  # programs loaded, the first cycle dispatched
                        milestones["first_cycle_start"] = time.time()
                    parts.append(m)
                    jax.block_until_ready(m)
                    chunks_done += 1
                    if chunks_done == 1:
                        milestones["first_cycle"] = time.time()
                        count_compiled_chunk(bar, n)
                    else:
                        bar.update(n)
                    if crash_after and chunks_done >= crash_after:
                        os._exit(3)  # simulated crash: no cleanup, nothing flushed
                    # every process stops at the same chunk, wherever the Ctrl-C arrived
                    if distributed.any_process(interrupt.requested):
                        bar.close()
                        ckpt.close()
                        done = sum(chunk_sizes[:index])
                        position = {
                            "epoch": epoch,
                            "chunks": index,
                            "cycles": done,
                            "tests": len(tests),
                            "wall_time_s": wall0 + time.perf_counter() - t0,
                            "chunk_cycles": chunk,
                        }
                        partial.save(position, state, parts, tests, write_files=primary)
                        # a process the signal did not reach stops as its peers do, by SIGINT's code
                        signum = interrupt.signum or signal.SIGINT
                        raise RunInterrupted(out_dir, epoch, done, config.n_cycles, signum)
                if r < len(tests):  # this round's test ran before the Ctrl-C
                    continue
                with compiling("test"):
                    state, test = _without_replay_call(test_fn, state)
                tests.append(test)
            cycles = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=1), *parts)
            tests = jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *tests)  # [seed, round]
            with compiling("end_epoch"):
                state, metrics = _without_replay_call(end_fn, state, cycles, tests)
            metrics = jax.tree.map(np.asarray, metrics)
            row = epoch_row(metrics, wall0 + time.perf_counter() - t0, config.seeds)
            # env steps of this epoch's training episodes, all seeds, per second of wall time
            row["env_steps_per_s"] = (
                config.seeds * config.episodes_per_epoch * trainer.horizon / row["wall_time_s"]
            )
            history.append(row)
            stopped = stop_reason(history, config)
            if stopped:
                row["stopped"] = stopped
            line = json.dumps(row) + "\n"
            kill = _kill_point(row["epoch"])
            # metrics first, then the checkpoint (see _read_history)
            if primary:
                with open(metrics_path, "a") as f:
                    if kill == "metrics":  # a real SIGKILL half-way through the append (tests)
                        f.write(line[: len(line) // 2])
                        f.flush()
                        os.kill(os.getpid(), signal.SIGKILL)
                    f.write(line)
                    f.flush()
                    os.fsync(f.fileno())
            if kill == "checkpoint":  # SIGKILL while orbax writes this epoch (tests)
                threading.Timer(0.02, os.kill, (os.getpid(), signal.SIGKILL)).start()
            milestones.setdefault("first_epoch", time.time())
            ckpt.save(row["epoch"], state, best=best_epoch(history))
            if primary:
                partial.clear()
            if board is not None:
                board.write(row)
            bar.set_postfix(
                test_success=f"{row['test_success_mean']:.2f}",
                steps_s=f"{row['env_steps_per_s']:,.0f}",
            )
            if progress_fn is not None:
                progress_fn(row["episodes"], row)
            if stopped:
                break
    finally:
        interrupt.restore()
        if board is not None:
            board.close()
    bar.close()
    ckpt.close()

    policies = []
    if export_policies:
        # the replicated parts only (not the workers' buffers), read on the host: the
        # same in every process
        host = jax.tree.map(np.asarray, state.replace(buffer=None, tree=None))
        for k in range(config.seeds):
            path = policy_path(out_dir, config.seed + k)
            if primary:
                seed_state = jax.tree.map(lambda x, k=k: x[k], host)
                export.write(path, trainer.policy_params(seed_state), config, trainer.env)
            policies.append(path)
    result = RunResult(
        out_dir=out_dir, config=config, history=history, policies=policies, stopped=stopped
    )
    if history and primary:
        print(summary(result))
    if os.environ.get(TIMINGS_ENV) and primary:
        milestones["end"] = time.time()
        milestones["programs_traced"] = program_cache.traced_count()
        _write_atomic(os.environ[TIMINGS_ENV], json.dumps(milestones))
    return result


def _without_replay_call(program, state: TrainState, *args):
    """`program` (made with `reads_replay=False`) on `state` without its replay buffer,
    its returned state given the buffer back: (state, metrics)."""
    light, metrics = program(without_replay(state), *args)
    return with_replay(light, state), metrics


def summary(result: RunResult) -> str:
    """What a finished run made: final and best test success per seed, where its
    metrics, checkpoints and policies are, and the command that deploys one."""
    from envs.registry import gym_id

    c, out, last = result.config, result.out_dir, result.history[-1]
    final = last["test_success"]
    curves = np.array([r["test_success"] for r in result.history])  # [epoch, seed]
    best = curves.max(axis=0)
    # the later epoch of a tie, as the checkpoint kept as best (checkpoint.best_epoch)
    best_at = len(curves) - np.argmax(curves[::-1] == best, axis=0)
    kept = best_epoch(result.history)
    checkpoints = (
        "none on disk (the run finished before; its log and policies are all that is here)"
        if result.checkpoints_lost
        else f"{os.path.join(out, 'checkpoints')} (the last ones and epoch {kept}, the best "
        f"by mean test success: python -m sicm_jax.export {out} --epoch {kept})"
    )
    lines = [
        f"{c.env} {c.method} seeds={c.seeds}: epoch {last['epoch']}, test success "
        f"{last['test_success_mean']:.3f} ({out})"
        + (f"; stopped: {result.stopped}" if result.stopped else ""),
        "  test success per seed: final "
        + " ".join(f"{v:.2f}" for v in final)
        + "; best "
        + " ".join(f"{v:.2f} (epoch {e})" for v, e in zip(best, best_at)),
        f"  metrics: {os.path.join(out, 'metrics.jsonl')}; checkpoints: {checkpoints}",
    ]
    if result.policies:
        lines.append("  policies: " + ", ".join(p + ".npz/.json" for p in result.policies))
        lines.append(
            f"  deploy: python -m sicm_jax.deploy {result.policies[0]} "
            f"env={gym_id(c.env)} episodes=50"
        )
    return "\n".join(lines)


def run_or_report(config: TrainConfig, out_dir: str, quiet: bool = False) -> bool:
    """`run` for campaign scripts with many runs: a run refused for what its out_dir holds
    (another config, other env physics) prints its one-line reason and returns False,
    so the other runs go on; any other failure raises."""
    try:
        run(config, out_dir, quiet=quiet)
    except ValueError as e:
        print(f"error: {e}; skipped", file=sys.stderr)
        return False
    return True


def run_cell(
    cell: dict[str, Any],
    stop: dict[str, Any],
    root: str,
    quiet: bool = False,
    by_seed: bool = False,
    only_seeds: Sequence[int] | None = None,
) -> bool:
    """One cell of an experiment grid (`cell`: an experiments/*.json run, `stop`: its
    `stop_options`) through `run_or_report`: all its seeds in one run, or, with `by_seed`
    or once the cell has a seed's directory, each seed alone (`experiments.shard_run`),
    one after another, the cell's log written from theirs once all have finished. Why by
    seed: the checkpoints live only on the machine that ran them, and a session may come
    up on another, so a cell lost with its machine costs all its seeds, one by seed one.
    `only_seeds` (implies by seed) runs just those seeds now. False if a run was refused
    (the others still ran)."""
    out_dir = experiments.run_dir(root, cell)
    sharded = experiments.is_sharded(root, cell)
    n_seeds = experiments.run_config(cell).seeds
    if only_seeds is not None:
        by_seed = True
        bad = [k for k in only_seeds if not 0 <= k < n_seeds]
        if bad:
            raise ValueError(f"{out_dir} has seeds 0-{n_seeds - 1}, not {bad}")
    if not (by_seed or sharded):
        return run_or_report(experiments.run_config({**cell, **stop}), out_dir, quiet)
    if not sharded and os.path.exists(os.path.join(out_dir, "metrics.jsonl")):
        print(
            f"error: {out_dir} ran its seeds together, so it cannot go on by seed "
            "(run it without --by-seed); skipped",
            file=sys.stderr,
        )
        return False
    ok = True
    for k in range(n_seeds) if only_seeds is None else sorted(set(only_seeds)):
        shard = experiments.run_config(experiments.shard_run(cell, k))
        ok &= run_or_report(shard, experiments.shard_dir(root, cell, k), quiet)
    experiments.write_cell_log(root, cell, stop)
    return ok
