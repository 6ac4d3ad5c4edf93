"""Children of mocap bodies on MJX-JAX (wipe_board's ink patches sit on slide joints under the board, a
mocap body): mujoco-mjx 3.17's kinematics leaves them where the model file put the board, not where the
reset moved it; ``Env.physics_model`` fixes that for the reset and every step. Kinematics only (the G1
step would be a long compile on CPU): the reset through ``reset_forward``, the step through a stand-in
``mjx.step`` that records which model it was handed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from envs.cpu_sim import CpuSim
from envs.env import Env

KEYS = jax.random.split(jax.random.PRNGKey(5), 2)


@pytest.fixture(scope="module")
def wipe():
    env = Env("wipe_board")
    cpu = CpuSim(env, len(KEYS))
    cpu.reset(KEYS)
    want = np.stack([d.geom_xpos for d in cpu.datas])  # C MuJoCo's geom poses after the same resets
    return env, want, jax.jit(jax.vmap(env.reset))(KEYS)


def test_reset_places_mocap_children_where_c_mujoco_does(wipe):
    env, want, state = wipe
    np.testing.assert_allclose(np.asarray(state.data.geom_xpos), want, atol=1e-5)
    # the unpatched model leaves the patches behind by the reset's board offset (centimetres): the
    # comparison above would fail without Env.physics_model
    raw = jax.jit(jax.vmap(lambda d: mjx.kinematics(env.mx, d)))(state.data)
    ink = np.array([i for i in range(env.sim.model.ngeom) if env.sim.model.geom(i).name.startswith("ink")])
    assert np.abs(np.asarray(raw.geom_xpos)[:, ink] - want[:, ink]).max() > 5e-3


def test_step_hands_mjx_the_model_with_this_envs_mocap_poses(wipe, monkeypatch):
    env, want, state = wipe
    # a stand-in for mjx.step: kinematics only (positions are unchanged by the physics it skips)
    monkeypatch.setattr(mjx, "step", lambda m, d: mjx.kinematics(m, d))
    out = jax.jit(jax.vmap(env.step))(state, jnp.zeros((len(KEYS), 66)))
    np.testing.assert_allclose(np.asarray(out.data.geom_xpos), want, atol=1e-5)


def test_scenes_without_mocap_children_keep_the_shared_model():
    env = Env("kick_soccer")
    assert env.physics_model(None) is env.mx
