"""Scripted Retrieve Item expert: squat and pick the bag out of the open drawer with the right gripper,
turn left to the side table and set it down, then face the cabinet and push the drawer shut.

Memoryless: the phase is read from the world state (bag held / bag on the table / drawer opening).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.retrieve_item import BAG_HALF, CAB_HALF, DRAWER_IN, DRAWER_Z

SIDE = "right"
HAND = (0.44, -0.15)
PUSH_REACH = 0.40  # heading-frame x of the hand when the drawer is shut


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    bag, table, cab = pr["bag_pos"], pr["table_pos"], pr["cabinet_pos"]
    held = wb.holding(obs, SIDE, bag)

    # stand well clear of the open drawer's front (the forearms must pass over it)
    front_now = pr["drawer_pos"][0] - DRAWER_IN[0] - 0.034
    spot = wb.spot_for(bag[:2], 0.0, HAND)
    spot = spot.at[0].set(jnp.minimum(spot[0], front_now - 0.3))
    pick, _ = wb.grasp(obs, SIDE, bag, spot, 0.0, walk_tol=0.06)

    place_pt = jnp.stack([table[0] - 0.06, table[1] - 0.07, pr["table_height"] + BAG_HALF[2] + 0.025])
    yaw_t = wb.facing(obs, place_pt[:2], 0.35)
    place = wb.carry(obs, SIDE, place_pt, wb.spot_for(place_pt[:2], yaw_t, HAND), yaw_t, release_z=0.03,
                     lift_to=DRAWER_Z + 0.2)

    # push the drawer front (right of the handle) forward until it is shut
    closed_x = cab[0] - CAB_HALF[0] - 0.01
    push_y = cab[1] - 0.1
    push_z = DRAWER_Z + DRAWER_IN[2]
    goal = jnp.stack([closed_x + 0.03, push_y, push_z])
    site = pr[f"grasp_{SIDE}"]
    lined_up = (jnp.abs(site[1] - push_y) < 0.04) & (jnp.abs(site[2] - push_z) < 0.04)
    pre = jnp.stack([front_now - 0.06, push_y, push_z])
    tgt = jnp.where(lined_up | (site[0] > front_now - 0.02), goal, pre)
    spot = jnp.stack([closed_x - PUSH_REACH, push_y + 0.15])
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, spot, 0.0)
    walking = (e_pos > 0.06) | (e_yaw > 0.15)
    h = wb.height_for(push_z)
    waist = jnp.array([0.0, 0.0, 0.2])
    q = wb.reach(obs, SIDE, tgt, h, waist, wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    push = wb.with_arm(wb.Plan(vx=vx * 0, vy=vy * 0, wz=wz * 0, height=h, waist=waist, arm_l=wb.rest_arm("left"),
                               arm_r=q, grip=jnp.ones(2)), SIDE, q, 0.0)
    push = wb.select(walking, wb.standing(vx, vy, wz), push)

    plan = wb.select(pr["bag_on_table"] & ~held, push, wb.select(held, place, pick))
    return plan


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
