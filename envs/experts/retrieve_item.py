"""Scripted Retrieve Item expert: squat and pick the bag out of the open drawer with the right gripper,
turn left to the side table and set it down, then face the cabinet and push the drawer shut.

Memoryless: the phase is read from the world state (bag held / bag on the table / drawer opening).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.experts import wholebody as wb
from envs.tasks.retrieve_item import BAG_HALF, CAB_H, DRAWER_IN, DRAWER_Z

SIDE = "right"
HAND = (0.44, -0.15)
HAND_PLACE = (0.38, -0.15)
STAND_BACK = 0.69  # pelvis x behind the cabinet origin while picking (bag ~0.44 m ahead, open drawer's front 0.22)
WAIST_PITCH = 0.3
FRONT_CLEAR = 0.09  # hand height above the bag before squatting (clears the drawer front's top edge)
PUSH_REACH = 0.40  # heading-frame x of the drawer front from the pelvis while pushing
PUSH_DZ = 0.06  # push height above the drawer floor (the front spans -0.03..0.1)
# grasp-site heights above the cabinet's top while lifting out of the drawer / walking to the table: the
# bag hangs 3-6 cm below the site (it slides down the jaws), and carried at the table's height + 0.11
# (0.05 under the cabinet's top) it hit the cabinet's top edge / left side while the robot turned to the
# table and was knocked out of the jaws. (Lower than the table top + 0.1 it hit the table's edge.)
LIFT_ABOVE = 0.06
# (0.12, was 0.09: stopping at the table the torso pitched ~0.13 rad forward and the hand dipped ~9 cm; the
# bag's bottom then came down below the table top in front of its edge and caught there)
CARRY_ABOVE = 0.12
# turn to the table at up to 1 rad/s (the default 0.7): the bag, pinched near its top, slides down the jaws
# with time and is swung out of them while turning; N=100 seed 1000: wmax 0.4 -> 52, 0.7 -> 63, 1.0 -> 80,
# 1.3 -> 80 (1.0 is nearer the tokenizer corpus's 0.8 rad/s)
CARRY_WMAX = 1.0
# half the default proportional push on the hand's remaining error near the bag: at 0.6 the open hand
# swung 3-5 cm across the bag along the finger axis (jaws 9 cm, bag 6 cm), a finger landed on it and
# pushed it toward the drawer's back wall, attempt after attempt (N=40: 0.6 -> 26, 0.3 -> 31, 0 -> 28)
GRASP_BOOST = 0.3
# the jaws close when the grasp site is within 2.4 cm of the bag's centre (the default 2.8): closing
# earlier pinched the bag nearer its top. N=100 seed 1000 / 2000: 0.028 -> 80 / 76, 0.025 -> 82 / 79,
# 0.024 -> 83 / 79, 0.022 -> 81 / 79, 0.018 -> 72. (Aiming 4 mm below the centre with 0.022: 64;
# descend_step 0.02: 68; align_tol 0.03: 73; rise_first: 26; close_z 0.015: 80, unchanged)
CLOSE_AT = 0.024
RETREAT = 0.12  # after the release the open hand rises this far above the bag before the arm swings away
# the carried bag stays in front of the cabinet's top edge (front face at cab x - 0.18, bag half depth 0.035):
# the hand target is kept at x <= cab x - CLEAR_DX while the bag rises out of the drawer (once the site is
# above RISE_Z) and while the carry pose lies beside the cabinet (y <= cab y + CLEAR_DY). Traced at N=100
# seed 1000, all 8 bags that slipped out of the jaws (6 to the floor, 2 back into the drawer) had struck
# ``cab_top`` first: lifted straight up from the back of the drawer, or swung over its front edge at the
# sagging carry pose (site 7-10 cm under its 0.90 m target) while turning to the table. N=100 seed 1000 /
# 2000: 85 / - -> 89 / 89 (CLEAR_DX 0.29: 88 on seed 1000)
CLEAR_DX = 0.26
CLEAR_DY = 0.30
RISE_Z = 0.66  # site height above which the bag (top ~5 cm above the site) is clear of the drawer's walls
# lining up for the push: the hand sags 3-8 cm under its target while the squatting robot steps, and at
# +-4 cm the lined-up test flickered, the hand pulled back to 8 cm behind the front each time it failed, and
# lining up took 90-160 steps (of 700); the base steps in until within 1.5 cm (was 3: the arm stalled at its
# reach against the drawer's friction). N=100 seed 1000 (before CLEAR): 83 -> 85, mean steps to success
# 532 -> 497; with CLEAR, seed 1000 / 2000: 87 / 89 without, 89 / 89 with.
PUSH_TOL_Y = 0.06
PUSH_TOL_Z = 0.05
STEP_TOL = 0.015
# ... and a hand that is not lined up but below the front's top edge holds 3 cm behind the front instead of
# pulling back to 8 cm behind it (it is in front of the face already; the pull-back is for a hand above the
# front, which must come down in front of it). N=100 seed 1000 / 2000: 89 / 89 -> 90 / 90, mean steps to
# success 505 / 517 -> 488 / 495
PUSH_HOLD_BACK = 0.03
# pushing (lined up, the hand within 3.5 cm of the front's face), the base steps toward a spot 8 cm past its
# stance spot at up to 0.25 m/s (was 0.15): steered to the stance spot itself, the base lagged ~5 cm behind
# the moving front and the proportional command (2.5 x error) walked it in at ~0.12 m/s, so the 22-25 cm
# push took ~1.5 s; stepping in to line up is also allowed 0.25 m/s. N=100 seed 1000 / 2000: 90 / 90 ->
# 92 / 91, mean steps from the first drawer motion to shut 76 -> 56 (the lead alone, line-up steps at 0.15:
# 91 / 91; lead 0.04 at 0.2 m/s: 90 / 90)
PUSH_LEAD = 0.08
PUSH_VMAX = 0.25


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    bag, table, cab = pr["bag_pos"], pr["table_pos"], pr["cabinet_pos"]
    held = wb.holding(obs, SIDE, bag)

    # stand well clear of the open drawer's front (the forearms must pass over it); the spot is fixed to
    # the cabinet: taken from the bag / drawer (which slide when bumped) the robot walked in after a
    # bumped drawer and shut it with the bag inside
    front_now = pr["drawer_pos"][0] - DRAWER_IN[0] - 0.034
    spot = jnp.stack([jnp.minimum(cab[0] - STAND_BACK, bag[0] - HAND[0]), bag[1] - HAND[1]])
    # the pelvis stays up until the hand is above the drawer's front (hanging low, the squatting robot's
    # hand pushed the front and shut the drawer)
    pick, _ = wb.grasp(obs, SIDE, bag, spot, 0.0, walk_tol=0.06, hold_height=True, hold_above=FRONT_CLEAR,
                       hover=0.12, waist_pitch=WAIST_PITCH, close_z=0.025, close_at=CLOSE_AT,
                       boost=GRASP_BOOST)
    # ... and the hand first rises straight up behind the front: swinging forward from the hanging pose it
    # pressed on the front's top edge and pushed the drawer in
    site = pr[f"grasp_{SIDE}"]
    front_top = DRAWER_Z + 2 * DRAWER_IN[2] + 0.01
    below = (site[2] < front_top + 0.04) & (site[0] < front_now + 0.01)
    wp = jnp.stack([jnp.minimum(site[0], front_now - 0.06), bag[1], front_top + 0.1])
    q_up = wb.reach(obs, SIDE, wp, pick.height, pick.waist, wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    pick = wb.select(below & (pick.vx == 0) & (pick.vy == 0) & (pick.wz == 0), wb.with_arm(pick, SIDE, q_up, 1.0),
                     pick)

    # near the table's edge, dropped from a few cm: reaching further / lower, the extended arm sagged below
    # the top and the bag was pushed off the table's edge
    place_pt = jnp.stack([table[0] - 0.06, table[1] - 0.11, pr["table_height"] + BAG_HALF[2] + 0.05])
    yaw_t = wb.facing(obs, place_pt[:2], 0.35)
    # arrived, the hand first moves over the drop point at the carry height, <= 5 cm a query (swinging across
    # and down at once in joint space, the hanging bag caught the table's near edge and was pulled out)
    place = wb.carry(obs, SIDE, place_pt, wb.spot_for(place_pt[:2], yaw_t, HAND_PLACE), yaw_t,
                     keep_clear=(cab[0] - CLEAR_DX, cab[1] + CLEAR_DY, RISE_Z), release_z=0.04,
                     lift_to=CAB_H + LIFT_ABOVE, carry_z=CAB_H + CARRY_ABOVE, over_first=True,
                     over_step=0.05, wmax=CARRY_WMAX)

    # push the drawer front (right of the handle) in until it is shut: the hand stays just past the
    # front's current face and the base follows the front in (an arm-only push from a fixed spot ran out of
    # reach at ~15 cm; aimed at the far closed position, the hand rode over the front into the drawer)
    push_y = cab[1] - 0.1
    push_z = DRAWER_Z + PUSH_DZ
    site = pr[f"grasp_{SIDE}"]
    lined_up = (jnp.abs(site[1] - push_y) < PUSH_TOL_Y) & (jnp.abs(site[2] - push_z) < PUSH_TOL_Z)
    behind = site[0] < front_now - 0.02
    pull = jnp.where(site[2] < front_top - 0.01, PUSH_HOLD_BACK, 0.08)
    tgt = jnp.where(lined_up & behind, jnp.stack([front_now + 0.03, push_y, push_z]),
                    jnp.stack([jnp.minimum(site[0], front_now - pull), push_y, push_z]))
    tgt = jnp.where(lined_up & ~behind, jnp.stack([front_now + 0.03, push_y, push_z]), tgt)
    spot = jnp.stack([front_now - PUSH_REACH, push_y + 0.15])
    # (walking there at 0.15 m/s: at 0.25, 87 / 87)
    wvx, wvy, wwz, e_pos, e_yaw = wb.base_to(obs, spot, 0.0, vmax=0.15)
    vx, vy, wz, _, _ = wb.base_to(obs, spot, 0.0, vmax=PUSH_VMAX)
    walking = (e_pos > 0.15) | (e_yaw > 0.15)
    h = wb.height_for(push_z)
    waist = jnp.array([0.0, 0.0, 0.2])
    q = wb.reach(obs, SIDE, tgt, h, waist, wb.heading_dir(obs, *wb.FWD), jnp.asarray(wb.FINGERS_Y))
    step_in = lined_up & (e_pos > STEP_TOL)
    pushing = lined_up & (site[0] > front_now - 0.035)
    lvx, lvy, _, _, _ = wb.base_to(obs, spot + jnp.array([PUSH_LEAD, 0.0]), 0.0, vmax=PUSH_VMAX)
    vx = jnp.where(pushing, lvx, vx)
    vy = jnp.where(pushing, lvy, vy)
    push = wb.Plan(vx=jnp.where(step_in, vx, 0.0), vy=jnp.where(step_in, vy, 0.0), wz=wz, height=h, waist=waist,
                   arm_l=wb.rest_arm("left"), arm_r=q, grip=jnp.array([1.0, 0.0]))
    push = wb.select(walking, wb.standing(wvx, wvy, wwz), push)

    # just released on the table: the open hand first rises straight up (swinging down to the rest pose,
    # the fingers dragged the bag off the table's edge)
    near_bag = (jnp.linalg.norm(site[:2] - bag[:2]) < 0.12) & (site[2] < bag[2] + RETREAT)
    q_ret = wb.reach(obs, SIDE, bag.at[2].add(RETREAT + 0.03), wb.height_for(bag[2]), jnp.zeros(3),
                     wb.heading_dir(obs, *wb.FWD_DOWN), jnp.asarray(wb.FINGERS_Y))
    push = wb.select(near_bag, wb.with_arm(wb.standing(0.0, 0.0, 0.0, wb.height_for(bag[2])), SIDE, q_ret, 1.0), push)

    plan = wb.select(pr["bag_on_table"] & ~held, push, wb.select(held, place, pick))
    return plan


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
