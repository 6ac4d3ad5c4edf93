"""A task-specific variant of ``wholebody.carry`` for the Retrieve Item expert: the carried bag is kept in
front of the cabinet's top edge (world x below ``clear_x``) while it is lifted out of the drawer and while
the robot turns to the side table past the cabinet (traced, N = 100 seed 1000: every bag that slipped out of
the jaws, 8 of 17 failures, had first struck the cabinet's top, ``cab_top``, while lifted straight up or
swung over it at the carry pose)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from envs.experts import wholebody as wb


def carry_clear(obs, side: str, p_drop, spot_xy, spot_yaw, *, clear_x, clear_y, rise_z, point=wb.FWD_DOWN,
                release_xy=0.05, release_z=0.04, carry_xy=(0.32, -0.2), walk_tol=0.06, lift_to=None,
                carry_z=None, over_first=False, over_step=None, vmax=0.3, wmax=0.7):
    """``wholebody.carry`` (same arguments) with two targets kept at world x <= ``clear_x``: the lift (once the
    grasp site is above ``rise_z``, i.e. the bag is out of the drawer, it rises and pulls back at once) and the
    carry pose while it lies at world y <= ``clear_y`` (beside the cabinet)."""
    vx, vy, wz, e_pos, e_yaw = wb.base_to(obs, spot_xy, spot_yaw, vmax=vmax, wmax=wmax)
    arrived = (e_pos < walk_tol) & (e_yaw < 0.2)
    site = obs["privileged"][f"grasp_{side}"]
    cxy = carry_xy if side == "right" else (carry_xy[0], -carry_xy[1])
    z_carry = p_drop[2] if carry_z is None else carry_z
    hold = wb.point_in_heading(obs, cxy, z_carry)
    hold = hold.at[0].set(jnp.where(hold[1] < clear_y, jnp.minimum(hold[0], clear_x), hold[0]))
    drop = p_drop
    if over_first:
        over = p_drop.at[2].set(jnp.maximum(p_drop[2], z_carry))
        if over_step is not None:
            d = over[:2] - site[:2]
            over = over.at[:2].set(site[:2] + d * jnp.minimum(1.0, over_step / jnp.maximum(jnp.linalg.norm(d), 1e-6)))
        drop = jnp.where(jnp.linalg.norm(site[:2] - p_drop[:2]) > release_xy, over, p_drop)
    tgt = jnp.where(arrived, drop, hold)
    lifting = jnp.zeros((), bool) if lift_to is None else ~arrived & (site[2] < lift_to - 0.02)
    if lift_to is not None:
        up = site.at[2].set(lift_to + 0.03)
        up = up.at[0].set(jnp.where(site[2] > rise_z, jnp.minimum(site[0], clear_x), site[0]))
        tgt = jnp.where(lifting, up, tgt)
        vx, vy, wz = (jnp.where(lifting, 0.0, v) for v in (vx, vy, wz))
        arrived = arrived & ~lifting
    h = wb.height_for(tgt[2])
    w = jnp.zeros(3)
    pt = wb.heading_dir(obs, *point)
    q = wb.reach(obs, side, tgt, h, w, pt, jnp.asarray(wb.FINGERS_Y))
    release = (arrived & (jnp.linalg.norm(site[:2] - p_drop[:2]) < release_xy)
               & (jnp.abs(site[2] - p_drop[2]) < release_z))
    base = wb.standing(jnp.where(arrived, 0.0, vx), jnp.where(arrived, 0.0, vy), jnp.where(arrived, 0.0, wz), h)
    return wb.with_arm(dataclasses.replace(base, waist=w), side, q, jnp.where(release, 1.0, 0.0))
