"""Scripted Lift Basket expert (both grippers): squat in front of the table and grasp the basket's two
grips, step back to pull it out from under the table top, stand up lifting it above the top, step in
and set it down on the table.

Memoryless: the phase is read from the basket pose relative to the table (held / still under the top /
pulled out / lifted / over the top).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs import g1
from envs.experts import common
from envs.experts import wholebody as wb
from envs.tasks.lift_basket import BASKET_IN, SHELF_H, TABLE_HALF

REACH = 0.42  # heading-frame x of the grips while holding
CLEAR = 0.02  # the far wall this far in front of the table top's edge: pulled out
LIFT = 0.03  # the basket's floor this far above the table top while stepping in
OVER = 0.06  # the basket's centre this far past the top's front edge: lower it
PITCH_GAIN = 1.5  # the hands' pointing turns up by this times the basket's pitch
BOOST = 0.3  # reach's proportional correction while closing in on the grips
EMPTY = 0.2  # a gripper closed below this opening holds nothing
LIFT_RATE = 0.08  # m/s pelvis rise while lifting (at the default 0.25 m/s the basket was wrenched out of the jaws)


def _rot(q):
    """(3, 3) rotation matrix of a wxyz quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _plan(obs):
    """(Plan, lifting): ``lifting`` while the held basket is raised (the pelvis then rises slowly)."""
    pr = obs["privileged"]
    b, table = pr["basket_pos"], pr["table_pos"]
    top = pr["table_height"]
    rb = _rot(pr["basket_quat"])
    # (2, 3) left, right with the basket's rotation: the unrotated offsets put a pitched basket's "grips"
    # several cm from the hands, the hold check failed and the expert re-opened the jaws mid-lift
    grips = b[None] + pr["grip_offset"] @ rb.T
    gz = pr["grip_offset"][0, 2]
    sl, sr = pr["grasp_left"], pr["grasp_right"]
    # pull only once both jaws have closed on the grips (at 0.85 open, i.e. still closing, the pull started
    # and a grip slid out of the loose jaws); closed on a 4 cm grip the opening reads ~0.44
    # (and neither jaw closed on nothing, below EMPTY: pulling with one hand dropped the basket)
    held = (wb.holding(obs, "left", grips[0], radius=0.08, closed_below=0.6)
            & wb.holding(obs, "right", grips[1], radius=0.08, closed_below=0.6)
            & (wb.opening(obs, "left") > EMPTY) & (wb.opening(obs, "right") > EMPTY))
    front = table[0] - TABLE_HALF[0]
    pt = wb.heading_dir(obs, *wb.FWD_DOWN)
    fy = jnp.asarray(wb.FINGERS_Y)
    w_meas = wb.current(obs)[0][g1.WAIST]

    # --- grasp both grips
    gmid = grips.mean(0)
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, jnp.stack([gmid[0] - REACH, gmid[1]]), 0.0)
    dl, dr = jnp.linalg.norm(sl - grips[0]), jnp.linalg.norm(sr - grips[1])
    # (not once the hands are at the grips: a basket nudged a few cm deeper made the robot stand up and
    # walk, tearing the closing hands off the grips)
    walking = ((e_pos > 0.05) | (e_yaw > 0.15)) & ~((dl < 0.08) & (dr < 0.08))
    h = wb.height_for(gmid[2])
    waist = jnp.array([0.0, 0.0, 0.2])

    def approach(site, g):
        g = g - jnp.array([0.01, 0.0, 0.0])  # aim 1 cm short: the overshooting hands pushed the basket in
        pre = g - 0.06 * wb.world_from_heading(obs, pt)
        return jnp.where((jnp.linalg.norm(site - pre) < 0.03) | (jnp.linalg.norm(site - g) < 0.05), g, pre)

    # IK with the *measured* waist: squatting, the torso pitches ~0.5 rad although 0.2 is planned, so IK
    # for the planned waist left both hands ~10-15 cm below and behind the grips
    ql = wb.reach(obs, "left", approach(sl, grips[0]), h, w_meas, pt, fy, boost=BOOST)
    qr = wb.reach(obs, "right", approach(sr, grips[1]), h, w_meas, pt, fy, boost=BOOST)
    # each hand closes on its own grip and stays closed near it: waiting for both within 3 cm at once, the
    # first hand drifted on and pushed the basket deeper under the table
    # (and only within 2.5 cm of its height: the pads are 3.6 cm tall, the grip 5 cm)
    # ... but a jaw that closed on nothing (closed on a 4 cm grip it reads ~0.44; empty, ~0) reopens for a new
    # try: kept closed near the grip, an empty hand waited there for the rest of the episode
    ol, orr = wb.opening(obs, "left"), wb.opening(obs, "right")
    close_l = ((((dl < 0.03) & (jnp.abs(sl[2] - grips[0, 2]) < 0.025)) | ((ol < 0.85) & (dl < 0.06)))
               & (ol > EMPTY))
    close_r = ((((dr < 0.03) & (jnp.abs(sr[2] - grips[1, 2]) < 0.025)) | ((orr < 0.85) & (dr < 0.06)))
               & (orr > EMPTY))
    grab = wb.Plan(vx=vx * 0, vy=vy * 0, wz=wz * 0, height=h, waist=waist, arm_l=ql, arm_r=qr,
                   grip=jnp.where(jnp.stack([close_l, close_r]), 0.0, 1.0))
    grab = wb.select(walking, wb.standing(vx, vy, wz), grab)

    # --- holding: pull out (step back), lift, step in, lower, release
    # the basket's lowest corner (it may pitch far-end-down in the jaws) must clear the top
    low = b[2] - (2 * BASKET_IN[0] + 0.016) * jnp.maximum(-rb[2, 0], 0.0)
    up = low > top - 0.03  # at the top's height (the basket starts below it, already inside its x range)
    # far wall not yet clear of the table top, basket still at the shelf (once lifted off it, it never counts
    # as under again: swinging in the jaws, its centre moved back under and the hands were lowered again)
    # ... or its far wall's top edge still below the top and the wall clearly under it: a basket tipped
    # near-end-up by the reaching hands (its far end against the rail) was grasped 5-9 cm off the shelf,
    # counted as out, and lifted into the underside of the top, which wrenched it out of the jaws
    far_x = b[0] + BASKET_IN[0] + 0.008
    far_top = b + rb @ jnp.array([BASKET_IN[0] + 0.008, 0.0, 2 * BASKET_IN[2]])
    under = (far_x > front - CLEAR) & ((b[2] < SHELF_H + 0.03)
                                       | ((jnp.maximum(far_x, far_top[0]) > front + 0.01) & (far_top[2] < top - 0.01)))
    lifted = low > top + LIFT - 0.02
    over = (b[0] > front + OVER) & up
    z_shelf = SHELF_H + 0.005 + gz  # the grips' height with the basket sliding on the shelf
    z_lift = top + LIFT + gz
    z_down = top + 0.01 + gz
    zt = jnp.where(under, z_shelf, jnp.where(over, z_down, z_lift))
    # the hands' target rises at most 5 cm above their measured height (arm and pelvis together lifted at ~1 m/s)
    # and, lifting, they rise until the basket's lowest corner clears the top (it hangs lower than the
    # grips' nominal offset: the grips slide 2-3 cm down the pads and the basket pitches 5-20 deg)
    hz = (sl[2] + sr[2]) / 2
    z_up = jnp.minimum(hz + jnp.clip(top + LIFT + 0.01 - low, -0.05, 0.05), 0.9)
    zt = jnp.where(under | over, zt, z_up)
    vx2 = jnp.where(under, -0.15, jnp.where(lifted & ~over, 0.12, 0.0))
    hh = wb.height_for(jnp.where(under, z_shelf, z_lift))
    # each hand's target is its grip, led back while pulling and forward while stepping in (fixed targets
    # ahead of the pelvis jumped by the base's position error at the grasp and yanked a grip out of a hand)
    lead = jnp.where(under, -0.03, jnp.where(vx2 > 0, 0.03, 0.0)) * wb.world_from_heading(obs, jnp.array([1.0, 0.0, 0.0]))
    hold_l = (grips[0] + lead).at[2].set(zt)
    hold_r = (grips[1] + lead).at[2].set(zt)
    # keep the basket level: its pitch torque still creeps it round in the jaws (far end down, a few deg/s),
    # so the hands' pointing is turned up by its measured pitch
    pitch = jnp.clip(jnp.arcsin(jnp.clip(-rb[2, 0], -1.0, 1.0)), -0.3, 0.6)  # > 0: far end down
    pitch = PITCH_GAIN * pitch
    a = jnp.arctan2(-pt[2], pt[0]) - jnp.where(under, 0.0, pitch)
    pt2 = jnp.stack([jnp.cos(a), jnp.float32(0.0), -jnp.sin(a)])
    ql2 = wb.reach(obs, "left", hold_l, hh, w_meas, pt2, fy)
    qr2 = wb.reach(obs, "right", hold_r, hh, w_meas, pt2, fy)
    release = over & (low < top + 0.03)
    # the waist keeps the grasp's pitch until the basket is out (straightening it at once jerked both hands
    # off the grips: IK follows the measured waist, which lags)
    carry = wb.Plan(vx=vx2, vy=jnp.float32(0.0), wz=jnp.float32(0.0), height=hh,
                    waist=jnp.where(under, waist, jnp.zeros(3)), arm_l=ql2,
                    arm_r=qr2, grip=jnp.where(release, 1.0, 0.0) * jnp.ones(2))
    return wb.select(held, carry, grab), held & ~under


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    return _plan(obs)[0]


def policy(params, obs, rng, horizon: int = common.HORIZON):
    """(params, obs, rng) -> (16, 66) motion tokens + grippers; the pelvis rises at ``LIFT_RATE`` while
    the basket is lifted."""
    del rng
    p, lifting = _plan(obs)
    return wb.chunk(params, obs, p, horizon, height_rate=jnp.where(lifting, LIFT_RATE, wb.HEIGHT_RATE))


hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
