"""Toss Garbage: "Throw the garbage into the trash can."

Scene (robot at the origin facing +x): a piece of garbage (a crumpled-paper box, 0.08 kg) on a low
stool in front of the robot, at knee height, and a trash can (an open bin, mocap) on the floor off to
the right, out of arm's reach from the start. The robot squats to pick the garbage up, turns / steps
towards the can and throws (drops) the garbage into it.

Reset randomises the stool and garbage position and the can's place and distance.
Success: the garbage is inside the can (within its inner footprint, below the rim).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

STOOL_HALF = (0.13, 0.13)
STOOL_H = 0.50
GARBAGE_HALF = (0.03, 0.03, 0.03)
CAN_IN = (0.14, 0.14, 0.2)  # inner half extents; rim at 2 * 0.2 + floor


@register_task
class TossGarbage(Task):
    name = "toss_garbage"
    prompt = "Throw the garbage into the trash can."
    episode_seconds = 12.0

    stool_x = (0.36, 0.42)
    stool_y = (-0.05, 0.03)
    garbage_d = (-0.03, 0.03)
    can_x = (0.25, 0.40)
    can_y = (-0.75, -0.62)

    def build_scene(self, spec) -> None:
        props.table(spec, "stool", (0.4, 0.0), STOOL_HALF, STOOL_H, rgba=props.WOOD, leg_inset=0.02)
        can = spec.worldbody.add_body(name="trash_can", pos=[0.32, -0.68, 0.0], mocap=True)
        props.open_bin(can, "can", CAN_IN, wall=0.012, rgba=(0.2, 0.5, 0.3, 1.0))
        props.free_object(spec, "garbage", props.BOX, GARBAGE_HALF, (0.4, 0.0, STOOL_H + GARBAGE_HALF[2]),
                          (0.9, 0.9, 0.75, 1.0), mass=0.08)

    def setup(self, model) -> None:
        self.stool_mocap = mocap_id(model, "stool")
        self.can_mocap = mocap_id(model, "trash_can")
        self.garbage_body = body_id(model, "garbage")
        self.garbage_qpos = free_qpos_adr(model, "garbage")

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 7)
        sx, sy = props.uniform(k[0], self.stool_x), props.uniform(k[1], self.stool_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.stool_mocap, sx, sy)
        cx, cy = props.uniform(k[2], self.can_x), props.uniform(k[3], self.can_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.can_mocap, cx, cy)
        yaw = jax.random.uniform(k[6], (), minval=-0.3, maxval=0.3)
        qpos = props.place_free(qpos, self.garbage_qpos, sx + props.uniform(k[4], self.garbage_d),
                                sy + props.uniform(k[5], self.garbage_d), STOOL_H + GARBAGE_HALF[2] + 0.002, yaw)
        return qpos, mocap_pos, mocap_quat, {}

    def _in_can(self, data):
        p = jnp.asarray(data.xpos[self.garbage_body]) - jnp.asarray(data.mocap_pos[self.can_mocap])
        return props.inside(p, CAN_IN[:2], (0.0, 2 * CAN_IN[2] + 0.012))

    def success(self, sim, data, info):
        return self._in_can(data)

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): garbage on the can's floor. Returns qpos."""
        c = mocap_pos[self.can_mocap]
        return props.place_free(qpos, self.garbage_qpos, c[0], c[1], 0.012 + GARBAGE_HALF[2] + 0.002)

    def privileged(self, sim, data, info) -> dict:
        return {
            **props.robot_sites(sim, data),
            "garbage_pos": jnp.asarray(data.xpos[self.garbage_body]),
            "garbage_quat": jnp.asarray(data.xquat[self.garbage_body]),
            "can_pos": jnp.asarray(data.mocap_pos[self.can_mocap]),
            "can_rim": jnp.float32(2 * CAN_IN[2] + 0.012),
            "stool_pos": jnp.asarray(data.mocap_pos[self.stool_mocap]),
            "stool_height": jnp.float32(STOOL_H),
            "in_can": self._in_can(data),
        }
