"""The pure MJX environment of one task: ``reset(rng) -> state``, ``step(state, action) -> state``.

Per env (vmap for batches, lax.scan for time). One ``step`` = one 50 Hz control tick: the controller
turns the 66-d action (64 motion-token values + 2 grippers) into joint / finger targets held for 4
physics substeps of 5 ms; the root-assist wrench is recomputed every substep.

Faults: an env whose qpos/qvel become non-finite or explode (|qvel| > ``MAX_QVEL``) is marked ``nan`` and
frozen at its last good state; envs that succeed or fall are frozen too (their outcome is final).
Freezing is a per-env ``jnp.where``, so it never touches the other envs of the batch.

``CpuSim`` (envs/cpu_sim.py) runs the same task, reset, controller and predicates on C MuJoCo.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import controller as ctl
from envs import g1
from envs.tasks.base import SimModel, Task, build_sim, get_task

MAX_QVEL = 200.0
FALL_HEIGHT = 0.45


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class EnvState:
    data: object  # mjx.Data
    cstate: dict  # controller state
    info: dict  # task info (randomised goal parameters ...)
    t: jax.Array  # int32 control step
    success: jax.Array  # bool, latched
    success_t: jax.Array  # int32 first success step (-1 = never)
    fell: jax.Array  # bool, latched
    nan: jax.Array  # bool, latched (non-finite or exploding)

    @property
    def done(self):
        return self.success | self.fell | self.nan


def resolve_task(task) -> Task:
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        return get_task(task)
    raise TypeError(f"task must be a task name (str) or an envs.tasks.base.Task, got {type(task).__name__}")


class Env:
    """MJX env for ``task`` (name or Task). ``controller``: a TokenController (default: committed weights)."""

    def __init__(self, task, controller: ctl.TokenController | None = None, sim: SimModel | None = None):
        from mujoco import mjx

        self.task = resolve_task(task)
        self.sim = sim or build_sim(self.task)
        controller = controller or ctl.TokenController()
        mass = float(self.sim.model.body_subtreemass[self.sim.robot.pelvis_body])
        self.controller = ctl.TokenController(controller.params, dataclasses.replace(controller.cfg, robot_mass=mass))
        self.mx = mjx.put_model(self.sim.model)
        r = self.sim.robot
        self._jq, self._jv = jnp.asarray(r.qpos_joints), jnp.asarray(r.qvel_joints)
        self._aj, self._af = jnp.asarray(r.act_joints), jnp.asarray(r.act_fingers)
        self._fq = jnp.asarray(r.qpos_fingers)
        self.episode_steps = self.task.episode_steps

    # ------------------------------------------------------------------ reset
    def reset_arrays(self, rng):
        """Randomised initial (qpos, qvel, mocap_pos, mocap_quat, info): pure JAX, shared with CpuSim."""
        m, task = self.sim.model, self.task
        k1, k2, k3, k4 = jax.random.split(rng, 4)
        qpos = jnp.asarray(self.sim.qpos0, jnp.float32)
        xy = jax.random.uniform(k1, (2,), minval=-1, maxval=1) * task.robot_xy_noise
        yaw = jax.random.uniform(k2, (), minval=-1, maxval=1) * task.robot_yaw_noise
        a = self.sim.robot.free_qpos
        qpos = qpos.at[a:a + 2].set(xy)
        qpos = qpos.at[a + 3:a + 7].set(jnp.array([jnp.cos(yaw / 2), 0, 0, jnp.sin(yaw / 2)]))
        jn = jax.random.uniform(k3, (g1.NJ,), minval=-1, maxval=1) * task.joint_noise
        qpos = qpos.at[self._jq].add(jn)
        mb = np.array([int(np.where(m.body_mocapid == i)[0][0]) for i in range(m.nmocap)], int)
        mocap_pos = jnp.asarray(m.body_pos[mb].reshape(-1, 3), jnp.float32)
        mocap_quat = jnp.asarray(m.body_quat[mb].reshape(-1, 4), jnp.float32)
        qpos, mocap_pos, mocap_quat, info = task.reset_objects(k4, self.sim, qpos, mocap_pos, mocap_quat)
        qvel = jnp.zeros(m.nv, jnp.float32)
        return qpos, qvel, mocap_pos, mocap_quat, info

    def reset(self, rng) -> EnvState:
        from mujoco import mjx

        qpos, qvel, mp, mq, info = self.reset_arrays(rng)
        d = mjx.make_data(self.mx)
        ctrl = jnp.zeros(self.sim.model.nu).at[self._aj].set(qpos[self._jq]).at[self._af].set(g1.GRIPPER_MAX)
        d = d.replace(qpos=qpos, qvel=qvel, mocap_pos=mp, mocap_quat=mq, ctrl=ctrl)
        # kinematics (poses of bodies, geoms, sites, cameras) is all the first observation needs; the
        # full mjx.forward here would be a second copy of the step's XLA program to compile
        d = mjx.kinematics(self.mx, d)
        f = jnp.zeros((), bool)
        return EnvState(data=d, cstate=ctl.init_state(qpos), info=info, t=jnp.zeros((), jnp.int32), success=f,
                        success_t=jnp.full((), -1, jnp.int32), fell=f, nan=f)

    # ------------------------------------------------------------------ step
    def controller_targets(self, cstate, action, qpos, qfrc_bias):
        """(ctrl (nu,), new cstate) from the action; shared with CpuSim."""
        a = self.sim.robot.free_qpos
        q_t, fingers, cs = self.controller.update(cstate, action, qpos[a:a + 7], qfrc_bias[self._jv])
        ctrl = jnp.zeros(self.sim.model.nu).at[self._aj].set(q_t).at[self._af].set(fingers)
        return ctrl, cs

    def root_wrench(self, cstate, qpos, qvel):
        a, v = self.sim.robot.free_qpos, self.sim.robot.free_qvel
        return self.controller.assist_wrench(cstate, qpos[a:a + 7], qvel[v:v + 6])

    def step(self, state: EnvState, action) -> EnvState:
        from mujoco import mjx

        action = jnp.asarray(action)
        if action.shape != (66,):
            raise ValueError(f"Env.step takes one env's action of shape (66,) (64 motion-token values + 2 "
                             f"grippers); got {tuple(action.shape)} (batch with jax.vmap)")
        d0 = state.data
        ctrl, cs = self.controller_targets(state.cstate, action, d0.qpos, d0.qfrc_bias)
        pelvis = self.sim.robot.pelvis_body

        def sub(d, _):
            w = self.root_wrench(cs, d.qpos, d.qvel)
            d = d.replace(xfrc_applied=d.xfrc_applied.at[pelvis].set(w))
            return mjx.step(self.mx, d), None

        d, _ = jax.lax.scan(sub, d0.replace(ctrl=ctrl), None, length=g1.N_SUBSTEPS)
        return self._finish(state, d, cs)

    def _finish(self, state, d, cs):
        bad = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))) | (jnp.max(jnp.abs(d.qvel)) > MAX_QVEL)
        freeze = state.done | bad
        data = jax.tree_util.tree_map(lambda o, n: jnp.where(freeze, o, n), state.data, d)
        cs = jax.tree_util.tree_map(lambda o, n: jnp.where(freeze, o, n), state.cstate, cs)
        t = state.t + 1
        live = ~freeze
        succ = self.task.success(self.sim, data, state.info) & live
        fell = (data.qpos[self.sim.robot.free_qpos + 2] < FALL_HEIGHT) & live & ~succ
        return EnvState(data=data, cstate=cs, info=state.info, t=t, success=state.success | succ,
                        success_t=jnp.where(succ & (state.success_t < 0), t, state.success_t),
                        fell=state.fell | fell, nan=state.nan | (bad & ~state.done))

    # ------------------------------------------------------------------ observations
    def proprio(self, data):
        """Raw 35-d proprio (g1_spec layout): joints, gripper openings, projected gravity, pelvis height."""
        a = self.sim.robot.free_qpos
        fq = data.qpos[self._fq]
        grip = jnp.stack([fq[0] + fq[1], fq[2] + fq[3]]) / (2 * g1.GRIPPER_MAX)
        return jnp.concatenate([data.qpos[self._jq], grip, ctl.projected_gravity(data.qpos[a + 3:a + 7]),
                                data.qpos[a + 2:a + 3]])

    def observe(self, state: EnvState, image=None) -> dict:
        raw = self.proprio(state.data)
        obs = {
            "proprio": raw,
            "state": jnp.concatenate([jnp.sin(raw[:29]), jnp.cos(raw[:29]), raw[29:]]),
            "t": state.t,
            "root": state.data.qpos[self.sim.robot.free_qpos:self.sim.robot.free_qpos + 7],
            "hands": state.data.site_xpos[jnp.asarray(self.sim.robot.grasp_sites)],  # (2, 3) left, right
            "privileged": self.task.privileged(self.sim, state.data, state.info),
        }
        if image is not None:
            obs["image"] = image
        return obs
