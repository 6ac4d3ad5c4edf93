"""MJX-Warp physics (``Env(physics="warp")``, MuJoCo Warp's CPU device here): the same closed loop as
MJX-JAX, checked against C MuJoCo, plus its buffer-overflow guard, batch limit and the Warp renderer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import tokenizer as tok
from envs.cpu_sim import CpuSim
from envs.env import Env, warp_physics_status
from envs.evaluate import check_overflow
from envs.experts import kick_soccer as expert
from envs.render import Renderer
from envs.render_warp import WarpRenderer, create_renderer
from envs.rollout import StepRollout, make_query, make_rollout

N_ENVS = 4


@pytest.fixture(scope="module")
def warp_env():
    assert warp_physics_status() == "available", warp_physics_status()  # warp-lang is a test dependency
    return Env("kick_soccer", physics="warp", max_envs=N_ENVS)


def test_warp_step_follows_c_mujoco(warp_env):
    """Same resets and actions: after 10 control steps (40 physics steps, contacts on both feet) the warp
    state stays within float32 + solver tolerance of C MuJoCo's."""
    env, params = warp_env, tok.load()
    keys = jax.random.split(jax.random.PRNGKey(3), N_ENVS)
    cpu = CpuSim(env, N_ENVS)
    c_state = cpu.reset(keys)
    w_state = jax.jit(jax.vmap(env.reset))(keys)
    np.testing.assert_allclose(np.asarray(w_state.data.qpos), np.asarray(c_state.data.qpos), atol=1e-6)
    # the first observation's camera pose (Warp's kinematics alone leaves cameras at the origin)
    np.testing.assert_allclose(np.asarray(w_state.data.cam_xpos), np.stack([d.cam_xpos for d in cpu.datas]), atol=1e-5)
    obs = jax.vmap(env.observe)(w_state)
    chunk = jax.vmap(expert.policy, in_axes=(None, 0, 0))(params, obs, keys)
    step = jax.jit(jax.vmap(env.step))
    for k in range(10):
        w_state = step(w_state, chunk[:, k])
        c_state = cpu.step(c_state, chunk[:, k])
    w_q, c_q = np.asarray(w_state.data.qpos), np.asarray(c_state.data.qpos)
    assert np.all(np.isfinite(w_q)) and not np.asarray(w_state.overflow).any()
    assert np.abs(w_q[:, :3] - c_q[:, :3]).max() < 1e-3  # root position, m (measured 1.4e-4)
    assert np.abs(w_q[:, 7:] - c_q[:, 7:]).max() < 3e-2  # joints, rad (measured 1.6e-2)
    assert np.abs(w_q[:, 7:] - np.asarray(jax.vmap(env.reset)(keys).data.qpos)[:, 7:]).max() > 0.2  # it moved


def test_warp_expert_solves_kick_soccer(warp_env):
    env, params = warp_env, tok.load()
    sr = StepRollout("kick_soccer", N_ENVS, env=env)
    out = jax.device_get(sr.run(make_query(expert.policy, N_ENVS), params, jax.random.PRNGKey(1000)))
    check_overflow("kick_soccer", out)
    assert int(out["success"].sum()) >= N_ENVS - 1, out["success"]
    assert not out["nan"].any() and not out["fell"].any()


def test_warp_overflow_is_flagged_and_refused():
    """One contact slot per env cannot hold two feet on the floor: every env is marked overflow, frozen,
    and the evaluator refuses the result."""
    env = Env("kick_soccer", physics="warp", max_envs=2, contacts_per_env=1)
    run = make_rollout(lambda p, obs, rng: jnp.zeros((16, 66)), "kick_soccer", 2, 2, 2, env=env)
    out = jax.device_get(run(tok.load(), jax.random.PRNGKey(0)))
    assert out["overflow"].all() and not out["success"].any()
    with pytest.raises(RuntimeError, match="contacts_per_env"):
        check_overflow("kick_soccer", out)


def test_warp_env_arguments(warp_env):
    with pytest.raises(ValueError, match="max_envs=4"):
        StepRollout("kick_soccer", N_ENVS + 1, env=warp_env)
    with pytest.raises(ValueError, match="needs max_envs"):
        Env("kick_soccer", physics="warp")
    with pytest.raises(ValueError, match="physics must be one of"):
        Env("kick_soccer", physics="bullet")
    with pytest.raises(ValueError, match="renderer must be one of"):
        create_renderer("opengl", warp_env, N_ENVS, 8, 8)
    assert isinstance(create_renderer("jax", warp_env, N_ENVS, 8, 8), Renderer)


def test_warp_renderer_matches_the_jax_caster(warp_env):
    """Same envs, same camera: Warp's ray tracer and the JAX caster give the same depth (ray length), and
    Warp's pictures change when the robot moves."""
    env = warp_env
    keys = jax.random.split(jax.random.PRNGKey(5), N_ENVS)
    states = jax.jit(jax.vmap(env.reset))(keys)
    warp_r = WarpRenderer.create(env, N_ENVS, 32, 24)
    render = jax.jit(warp_r.render_batch)
    rgb, depth = (np.asarray(x) for x in render(states.data))
    assert rgb.shape == (N_ENVS, 24, 32, 3) and rgb.dtype == np.uint8 and depth.shape == (N_ENVS, 24, 32)
    _, jax_depth = jax.jit(Renderer.create(env.sim.model, 32, 24).render_batch)(states.data)
    assert np.mean(np.abs(depth - np.asarray(jax_depth)) < 0.02) > 0.97
    action = jnp.zeros((N_ENVS, 66)).at[:, 0].set(0.5)  # a token far from the standing one: the head moves
    step = jax.jit(jax.vmap(env.step))
    for _ in range(5):
        states = step(states, action)
    rgb2 = np.asarray(render(states.data)[0])
    assert np.abs(rgb2.astype(int) - rgb.astype(int)).mean() > 1.0
    with pytest.raises(ValueError, match="created for 4 envs"):
        warp_r.render_batch(states.data.replace(qpos=states.data.qpos[:2]))
    with pytest.raises(ValueError, match="physics='warp'"):
        WarpRenderer.create(_JaxPhysicsEnv(), N_ENVS)


class _JaxPhysicsEnv:
    """Stands in for an MJX-JAX Env (the renderer reads only ``physics`` before refusing it)."""

    physics = "jax"
