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
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from envs import g1
from envs.env import Env, resolve_task


def _check_chunk(chunk, n, exec_steps, latency_steps):
    if chunk.ndim != 3 or chunk.shape[0] != n or chunk.shape[-1] != 66:
        raise ValueError(f"policy_fn must return one env's action chunk of shape (H, 66) (64 motion-token "
                         f"values + 2 grippers); the batched chunk has shape {tuple(chunk.shape[1:])} per env")
    if chunk.shape[1] < exec_steps + latency_steps:
        raise ValueError(f"action chunk horizon H={chunk.shape[1]} is shorter than exec_steps ({exec_steps}) + "
                         f"latency_steps ({latency_steps}); lower exec_steps/latency or return longer chunks")


def make_rollout(policy_fn, task, n_envs: int, n_steps: int | None = None, exec_steps: int = 8, *,
                 env: Env | None = None, renderer=None, micro_batch: int | None = None, latency_steps: int = 0,
                 n_video: int = 0):
    """Build the jitted ``run(params, rng, poison=None) -> dict`` (compile once, call many times).

    ``poison`` (n_envs,) bool marks envs that start with NaN velocities (fault-injection tests)."""
    env = env or Env(resolve_task(task))
    n_steps = int(n_steps or env.episode_steps)
    if n_envs <= 0 or n_steps <= 0 or exec_steps <= 0 or latency_steps < 0:
        raise ValueError(f"need n_envs, n_steps, exec_steps > 0 and latency_steps >= 0; got {n_envs}, {n_steps}, "
                         f"{exec_steps}, {latency_steps}")
    mb = min(micro_batch or n_envs, n_envs)
    if n_envs % mb:
        raise ValueError(f"n_envs={n_envs} must be a multiple of micro_batch={mb} (policy queries run in "
                         f"equal micro-batches); pick e.g. micro_batch={n_envs // max(1, n_envs // mb)}")
    n_queries = -(-n_steps // exec_steps)
    n_video = min(n_video, n_envs) if renderer is not None else 0

    def observe(states):
        if renderer is None:
            return jax.vmap(env.observe)(states)
        rgb, depth = renderer.render_batch(states.data)
        obs = jax.vmap(env.observe)(states, rgb)
        obs["depth"] = depth
        return obs

    def query(params, obs, key):
        keys = jax.random.split(key, n_envs)
        group = lambda x: x.reshape((n_envs // mb, mb) + x.shape[1:])  # noqa: E731
        xs = jax.tree_util.tree_map(group, (obs, keys))
        pol = jax.vmap(policy_fn, in_axes=(None, 0, 0))
        out = jax.lax.map(lambda ok: pol(params, ok[0], ok[1]), xs)
        return out.reshape((n_envs,) + out.shape[2:])

    def run(params, rng, poison=None):
        k_reset, k_pol = jax.random.split(rng)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
        if poison is not None:  # fault injection: these envs start with NaN velocities
            bad = jnp.asarray(poison, bool)[:, None]
            states.data = states.data.replace(qvel=jnp.where(bad, jnp.nan, states.data.qvel))
        obs0 = observe(states)
        first = query(params, obs0, jax.random.fold_in(k_pol, 0))
        _check_chunk(first, n_envs, exec_steps, latency_steps)
        vstep = jax.vmap(env.step)

        def block(carry, qi):
            states, prev, obs = carry
            chunk = jnp.where(qi == 0, first, query(params, obs, jax.random.fold_in(k_pol, qi)))
            prev = jnp.where(qi == 0, chunk, prev)

            def ctrl(states, k):
                t_abs = qi * exec_steps + k
                a_new = jax.lax.dynamic_index_in_dim(chunk, k, axis=1, keepdims=False)
                a_old = jax.lax.dynamic_index_in_dim(prev, jnp.minimum(exec_steps + k, prev.shape[1] - 1), axis=1,
                                                     keepdims=False)
                a = jnp.where((k < latency_steps) & (qi > 0), a_old, a_new)
                new = vstep(states, a)
                live = t_abs < n_steps  # the last block may run past n_steps: keep those states
                return jax.tree_util.tree_map(lambda o, n: jnp.where(live, n, o), states, new), None

            states, _ = jax.lax.scan(ctrl, states, jnp.arange(exec_steps))
            obs_next = observe(states)
            frames = obs["image"][:n_video] if n_video else jnp.zeros((0,), jnp.uint8)
            return (states, chunk, obs_next), frames

        (states, _, _), frames = jax.lax.scan(block, (states, first, obs0), jnp.arange(n_queries))
        st = states.success_t
        out = {
            "success": states.success,
            "success_t": st,
            "time_to_success": jnp.where(st >= 0, st.astype(jnp.float32) * g1.CTRL_DT, jnp.nan),
            "fell": states.fell,
            "nan": states.nan,
            "final_root": states.data.qpos[:, env.sim.robot.free_qpos:env.sim.robot.free_qpos + 7],
        }
        if n_video:
            out["frames"] = frames
        return out

    return jax.jit(run)


@functools.wraps(make_rollout)
def rollout(policy_fn, params, task, rng, n_envs: int, n_steps: int | None = None, exec_steps: int = 8, **kw):
    """One-shot rollout (see module docstring); use :func:`make_rollout` to reuse the compiled function."""
    return make_rollout(policy_fn, task, n_envs, n_steps, exec_steps, **kw)(params, rng)
