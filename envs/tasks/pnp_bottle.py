"""PnP Bottle: "Pick the bottle and place it in the basket."

Scene: a table (top at 0.72 m, front edge 0.23 m ahead of the robot), a 0.15 kg bottle (capsule r 0.028,
total height 0.176 m; MJX-JAX has no cylinder-box contact) standing on it in front of the right hand,
and an open basket (mocap, 0.17 x 0.17 x 0.07 m inside) on the table to the right of it.
Reset randomises the bottle position and the basket position on the table.
Success: the bottle's centre lies inside the basket's inner footprint, below the rim + 4 cm, and the
right gripper is open (the bottle was released, not held over the basket).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import g1
from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

TABLE_H = 0.72
BOTTLE_R = 0.028
BOTTLE_HALF = 0.06  # capsule half-length (cylinder part)
BASKET_HALF = (0.085, 0.085, 0.035)  # inner half extents


@register_task
class PnPBottle(Task):
    name = "pnp_bottle"
    prompt = "Pick the bottle and place it in the basket."
    episode_seconds = 6.0

    bottle_x = (0.29, 0.33)
    bottle_y = (-0.13, -0.07)
    basket_x = (0.30, 0.34)
    basket_y = (-0.33, -0.29)

    def build_scene(self, spec) -> None:
        props.table(spec, "table", pos=(0.45, -0.12), half_xy=(0.22, 0.36), height=TABLE_H)
        basket = spec.worldbody.add_body(name="basket", pos=[0.32, -0.31, TABLE_H], mocap=True)
        props.open_bin(basket, "basket", BASKET_HALF, wall=0.008, rgba=(0.3, 0.45, 0.8, 1.0))
        props.free_object(spec, "bottle", props.CAPSULE, (BOTTLE_R, BOTTLE_HALF),
                          (0.31, -0.1, TABLE_H + BOTTLE_HALF + BOTTLE_R), (0.2, 0.7, 0.3, 1.0), mass=0.15,
                          friction=(1.5, 0.02, 0.002))
        # collision classes (envs/g1.py): the table top is a surface, its legs are decoration, the basket
        # a container, the bottle an object; keeps box-box pairs that never touch out of MJX's broadphase
        for g in spec.geoms:
            if g.name == "table_top":
                g.contype, g.conaffinity = g1.SURFACE_CONTYPE, g1.SURFACE_CONAFFINITY
            elif g.name.startswith("table_leg"):
                g.contype = g.conaffinity = 0
            elif g.name.startswith("basket_"):
                g.contype, g.conaffinity = g1.CONTAINER_CONTYPE, g1.CONTAINER_CONAFFINITY
            elif g.name == "bottle":
                g.contype, g.conaffinity = g1.OBJECT_CONTYPE, g1.OBJECT_CONAFFINITY

    def setup(self, model) -> None:
        self.bottle_body = body_id(model, "bottle")
        self.bottle_qpos = free_qpos_adr(model, "bottle")
        self.basket_mocap = mocap_id(model, "basket")
        import mujoco

        self.right_finger_qpos = [int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)])
                                  for n in ("right_finger_a_joint", "right_finger_b_joint")]

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 4)
        u = lambda key, lo_hi: jax.random.uniform(key, (), minval=lo_hi[0], maxval=lo_hi[1])  # noqa: E731
        bx, by = u(k[0], self.bottle_x), u(k[1], self.bottle_y)
        a = self.bottle_qpos
        qpos = qpos.at[a:a + 7].set(jnp.array([bx, by, TABLE_H + BOTTLE_HALF + BOTTLE_R + 0.002, 1.0, 0, 0, 0]))
        mocap_pos = mocap_pos.at[self.basket_mocap].set(jnp.array([u(k[2], self.basket_x), u(k[3], self.basket_y),
                                                                   TABLE_H]))
        return qpos, mocap_pos, mocap_quat, {}

    def success(self, sim, data, info):
        b = jnp.asarray(data.xpos[self.bottle_body])
        c = jnp.asarray(data.mocap_pos[self.basket_mocap])
        inside = (jnp.abs(b[0] - c[0]) < BASKET_HALF[0]) & (jnp.abs(b[1] - c[1]) < BASKET_HALF[1])
        low = b[2] < c[2] + 2 * BASKET_HALF[2] + 0.04
        fq = jnp.asarray(data.qpos)[jnp.asarray(self.right_finger_qpos)]
        released = jnp.sum(fq) > 0.045  # fingers opened beyond the bottle's diameter
        return inside & low & released

    def privileged(self, sim, data, info) -> dict:
        return {
            "bottle_pos": jnp.asarray(data.xpos[self.bottle_body]),
            "basket_pos": jnp.asarray(data.mocap_pos[self.basket_mocap]),
        }
