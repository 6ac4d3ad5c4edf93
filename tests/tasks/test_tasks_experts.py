"""The scripted experts trace for every task that has one, emit (16, 66) actions on the FSQ grid, and
expose the same plan through the hierarchical interface (16, 25)."""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import controller as ctl
from envs.env import Env

EXPERTS = ("retrieve_item", "load_cart", "toss_garbage", "lift_basket", "stock_shelves", "wipe_board",
           "do_laundry")


def _obs(env):
    from envs.cpu_sim import CpuSim

    sim = CpuSim(env, 1)
    state = sim.reset(jax.random.split(jax.random.PRNGKey(0), 1))
    return jax.tree_util.tree_map(lambda x: x[0], jax.vmap(env.observe)(state))


@pytest.mark.parametrize("name", EXPERTS)
def test_expert_traces_with_both_interfaces(name):
    env = Env(name)
    mod = importlib.import_module(f"envs.experts.{name}")
    obs = _obs(env)
    out = jax.eval_shape(mod.policy, env.controller.params, obs, jax.random.PRNGKey(0))
    assert out.shape == (16, 66) and out.dtype == jnp.float32
    hier = jax.eval_shape(mod.hierarchical_policy, None, obs, jax.random.PRNGKey(0))
    assert hier.shape == (16, ctl.HIER_ACTION_DIM)


def test_expert_values_and_hierarchical_layout():
    from envs.experts import toss_garbage as ex

    env = Env("toss_garbage")
    obs = _obs(env)
    chunk = np.asarray(jax.jit(ex.policy)(env.controller.params, obs, jax.random.PRNGKey(0)))
    tok = chunk[:, :64]
    np.testing.assert_allclose(tok * 16, np.round(tok * 16), atol=1e-5)
    assert tok.min() >= -1 and tok.max() <= 15 / 16 and np.all((chunk[:, 64:] >= 0) & (chunk[:, 64:] <= 1))
    hier = np.asarray(jax.jit(ex.hierarchical_policy)(None, obs, jax.random.PRNGKey(0)))
    plan = ex.plan(obs)
    # base height command heads from the measured height toward the plan; grippers = the plan's
    np.testing.assert_allclose(hier[:, 23:25], np.tile(np.asarray(plan.grip), (16, 1)))
    assert np.all(np.diff(hier[:, 20]) * np.sign(float(plan.height) - hier[0, 20]) >= -1e-6)
    frame, grip, _ = ctl.hierarchical_targets(ctl.init_state(jnp.asarray(env.sim.qpos0)), jnp.asarray(hier[0]))
    assert frame.shape == (35,) and np.allclose(np.asarray(frame[6 + 12:]), hier[0, :17])
