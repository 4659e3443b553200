"""The Fetch tasks as pure MJX functions: `reset(key) -> State`, `step(state, action) -> State`.

What is shared by Reach, Push and PickAndPlace lives here: the mocap action, the
observation layout, goal and object sampling, the sparse reward and the success test,
all following Gymnasium-Robotics' `MujocoFetchEnv` (FetchX-v4). The task modules only
choose a scene and a config. The physics scenes are in `envs/xmls/` and every way they
differ from the stock model is listed in `envs/README.md`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
from importlib import resources
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs._mjx import mjx
from envs.batched import all_batched
from envs.rotations import euler_to_quat, mat_to_euler, quat_to_mat
from envs.task_config import FetchConfig, Vec3  # noqa: F401  (re-exported)


@functools.partial(jax.jit, static_argnums=2)
def _substeps(model: mjx.Model, data: mjx.Data, n: int) -> mjx.Data:
    """n MuJoCo steps. Its own jit so that JAX traces MJX's step once per process and
    shapes, and reuses that jaxpr (and its vmapped forms) in every program and in each
    pass of a scan's batching rule, instead of tracing the step again each time."""
    return jax.lax.fori_loop(0, n, lambda _, d: mjx.step(model, d), all_batched(data))


@struct.dataclass
class State:
    """Everything one environment carries between steps (a pytree, so it vmaps)."""

    data: mjx.Data
    obs: dict[str, jax.Array]
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]

    @property
    def pipeline_state(self) -> mjx.Data:
        """brax's name for `data` (`brax.envs.State.pipeline_state`)."""
        return self.data


def _replace(self: State, **updates: Any) -> State:
    """`dataclasses.replace`, also accepting brax's `pipeline_state=` for `data`, so that
    brax's own training wrappers (which replace `pipeline_state`) run on these states."""
    if "pipeline_state" in updates:
        updates["data"] = updates.pop("pipeline_state")
    return dataclasses.replace(self, **updates)


State.replace = _replace  # flax.struct sets `replace` itself; this extends it


class FetchEnv:
    """One Fetch task. Stateless: all state is in the `State` pytree."""

    def __init__(self, config: FetchConfig):
        self.config = config
        xml = resources.files("envs").joinpath("xmls", f"{config.scene}.xml")
        with resources.as_file(xml) as path:
            mj_model = mujoco.MjModel.from_xml_path(str(path))
        mj_model.opt.timestep = config.sim_dt
        mj_model.opt.iterations = config.solver_iterations
        mj_model.opt.ls_iterations = config.ls_iterations
        self.mj_model = mj_model
        # This process's own first device: under jax.distributed, MJX's default
        # (jax.devices()[0]) belongs to process 0 and the others cannot use it.
        device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(mj_model, device=device)
        self._data0 = mjx.make_data(self.mjx_model, device=device)

        def qadr(name: str) -> int:
            return int(mj_model.jnt_qposadr[mj_model.joint(name).id])

        def vadr(name: str) -> int:
            return int(mj_model.jnt_dofadr[mj_model.joint(name).id])

        self._slide_q = qadr("robot0:grip_slide_x")
        self._slide_v = vadr("robot0:grip_slide_x")
        self._finger_q = [
            qadr("robot0:r_gripper_finger_joint"),
            qadr("robot0:l_gripper_finger_joint"),
        ]
        self._finger_v = [
            vadr("robot0:r_gripper_finger_joint"),
            vadr("robot0:l_gripper_finger_joint"),
        ]
        self._actuator_q = [int(mj_model.jnt_qposadr[j]) for j in mj_model.actuator_trnid[:, 0]]
        if config.has_object:
            self._obj_q = qadr("object0:joint")
            self._obj_v = vadr("object0:joint")
        if config.block_gripper == bool(mj_model.nu):
            raise ValueError("a blocked gripper must have no finger actuators and vice versa")

        # Constant offsets, from the compiled model at qpos0: the gripper body's world
        # position at zero slide and the grip site's offset from that body.
        d = mujoco.MjData(mj_model)
        mujoco.mj_forward(mj_model, d)
        gripper = mj_model.body("robot0:gripper_link").id
        fdt = jnp.result_type(float)  # float64 only under jax_enable_x64
        self._body0 = jnp.asarray(d.xpos[gripper], fdt)
        self._site_offset = jnp.asarray(
            d.site_xpos[mj_model.site("robot0:grip").id] - d.xpos[gripper], fdt
        )
        self._goal_center = jnp.asarray(config.goal_center, fdt)
        self._ws_low = jnp.asarray(config.workspace_low, fdt)
        self._ws_high = jnp.asarray(config.workspace_high, fdt)
        if config.has_object:
            # The block rests on "table0_top", a plane at the table's top face (MJX's
            # box-box contacts made a pushed block drift; envs/README.md). A plane has no
            # edges, so it only holds the block while the block's centre is above the
            # table top and not already far below it: a block pushed off the table falls.
            table = mj_model.geom("table0").id
            centre, half = d.geom_xpos[table], mj_model.geom_size[table]
            self._table_top = mj_model.geom("table0_top").id
            self._table_lo = jnp.asarray(centre[:2] - half[:2], fdt)
            self._table_hi = jnp.asarray(centre[:2] + half[:2], fdt)
            self._table_z = float(centre[2] + half[2])

    def with_model(self, mjx_model: mjx.Model) -> FetchEnv:
        """The same task on other physics parameters (e.g. traced ones, for fitting or
        domain randomisation); the model must come from `self.mjx_model.replace(...)`."""
        clone = copy.copy(self)
        clone.mjx_model = mjx_model
        return clone

    def fingerprint(self) -> str:
        """A short hash of what decides this env's physics and task semantics: the
        compiled MuJoCo model it was built from (every parameter, in MuJoCo's binary
        format) and its FetchConfig. A run records it, so that resuming on changed
        physics (an edited scene XML, another sim_dt) is caught instead of mixing two."""
        blob = np.empty(mujoco.mj_sizeModel(self.mj_model), np.uint8)
        mujoco.mj_saveModel(self.mj_model, None, blob)
        digest = hashlib.sha256(blob.tobytes())
        digest.update(json.dumps(dataclasses.asdict(self.config), sort_keys=True).encode())
        return digest.hexdigest()[:16]

    @property
    def unwrapped(self) -> FetchEnv:
        return self

    # ------------------------------------------------------------------ sizes
    @property
    def observation_dim(self) -> int:
        """Length of `obs["observation"]` (25; Reach 10)."""
        return 25 if self.config.has_object else 10

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        """Shapes of the observation dict, in the form brax and mujoco_playground give
        for dict observations (`jax.tree.map(lambda x: x.shape, obs)`)."""
        return {
            "observation": (self.observation_dim,),
            "achieved_goal": (self.goal_size,),
            "desired_goal": (self.goal_size,),
        }

    @property
    def goal_size(self) -> int:
        return 3

    @property
    def action_size(self) -> int:
        return 4

    @property
    def episode_length(self) -> int:
        """The episode length FetchX-v4 uses (50). The task itself has no time limit
        and no terminal states; `envs.EpisodeLimit` applies this one."""
        return self.config.episode_length

    # ------------------------------------------------------------ reward/success
    def goal_distance(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        return jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """Fetch's sparse reward, -1 unless within `distance_threshold`; any leading shape."""
        d = self.goal_distance(achieved_goal, desired_goal)
        return -(d > self.config.distance_threshold).astype(jnp.float32)

    def is_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        d = self.goal_distance(achieved_goal, desired_goal)
        return (d < self.config.distance_threshold).astype(jnp.float32)

    # ------------------------------------------------------------------ reset
    def _sample_object_xy(self, key: jax.Array) -> jax.Array:
        """Uniform in the square around the gripper, resampled until >= 0.1 m away."""
        c, r = self._goal_center[:2], self.config.obj_range

        def draw(k: jax.Array) -> jax.Array:
            return c + jax.random.uniform(k, (2,), minval=-r, maxval=r)

        def too_close(carry: tuple[jax.Array, jax.Array]) -> jax.Array:
            return jnp.linalg.norm(carry[1] - c) < self.config.object_min_distance

        def redraw(carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
            k, sub = jax.random.split(carry[0])
            return k, draw(sub)

        k, sub = jax.random.split(key)
        return jax.lax.while_loop(too_close, redraw, (k, draw(sub)))[1]

    def _sample_goal(self, key: jax.Array) -> jax.Array:
        cfg = self.config
        k_xyz, k_air, k_h = jax.random.split(key, 3)
        goal = self._goal_center + jax.random.uniform(
            k_xyz, (3,), minval=-cfg.target_range, maxval=cfg.target_range
        )
        if not cfg.has_object:
            return goal
        goal = goal + cfg.target_offset
        z = jnp.asarray(cfg.height_offset, goal.dtype)
        if cfg.target_in_the_air:
            in_air = jax.random.uniform(k_air) < cfg.air_goal_probability
            z = z + jnp.where(in_air, jax.random.uniform(k_h, maxval=cfg.air_goal_height), 0.0)
        return goal.at[2].set(z)

    def reset(self, key: jax.Array) -> State:
        """A new episode: object and goal sampled as FetchX-v4 samples them."""
        key, k_obj, k_goal = jax.random.split(key, 3)
        object_xy = self._sample_object_xy(k_obj) if self.config.has_object else None
        return self.reset_to(key, self._sample_goal(k_goal), object_xy)

    def reset_to(
        self, key: jax.Array, goal: jax.Array, object_xy: jax.Array | None = None
    ) -> State:
        """A new episode with a given goal (and object position, for Push/PickAndPlace):
        to replay a Gymnasium episode or evaluate on fixed initial conditions."""
        cfg = self.config
        if cfg.has_object and object_xy is None:
            raise ValueError(f"{cfg.scene} has an object: reset_to needs object_xy")
        qpos = self._data0.qpos
        body = jnp.asarray(cfg.init_grip_pos, self._body0.dtype) - self._site_offset
        qpos = qpos.at[self._slide_q : self._slide_q + 3].set(body - self._body0)
        qpos = qpos.at[jnp.array(self._finger_q)].set(jnp.asarray(cfg.init_finger_qpos))
        if cfg.has_object:
            xy = jnp.asarray(object_xy, self._body0.dtype)
            obj = jnp.concatenate([xy, jnp.array([cfg.height_offset, 1.0, 0.0, 0.0, 0.0])])
            qpos = qpos.at[self._obj_q : self._obj_q + 7].set(obj)
        qvel = jnp.zeros_like(self._data0.qvel)
        qvel = qvel.at[self._slide_v : self._slide_v + 3].set(jnp.asarray(cfg.init_grip_vel))
        qvel = qvel.at[jnp.array(self._finger_v)].set(jnp.asarray(cfg.init_finger_vel))
        data = self._data0.replace(qpos=qpos, qvel=qvel, mocap_pos=body[None])
        goal = jnp.asarray(goal, jnp.result_type(float))
        obs = self._observe(data, goal)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "is_success": self.is_success(obs["achieved_goal"], goal),
            "nan_reset": zero,
            "rng": key,
        }
        metrics = {"nan_resets": jnp.zeros((), jnp.int32)}
        reward = self.compute_reward(obs["achieved_goal"], goal)
        return State(data=data, obs=obs, reward=reward, done=zero, metrics=metrics, info=info)

    def state_from_obs(self, obs: dict[str, jax.Array], key: jax.Array | None = None) -> State:
        """A state whose observation is `obs` (e.g. one logged from FetchX-v4).

        Our simulation state is fully observed: gripper position and velocity, fingers,
        and the object's pose and velocity are all in the observation, so this inverts
        the observation map exactly (up to float rounding)."""
        cfg, dt = self.config, self.config.ctrl_dt
        o = jnp.asarray(obs["observation"])
        goal = jnp.asarray(obs["desired_goal"])
        i_fingers, i_grip_vel, i_finger_vel = (3, 5, 8) if not cfg.has_object else (9, 20, 23)
        qpos, qvel = self._data0.qpos, self._data0.qvel
        grip = o[:3]
        grip_vel = o[i_grip_vel : i_grip_vel + 3] / dt
        qpos = qpos.at[self._slide_q : self._slide_q + 3].set(
            grip - self._site_offset - self._body0
        )
        qvel = qvel.at[self._slide_v : self._slide_v + 3].set(grip_vel)
        qpos = qpos.at[jnp.array(self._finger_q)].set(o[i_fingers : i_fingers + 2])
        qvel = qvel.at[jnp.array(self._finger_v)].set(o[i_finger_vel : i_finger_vel + 2] / dt)
        if cfg.has_object:
            quat = euler_to_quat(o[11:14])
            omega_world = o[17:20] / dt
            qpos = qpos.at[self._obj_q : self._obj_q + 7].set(jnp.concatenate([o[3:6], quat]))
            qvel = qvel.at[self._obj_v : self._obj_v + 3].set(o[14:17] / dt + grip_vel)
            qvel = qvel.at[self._obj_v + 3 : self._obj_v + 6].set(quat_to_mat(quat).T @ omega_world)
        data = self._data0.replace(qpos=qpos, qvel=qvel, mocap_pos=(grip - self._site_offset)[None])
        state = self.reset_to(
            jax.random.PRNGKey(0) if key is None else key,
            goal,
            o[3:5] if cfg.has_object else None,
        )
        observed = self._observe(data, goal)
        return state.replace(
            data=data,
            obs=observed,
            reward=self.compute_reward(observed["achieved_goal"], goal),
            info={**state.info, "is_success": self.is_success(observed["achieved_goal"], goal)},
        )

    # ------------------------------------------------------------------- step
    def _physics(self, data: mjx.Data, action: jax.Array) -> mjx.Data:
        cfg = self.config
        a = jnp.clip(action, -1.0, 1.0)
        # Gymnasium first puts the mocap on the gripper body, then offsets it.
        body = self._body0 + data.qpos[self._slide_q : self._slide_q + 3]
        site_target = body + self._site_offset + cfg.action_scale * a[:3]
        site_target = jnp.clip(site_target, self._ws_low, self._ws_high)
        data = data.replace(mocap_pos=(site_target - self._site_offset)[None])
        if not cfg.block_gripper:
            data = data.replace(ctrl=data.qpos[jnp.array(self._actuator_q)] + a[3])
        model = self._with_table_support(self.mjx_model, data) if cfg.has_object else self.mjx_model
        data = _substeps(model, data, cfg.n_substeps)
        if cfg.block_gripper:
            data = data.replace(qpos=data.qpos.at[jnp.array(self._finger_q)].set(0.0))
        return data

    def _with_table_support(self, model: mjx.Model, data: mjx.Data) -> mjx.Model:
        """The model with the table-top plane moved 10 m down when the block is not over
        the table (decided once per control step, from the block's centre), so that a
        block pushed past an edge falls to the floor as in FetchX-v4."""
        obj = data.qpos[self._obj_q : self._obj_q + 3]
        over = jnp.all((obj[:2] >= self._table_lo) & (obj[:2] <= self._table_hi))
        supported = over & (obj[2] > self._table_z - 0.1)
        drop = jnp.where(supported, 0.0, -10.0).astype(model.geom_pos.dtype)
        return model.replace(geom_pos=model.geom_pos.at[self._table_top, 2].add(drop))

    def step(self, state: State, action: jax.Array) -> State:
        data = self._physics(state.data, action)
        finite = jnp.isfinite(data.qpos).all() & jnp.isfinite(data.qvel).all()
        goal = state.obs["desired_goal"]
        obs = self._observe(data, goal)
        info = {
            **state.info,
            "is_success": self.is_success(obs["achieved_goal"], goal),
            "nan_reset": jnp.zeros((), jnp.float32),
        }
        # No terminal states and no time limit here (see `envs.EpisodeLimit`): done is 0.
        stepped = state.replace(
            data=data,
            obs=obs,
            reward=self.compute_reward(obs["achieved_goal"], goal),
            done=jnp.zeros((), jnp.float32),
            info=info,
        )
        return self._replace_if_not_finite(stepped, finite)

    def _replace_if_not_finite(self, stepped: State, finite: jax.Array) -> State:
        """A non-finite simulation is never returned: count it and start a new episode
        (done=1). Only what the task owns is replaced (data, obs, reward, done, its
        metrics and info keys); keys that wrappers added are kept from `stepped`."""
        rng, sub = jax.random.split(stepped.info["rng"])
        fresh = self.reset(sub)
        fresh = fresh.replace(
            done=jnp.ones((), jnp.float32),
            info={**fresh.info, "nan_reset": jnp.ones((), jnp.float32), "rng": rng},
            metrics={**fresh.metrics, "nan_resets": stepped.metrics["nan_resets"] + 1},
        )

        def pick(f, s):
            return jax.tree.map(lambda a, b: jnp.where(finite, b, a), f, s)

        def merge(f: dict, s: dict) -> dict:  # the task's keys picked, others kept
            return {**s, **pick(f, {k: s[k] for k in f})}

        return stepped.replace(
            data=pick(fresh.data, stepped.data),
            obs=pick(fresh.obs, stepped.obs),
            reward=pick(fresh.reward, stepped.reward),
            done=pick(fresh.done, stepped.done),
            metrics=merge(fresh.metrics, stepped.metrics),
            info=merge(fresh.info, stepped.info),
        )

    # ------------------------------------------------------------ observation
    def _observe(self, data: mjx.Data, goal: jax.Array) -> dict[str, jax.Array]:
        """FetchX-v4's observation dict; velocities are per control step (x ctrl_dt)."""
        dt = self.config.ctrl_dt
        qpos, qvel = data.qpos, data.qvel
        grip_pos = self._body0 + qpos[self._slide_q : self._slide_q + 3] + self._site_offset
        # The gripper only translates, so the grip site moves with the slide joints.
        grip_velp = qvel[self._slide_v : self._slide_v + 3] * dt
        gripper_state = qpos[jnp.array(self._finger_q)]
        gripper_vel = qvel[jnp.array(self._finger_v)] * dt
        if not self.config.has_object:
            observation = jnp.concatenate([grip_pos, gripper_state, grip_velp, gripper_vel])
            achieved = grip_pos
        else:
            object_pos = qpos[self._obj_q : self._obj_q + 3]
            rot = quat_to_mat(qpos[self._obj_q + 3 : self._obj_q + 7])
            object_rot = mat_to_euler(rot)
            # Free joint: linear velocity in world frame, angular velocity in body frame.
            object_velp = qvel[self._obj_v : self._obj_v + 3] * dt - grip_velp
            object_velr = rot @ qvel[self._obj_v + 3 : self._obj_v + 6] * dt
            observation = jnp.concatenate(
                [
                    grip_pos,
                    object_pos,
                    object_pos - grip_pos,
                    gripper_state,
                    object_rot,
                    object_velp,
                    object_velr,
                    grip_velp,
                    gripper_vel,
                ]
            )
            achieved = object_pos
        # float32 by default; float64 (FetchX-v4's dtype) when jax_enable_x64 is on.
        dtype = jnp.result_type(float)
        return {
            "observation": observation.astype(dtype),
            "achieved_goal": achieved.astype(dtype),
            "desired_goal": goal.astype(dtype),
        }
