"""Whole-body motion building blocks for the scripted task experts (pure JAX).

* ``fk`` / ``ik``: forward / inverse kinematics of one arm's grasp site in the pelvis frame, with the
  waist joints as inputs (the chain constants are read once from the compiled G1 model). IK is damped
  least squares on position + gripper pointing direction (+ optionally the finger-closing axis), with
  the arm joints kept inside the motion tokenizer's training range (``tokenizer_motions.ARM_LO/HI``) so
  the encoder sees in-distribution motion.
* ``Plan`` -> ``plan_frames``: a whole-body reference for the next ``H + WINDOW - 1`` control steps: base
  command (walk / turn / side-step through the gait generator), pelvis height (squat), waist
  (twist / bend), both arms; every quantity moves from its measured value toward its target at a
  bounded rate, so the reference the tokenizer encodes is smooth.
* ``chunk``: frames + gripper commands -> the 66-d action chunk through the tokenizer's encoder
  (envs/experts/common.frames_to_chunk).

Experts are memoryless (a pure ``(params, obs, rng) -> chunk``): the phase of a task is read from the
world state (privileged object poses, grasp-site positions, gripper openings) and the control step.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs import controller as ctl
from envs import g1
from envs import tokenizer_motions as tm
from envs.experts import common

ARM_JOINTS = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")
WAIST_BODIES = ("waist_yaw_link", "waist_roll_link", "torso_link")
ARM_BODIES = ("shoulder_pitch_link", "shoulder_roll_link", "shoulder_yaw_link", "elbow_link", "wrist_roll_link",
              "wrist_pitch_link", "wrist_yaw_link")
WAIST_LO = np.array([-0.7, -0.2, -0.05], np.float32)
WAIST_HI = np.array([0.7, 0.2, 0.45], np.float32)


def arm_limits(side: str):
    lo, hi = tm.ARM_LO.copy(), tm.ARM_HI.copy()
    if side == "right":  # mirrored roll range (as in the tokenizer corpus)
        lo[1], hi[1] = -tm.ARM_HI[1], -tm.ARM_LO[1]
    return jnp.asarray(lo), jnp.asarray(hi)


@functools.lru_cache(maxsize=2)
def _chain(side: str):
    """(pos (10,3), rot (10,3,3), axis (10,3)) of waist 3 + arm 7 joint bodies, then the site offset."""
    import mujoco

    m = g1.robot_model()
    names = list(WAIST_BODIES) + [f"{side}_{b}" for b in ARM_BODIES]
    pos, rot, axis = [], [], []
    for n in names:
        b = m.body(n)
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, b.quat)
        pos.append(b.pos.copy())
        rot.append(r.reshape(3, 3))
        axis.append(m.jnt_axis[b.jntadr[0]].copy())
    grip = m.body(f"{side}_gripper")
    site = m.site(f"{side}_grasp")
    tip = grip.pos + site.pos  # both frames are unrotated relative to the wrist yaw link
    return (np.array(pos, np.float32), np.array(rot, np.float32), np.array(axis, np.float32),
            np.asarray(tip, np.float32))


def _axis_rot(axis, q):
    """Rotation matrix about a unit axis (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    K = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return jnp.eye(3) + jnp.sin(q) * K + (1 - jnp.cos(q)) * (K @ K)


def fk(side: str, q_waist, q_arm):
    """Grasp-site position (3,) and orientation (3, 3) (columns = site x/y/z axes) in the pelvis frame."""
    pos, rot, axis, tip = (jnp.asarray(a) for a in _chain(side))
    q = jnp.concatenate([q_waist, q_arm])
    p = jnp.zeros(3)
    R = jnp.eye(3)
    for i in range(10):
        p = p + R @ pos[i]
        R = R @ rot[i] @ _axis_rot(axis[i], q[i])
    return p + R @ tip, R


def ik(side: str, target, q_waist, q_init, point=None, fingers=None, w_point=0.35, w_fingers=0.2, iters=14,
       damping=0.05, q_rest=None, w_rest=0.03):
    """Arm joints (7,) putting the grasp site at ``target`` (pelvis frame) with the gripper's x axis along
    ``point`` and (optionally) its finger axis (y) along ``fingers``; joints clipped to the tokenizer range."""
    lo, hi = arm_limits(side)
    q_rest = q_init if q_rest is None else q_rest

    def residual(q):
        p, R = fk(side, q_waist, q)
        r = [p - target]
        if point is not None:
            r.append(w_point * (R[:, 0] - point))
        if fingers is not None:
            r.append(w_fingers * (R[:, 1] - fingers))
        r.append(w_rest * (q - q_rest))
        return jnp.concatenate(r)

    def body(q, _):
        r = residual(q)
        J = jax.jacfwd(residual)(q)
        dq = jnp.linalg.solve(J.T @ J + damping * jnp.eye(7), -J.T @ r)
        return jnp.clip(q + dq, lo, hi), None

    q, _ = jax.lax.scan(body, jnp.clip(q_init, lo, hi), None, length=iters)
    return q


def pelvis_frame_point(root, p_world, height=None):
    """World point -> pelvis frame (yaw from the root quaternion, roll/pitch ignored; the pelvis at
    ``height`` if given, else at the measured root height)."""
    yaw = ctl.yaw_of(root[3:7])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    d = p_world - root[:3]
    if height is not None:
        d = d.at[2].set(p_world[2] - height)
    return jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])


def world_dir_to_pelvis(root, v):
    yaw = ctl.yaw_of(root[3:7])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


# ------------------------------------------------------------------------------------------ planning
@jax.tree_util.register_dataclass
@dataclasses.dataclass
class Plan:
    """Targets of one expert query (jnp scalars / arrays)."""

    vx: jax.Array
    vy: jax.Array
    wz: jax.Array
    height: jax.Array  # pelvis height target (m)
    waist: jax.Array  # (3,) yaw, roll, pitch
    arm_l: jax.Array  # (7,)
    arm_r: jax.Array  # (7,)
    grip: jax.Array  # (2,) gripper commands (1 open, 0 closed)


ARM_RATE = 2.0  # rad/s
WAIST_RATE = 0.8
HEIGHT_RATE = 0.25  # m/s


def current(obs):
    """Measured joints (29,), pelvis height from the raw proprio."""
    raw = obs["proprio"]
    return raw[:29], raw[34]


def _approach(x0, x1, n, rate):
    k = (jnp.arange(n, dtype=jnp.float32) + 1.0) * g1.CTRL_DT * rate
    k = k.reshape((n,) + (1,) * jnp.ndim(x0))
    return x0 + jnp.clip(x1 - x0, -k, k)


def plan_frames(obs, plan: Plan, horizon: int = common.HORIZON, arm_rate=ARM_RATE, waist_rate=WAIST_RATE,
                height_rate=HEIGHT_RATE):
    """(horizon + WINDOW - 1, 35) reference frames from the measured state toward ``plan``."""
    n = horizon + tm.WINDOW - 1
    q_now, h_now = current(obs)
    h_now = jnp.clip(h_now, tm.height_of_bend(tm.BEND_MAX), tm.height_of_bend(tm.BEND_MIN))
    h = _approach(h_now, jnp.clip(plan.height, 0.5, 0.77), n, height_rate)
    bend = tm.bend_of_height(h, jnp)
    waist = _approach(q_now[g1.WAIST], jnp.clip(plan.waist, WAIST_LO, WAIST_HI), n, waist_rate)
    arm_l = _approach(q_now[g1.LEFT_ARM], plan.arm_l, n, arm_rate)
    arm_r = _approach(q_now[g1.RIGHT_ARM], plan.arm_r, n, arm_rate)
    steps = obs["t"] + jnp.arange(n)
    phase = 2 * np.pi * tm.GAIT_FREQ * g1.CTRL_DT * steps
    full = jnp.ones(n)
    legs = tm.legs(bend, phase, plan.vx * full, plan.vy * full, plan.wz * full, jnp)
    q = jnp.concatenate([legs, waist, arm_l, arm_r], axis=-1)
    return tm.frame(plan.vx * full, plan.vy * full, plan.wz * full, h, 0.0 * full, 0.0 * full, q, jnp)


def chunk(params, obs, plan: Plan, horizon: int = common.HORIZON, **kw):
    frames = plan_frames(obs, plan, horizon, **kw)
    grip = jnp.tile(jnp.clip(plan.grip, 0.0, 1.0)[None], (horizon, 1))
    return common.frames_to_chunk(params, frames, grip)


def rest_arm(side: str):
    return jnp.asarray(g1.DEFAULT_POSE[g1.LEFT_ARM if side == "left" else g1.RIGHT_ARM])


def reach(obs, side: str, p_world, plan_height, waist, point, fingers=None, correct=True, boost=0.6, **kw):
    """IK for one arm to a world point, using the planned pelvis height / waist. With ``correct`` the
    target is shifted by the current FK error (measured grasp site vs FK of the measured joints), which
    absorbs pelvis tilt, and pushed further by ``boost`` times the remaining task-space error (a
    proportional correction of the joint-tracking offset; the expert is memoryless, so no integrator)."""
    root = obs["root"]
    q_now, h_now = current(obs)
    sl = g1.LEFT_ARM if side == "left" else g1.RIGHT_ARM
    # the target is taken relative to the *measured* pelvis height: the plan re-solves every query, so
    # the hand stays at the right world height while the pelvis is still moving toward plan_height
    del plan_height
    target = pelvis_frame_point(root, p_world, h_now)
    if correct:
        site = obs["privileged"][f"grasp_{side}"]
        p_fk, _ = fk(side, q_now[g1.WAIST], q_now[sl])
        err = pelvis_frame_point(root, site, h_now) - p_fk
        remaining = pelvis_frame_point(root, p_world, h_now) - pelvis_frame_point(root, site, h_now)
        # the boost only acts near the goal (far away the arm is still moving, not offset)
        near = jnp.linalg.norm(remaining) < 0.08
        target = target - jnp.clip(err, -0.08, 0.08) + jnp.where(near, boost, 0.0) * jnp.clip(remaining, -0.06, 0.06)
    return ik(side, target, waist, q_now[sl], point=point, fingers=fingers, q_rest=rest_arm(side), **kw)


# ------------------------------------------------------------------------------------------ helpers
def base_to(obs, spot_xy, yaw_des, vmax=0.3, wmax=0.7):
    """Base command (vx, vy, wz) steering the pelvis to ``spot_xy`` (world) facing ``yaw_des``, and the
    remaining (position error norm, |yaw error|)."""
    root = obs["root"]
    err = common.to_heading(root, jnp.concatenate([spot_xy, jnp.zeros(1)]))
    yaw_err = ctl.wrap(yaw_des - ctl.yaw_of(root[3:7]))
    vx, vy, wz = common.walk_command(err, yaw_err, vmax=vmax, wmax=wmax)
    return vx, vy, wz, jnp.linalg.norm(err), jnp.abs(yaw_err)


def spot_for(p_world_xy, yaw, offset):
    """Pelvis xy such that the world point sits at ``offset`` (x fwd, y left) in a heading-``yaw`` frame."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return p_world_xy - jnp.stack([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])


def opening(obs, side: str):
    """Measured gripper opening in [0, 1] (1 = fully open)."""
    return obs["proprio"][29 if side == "left" else 30]


def holding(obs, side: str, p_obj, radius=0.06, closed_below=0.85):
    site = obs["privileged"][f"grasp_{side}"]
    return (jnp.linalg.norm(site - p_obj) < radius) & (opening(obs, side) < closed_below)


def heading_dir(obs, fwd=1.0, left=0.0, up=0.0):
    """A unit direction given in the robot's heading frame, as a pelvis-frame vector (= itself)."""
    v = jnp.array([fwd, left, up], jnp.float32)
    return v / jnp.linalg.norm(v)


def yaw_now(obs):
    return ctl.yaw_of(obs["root"][3:7])


def select(cond, a, b):
    """Per-field ``jnp.where`` over two Plans (or pytrees)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)


def world_from_heading(obs, v):
    """Heading-frame direction -> world direction."""
    yaw = yaw_now(obs)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def point_in_heading(obs, xy, z):
    """World point at heading-frame offset ``xy`` from the pelvis, at world height ``z``."""
    root = obs["root"]
    w = world_from_heading(obs, jnp.array([xy[0], xy[1], 0.0]))
    return jnp.stack([root[0] + w[0], root[1] + w[1], jnp.asarray(z, jnp.float32)])


def height_for(z_target):
    """Pelvis height that puts a hand target at world height ``z_target`` in the arm's good workspace."""
    return jnp.clip(z_target - 0.02, 0.5, 0.74)


# ------------------------------------------------------------------------------------------ skills
FWD_DOWN = (0.8, 0.0, -0.6)
FWD = (1.0, 0.0, -0.15)
FINGERS_Y = (0.0, 1.0, 0.0)


def standing(vx, vy, wz, height=0.72):
    """A walking / standing plan with both arms at rest and grippers open."""
    return Plan(vx=jnp.asarray(vx, jnp.float32), vy=jnp.asarray(vy, jnp.float32), wz=jnp.asarray(wz, jnp.float32),
                height=jnp.float32(height), waist=jnp.zeros(3), arm_l=rest_arm("left"), arm_r=rest_arm("right"),
                grip=jnp.ones(2))


def with_arm(plan: Plan, side: str, q, grip):
    """Replace one arm's joints and gripper command in a plan."""
    g = plan.grip.at[0 if side == "left" else 1].set(grip)
    if side == "left":
        return dataclasses.replace(plan, arm_l=q, grip=g)
    return dataclasses.replace(plan, arm_r=q, grip=g)


def grasp(obs, side: str, p_obj, spot_xy, spot_yaw, *, point=FWD_DOWN, approach=0.07, close_at=0.028,
          waist_pitch=0.2, walk_tol=0.05, height=None, lift=0.0, hover=0.08, hold_height=False,
          measured_waist=False, close_z=0.015, obj_yaw=None, hold_above=0.02, boost=0.6, align_tol=0.05,
          align_tol_low=None, engaged_walk_tol=None, descend_step=None, rise_first=False, hover_step=None):
    """Walk to ``spot`` (pelvis xy, yaw), then squat / reach to ``p_obj`` from ``approach`` m behind along the
    pointing direction and close the gripper when the grasp site is within ``close_at``. ``boost``: the
    proportional correction of ``reach`` (lower = less swing across a small object while closing in; at 0.6
    the hand held over a target limit-cycles +-2-3 cm, at <= 0.3 it settles to ~1.5 cm).

    ``align_tol``: the hand comes down from ``hover`` only once it is this close (horizontally) to the
    pre-grasp point; with ``align_tol_low`` a hand already below half the hover height keeps descending
    while within that (looser) distance (a hysteresis: no bobbing between the two targets).
    ``engaged_walk_tol``: once the hand is within 15 cm of the object the base re-walks only past this
    position error (and 0.3 rad): a small pelvis drift otherwise switched to the walking plan, whose arms are
    at rest, and the reaching hand dropped ~25 cm. ``descend_step``: once aligned, the target's height is at
    most this far below the hand's (a slow descent, no overshoot across the object). ``rise_first``: a hand
    below the hover height and off the object first rises straight up to it (moving over diagonally, the
    fingertips swept into a tall object's top). ``hover_step``: moving over to the hover point, the target is at
    most this far from the hand horizontally (a fast swing overshot the object by ~7 cm)."""
    vx, vy, wz, e_pos, e_yaw = base_to(obs, spot_xy, spot_yaw)
    walking = (e_pos > walk_tol) | (e_yaw > 0.15)
    if engaged_walk_tol is not None:
        engaged = jnp.linalg.norm(obs["privileged"][f"grasp_{side}"] - p_obj) < 0.15
        walking = jnp.where(engaged, (e_pos > engaged_walk_tol) | (e_yaw > 0.3), walking)
    pt = heading_dir(obs, *point)
    fy = jnp.asarray(FINGERS_Y)
    if obj_yaw is not None:
        # square the fingers to the (4-fold symmetric) object: rotate the approach about z by the object's
        # yaw relative to the heading, folded into [-pi/4, pi/4] (a corner between the fingers leaves
        # ~7 mm clearance per finger; squared, ~1.5 cm, more than the hand's tracking error)
        a = jnp.mod(ctl.wrap(obj_yaw - yaw_now(obs)) + np.pi / 4, np.pi / 2) - np.pi / 4
        rz = _axis_rot(jnp.array([0.0, 0.0, 1.0]), a)
        pt, fy = rz @ pt, rz @ fy
    pt_w = world_from_heading(obs, pt)
    site = obs["privileged"][f"grasp_{side}"]
    pre = p_obj - approach * pt_w
    dist = jnp.linalg.norm(site - p_obj)
    tgt = jnp.where((jnp.linalg.norm(site - pre) < 0.03) | (dist < approach - 0.01), p_obj, pre)
    # come in from above: until the hand is over the pre-grasp point, aim ``hover`` m higher
    off = jnp.linalg.norm(site[:2] - pre[:2])
    far = off > align_tol
    if align_tol_low is not None:
        far = jnp.where(site[2] < pre[2] + hover / 2, off > align_tol_low, far)
    far = far & (dist > approach - 0.01)
    if descend_step is not None:
        tgt = tgt.at[2].set(jnp.maximum(tgt[2], site[2] - descend_step))
    h_pt = pre + jnp.array([0.0, 0.0, hover])
    if hover_step is not None:
        d = h_pt[:2] - site[:2]
        h_pt = h_pt.at[:2].set(site[:2] + d * jnp.minimum(1.0, hover_step / jnp.maximum(jnp.linalg.norm(d), 1e-6)))
    tgt = jnp.where(far, h_pt, tgt)
    if rise_first:
        rise = far & (site[2] < pre[2] + hover - 0.03) & (off > 0.04)
        tgt = jnp.where(rise, jnp.stack([site[0], site[1], pre[2] + hover]), tgt)
    tgt = tgt + jnp.array([0.0, 0.0, lift])
    # the squat depth follows the object, not the moving target (no bobbing while approaching)
    h = height_for(p_obj[2] + lift) if height is None else jnp.asarray(height, jnp.float32)
    # ... but the pelvis goes no lower while the hand is still below the object and away from it: squatting
    # first brings the hanging hand under the support's edge (the fingers then catch on it)
    if hold_height:
        _, h_now = current(obs)
        h = jnp.where(far & (site[2] < p_obj[2] + hold_above), jnp.maximum(h, h_now), h)
    waist = jnp.array([0.0, 0.0, jnp.where(h < 0.66, waist_pitch, 0.0)])
    # IK with the *measured* waist: squatting, the torso pitches ~0.5 rad while 0.2 is planned, and IK for
    # the planned waist put the hand 10-15 cm below / behind the object
    w_ik = current(obs)[0][g1.WAIST] if measured_waist else waist
    q = reach(obs, side, tgt, h, w_ik, pt, fy, boost=boost)
    reach_plan = with_arm(dataclasses.replace(standing(0.0, 0.0, 0.0, h), waist=waist), side, q,
                          jnp.where((dist < close_at) & (jnp.abs(site[2] - p_obj[2]) < close_z), 0.0, 1.0))
    return select(walking, standing(vx, vy, wz), reach_plan), dist


def carry(obs, side: str, p_drop, spot_xy, spot_yaw, *, point=FWD_DOWN, release_xy=0.05, release_z=0.04,
          carry_xy=(0.32, -0.2), walk_tol=0.06, waist=None, height=None, lift_to=None, carry_z=None,
          over_first=False, over_step=None, vmax=0.3, wmax=0.7, keep_clear=None):
    """Holding an object: walk to ``spot`` with the hand at a carry pose, then bring the grasp site to
    ``p_drop`` and open when it is within ``release_xy`` horizontally and ``release_z`` vertically.
    With ``lift_to`` the hand first rises straight up to that height before the robot walks (to clear
    the container the object came out of); ``carry_z`` is the hand's height while walking (default: the
    drop height). ``over_first``: once arrived, the hand first moves over the drop point at the carry
    height and only then comes down (reaching diagonally down, the hanging object caught the support's
    edge). ``over_step``: with ``over_first``, the hand moves over at most this far (horizontally) a query (the arm
    swinging 15 cm across in joint space dipped the hanging object onto the table's edge). ``vmax`` /
    ``wmax``: the base's speed limits while carrying. ``keep_clear = (clear_x, clear_y, rise_z)``: keep the hand
    at world x <= ``clear_x`` while lifting once the grasp site is above ``rise_z``, and at the carry pose while
    it lies at world y <= ``clear_y`` (Retrieve Item: a bag lifted out of the drawer or swung past the cabinet
    struck the cabinet's top edge and slipped out of the jaws)."""
    vx, vy, wz, e_pos, e_yaw = base_to(obs, spot_xy, spot_yaw, vmax=vmax, wmax=wmax)
    arrived = (e_pos < walk_tol) & (e_yaw < 0.2)
    site = obs["privileged"][f"grasp_{side}"]
    cxy = carry_xy if side == "right" else (carry_xy[0], -carry_xy[1])
    z_carry = p_drop[2] if carry_z is None else carry_z
    hold = point_in_heading(obs, cxy, z_carry)
    if keep_clear is not None:
        clear_x, clear_y, rise_z = keep_clear
        hold = hold.at[0].set(jnp.where(hold[1] < clear_y, jnp.minimum(hold[0], clear_x), hold[0]))
    drop = p_drop
    if over_first:
        over = p_drop.at[2].set(jnp.maximum(p_drop[2], z_carry))
        if over_step is not None:
            d = over[:2] - site[:2]
            over = over.at[:2].set(site[:2] + d * jnp.minimum(1.0, over_step / jnp.maximum(jnp.linalg.norm(d), 1e-6)))
        drop = jnp.where(jnp.linalg.norm(site[:2] - p_drop[:2]) > release_xy, over, p_drop)
    tgt = jnp.where(arrived, drop, hold)
    # (not once arrived: the drop point may be below ``lift_to``)
    lifting = jnp.zeros((), bool) if lift_to is None else ~arrived & (site[2] < lift_to - 0.02)
    if lift_to is not None:
        up = site.at[2].set(lift_to + 0.03)
        if keep_clear is not None:
            up = up.at[0].set(jnp.where(site[2] > rise_z, jnp.minimum(site[0], clear_x), site[0]))
        tgt = jnp.where(lifting, up, tgt)
        vx, vy, wz = (jnp.where(lifting, 0.0, v) for v in (vx, vy, wz))
        arrived = arrived & ~lifting
    h = height_for(tgt[2]) if height is None else jnp.asarray(height, jnp.float32)
    w = jnp.zeros(3) if waist is None else waist
    pt = heading_dir(obs, *point)
    q = reach(obs, side, tgt, h, w, pt, jnp.asarray(FINGERS_Y))
    release = arrived & (jnp.linalg.norm(site[:2] - p_drop[:2]) < release_xy) & (jnp.abs(site[2] - p_drop[2]) < release_z)
    base = standing(jnp.where(arrived, 0.0, vx), jnp.where(arrived, 0.0, vy), jnp.where(arrived, 0.0, wz), h)
    return with_arm(dataclasses.replace(base, waist=w), side, q, jnp.where(release, 1.0, 0.0))


def facing(obs, p_xy, offset_yaw=0.0):
    """Yaw that faces the world point ``p_xy`` from the current pelvis position (plus an offset)."""
    d = p_xy - obs["root"][:2]
    return jnp.arctan2(d[1], d[0]) + offset_yaw


# ------------------------------------------------------------------------------------- interfaces
def token_policy(plan_fn):
    """``plan_fn(obs) -> Plan`` -> a policy ``(params, obs, rng) -> (H, 66)`` through the tokenizer encoder
    (``params`` = tokenizer params): the unified motion-token interface."""

    def policy(params, obs, rng, horizon: int = common.HORIZON):
        del rng
        return chunk(params, obs, plan_fn(obs), horizon)

    return policy


def hierarchical_chunk(obs, plan: Plan, horizon: int = common.HORIZON):
    """The same plan in the hierarchical interface (envs/controller.hierarchical_targets): (H, 25) =
    waist 3 + arms 14 | base command (vx, vy, wz, height, roll, pitch) | grippers 2. The legs are left to
    the gait generator, so foot placement for a task cannot be expressed."""
    frames = plan_frames(obs, plan, horizon)[:horizon]
    grip = jnp.tile(jnp.clip(plan.grip, 0.0, 1.0)[None], (horizon, 1))
    return jnp.concatenate([frames[:, 6 + 12:], frames[:, :6], grip], axis=-1)


def hierarchical_policy(plan_fn):
    """``plan_fn(obs) -> Plan`` -> a policy ``(params, obs, rng) -> (H, 25)`` (params unused)."""

    def policy(params, obs, rng, horizon: int = common.HORIZON):
        del params, rng
        return hierarchical_chunk(obs, plan_fn(obs), horizon)

    return policy
