"""Scripted Kick Soccer expert: walk to the kicking spot behind the ball facing the goal, then kick.

Closed loop on the privileged ball / goal positions: until ``KICK_START`` the base command steers the
pelvis to the spot where the ball sits in front of the right foot on the ball-to-goal line; then a
right-leg kick (envs/tokenizer_motions.kick_leg). Every frame goes through the tokenizer encoder.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs import controller as ctl
from envs import tokenizer_motions as tm
from envs.experts import common

KICK_START = 100  # control steps (2.0 s)
KICK_LEN = 50  # 1.0 s
BALL_IN_PELVIS = (0.32, -0.125)  # where the ball should be (heading frame) when the kick starts


def policy(params, obs, rng, horizon: int = common.HORIZON):
    del rng
    root, t = obs["root"], obs["t"]
    pr = obs["privileged"]
    ball, goal, gyaw = pr["ball_pos"], pr["goal_pos"], pr["goal_yaw"]
    aim = goal[:2] + 0.25 * jnp.stack([jnp.cos(gyaw), jnp.sin(gyaw)])
    u = aim - ball[:2]
    yaw_des = jnp.arctan2(u[1], u[0])
    c, s = jnp.cos(yaw_des), jnp.sin(yaw_des)
    off = jnp.array(BALL_IN_PELVIS)
    spot = ball[:2] - jnp.stack([c * off[0] - s * off[1], s * off[0] + c * off[1]])
    err = common.to_heading(root, jnp.concatenate([spot, jnp.zeros(1)]))
    yaw_err = ctl.wrap(yaw_des - ctl.yaw_of(root[3:7]))
    vx, vy, wz = common.walk_command(err, yaw_err, vmax=0.22)

    n = horizon + tm.WINDOW - 1
    steps = t + jnp.arange(n)
    walk = common.gait_frames(t, n, vx, vy, wz)
    stand = common.gait_frames(t, n, 0.0, 0.0, 0.0)
    p = jnp.clip((steps - KICK_START) / KICK_LEN, 0.0, 1.0)
    kick_q = stand[:, 6:].at[:, 6:12].set(tm.kick_leg(p, tm.STANDING_BEND, jnp))
    kick = stand.at[:, 6:].set(kick_q)
    frames = jnp.where((steps < KICK_START)[:, None], walk, kick)
    grippers = jnp.ones((horizon, 2))
    return common.frames_to_chunk(params, frames, grippers)
