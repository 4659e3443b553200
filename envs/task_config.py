"""`FetchConfig`, a task's semantics and simulation settings, in a module of its own
that imports neither JAX nor MuJoCo: the command line checks a run's options against
it (episode length, gamma) before anything heavy loads, so a bad option fails in a
fraction of a second."""

from __future__ import annotations

import dataclasses

Vec3 = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class FetchConfig:
    """Task semantics (copied from FetchX-v4) and simulation settings (ours).

    The stock-derived numbers (initial poses, goal centre, object height) were read off
    Gymnasium-Robotics 1.4.2 after `reset()`; `tests/test_parity.py` checks them against
    the live environment.
    """

    scene: str
    has_object: bool
    block_gripper: bool
    target_in_the_air: bool
    init_grip_pos: Vec3
    goal_center: Vec3  # Gymnasium's `initial_gripper_xpos`
    init_finger_qpos: tuple[float, float] = (0.0, 0.0)
    # Velocities at reset (m/s): FetchX-v4 saves qvel after settling the arm in
    # `_env_setup` and restores it on every reset.
    init_grip_vel: Vec3 = (0.0, 0.0, 0.0)
    init_finger_vel: tuple[float, float] = (0.0, 0.0)
    height_offset: float = 0.4248922232488584  # object centre z at reset
    target_offset: float = 0.0
    obj_range: float = 0.15
    target_range: float = 0.15
    object_min_distance: float = 0.1
    air_goal_probability: float = 0.5
    air_goal_height: float = 0.45
    distance_threshold: float = 0.05
    action_scale: float = 0.05
    episode_length: int = 50
    ctrl_dt: float = 0.04
    sim_dt: float = 0.005
    solver_iterations: int = 8
    ls_iterations: int = 2
    # Mocap targets (in grip-site coordinates) are kept inside the box the real arm can
    # reach; see envs/README.md.
    workspace_low: Vec3 = (0.65, -0.25, 0.38)
    workspace_high: Vec3 = (1.78, 1.72, 1.45)

    def __post_init__(self) -> None:
        positive = ("ctrl_dt", "sim_dt", "distance_threshold", "action_scale")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("episode_length", "solver_iterations", "ls_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        ratio = self.ctrl_dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"ctrl_dt={self.ctrl_dt} must be a whole multiple of sim_dt={self.sim_dt}"
            )
        for name in ("obj_range", "target_range", "object_min_distance", "air_goal_height"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.has_object and self.object_min_distance >= self.obj_range * 2**0.5:
            raise ValueError("object_min_distance leaves no room to place the object")
        if not 0.0 <= self.air_goal_probability <= 1.0:
            raise ValueError("air_goal_probability must be in [0, 1]")

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))
