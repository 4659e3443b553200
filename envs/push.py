"""FetchPush: push a block to a goal on the table with closed fingers (FetchPush-v4).

The gripper starts with its fingers resting on the table (gripper_extra_height 0),
still moving at 7.5 cm/s in -x: FetchX-v4's 10 settling steps leave the arm in motion.
"""

from envs.task_config import FetchConfig

DEFAULT_CONFIG = FetchConfig(
    scene="push",
    has_object=True,
    block_gripper=True,
    target_in_the_air=False,
    init_grip_pos=(1.3629774, 0.74910015, 0.41601129),
    goal_center=(1.36312667, 0.74909933, 0.41601132),
    init_finger_qpos=(-1.73174863e-06, 1.14490140e-03),
    init_grip_vel=(-7.46364e-02, 4.06541e-04, -5.80848e-06),
    init_finger_vel=(3.55635e-06, 1.31899e-03),
)
