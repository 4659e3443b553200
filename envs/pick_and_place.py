"""FetchPickAndPlace: grasp a block and bring it to a goal on the table or, half of the
time, up to 0.45 m above it (FetchPickAndPlace-v4)."""

from envs.task_config import FetchConfig

DEFAULT_CONFIG = FetchConfig(
    scene="pick_and_place",
    has_object=True,
    block_gripper=False,
    target_in_the_air=True,
    init_grip_pos=(1.3419334, 0.74910104, 0.53473345),
    goal_center=(1.3419337, 0.74910104, 0.53473238),
    init_finger_qpos=(5.18347259e-06, 6.34405461e-08),
    init_grip_vel=(-1.49656e-04, -1.95512e-06, 5.33098e-04),
    init_finger_vel=(-3.72206e-05, 4.93713e-06),
)
