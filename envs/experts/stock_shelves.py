"""Scripted Stock Shelves expert (left gripper): take the drink from the side table and stand it on the
upper board, then take the vegetable and squat to put it on the lower board.

Memoryless: the phase is read from the world state (which item is already in place, what is held).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.stock_shelves import DRINK_HALF, DRINK_R, VEG_HALF

SIDE = "left"
HAND = (0.40, 0.15)


RAISE_XY = (0.22, 0.22)  # heading-frame hand waypoint behind the table's near edge (left hand)
RAISE_CLEAR = 0.08  # ... this far above the table top


def _raise(obs, pick, table_h):
    """The hanging hand starts below the side table's top, under its near edge: reaching straight for the
    item drove it into the edge (it stalled ~20 cm short). First lift it, behind the edge, above the top."""
    wp = wb.point_in_heading(obs, RAISE_XY, table_h + RAISE_CLEAR)
    q = wb.reach(obs, SIDE, wp, pick.height, pick.waist, wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    return wb.with_arm(pick, SIDE, q, 1.0)


def _pick_place(obs, item, place_pt):
    held = wb.holding(obs, SIDE, item)
    yaw_p = wb.facing(obs, item[:2], -0.35)
    # a horizontal side grasp at mid-height: from above (FWD_DOWN + hover) the fingers hit the top of the
    # standing can and tipped it over
    pick, _ = wb.grasp(obs, SIDE, item, wb.spot_for(item[:2], yaw_p, HAND), yaw_p, point=wb.FWD, approach=0.12,
                       hover=0.0)
    site = obs["privileged"][f"grasp_{SIDE}"]
    table_h = obs["privileged"]["table_height"]
    arrived = jnp.linalg.norm(pick.vx) + jnp.linalg.norm(pick.vy) + jnp.linalg.norm(pick.wz) < 1e-6
    low = (site[2] < table_h + 0.05) & (jnp.linalg.norm(site[:2] - item[:2]) > 0.09)
    pick = wb.select(arrived & low, _raise(obs, pick, table_h), pick)
    place = wb.carry(obs, SIDE, place_pt, wb.spot_for(place_pt[:2], 0.0, HAND), 0.0, point=wb.FWD,
                     release_z=0.03, lift_to=None)
    return wb.select(held, place, pick)


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    shelf = pr["shelf_pos"]
    drink_pt = jnp.stack([shelf[0] - 0.04, shelf[1] + 0.12, pr["upper_height"] + DRINK_HALF + DRINK_R + 0.02])
    veg_pt = jnp.stack([shelf[0] - 0.04, shelf[1] + 0.12, pr["lower_height"] + VEG_HALF[2] + 0.02])
    drink = _pick_place(obs, pr["drink_pos"], drink_pt)
    veg = _pick_place(obs, pr["veg_pos"], veg_pt)
    return wb.select(pr["drink_ok"], veg, drink)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
