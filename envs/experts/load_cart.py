"""Scripted Load Cart expert: put both hands on the cart's push bar and walk forward pushing it, then
turn to the side table, pick the clothes with the left gripper and drop them into the cart's bin.

Memoryless: the phase is read from the world state (how far the cart has moved, clothes held).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs import controller as ctl
from envs.experts import wholebody as wb
from envs.tasks.load_cart import BAR_X, BAR_Z, BIN_Z

SIDE = "left"
HAND = (0.40, 0.15)
PUSH_TO = 0.34  # m of cart travel before loading (success needs 0.3; it rolls on ~0.2 m after release)
RAISE_XY = (0.12, 0.15)  # heading-frame hand waypoint next to the body, behind the table's edge (left hand)
DROP_Z = BIN_Z + 0.29
PUSH_SPEED = 0.2
# the grasp site aims this far above the clothes' centre, and the jaws close within 2 cm of that height:
# pointing forward-down the pads reach 2.6 cm below the site, so with the site at the centre of the 5 cm
# tall item the fingertips hit the table top, the hand hovered 3-5 cm up and never closed
GRASP_LIFT = 0.012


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
    # face the table's short side (+x): the fingers (along the heading's y) then close across the clothes'
    # 6 cm width; turned toward the clothes (~0.7 rad) they met its 11 cm diagonal, wider than the jaws
    yaw_p = ctl.yaw_of(pr["cloth_quat"])
    yaw_p = yaw_p - jnp.round(yaw_p / jnp.pi) * jnp.pi
    pick, _ = wb.grasp(obs, SIDE, cloth, wb.spot_for(cloth[:2], yaw_p, HAND), yaw_p, lift=GRASP_LIFT,
                       close_z=GRASP_LIFT + 0.02, close_at=0.035,
                       boost=0.3)  # half reach's default push on the hand's error: less swing into the clothes
    # the hanging hand starts below the table top, under its near edge (it crept along the edge for ~8 s):
    # first lift it, close to the body, above the top
    site = pr[f"grasp_{SIDE}"]
    arrived = (jnp.abs(pick.vx) + jnp.abs(pick.vy) + jnp.abs(pick.wz)) < 1e-6
    low = (site[2] < pr["table_height"] + 0.04) & (jnp.linalg.norm(site[:2] - cloth[:2]) > 0.09)
    wp = wb.point_in_heading(obs, RAISE_XY, pr["table_height"] + 0.1)
    q_up = wb.reach(obs, SIDE, wp, pick.height, pick.waist, pt, fy)
    # ... and keep it up while walking there from the cart (dropping from the bar to the rest pose while
    # stepping back-left, it swept under the table's edge and stuck there)
    pick = wb.select(~arrived | low, wb.with_arm(pick, SIDE, q_up, 1.0), pick)
    # over the bin, under the push bar (z 0.785), the clothes' bottom above the rim (0.61)
    drop = cart + jnp.array([-0.06, 0.0, DROP_Z])
    place = wb.carry(obs, SIDE, drop, wb.spot_for(drop[:2], 0.0, HAND), 0.0, release_xy=0.11, release_z=0.05)
    load = wb.select(held, place, pick)
    pushing = (pr["cart_pushed"] < PUSH_TO) & ~held
    return wb.select(pushing, push, load)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
