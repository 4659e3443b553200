"""Export and the numpy deployment runner: pickle-free files, numpy-only import, the
same actions as the JAX actor, clear errors, and a policy trained in MJX that solves
Gymnasium-Robotics' own FetchReach-v4."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from blocked_imports import PRELUDE

from sicm_jax.deploy import FORMAT_VERSION, Policy, PolicyFormatError


@pytest.mark.heavy(seconds=69)
def test_policy_matches_the_jax_actor(reach_run):
    result, out, _ = reach_run
    from sicm_jax.runner import load_state
    from sicm_jax.train import make_train

    trainer = make_train(result.config).trainer
    state, _ = load_state(trainer, out)
    state = jax.tree.map(lambda x: x[0], state)
    rng = np.random.default_rng(0)
    obs = (
        np.asarray(state.obs_norm.mean)
        + rng.normal(size=(256, 10)) * 3 * np.asarray(state.obs_norm.std)
    ).astype(np.float32)
    obs[:5] *= 1000  # exercises the raw +-200 clip and the +-5 normalised clip
    goal = (np.asarray(state.goal_norm.mean) + rng.normal(size=(256, 3)) * 0.2).astype(np.float32)
    want = np.asarray(
        trainer.learner.act(
            state.learner, trainer.obs_goal(state, jnp.asarray(obs), jnp.asarray(goal))
        )
    )
    policy = Policy.load(result.policies[0])
    np.testing.assert_allclose(policy(obs, goal), want, atol=1e-5)
    np.testing.assert_allclose(policy(obs[3], goal[3]), want[3], atol=1e-5)  # unbatched call


def test_deploy_imports_with_numpy_alone(reach_run):
    _, out, _ = reach_run
    code = PRELUDE + (
        "import numpy as np\n"
        "from sicm_jax.deploy import Policy\n"
        f"p = Policy.load({os.path.join(out, 'policy_seed0')!r}, expect_env='FetchReach-v4')\n"
        "a = p(np.zeros(10, np.float32), np.array([1.3, 0.75, 0.6], np.float32))\n"
        "assert a.shape == (4,) and np.all(np.abs(a) <= 1)\n"
        "print('OK')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr


def test_mjx_trained_policy_solves_gymnasium_fetchreach(reach_run):
    """The policy a run recommends, exported and deployed as its closing summary says:
    the epoch with the best mean MJX test success (chosen without looking at the
    Gymnasium env), seed 0, succeeds in >= 90% of 50 FetchReach-v4 episodes. Not the
    last epoch's: a short run can end in a dip (AMD EPYC, 2026-12-18, a 320-episode
    run on the small schedule: seed 0 tested at 70, 90, 100, 65% after epochs 1-4, and
    the epoch-4 policy solved 88%)."""
    from sicm_jax.checkpoint import best_epoch
    from sicm_jax.runner import summary

    result, out, _ = reach_run
    best = best_epoch(result.history)
    assert f"python -m sicm_jax.export {out} --epoch {best}" in summary(result)
    policy = os.path.join(out, f"best_epoch{best}_seed0")
    exported = subprocess.run(
        [sys.executable, "-m", "sicm_jax.export", out, "--epoch", str(best), "--out", policy],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert exported.returncode == 0, exported.stderr
    res = subprocess.run(
        [sys.executable, "-m", "sicm_jax.deploy", policy, "env=FetchReach-v4", "episodes=50"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    rate = float(res.stdout.split("success rate ")[1].split()[0])
    assert rate >= 0.9, res.stdout


def test_robot_loop_example_with_frame_transforms(reach_run):
    _, out, _ = reach_run
    from sicm_jax.examples import robot_loop

    assert robot_loop.run(os.path.join(out, "policy_seed0"), episodes=10) >= 0.9


def test_export_command_from_checkpoint(reach_run):
    _, out, _ = reach_run
    res = subprocess.run(
        [sys.executable, "-m", "sicm_jax.export", out, "--out", os.path.join(out, "again")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    a, b = np.load(os.path.join(out, "again.npz")), np.load(os.path.join(out, "policy_seed0.npz"))
    assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
    assert (
        subprocess.run(
            [sys.executable, "-m", "sicm_jax.export", out, "--seed", "3"],
            capture_output=True,
            text=True,
        ).returncode
        == 2
    )


def test_files_are_plain_and_bad_files_fail_clearly(reach_run, tmp_path):
    _, out, _ = reach_run
    base = os.path.join(out, "policy_seed0")
    with np.load(base + ".npz", allow_pickle=False) as z:  # no pickled objects inside
        assert all(z[k].dtype == np.float32 for k in z.files)
    with open(base + ".json") as f:
        meta = json.load(f)
    assert (
        meta["env"] == "reach"
        and meta["format_version"] == FORMAT_VERSION
        and meta["action_scale"] == 0.05
    )
    with pytest.raises(PolicyFormatError, match="observation layout"):
        Policy.load(base, expect_env="push")
    newer = str(tmp_path / "newer")
    os.link(base + ".npz", newer + ".npz")
    with open(newer + ".json", "w") as f:
        json.dump({**meta, "format_version": FORMAT_VERSION + 1}, f)
    with pytest.raises(PolicyFormatError, match="upgrade"):
        Policy.load(newer)
    with open(newer + ".json", "w") as f:
        json.dump({**meta, "observation_size": 25}, f)
    with pytest.raises(PolicyFormatError):
        Policy.load(newer)
    with pytest.raises(FileNotFoundError):
        Policy.load(str(tmp_path / "missing"))
    bad = subprocess.run(
        [sys.executable, "-m", "sicm_jax.deploy", base, "env=FetchPush-v4", "episodes=1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "observation layout" in bad.stderr


def test_plot_draws_learning_curves(reach_run, tmp_path):
    _, out, _ = reach_run
    png = str(tmp_path / "curves.png")
    res = subprocess.run(
        [sys.executable, "-m", "sicm_jax.plot", out, "--out", png],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    with open(png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(png) > 10_000


def test_exporting_the_same_policy_again_leaves_the_files_alone(tmp_path):
    """A finished run collected again by a campaign script exports the same policy: the
    files (and their creation time) stay as they are; other weights replace them."""
    from types import SimpleNamespace

    from sicm_jax import export, preset
    from sicm_jax.normalizer import NormState

    config = preset("ddpg_her", env="reach", schedule="ci")
    env = SimpleNamespace(observation_dim=10, goal_size=3, action_size=4)
    rng = np.random.default_rng(0)
    sizes = [13, 8, 8, 4]
    layers = {
        f"Dense_{i}": {
            "kernel": rng.normal(size=(a, b)).astype(np.float32),
            "bias": np.zeros(b, np.float32),
        }
        for i, (a, b) in enumerate(zip(sizes, sizes[1:]))
    }
    stats = lambda n: NormState(  # noqa: E731
        count=np.ones(()), mean=np.zeros(n), m2=np.ones(n), std=np.ones(n)
    )
    params = {"actor": {"params": {"MLP_0": layers}}, "obs_norm": stats(10), "goal_norm": stats(3)}
    path = str(tmp_path / "policy")
    export.write(path, params, config, env)
    with open(path + ".json") as f:
        first = json.load(f)
    os.utime(path + ".npz", (0, 0))  # mtimes that a rewrite would change
    os.utime(path + ".json", (0, 0))
    export.write(path, params, config, env)
    assert os.stat(path + ".npz").st_mtime == 0 and os.stat(path + ".json").st_mtime == 0
    layers["Dense_2"]["bias"] = np.ones(4, np.float32)
    export.write(path, params, config, env)
    assert os.stat(path + ".npz").st_mtime > 0
    np.testing.assert_array_equal(Policy.load(path).biases[2], np.ones(4))
    with open(path + ".json") as f:
        assert {k: v for k, v in json.load(f).items() if k != "created"} == {
            k: v for k, v in first.items() if k != "created"
        }
    for damaged in (b"", b"PK\x03\x04 not a zip"):  # a damaged pair is rewritten, not an error
        with open(path + ".npz", "wb") as f:
            f.write(damaged)
        export.write(path, params, config, env)
        np.testing.assert_array_equal(Policy.load(path).biases[2], np.ones(4))
    with open(path + ".json", "w") as f:
        f.write("[1, 2]")
    export.write(path, params, config, env)
    assert Policy.load(path).meta["env"] == "reach"


def test_gymnasium_rollouts_report_final_distances_that_match_success():
    """A committed PickAndPlace policy, 4 episodes of FetchPickAndPlace-v4: each
    episode's success is the task's own rule applied to the final distance reported
    beside it (reference.md: success within 5 cm of the goal)."""
    from sicm_jax.deploy import run_gymnasium

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    run = os.path.join(root, "results", "v2", "runs", "pick_and_place", "ddpg_her_per", "seed1")
    got = run_gymnasium(Policy.load(os.path.join(run, "policy_seed1")), "FetchPickAndPlace-v4", 4)
    assert len(got["final_distances"]) == len(got["successes"]) == 4
    for success, distance in zip(got["successes"], got["final_distances"]):
        assert success == float(distance < 0.05), (success, distance)
