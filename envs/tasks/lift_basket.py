"""Lift Basket: "Take out the clothes basket under the table and place it on the table."

Scene (robot at the origin facing +x): a table (mocap) ahead with a low shelf board under its top; a
light clothes basket (an open bin with two short grips on its near wall, 0.2 kg, a cloth inside)
stands on that shelf, under the table top. The robot squats to grasp both grips, steps back pulling the basket
out, stands up lifting it above the table top, steps in and sets it down on the table.

Reset randomises the table position and the basket's place on the shelf.
Success: the basket rests on the table top (its centre inside the top's footprint, its floor at or above
the top surface).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

TABLE_HALF = (0.24, 0.3)
TABLE_H = 0.66
SHELF_H = 0.42
BASKET_IN = (0.09, 0.11, 0.05)
GRIP_LEN = 0.045
GRIP_Y = 0.06


@register_task
class LiftBasket(Task):
    name = "lift_basket"
    prompt = "Take out the clothes basket under the table and place it on the table."
    episode_seconds = 14.0

    table_x = (0.58, 0.64)
    table_y = (-0.06, 0.0)
    basket_dx = (-0.14, -0.12)  # basket centre relative to the table centre (towards the robot)
    basket_dy = (-0.04, 0.02)

    def build_scene(self, spec) -> None:
        t = props.table(spec, "table", (0.6, -0.03), TABLE_HALF, TABLE_H)
        props.box(t, "table_shelf", (TABLE_HALF[0] - 0.03, TABLE_HALF[1] - 0.03, 0.01), (0, 0, SHELF_H - 0.01),
                  props.WOOD)
        b = spec.worldbody.add_body(name="basket", pos=[0.52, -0.03, SHELF_H + 0.002])
        b.add_freejoint(name="basket_free")
        hx, hy, hz = BASKET_IN
        rgba = (0.85, 0.7, 0.35, 1.0)
        props.open_bin(b, "basket", (hx, hy, hz), wall=0.008, rgba=rgba, mass=0.15)
        for s in (1, -1):  # two short grips on the near wall, one per hand
            props.box(b, f"basket_grip{'lr'[s < 0]}", (GRIP_LEN / 2, 0.012, 0.012),
                      (-hx - 0.008 - GRIP_LEN / 2, s * GRIP_Y, 2 * hz - 0.012), props.DARK, mass=0.015)
        props.box(b, "basket_cloth", (hx - 0.02, hy - 0.02, 0.015), (0, 0, 0.025), (0.8, 0.3, 0.5, 1.0),
                  collide=False, mass=0.02)

    def setup(self, model) -> None:
        self.table_mocap = mocap_id(model, "table")
        self.basket_body = body_id(model, "basket")
        self.basket_qpos = free_qpos_adr(model, "basket")

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 4)
        tx, ty = props.uniform(k[0], self.table_x), props.uniform(k[1], self.table_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.table_mocap, tx, ty)
        qpos = props.place_free(qpos, self.basket_qpos, tx + props.uniform(k[2], self.basket_dx),
                                ty + props.uniform(k[3], self.basket_dy), SHELF_H + 0.002)
        return qpos, mocap_pos, mocap_quat, {}

    def _on_table(self, data):
        p = jnp.asarray(data.xpos[self.basket_body]) - jnp.asarray(data.mocap_pos[self.table_mocap])
        return props.inside(p, (TABLE_HALF[0] - 0.02, TABLE_HALF[1] - 0.02), (TABLE_H - 0.01, TABLE_H + 0.06))

    def success(self, sim, data, info):
        return self._on_table(data)

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): basket standing on the table top. Returns qpos."""
        t = mocap_pos[self.table_mocap]
        return props.place_free(qpos, self.basket_qpos, t[0], t[1], TABLE_H + 0.002)

    def privileged(self, sim, data, info) -> dict:
        hx, hz = BASKET_IN[0], BASKET_IN[2]
        return {
            **props.robot_sites(sim, data),
            "basket_pos": jnp.asarray(data.xpos[self.basket_body]),
            "basket_quat": jnp.asarray(data.xquat[self.basket_body]),
            # grip centres (left, right) in the basket frame (x towards the robot at reset)
            "grip_offset": jnp.array([[-hx - 0.008 - GRIP_LEN / 2, GRIP_Y, 2 * hz - 0.012],
                                      [-hx - 0.008 - GRIP_LEN / 2, -GRIP_Y, 2 * hz - 0.012]], jnp.float32),
            "table_pos": jnp.asarray(data.mocap_pos[self.table_mocap]),
            "table_height": jnp.float32(TABLE_H),
            "on_table": self._on_table(data),
        }
