"""Kick Soccer: "Kick the soccer into the goal net."

Scene: a 0.3 kg ball (sphere r 0.08) on the floor in front of the robot, a goal (mocap: two posts, a
crossbar, a back net and side nets, all boxes) 1.8-2.4 m ahead, laterally offset. Reset randomises the
ball position (in front of the feet), the goal distance / lateral offset / facing.
Success: the ball centre is inside the goal mouth volume (behind the goal line, between the posts, below
the crossbar). Failure: the robot falls (pelvis below 0.45 m), checked by the env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks.base import Task, body_id, free_qpos_adr, mocap_id, register_task

BALL_R = 0.08
GOAL_HALF_W = 0.55
GOAL_DEPTH = 0.4
GOAL_H = 0.6


@register_task
class KickSoccer(Task):
    name = "kick_soccer"
    prompt = "Kick the soccer into the goal net."
    episode_seconds = 7.0

    ball_x = (0.42, 0.58)
    ball_y = (-0.22, 0.0)
    goal_dist = (1.8, 2.4)
    goal_y = (-0.35, 0.35)

    def build_scene(self, spec) -> None:
        import mujoco

        from envs.g1 import CONTAINER_CONAFFINITY, CONTAINER_CONTYPE, OBJECT_CONAFFINITY, OBJECT_CONTYPE

        G = mujoco.mjtGeom
        ball = spec.worldbody.add_body(name="ball", pos=[0.5, -0.1, BALL_R])
        ball.add_freejoint(name="ball_free")
        g = ball.add_geom(name="ball_geom", type=G.mjGEOM_SPHERE, size=[BALL_R, 0, 0], mass=0.3,
                          rgba=[0.95, 0.95, 0.95, 1], friction=[0.6, 0.005, 0.0001], condim=3)
        g.contype, g.conaffinity = OBJECT_CONTYPE, OBJECT_CONAFFINITY
        # a dark patch so the ball reads as a soccer ball in the camera (render-only)
        p = ball.add_geom(name="ball_patch", type=G.mjGEOM_SPHERE, size=[BALL_R * 0.45, 0, 0],
                          pos=[0, 0, BALL_R * 0.62], rgba=[0.1, 0.1, 0.1, 1], mass=0)
        p.contype = p.conaffinity = 0

        goal = spec.worldbody.add_body(name="goal", pos=[2.1, 0, 0], mocap=True)
        t = 0.03
        parts = {
            "post_l": ([0.0, GOAL_HALF_W + t, GOAL_H / 2], [t, t, GOAL_H / 2]),
            "post_r": ([0.0, -GOAL_HALF_W - t, GOAL_H / 2], [t, t, GOAL_H / 2]),
            "bar": ([0.0, 0.0, GOAL_H + t], [t, GOAL_HALF_W + 2 * t, t]),
            "back": ([GOAL_DEPTH, 0.0, GOAL_H / 2], [0.01, GOAL_HALF_W + 2 * t, GOAL_H / 2]),
            "side_l": ([GOAL_DEPTH / 2, GOAL_HALF_W + t, GOAL_H / 2], [GOAL_DEPTH / 2, 0.01, GOAL_H / 2]),
            "side_r": ([GOAL_DEPTH / 2, -GOAL_HALF_W - t, GOAL_H / 2], [GOAL_DEPTH / 2, 0.01, GOAL_H / 2]),
        }
        for n, (pos, size) in parts.items():
            rgba = [0.95, 0.95, 0.95, 1] if n in ("post_l", "post_r", "bar") else [0.85, 0.3, 0.3, 1]
            gg = goal.add_geom(name=f"goal_{n}", type=G.mjGEOM_BOX, size=size, pos=pos, rgba=rgba)
            gg.contype, gg.conaffinity = CONTAINER_CONTYPE, CONTAINER_CONAFFINITY

    def setup(self, model) -> None:
        self.ball_body = body_id(model, "ball")
        self.ball_qpos = free_qpos_adr(model, "ball")
        self.goal_mocap = mocap_id(model, "goal")

    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        k = jax.random.split(rng, 5)
        bx = jax.random.uniform(k[0], (), minval=self.ball_x[0], maxval=self.ball_x[1])
        by = jax.random.uniform(k[1], (), minval=self.ball_y[0], maxval=self.ball_y[1])
        gd = jax.random.uniform(k[2], (), minval=self.goal_dist[0], maxval=self.goal_dist[1])
        gy = jax.random.uniform(k[3], (), minval=self.goal_y[0], maxval=self.goal_y[1])
        a = self.ball_qpos
        qpos = qpos.at[a:a + 7].set(jnp.array([bx, by, BALL_R, 1.0, 0.0, 0.0, 0.0]))
        # goal faces the ball: its +x axis points away from the ball
        gx = bx + gd
        yaw = jnp.arctan2(gy - by, gx - bx)
        mocap_pos = mocap_pos.at[self.goal_mocap].set(jnp.array([gx, gy, 0.0]))
        mocap_quat = mocap_quat.at[self.goal_mocap].set(
            jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)]))
        return qpos, mocap_pos, mocap_quat, {"goal_yaw": yaw}

    def _ball_in_goal_frame(self, data, info):
        ball = jnp.asarray(data.xpos[self.ball_body])
        goal = jnp.asarray(data.mocap_pos[self.goal_mocap])
        yaw = info["goal_yaw"]
        d = ball - goal
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        return jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])

    def success(self, sim, data, info):
        p = self._ball_in_goal_frame(data, info)
        return (p[0] > 0.05) & (p[0] < GOAL_DEPTH) & (jnp.abs(p[1]) < GOAL_HALF_W) & (p[2] < GOAL_H)

    def privileged(self, sim, data, info) -> dict:
        goal = jnp.asarray(data.mocap_pos[self.goal_mocap])
        return {
            "ball_pos": jnp.asarray(data.xpos[self.ball_body]),
            "goal_pos": goal,
            "goal_yaw": info["goal_yaw"],
        }


__all__ = ["KickSoccer", "np"]
