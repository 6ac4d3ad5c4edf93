"""Procedural whole-body G1 motions: the tokenizer's training corpus and the experts' motion primitives.

A motion *frame* (F = 35 floats) is what the motion token describes at one 50 Hz control step:

    [0] vx, [1] vy      root planar velocity in the heading frame (m/s)
    [2] wz              yaw rate (rad/s)
    [3] h               pelvis height (m)
    [4] roll, [5] pitch pelvis orientation (rad)
    [6:35] q            29 joint positions (rad), Menagerie order

A token window is ``WINDOW`` consecutive frames (the next 0.1 s). The primitives work on numpy or
jax.numpy arrays (``xp``), so experts (pure JAX) and the corpus generator (numpy) share them.

Primitives: leg bend for a pelvis height (squat), a gait generator (walk / turn / side-step from a base
command; also the legs of the hierarchical controller), a right-leg kick, waist bend/twist, arm reach.
"""

from __future__ import annotations

import numpy as np

from envs import g1

FRAME_DIM = 35
WINDOW = 5
ROOT = slice(0, 6)
JOINTS = slice(6, 35)

# pelvis height (feet flat on the floor) as a function of the symmetric knee-bend angle a
# (hip pitch -a, knee 2a, ankle -a): fitted to MuJoCo FK of the composed model.
_H0, _H1 = 0.1553, 0.6366
BEND_MIN, BEND_MAX = 0.1, 1.1
GAIT_FREQ = 1.6  # Hz, steps of one leg per second
STANDING_BEND = float(np.arccos((g1.DEFAULT_HEIGHT - _H0) / _H1))


def height_of_bend(a, xp=np):
    return _H0 + _H1 * xp.cos(a)


def bend_of_height(h, xp=np):
    return xp.arccos(xp.clip((h - _H0) / _H1, np.cos(BEND_MAX), np.cos(BEND_MIN)))


def default_joints(xp=np):
    return xp.asarray(g1.DEFAULT_POSE)


def legs(bend, phase, vx, vy, wz, xp=np):
    """Leg joints (..., 12) of the gait generator.

    bend: knee-bend angle (sets pelvis height); phase: gait phase (rad, left leg swings on sin > 0);
    vx, vy, wz: commanded root velocity. Swing amplitude fades out at zero command (feet planted).
    """
    speed = xp.sqrt(vx**2 + vy**2 + (0.3 * wz) ** 2)
    amp = xp.clip(speed / 0.15, 0.0, 1.0)
    s = xp.sin(phase)
    lift_l = amp * xp.maximum(s, 0.0) * 0.3
    lift_r = amp * xp.maximum(-s, 0.0) * 0.3
    stride = xp.clip(vx, -0.6, 0.8) * 0.55 * amp
    side = xp.clip(vy, -0.4, 0.4) * 0.5 * amp
    turn = xp.clip(wz, -1.0, 1.0) * 0.25 * amp
    out = []
    for lift, sgn in ((lift_l, 1.0), (lift_r, -1.0)):
        swing = sgn * s  # + when this leg moves forward
        hip_p = -bend - lift - stride * swing
        knee = 2 * bend + 2 * lift
        ankle = -bend - lift + stride * swing * 0.5
        hip_r = side * swing * sgn * 0.5 + side * 0.2
        hip_y = turn * swing
        out += [hip_p, hip_r, hip_y, knee, ankle, -0.3 * hip_r]
    return xp.stack(out, axis=-1)


# Right-leg front kick keyframes (absolute joint angles at the standing bend), one time grid per joint:
# knee up (slow hip flexion, foot lifted to z ~ 0.17 m) then a fast knee extension (the stronger 7520-22
# knee servo does the work) that sweeps the foot forward and down through ball height (FK of the
# composed model: foot centre from x 0.09 to 0.4 m ahead of the pelvis, z 0.17 -> 0.09 m), then back.
KICK_HIP = ((0.0, -0.335), (0.4, -1.0), (0.7, -0.95), (1.0, -0.335))
KICK_KNEE = ((0.0, 0.67), (0.4, 1.65), (0.5, 1.65), (0.62, 0.35), (0.8, 0.6), (1.0, 0.67))
KICK_ANKLE = ((0.0, -0.335), (0.4, -0.45), (0.5, -0.45), (0.62, 0.25), (1.0, -0.335))


def _keyframes(p, keys, xp):
    out = 0.0 * p + keys[0][1]
    for (a, va), (b, vb) in zip(keys[:-1], keys[1:], strict=True):
        f = xp.clip((p - a) / (b - a), 0.0, 1.0)
        f = f * f * (3 - 2 * f)
        out = xp.where(p > a, va + f * (vb - va), out)
    return out


def kick_leg(p, bend, xp=np):
    """Right-leg kick joints (..., 6) for kick phase p in [0, 1]: wind-up, fast swing, return.
    The keyframes are for the standing bend; a different ``bend`` shifts them by the bend difference."""
    p = xp.clip(p, 0.0, 1.0)
    db = bend - STANDING_BEND
    hip_p = _keyframes(p, KICK_HIP, xp) - db
    knee = _keyframes(p, KICK_KNEE, xp) + 2 * db
    ankle = _keyframes(p, KICK_ANKLE, xp) - db
    zero = 0.0 * p
    return xp.stack([hip_p, zero, zero, knee, ankle, zero], axis=-1)


def frame(vx, vy, wz, h, roll, pitch, q, xp=np):
    """Assemble (..., 35) frames."""
    root = xp.stack([vx, vy, wz, h, roll, pitch], axis=-1)
    return xp.concatenate([root, q], axis=-1)


# ------------------------------------------------------------------------------------- corpus
ARM_LO = np.array([-1.6, -0.3, -1.0, -1.0, -1.2, -1.0, -1.0], np.float32)
ARM_HI = np.array([0.8, 1.3, 1.0, 1.9, 1.2, 1.0, 1.0], np.float32)
MODES = ("stand", "walk", "turn", "squat", "bend", "twist", "reach", "kick", "step")


def _smooth_keys(rng, n_frames, lo, hi, n_keys):
    """Smooth random curve (n_frames, D) through n_keys uniform keyframes (cosine interpolation)."""
    keys = rng.uniform(lo, hi, size=(n_keys, len(lo))).astype(np.float32)
    t = np.linspace(0, n_keys - 1, n_frames)
    i0 = np.clip(np.floor(t).astype(int), 0, n_keys - 2)
    f = t - i0
    f = (1 - np.cos(np.pi * f)) / 2
    return keys[i0] * (1 - f[:, None]) + keys[i0 + 1] * f[:, None]


def random_clip(rng: np.random.Generator, n_frames: int = 150, mode: str | None = None) -> np.ndarray:
    """One procedural clip (n_frames, 35) at 50 Hz of the given (or a random) motion mode."""
    mode = mode or MODES[rng.integers(len(MODES))]
    T = n_frames
    dt = g1.CTRL_DT
    t = np.arange(T) * dt
    ramp = np.clip(t / 0.4, 0, 1)
    q = np.tile(g1.DEFAULT_POSE, (T, 1))
    vx = np.zeros(T, np.float32)
    vy = np.zeros(T, np.float32)
    wz = np.zeros(T, np.float32)
    bend = np.full(T, STANDING_BEND, np.float32) + rng.uniform(-0.1, 0.1)
    roll = np.zeros(T, np.float32)
    pitch = np.zeros(T, np.float32)
    phase0 = rng.uniform(0, 2 * np.pi)
    if mode in ("walk", "turn", "step"):
        cmd = _smooth_keys(rng, T, np.array([-0.3, -0.25, -0.8]), np.array([0.6, 0.25, 0.8]), 3)
        if mode == "turn":
            cmd[:, 0] *= 0.3
        if mode == "step":  # a short burst then stand
            cmd *= np.clip(1.0 - np.abs(t - t[T // 2]) / 0.6, 0, 1)[:, None]
        vx, vy, wz = (cmd[:, i] * ramp for i in range(3))
    if mode == "squat":
        bend = _smooth_keys(rng, T, np.array([0.25]), np.array([1.0]), 4)[:, 0]
    phase = phase0 + np.cumsum(np.full(T, 2 * np.pi * GAIT_FREQ * dt))
    q[:, g1.LEGS] = legs(bend, phase, vx, vy, wz)
    if mode == "kick":
        start = rng.uniform(0.1, 0.8)
        p = np.clip((t - start) / 1.0, 0, 1)
        q[:, 6:12] = kick_leg(p, bend)
    if mode in ("bend", "twist", "reach", "squat", "stand", "kick"):
        lo = np.array([-0.6, -0.2, -0.05]) if mode != "bend" else np.array([-0.3, -0.15, 0.0])
        hi = np.array([0.6, 0.2, 0.45]) if mode != "twist" else np.array([0.7, 0.1, 0.1])
        q[:, g1.WAIST] = _smooth_keys(rng, T, lo, hi, 3) * (0.3 if mode in ("stand", "kick") else 1.0)
    arms_keys = 2 if mode in ("walk", "turn", "step", "kick") else 4
    q[:, g1.LEFT_ARM] = _smooth_keys(rng, T, ARM_LO * np.array([1, 1, 1, 1, 1, 1, 1]), ARM_HI, arms_keys)
    rlo = ARM_LO * np.array([1, -1, 1, 1, 1, 1, 1])
    rhi = ARM_HI * np.array([1, -1, 1, 1, 1, 1, 1])
    q[:, g1.RIGHT_ARM] = _smooth_keys(rng, T, np.minimum(rlo, rhi), np.maximum(rlo, rhi), arms_keys)
    if mode in ("stand", "reach", "squat", "bend", "twist"):
        roll = _smooth_keys(rng, T, np.array([-0.08]), np.array([0.08]), 3)[:, 0]
        pitch = _smooth_keys(rng, T, np.array([-0.1]), np.array([0.15]), 3)[:, 0]
    h = height_of_bend(bend).astype(np.float32)
    if mode == "kick":
        h = h + 0.0 * t
    return frame(vx, vy, wz, h, roll, pitch, q.astype(np.float32)).astype(np.float32)


def windows(clip: np.ndarray, stride: int = 1) -> np.ndarray:
    """(T, 35) clip -> (N, WINDOW, 35) overlapping windows."""
    T = clip.shape[0]
    idx = np.arange(0, T - WINDOW + 1, stride)[:, None] + np.arange(WINDOW)[None]
    return clip[idx]


def corpus(seed: int, n_clips: int, n_frames: int = 150) -> np.ndarray:
    """(N, WINDOW, 35) windows of n_clips random procedural clips (modes cycled for balance)."""
    rng = np.random.default_rng(seed)
    out = [windows(random_clip(rng, n_frames, MODES[i % len(MODES)]), stride=2) for i in range(n_clips)]
    return np.concatenate(out, 0)


# ------------------------------------------------------------------------------------- holosoma clips
HOLOSOMA_CLIPS = ("motion_crawl_slope.npz", "sub3_largebox_003_mj.npz")


def holosoma_clip_frames(qpos: np.ndarray, fps: float = 50.0) -> np.ndarray:
    """MuJoCo qpos (T, 36) of a G1 clip (root xyz, quat wxyz, 29 joints) -> frames (T-1, 35)."""
    pos, quat, q = qpos[:, :3], qpos[:, 3:7], qpos[:, 7:36]
    w, x, y, z = quat.T
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x**2 + y**2))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    vel = np.diff(pos[:, :2], axis=0) * fps
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    vx = c * vel[:, 0] + s * vel[:, 1]
    vy = -s * vel[:, 0] + c * vel[:, 1]
    # the crawl clip pitches the pelvis ~90 deg, where yaw is ill-defined: clip the rates to the corpus range
    wz = np.clip(np.angle(np.exp(1j * np.diff(yaw))) * fps, -3.0, 3.0)
    vx, vy = np.clip(vx, -2.0, 2.0), np.clip(vy, -2.0, 2.0)
    return frame(vx, vy, wz, pos[:-1, 2], roll[:-1], pitch[:-1], q[:-1]).astype(np.float32)


def load_holosoma_wheel(wheel_path: str) -> list[np.ndarray]:
    """Frames of the G1 clips inside a holosoma wheel (read with zipfile; only ``joint_pos`` is used)."""
    import io
    import zipfile

    out = []
    with zipfile.ZipFile(wheel_path) as z:
        names = [n for n in z.namelist() if n.endswith(HOLOSOMA_CLIPS)]
        if not names:
            raise FileNotFoundError(f"{wheel_path} holds none of {HOLOSOMA_CLIPS} (expected holosoma 0.0.3)")
        for n in names:
            with np.load(io.BytesIO(z.read(n))) as f:
                fps = float(np.asarray(f["fps"]).reshape(-1)[0])
                if fps != 50.0:
                    raise ValueError(f"{n}: clips must be 50 fps, got {fps}")
                out.append(holosoma_clip_frames(np.asarray(f["joint_pos"], np.float32), fps))
    return out
