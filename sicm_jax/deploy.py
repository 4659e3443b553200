"""Run an exported policy with numpy alone: no JAX, flax or MuJoCo needed to import.

    from sicm_jax.deploy import Policy
    policy = Policy.load("runs/reach/policy_seed0")        # .npz + .json
    action = policy(observation, desired_goal)              # numpy in, numpy out

`python -m sicm_jax.deploy PATH env=FetchPush-v4 episodes=50` drives Gymnasium-Robotics'
own env (native MuJoCo, not our MJX scene) closed loop and prints the success rate:
the sim-to-sim check that mirrors the paper's transfer to a real arm. `RobotLoop`
is the same loop for a robot: an observation source, an action sink, and the
sim<->robot coordinate transforms of the paper's Fig. 5.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

FORMAT = "sicm_jax.policy"
FORMAT_VERSION = 1


class PolicyFormatError(ValueError):
    """The file is not a policy this version can run (wrong layout or format)."""


def _paths(path: str) -> tuple[str, str]:
    """'run/policy_seed0', '.npz' or '.json' -> both file names."""
    for ext in (".npz", ".json"):
        if path.endswith(ext):
            path = path[: -len(ext)]
    return path + ".npz", path + ".json"


# Metadata keys the runner needs, with their JSON types.
META_KEYS: dict[str, type | tuple[type, ...]] = {
    "env": str,
    "observation_size": int,
    "goal_size": int,
    "action_size": int,
    "observation_layout": list,
    "clip_obs": (int, float),
    "norm_clip": (int, float),
    "n_layers": int,
}


def _read_meta(json_path: str) -> dict:
    try:
        with open(json_path) as f:
            meta = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PolicyFormatError(f"{json_path} is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise PolicyFormatError(
            f"{json_path} holds a JSON {type(meta).__name__}, not the policy's metadata object"
        )
    return meta


def _check_meta(meta: dict, json_path: str) -> None:
    for key, kind in META_KEYS.items():
        if key not in meta:
            raise PolicyFormatError(f"{json_path} lacks the key {key!r}")
        value = meta[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise PolicyFormatError(f"{json_path}: {key!r} is {value!r}, not a {kind}")
    if meta["n_layers"] < 1:
        raise PolicyFormatError(f"{json_path}: n_layers must be >= 1, got {meta['n_layers']}")
    layout = meta["observation_layout"]
    if not all(isinstance(x, list) and len(x) == 2 and isinstance(x[1], int) for x in layout):
        raise PolicyFormatError(f"{json_path}: observation_layout must be [[name, size], ...]")


def _read_arrays(npz_path: str) -> dict[str, np.ndarray]:
    """The .npz's arrays, or a PolicyFormatError saying the file is damaged: an export
    writes plain arrays only (no pickled objects), so anything else is not ours."""
    if os.path.getsize(npz_path) == 0:
        raise PolicyFormatError(f"{npz_path} is empty (0 bytes): re-export the policy")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # zipfile/EOF/format errors from a damaged or foreign file
        raise PolicyFormatError(
            f"{npz_path} is damaged or not a policy's .npz ({type(e).__name__}): "
            "re-export it with python -m sicm_jax.export RUN_DIR"
        ) from None


@dataclass
class Policy:
    """The exported deterministic actor: clip -> normalise -> MLP (ReLU) -> tanh."""

    meta: dict
    kernels: list[np.ndarray]
    biases: list[np.ndarray]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    goal_mean: np.ndarray
    goal_std: np.ndarray

    @classmethod
    def load(cls, path: str, expect_env: str | None = None) -> Policy:
        """Load `path`(.npz/.json); with `expect_env`, also check the observation layout
        matches that task's (so a Push policy is not run on Reach by mistake)."""
        npz_path, json_path = _paths(path)
        for p in (npz_path, json_path):
            if not os.path.exists(p):
                raise FileNotFoundError(f"policy file {p} not found (export writes .npz + .json)")
        meta = _read_meta(json_path)
        if meta.get("format") != FORMAT:
            raise PolicyFormatError(
                f"{json_path} is not a {FORMAT} file (format={meta.get('format')!r})"
            )
        version = meta.get("format_version")
        if not isinstance(version, int) or version > FORMAT_VERSION:
            raise PolicyFormatError(
                f"{json_path} has format version {version!r}; this sicm_jax reads up to "
                f"{FORMAT_VERSION}: upgrade sicm_jax to run it"
            )
        _check_meta(meta, json_path)
        arrays = _read_arrays(npz_path)
        n = meta["n_layers"]
        names = [f"{w}_{i}" for i in range(n) for w in ("kernel", "bias")]
        names += ["obs_mean", "obs_std", "goal_mean", "goal_std"]
        for name in names:
            if name not in arrays:
                raise PolicyFormatError(f"{npz_path} lacks array {name!r}")
            a = arrays[name]
            if not np.issubdtype(a.dtype, np.floating):
                raise PolicyFormatError(
                    f"{npz_path}: array {name!r} has dtype {a.dtype}, not float"
                )
            if not np.all(np.isfinite(a)):
                raise PolicyFormatError(f"{npz_path}: array {name!r} has non-finite values")
        want_dims = {"kernel": 2, "bias": 1, "obs": 1, "goal": 1}
        for name in names:
            if arrays[name].ndim != want_dims[name.split("_")[0]]:
                raise PolicyFormatError(
                    f"{npz_path}: array {name!r} has shape {arrays[name].shape}"
                )
        if np.any(arrays["obs_std"] <= 0) or np.any(arrays["goal_std"] <= 0):
            raise PolicyFormatError(f"{npz_path}: normaliser std must be > 0")
        f32 = lambda k: arrays[k].astype(np.float32)  # noqa: E731
        kernels = [f32(f"kernel_{i}") for i in range(n)]
        biases = [f32(f"bias_{i}") for i in range(n)]
        norms = {k: f32(k) for k in ("obs_mean", "obs_std", "goal_mean", "goal_std")}
        for i, (k, b_) in enumerate(zip(kernels, biases)):
            if b_.shape != (k.shape[1],):
                raise PolicyFormatError(
                    f"{npz_path}: bias_{i} has shape {b_.shape}, kernel_{i} {k.shape}"
                )
        policy = cls(meta=meta, kernels=kernels, biases=biases, **norms)
        policy._check_shapes()
        if expect_env is not None:
            policy.check_layout(expect_env)
        return policy

    def _check_shapes(self) -> None:
        m = self.meta
        n_in = m["observation_size"] + m["goal_size"]
        layout_size = sum(size for _, size in m["observation_layout"])
        if layout_size != m["observation_size"]:
            raise PolicyFormatError(
                f"observation_layout sums to {layout_size}, not {m['observation_size']}"
            )
        if self.kernels[0].shape[0] != n_in or self.kernels[-1].shape[1] != m["action_size"]:
            raise PolicyFormatError(
                f"network maps {self.kernels[0].shape[0]} -> {self.kernels[-1].shape[1]}, "
                f"metadata says {n_in} -> {m['action_size']}"
            )
        for a, b in zip(self.kernels[:-1], self.kernels[1:]):
            if a.shape[1] != b.shape[0]:
                raise PolicyFormatError("layer sizes do not chain")
        if self.obs_mean.shape != (m["observation_size"],) or self.goal_mean.shape != (
            m["goal_size"],
        ):
            raise PolicyFormatError("normaliser statistics do not match the observation/goal sizes")

    def check_layout(self, env: str) -> None:
        """Raise PolicyFormatError unless this policy was trained on `env`'s layout."""
        from envs.registry import GOAL_SIZE, OBSERVATION_LAYOUT, canonical_name

        name = canonical_name(env)
        want = [list(x) for x in OBSERVATION_LAYOUT[name]]
        got = [list(x) for x in self.meta["observation_layout"]]
        if got != want or self.meta["goal_size"] != GOAL_SIZE:
            raise PolicyFormatError(
                f"policy was trained on {self.meta['env']!r} with observation layout {got}; "
                f"{name!r} needs {want}"
            )

    @property
    def env(self) -> str:
        return self.meta["env"]

    def __call__(self, observation: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """Action(s) in [-1, 1]^4 for one observation or a batch (leading axes kept)."""
        m = self.meta
        o = np.clip(np.asarray(observation, np.float32), -m["clip_obs"], m["clip_obs"])
        g = np.clip(np.asarray(desired_goal, np.float32), -m["clip_obs"], m["clip_obs"])
        o = np.clip((o - self.obs_mean) / self.obs_std, -m["norm_clip"], m["norm_clip"])
        g = np.clip((g - self.goal_mean) / self.goal_std, -m["norm_clip"], m["norm_clip"])
        x = np.concatenate([o, g], axis=-1)
        for k, b in zip(self.kernels[:-1], self.biases[:-1]):
            x = np.maximum(x @ k + b, 0.0)
        return np.tanh(x @ self.kernels[-1] + self.biases[-1])


# --------------------------------------------------------------- robot loop
def identity(x: np.ndarray) -> np.ndarray:
    return x


@dataclass
class RobotLoop:
    """Closed-loop execution on a robot (paper, Fig. 5).

    `observe()` returns the robot-frame observation dict (observation, desired_goal);
    `robot_to_sim` maps it into the frame the policy was trained in (positions of the
    gripper, object and goal); the policy's action (gripper displacement in the sim
    frame, in units of `action_scale` metres, plus the finger command) goes through
    `sim_to_robot_action` to `act(action)`. The transforms default to identity.
    """

    policy: Policy
    observe: Callable[[], dict]
    act: Callable[[np.ndarray], None]
    robot_to_sim: Callable[[dict], dict] = identity
    sim_to_robot_action: Callable[[np.ndarray], np.ndarray] = identity
    period_s: float = 0.04  # 25 Hz, the training control rate
    sleep: Callable[[float], None] = time.sleep
    history: list = field(default_factory=list)

    def step(self) -> np.ndarray:
        obs = self.robot_to_sim(self.observe())
        action = self.policy(obs["observation"], obs["desired_goal"])
        robot_action = self.sim_to_robot_action(action)
        self.act(robot_action)
        self.history.append((obs, action))
        return robot_action

    def run(self, steps: int) -> list:
        for _ in range(steps):
            t0 = time.perf_counter()
            self.step()
            self.sleep(max(0.0, self.period_s - (time.perf_counter() - t0)))
        return self.history


def rigid_transform(
    rotation: np.ndarray, translation: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
    """p -> R p + t for points [..., 3]: the usual calibrated camera/robot-to-sim map."""
    r, t = np.asarray(rotation, float), np.asarray(translation, float)
    return lambda p: np.asarray(p) @ r.T + t


# ------------------------------------------------------------- gymnasium run
def run_gymnasium(policy: Policy, env_id: str, episodes: int, seed: int = 0) -> dict:
    """Closed loop on Gymnasium-Robotics' FetchX-v4 (native MuJoCo): each episode's
    success and its final distance between achieved and desired goal (m), which says
    how near the 5 cm threshold a success or a miss ended."""
    from envs.reference import make_gym

    policy.check_layout(env_id)
    env = make_gym(env_id)
    successes, distances = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        info = {"is_success": 0.0}
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(
                policy(obs["observation"], obs["desired_goal"])
            )
            done = terminated or truncated
        successes.append(float(info["is_success"]))
        distances.append(float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])))
    env.close()
    return {
        "env": env_id,
        "episodes": episodes,
        "success_rate": float(np.mean(successes)),
        "successes": successes,
        "final_distances": distances,
    }


def _int_option(opts: dict[str, str], key: str, default: int) -> int:
    try:
        return int(opts.get(key, default))
    except ValueError:
        raise ValueError(f"{key} must be an integer, got {opts[key]!r}") from None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = "usage: python -m sicm_jax.deploy POLICY [env=FetchReach-v4] [episodes=50] [seed=0]"
    if not argv or argv[0] in ("-h", "--help"):
        print(usage)
        return 0 if argv else 2
    path, opts = argv[0], {}
    for a in argv[1:]:
        if "=" not in a:
            print(f"error: expected key=value, got {a!r}\n{usage}", file=sys.stderr)
            return 2
        k, v = a.split("=", 1)
        if k not in ("env", "episodes", "seed"):
            print(
                f"error: unknown option {k!r}; valid: env, episodes, seed\n{usage}", file=sys.stderr
            )
            return 2
        opts[k] = v
    try:
        policy = Policy.load(path)
        from envs.registry import gym_id

        env_id = opts.get("env", gym_id(policy.env))
        episodes, seed = _int_option(opts, "episodes", 50), _int_option(opts, "seed", 0)
        if episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        result = run_gymnasium(policy, env_id, episodes, seed)
    except (PolicyFormatError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"{env_id}: success rate {result['success_rate']:.3f} over {episodes} episodes (policy {path})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
