"""The pure MJX environment of one task: ``reset(rng) -> state``, ``step(state, action) -> state``.

Per env (vmap for batches, lax.scan for time). One ``step`` = one 50 Hz control tick: the controller
turns the 66-d action (64 motion-token values + 2 grippers) into joint / finger targets held for 4
physics substeps of 5 ms; the root-assist wrench is recomputed every substep.

Faults: an env whose qpos/qvel become non-finite or explode (|qvel| > ``MAX_QVEL``) is marked ``nan`` and
frozen at its last good state; envs that succeed or fall are frozen too (their outcome is final).
Freezing is a per-env ``jnp.where``, so it never touches the other envs of the batch. A warp env whose
contacts or constraint rows overflowed Warp's buffers is marked ``overflow`` and frozen the same way
(Warp drops what does not fit, so its physics is no longer the model's); the evaluator refuses such results.

Physics backends (``Env(..., physics=)``): ``"jax"`` (MJX-JAX, the default: any device, any batch) or
``"warp"`` (MJX-Warp: MuJoCo Warp kernels behind ``mjx.step``, CUDA or CPU, needs ``warp-lang``). Warp
preallocates its contact buffer for the whole batch (``naconmax`` = ``max_envs`` x ``contacts_per_env``,
shared by all envs, not per env) and ``constraints_per_env`` constraint rows per env, so a warp Env is
built for at most ``max_envs`` envs; :meth:`Env.check_batch` says so before a bigger batch is stepped.

Children of mocap bodies (wipe_board's ink patches, retrieve_item's drawer, do_laundry's door): MJX-JAX's
kinematics (mujoco-mjx 3.17) poses every body from its parent's frame and only then overwrites the mocap
bodies' own poses with ``mocap_pos`` / ``mocap_quat``, so their children stay where the model file put the
mocap body, not where the reset moved it (C MuJoCo and MuJoCo Warp move them along). With physics "jax",
:meth:`Env.physics_model` therefore copies each env's mocap poses into the model's ``body_pos`` /
``body_quat`` of those bodies before every step and reset: exact (the same poses C MuJoCo computes).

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
PHYSICS = ("jax", "warp")
# MJX-Warp buffer sizes per env. Expert rollouts of the 9 tasks touched at most 27 contacts per condim
# group (envs/g1.py, max_contact_points); a pyramidal condim-3 contact is 4 constraint rows, condim 4 is 6.
WARP_CONTACTS_PER_ENV = 64
WARP_CONSTRAINTS_PER_ENV = 512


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
    overflow: jax.Array  # bool, latched: MJX-Warp ran out of contact / constraint buffer (always False on jax)

    @property
    def done(self):
        return self.success | self.fell | self.nan | self.overflow


def resolve_task(task) -> Task:
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        return get_task(task)
    raise TypeError(f"task must be a task name (str) or an envs.tasks.base.Task, got {type(task).__name__}")


def reset_forward(mx, d):
    """The part of ``mjx.forward`` (MJX-JAX) a reset needs, without collision, constraints or the solver:
    poses (kinematics), composite inertias, the camera pose (camlight: the first frame) and ``qfrc_bias``
    (nv,) by recursive Newton-Euler (the first control step's gravity feedforward). Same values as C
    MuJoCo's ``mj_forward`` gives these fields."""
    from mujoco import mjx

    d = mjx.camlight(mx, mjx.com_pos(mx, mjx.kinematics(mx, d)))
    return mjx.rne(mx, mjx.com_vel(mx, d))


def warp_physics_status() -> str:
    """'available' or why MJX-Warp physics (``Env(physics="warp")``) cannot run here."""
    try:
        import warp  # noqa: F401
    except Exception as e:  # noqa: BLE001 - any import failure means unavailable
        return f"unavailable (warp-lang not importable: {type(e).__name__}: {e})"
    from mujoco import mjx

    if not getattr(mjx.warp, "WARP_INSTALLED", False):
        return "unavailable (mujoco.mjx could not load its bundled mujoco_warp)"
    return "available"


class Env:
    """MJX env for ``task`` (name or Task). ``controller``: a TokenController (default: committed weights).

    ``physics``: "jax" | "warp" (module docstring); with "warp", ``max_envs`` (required) bounds the batch
    and ``contacts_per_env`` / ``constraints_per_env`` size Warp's buffers."""

    def __init__(self, task, controller: ctl.TokenController | None = None, sim: SimModel | None = None, *,
                 physics: str = "jax", max_envs: int | None = None,
                 contacts_per_env: int = WARP_CONTACTS_PER_ENV, constraints_per_env: int = WARP_CONSTRAINTS_PER_ENV):
        from mujoco import mjx

        if physics not in PHYSICS:
            raise ValueError(f"Env physics must be one of {PHYSICS}, got {physics!r}")
        self.task = resolve_task(task)
        self.sim = sim or build_sim(self.task)
        controller = controller or ctl.TokenController()
        mass = float(self.sim.model.body_subtreemass[self.sim.robot.pelvis_body])
        self.controller = ctl.TokenController(controller.params, dataclasses.replace(controller.cfg, robot_mass=mass))
        self.physics = physics
        self.max_envs = max_envs
        if physics == "warp":
            status = warp_physics_status()
            if status != "available":
                raise RuntimeError(f"Env(physics='warp'): MJX-Warp is {status}; `pip install warp-lang` "
                                   f"(the version mujoco-mjx's 'warp' extra pins) or use physics='jax'")
            if not max_envs or max_envs < 1:
                raise ValueError("Env(physics='warp') needs max_envs (the largest batch it will step): Warp "
                                 "allocates one contact buffer for the whole batch")
            import warp as wp
            from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

            wp.config.log_level = wp.LOG_WARNING  # no line per kernel module loaded (warp 1.18 has no `quiet`)
            mx = mjx.put_model(self.sim.model, impl="warp")
            # the solver's iteration cap is by design (as on MJX-JAX and C MuJoCo): warn of buffer overflows only
            warn = int(OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS))
            self.mx = mx.tree_replace({"opt._impl.warn_overflow": warn})
            # the per-env template; jax.vmap(reset) batches every field but the shared contact buffers
            self._data_template = mjx.make_data(self.sim.model, impl="warp", naconmax=max_envs * contacts_per_env,
                                                njmax=constraints_per_env)
        else:
            from envs import mjx_contacts

            mjx_contacts.install()  # one constraint per contact point, capsule-edge fill (envs/mjx_contacts.py)
            self.mx = mjx.put_model(self.sim.model)
            self._data_template = None
        m = self.sim.model
        mocap_bodies = np.flatnonzero(m.body_mocapid >= 0)
        has_children = bool(np.any((m.body_parentid != 0) & (m.body_mocapid[m.body_rootid] >= 0)))
        # (body ids, their mocap slots) of the mocap bodies whose children MJX-JAX would leave behind
        self._mocap_parents = ((jnp.asarray(mocap_bodies), jnp.asarray(m.body_mocapid[mocap_bodies]))
                               if physics == "jax" and has_children else None)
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
        d = mjx.make_data(self.mx) if self._data_template is None else self._data_template
        ctrl = jnp.zeros(self.sim.model.nu).at[self._aj].set(qpos[self._jq]).at[self._af].set(g1.GRIPPER_MAX)
        d = d.replace(qpos=qpos, qvel=qvel, mocap_pos=mp, mocap_quat=mq, ctrl=ctrl)
        if self.physics == "warp":
            # Warp's kinematics leaves the camera poses (camlight) out; its forward is one cheap FFI call
            d = mjx.forward(self.mx, d)
        else:
            # the full mjx.forward here would be a second copy of the step's XLA program to compile
            d = reset_forward(self.physics_model(d), d)
        f = jnp.zeros((), bool)
        return EnvState(data=d, cstate=ctl.init_state(qpos), info=info, t=jnp.zeros((), jnp.int32), success=f,
                        success_t=jnp.full((), -1, jnp.int32), fell=f, nan=f, overflow=f)

    def physics_model(self, d):
        """The MJX model to step ``d`` (one env) with: ``self.mx``, or on MJX-JAX in a scene with children
        of mocap bodies, ``self.mx`` with those bodies' ``body_pos`` / ``body_quat`` set to ``d``'s mocap
        poses (module docstring), so that their children move with them as in C MuJoCo."""
        if self._mocap_parents is None:
            return self.mx
        bodies, slots = self._mocap_parents
        quat = d.mocap_quat[slots]
        quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)  # as kinematics normalises mocap_quat
        return self.mx.replace(body_pos=self.mx.body_pos.at[bodies].set(d.mocap_pos[slots]),
                               body_quat=self.mx.body_quat.at[bodies].set(quat))

    def check_batch(self, n_envs: int) -> None:
        """Raise if ``n_envs`` envs cannot be stepped together by this Env (a warp Env's ``max_envs``)."""
        if self.physics == "warp" and n_envs > self.max_envs:
            raise ValueError(f"this Env(physics='warp') was built for max_envs={self.max_envs} (its contact "
                             f"buffer is shared by the batch); {n_envs} envs need Env(..., max_envs>={n_envs})")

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
        mx = self.physics_model(d0)  # mocap poses do not change within a step

        def sub(carry, _):
            d, over = carry
            w = self.root_wrench(cs, d.qpos, d.qvel)
            d = d.replace(xfrc_applied=d.xfrc_applied.at[pelvis].set(w))
            d = mjx.step(mx, d)
            return (d, over | self._overflowed(d)), None

        (d, over), _ = jax.lax.scan(sub, (d0.replace(ctrl=ctrl), jnp.zeros((), bool)), None, length=g1.N_SUBSTEPS)
        return self._finish(state, d, cs, over)

    def _overflowed(self, d) -> jax.Array:
        """Whether Warp's step had more contacts (batch total) or constraint rows (this env) than buffer."""
        if self.physics != "warp":
            return jnp.zeros((), bool)
        w = d._impl
        return (jnp.max(w.nacon) > w.naconmax) | (jnp.max(w.nefc) > w.njmax)

    def _finish(self, state, d, cs, over):
        bad = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))) | (jnp.max(jnp.abs(d.qvel)) > MAX_QVEL)
        over = over & ~state.done
        freeze = state.done | bad | over
        data = d.where(freeze, state.data)  # Warp's shared contact buffers are not per env: Data.where knows
        cs = jax.tree_util.tree_map(lambda o, n: jnp.where(freeze, o, n), state.cstate, cs)
        t = state.t + 1
        live = ~freeze
        succ = self.task.success(self.sim, data, state.info) & live
        fell = (data.qpos[self.sim.robot.free_qpos + 2] < FALL_HEIGHT) & live & ~succ
        return EnvState(data=data, cstate=cs, info=state.info, t=t, success=state.success | succ,
                        success_t=jnp.where(succ & (state.success_t < 0), t, state.success_t),
                        fell=state.fell | fell, nan=state.nan | (bad & ~state.done), overflow=state.overflow | over)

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
