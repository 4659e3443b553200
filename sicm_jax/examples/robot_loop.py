"""Example: drive a "robot" whose frame differs from the simulator's through RobotLoop.

The robot here is Gymnasium-Robotics' FetchReach-v4 seen through a calibration: its
positions are reported rotated by 90 degrees about z and shifted, as a camera or arm
base frame would report them, and it takes displacement commands in that frame. The
loop maps observations into the sim frame, runs the numpy policy, and maps actions
back: exactly the transform chain of the paper's Fig. 5. Replace `FakeRobot` with your
driver (read positions from your perception, send end-effector increments).

    python -m sicm_jax.examples.robot_loop runs/reach/policy_seed0 [episodes=10]
"""

from __future__ import annotations

import sys

import numpy as np

from sicm_jax.deploy import Policy, RobotLoop, rigid_transform

# robot frame = R @ sim frame + t
R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
T = np.array([0.4, -1.2, 0.05])


class FakeRobot:
    """FetchReach-v4 reporting and accepting robot-frame quantities."""

    def __init__(self, seed: int = 0):
        from envs.reference import make_gym

        self.env = make_gym("FetchReach-v4")
        self.to_robot = rigid_transform(R, T)
        self.seed = seed
        self.success = 0.0

    def reset(self) -> None:
        self.obs, _ = self.env.reset(seed=self.seed)
        self.seed += 1

    def observe(self) -> dict:
        o = self.obs["observation"].copy()
        o[0:3] = self.to_robot(o[0:3])  # gripper position
        o[5:8] = o[5:8] @ R.T  # gripper velocity (a direction: rotate only)
        return {"observation": o, "desired_goal": self.to_robot(self.obs["desired_goal"])}

    def act(self, robot_action: np.ndarray) -> None:
        sim_action = np.concatenate([robot_action[:3] @ R, robot_action[3:]])  # robot -> sim
        self.obs, _, _, _, info = self.env.step(sim_action)
        self.success = float(info["is_success"])


def robot_to_sim(obs: dict) -> dict:
    """The calibration inverse: robot-frame observation -> the frame the policy knows."""
    to_sim = rigid_transform(R.T, -R.T @ T)
    o = obs["observation"].copy()
    o[0:3] = to_sim(o[0:3])
    o[5:8] = o[5:8] @ R
    return {"observation": o, "desired_goal": to_sim(obs["desired_goal"])}


def sim_to_robot_action(action: np.ndarray) -> np.ndarray:
    return np.concatenate([action[:3] @ R.T, action[3:]])


def run(policy_path: str, episodes: int = 10) -> float:
    policy = Policy.load(policy_path, expect_env="reach")
    robot = FakeRobot()
    loop = RobotLoop(
        policy, robot.observe, robot.act, robot_to_sim, sim_to_robot_action, sleep=lambda s: None
    )
    successes = []
    for _ in range(episodes):
        robot.reset()
        loop.run(50)
        successes.append(robot.success)
    return float(np.mean(successes))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        print(__doc__)
        sys.exit(2)
    n = int(sys.argv[2].split("=", 1)[1]) if len(sys.argv) > 2 else 10
    print(f"robot-frame FetchReach: success rate {run(sys.argv[1], n):.3f} over {n} episodes")
