"""Export trained policies to a plain, pickle-free file pair that `sicm_jax.deploy`
runs with numpy alone: `NAME.npz` (actor weights, normaliser statistics) and
`NAME.json` (format version, env, observation/goal layout, action scale, network
shape, library versions).

    python -m sicm_jax.export RUN_DIR [--seed K] [--epoch E] [--out PATH]
    python -m sicm_jax.export RUN_DIR/checkpoints/E [--seed K] [--out PATH]
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import numpy as np

from sicm_jax import cli
from sicm_jax.deploy import FORMAT, FORMAT_VERSION


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("sicm-jax", "jax", "flax", "mujoco", "mujoco-mjx", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def write(path: str, policy_params: dict, config, env) -> str:
    """Write `path`.npz/.json from `Trainer.policy_params(state)` of one seed."""
    from envs.registry import ACTION_SCALE, OBSERVATION_LAYOUT

    layers = policy_params["actor"]["params"]["MLP_0"]
    n = len(layers)
    arrays = {}
    for i in range(n):
        arrays[f"kernel_{i}"] = np.asarray(layers[f"Dense_{i}"]["kernel"], np.float32)
        arrays[f"bias_{i}"] = np.asarray(layers[f"Dense_{i}"]["bias"], np.float32)
    for name in ("obs", "goal"):
        stats = policy_params[f"{name}_norm"]
        arrays[f"{name}_mean"] = np.asarray(stats.mean, np.float32)
        arrays[f"{name}_std"] = np.asarray(stats.std, np.float32)
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"refusing to export {path}: {name} has non-finite values")
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "env": config.env,
        "method": config.method,
        "seed_config": config.seed,
        "observation_size": int(env.observation_dim),
        "goal_size": int(env.goal_size),
        "action_size": int(env.action_size),
        "observation_layout": [list(x) for x in OBSERVATION_LAYOUT[config.env]],
        "goal": "desired position of the grip site (Reach) or of the object (m, world frame)",
        "action": "dx, dy, dz of the gripper in units of action_scale metres per 25 Hz step; finger command",
        "action_scale": ACTION_SCALE,
        "control_dt": 0.04,
        "clip_obs": config.clip_obs,
        "norm_clip": config.norm_clip,
        "n_layers": n,
        "hidden": [int(arrays[f"kernel_{i}"].shape[1]) for i in range(n - 1)],
        "activation": "relu",
        "output": "tanh",
        "versions": _versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    npz, js = path + ".npz", path + ".json"
    if _same_policy(npz, js, arrays, meta):  # a finished run collected again: unchanged
        return path
    os.makedirs(os.path.dirname(os.path.abspath(npz)), exist_ok=True)
    # Write both under temporary names, then rename: never a half-written pair.
    with open(npz + ".tmp", "wb") as f:
        np.savez(f, **arrays)
    with open(js + ".tmp", "w") as f:
        json.dump(meta, f, indent=2)
    os.replace(npz + ".tmp", npz)
    os.replace(js + ".tmp", js)
    return path


def _same_policy(npz: str, js: str, arrays: dict[str, np.ndarray], meta: dict) -> bool:
    """Whether `npz`/`js` already hold these arrays and metadata, all but the time they
    were created: then they are left as they are, creation time included."""
    try:
        with open(js) as f:
            old = json.load(f)
        with np.load(npz, allow_pickle=False) as z:
            same = sorted(z.files) == sorted(arrays) and all(
                np.array_equal(z[k], a) and z[k].dtype == a.dtype for k, a in arrays.items()
            )
    except Exception:  # absent, damaged or foreign files (zip, JSON, pickle errors): rewrite
        return False
    if not isinstance(old, dict):
        return False
    drop = lambda m: {k: v for k, v in m.items() if k != "created"}  # noqa: E731
    return same and drop(old) == json.loads(json.dumps(drop(meta)))


def _split_checkpoint_path(path: str, epoch: int | None) -> tuple[str, int | None]:
    """RUN_DIR/checkpoints/E (a checkpoint) -> (RUN_DIR, E); a run directory as is."""
    path = os.path.abspath(path)
    parent, name = os.path.split(path)
    if os.path.basename(parent) == "checkpoints" and name.isdigit():
        if epoch is not None and epoch != int(name):
            raise ValueError(
                f"{path} is the checkpoint of epoch {name}, but --epoch {epoch} was given"
            )
        return os.path.dirname(parent), int(name)
    return path, epoch


def export_run(
    run_dir: str, seed_index: int = 0, epoch: int | None = None, out: str | None = None
) -> str:
    """Restore a checkpoint of `run_dir` and export one seed's policy."""
    from sicm_jax.config import TrainConfig

    run_dir, epoch = _split_checkpoint_path(run_dir, epoch)
    cfg_path = os.path.join(run_dir, "config.json")
    if not os.path.exists(cfg_path):
        raise FileNotFoundError(f"{run_dir} has no config.json: not a sicm_jax run directory")
    with open(cfg_path) as f:
        config = TrainConfig.from_dict(json.load(f))
    if not 0 <= seed_index < config.seeds:
        raise ValueError(
            f"seed index {seed_index} out of range: the run has {config.seeds} seed(s)"
        )
    # JAX and MuJoCo load only now, for a directory that is a run
    import jax

    from sicm_jax.runner import load_state
    from sicm_jax.train import make_train

    trainer = make_train(config).trainer
    state, epoch = load_state(trainer, run_dir, epoch)
    one = jax.tree.map(lambda x: x[seed_index], state)
    out = out or os.path.join(run_dir, f"policy_seed{config.seed + seed_index}_epoch{epoch}")
    return write(out, trainer.policy_params(one), config, trainer.env)


def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(prog="python -m sicm_jax.export", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "run_dir", help="a run directory of python -m sicm_jax.run, or one of its checkpoints/E"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="index of the seed within the run (default 0)"
    )
    p.add_argument("--epoch", type=int, default=None, help="checkpoint epoch (default: latest)")
    p.add_argument("--out", default=None, help="output path without extension")
    args = p.parse_args(argv)
    try:
        path = export_run(args.run_dir, args.seed, args.epoch, args.out)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}.npz and {path}.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
