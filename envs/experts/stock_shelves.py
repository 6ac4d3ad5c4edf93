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


def _pick_place(obs, item, place_pt):
    held = wb.holding(obs, SIDE, item)
    yaw_p = wb.facing(obs, item[:2], -0.35)
    pick, _ = wb.grasp(obs, SIDE, item, wb.spot_for(item[:2], yaw_p, HAND), yaw_p)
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
