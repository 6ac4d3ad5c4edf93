"""Vectorised closed-loop rollouts: vmap over envs, lax.scan over control steps, chunked policy queries.

    out = rollout(policy_fn, params, "kick_soccer", rng, n_envs=1024, n_steps=350, exec_steps=8)

``policy_fn(params, obs, rng) -> action_chunk (H, 66)`` is any pure function of ONE env's observation
(the MotionWAM policy, a scripted expert, a replay, random tokens); the rollout vmaps it. ``obs`` is a
dict: ``state`` (64,) model-layout proprio (sin/cos joints + raw gripper / gravity / height),
``proprio`` (35,) raw, ``t`` control step, ``root`` (7,) pelvis pose, ``privileged`` task object state
(for experts), and ``image`` (S, S, 3) uint8 + ``depth`` when a renderer is given (rendered only at
policy queries, never at the 50 Hz control rate).

Queries happen every ``exec_steps`` control steps (chunk execution); they run in micro-batches of
``micro_batch`` envs (``lax.map`` over groups) so a large policy fits in memory with thousands of envs.
``latency_steps = L > 0`` models inference time: the robot keeps executing the previous chunk for L
steps (its entries ``exec_steps .. exec_steps + L - 1``) and then switches to the new chunk at its entry
L (the first L entries are stale by then). This needs H >= exec_steps + L.

Returns per env: ``success``, ``success_t`` (control step of first success, -1 never), ``time_to_success``
(seconds, nan if never), ``fell``, ``nan`` (non-finite / exploding: frozen, counted as failed),
plus ``frames`` (n_queries, n_video, S, S, 3) of the first ``n_video`` envs when rendering.

Two ways to run the same closed loop:

* :func:`make_rollout`: ONE jitted program (reset, policy, physics, renderer, the whole scan): fastest
  to run on an accelerator, but every (task, policy) pair is a new program to compile.
* :class:`StepRollout`: a host loop over policy queries with two separately compiled programs, the
  per-task ``block`` (``exec_steps`` physics steps + render) and a policy ``query`` built once by
  :func:`make_query` and shared by every task (its input shapes do not depend on the task when it reads
  only task-independent observation keys, e.g. ``image`` + ``proprio``); the reset runs the env's pure
  reset arrays with C MuJoCo kinematics (no kinematics program to compile). Same keys, same semantics
  (bit-for-bit up to float32 kinematics rounding); it stops early once every env is done. This is the
  evaluator's path on CPU, where XLA compile time dominates (``make demo``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs import controller as ctl
from envs import g1
from envs.env import Env, EnvState, resolve_task


def _check_chunk(chunk, n, exec_steps, latency_steps):
    if chunk.ndim != 3 or chunk.shape[0] != n or chunk.shape[-1] != 66:
        raise ValueError(f"policy_fn must return one env's action chunk of shape (H, 66) (64 motion-token "
                         f"values + 2 grippers); the batched chunk has shape {tuple(chunk.shape[1:])} per env")
    if chunk.shape[1] < exec_steps + latency_steps:
        raise ValueError(f"action chunk horizon H={chunk.shape[1]} is shorter than exec_steps ({exec_steps}) + "
                         f"latency_steps ({latency_steps}); lower exec_steps/latency or return longer chunks")


def _check_sizes(n_envs, n_steps, exec_steps, latency_steps, micro_batch):
    if n_envs <= 0 or n_steps <= 0 or exec_steps <= 0 or latency_steps < 0:
        raise ValueError(f"need n_envs, n_steps, exec_steps > 0 and latency_steps >= 0; got {n_envs}, {n_steps}, "
                         f"{exec_steps}, {latency_steps}")
    mb = min(micro_batch or n_envs, n_envs)
    if n_envs % mb:
        raise ValueError(f"n_envs={n_envs} must be a multiple of micro_batch={mb} (policy queries run in "
                         f"equal micro-batches); pick e.g. micro_batch={n_envs // max(1, n_envs // mb)}")
    return mb


def _observe_fn(env: Env, renderer):
    def observe(states):
        if renderer is None:
            return jax.vmap(env.observe)(states)
        rgb, depth = renderer.render_batch(states.data)
        obs = jax.vmap(env.observe)(states, rgb)
        obs["depth"] = depth
        return obs

    return observe


def _query_fn(policy_fn, n_envs: int, mb: int):
    """(params, obs batch, key) -> (n_envs, H, 66): the per-env policy vmapped over micro-batches of mb."""

    def query(params, obs, key):
        keys = jax.random.split(key, n_envs)
        group = lambda x: x.reshape((n_envs // mb, mb) + x.shape[1:])  # noqa: E731
        xs = jax.tree_util.tree_map(group, (obs, keys))
        pol = jax.vmap(policy_fn, in_axes=(None, 0, 0))
        out = jax.lax.map(lambda ok: pol(params, ok[0], ok[1]), xs)
        return out.reshape((n_envs,) + out.shape[2:])

    return query


def _run_block(env: Env, exec_steps: int, latency_steps: int, states, chunk, prev, qi, n_steps):
    """Execute ``exec_steps`` control steps of ``chunk`` (``prev`` for the first ``latency_steps`` of a
    later query); control steps at or past ``n_steps`` keep their state (the last block may overrun)."""
    vstep = jax.vmap(env.step)

    def ctrl(states, k):
        t_abs = qi * exec_steps + k
        a_new = jax.lax.dynamic_index_in_dim(chunk, k, axis=1, keepdims=False)
        a_old = jax.lax.dynamic_index_in_dim(prev, jnp.minimum(exec_steps + k, prev.shape[1] - 1), axis=1,
                                             keepdims=False)
        a = jnp.where((k < latency_steps) & (qi > 0), a_old, a_new)
        new = vstep(states, a)
        live = t_abs < n_steps
        return jax.tree_util.tree_map(lambda o, n: jnp.where(live, n, o), states, new), None

    states, _ = jax.lax.scan(ctrl, states, jnp.arange(exec_steps))
    return states


def _outputs(env: Env, states, frames=None) -> dict:
    st = states.success_t
    out = {
        "success": states.success,
        "success_t": st,
        "time_to_success": jnp.where(st >= 0, st.astype(jnp.float32) * g1.CTRL_DT, jnp.nan),
        "fell": states.fell,
        "nan": states.nan,
        "overflow": states.overflow,
        "final_root": states.data.qpos[:, env.sim.robot.free_qpos:env.sim.robot.free_qpos + 7],
    }
    if frames is not None:
        out["frames"] = frames
    return out


def _poisoned(states, poison):
    bad = jnp.asarray(poison, bool)[:, None]  # fault injection: these envs start with NaN velocities
    states.data = states.data.replace(qvel=jnp.where(bad, jnp.nan, states.data.qvel))
    return states


def make_rollout(policy_fn, task, n_envs: int, n_steps: int | None = None, exec_steps: int = 8, *,
                 env: Env | None = None, renderer=None, micro_batch: int | None = None, latency_steps: int = 0,
                 n_video: int = 0):
    """Build the jitted ``run(params, rng, poison=None) -> dict`` (compile once, call many times).

    ``poison`` (n_envs,) bool marks envs that start with NaN velocities (fault-injection tests)."""
    env = env or Env(resolve_task(task))
    env.check_batch(n_envs)
    n_steps = int(n_steps or env.episode_steps)
    mb = _check_sizes(n_envs, n_steps, exec_steps, latency_steps, micro_batch)
    n_queries = -(-n_steps // exec_steps)
    n_video = min(n_video, n_envs) if renderer is not None else 0
    observe = _observe_fn(env, renderer)
    query = _query_fn(policy_fn, n_envs, mb)

    def run(params, rng, poison=None):
        k_reset, k_pol = jax.random.split(rng)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
        if poison is not None:
            states = _poisoned(states, poison)
        obs0 = observe(states)
        first = query(params, obs0, jax.random.fold_in(k_pol, 0))
        _check_chunk(first, n_envs, exec_steps, latency_steps)

        def block(carry, qi):
            states, prev, obs = carry
            chunk = jnp.where(qi == 0, first, query(params, obs, jax.random.fold_in(k_pol, qi)))
            prev = jnp.where(qi == 0, chunk, prev)
            states = _run_block(env, exec_steps, latency_steps, states, chunk, prev, qi, n_steps)
            frames = obs["image"][:n_video] if n_video else jnp.zeros((0,), jnp.uint8)
            return (states, chunk, observe(states)), frames

        (states, _, _), frames = jax.lax.scan(block, (states, first, obs0), jnp.arange(n_queries))
        return _outputs(env, states, frames if n_video else None)

    return jax.jit(run)


@functools.wraps(make_rollout)
def rollout(policy_fn, params, task, rng, n_envs: int, n_steps: int | None = None, exec_steps: int = 8, **kw):
    """One-shot rollout (see module docstring); use :func:`make_rollout` to reuse the compiled function."""
    return make_rollout(policy_fn, task, n_envs, n_steps, exec_steps, **kw)(params, rng)


# ------------------------------------------------------------------ host loop, separately compiled parts
def make_query(policy_fn, n_envs: int, micro_batch: int | None = None, obs_keys: tuple[str, ...] | None = None):
    """The jitted policy query of :class:`StepRollout`: ``query(params, obs, key) -> (n_envs, H, 66)``.

    ``obs_keys`` picks the observation entries passed to ``policy_fn`` (default: all). A policy that
    reads only task-independent keys (e.g. ``("image", "proprio", "prompt_id")``) compiles ONCE for every
    task; the per-env keys are ``jax.random.split(key, n_envs)`` as in :func:`make_rollout`."""
    mb = min(micro_batch or n_envs, n_envs)
    if n_envs % mb:
        raise ValueError(f"n_envs={n_envs} must be a multiple of micro_batch={mb} (policy queries run in "
                         f"equal micro-batches); pick e.g. micro_batch={n_envs // max(1, n_envs // mb)}")
    jitted = jax.jit(_query_fn(policy_fn, n_envs, mb))

    def query(params, obs, key):
        if obs_keys is not None:
            missing = set(obs_keys) - set(obs)
            if missing:
                raise KeyError(f"the policy reads observation keys {sorted(missing)} that the rollout does not "
                               f"provide (has {sorted(obs)})")
            obs = {k: obs[k] for k in obs_keys}
        return jitted(params, obs, key)

    query.n_envs = n_envs
    query.jitted = jitted
    return query


def host_reset(env: Env, rngs, mj_model=None) -> EnvState:
    """Batched reset without an MJX kinematics program: the env's pure randomised ``reset_arrays``
    (jitted, vmapped), then ``mj_kinematics``, the camera pose and the bias forces on C MuJoCo and
    ``mjx.put_data`` per env, stacked. Same state as ``jax.vmap(env.reset)(rngs)`` up to float32 rounding
    of the kinematics. A warp Env resets with ``jax.vmap(env.reset)`` (its contact buffers are shared by
    the batch, not stackable)."""
    if env.physics == "warp":
        return jax.jit(jax.vmap(env.reset))(rngs)
    import mujoco
    from mujoco import mjx

    m = mj_model or env.sim.model
    r = env.sim.robot
    qpos, qvel, mp, mq, info = jax.device_get(jax.jit(jax.vmap(env.reset_arrays))(rngs))
    datas = []
    d = mujoco.MjData(m)
    for i in range(qpos.shape[0]):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        if m.nmocap:
            d.mocap_pos[:], d.mocap_quat[:] = mp[i], mq[i]
        d.ctrl[:] = 0.0
        d.ctrl[r.act_joints] = qpos[i][r.qpos_joints]
        d.ctrl[r.act_fingers] = g1.GRIPPER_MAX
        # mj_forward's order: poses, composite inertias, the camera pose (mj_kinematics leaves it at the
        # origin: the first frame), then the bias forces (the first control step's feedforward), as Env.reset
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_rne(m, d, 0, d.qfrc_bias)
        datas.append(mjx.put_data(m, d))
    data = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *datas)
    n = qpos.shape[0]
    f = jnp.zeros((n,), bool)
    return EnvState(data=data, cstate=jax.vmap(ctl.init_state)(jnp.asarray(qpos)), info=jax.tree_util.tree_map(
        jnp.asarray, info), t=jnp.zeros((n,), jnp.int32), success=f, success_t=jnp.full((n,), -1, jnp.int32),
        fell=f, nan=f, overflow=f)


class StepRollout:
    """The closed loop of :func:`make_rollout` as a host loop over policy queries (see module docstring).

    ``prepare(rng, chunk_shape)`` resets and compiles the task's programs (safe to call from a
    background thread while another task runs); ``run(query, params, rng)`` returns the same dict as
    :func:`make_rollout`'s ``run``. ``jit_reset=True`` resets with ``jax.vmap(env.reset)`` instead."""

    def __init__(self, task, n_envs: int, n_steps: int | None = None, exec_steps: int = 8, *,
                 env: Env | None = None, renderer=None, latency_steps: int = 0, n_video: int = 0,
                 jit_reset: bool = False):
        self.env = env or Env(resolve_task(task))
        self.env.check_batch(n_envs)
        self.n_envs, self.exec_steps, self.latency_steps = n_envs, exec_steps, latency_steps
        self.n_steps = int(n_steps or self.env.episode_steps)
        _check_sizes(n_envs, self.n_steps, exec_steps, latency_steps, None)
        self.n_queries = -(-self.n_steps // exec_steps)
        self.n_video = min(n_video, n_envs) if renderer is not None else 0
        self.renderer = renderer
        self.jit_reset = jit_reset
        env_ = self.env
        self._observe = jax.jit(_observe_fn(env_, renderer))
        self._block = jax.jit(lambda s, c, p, qi, n: _observe_and(env_, renderer, exec_steps, latency_steps,
                                                                   s, c, p, qi, n))
        self._prepared = None  # (rng + poison id, reset states) of prepare()
        self._compiled = None  # AOT-compiled (observe, block) of prepare(): any states of these shapes
        self.compile_s = 0.0

    def reset(self, rng, poison=None) -> EnvState:
        k_reset, _ = jax.random.split(rng)
        keys = jax.random.split(k_reset, self.n_envs)
        states = jax.vmap(self.env.reset)(keys) if self.jit_reset else host_reset(self.env, keys)
        return states if poison is None else _poisoned(states, poison)

    def prepare(self, rng, chunk_shape: tuple[int, ...], poison=None) -> StepRollout:
        """Reset for ``rng`` and AOT-compile the observe and block programs for chunks of ``chunk_shape``
        (n_envs, H, 66); ``run`` with the same ``rng`` then starts from this state without compiling."""
        import time

        t0 = time.perf_counter()
        states = self.reset(rng, poison)
        chunk = jax.ShapeDtypeStruct(tuple(chunk_shape), jnp.float32)
        i32 = jax.ShapeDtypeStruct((), jnp.int32)
        obs = self._observe.lower(states).compile()
        block = self._block.lower(states, chunk, chunk, i32, i32).compile()
        self._prepared = (_key_id(rng, poison), states)
        self._compiled = (obs, block)
        self._chunk_shape = tuple(chunk_shape)
        self.compile_s = time.perf_counter() - t0
        return self

    def run(self, query, params, rng, poison=None, progress=None) -> dict:
        k_reset, k_pol = jax.random.split(rng)
        p = self._prepared
        states = p[1] if p is not None and p[0] == _key_id(rng, poison) else self.reset(rng, poison)
        observe, block = self._compiled or (self._observe, self._block)
        obs = observe(states)
        prev = None
        frames = []
        qis = range(self.n_queries) if progress is None else progress(range(self.n_queries))
        for qi in qis:
            chunk = jnp.asarray(query(params, obs, jax.random.fold_in(k_pol, qi)), jnp.float32)
            if prev is None:
                _check_chunk(chunk, self.n_envs, self.exec_steps, self.latency_steps)
                if self._compiled and tuple(chunk.shape) != self._chunk_shape:
                    raise ValueError(f"the policy returned chunks of shape {tuple(chunk.shape)} but this rollout was "
                                     f"prepared for {self._chunk_shape}; prepare() with the policy's chunk shape")
                prev = chunk
            if self.n_video:
                frames.append(obs["image"][:self.n_video])
            states, obs = block(states, chunk, prev, jnp.int32(qi), jnp.int32(self.n_steps))
            prev = chunk
            if bool(jnp.all(states.done)):  # every outcome is final: frozen envs would not change
                break
        out = _outputs(self.env, states, jnp.stack(frames) if self.n_video else None)
        out["queries"] = qi + 1
        return out


def _observe_and(env, renderer, exec_steps, latency_steps, states, chunk, prev, qi, n_steps):
    states = _run_block(env, exec_steps, latency_steps, states, chunk, prev, qi, n_steps)
    return states, _observe_fn(env, renderer)(states)


def _key_id(rng, poison) -> tuple:
    return (np.asarray(jax.random.key_data(rng) if jnp.issubdtype(rng.dtype, jax.dtypes.prng_key) else rng).tobytes(),
            None if poison is None else np.asarray(poison, bool).tobytes())
