"""Stock Shelves: "Place the drinks on the upper shelf and the vegetables on the lower shelf."

Scene (robot at the origin facing +x): a two-level open shelf unit (mocap) ahead, the upper board at
chest height, the lower one at knee height; a small side table (mocap) ahead-left holding a drink (a
carton, standing) and a vegetable (a green box). The robot puts the drink on the upper board
(standing, waist twist) and then squats to put the vegetable on the lower board.

Reset randomises the shelf and table positions and where the two items stand on the table.
Success: the drink stands upright on the upper board AND the vegetable rests on the lower board (centre
inside the board's footprint, just above its surface).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

SHELF_HALF = (0.15, 0.32)  # board half extents
# Upper board at 0.76 m (was 0.82): the carton (12 cm tall) must be carried with its bottom above the board's
# front edge, and with the arm kept inside the motion tokenizer's joint range the grasp site cannot be held
# much above the pelvis (IK 2-4 cm short at 0.1-0.14 m above it, 0.35 m ahead, plus 2-3 cm of sag): at
# 0.82 the carton more often caught the front edge or slipped out while the hand strained for the height.
# Scripted expert, N=100 seed 1000: 0.82 -> 40, 0.76 -> 56. Still a board above the robot's hips, 26 cm above
# the lower one (which needs a squat).
UPPER_H = 0.76
LOWER_H = 0.50
SHELF_TOP = 1.15
# The drink is a carton (a box, 5 x 5 x 12 cm): the session-3 capsule "can" stood on its hemispherical end,
# an unstable balance that any touch of the fingers tipped over (and it then rolled off the table); MJX-JAX
# has no cylinder-box contact, so a box. 5 cm across fits the 9 cm open jaws with 2 cm to spare each side.
DRINK_SIZE = (0.025, 0.025, 0.06)  # half extents
DRINK_HALF = DRINK_SIZE[2]  # half height: the carton's centre is this far above the surface it stands on
VEG_HALF = (0.03, 0.03, 0.03)
TABLE_HALF = (0.16, 0.2)
TABLE_H = 0.7


@register_task
class StockShelves(Task):
    name = "stock_shelves"
    prompt = "Place the drinks on the upper shelf and the vegetables on the lower shelf."
    episode_seconds = 18.0

    shelf_x = (0.56, 0.62)
    shelf_y = (-0.18, -0.12)
    table_x = (0.36, 0.42)
    table_y = (0.46, 0.52)
    item_dx = (-0.03, 0.03)

    def build_scene(self, spec) -> None:
        s = spec.worldbody.add_body(name="shelf", pos=[0.59, -0.15, 0.0], mocap=True)
        hx, hy = SHELF_HALF
        t = 0.012
        for nm, z in (("lower", LOWER_H), ("upper", UPPER_H), ("top", SHELF_TOP)):
            props.box(s, f"shelf_{nm}", (hx, hy, t), (0, 0, z - t), props.WHITE if nm != "top" else props.WOOD)
        props.box(s, "shelf_back", (t, hy, SHELF_TOP / 2), (hx + t, 0, SHELF_TOP / 2), props.WOOD)
        for side in (1, -1):
            props.box(s, f"shelf_side{'lr'[side < 0]}", (hx, t, SHELF_TOP / 2), (0, side * (hy + t), SHELF_TOP / 2),
                      props.WOOD)
        props.table(spec, "item_table", (0.39, 0.49), TABLE_HALF, TABLE_H)
        props.free_object(spec, "drink", props.BOX, DRINK_SIZE, (0.39, 0.42, TABLE_H + DRINK_HALF),
                          (0.85, 0.1, 0.1, 1.0), mass=0.15)
        props.free_object(spec, "vegetable", props.BOX, VEG_HALF, (0.39, 0.56, TABLE_H + VEG_HALF[2]),
                          (0.2, 0.7, 0.2, 1.0), mass=0.1)

    def setup(self, model) -> None:
        self.shelf_mocap = mocap_id(model, "shelf")
        self.table_mocap = mocap_id(model, "item_table")
        self.drink_body = body_id(model, "drink")
        self.drink_qpos = free_qpos_adr(model, "drink")
        self.veg_body = body_id(model, "vegetable")
        self.veg_qpos = free_qpos_adr(model, "vegetable")

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 6)
        sx, sy = props.uniform(k[0], self.shelf_x), props.uniform(k[1], self.shelf_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.shelf_mocap, sx, sy)
        tx, ty = props.uniform(k[2], self.table_x), props.uniform(k[3], self.table_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.table_mocap, tx, ty)
        # the drink stands on the near-right part of the table, the vegetable on the far-left part
        qpos = props.place_free(qpos, self.drink_qpos, tx + props.uniform(k[4], self.item_dx), ty - 0.09,
                                TABLE_H + DRINK_HALF + 0.002)
        qpos = props.place_free(qpos, self.veg_qpos, tx + props.uniform(k[5], self.item_dx), ty + 0.08,
                                TABLE_H + VEG_HALF[2] + 0.002)
        return qpos, mocap_pos, mocap_quat, {}

    def _on_board(self, data, body, board_h, lift):
        p = jnp.asarray(data.xpos[body]) - jnp.asarray(data.mocap_pos[self.shelf_mocap])
        return props.inside(p, (SHELF_HALF[0] - 0.01, SHELF_HALF[1] - 0.01), (board_h, board_h + lift))

    def drink_ok(self, data):
        # standing: the carton's axis within ~25 deg of vertical (a carton lying on its side on the board does
        # not count as stocked)
        q = jnp.asarray(data.xquat[self.drink_body])
        upright = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2) > 0.9
        return self._on_board(data, self.drink_body, UPPER_H, 0.12) & upright

    def veg_ok(self, data):
        return self._on_board(data, self.veg_body, LOWER_H, 0.08)

    def success(self, sim, data, info):
        return self.drink_ok(data) & self.veg_ok(data)

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): drink on the upper board, vegetable on the lower. Returns qpos."""
        s = mocap_pos[self.shelf_mocap]
        qpos = props.place_free(qpos, self.drink_qpos, s[0], s[1] + 0.1, UPPER_H + DRINK_HALF + 0.002)
        return props.place_free(qpos, self.veg_qpos, s[0], s[1] - 0.1, LOWER_H + VEG_HALF[2] + 0.002)

    def privileged(self, sim, data, info) -> dict:
        return {
            **props.robot_sites(sim, data),
            "drink_pos": jnp.asarray(data.xpos[self.drink_body]),
            "drink_quat": jnp.asarray(data.xquat[self.drink_body]),
            "veg_pos": jnp.asarray(data.xpos[self.veg_body]),
            "veg_quat": jnp.asarray(data.xquat[self.veg_body]),
            "shelf_pos": jnp.asarray(data.mocap_pos[self.shelf_mocap]),
            "upper_height": jnp.float32(UPPER_H),
            "lower_height": jnp.float32(LOWER_H),
            "table_pos": jnp.asarray(data.mocap_pos[self.table_mocap]),
            "table_height": jnp.float32(TABLE_H),
            "drink_ok": self.drink_ok(data),
            "veg_ok": self.veg_ok(data),
        }
