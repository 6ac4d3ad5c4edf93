"""Shared pieces of the scripted experts (pure JAX; a policy is ``(params, obs, rng) -> chunk (H, 66)``).

An expert plans a whole-body reference motion — a sequence of frames (envs/tokenizer_motions.py) —
for the next ``H + WINDOW - 1`` control steps, cuts it into H overlapping token windows and pushes them
through the motion tokenizer's **encoder**, so its actions live in the same 66-d space a learned policy
emits (64 FSQ token values + 2 gripper commands). ``params`` is the tokenizer params dict.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import controller as ctl
from envs import g1
from envs import tokenizer as tok
from envs import tokenizer_motions as tm
from wam_jax import motion_tokens

HORIZON = 16


def frames_to_chunk(params, frames, grippers):
    """frames (H + WINDOW - 1, 35), grippers (H, 2) in [0, 1] -> action chunk (H, 66)."""
    H = grippers.shape[0]
    idx = jnp.arange(H)[:, None] + jnp.arange(tm.WINDOW)[None]
    tokens = tok.encode(params, frames[idx])
    return jnp.concatenate([tokens, grippers], axis=-1)


def to_heading(root, p_world):
    """World point -> (x, y) in the robot's heading frame (origin pelvis, x forward)."""
    yaw = ctl.yaw_of(root[3:7])
    d = p_world[:2] - root[:2]
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def walk_command(err_xy, err_yaw, vmax=0.35, wmax=0.8, gain=2.5, deadband=0.015):
    """Proportional base command toward a pose error in the heading frame, saturated; (vx, vy, wz)."""
    v = gain * err_xy
    n = jnp.linalg.norm(v)
    v = v * jnp.minimum(1.0, vmax / jnp.maximum(n, 1e-6))
    v = jnp.where(jnp.linalg.norm(err_xy) < deadband, 0.0, v)
    wz = jnp.clip(2.5 * err_yaw, -wmax, wmax)
    wz = jnp.where(jnp.abs(err_yaw) < 0.02, 0.0, wz)
    return v[0], v[1], wz


def gait_frames(t0, n, vx, vy, wz, bend=tm.STANDING_BEND, arms=None, waist=None):
    """n frames of the gait generator from control step t0 with a constant command."""
    steps = t0 + jnp.arange(n)
    phase = 2 * np.pi * tm.GAIT_FREQ * g1.CTRL_DT * steps
    full = jnp.ones(n)
    legs = tm.legs(bend * full, phase, vx * full, vy * full, wz * full, jnp)
    q = jnp.tile(jnp.asarray(g1.DEFAULT_POSE), (n, 1)).at[:, g1.LEGS].set(legs)
    if arms is not None:
        q = q.at[:, g1.ARMS].set(arms)
    if waist is not None:
        q = q.at[:, g1.WAIST].set(waist)
    h = tm.height_of_bend(bend * full, jnp)
    return tm.frame(vx * full, vy * full, wz * full, h, 0.0 * full, 0.0 * full, q, jnp)


def random_token_policy(params, obs, rng, horizon: int = HORIZON):
    """Uniform random FSQ tokens + random gripper commands: the random baseline."""
    k1, k2 = jax.random.split(rng)
    codes = jax.random.randint(k1, (horizon, motion_tokens.TOKEN_VALUES), motion_tokens.K_MIN,
                               motion_tokens.K_MAX + 1)
    grip = jax.random.uniform(k2, (horizon, 2))
    return jnp.concatenate([motion_tokens.codes_to_values(codes), grip], axis=-1)


# ------------------------------------------------------------------------------------ arm IK
class ArmChain:
    """Forward kinematics (pure JAX) of the kinematic chain pelvis -> ... -> a site, from a compiled model.

    ``fk(root (7,), q_chain (n,)) -> (site position (3,), site rotation (3, 3))`` in the world frame, where
    q_chain are the hinge angles of the chain's joints (waist 3 + one arm 7 for the grasp sites)."""

    def __init__(self, model, site_name: str):
        import mujoco

        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
        if site < 0:
            raise KeyError(f"site {site_name!r} not in the model")
        b = int(model.site_bodyid[site])
        bodies = []
        while b != 0:
            bodies.append(b)
            b = int(model.body_parentid[b])
        bodies = bodies[::-1][1:]  # drop the pelvis (its pose is the root)
        self.pos = np.array([model.body_pos[b] for b in bodies], np.float32)
        self.quat = np.array([model.body_quat[b] for b in bodies], np.float32)
        axes, qadr, self.jointed = [], [], []
        for b in bodies:
            j = int(model.body_jntadr[b])
            if model.body_jntnum[b] == 0:  # welded body (the gripper on the wrist)
                self.jointed.append(False)
                axes.append(np.zeros(3))
                continue
            if model.body_jntnum[b] != 1 or int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
                raise ValueError(f"chain body {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)} must have "
                                 "one hinge joint or none")
            self.jointed.append(True)
            axes.append(model.jnt_axis[j])
            qadr.append(int(model.jnt_qposadr[j]))
        self.axes = np.array(axes, np.float32)
        self.qpos_adr = np.array(qadr)
        self.site_pos = np.asarray(model.site_pos[site], np.float32)
        self.site_quat = np.asarray(model.site_quat[site], np.float32)
        self.n = len(qadr)

    def fk(self, root, q):
        p = root[:3]
        R = _qmat(root[3:7])
        k = 0
        for i in range(len(self.jointed)):
            p = p + R @ jnp.asarray(self.pos[i])
            R = R @ _qmat(jnp.asarray(self.quat[i]))
            if self.jointed[i]:
                R = R @ _axis_angle(jnp.asarray(self.axes[i]), q[k])
                k += 1
        return p + R @ jnp.asarray(self.site_pos), R @ _qmat(jnp.asarray(self.site_quat))

    def ik(self, root, q0, target_pos, target_x, target_z, free, iters: int = 12, damping: float = 0.05,
           ori_weight: float = 0.3, q_rest=None, rest_weight: float = 0.02):
        """Damped least squares on (position, approach axis x, up axis z) over the joints where ``free`` is 1,
        with a weak pull toward ``q_rest`` (keeps the elbow bent, away from the hyper-extended branch)."""
        free = jnp.asarray(free, jnp.float32)
        q_rest = q0 if q_rest is None else q_rest

        def err(q):
            p, R = self.fk(root, q)
            eo = 0.5 * (jnp.cross(R[:, 0], target_x) + jnp.cross(R[:, 2], target_z))
            return jnp.concatenate([target_pos - p, ori_weight * eo, rest_weight * (q_rest - q) * free])

        def body(q, _):
            e = err(q)
            J = -jax.jacfwd(err)(q) * free[None]
            dq = J.T @ jnp.linalg.solve(J @ J.T + damping**2 * jnp.eye(e.shape[0]), e)
            return q + jnp.clip(dq, -0.3, 0.3), None

        q, _ = jax.lax.scan(body, q0, None, length=iters)
        return q


def _qmat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _axis_angle(a, t):
    K = jnp.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return jnp.eye(3) + jnp.sin(t) * K + (1 - jnp.cos(t)) * (K @ K)
