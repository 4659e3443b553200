"""FetchReach: move the grip site to a goal anywhere in a 0.3 m cube (FetchReach-v4)."""

from envs.task_config import FetchConfig

DEFAULT_CONFIG = FetchConfig(
    scene="reach",
    has_object=False,
    block_gripper=True,
    target_in_the_air=True,
    init_grip_pos=(1.3418334, 0.74910102, 0.53473344),
    goal_center=(1.3418337, 0.74910102, 0.53473237),
    init_finger_qpos=(3.84635509e-04, 1.03888052e-05),
    init_grip_vel=(-1.49659e-04, -2.13982e-06, 5.33139e-04),
    init_finger_vel=(1.54951e-04, -6.34152e-05),
)
