"""The nine-task suite: every task builds, steps, has a randomised reset, and a success predicate that is
false at reset and true in a goal configuration (C MuJoCo; the robot is held in place kinematically so
only the task props move)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import g1
from envs.env import Env
from envs.tasks.base import get_task, list_tasks

NINE = ("kick_soccer", "pnp_bottle", "retrieve_item", "load_cart", "toss_garbage", "lift_basket",
        "stock_shelves", "wipe_board", "do_laundry")
PAPER_PROMPTS = {
    "pnp_bottle": "Pick the bottle and place it in the basket.",
    "kick_soccer": "Kick the soccer into the goal net.",
    "retrieve_item": "Put the bag on the table and then close the drawer.",
    "load_cart": "Push the cart forward and put the clothes on the table into the cart.",
    "toss_garbage": "Throw the garbage into the trash can.",
    "lift_basket": "Take out the clothes basket under the table and place it on the table.",
    "stock_shelves": "Place the drinks on the upper shelf and the vegetables on the lower shelf.",
    "wipe_board": "Clean the whiteboard thoroughly.",
    "do_laundry": "Throw the clothes into the washing machine.",
}


@functools.cache
def _env(name):
    return Env(name)


def _staged(env, qpos, mp, info):
    """Goal configuration: the task's own ``staged_success`` or, for the two SIM tasks, built here."""
    task, _m = env.task, env.sim.model
    if hasattr(task, "staged_success"):
        return task.staged_success(env.sim, qpos, mp, info)
    if task.name == "kick_soccer":
        yaw = info["goal_yaw"]
        g = mp[task.goal_mocap]
        p = g + jnp.stack([0.2 * jnp.cos(yaw), 0.2 * jnp.sin(yaw), 0.08])
        a = task.ball_qpos
        return qpos.at[a:a + 7].set(jnp.concatenate([p, jnp.array([1.0, 0, 0, 0])]))
    if task.name == "pnp_bottle":
        from envs.tasks.pnp_bottle import BOTTLE_HALF, BOTTLE_R

        c = mp[task.basket_mocap]
        a = task.bottle_qpos
        p = jnp.stack([c[0], c[1], c[2] + 0.01 + BOTTLE_HALF + BOTTLE_R])
        return qpos.at[a:a + 7].set(jnp.concatenate([p, jnp.array([1.0, 0, 0, 0])]))
    raise AssertionError(f"no goal configuration for {task.name}")


def _settle(env, qpos, mp, mq, steps):
    """C MuJoCo data at (qpos, mocap) after `steps` physics steps with the robot held still."""
    m = env.sim.model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos)
    if m.nmocap:
        d.mocap_pos[:] = np.asarray(mp)
        d.mocap_quat[:] = np.asarray(mq)
    r = env.sim.robot
    d.ctrl[r.act_joints] = np.asarray(qpos)[r.qpos_joints]
    d.ctrl[r.act_fingers] = g1.GRIPPER_MAX
    hold_q = np.r_[r.free_qpos:r.free_qpos + 7, r.qpos_joints, r.qpos_fingers]
    hold_v = np.r_[r.free_qvel:r.free_qvel + 6, r.qvel_joints]
    q0 = d.qpos[hold_q].copy()
    mujoco.mj_forward(m, d)
    for _ in range(steps):
        mujoco.mj_step(m, d)
        d.qpos[hold_q] = q0
        d.qvel[hold_v] = 0.0
    mujoco.mj_forward(m, d)
    return d


def test_registry_has_the_nine_tasks_with_the_paper_prompts():
    assert set(NINE) <= set(list_tasks())
    for name in NINE:
        assert get_task(name).prompt == PAPER_PROMPTS[name]
    with pytest.raises(KeyError, match="available tasks"):
        get_task("fold_towel")


@pytest.mark.parametrize("name", NINE)
def test_task_reset_step_and_predicate(name):
    env = _env(name)
    m = env.sim.model
    # randomised reset: two seeds place the props / objects differently, deterministically per seed
    a = env.reset_arrays(jax.random.PRNGKey(1))
    b = env.reset_arrays(jax.random.PRNGKey(2))
    a2 = env.reset_arrays(jax.random.PRNGKey(1))
    robot = set(np.r_[env.sim.robot.free_qpos:env.sim.robot.free_qpos + 7, env.sim.robot.qpos_joints,
                      env.sim.robot.qpos_fingers].tolist())
    prop_q = np.array([i for i in range(m.nq) if i not in robot])
    moved = np.abs(np.asarray(a[0])[prop_q] - np.asarray(b[0])[prop_q]).max(initial=0.0)
    if m.nmocap:
        moved = max(moved, float(np.abs(np.asarray(a[2]) - np.asarray(b[2])).max()))
    assert moved > 5e-3, f"{name}: reset is not randomised (props moved {moved:.4f} m between seeds)"
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(a2[0]))

    qpos, _, mp, mq, info = a
    # reset state: props settle without exploding, the predicate is false
    d0 = _settle(env, qpos, mp, mq, 60)
    assert np.all(np.isfinite(d0.qpos)) and np.abs(d0.qvel).max() < 5.0, f"{name}: scene unstable at reset"
    assert not bool(env.task.success(env.sim, d0, info)), f"{name}: success predicate true at reset"
    # a goal configuration: the predicate turns true once the objects have settled there
    d1 = _settle(env, _staged(env, qpos, mp, info), mp, mq, 150)
    assert bool(env.task.success(env.sim, d1, info)), f"{name}: success predicate false in a goal state"
    assert set(env.task.privileged(env.sim, d1, info)), f"{name}: no privileged state for the expert"


@pytest.mark.parametrize("name", NINE)
def test_task_steps_under_the_controller(name):
    """Three 50 Hz control ticks of the full env (token controller + root assist) on C MuJoCo."""
    from envs.cpu_sim import CpuSim
    from envs.experts import common

    env = _env(name)
    sim = CpuSim(env, 1)
    state = sim.reset(jax.random.split(jax.random.PRNGKey(0), 1))
    obs = jax.vmap(env.observe)(state)
    chunk = jax.vmap(common.random_token_policy, in_axes=(None, 0, 0))(None, obs, jax.random.split(
        jax.random.PRNGKey(3), 1))
    q0 = np.asarray(state.data.qpos).copy()
    for t in range(3):
        state = sim.step(state, chunk[:, t])
    assert not bool(state.nan[0])
    assert np.abs(np.asarray(state.data.qpos) - q0).max() > 1e-4
    assert int(state.t[0]) == 3
