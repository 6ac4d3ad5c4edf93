"""Scripted PnP Bottle expert: right-hand side grasp, lift, carry over the basket, lower, release.

A time-phased sequence of hand goals (pre-grasp behind the bottle, grasp, close, lift, over the basket,
lower, open). Each of the chunk's frames gets a hand target that moves from the *measured* hand position
toward the phase goal at most ``VMAX`` m/s (closed loop on the privileged bottle/basket positions), and
the right-arm joints come from damped-least-squares IK (envs/experts/common.ArmChain) with the gripper
pointing forward, fingers closing horizontally. Legs stand, the left arm rests. Every frame goes
through the tokenizer encoder.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs import g1
from envs import tokenizer_motions as tm
from envs.experts import common

VMAX = np.array([0.35, 0.15, 0.1, 0.3, 0.35, 0.3, 0.2])  # m/s hand speed per phase (slow final approach)
LIFT_Z = 0.93
# phase boundaries (control steps) and gripper command (1 open, 0 closed)
PHASES = np.array([0, 50, 92, 110, 142, 195, 225, 10_000])
# sideways lining up on the approach to the bottle (the open jaws' fingers knocked it over when the hand
# swung 2-2.6 cm off its line): the hand moves in only while within Y_TOL of the bottle's y (Y_TOL_LATE from
# step T_LATE on, so a hand with a steady offset still gets there before the jaws close), and the grasp
# target's y is pushed against the measured offset (gain K_Y) to cancel a steady tracking bias
Y_TOL, Y_TOL_LATE, T_LATE = 0.012, 0.02, 72
K_Y = 0.5
GRIP = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0])


@functools.lru_cache(maxsize=2)
def _chain():
    return common.ArmChain(g1.robot_model(), "right_grasp")


def _goal(phase, step, bottle, basket, hand):
    pre = bottle + jnp.array([-0.12, 0.0, 0.005])
    # a little short: PD overshoot must not push the bottle
    grasp = bottle + jnp.array([-0.012, -K_Y * (hand[1] - bottle[1]), 0.005])
    # approach only while lined up sideways: hold the hand's x while its y is off
    off = jnp.abs(hand[1] - bottle[1]) > jnp.where(step < T_LATE, Y_TOL, Y_TOL_LATE)
    behind = hand[0] < bottle[0] - 0.03
    grasp_app = jnp.where(off & behind, jnp.concatenate([hand[:1], grasp[1:]]), grasp)
    lift = jnp.concatenate([hand[:2], jnp.array([LIFT_Z])])
    over = basket + jnp.array([0.0, 0.0, 0.21])
    lower = basket + jnp.array([0.0, 0.0, 0.16])
    goals = jnp.stack([pre, grasp_app, grasp, lift, over, lower, lower])
    return goals[phase]


def policy(params, obs, rng, horizon: int = common.HORIZON):
    del rng
    ch = _chain()
    root, t = obs["root"], obs["t"]
    q_now = obs["proprio"][:29]
    hand = obs["hands"][1]
    pr = obs["privileged"]
    n = horizon + tm.WINDOW - 1
    steps = t + jnp.arange(n)
    phase = jnp.clip(jnp.searchsorted(jnp.asarray(PHASES), steps, side="right") - 1, 0, len(GRIP) - 1)
    goals = jax.vmap(lambda ph, st: _goal(ph, st, pr["bottle_pos"], pr["basket_pos"], hand))(phase, steps)
    d = goals - hand
    reach = (jnp.asarray(VMAX)[phase] * g1.CTRL_DT * (jnp.arange(n) + 4.0))[:, None]
    dist = jnp.linalg.norm(d, axis=-1, keepdims=True)
    targets = hand + d * jnp.minimum(1.0, reach / jnp.maximum(dist, 1e-6))
    q_chain0 = jnp.concatenate([q_now[g1.WAIST], q_now[g1.RIGHT_ARM]])
    free = np.array([0, 0, 0] + [1] * 7, np.float32)
    x_axis, z_axis = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0])
    # express the approach axis in the world: the robot's heading
    from envs import controller as ctl

    yaw = ctl.yaw_of(root[3:7])
    x_axis = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), 0.0])
    qs = jax.vmap(lambda p: ch.ik(root, q_chain0, p, x_axis, z_axis, free))(targets)
    lo, hi = jnp.asarray(_ranges()[0]), jnp.asarray(_ranges()[1])
    arm = jnp.clip(qs[:, 3:], lo, hi)
    frames = common.gait_frames(t, n, 0.0, 0.0, 0.0)
    frames = frames.at[:, 6 + g1.RIGHT_ARM.start:6 + g1.RIGHT_ARM.stop].set(arm)
    grip_r = jnp.asarray(GRIP)[phase[:horizon]]
    grippers = jnp.stack([jnp.ones(horizon), grip_r], axis=-1)
    return common.frames_to_chunk(params, frames, grippers)


@functools.lru_cache(maxsize=1)
def _ranges():
    m = g1.robot_model()
    import mujoco

    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in g1.JOINT_NAMES[g1.RIGHT_ARM]]
    r = np.asarray(m.jnt_range[ids], np.float32)
    return r[:, 0], r[:, 1]
