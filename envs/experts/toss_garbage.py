"""Scripted Toss Garbage expert: step to the stool, squat and pick the garbage with the right gripper,
turn / walk to the trash can and drop it in from above the rim.

Memoryless closed loop on the privileged garbage / can positions and the measured right grasp site and
gripper opening; every reference frame goes through the tokenizer encoder (envs/experts/wholebody.py).
"""

from __future__ import annotations

from envs import controller as ctl
from envs.experts import wholebody as wb

SIDE = "right"
HAND = (0.40, -0.15)  # object in the heading frame when grasping / dropping with the right hand


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    g, can = pr["garbage_pos"], pr["can_pos"]
    held = wb.holding(obs, SIDE, g)
    # the pelvis stays up until the hand hovers above the garbage: squatting first dropped the hand to the
    # garbage's height behind it, and it pushed the garbage off the stool on the way in
    pick, _ = wb.grasp(obs, SIDE, g, wb.spot_for(g[:2], 0.0, HAND), 0.0, obj_yaw=ctl.yaw_of(pr["garbage_quat"]),
                       hold_height=True, hold_above=0.09, hover=0.12,
                       boost=0.3)  # half the default push on the hand's error: less swing into the garbage
    yaw_c = wb.facing(obs, can[:2], 0.35)
    drop = can.at[2].set(pr["can_rim"] + 0.16)
    place = wb.carry(obs, SIDE, drop, wb.spot_for(can[:2], yaw_c, HAND), yaw_c, release_xy=0.07, release_z=0.1)
    return wb.select(held, place, pick)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
