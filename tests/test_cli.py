"""The run command: argument errors, a real run on disk (metrics, config, checkpoints,
exports), crash + resume equal to an uninterrupted run, half-written checkpoints."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from sicm_jax.run import UsageError, parse

# One short config shared by the end-to-end tests (few compiled programs).
CI_ARGS = [
    "env=reach",
    "schedule=ci",
    "epochs=3",
    "method=ddpg_her_per_sicm",
    "buffer_size=20000",
    "chunk_cycles=2",
    "quiet=true",
]


def cli(*args: str, env: dict | None = None, timeout: int = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sicm_jax.run", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def test_parse_overrides_and_aliases():
    cfg, opts = parse(
        [
            "env=FetchPush-v4",
            "algo=ddpg_her_per",
            "seed=3",
            "seeds=5",
            "epochs=50",
            "n_envs=16",
            "eta=0.5",
            "hidden=[64,64]",
            "out_dir=/tmp/x",
        ]
    )
    assert (cfg.env, cfg.method, cfg.seed, cfg.seeds, cfg.epochs, cfg.n_envs, cfg.eta) == (
        "push",
        "ddpg_her_per",
        3,
        5,
        50,
        16,
        0.5,
    )
    assert cfg.hidden == (64, 64) and (cfg.her, cfg.per, cfg.icm) == (True, True, False)
    assert opts["out_dir"] == "/tmp/x"
    cfg, opts = parse(["env=push"])
    assert (
        cfg.method == "ddpg_her_sicm" and cfg.epochs == 200 and cfg.eta == 0.8
    )  # the paper's settings
    assert opts["out_dir"] == "runs/push_ddpg_her_sicm_seed0"


@pytest.mark.parametrize(
    "args,needle",
    [
        (["env=slide"], "reach, push, pick_and_place"),
        (["algo=td3"], "ddpg_her_per_sicm"),
        (["eta=-1"], "eta must be >= 0"),
        (["epochs=0"], "epochs must be a positive integer"),
        (["etaa=0.1"], "did you mean eta"),
        (["seeds=two"], "seeds must be an integer"),
        (["push"], "expected key=value"),
        (["hidden=5"], "list of integers"),
    ],
)
def test_bad_arguments_name_the_valid_choices(args, needle):
    with pytest.raises(UsageError, match=needle):
        parse(args)


def test_cli_exits_2_with_message_and_help_lists_options():
    bad = cli("env=push", "eta=-0.5")
    assert bad.returncode == 2 and "eta must be >= 0" in bad.stderr
    help_ = cli("--help")
    assert help_.returncode == 0
    for key in ("env", "method", "seeds", "epochs", "eta", "out_dir", "quiet", "n_workers"):
        assert f"\n  {key} " in help_.stdout


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "whole")
    res = cli(*CI_ARGS, f"out_dir={out}")
    assert res.returncode == 0, res.stderr[-3000:]
    return out


def _rows(out):
    with open(os.path.join(out, "metrics.jsonl")) as f:
        return [json.loads(line) for line in f]


def test_run_writes_config_metrics_checkpoints_and_policy(finished_run):
    rows = _rows(finished_run)
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    for key in (
        "episodes",
        "env_steps",
        "test_success",
        "q_mean",
        "critic_loss",
        "actor_loss",
        "forward_loss",
        "intrinsic_reward",
        "env_nan_resets",
        "nan_updates",
        "wall_time_s",
        "env_steps_per_s",
    ):
        assert key in rows[-1], key
    assert rows[-1]["episodes"] == 3 * 5 * 4 and rows[-1]["env_steps"] == 3 * 5 * 4 * 50
    with open(os.path.join(finished_run, "config.json")) as f:
        cfg = json.load(f)
    assert cfg["env"] == "reach" and cfg["eta"] == 0.05 and cfg["gamma"] == pytest.approx(0.98)
    assert sorted(os.listdir(os.path.join(finished_run, "checkpoints"))) == ["2", "3"]
    assert os.path.exists(os.path.join(finished_run, "policy_seed0.npz"))


def test_crash_mid_epoch_then_resume_equals_uninterrupted(finished_run, tmp_path):
    out = str(tmp_path / "crashed")
    crashed = cli(
        *CI_ARGS, f"out_dir={out}", env={"SICM_CRASH_AFTER_CHUNKS": "4"}
    )  # inside epoch 2
    assert crashed.returncode == 3
    assert [r["epoch"] for r in _rows(out)] == [1]
    resumed = cli(*CI_ARGS, f"out_dir={out}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    strip = lambda r: {k: v for k, v in r.items() if k not in ("wall_time_s", "env_steps_per_s")}  # noqa: E731
    assert [strip(r) for r in _rows(out)] == [strip(r) for r in _rows(finished_run)]
    a, b = (
        np.load(os.path.join(out, "policy_seed0.npz")),
        np.load(os.path.join(finished_run, "policy_seed0.npz")),
    )
    assert all(np.array_equal(a[k], b[k]) for k in a.files)


def test_half_written_checkpoint_is_ignored(finished_run, tmp_path):
    out = str(tmp_path / "extended")
    shutil.copytree(finished_run, out)
    # A save of epoch 4 that died half-way: orbax's temporary directory with junk in it.
    junk = os.path.join(out, "checkpoints", "4.orbax-checkpoint-tmp-1234567")
    os.makedirs(junk)
    with open(os.path.join(junk, "garbage"), "w") as f:
        f.write("not a checkpoint")
    # ...and a metrics line for epoch 4 written before the crash.
    with open(os.path.join(out, "metrics.jsonl"), "a") as f:
        f.write(json.dumps({**_rows(out)[-1], "epoch": 4, "test_success": [-1.0]}) + "\n")
    res = cli(*[a for a in CI_ARGS if not a.startswith("epochs=")], "epochs=4", f"out_dir={out}")
    assert res.returncode == 0, res.stderr[-3000:]
    rows = _rows(out)
    assert [r["epoch"] for r in rows] == [1, 2, 3, 4] and rows[-1]["test_success"] != [-1.0]
    assert "4" in os.listdir(os.path.join(out, "checkpoints"))


def test_changed_config_in_same_out_dir_is_refused(finished_run):
    res = cli(
        *[a for a in CI_ARGS if not a.startswith("method=")],
        "method=ddpg_her",
        f"out_dir={finished_run}",
    )
    assert res.returncode == 2 and "different config" in res.stderr and "method" in res.stderr
