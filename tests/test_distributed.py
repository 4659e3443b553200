"""Multi-process training on JAX's distributed runtime (issue #12), on this machine:
two processes with one device each, gloo collectives, against the same run in one
process with two devices (crash_runs.ARGS: n_workers=2). One process is killed
mid-epoch: the other exits at once with one error line. Restarting both (with the
launcher) resumes; a SIGTERM to the launcher (a scheduler's preemption) stops both at
the same chunk, and the next launch resumes there. The end is bit-identical to the one-process run: metrics,
policies, TensorBoard events, and only process 0 wrote the run's files."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from crash_runs import ARGS, count_lines, events_mirror_metrics, metric_rows, policy_arrays

from envs.platform import DEVICE_COUNT_FLAG
from sicm_jax.launch import free_port


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "SICM_CRASH_AFTER_CHUNKS"}
    flags = env.get("XLA_FLAGS", "").split()  # this process's device count must not leak
    env["XLA_FLAGS"] = " ".join(f for f in flags if not f.startswith(DEVICE_COUNT_FLAG))
    return {**env, "SICM_CPU_DEVICES": "1", **extra}


def _process(out: str, port: int, k: int, **env: str) -> subprocess.Popen:
    group = [f"coordinator=localhost:{port}", "num_processes=2", f"process_id={k}"]
    command = [sys.executable, "-m", "sicm_jax.run", *ARGS, f"out_dir={out}", *group]
    return subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(**env)
    )


def _launch(out: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "sicm_jax.launch", "--processes", "2", "--", *ARGS]
    return subprocess.Popen(
        [*command, f"out_dir={out}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )


def _own_lines(text: str) -> list[str]:
    """Output lines other than gloo's own connection notices."""
    return [line for line in text.splitlines() if line.strip() and not line.startswith("[Gloo]")]


@pytest.mark.heavy(seconds=125)
def test_two_processes_equal_one_survive_a_lost_process_and_a_sigterm_and_resume_exactly(
    uninterrupted, tmp_path
):
    reference, _ = uninterrupted
    out = str(tmp_path / "two_processes")
    metrics = os.path.join(out, "metrics.jsonl")

    # 1. Process 1 dies after 6 of its chunks (epoch 2, cycle 2): process 0 must not hang.
    port = free_port()
    first = _process(out, port, 0)
    second = _process(out, port, 1, SICM_CRASH_AFTER_CHUNKS="6")
    second.communicate(timeout=900)
    assert second.returncode == 3
    died = time.monotonic()
    stdout, stderr = first.communicate(timeout=300)
    assert time.monotonic() - died < 60, "process 0 outlived its peer by a minute"
    assert first.returncode == 1, stderr[-3000:]
    (line,) = _own_lines(stderr)
    assert line.startswith("error: process 0 lost contact with the other processes")
    assert "restart every process with the same command" in line
    assert _own_lines(stdout) == []
    assert count_lines(metrics) == 1  # epoch 1, written once (by process 0)
    assert metric_rows(out) == metric_rows(reference)[:1]

    # 2. Both restarted by the launcher; SIGTERM (forwarded) once epoch 2 is written.
    launcher = _launch(out)
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and launcher.poll() is None and count_lines(metrics) < 2:
        time.sleep(0.02)
    launcher.send_signal(signal.SIGTERM)
    stdout, stderr = launcher.communicate(timeout=900)
    assert launcher.returncode == 143, stderr[-3000:]
    assert stderr.count("resuming") == 1  # process 0 says it, process 1 does not
    stops = re.findall(r"interrupted by SIGTERM in epoch 3 after cycle (\d)", stderr)
    assert len(stops) == 2 and stops[0] == stops[1], stderr[-3000:]  # both, the same cycle
    assert os.path.exists(os.path.join(out, "partial_epoch", "position.json"))

    # 3. Launched again: resumes inside epoch 3 and runs to the end.
    launcher = _launch(out)
    stdout, stderr = launcher.communicate(timeout=900)
    assert launcher.returncode == 0, stderr[-3000:]
    assert "in epoch 3 after cycle" in stderr
    assert stdout.count("test success per seed: final") == 1  # only process 0 reports
    assert metric_rows(out) == metric_rows(reference)
    want, got = policy_arrays(reference), policy_arrays(out)
    assert want.keys() == got.keys()
    assert all(np.array_equal(want[k], got[k]) for k in want)
    events_mirror_metrics(out)  # one event file, each epoch once: one writer
    # orbax wrote each process's own part of the buffers
    last = os.path.join(out, "checkpoints", "4", "default")
    assert {"ocdbt.process_0", "ocdbt.process_1"} <= set(os.listdir(last))


def _cache_run(cache: str) -> list[dict]:
    """Both processes of tests/two_process_cache.py on the compilation cache `cache`."""
    port = free_port()
    script = os.path.join(os.path.dirname(__file__), "two_process_cache.py")
    env = _env(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [os.getcwd(), env.get("PYTHONPATH")]))
    procs = [
        subprocess.Popen(
            [sys.executable, script, str(k), str(port)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for k in (0, 1)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    return [json.loads(out.splitlines()[-1]) for out, _ in outs]


def test_every_process_reads_the_programs_process_0_cached(tmp_path):
    """JAX writes the persistent cache from process 0 only; on CPU its key used to
    differ per process, so process 1 recompiled every program on every start
    (sicm_jax/cache_keys.py). Second start: both processes find the program. First
    start, on an empty cache: process 0 compiles it while process 1 waits, then finds
    it (before, both compiled at once and process 1's work was thrown away; it found
    process 0's only when it happened to look later, 3 of 25 starts here)."""
    cache = str(tmp_path / "xla")
    first = _cache_run(cache)
    assert first[0]["hits"] == 0 and first[1]["hits"] >= 1, first  # the cache was empty
    second = _cache_run(cache)
    assert all(r["hits"] >= 1 for r in second), second
    assert len({r["total"] for r in first + second}) == 1, (first, second)  # one result
    assert all(r["lowers"] for r in first + second)


def test_one_process_gathers_its_own_row_and_the_host_id_is_stable():
    from sicm_jax import distributed

    host = distributed.host_id()
    assert 0 <= host < 2**31 and host == distributed.host_id()
    np.testing.assert_array_equal(distributed.allgather([host, 1]), [[host, 1]])


def test_a_process_independent_key_drops_only_the_device_entries():
    from sicm_jax.cache_keys import without_field

    # field 1 (length-delimited) twice, a varint field 2, field 5 with bytes
    message = b"\x0a\x00" + b"\x0a\x02\x10\x01" + b"\x10\x96\x01" + b"\x2a\x03abc"
    assert without_field(message, 1) == b"\x10\x96\x01" + b"\x2a\x03abc"
    assert without_field(message, 5) == b"\x0a\x00\x0a\x02\x10\x01\x10\x96\x01"
    for broken in (b"\x0a\x05ab", b"\x10", b"\x0b\x00"):  # cut short; wire type 3
        with pytest.raises(ValueError):
            without_field(broken, 1)


def test_the_process_group_comes_from_options_then_environment():
    from sicm_jax.distributed import ProcessGroup

    env = {"SICM_COORDINATOR": "node7:4321", "SICM_NUM_PROCESSES": "4", "SICM_PROCESS_ID": "3"}
    group = ProcessGroup.from_options({}, env)
    assert (group.coordinator, group.num_processes, group.process_id) == ("node7:4321", 4, 3)
    group = ProcessGroup.from_options({"process_id": 1, "coordinator": "h:1"}, env)
    assert (group.coordinator, group.num_processes, group.process_id) == ("h:1", 4, 1)
    assert not ProcessGroup.from_options({}, {}).active
    for bad, needle in [
        ({"SICM_NUM_PROCESSES": "two", "SICM_COORDINATOR": "h:1"}, "must be an integer"),
        ({"SICM_COORDINATOR": "h:1", "SICM_NUM_PROCESSES": "2", "SICM_PROCESS_ID": "-1"}, "[0, 1]"),
        ({"SICM_COORDINATOR": "h:70000", "SICM_NUM_PROCESSES": "2"}, "port 1-65535"),
        ({"SICM_PROCESS_ID": "1"}, "need coordinator"),
    ]:
        with pytest.raises(ValueError, match=re.escape(needle)):
            ProcessGroup.from_options({}, bad)


def test_each_process_owns_an_equal_share_of_the_workers():
    """One process: the first n devices, and a clear error beyond them."""
    import jax

    from envs import parallel

    n = len(jax.devices())
    assert parallel.worker_devices(n) == jax.devices()
    with pytest.raises(ValueError, match=f"only {n} devices"):
        parallel.worker_devices(n + 1)


def test_the_launcher_reports_success_an_interrupt_or_the_first_failed_process():
    from sicm_jax.launch import _exit_code, commands

    assert _exit_code([0, 0]) == 0
    assert _exit_code([130, 130]) == 130
    assert _exit_code([143, 143]) == 143 and _exit_code([143, 1]) == 143  # SIGTERM: saved
    assert _exit_code([1, 3]) == 1 and _exit_code([0, 2]) == 2
    assert _exit_code([0, None]) == 1  # one never finished: not a success
    assert _exit_code([0, -9]) == 137  # SIGKILLed, as a shell reports it
    cmds = commands(2, 4321, ["env=reach", "n_workers=2"])
    assert [c[-3:] for c in cmds] == [
        ["coordinator=localhost:4321", "num_processes=2", f"process_id={k}"] for k in (0, 1)
    ]
