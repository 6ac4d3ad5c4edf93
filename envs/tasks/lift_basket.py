"""Lift Basket: "Take out the clothes basket under the table and place it on the table."

Scene (robot at the origin facing +x): a table (mocap) ahead with a low shelf board under its top; a
light clothes basket (an open bin with two grips on its near wall, 0.15 kg, a cloth inside)
stands on that shelf, under the table top. The robot squats to grasp both grips, steps back pulling the basket
out, stands up lifting it above the table top, steps in and sets it down on the table.

Reset randomises the table position and the basket's place on the shelf.
Success: the basket rests on the table top (its centre inside the top's footprint, its floor within 1.5 cm
of the top surface).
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
# Grips sized to the parallel jaws (9 cm open): 4 cm wide across the closing axis, so closed fingers stop
# 2 cm short of their zero and squeeze ~6 N each (the session-3 2.4 cm grips gave ~3.5 N, and the basket
# slipped out of one hand on the lift); 5 cm long along x, about the pads' 6 cm, so the whole pad bears
# on the grip and resists the basket's pitch torque; 5 cm tall (the rim down), so a hand 1-2 cm high or
# low still closes its 3.6 cm pads on it; 16 cm apart so the two hands' open fingers clear.
GRIP_LEN = 0.05
GRIP_HALF_W = 0.02
GRIP_HALF_H = 0.025
GRIP_Y = 0.08
RAIL_X = -0.01  # the shelf's back rail's front face, relative to the table centre
GRIP_Z = 2 * BASKET_IN[2] - GRIP_HALF_H  # grip centre height above the basket's floor (flush with the rim)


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
        # the shelf is flush with the table top's front edge (it was 3 cm inside): the basket's far end then
        # stays on the shelf until its far wall has cleared the top, and can be lifted straight away (pulled
        # off a recessed edge it dropped, pivoted in the jaws and slipped out of one hand)
        props.box(t, "table_shelf", (TABLE_HALF[0], TABLE_HALF[1] - 0.03, 0.01), (0, 0, SHELF_H - 0.01),
                  props.WOOD)
        # a back rail on the shelf, 1-3 cm behind the basket's far wall: the reaching hands pushed the basket
        # up to 20 cm deeper under the top, out of reach (5 of the 7 failures of a traced batch of 20)
        props.box(t, "table_shelf_rail", (0.005, TABLE_HALF[1] - 0.03, 0.015), (RAIL_X + 0.005, 0, SHELF_H + 0.015),
                  props.WOOD)
        b = spec.worldbody.add_body(name="basket", pos=[0.52, -0.03, SHELF_H + 0.002])
        b.add_freejoint(name="basket_free")
        hx, hy, hz = BASKET_IN
        rgba = (0.85, 0.7, 0.35, 1.0)
        # 0.1 kg bin (+ grips and cloth: 0.15 kg; was 0.2): its pitch torque about the grips is what the two
        # 6 N parallel-jaw grasps must hold once the basket leaves the shelf
        props.open_bin(b, "basket", (hx, hy, hz), wall=0.008, rgba=rgba, mass=0.1)
        for s in (1, -1):  # two short grips on the near wall, one per hand
            g = props.box(b, f"basket_grip{'lr'[s < 0]}", (GRIP_LEN / 2, GRIP_HALF_W, GRIP_HALF_H),
                          (-hx - 0.008 - GRIP_LEN / 2, s * GRIP_Y, GRIP_Z), props.DARK, mass=0.015,
                          friction=(1.5, 0.05, 0.01))
            # rubberised grips: their contact parameters win over the pads' (priority), with torsional
            # friction (condim 4) and a harder contact (solimp / solref): with the default soft contact the
            # basket's pitch torque crept it round in the closed jaws, 30-50 deg within 2 s, until it fell
            g.priority, g.condim = 1, 4
            g.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
            g.solref = [0.01, 1.0]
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
        # floor within 1.5 cm of the top surface (was 6 cm: a basket still held 5.8 cm above the top counted)
        return props.inside(p, (TABLE_HALF[0] - 0.02, TABLE_HALF[1] - 0.02), (TABLE_H - 0.01, TABLE_H + 0.015))

    def success(self, sim, data, info):
        return self._on_table(data)

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): basket standing on the table top. Returns qpos."""
        t = mocap_pos[self.table_mocap]
        return props.place_free(qpos, self.basket_qpos, t[0], t[1], TABLE_H + 0.002)

    def privileged(self, sim, data, info) -> dict:
        hx = BASKET_IN[0]
        return {
            **props.robot_sites(sim, data),
            "basket_pos": jnp.asarray(data.xpos[self.basket_body]),
            "basket_quat": jnp.asarray(data.xquat[self.basket_body]),
            # grip centres (left, right) in the basket frame (x towards the robot at reset)
            "grip_offset": jnp.array([[-hx - 0.008 - GRIP_LEN / 2, GRIP_Y, GRIP_Z],
                                      [-hx - 0.008 - GRIP_LEN / 2, -GRIP_Y, GRIP_Z]], jnp.float32),
            "table_pos": jnp.asarray(data.mocap_pos[self.table_mocap]),
            "table_height": jnp.float32(TABLE_H),
            "on_table": self._on_table(data),
        }
