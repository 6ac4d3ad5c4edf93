"""Scripted Do Laundry expert: turn right to the laundry stool, squat and pick the clothes with the right
gripper, face the washing machine, squat to the drum opening, reach in and let go.

Memoryless: the phase is read from the world state (clothes held or not). The left arm stays tucked.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from envs.experts import wholebody as wb

SIDE = "right"
HAND = (0.40, -0.15)
REACH_IN = 0.09  # how far past the front panel the clothes are released
# the free (left) arm tucked against the side, elbow up: hanging at rest it catches the open door (which
# swings out toward the robot on the left) while the robot squats and turns, and the push twists the torso
TUCK_L = (0.5, 0.1, 0.0, 1.3, 0.0, 0.0, 0.0)


def plan(obs) -> wb.Plan:
    """The whole-body targets of one query (a pure function of the observation)."""
    pr = obs["privileged"]
    cloth, opening = pr["cloth_pos"], pr["opening"]
    held = wb.holding(obs, SIDE, cloth)
    yaw_p = wb.facing(obs, cloth[:2], 0.35)
    # half the default push on the hand's remaining error (at 0.6 the open hand swung across the 6 cm item,
    # a finger landed on it and knocked it off the stool; N=40: 29 -> 34 of 40)
    pick, _ = wb.grasp(obs, SIDE, cloth, wb.spot_for(cloth[:2], yaw_p, HAND), yaw_p, hold_height=True, boost=0.3)
    drop = opening + jnp.array([REACH_IN, 0.0, 0.03])
    place = wb.carry(obs, SIDE, drop, wb.spot_for(drop[:2], 0.0, (HAND[0] + 0.02, HAND[1])), 0.0,
                     point=wb.FWD, release_xy=0.05, release_z=0.04, carry_xy=(0.28, -0.18))
    tuck = jnp.asarray(TUCK_L, jnp.float32)
    return dataclasses.replace(wb.select(held, place, pick), arm_l=tuck)


policy = wb.token_policy(plan)  # (params, obs, rng) -> (16, 66) motion tokens + grippers
hierarchical_policy = wb.hierarchical_policy(plan)  # -> (16, 25) upper joints + base command + grippers
