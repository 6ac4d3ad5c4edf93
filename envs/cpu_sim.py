"""The same env on C MuJoCo (one ``mujoco.MjData`` per env): for tests and the CPU baseline benchmark.

Reset arrays, controller targets, root-assist wrench, success / fall / fault predicates and observations
are the very JAX functions of :class:`envs.env.Env` (jitted and vmapped over envs); only the physics
step is ``mujoco.mj_step`` instead of ``mjx.step``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import controller as ctl
from envs import g1
from envs.env import FALL_HEIGHT, MAX_QVEL, Env, EnvState


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class ArrayData:
    """The array fields of mjx.Data that tasks and observations read, stacked from MjData."""

    qpos: jax.Array
    qvel: jax.Array
    xpos: jax.Array
    xquat: jax.Array
    site_xpos: jax.Array
    geom_xpos: jax.Array
    mocap_pos: jax.Array
    qfrc_bias: jax.Array


FIELDS = [f.name for f in dataclasses.fields(ArrayData)]


class CpuSim:
    """Batched C MuJoCo stepping of ``env``'s task (n envs, python loop over MjData)."""

    def __init__(self, env: Env, n_envs: int):
        self.env = env
        self.m = env.sim.model
        self.n = n_envs
        self.datas = [mujoco.MjData(self.m) for _ in range(n_envs)]
        self._reset = jax.jit(jax.vmap(env.reset_arrays))
        self._targets = jax.jit(jax.vmap(env.controller_targets))
        self._wrench = jax.jit(jax.vmap(env.root_wrench))
        task, sim = env.task, env.sim
        self._success = jax.jit(jax.vmap(lambda d, info: task.success(sim, d, info)))
        self._init_c = jax.jit(jax.vmap(ctl.init_state))
        self.pelvis = env.sim.robot.pelvis_body

    def arrays(self) -> ArrayData:
        return ArrayData(**{k: jnp.asarray(np.stack([getattr(d, k) for d in self.datas]), jnp.float32)
                            for k in FIELDS})

    def reset(self, rngs) -> EnvState:
        qpos, qvel, mp, mq, info = jax.device_get(self._reset(rngs))
        for i, d in enumerate(self.datas):
            mujoco.mj_resetData(self.m, d)
            d.qpos[:] = qpos[i]
            d.qvel[:] = qvel[i]
            if self.m.nmocap:
                d.mocap_pos[:] = mp[i]
                d.mocap_quat[:] = mq[i]
            d.ctrl[self.env.sim.robot.act_joints] = qpos[i][self.env.sim.robot.qpos_joints]
            d.ctrl[self.env.sim.robot.act_fingers] = g1.GRIPPER_MAX
            mujoco.mj_forward(self.m, d)
        f = jnp.zeros((self.n,), bool)
        return EnvState(data=self.arrays(), cstate=self._init_c(jnp.asarray(qpos)), info=info,
                        t=jnp.zeros((self.n,), jnp.int32), success=f, success_t=jnp.full((self.n,), -1, jnp.int32),
                        fell=f, nan=f, overflow=f)

    def step(self, state: EnvState, actions) -> EnvState:
        actions = jnp.asarray(actions)
        if actions.shape != (self.n, 66):
            raise ValueError(f"CpuSim.step takes actions of shape ({self.n}, 66), got {tuple(actions.shape)}")
        done = np.asarray(state.done)
        ctrl, cs = self._targets(state.cstate, actions, state.data.qpos, state.data.qfrc_bias)
        ctrl = np.asarray(ctrl)
        saved = [(d.qpos.copy(), d.qvel.copy()) for d in self.datas]
        for i, d in enumerate(self.datas):
            d.ctrl[:] = ctrl[i]
        for _ in range(g1.N_SUBSTEPS):
            qpos = jnp.asarray(np.stack([d.qpos for d in self.datas]), jnp.float32)
            qvel = jnp.asarray(np.stack([d.qvel for d in self.datas]), jnp.float32)
            w = np.asarray(self._wrench(cs, qpos, qvel))
            for i, d in enumerate(self.datas):
                if done[i]:
                    continue
                d.xfrc_applied[self.pelvis] = w[i]
                mujoco.mj_step(self.m, d)
        bad = np.zeros(self.n, bool)
        for i, d in enumerate(self.datas):
            b = not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))) or np.abs(d.qvel).max() > MAX_QVEL
            if b or done[i]:  # freeze at the last good state
                d.qpos[:], d.qvel[:] = saved[i]
                mujoco.mj_forward(self.m, d)
            bad[i] = b
        data = self.arrays()
        freeze = jnp.asarray(done | bad)
        cs = jax.tree_util.tree_map(lambda o, n: jnp.where(freeze.reshape((-1,) + (1,) * (n.ndim - 1)), o, n),
                                    state.cstate, cs)
        live = ~freeze
        t = state.t + 1
        succ = self._success(data, state.info) & live
        fell = (data.qpos[:, self.env.sim.robot.free_qpos + 2] < FALL_HEIGHT) & live & ~succ
        return EnvState(data=data, cstate=cs, info=state.info, t=t, success=state.success | succ,
                        success_t=jnp.where(succ & (state.success_t < 0), t, state.success_t),
                        fell=state.fell | fell, nan=state.nan | (jnp.asarray(bad) & ~jnp.asarray(done)),
                        overflow=state.overflow)


def rollout_cpu(env: Env, policy_fn, params, rng, n_envs: int, n_steps: int | None = None, exec_steps: int = 8,
                record=None, progress=None):
    """Closed loop on C MuJoCo with the same semantics as envs.rollout.rollout (no policy images).

    ``record(sim, state)`` is called after every control step when given (e.g. to render video frames);
    ``progress`` wraps the step range (a tqdm-like callable)."""
    n_steps = n_steps or env.episode_steps
    sim = CpuSim(env, n_envs)
    k_reset, k_pol = jax.random.split(rng)
    state = sim.reset(jax.random.split(k_reset, n_envs))
    obs_fn = jax.jit(jax.vmap(env.observe))
    pol = jax.jit(jax.vmap(policy_fn, in_axes=(None, 0, 0)))
    chunk = None
    steps = range(n_steps) if progress is None else progress(range(n_steps))
    for t in steps:
        if t % exec_steps == 0:
            k_pol, sub = jax.random.split(k_pol)
            chunk = pol(params, obs_fn(state), jax.random.split(sub, n_envs))
        state = sim.step(state, chunk[:, t % exec_steps])
        if record is not None:
            record(sim, state)
        if bool(jnp.all(state.done)):
            break
    return state
