"""Crash consistency (issue #11): a real training subprocess is SIGKILLed at random
moments, during a metrics append and during a checkpoint write, and resumed with the
same command each time. The final metrics (wall times aside) and exported policies are
bit-identical to an uninterrupted run's, and its TensorBoard events hold every epoch once.
Ctrl-C saves the state at the chunk boundary where it stops, inside the epoch, and the
same command resumes from there, tracing none of its programs (all read from the trace
cache); SIGTERM does the same (its end-to-end test is the
multi-process one, through the launcher). Multi-seed, PER + S-ICM, 2 workers."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from crash_runs import (
    cli_command,
    count_lines,
    events_mirror_metrics,
    metric_rows,
    policy_arrays,
    run_cli,
)

from sicm_jax import provenance


def _kill_when_running(out: str, rng: np.random.Generator) -> bool:
    """Resume the run, wait until it has finished one more epoch (a new complete metrics
    line), then SIGKILL it a random 0-0.5 s later: inside the next epoch's training or
    its writes. Returns whether it was still running when killed."""
    metrics = os.path.join(out, "metrics.jsonl")
    ckpts = os.listdir(os.path.join(out, "checkpoints"))
    resumes_at = max([int(d) for d in ckpts if d.isdigit()], default=0)  # complete ones
    proc = subprocess.Popen(cli_command(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    # the resumed run keeps resumes_at lines; wait for the next epoch's
    while (
        time.monotonic() < deadline and proc.poll() is None and count_lines(metrics) <= resumes_at
    ):
        time.sleep(0.02)
    time.sleep(float(rng.uniform(0.0, 0.5)))
    alive = proc.poll() is None
    if alive:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    return alive


@pytest.mark.heavy(seconds=2)
def test_a_finished_run_says_what_it_made(uninterrupted):
    out, stdout = uninterrupted
    assert "test success per seed: final" in stdout and "best" in stdout
    assert os.path.join(out, "metrics.jsonl") in stdout
    assert os.path.join(out, "checkpoints") in stdout
    best = re.search(rf"python -m sicm_jax.export {re.escape(out)} --epoch (\d+)\)", stdout)
    assert best and os.path.isdir(os.path.join(out, "checkpoints", best.group(1)))  # kept
    deploy = [line for line in stdout.splitlines() if "deploy: " in line]
    assert deploy and deploy[0].split("deploy: ")[1] == (
        f"python -m sicm_jax.deploy {os.path.join(out, 'policy_seed0')} "
        "env=FetchReach-v4 episodes=50"
    )


@pytest.mark.heavy(seconds=45)
def test_ctrl_c_saves_inside_the_epoch_says_how_to_resume_exits_130_and_resumes_there(
    uninterrupted, tmp_path
):
    out = str(tmp_path / "interrupted")
    proc = subprocess.Popen(
        cli_command(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    metrics = os.path.join(out, "metrics.jsonl")
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if os.path.exists(metrics) and count_lines(metrics) >= 1:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 130, stderr[-2000:]
    stop = re.search(r"interrupted in epoch 2 after cycle (\d) of 4; saved there", stderr)
    assert stop, stderr[-2000:]
    assert "resume: python -m sicm_jax.run" in stderr and "Traceback" not in stderr
    with open(os.path.join(out, "partial_epoch", "position.json")) as f:
        assert json.load(f)["cycles"] == int(stop.group(1))
    assert count_lines(metrics) == 1
    # The resumed process reads every program from the suite's trace cache, where the
    # reference run (the same config) wrote them: it traces none (sicm_jax.program_cache)
    timings = str(tmp_path / "timings.json")
    # as if the run had started under another jax: its resume says it will round otherwise
    (first,) = provenance.read_starts(out)
    with open(os.path.join(out, provenance.STARTS_FILE), "w") as f:
        f.write(json.dumps({**first, "packages": {**first["packages"], "jax": "0.4.30"}}) + "\n")
    done = run_cli(out, {"SICM_TIMINGS": timings})  # the printed command
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"in epoch 2 after cycle {stop.group(1)} of 4" in done.stderr  # resumed there
    with open(timings) as f:
        assert json.load(f)["programs_traced"] == 0
    assert not os.path.exists(os.path.join(out, "partial_epoch"))
    assert metric_rows(out) == metric_rows(uninterrupted[0])
    want, got = policy_arrays(uninterrupted[0]), policy_arrays(out)
    assert all(np.array_equal(want[k], got[k]) for k in want)
    # starts.jsonl: the start and the resume, where each began, on this machine
    starts = provenance.read_starts(out)
    assert [(s["after_epoch"], s["after_cycle"]) for s in starts] == [
        (0, 0),
        (1, int(stop.group(1))),
    ]
    assert all(s["cpu"]["cores"] == os.cpu_count() and "env=reach" in s["argv"] for s in starts)
    (note,) = [line for line in done.stderr.splitlines() if "note: this run last started" in line]
    assert "other jax" in note and "0.4.30" in note and "not bit-identical" in note
    assert len(provenance.read_starts(uninterrupted[0])) == 1


def test_sigterm_stops_like_ctrl_c_and_a_repeat_does_not_abort():
    """The runner's handler, with real signals to this process: SIGTERM (a scheduler's
    preemption) asks for the same stop-and-save as Ctrl-C; a second SIGTERM (from the
    scheduler and a launcher both) changes nothing; a Ctrl-C after it aborts at once.
    The interrupted run's exit code is 128 + the signal, as a shell reports it."""
    from sicm_jax.cli import RunInterrupted
    from sicm_jax.runner import _Interrupt

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    interrupt = _Interrupt()
    try:
        assert not interrupt.requested
        os.kill(os.getpid(), signal.SIGTERM)  # handled before the next bytecode
        assert interrupt.requested and interrupt.signum == signal.SIGTERM
        os.kill(os.getpid(), signal.SIGTERM)
        assert interrupt.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    finally:
        interrupt.restore()
    assert before == {s: signal.getsignal(s) for s in before}
    term = RunInterrupted("/r", 3, 2, 4, signal.SIGTERM)
    assert term.exit_code == 143 and str(term).startswith("interrupted by SIGTERM in epoch 3")
    ctrl_c = RunInterrupted("/r", 3, 2, 4)
    assert ctrl_c.exit_code == 130 and str(ctrl_c).startswith("interrupted in epoch 3 after")


_WITH_FILE_SIZE_LIMIT = """
import os, resource, sys
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
os.execv(sys.argv[2], sys.argv[2:])
"""


@pytest.mark.heavy(seconds=29)
def test_a_full_disk_ends_with_one_line_and_the_same_command_resumes(uninterrupted, tmp_path):
    """A disk that fills during the first checkpoint, simulated by a file size limit
    (RLIMIT_FSIZE: writes past it fail with EFBIG, as ENOSPC would): exit code 2 and one
    line naming the checkpoint and what to do, no traceback from orbax's writer threads;
    the metrics line already written is dropped on resume, which then ends exactly
    where the uninterrupted run does."""
    out = str(tmp_path / "full")
    limit = 256 * 1024  # per file: config.json, a metrics line and events fit, a checkpoint not
    # TF_CPP_MIN_LOG_LEVEL=1 is jax's own default, set when this process imported it,
    # not a user's choice; the child reads the compilation cache but writes no entry
    # (a write cut at the limit would leave a truncated one behind).
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1e9"
    # The limit is set by a small Python that then execs the run, not by preexec_fn:
    # that would run Python between fork and exec in this multithreaded (JAX) process,
    # which can deadlock (Python warns about it).
    full = subprocess.run(
        [sys.executable, "-c", _WITH_FILE_SIZE_LIMIT, str(limit), *cli_command(out)],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    lines = [line for line in full.stderr.splitlines() if line.strip()]
    assert full.returncode == 2 and len(lines) == 1, full.stderr[-3000:]
    assert "could not write the checkpoint of epoch 1" in lines[0] and "File too large" in lines[0]
    assert "rerun the same command to resume" in lines[0]
    assert count_lines(os.path.join(out, "metrics.jsonl")) == 1  # written before the checkpoint
    assert not any(d.isdigit() for d in os.listdir(os.path.join(out, "checkpoints")))
    done = run_cli(out)
    assert done.returncode == 0, done.stderr[-3000:]
    assert metric_rows(out) == metric_rows(uninterrupted[0])
    want, got = policy_arrays(uninterrupted[0]), policy_arrays(out)
    assert all(np.array_equal(want[k], got[k]) for k in want)


_FAILING_SAVE = """
import resource, sys, time
import jax
from sicm_jax.checkpoint import Checkpointer
from sicm_jax.cli import CheckpointWriteError
state = {f"a{i}": jax.random.normal(jax.random.key(i), (300_000,)) for i in range(20)}
limit = 256 * 1024
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
try:
    Checkpointer(sys.argv[1]).save(1, state)
except CheckpointWriteError as e:
    print(e, flush=True)
time.sleep(3)  # the writes in flight fail meanwhile and report their closed loop
"""


def test_a_failed_checkpoint_write_reports_nothing_but_its_error(tmp_path):
    """Orbax's writes of 20 incompressible arrays, each past a file size limit: the save
    raises CheckpointWriteError, and the other writes, failing over the next seconds
    (tensorstore calling back into orbax's closed event loop), print nothing."""
    done = subprocess.run(
        [sys.executable, "-c", _FAILING_SAVE, str(tmp_path / "ckpt")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "could not write the checkpoint of epoch 1" in done.stdout, done.stdout
    assert "File too large" in done.stdout
    assert done.stderr == "", done.stderr[-3000:]


_UNSCHEDULED_WRITE = """
import asyncio, sys
if sys.argv[1] == "guarded":
    from sicm_jax.checkpoint import _drop_closed_loop_errors
    _drop_closed_loop_errors()

async def async_serialize_from_host():  # orbax's names: the warning carries them
    async def write_fragment():
        pass
    loop = asyncio.new_event_loop()
    loop.close()  # orbax's loop, closed by a failed write before this one was scheduled
    try:
        loop.create_task(write_fragment())
    except RuntimeError:
        pass

asyncio.run(async_serialize_from_host())
"""


def test_a_write_the_failed_save_never_started_prints_nothing():
    """The race behind CI's one failure (stop 29): a write orbax had not yet scheduled
    when a failed write closed its loop is a coroutine never awaited, which Python
    warns about when it is collected, up to the interpreter's exit. Reproduced here
    without the race; the unguarded run shows the warning the guard drops."""
    runs = {
        mode: subprocess.run(
            [sys.executable, "-c", _UNSCHEDULED_WRITE, mode],
            capture_output=True,
            text=True,
            timeout=120,
        )
        for mode in ("unguarded", "guarded")
    }
    assert all(r.returncode == 0 for r in runs.values()), [r.stderr for r in runs.values()]
    assert "write_fragment' was never awaited" in runs["unguarded"].stderr
    assert runs["guarded"].stderr == "", runs["guarded"].stderr


def test_a_run_refuses_to_resume_on_other_env_physics(uninterrupted, tmp_path):
    """env.json records the env's fingerprint: a run whose recorded physics differs from
    today's env (as after an edited scene XML) is refused with one line, exit 2, and
    nothing in it rewritten; a run from before env.json existed resumes with a note."""
    out = str(tmp_path / "run")
    shutil.copytree(uninterrupted[0], out)
    path = os.path.join(out, "env.json")
    with open(path) as f:
        record = json.load(f)
    assert record["config"]["scene"] == "reach" and len(record["fingerprint"]) == 16
    with open(path, "w") as f:
        json.dump({**record, "fingerprint": "0123456789abcdef"}, f)
    before = {n: os.path.getmtime(os.path.join(out, n)) for n in ("config.json", "metrics.jsonl")}
    refused = run_cli(out)
    lines = [line for line in refused.stderr.splitlines() if line.strip()]
    assert refused.returncode == 2 and len(lines) == 1, refused.stderr[-3000:]
    assert "other env physics" in lines[0] and "0123456789abcdef" in lines[0]
    assert record["fingerprint"] in lines[0]
    assert before == {n: os.path.getmtime(os.path.join(out, n)) for n in before}
    os.remove(path)
    done = run_cli(out)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "started before runs recorded their env" in done.stderr
    with open(path) as f:
        assert json.load(f) == record


def test_a_run_whose_checkpoints_are_gone_keeps_its_log(uninterrupted, tmp_path, capsys):
    """Checkpoints are not committed with a run's log, so a fresh clone has metrics.jsonl
    and policies but no checkpoints/. A finished run there is reported as it is, nothing
    rewritten (it used to start again from epoch 1 and cut its log to the new epochs); an
    unfinished one is refused with a reason that says what to do, nothing rewritten."""
    from crash_runs import ARGS

    from sicm_jax.run import parse
    from sicm_jax.runner import run

    config, _ = parse(ARGS)

    def copy_without_checkpoints(name: str) -> str:
        out = str(tmp_path / name)
        shutil.copytree(uninterrupted[0], out, ignore=shutil.ignore_patterns("checkpoints"))
        return out

    def contents(out: str) -> dict[str, bytes]:
        names = [n for n in sorted(os.listdir(out)) if os.path.isfile(os.path.join(out, n))]
        return {n: open(os.path.join(out, n), "rb").read() for n in names}

    finished = copy_without_checkpoints("finished")
    before = contents(finished)
    result = run(config, finished, quiet=True)
    assert contents(finished) == before
    assert result.checkpoints_lost and [r["epoch"] for r in result.history] == [1, 2, 3, 4]
    assert result.policies == [os.path.join(finished, f"policy_seed{k}") for k in (0, 1)]
    printed = capsys.readouterr().out
    assert "epoch 4" in printed and "none on disk" in printed and "sicm_jax.deploy" in printed

    unfinished = copy_without_checkpoints("unfinished")
    path = os.path.join(unfinished, "metrics.jsonl")
    with open(path) as f:
        rows = f.readlines()
    assert len(rows) == 4
    with open(path, "w") as f:
        f.writelines(rows[:3])
    before = contents(unfinished)
    with pytest.raises(ValueError, match="epochs up to 3 but it has no checkpoints") as refused:
        run(config, unfinished, quiet=True)
    assert "cannot resume" in str(refused.value) and "move" in str(refused.value)
    assert contents(unfinished) == before


def _kept_the_last_and_the_best(out: str) -> None:
    """After the kills and resumes: epochs 3, 4 (keep_checkpoints=2) and the best."""
    rows = metric_rows(out)
    success = np.array([r["test_success_mean"] for r in rows])
    best = int(np.flatnonzero(success == success.max())[-1]) + 1  # a tie: the later
    kept = {int(d) for d in os.listdir(os.path.join(out, "checkpoints")) if d.isdigit()}
    assert kept == {3, 4, best}, (kept, success)


def test_checkpoints_keep_the_last_k_and_the_best_by_test(tmp_path):
    """Real orbax writes of tiny states: after every save, what is on disk is the last
    `keep` epochs and the best so far (a tie: the later epoch), and the best restores."""
    from sicm_jax.checkpoint import Checkpointer, best_epoch

    scores = [0.1, 0.9, 0.3, 0.2, 0.9, 0.4, 0.1, 0.0]
    for keep in (1, 2, 3):
        ckpt = Checkpointer(str(tmp_path / f"keep{keep}"), keep=keep)
        history = []
        for epoch, score in enumerate(scores, start=1):
            history.append({"epoch": epoch, "test_success_mean": score})
            state = {"w": np.full(4, epoch, np.float32)}
            ckpt.save(epoch, state, best=best_epoch(history))
            seen = np.array(scores[:epoch])
            best = int(np.flatnonzero(seen == seen.max())[-1]) + 1
            want = set(range(max(1, epoch - keep + 1), epoch + 1)) | {best}
            assert set(ckpt.epochs()) == want, (keep, epoch, ckpt.epochs())
            assert ckpt.latest_epoch() == epoch
        restored = ckpt.restore(5, {"w": np.zeros(4, np.float32)})
        assert np.array_equal(np.asarray(restored["w"]), np.full(4, 5, np.float32))
        ckpt.close()


@pytest.mark.heavy(seconds=37)
def test_sigkill_at_random_moments_and_mid_write_then_resume_is_exact(uninterrupted, tmp_path):
    out = str(tmp_path / "killed")
    # 1. SIGKILL half-way through the append of epoch 1's metrics line
    killed = run_cli(out, {"SICM_KILL_DURING": "metrics:1"})
    assert killed.returncode == -signal.SIGKILL
    with open(os.path.join(out, "metrics.jsonl")) as f:
        assert not f.read().endswith("\n")  # the torn line is there
    # 2. SIGKILL while epoch 2's checkpoint is being written
    killed = run_cli(out, {"SICM_KILL_DURING": "checkpoint:2"})
    assert killed.returncode == -signal.SIGKILL
    # 3.-4. SIGKILL at random moments of the resumed run (after it has trained a little)
    rng = np.random.default_rng(1)
    assert all([_kill_when_running(out, rng) for _ in range(2)])
    # resume with the same command to the end
    done = run_cli(out)
    assert done.returncode == 0, done.stderr[-3000:]
    assert metric_rows(out) == metric_rows(uninterrupted[0])
    want, got = policy_arrays(uninterrupted[0]), policy_arrays(out)
    assert want.keys() == got.keys()
    assert all(np.array_equal(want[k], got[k]) for k in want)
    assert all(np.isfinite(v).all() for v in got.values())
    events_mirror_metrics(out)
    _kept_the_last_and_the_best(out)
