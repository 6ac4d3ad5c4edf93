"""Do Laundry: "Throw the clothes into the washing machine."

Scene (robot at the origin facing +x): a front-loading washing machine (mocap) ahead with a square drum
opening at knee-to-hip height and a door on a vertical hinge (a child body, swung open at reset, free
to swing); a laundry stool (mocap) ahead-right holding a piece of clothing (a 0.12 kg box). The robot
squats and twists to take the clothes from the stool, then squats in front of the machine and pushes
the clothes through the opening into the drum.

Reset randomises the machine and stool positions, the door's opening angle and the clothes' place.
Success: the clothes are inside the drum (behind the front panel, within the drum cavity).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

WASHER_HALF = (0.24, 0.28)
WASHER_H = 0.85
HOLE_HALF = 0.13  # square opening half size (y, z)
HOLE_Z = 0.50
DRUM_BACK = 0.18  # drum back wall x in the machine frame
STOOL_HALF = (0.12, 0.12)
STOOL_H = 0.52
CLOTH_HALF = (0.045, 0.03, 0.02)


@register_task
class DoLaundry(Task):
    name = "do_laundry"
    prompt = "Throw the clothes into the washing machine."
    episode_seconds = 14.0

    washer_x = (0.60, 0.65)
    washer_y = (0.02, 0.08)
    door_open = (1.85, 2.2)  # swung out towards the robot and away to the left
    stool_x = (0.34, 0.40)
    stool_y = (-0.46, -0.40)
    cloth_d = (-0.03, 0.03)

    def build_scene(self, spec) -> None:
        w = spec.worldbody.add_body(name="washer", pos=[0.62, 0.05, 0.0], mocap=True)
        hx, hy = WASHER_HALF
        t = 0.012
        fx = -hx + t  # front panel centre x
        h, z0 = HOLE_HALF, HOLE_Z
        wc = props.WHITE
        props.box(w, "washer_top", (hx, hy, t), (0, 0, WASHER_H - t), wc)
        props.box(w, "washer_back", (t, hy, WASHER_H / 2), (hx - t, 0, WASHER_H / 2), wc)
        for s in (1, -1):
            props.box(w, f"washer_side{'lr'[s < 0]}", (hx, t, WASHER_H / 2), (0, s * (hy - t), WASHER_H / 2), wc)
        # front panel: four plates around the square opening
        props.box(w, "washer_front_lo", (t, hy, (z0 - h) / 2), (fx, 0, (z0 - h) / 2), wc)
        top_h = (WASHER_H - (z0 + h)) / 2
        props.box(w, "washer_front_hi", (t, hy, top_h), (fx, 0, z0 + h + top_h), wc)
        side_w = (hy - h) / 2
        for s in (1, -1):
            props.box(w, f"washer_front_{'lr'[s < 0]}", (t, side_w, h), (fx, s * (h + side_w), z0), wc)
        # drum cavity (a box tunnel behind the opening)
        dl = (DRUM_BACK - (fx + t)) / 2
        dc = (DRUM_BACK + fx + t) / 2
        drum = (0.35, 0.35, 0.4, 1.0)
        props.box(w, "drum_floor", (dl, h, t / 2), (dc, 0, z0 - h - t / 2), drum)
        props.box(w, "drum_ceil", (dl, h, t / 2), (dc, 0, z0 + h + t / 2), drum)
        props.box(w, "drum_back", (t / 2, h, h), (DRUM_BACK + t / 2, 0, z0), drum)
        for s in (1, -1):
            props.box(w, f"drum_side{'lr'[s < 0]}", (dl, t / 2, h), (dc, s * (h + t / 2), z0), drum)
        # door: hinge on the opening's left edge (+y), vertical axis; closed = covering the opening
        door = w.add_body(name="door", pos=[fx - t - 0.012, h + 0.02, z0])
        door.add_joint(name="door_hinge", type=props.HINGE, axis=[0, 0, -1], range=[0.0, 2.4], damping=0.8, armature=0.01)
        props.box(door, "door_panel", (0.01, h + 0.01, h + 0.01), (0, -h - 0.02, 0), (0.7, 0.8, 0.9, 1.0),
                  mass=0.8)
        props.box(door, "door_rim", (0.012, 0.02, 0.05), (-0.02, -2 * h - 0.01, 0), props.DARK, collide=False)
        props.table(spec, "laundry_stool", (0.37, -0.43), STOOL_HALF, STOOL_H, leg_inset=0.02)
        props.free_object(spec, "clothes", props.BOX, CLOTH_HALF, (0.37, -0.43, STOOL_H + CLOTH_HALF[2]),
                          (0.9, 0.55, 0.2, 1.0), mass=0.12)

    def setup(self, model) -> None:
        import mujoco

        self.washer_mocap = mocap_id(model, "washer")
        self.stool_mocap = mocap_id(model, "laundry_stool")
        self.cloth_body = body_id(model, "clothes")
        self.cloth_qpos = free_qpos_adr(model, "clothes")
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "door_hinge")
        self.door_qpos = int(model.jnt_qposadr[j])

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 8)
        wx, wy = props.uniform(k[0], self.washer_x), props.uniform(k[1], self.washer_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.washer_mocap, wx, wy)
        sx, sy = props.uniform(k[2], self.stool_x), props.uniform(k[3], self.stool_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.stool_mocap, sx, sy)
        qpos = qpos.at[self.door_qpos].set(props.uniform(k[4], self.door_open))
        yaw = jax.random.uniform(k[7], (), minval=-0.3, maxval=0.3)
        qpos = props.place_free(qpos, self.cloth_qpos, sx + props.uniform(k[5], self.cloth_d),
                                sy + props.uniform(k[6], self.cloth_d), STOOL_H + CLOTH_HALF[2] + 0.002, yaw)
        return qpos, mocap_pos, mocap_quat, {}

    def _in_drum(self, data):
        p = jnp.asarray(data.xpos[self.cloth_body]) - jnp.asarray(data.mocap_pos[self.washer_mocap])
        front = -WASHER_HALF[0] + 0.024
        centre = jnp.array([(front + DRUM_BACK) / 2, 0.0, 0.0])
        half = ((DRUM_BACK - front) / 2, HOLE_HALF)
        return props.inside(p - centre, half, (HOLE_Z - HOLE_HALF - 0.01, HOLE_Z + HOLE_HALF))

    def success(self, sim, data, info):
        return self._in_drum(data)

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): clothes lying in the drum. Returns qpos."""
        w = mocap_pos[self.washer_mocap]
        return props.place_free(qpos, self.cloth_qpos, w[0], w[1], HOLE_Z - HOLE_HALF + CLOTH_HALF[2] + 0.002)

    def privileged(self, sim, data, info) -> dict:
        washer = jnp.asarray(data.mocap_pos[self.washer_mocap])
        return {
            **props.robot_sites(sim, data),
            "cloth_pos": jnp.asarray(data.xpos[self.cloth_body]),
            "cloth_quat": jnp.asarray(data.xquat[self.cloth_body]),
            "washer_pos": washer,
            # centre of the opening on the front panel (world)
            "opening": washer + jnp.array([-WASHER_HALF[0], 0.0, HOLE_Z]),
            "door_angle": jnp.asarray(data.qpos[self.door_qpos]),
            "stool_pos": jnp.asarray(data.mocap_pos[self.stool_mocap]),
            "stool_height": jnp.float32(STOOL_H),
            "in_drum": self._in_drum(data),
        }
