"""Scripted Load Cart expert: put both hands on the cart's push bar and walk forward pushing it, then
turn to the side table, pick the clothes with the left gripper and drop them into the cart's bin.

Memoryless: the phase is read from the world state (how far the cart has moved, clothes held).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.load_cart import BAR_X, BAR_Z, BIN_Z

SIDE = "left"
HAND = (0.40, 0.15)
PUSH_TO = 0.42  # m of cart travel before loading (success needs 0.3)
PUSH_SPEED = 0.2


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    cart, cloth = pr["cart_pos"], pr["cloth_pos"]
    # --- push: hands just behind the bar, walk forward once both are on it
    bar = cart + jnp.array([BAR_X - 0.035, 0.0, BAR_Z])
    tl, tr = bar + jnp.array([0.0, 0.12, 0.0]), bar + jnp.array([0.0, -0.12, 0.0])
    on_bar = ((jnp.linalg.norm(pr["grasp_left"] - tl) < 0.05) & (jnp.linalg.norm(pr["grasp_right"] - tr) < 0.05))
    h = wb.height_for(BAR_Z)
    pt = wb.heading_dir(obs, *wb.FWD)
    fy = jnp.asarray(wb.FINGERS_Y)
    ql = wb.reach(obs, "left", tl, h, jnp.zeros(3), pt, fy)
    qr = wb.reach(obs, "right", tr, h, jnp.zeros(3), pt, fy)
    _, vy, wz, _, _ = wb.base_to(obs, jnp.stack([obs["root"][0], cart[1]]), 0.0)
    push = wb.Plan(vx=jnp.where(on_bar, PUSH_SPEED, 0.0), vy=jnp.where(on_bar, vy, 0.0), wz=wz, height=h,
                   waist=jnp.zeros(3), arm_l=ql, arm_r=qr, grip=jnp.zeros(2))
    # --- load: left hand picks the clothes from the table, drops them over the bin
    held = wb.holding(obs, SIDE, cloth)
    yaw_p = wb.facing(obs, cloth[:2], -0.35)
    pick, _ = wb.grasp(obs, SIDE, cloth, wb.spot_for(cloth[:2], yaw_p, HAND), yaw_p)
    drop = cart + jnp.array([-0.08, 0.0, BIN_Z + 0.2])
    place = wb.carry(obs, SIDE, drop, wb.spot_for(drop[:2], 0.0, HAND), 0.0, release_xy=0.07, release_z=0.08)
    load = wb.select(held, place, pick)
    pushing = (pr["cart_pushed"] < PUSH_TO) & ~held
    return wb.select(pushing, push, load)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
