"""FetchReach: move the grip site to a goal anywhere in a 0.3 m cube (FetchReach-v4)."""

from envs.base import FetchConfig

DEFAULT_CONFIG = FetchConfig(
    scene="reach",
    has_object=False,
    block_gripper=True,
    target_in_the_air=True,
    init_grip_pos=(1.3418334, 0.74910102, 0.53473344),
    goal_center=(1.3418337, 0.74910102, 0.53473237),
    init_finger_qpos=(3.84635509e-04, 1.03888052e-05),
)
