"""Scripted Wipe Board expert: stand centred in front of the board and wipe it row by row, top row
first, the left hand taking the patches on the left half and the right hand those on the right; squat
for the lower rows. A hand hovers a few cm off the board until it is lined up with its patch, then
presses through it (the patch stays pushed in).

Memoryless: the current row and each hand's patch come from the wiped mask (privileged state).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.wipe_board import COLS, ROWS

STAND_OFF = 0.40  # pelvis distance in front of the board surface
POINT = (1.0, 0.0, 0.0)


def _hand_target(obs, side, cells, todo):
    """First patch to wipe in this hand's half of the row (or the half's middle when done)."""
    site = obs["privileged"][f"grasp_{side}"]
    idx = jnp.argmax(todo)
    any_left = jnp.any(todo)
    c = cells[idx]
    lined = jnp.linalg.norm(site[1:] - c[1:]) < 0.035
    press = c + jnp.array([0.02, 0.0, 0.0])
    hover = c - jnp.array([0.05, 0.0, 0.0])
    return jnp.where(lined, press, hover), any_left


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    board, cells, wiped = pr["board_pos"], pr["cell_centres"], pr["wiped"]
    grid = wiped.reshape(ROWS, COLS)  # columns ordered left (+y) to right
    row = jnp.argmax(~jnp.all(grid, axis=1))
    todo_row = ~grid[row]
    rc = cells.reshape(ROWS, COLS, 3)[row]
    left = jnp.arange(COLS) < COLS // 2
    tl, any_l = _hand_target(obs, "left", rc, todo_row & left)
    tr, any_r = _hand_target(obs, "right", rc, todo_row & ~left)
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, jnp.stack([board[0] - STAND_OFF, board[1]]), 0.0)
    walking = (e_pos > 0.05) | (e_yaw > 0.15)
    h = wb.height_for(rc[0, 2])
    waist = jnp.zeros(3)
    pt = wb.heading_dir(obs, *POINT)
    fy = jnp.asarray(wb.FINGERS_Y)
    ql = wb.reach(obs, "left", tl, h, waist, pt, fy)
    qr = wb.reach(obs, "right", tr, h, waist, pt, fy)
    ql = jnp.where(any_l, ql, wb.rest_arm("left"))
    qr = jnp.where(any_r, qr, wb.rest_arm("right"))
    wipe = wb.Plan(vx=vx * 0, vy=vy * 0, wz=wz * 0, height=h, waist=waist, arm_l=ql, arm_r=qr, grip=jnp.zeros(2))
    return wb.select(walking, wb.standing(vx, vy, wz), wipe)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
