"""Scripted Wipe Board expert: stand centred in front of the board and wipe it row by row, top row
first, the left hand taking the patches on the left half and the right hand those on the right; squat
for the lower rows. Each patch gets one wiping stroke: the hand hovers a few cm off the board until it is
lined up with the stroke's start (just left of the patch centre), presses in, then drags right (-y)
across the patch while pressing (every stroke goes the same way, so brushing a patch already wiped only
drags it further the same way); a stroke that ends without dragging the patch far enough is retried.
The hand backs straight off the board before moving to the next patch.

Memoryless: the current row, each hand's patch and the stroke phase come from the patches' state
(privileged: pressed mask, drag displacement) and the measured grasp site.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.wipe_board import COLS, ROWS

STAND_OFF = 0.40  # pelvis distance in front of the board surface
POINT = (1.0, 0.0, 0.0)
START = 0.01  # a stroke starts this far before the patch centre (+y side: every stroke goes toward -y)
END = 0.07  # and drags to this far past it (both relative to where the patch is now: it moves with the hand)
LINED = 0.045  # press once the hand is this close (y, z) to the stroke start (the hand tracks to ~3 cm)
PRESS_X = 0.0  # grasp-site target relative to the board surface when pressing in (fingertips ~1.6 cm ahead)
DRAG_X = 0.008  # ... and while dragging: pressed on (the site 8 mm past the board surface; the pressed patch's
#                hard stop bears the push, envs/tasks/wipe_board.py). It was -0.016 (light contact: the hand
#                lagging 2-4 cm off its target lost the patch mid-stroke, 1-2 cm short of the 2 cm mark).
#                N=100 seed 1000 / 2000: 68 / - -> 97 / 93 (-0.008: 78, 0.0: 83, 0.016: 91 at seed 1000)
HOVER = 0.07  # hover this far in front of the board surface
ENGAGED_X = 0.035  # the grasp site is within this of the board surface when the fingers press a patch
RETRACT_X = 0.04  # closer than this to the board, a hand not stroking backs off before moving sideways


def _hand_target(obs, side, cells, todo, pressed, drag):
    """Target of one hand: a stroke toward -y across the first patch to wipe in its half of the row."""
    site = obs["privileged"][f"grasp_{side}"]
    idx = jnp.argmax(todo)
    any_left = jnp.any(todo)
    c = cells[idx] + jnp.array([0.0, drag[idx], 0.0])  # the patch's current centre
    c = jnp.where(any_left, c, site.at[0].set(cells[0, 0]))  # idle: only the board distance matters
    start = c + jnp.array([0.0, START, 0.0])
    end = c + jnp.array([DRAG_X, -END, 0.0])
    u = c[1] - site[1]  # stroke coordinate of the hand
    engaged = (pressed[idx] & (u > -START - 0.02) & (u < END - 0.015) & (jnp.abs(site[2] - c[2]) < 0.04)
               & (site[0] > c[0] - ENGAGED_X))
    lined = jnp.linalg.norm(site[1:] - start[1:]) < LINED
    press = start + jnp.array([PRESS_X, 0.0, 0.0])
    hover = start - jnp.array([HOVER, 0.0, 0.0])
    # off the board straight back before moving on: sliding to the next patch while still in contact
    # would drag the patches already wiped back
    close = site[0] > c[0] - RETRACT_X
    retract = site.at[0].set(c[0] - HOVER)
    tgt = jnp.where(lined, press, jnp.where(close, retract, hover))
    # nothing left for this hand in the row: back off first, then rest
    idle = ~any_left & close
    return jnp.where(engaged, end, tgt), any_left | idle


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    board, cells, pressed = pr["board_pos"], pr["cell_centres"], pr["pressed"]
    grid = pr["wiped"].reshape(ROWS, COLS)  # columns ordered left (+y) to right
    row = jnp.argmax(~jnp.all(grid, axis=1))
    todo_row = ~grid[row]
    rc = cells.reshape(ROWS, COLS, 3)[row]
    pr_row = pressed.reshape(ROWS, COLS)[row]
    drag_row = pr["drag"].reshape(ROWS, COLS)[row]
    left = jnp.arange(COLS) < COLS // 2
    tl, any_l = _hand_target(obs, "left", rc, todo_row & left, pr_row, drag_row)
    # the right hand takes its half from the middle outward (away from the left hand)
    tr, any_r = _hand_target(obs, "right", rc, todo_row & ~left, pr_row, drag_row)
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, jnp.stack([board[0] - STAND_OFF, board[1]]), 0.0)
    walking = (e_pos > 0.05) | (e_yaw > 0.15)
    h = wb.height_for(rc[0, 2])
    # no waist twist: a turning chest drags the pressing hands off their strokes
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
