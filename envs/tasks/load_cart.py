"""Load Cart: "Push the cart forward and put the clothes on the table into the cart."

Scene (robot at the origin facing +x): a shopping cart right in front of the robot (an open bin on legs
with a push bar at hand height, on two slide joints x/y with rolling damping, so it only moves when
pushed); a table (mocap) further ahead on the left with a folded piece of clothing (a soft 0.15 kg box).
The robot has to walk forward pushing the cart (legs), then turn its torso to the table, pick the
clothes up and drop them into the cart.

Reset randomises the cart's start, the table position and the clothes' place on the table.
Success: the cart moved at least ``PUSH_MIN`` forward from its reset position AND the clothes lie in
the cart's bin.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import props
from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

BIN_IN = (0.17, 0.2, 0.09)  # cart bin inner half extents
BIN_Z = 0.42  # bin floor height
BAR_X = -0.26  # push-bar x in the cart frame (towards the robot)
BAR_Z = 0.80
CLOTH_HALF = (0.05, 0.03, 0.025)
TABLE_HALF = (0.2, 0.18)
TABLE_H = 0.72
PUSH_MIN = 0.3


@register_task
class LoadCart(Task):
    name = "load_cart"
    prompt = "Push the cart forward and put the clothes on the table into the cart."
    episode_seconds = 16.0

    cart_x = (0.52, 0.56)  # cart bin centre at reset
    cart_y = (-0.03, 0.03)
    table_x = (0.60, 0.66)  # beside where the robot ends up after pushing
    table_y = (0.54, 0.58)
    cloth_dx = (-0.05, 0.0)
    cloth_dy = (-0.13, -0.10)  # near the table's edge closest to the cart

    def build_scene(self, spec) -> None:
        base = spec.worldbody.add_body(name="cart_rail", pos=[0.0, 0.0, 0.0])
        sx = props.slide_body(base, "cart_x", (0.54, 0.0, 0.0), (1.0, 0.0, 0.0), (-0.3, 2.0), damping=12.0, mass=0.5)
        cart = props.slide_body(sx, "cart", (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-0.5, 0.5), damping=40.0)
        hx, hy, hz = BIN_IN
        props.open_bin(cart, "cart_bin", (hx, hy, hz), wall=0.01, rgba=(0.3, 0.45, 0.75, 1.0), pos=(0, 0, BIN_Z))
        for i, (sx_, sy_) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            props.box(cart, f"cart_leg{i}", (0.012, 0.012, BIN_Z / 2 - 0.02), (sx_ * hx, sy_ * hy, BIN_Z / 2),
                      props.GREY, collide=False)
            w = cart.add_geom(name=f"cart_wheel{i}", type=props.SPHERE, size=[0.03, 0, 0],
                              pos=[sx_ * hx, sy_ * hy, 0.03], rgba=list(props.DARK))
            w.contype = w.conaffinity = 0
        # push bar on two uprights at the robot's side
        props.box(cart, "cart_bar", (0.015, hy - 0.02, 0.015), (BAR_X, 0, BAR_Z), props.DARK)
        for s in (1, -1):
            props.box(cart, f"cart_upright{'lr'[s < 0]}", (0.05, 0.01, 0.01),
                      (BAR_X + 0.05, s * (hy - 0.04), BAR_Z - 0.01), props.GREY, collide=False)
            props.box(cart, f"cart_strut{'lr'[s < 0]}", (0.01, 0.01, (BAR_Z - BIN_Z) / 2),
                      (-hx - 0.01, s * (hy - 0.04), (BAR_Z + BIN_Z) / 2), props.GREY, collide=False)
        props.table(spec, "cloth_table", (0.63, 0.56), TABLE_HALF, TABLE_H)
        props.free_object(spec, "clothes", props.BOX, CLOTH_HALF, (0.6, 0.44, TABLE_H + CLOTH_HALF[2]),
                          (0.25, 0.6, 0.9, 1.0), mass=0.15)

    def setup(self, model) -> None:
        import mujoco

        def qadr(j):
            return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)])

        self.cart_body = body_id(model, "cart")
        self.cartx_qpos = qadr("cart_x_slide")
        self.carty_qpos = qadr("cart_slide")
        self.cart_x0 = float(model.body_pos[body_id(model, "cart_x")][0])
        self.table_mocap = mocap_id(model, "cloth_table")
        self.cloth_body = body_id(model, "clothes")
        self.cloth_qpos = free_qpos_adr(model, "clothes")

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 6)
        cx, cy = props.uniform(k[0], self.cart_x), props.uniform(k[1], self.cart_y)
        qpos = qpos.at[self.cartx_qpos].set(cx - self.cart_x0).at[self.carty_qpos].set(cy)
        tx, ty = props.uniform(k[2], self.table_x), props.uniform(k[3], self.table_y)
        mocap_pos, mocap_quat = props.place_mocap(mocap_pos, mocap_quat, self.table_mocap, tx, ty)
        qpos = props.place_free(qpos, self.cloth_qpos, tx + props.uniform(k[4], self.cloth_dx),
                                ty + props.uniform(k[5], self.cloth_dy), TABLE_H + CLOTH_HALF[2] + 0.002)
        return qpos, mocap_pos, mocap_quat, {"cart_start": cx}

    def _in_cart(self, data):
        p = jnp.asarray(data.xpos[self.cloth_body]) - jnp.asarray(data.xpos[self.cart_body])
        return props.inside(p, BIN_IN[:2], (BIN_Z, BIN_Z + 2 * BIN_IN[2] + 0.05))

    def pushed(self, data, info):
        return jnp.asarray(data.xpos[self.cart_body])[0] - info["cart_start"]

    def success(self, sim, data, info):
        return (self.pushed(data, info) > PUSH_MIN) & self._in_cart(data)

    def staged_success(self, sim, qpos, mocap_pos, info):
        """A goal configuration (for tests): cart pushed 0.45 m, clothes in its bin. Returns qpos."""
        x = info["cart_start"] + 0.45
        qpos = qpos.at[self.cartx_qpos].set(x - self.cart_x0)
        y = qpos[self.carty_qpos]
        return props.place_free(qpos, self.cloth_qpos, x, y, BIN_Z + 0.012 + CLOTH_HALF[2] + 0.002)

    def privileged(self, sim, data, info) -> dict:
        return {
            **props.robot_sites(sim, data),
            "cart_pos": jnp.asarray(data.xpos[self.cart_body]),
            "cart_pushed": self.pushed(data, info),
            "cloth_pos": jnp.asarray(data.xpos[self.cloth_body]),
            "cloth_quat": jnp.asarray(data.xquat[self.cloth_body]),
            "table_pos": jnp.asarray(data.mocap_pos[self.table_mocap]),
            "table_height": jnp.float32(TABLE_H),
            "cloth_in_cart": self._in_cart(data),
        }
