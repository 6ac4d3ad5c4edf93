"""Scripted Lift Basket expert (both grippers): squat in front of the table and grasp the basket's two
grips, step back to pull it out from under the table top, stand up lifting it above the top, step in
and set it down on the table.

Memoryless: the phase is read from the basket pose relative to the table (held / still under the top /
pulled out / lifted / over the top).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs import g1
from envs.experts import wholebody as wb
from envs.tasks.lift_basket import BASKET_IN, TABLE_HALF

REACH = 0.42  # heading-frame x of the grips while holding


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    b, table = pr["basket_pos"], pr["table_pos"]
    top = pr["table_height"]
    grips = b[None] + pr["grip_offset"]  # (2, 3) left, right (basket yaw stays ~0)
    sl, sr = pr["grasp_left"], pr["grasp_right"]
    # 8 cm: while pulling, the closed hands slide ~5 cm down the grips; at 5 cm the expert re-opened them
    held = wb.holding(obs, "left", grips[0], radius=0.08) & wb.holding(obs, "right", grips[1], radius=0.08)
    front = table[0] - TABLE_HALF[0]
    pt = wb.heading_dir(obs, *wb.FWD_DOWN)
    fy = jnp.asarray(wb.FINGERS_Y)

    # --- grasp both grips
    gmid = grips.mean(0)
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, jnp.stack([gmid[0] - REACH, gmid[1]]), 0.0)
    walking = (e_pos > 0.05) | (e_yaw > 0.15)
    h = wb.height_for(gmid[2])
    waist = jnp.array([0.0, 0.0, 0.2])
    dl, dr = jnp.linalg.norm(sl - grips[0]), jnp.linalg.norm(sr - grips[1])

    def approach(site, g):
        pre = g - 0.06 * wb.world_from_heading(obs, pt)
        return jnp.where((jnp.linalg.norm(site - pre) < 0.03) | (jnp.linalg.norm(site - g) < 0.05), g, pre)

    # IK with the *measured* waist: squatting, the torso pitches ~0.5 rad although 0.2 is planned, so IK
    # for the planned waist left both hands ~10-15 cm below and behind the grips
    w_meas = wb.current(obs)[0][g1.WAIST]
    ql = wb.reach(obs, "left", approach(sl, grips[0]), h, w_meas, pt, fy)
    qr = wb.reach(obs, "right", approach(sr, grips[1]), h, w_meas, pt, fy)
    close = (dl < 0.03) & (dr < 0.03)
    grab = wb.Plan(vx=vx * 0, vy=vy * 0, wz=wz * 0, height=h, waist=waist, arm_l=ql, arm_r=qr,
                   grip=jnp.where(close, 0.0, 1.0) * jnp.ones(2))
    grab = wb.select(walking, wb.standing(vx, vy, wz), grab)

    # --- holding: pull out (step back), lift, step in, lower, release
    under = b[0] + BASKET_IN[0] > front - 0.03  # far wall still under the table top
    lifted = b[2] > top + 0.02
    over = b[0] - BASKET_IN[0] > front + 0.03  # near wall past the table's front edge
    lift_z = top + 0.16 + pr["grip_offset"][0, 2]
    zt = jnp.where(under, gmid[2], jnp.where(over, top + 0.015 + pr["grip_offset"][0, 2], lift_z))
    goal_x = jnp.where(under, front - BASKET_IN[0] - 0.08, front + BASKET_IN[0] + 0.1)
    vx2 = jnp.where(under, -0.15, jnp.where(lifted & ~over, 0.15, 0.0))
    vx2 = jnp.where(~under & ~lifted, 0.0, vx2)
    del goal_x
    hh = wb.height_for(zt)
    hold_l = jnp.stack([sl[0], sl[1], zt])
    hold_r = jnp.stack([sr[0], sr[1], zt])
    ql2 = wb.reach(obs, "left", hold_l, hh, w_meas, pt, fy)
    qr2 = wb.reach(obs, "right", hold_r, hh, w_meas, pt, fy)
    release = over & (b[2] < top + 0.03) & (b[2] > top - 0.02)
    carry = wb.Plan(vx=vx2, vy=jnp.float32(0.0), wz=jnp.float32(0.0), height=hh, waist=jnp.zeros(3), arm_l=ql2,
                    arm_r=qr2, grip=jnp.where(release, 1.0, 0.0) * jnp.ones(2))
    return wb.select(held, carry, grab)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
