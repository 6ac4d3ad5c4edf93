"""Retrieve Item: "Put the bag on the table and then close the drawer."

Scene (robot at the origin facing +x): a cabinet (mocap) ahead and to the right whose drawer (a child
body on a slide joint, pulled out towards the robot) starts open with a small bag (0.2 kg box) inside;
a side table (mocap) ahead-left. The drawer floor is at knee height, so reaching into it needs a squat
and a forward waist pitch; putting the bag on the side table needs a waist twist / turn; closing the
drawer is a forward push.

Reset randomises the cabinet and table positions, the drawer opening and the bag's place in the drawer.
Success: the bag rests on the table top (inside its footprint, above its surface) AND the drawer is
closed (opening below 3 cm).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

CAB_HALF = (0.18, 0.22)  # carcass half extents (x depth, y width)
CAB_H = 0.78  # carcass height
DRAWER_Z = 0.50  # drawer floor height (body origin, local)
DRAWER_IN = (0.15, 0.18, 0.045)  # drawer inner half extents (x, y, wall height/2)
DRAWER_TRAVEL = 0.32
BAG_HALF = (0.035, 0.03, 0.03)
TABLE_HALF = (0.2, 0.2)
TABLE_H = 0.72
CLOSED = 0.03


@register_task
class RetrieveItem(Task):
    name = "retrieve_item"
    prompt = "Put the bag on the table and then close the drawer."
    episode_seconds = 14.0

    cab_x = (0.60, 0.66)
    cab_y = (-0.18, -0.12)
    drawer_open = (0.24, 0.28)
    bag_dx = (-0.03, 0.03)
    bag_dy = (-0.04, 0.04)
    table_x = (0.40, 0.46)
    table_y = (0.50, 0.56)

    def build_scene(self, spec) -> None:
        cab = spec.worldbody.add_body(name="cabinet", pos=[0.63, -0.15, 0.0], mocap=True)
        cx, cy = CAB_HALF
        t = 0.01
        props.box(cab, "cab_top", (cx, cy, t), (0, 0, CAB_H - t), props.WOOD)
        props.box(cab, "cab_back", (t, cy, CAB_H / 2), (cx - t, 0, CAB_H / 2), props.WOOD)
        props.box(cab, "cab_side_l", (cx, t, CAB_H / 2), (0, cy - t, CAB_H / 2), props.WOOD)
        props.box(cab, "cab_side_r", (cx, t, CAB_H / 2), (0, -cy + t, CAB_H / 2), props.WOOD)
        props.box(cab, "cab_shelf", (cx - 2 * t, cy - 2 * t, t), (0, 0, DRAWER_Z - 0.03), props.WOOD)
        drawer = props.slide_body(cab, "drawer", (0.0, 0.0, DRAWER_Z), (-1.0, 0.0, 0.0), (0.0, DRAWER_TRAVEL),
                                  damping=20.0, frictionloss=6.0, armature=0.05)
        hx, hy, hz = DRAWER_IN
        props.open_bin(drawer, "drawer_bin", (hx, hy, hz), wall=0.01, rgba=props.WHITE)
        props.box(drawer, "drawer_front", (0.012, hy + 0.02, hz + 0.02), (-hx - 0.022, 0, hz - 0.01), props.WOOD)
        props.box(drawer, "drawer_handle", (0.015, 0.06, 0.012), (-hx - 0.05, 0, hz + 0.01), props.DARK)
        props.table(spec, "side_table", (0.43, 0.53), TABLE_HALF, TABLE_H)
        props.free_object(spec, "bag", props.BOX, BAG_HALF, (0.42, -0.15, DRAWER_Z + 0.06),
                          (0.85, 0.2, 0.25, 1.0), mass=0.2)

    def setup(self, model) -> None:
        import mujoco

        self.cab_mocap = mocap_id(model, "cabinet")
        self.table_mocap = mocap_id(model, "side_table")
        self.bag_body = body_id(model, "bag")
        self.bag_qpos = free_qpos_adr(model, "bag")
        self.drawer_body = body_id(model, "drawer")
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "drawer_slide")
        self.drawer_qpos = int(model.jnt_qposadr[j])

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 7)
        cx, cy = props.uniform(k[0], self.cab_x), props.uniform(k[1], self.cab_y)
        q0 = props.uniform(k[2], self.drawer_open)
        tx, ty = props.uniform(k[3], self.table_x), props.uniform(k[4], self.table_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.cab_mocap, cx, cy)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.table_mocap, tx, ty)
        qpos = qpos.at[self.drawer_qpos].set(q0)
        bx = cx - q0 + props.uniform(k[5], self.bag_dx)
        by = cy + props.uniform(k[6], self.bag_dy)
        qpos = props.place_free(qpos, self.bag_qpos, bx, by, DRAWER_Z + 0.01 + BAG_HALF[2] + 0.002)
        return qpos, mocap_pos, mocap_quat, {}

    def _bag_on_table(self, data):
        bag = jnp.asarray(data.xpos[self.bag_body])
        p = props.local_xy(bag, jnp.asarray(data.mocap_pos[self.table_mocap]), 0.0)
        return props.inside(p, (TABLE_HALF[0] - 0.01, TABLE_HALF[1] - 0.01), (TABLE_H, TABLE_H + 0.12))

    def success(self, sim, data, info):
        closed = jnp.asarray(data.qpos[self.drawer_qpos]) < CLOSED
        return self._bag_on_table(data) & closed

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): bag on the table, drawer shut. Returns qpos."""
        t = mocap_pos[self.table_mocap]
        qpos = props.place_free(qpos, self.bag_qpos, t[0], t[1], TABLE_H + BAG_HALF[2] + 0.002)
        return qpos.at[self.drawer_qpos].set(0.0)

    def privileged(self, sim, data, info) -> dict:
        return {
            **props.robot_sites(sim, data),
            "bag_pos": jnp.asarray(data.xpos[self.bag_body]),
            "bag_quat": jnp.asarray(data.xquat[self.bag_body]),
            "drawer_open": jnp.asarray(data.qpos[self.drawer_qpos]),
            "drawer_pos": jnp.asarray(data.xpos[self.drawer_body]),
            "cabinet_pos": jnp.asarray(data.mocap_pos[self.cab_mocap]),
            "table_pos": jnp.asarray(data.mocap_pos[self.table_mocap]),
            "table_height": jnp.float32(TABLE_H),
            "bag_on_table": self._bag_on_table(data),
        }
