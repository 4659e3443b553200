"""Crash consistency (issue #11): a real training subprocess is SIGKILLed at random
moments, during a metrics append and during a checkpoint write, and resumed with the
same command each time. The final metrics (wall times aside) and exported policies are
bit-identical to an uninterrupted run's, and its TensorBoard events hold every epoch once.
Ctrl-C saves the state at the chunk boundary where it stops, inside the epoch, and the
same command resumes from there. Multi-seed, PER + S-ICM, 2 workers."""

from __future__ import annotations

import glob
import json
import os
import re
import signal
import subprocess
import sys
import time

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


def _cmd(out: str) -> list[str]:
    return [sys.executable, "-m", "sicm_jax.run", *ARGS, f"out_dir={out}"]


def _run(out: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        _cmd(out), capture_output=True, text=True, timeout=900, env={**os.environ, **(env or {})}
    )


def _rows(out: str) -> list[dict]:
    with open(os.path.join(out, "metrics.jsonl")) as f:
        return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in f]


def _policies(out: str) -> dict[str, np.ndarray]:
    arrays = {}
    for seed in (0, 1):
        with np.load(os.path.join(out, f"policy_seed{seed}.npz")) as z:
            arrays.update({f"{seed}/{k}": z[k] for k in z.files})
    return arrays


def _lines(path: str) -> int:
    with open(path) as f:
        return f.read().count("\n")


def _kill_when_running(out: str, rng: np.random.Generator) -> bool:
    """Resume the run, wait until it has finished one more epoch (a new complete metrics
    line), then SIGKILL it a random 0-0.5 s later: inside the next epoch's training or
    its writes. Returns whether it was still running when killed."""
    metrics = os.path.join(out, "metrics.jsonl")
    ckpts = os.listdir(os.path.join(out, "checkpoints"))
    resumes_at = max([int(d) for d in ckpts if d.isdigit()], default=0)  # complete ones
    proc = subprocess.Popen(_cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    # the resumed run keeps resumes_at lines; wait for the next epoch's
    while time.monotonic() < deadline and proc.poll() is None and _lines(metrics) <= resumes_at:
        time.sleep(0.02)
    time.sleep(float(rng.uniform(0.0, 0.5)))
    alive = proc.poll() is None
    if alive:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    return alive


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("crash") / "whole")
    res = _run(out)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res.stdout


def test_a_finished_run_says_what_it_made(uninterrupted):
    out, stdout = uninterrupted
    assert "test success per seed: final" in stdout and "best" in stdout
    assert os.path.join(out, "metrics.jsonl") in stdout
    assert os.path.join(out, "checkpoints") in stdout
    deploy = [line for line in stdout.splitlines() if "deploy: " in line]
    assert deploy and deploy[0].split("deploy: ")[1] == (
        f"python -m sicm_jax.deploy {os.path.join(out, 'policy_seed0')} "
        "env=FetchReach-v4 episodes=50"
    )


def test_ctrl_c_saves_inside_the_epoch_says_how_to_resume_exits_130_and_resumes_there(
    uninterrupted, tmp_path
):
    out = str(tmp_path / "interrupted")
    proc = subprocess.Popen(_cmd(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = os.path.join(out, "metrics.jsonl")
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if os.path.exists(metrics) and _lines(metrics) >= 1:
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
    assert _lines(metrics) == 1
    done = _run(out)  # the printed command, i.e. the same arguments
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"in epoch 2 after cycle {stop.group(1)} of 4" in done.stderr  # resumed there
    assert not os.path.exists(os.path.join(out, "partial_epoch"))
    assert _rows(out) == _rows(uninterrupted[0])
    want, got = _policies(uninterrupted[0]), _policies(out)
    assert all(np.array_equal(want[k], got[k]) for k in want)


def _events_mirror_metrics(out: str) -> None:
    (events,) = glob.glob(os.path.join(out, "tensorboard", "events.out.tfevents.*"))
    points = [(tag, step) for tag, step, _ in read_scalars(events)]
    assert len(points) == len(set(points))  # no epoch twice after the resumes
    got = {(tag, step): v for tag, step, v in read_scalars(events)}
    rows = _rows(out)
    assert sorted({s for t, s in points if t == "train/critic_loss"}) == [
        r["episodes"] for r in rows
    ]
    for row in rows:
        for test in row["tests"]:
            assert got["test_success/mean", test["episodes"]] == pytest.approx(
                np.mean(test["test_success"]), abs=1e-6
            )


def test_sigkill_at_random_moments_and_mid_write_then_resume_is_exact(uninterrupted, tmp_path):
    out = str(tmp_path / "killed")
    # 1. SIGKILL half-way through the append of epoch 1's metrics line
    killed = _run(out, {"SICM_KILL_DURING": "metrics:1"})
    assert killed.returncode == -signal.SIGKILL
    with open(os.path.join(out, "metrics.jsonl")) as f:
        assert not f.read().endswith("\n")  # the torn line is there
    # 2. SIGKILL while epoch 2's checkpoint is being written
    killed = _run(out, {"SICM_KILL_DURING": "checkpoint:2"})
    assert killed.returncode == -signal.SIGKILL
    # 3.-4. SIGKILL at random moments of the resumed run (after it has trained a little)
    rng = np.random.default_rng(1)
    assert all([_kill_when_running(out, rng) for _ in range(2)])
    # resume with the same command to the end
    done = _run(out)
    assert done.returncode == 0, done.stderr[-3000:]
    assert _rows(out) == _rows(uninterrupted[0])
    want, got = _policies(uninterrupted[0]), _policies(out)
    assert want.keys() == got.keys()
    assert all(np.array_equal(want[k], got[k]) for k in want)
    assert all(np.isfinite(v).all() for v in got.values())
    _events_mirror_metrics(out)
