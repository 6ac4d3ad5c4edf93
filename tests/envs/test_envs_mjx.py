"""The jitted, batched MJX rollout (one compile shared by the tests of this file), faults, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import tokenizer as tok
from envs.cpu_sim import CpuSim
from envs.env import Env
from envs.experts import kick_soccer as expert
from envs.render import Renderer
from envs.rollout import StepRollout, host_reset, make_query, make_rollout

N_ENVS = 3


@pytest.fixture(scope="module")
def setup():
    env = Env("kick_soccer")
    params = tok.load()
    run = make_rollout(expert.policy, "kick_soccer", N_ENVS, 4, 2, env=env,
                       renderer=Renderer.create(env.sim.model, 8, 8), n_video=1)
    clean = jax.device_get(run(params, jax.random.PRNGKey(0), jnp.zeros(N_ENVS, bool)))
    return env, params, run, clean


def test_batched_rollout_runs(setup):
    _, _, _, out = setup
    assert out["success"].shape == (N_ENVS,) and out["frames"].shape == (2, 1, 8, 8, 3)
    assert not out["nan"].any() and np.isfinite(out["final_root"]).all()
    # the robot stood: pelvis near the standing height
    assert np.all(np.abs(out["final_root"][:, 2] - 0.755) < 0.05)


def test_nan_env_is_frozen_and_isolated(setup):
    _, params, run, clean = setup
    poison = jnp.array([False, True, False])
    out = jax.device_get(run(params, jax.random.PRNGKey(0), poison))
    assert out["nan"].tolist() == [False, True, False] and not out["success"][1]
    np.testing.assert_allclose(out["final_root"][[0, 2]], clean["final_root"][[0, 2]], atol=1e-5)


def test_wrong_action_shape_and_unknown_task(setup):
    env, params, _, _ = setup
    bad = lambda p, obs, rng: jnp.zeros((16, 65))  # noqa: E731
    with pytest.raises(ValueError, match=r"\(H, 66\)"):
        make_rollout(bad, "kick_soccer", 2, 2, 1, env=env)(params, jax.random.PRNGKey(0))
    short = lambda p, obs, rng: jnp.zeros((4, 66))  # noqa: E731
    with pytest.raises(ValueError, match="horizon"):
        make_rollout(short, "kick_soccer", 2, 2, 8, env=env)(params, jax.random.PRNGKey(0))
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"\(66,\)"):
        jax.eval_shape(env.step, state, jnp.zeros((2, 66)))
    with pytest.raises(KeyError, match="unknown task"):
        make_rollout(expert.policy, "no_such_task", 2, 2, 1)


def test_step_rollout_matches_fused_rollout(setup):
    """StepRollout (host loop; C MuJoCo kinematics at reset; separately compiled block and query) gives
    the fused program's outcome, final states and frames on the same keys, fault injection included."""
    env, params, _, clean = setup
    sr = StepRollout("kick_soccer", N_ENVS, 4, 2, env=env, renderer=Renderer.create(env.sim.model, 8, 8), n_video=1)
    query = make_query(expert.policy, N_ENVS)
    sr.prepare(jax.random.PRNGKey(0), (N_ENVS, 16, 66))
    out = jax.device_get(sr.run(query, params, jax.random.PRNGKey(0)))
    for k in ("success", "success_t", "fell", "nan"):
        np.testing.assert_array_equal(out[k], clean[k], err_msg=k)
    np.testing.assert_allclose(out["final_root"], clean["final_root"], atol=1e-5)
    assert out["frames"].shape == clean["frames"].shape
    assert np.mean(out["frames"] != clean["frames"]) < 0.01  # float32 kinematics rounding at pixel edges
    bad = jax.device_get(sr.run(query, params, jax.random.PRNGKey(0), poison=jnp.array([False, True, False])))
    assert bad["nan"].tolist() == [False, True, False]
    np.testing.assert_allclose(bad["final_root"][[0, 2]], clean["final_root"][[0, 2]], atol=1e-5)


def test_reset_has_c_mujocos_camera_pose_and_bias_forces(setup):
    """The first frame's camera pose and the first control step's gravity feedforward: both MJX resets
    (jitted, host) give the cam_xpos and qfrc_bias that C MuJoCo's mj_forward gives CpuSim (kinematics
    alone left the camera at the world origin and qfrc_bias at zero)."""
    env = setup[0]
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    cpu = CpuSim(env, 2)
    cpu.reset(keys)
    want = np.stack([d.qfrc_bias for d in cpu.datas])
    assert np.abs(want).max() > 100  # gravity on the legs: a zero vector would fail below
    for state in (jax.jit(jax.vmap(env.reset))(keys), host_reset(env, keys)):
        np.testing.assert_allclose(np.asarray(state.data.qfrc_bias), want, atol=1e-3)
        np.testing.assert_allclose(np.asarray(state.data.cam_xpos), np.stack([d.cam_xpos for d in cpu.datas]),
                                   atol=1e-5)


def test_make_query_shares_one_compile_across_observation_layouts():
    """A policy reading only obs_keys compiles once, whatever other (task-specific) keys obs carries."""
    pol = lambda p, obs, rng: jnp.zeros((16, 66)) + obs["proprio"][:1] * p  # noqa: E731
    q = make_query(pol, 4, 2, ("proprio",))
    a = q(1.0, {"proprio": jnp.ones((4, 35)), "privileged": jnp.zeros((4, 3))}, jax.random.PRNGKey(0))
    b = q(2.0, {"proprio": jnp.ones((4, 35)), "privileged": jnp.zeros((4, 9)), "x": jnp.zeros(4)},
          jax.random.PRNGKey(1))
    assert a.shape == (4, 16, 66) and float(b[0, 0, 0]) == 2.0 and q.jitted._cache_size() == 1
    with pytest.raises(KeyError, match="proprio"):
        q(1.0, {"image": jnp.zeros((4, 8, 8, 3))}, jax.random.PRNGKey(0))
