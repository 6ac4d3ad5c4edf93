"""Low-level whole-body controllers behind SONIC's token interface (pure JAX, per env; vmap for batches).

(a) ``TokenController``: our FSQ motion tokenizer's decoder turns the 64 token values into the next
    0.1 s of whole-body reference motion (root velocity / height / orientation + 29 joints); the joints
    are tracked by the position servos (PD, the 7520-14 gain set of envs/g1.py) with a gravity
    feed-forward on the arms (q* += qfrc_bias / kp), and an optional **root assist**: a virtual wrench
    on the pelvis toward the reference root state (integrated planar velocity and yaw rate, height,
    roll/pitch). ``assist`` scales it: 0 = fully physical (no external force), 1 = the default
    strength (it holds the 34 kg robot upright). Every evaluation result reports the value used.
(b) ``SonicShapedMLP``: SONIC's decoder with its exact dimensions (994 -> 2048 -> 2048 -> 1024 -> 1024
    -> 512 -> 512 -> 29, SiLU; input = 64-d token + 10-frame proprio history of 93), seeded random
    weights, IsaacLab joint order out, ``q* = default + a * 0.25 effort / kp``. For throughput and shape
    tests only (SONIC's weights are not reachable here).
(c) ``hierarchical_targets``: the interface the paper argues against: upper-body joints (waist 3 + arms
    14) + base command (vx, vy, wz, height, roll, pitch) with the legs from a gait generator, which by
    construction cannot place a foot for a task.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import g1
from envs import tokenizer as tok
from envs import tokenizer_motions as tm
from wam_jax import motion_tokens


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    assist: float = 1.0  # root-assist strength; 0 = fully physical
    lead: int = 2  # which decoded frame is the joint target (2 = 40 ms ahead, offsets PD lag)
    vel_ff: float = 1.5  # extra lead: target += vel_ff * (q[last] - q[0]) of the decoded window
    arm_gravity_ff: bool = True
    kp_xy: float = 1500.0
    kd_xy: float = 150.0
    kp_z: float = 3000.0
    kd_z: float = 250.0
    kp_rot: float = 400.0
    kd_rot: float = 40.0
    max_ref_lead: float = 0.12  # m: the reference root never runs further than this ahead of the robot
    weight_support: float = 0.85  # fraction of the robot's weight carried by the assist (times `assist`)
    robot_mass: float = 35.0  # kg; Env sets it from the compiled model


def quat_from_rpy(roll, pitch, yaw):
    cr, sr = jnp.cos(roll / 2), jnp.sin(roll / 2)
    cp, sp = jnp.cos(pitch / 2), jnp.sin(pitch / 2)
    cy, sy = jnp.cos(yaw / 2), jnp.sin(yaw / 2)
    return jnp.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                      cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_rotate(q, v):
    w, u = q[0], q[1:]
    return v + 2 * jnp.cross(u, jnp.cross(u, v) + w * v)


def yaw_of(q):
    w, x, y, z = q
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2))


def projected_gravity(q):
    """Gravity direction in the pelvis frame (3,)."""
    conj = q * jnp.array([1.0, -1.0, -1.0, -1.0])
    return quat_rotate(conj, jnp.array([0.0, 0.0, -1.0]))


def wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def init_state(qpos) -> dict:
    """Controller state: the reference root pose (integrated from decoded velocities) + decoded frame."""
    frame = jnp.concatenate([jnp.array([0.0, 0.0, 0.0, g1.DEFAULT_HEIGHT, 0.0, 0.0]), jnp.asarray(g1.DEFAULT_POSE)])
    return {"ref_xy": qpos[0:2], "ref_yaw": yaw_of(qpos[3:7]), "frame": frame, "phase": jnp.zeros(())}


class TokenController:
    """Tokens -> joint targets + root reference. ``params`` = tokenizer params (envs/tokenizer.py)."""

    def __init__(self, params: dict | None = None, cfg: ControllerConfig = ControllerConfig()):
        self.params = params if params is not None else tok.load()
        self.cfg = cfg

    def update(self, cstate, action, qpos, qfrc_bias_joints):
        """One 50 Hz tick. action (66,) -> (joint targets (29,), finger targets (4,), new cstate)."""
        if action.shape[-1] != motion_tokens.ACTION_DIM:
            raise ValueError(f"action must have {motion_tokens.ACTION_DIM} values (64 token + 2 gripper), "
                             f"got shape {tuple(action.shape)}")
        token = motion_tokens.quantize(action[:64])
        window = tok.decode(self.params, token)
        target = window[self.cfg.lead]
        target = target.at[tm.JOINTS].add(self.cfg.vel_ff * (window[-1, tm.JOINTS] - window[0, tm.JOINTS]))
        return self._from_frame(cstate, target, window[0], action[64:66], qpos, qfrc_bias_joints)

    def _from_frame(self, cstate, target_frame, vel_frame, grippers, qpos, qfrc_bias_joints):
        cfg = self.cfg
        q_t = target_frame[tm.JOINTS]
        if cfg.arm_gravity_ff:
            ff = jnp.clip(qfrc_bias_joints / jnp.asarray(g1.KP), -0.6, 0.6)
            # arms + waist roll/pitch: with kp 28.5 the loaded waist is statically unstable (torso gravity
            # stiffness > kp) and falls to its limits in a squat without the feed-forward (TASKS).
            arm = jnp.zeros(g1.NJ, bool).at[g1.ARMS].set(True).at[13:15].set(True)
            q_t = jnp.where(arm, q_t + ff, q_t)
        vx, vy, wz = vel_frame[0], vel_frame[1], vel_frame[2]
        dt = g1.CTRL_DT
        yaw = cstate["ref_yaw"] + wz * dt
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        xy = cstate["ref_xy"] + dt * jnp.stack([c * vx - s * vy, s * vx + c * vy])
        # keep the reference within reach of the robot so a blocked robot is not yanked later
        d = xy - qpos[0:2]
        n = jnp.linalg.norm(d)
        xy = qpos[0:2] + d * jnp.minimum(1.0, cfg.max_ref_lead / jnp.maximum(n, 1e-6))
        yaw_now = yaw_of(qpos[3:7])
        yaw = yaw_now + jnp.clip(wrap(yaw - yaw_now), -0.35, 0.35)
        g = jnp.clip(grippers, 0.0, 1.0)
        fingers = jnp.repeat(g, 2) * g1.GRIPPER_MAX
        new = {**cstate, "ref_xy": xy, "ref_yaw": yaw, "frame": jnp.concatenate([vel_frame[:6], q_t])}
        return q_t, fingers, new

    def assist_wrench(self, cstate, qpos, qvel):
        """World-frame (force, torque) (6,) on the pelvis toward the reference root; zero when assist=0."""
        cfg = self.cfg
        f = cstate["frame"]
        yaw = cstate["ref_yaw"]
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        v_ref = jnp.stack([c * f[0] - s * f[1], s * f[0] + c * f[1]])
        pos, quat = qpos[0:3], qpos[3:7]
        v, w_local = qvel[0:3], qvel[3:6]
        fxy = cfg.kp_xy * (cstate["ref_xy"] - pos[:2]) + cfg.kd_xy * (v_ref - v[:2])
        fz = cfg.kp_z * (f[3] - pos[2]) - cfg.kd_z * v[2] + cfg.weight_support * cfg.robot_mass * 9.81
        q_des = quat_from_rpy(f[4], f[5], yaw)
        e = quat_mul(q_des, quat * jnp.array([1.0, -1.0, -1.0, -1.0]))
        err = 2.0 * jnp.sign(e[0] + 1e-9) * e[1:]
        w_world = quat_rotate(quat, w_local)
        w_ref = jnp.array([0.0, 0.0, 1.0]) * f[2]
        tau = cfg.kp_rot * err + cfg.kd_rot * (w_ref - w_world)
        return cfg.assist * jnp.concatenate([fxy, fz[None], tau])


# ------------------------------------------------------------------------------ (c) hierarchical
UPPER_DIM = 17  # waist 3 + arms 14
BASE_DIM = 6  # vx, vy, wz, height, roll, pitch
HIER_ACTION_DIM = UPPER_DIM + BASE_DIM + 2


def hierarchical_targets(cstate, action):
    """(c): action (25,) = upper-body joints (17) | base command (6) | grippers (2) -> a reference frame
    (35,) whose legs come from the gait generator (phase advanced in cstate) and the gripper values.
    Feed the frame to ``TokenController._from_frame`` to get targets + root assist."""
    if action.shape[-1] != HIER_ACTION_DIM:
        raise ValueError(f"hierarchical action must have {HIER_ACTION_DIM} values "
                         f"(17 upper-body joints + 6 base command + 2 grippers), got {tuple(action.shape)}")
    upper, base, grip = action[:17], action[17:23], action[23:25]
    phase = cstate["phase"] + 2 * np.pi * tm.GAIT_FREQ * g1.CTRL_DT
    bend = tm.bend_of_height(base[3], jnp)
    legs = tm.legs(bend, phase, base[0], base[1], base[2], jnp)
    q = jnp.concatenate([legs, upper])
    frame = jnp.concatenate([base, q])
    return frame, grip, {**cstate, "phase": phase}


# ------------------------------------------------------------------------------ (b) SONIC-shaped MLP
SONIC_HIST = 10
SONIC_PROPRIO = 93  # gravity 3 + angular velocity 3 + q - default 29 + qd 29 + last action 29
SONIC_IN = 64 + SONIC_HIST * SONIC_PROPRIO  # 994
SONIC_HIDDEN = (2048, 2048, 1024, 1024, 512, 512)
SONIC_OUT = 29


def sonic_init(seed: int = 0, dtype=jnp.float32) -> list:
    """Seeded random weights of SONIC's g1_dyn decoder shape: [(W, b), ...]."""
    dims = (SONIC_IN,) + SONIC_HIDDEN + (SONIC_OUT,)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(dims) - 1)
    return [(jax.random.normal(k, (a, b), dtype) * np.sqrt(1.0 / a) * 0.5, jnp.zeros((b,), dtype))
            for k, a, b in zip(keys, dims[:-1], dims[1:], strict=True)]


def sonic_apply(params, token, proprio_hist):
    """token (..., 64) + proprio history (..., 10, 93) -> 29 joint targets in MuJoCo order."""
    x = jnp.concatenate([token, proprio_hist.reshape(proprio_hist.shape[:-2] + (-1,))], axis=-1)
    if x.shape[-1] != SONIC_IN:
        raise ValueError(f"SONIC decoder input must be {SONIC_IN} wide, got {x.shape[-1]}")
    for i, (w, b) in enumerate(params):
        x = x @ w.astype(x.dtype) + b.astype(x.dtype)
        if i < len(params) - 1:
            x = jax.nn.silu(x)
    a_isaac = jnp.clip(x, -20.0, 20.0)  # SONIC's action_clip_value
    a = a_isaac[..., g1.ISAACLAB_TO_MUJOCO]
    return jnp.asarray(g1.DEFAULT_POSE) + a * jnp.asarray(g1.ACTION_SCALE)


def sonic_proprio(root_quat, ang_vel_local, q29, qd29, last_action):
    """One 93-d proprio frame: gravity, angular velocity, q - default, qd (IsaacLab order), last action."""
    iso = jnp.asarray(g1.MUJOCO_TO_ISAACLAB)
    q = (q29 - jnp.asarray(g1.DEFAULT_POSE))[iso]
    return jnp.concatenate([projected_gravity(root_quat), ang_vel_local, q, qd29[iso], last_action])
