"""Scripted Stock Shelves expert (left gripper): take the drink from the side table and stand it on the
upper board, then take the vegetable and squat to put it on the lower board.

Memoryless: the phase is read from the world state (which item is already in place, what is held, where
the hand is).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.stock_shelves import DRINK_HALF, SHELF_HALF, VEG_HALF

SIDE = "left"
HAND = (0.40, 0.15)


RAISE_XY = (0.22, 0.22)  # heading-frame hand waypoint behind the table's near edge (left hand)
RETRACT_XY = (0.22, 0.25)  # heading-frame hand waypoint in front of the shelf unit after a release
CLEAR_BOARD = 0.02  # the held item is carried this far above its drop height (clear of the board's front edge)
CARRY_HEIGHT = 0.76  # pelvis height while carrying (the hand reaches the upper board's drop height)
CARRY_XY = (0.22, -0.15)  # heading-frame hand position while walking (mirrored for the left hand)


def _raise(obs, pick, table_h, clear):
    """The hanging hand starts below the side table's top, under its near edge: reaching straight for the
    item drove it into the edge (it stalled ~20 cm short). First lift it, behind the edge, above the top."""
    wp = wb.point_in_heading(obs, RAISE_XY, table_h + clear)
    q = wb.reach(obs, SIDE, wp, pick.height, pick.waist, wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    return wb.with_arm(pick, SIDE, q, 1.0)


def _pick_place(obs, item, item_quat, place_pt, low_clear, raise_clear, hover=0.08):
    held = wb.holding(obs, SIDE, item)
    yaw_p = wb.facing(obs, item[:2], -0.35)
    yaw_item = 2.0 * jnp.arctan2(item_quat[3], item_quat[0])
    # from above, fingers squared to the box (the default grasp): the side grasp of the session-3 capsule
    # tipped it over, and a box pushed from above only presses down on the table
    # close within 3.5 cm (4 cm in height): the open jaws clear a 5-6 cm box by 1.5-2 cm a side and the pads
    # are 6 cm long, 3.6 cm tall; at the default 2.8 / 1.5 cm the hand (tracked to +-3-5 cm) went down and
    # back up to the hover point again and again until a finger tipped the drink over
    pick, _ = wb.grasp(obs, SIDE, item, wb.spot_for(item[:2], yaw_p, HAND), yaw_p,
                       obj_yaw=yaw_item, close_at=0.035, close_z=0.04, hover=hover)
    site = obs["privileged"][f"grasp_{SIDE}"]
    table_h = obs["privileged"]["table_height"]
    arrived = jnp.linalg.norm(pick.vx) + jnp.linalg.norm(pick.vy) + jnp.linalg.norm(pick.wz) < 1e-6
    low = (site[2] < table_h + low_clear) & (jnp.linalg.norm(site[:2] - item[:2]) > 0.09)
    pick = wb.select(arrived & low, _raise(obs, pick, table_h, raise_clear), pick)
    # the item is carried above its drop height, over the board's front edge (carried lower it caught under
    # the upper board's edge and stalled there)
    z_carry = place_pt[2] + CLEAR_BOARD
    # ... and close in front of the body (at the default 0.32 m reach the hand, turning from the side table,
    # swept into the shelf unit's side wall and was held there)
    place = wb.carry(obs, SIDE, place_pt, wb.spot_for(place_pt[:2], 0.0, HAND), 0.0, release_z=0.03,
                     carry_z=z_carry, carry_xy=CARRY_XY, height=CARRY_HEIGHT)
    return wb.select(held, place, pick)


def _retract(obs, plan, shelf):
    """After a release inside the shelf unit the hand stays there; turning to the side table it caught on the
    unit's side wall. Pull it back out (standing still) first."""
    site = obs["privileged"][f"grasp_{SIDE}"]
    inside = site[0] > shelf[0] - SHELF_HALF[0] - 0.04
    wp = wb.point_in_heading(obs, RETRACT_XY, site[2])
    q = wb.reach(obs, SIDE, wp, plan.height, jnp.zeros(3), wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    stand = wb.with_arm(wb.standing(0.0, 0.0, 0.0), SIDE, q, 1.0)
    return wb.select(inside, stand, plan)


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    shelf = pr["shelf_pos"]
    # grasp-site drop points: the items hang ~2 cm below the site (they slide down the closed pads)
    drink_pt = jnp.stack([shelf[0] - 0.04, shelf[1] + 0.12, pr["upper_height"] + DRINK_HALF + 0.05])
    veg_pt = jnp.stack([shelf[0] - 0.04, shelf[1] + 0.12, pr["lower_height"] + VEG_HALF[2] + 0.04])
    # the hand comes in 15 cm above the drink's pre-grasp point (at the default 8 cm, 6 cm above the 12 cm
    # tall carton's top, it swept into the carton and tipped it over: 6 of 10 traced resets; raising it above
    # the carton's top behind the table's edge first is not tracked: the tucked pose stays ~5 cm low)
    drink = _pick_place(obs, pr["drink_pos"], pr["drink_quat"], drink_pt, low_clear=0.05,
                        raise_clear=0.08, hover=0.15)
    # (coming from the shelf, turned ~50 deg, the tucked raise pose is tracked ~5 cm low: with the 5 cm "low"
    # margin the hand hovered just under it and never left the raise, so 2 cm there)
    veg = _retract(obs, _pick_place(obs, pr["veg_pos"], pr["veg_quat"], veg_pt, low_clear=0.02, raise_clear=0.12),
                   shelf)
    return wb.select(pr["drink_ok"], veg, drink)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
