"""Scripted Do Laundry expert: turn right to the laundry stool, squat and pick the clothes with the right
gripper, face the washing machine, squat to the drum opening, reach in and let go.

Memoryless: the phase is read from the world state (clothes held or not). The left arm stays tucked.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs import controller as ctl
from envs import g1
from envs.experts import wholebody as wb

SIDE = "right"
HAND = (0.40, -0.15)
# the opening in the heading frame at the drop: the pelvis only 10 cm to the opening's left (was 15): further
# left, the robot's left side walked into the open door (which swings out toward it), the door hit its limit
# and the jolt shook the clothes out of the jaws (3 of 6 failures of a traced batch of 40, all with the
# machine at its nearest)
DROP_HAND = (0.42, -0.10)
STEP = 0.06  # m: how far ahead of the hand its target runs when it moves in to the drop point
REACH_IN = 0.09  # how far past the front panel the clothes are released
# walking with the clothes, the pelvis stays at CARRY_H (squatted to the drop height, ~0.51 m, from the
# stool on) and the hand CARRY_UP above the drop height; the robot squats only at the machine
CARRY_H = 0.62
CARRY_UP = 0.04
# the walking hand's place in the heading frame: 20 cm ahead of the pelvis (at 28 cm the clothes, walked
# diagonally toward the machine, hit its front-right corner and were knocked out of the jaws)
CARRY_XY = (0.20, -0.18)
# the free (left) arm tucked against the side, elbow up: hanging at rest it catches the open door (which
# swings out toward the robot on the left) while the robot squats and turns, and the push twists the torso
TUCK_L = (0.5, 0.1, 0.0, 1.3, 0.0, 0.0, 0.0)
# the jaws squared to the clothes' short (6 cm) side: the approach and the finger axis turned about z by the
# item's yaw relative to the heading (folded to the box's 2-fold symmetry; ``grasp`` folds to [-pi/4, pi/4],
# hence the clip). Facing the stool the item lies 0.2-0.8 rad off the heading; with the jaws (9 cm open) along
# the heading's y its diagonal footprint was 8.4-10 cm wide across them and a finger landed on it and pushed it
# across / off the stool (12 of 13 failures at seed 2000). Squared, 12 of 13 were grasped, but (N=100: 87 / 86)
SQUARE_CLIP = 0.75
# ... the item's 9 cm axis then lies along the hand and juts out ahead of the fingers: lifted off the stool
# (right of the machine, level with its front) and carried toward the opening at once, it struck the
# machine's front-right corner and was knocked out of the jaws (9 of 12 carry losses). The base now waits
# while the hand, more than BACK_Y right of the opening, is less than BACK behind the machine's front. Waiting
# longer was worse (the pinched item slipped out; N=100 seeds 2000 / 1000: BACK 0.02 96/95, 0.04 95/97,
# 0.06 95/96, 0.10 90/91, 0.12 88/81)
BACK = 0.04
BACK_Y = 0.15


def _carry(obs, p_drop, spot_xy, point, height, carry_z, release_xy=0.05, release_z=0.04, carry_xy=CARRY_XY):
    """``wholebody.carry`` (right hand, no lift) with IK on the *measured* waist (as lift_basket's grasp; the
    planned waist is zero, the squatting torso is not) and a staged move in to the drop point (below)."""
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, spot_xy, 0.0)
    arrived = (e_pos < 0.06) & (e_yaw < 0.2)
    site = obs["privileged"][f"grasp_{SIDE}"]
    hold = wb.point_in_heading(obs, carry_xy, carry_z)
    # at the machine: squat first with the hand kept at its carry place (and height), then move it in a
    # straight line toward the drop point, at most STEP ahead of where it is, at the drop height (sent
    # straight to the drop point while squatting, the arm's joint-space path swung the hand 15-25 cm down, and
    # the clothes hit the front panel under the opening)
    squatted = wb.current(obs)[1] < height + 0.03
    d = p_drop - site
    carrot = site + d * jnp.minimum(1.0, STEP / jnp.maximum(jnp.linalg.norm(d), 1e-6))
    carrot = carrot.at[2].set(p_drop[2])
    tgt = jnp.where(arrived & squatted, carrot, hold)
    w_meas = wb.current(obs)[0][g1.WAIST]
    q = wb.reach(obs, SIDE, tgt, height, w_meas, wb.heading_dir(obs, *point), jnp.asarray(wb.FINGERS_Y))
    release = (arrived & (jnp.linalg.norm(site[:2] - p_drop[:2]) < release_xy)
               & (jnp.abs(site[2] - p_drop[2]) < release_z))
    front = p_drop[0] - REACH_IN
    stop = arrived | ((site[0] > front - BACK) & (site[1] < p_drop[1] - BACK_Y))
    base = wb.standing(jnp.where(stop, 0.0, vx), jnp.where(stop, 0.0, vy), jnp.where(stop, 0.0, wz), height)
    return wb.with_arm(base, SIDE, q, jnp.where(release, 1.0, 0.0))


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    cloth, opening = pr["cloth_pos"], pr["opening"]
    held = wb.holding(obs, SIDE, cloth)
    yaw_p = wb.facing(obs, cloth[:2], 0.35)
    # the jaws squared to the item's short side (SQUARE_CLIP): its yaw relative to the heading, folded to [-pi/2, pi/2)
    yaw = wb.yaw_now(obs)
    rel = jnp.mod(ctl.yaw_of(pr["cloth_quat"]) - yaw + np.pi / 2, np.pi) - np.pi / 2
    square = yaw + jnp.clip(rel, -SQUARE_CLIP, SQUARE_CLIP)
    # half the default push on the hand's remaining error (at 0.6 the open hand swung across the 6 cm item,
    # a finger landed on it and knocked it off the stool; N=40: 29 -> 34 of 40)
    pick, _ = wb.grasp(obs, SIDE, cloth, wb.spot_for(cloth[:2], yaw_p, HAND), yaw_p, hold_height=True, boost=0.3,
                       obj_yaw=square)
    drop = opening + jnp.array([REACH_IN, 0.0, 0.03])
    spot = wb.spot_for(drop[:2], 0.0, DROP_HAND)
    # squat to the opening only once there; walking, the pelvis stays at CARRY_H
    _, _, _, e_pos, e_yaw = wb.base_to(obs, spot, 0.0)
    there = (e_pos < 0.08) & (e_yaw < 0.25)
    # the wrist keeps the grasp's pointing while walking (turning it up at once from FWD_DOWN to FWD turned
    # the pinched clothes in the jaws) and points in only at the machine
    point = jnp.where(there, jnp.asarray(wb.FWD), jnp.asarray(wb.FWD_DOWN))
    place = _carry(obs, drop, spot, point, jnp.where(there, wb.height_for(drop[2]), CARRY_H), drop[2] + CARRY_UP)
    tuck = jnp.asarray(TUCK_L, jnp.float32)
    return dataclasses.replace(wb.select(held, place, pick), arm_l=tuck)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
