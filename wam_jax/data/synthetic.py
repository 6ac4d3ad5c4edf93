"""Procedural LeRobot datasets: the embedded default data (``make demo``) and test fixtures.

A scene is a large random texture (smooth colour field, blobs, grid lines) seen through a moving
egocentric camera window. The camera moves as the *actions* say (forward speed, turn rate, height
command), with a walking bob, and a gripper bar at the bottom of the view opens and closes with the
gripper state. So future frames, the state and the action chunk are all predictable from each other:
the data has structure a model can learn, yet builds in seconds.

Datasets (``write_default_datasets(out)``):
  * ``stage1/``            video + prompt only (egocentric pretraining).
  * ``stage2/g1_sim/``     G1 layout (35-d raw state, 66-d token + gripper action).
  * ``stage2/arm7_sim/``   a 7-DoF arm with a gripper (8-d state, 8-d joint-space action).
  * ``stage3/``            G1 sim layout of TEAM.md (observation.images.ego, observation.state 35, action 66).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wam_jax.data.lerobot_writer import LeRobotWriter

G1_PROMPTS = ("walk forward", "turn left", "turn right", "squat down")
ARM_PROMPTS = ("pan the camera left", "pan the camera right", "tilt the camera up")
TOKEN_GRID = np.arange(-16, 16) / 16.0  # SONIC FSQ levels


def make_canvas(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A tileable (size, size, 3) uint8 texture: smooth colour field, blobs, grid lines."""
    yy, xx = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    img = np.zeros((size, size, 3), np.float32)
    for c in range(3):
        fx, fy = rng.integers(1, 4, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        img[..., c] = 0.5 + 0.25 * np.sin(2 * np.pi * fx * xx / size + ph[0]) + \
            0.25 * np.cos(2 * np.pi * fy * yy / size + ph[1])
    for _ in range(24):
        cy, cx = rng.integers(0, size, 2)
        r = rng.integers(6, 24)
        col = rng.uniform(0, 1, 3)
        dy = np.minimum(np.abs(yy - cy), size - np.abs(yy - cy))
        dx = np.minimum(np.abs(xx - cx), size - np.abs(xx - cx))
        m = (dx**2 + dy**2) < r**2 if rng.uniform() < 0.5 else (np.maximum(dx, dy) < r)
        img[m] = col
    img[(yy % 32) == 0] *= 0.3
    img[(xx % 32) == 0] *= 0.3
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def render_view(canvas: np.ndarray, x: float, y: float, size: int, gripper: float | None = None) -> np.ndarray:
    """The (size, size, 3) window of the (tiled) canvas at (x, y); optional gripper bar at the bottom."""
    n = canvas.shape[0]
    rows = (int(round(y)) + np.arange(size)) % n
    cols = (int(round(x)) + np.arange(size)) % n
    view = canvas[rows[:, None], cols[None, :]].copy()
    if gripper is not None:
        h = max(2, size // 10)
        w = int(round(np.clip(gripper, 0, 1) * (size // 2)))
        view[-h:, :] = (40, 40, 40)
        c = size // 2
        view[-h:, c - w // 2 - 2: c - w // 2] = (255, 200, 0)
        view[-h:, c + w // 2: c + w // 2 + 2] = (255, 200, 0)
    return view


def _smooth_noise(rng, t: int, d: int, scale: float = 0.3, smooth: int = 8) -> np.ndarray:
    x = rng.normal(0, 1, (t + smooth, d))
    k = np.ones(smooth) / smooth
    y = np.stack([np.convolve(x[:, i], k, mode="valid")[:t] for i in range(d)], 1)
    return scale * y


def g1_episode(rng: np.random.Generator, task: str, length: int, size: int) -> dict:
    """One G1-layout episode: frames (T,size,size,3), state (T,35), action (T,66)."""
    canvas = make_canvas(rng)
    tok = _smooth_noise(rng, length, 64, 0.4)
    fwd, turn, squat = {"walk forward": (0.8, 0.0, 0.0), "turn left": (0.2, -0.7, 0.0),
                        "turn right": (0.2, 0.7, 0.0), "squat down": (0.0, 0.0, -0.8)}[task]
    tok[:, 0] += fwd
    tok[:, 1] += turn
    tok[:, 2] += squat * np.clip(np.arange(length) / (length / 2), 0, 1)
    tok = TOKEN_GRID[np.clip(np.round(tok * 16) + 16, 0, 31).astype(int)]  # on the FSQ grid
    switch = rng.integers(length // 4, 3 * length // 4)
    g_cmd = np.where(np.arange(length) < switch, 1.0, 0.0) if rng.uniform() < 0.5 else \
        np.where(np.arange(length) < switch, 0.0, 1.0)
    grip_cmd = np.stack([g_cmd, 1.0 - g_cmd], 1) * 0.9 + 0.05
    action = np.concatenate([tok, grip_cmd], 1).astype(np.float32)

    q = np.zeros(29)
    grip = grip_cmd[0].copy()
    height = 0.75
    x, y, phase = rng.uniform(0, 256, 2).tolist() + [0.0]
    states, frames = [], []
    for t in range(length):
        a = action[t]
        speed = 3.0 * a[0]
        bob = 1.5 * np.sin(phase) if abs(a[0]) > 0.1 else 0.0
        frames.append(render_view(canvas, x, y + bob + 60 * (0.75 - height), size, grip[0]))
        gravity = np.array([0.1 * a[1], 0.1 * a[0], -1.0])
        gravity /= np.linalg.norm(gravity)  # a unit vector, tilted by the commanded motion
        states.append(np.concatenate([q, grip, gravity, [height]]))
        # dynamics: the next camera pose and state follow from this step's action
        y -= speed
        x += 3.0 * a[1]
        phase += 0.6
        q = 0.85 * q + 0.15 * 1.5 * a[3:32]
        grip = 0.8 * grip + 0.2 * a[64:66]
        height = 0.9 * height + 0.1 * (0.75 + 0.15 * a[2])
    return {"frames": np.stack(frames), "state": np.stack(states).astype(np.float32), "action": action}


def arm7_episode(rng: np.random.Generator, task: str, length: int, size: int) -> dict:
    """A 7-DoF arm episode: joints 0/1 pan/tilt the wrist camera. state (T,8), action (T,8)."""
    canvas = make_canvas(rng)
    target = _smooth_noise(rng, length, 7, 0.5)
    bias = {"pan the camera left": (-0.6, 0.0), "pan the camera right": (0.6, 0.0),
            "tilt the camera up": (0.0, -0.6)}[task]
    target[:, 0] += bias[0]
    target[:, 1] += bias[1]
    grip_cmd = (np.sin(np.arange(length) / 10 + rng.uniform(0, 6)) > 0).astype(np.float64)
    action = np.concatenate([target, grip_cmd[:, None]], 1).astype(np.float32)
    q = np.zeros(7)
    g = 0.0
    x0, y0 = rng.uniform(0, 256, 2)
    states, frames = [], []
    for t in range(length):
        frames.append(render_view(canvas, x0 + 40 * q[0], y0 + 40 * q[1], size, g))
        states.append(np.concatenate([q, [g]]))
        q = 0.8 * q + 0.2 * action[t, :7]
        g = 0.7 * g + 0.3 * action[t, 7]
    return {"frames": np.stack(frames), "state": np.stack(states).astype(np.float32), "action": action}


def write_g1_dataset(root, *, episodes: int, length: int, size: int = 64, seed: int = 0, video_only=False,
                     version: str = "v2.1", lossless: bool = False, fps: float = 50.0,
                     overwrite: bool = True) -> Path:
    rng = np.random.default_rng(seed)
    w = LeRobotWriter(root, fps=fps, version=version, robot_type="unitree_g1",
                      embodiment=None if video_only else "g1_sim", lossless=lossless, overwrite=overwrite)
    for i in range(episodes):
        task = G1_PROMPTS[i % len(G1_PROMPTS)]
        ep = g1_episode(rng, task, length, size)
        cols = {} if video_only else {"observation.state": ep["state"], "action": ep["action"]}
        w.add_episode(videos={"observation.images.ego": ep["frames"]}, columns=cols, task=task)
    return w.finalize()


def write_arm7_dataset(root, *, episodes: int, length: int, size: int = 64, seed: int = 0,
                       version: str = "v2.1", fps: float = 30.0, overwrite: bool = True) -> Path:
    rng = np.random.default_rng(seed)
    w = LeRobotWriter(root, fps=fps, version=version, robot_type="arm7", embodiment="arm7_sim",
                      overwrite=overwrite)
    for i in range(episodes):
        task = ARM_PROMPTS[i % len(ARM_PROMPTS)]
        ep = arm7_episode(rng, task, length, size)
        w.add_episode(videos={"observation.images.ego": ep["frames"]},
                      columns={"observation.state": ep["state"], "action": ep["action"]}, task=task)
    return w.finalize()


def write_default_datasets(out: str | Path, *, size: int = 64, episodes: int = 8, length: int = 64,
                           seed: int = 0) -> dict[str, Path]:
    """Write stage1/, stage2/{g1_sim,arm7_sim}/ and stage3/ under ``out``; returns their roots."""
    out = Path(out)
    roots = {
        "stage1": write_g1_dataset(out / "stage1", episodes=episodes, length=length, size=size, seed=seed,
                                   video_only=True),
        "stage2/g1_sim": write_g1_dataset(out / "stage2" / "g1_sim", episodes=episodes // 2, length=length,
                                          size=size, seed=seed + 1),
        "stage2/arm7_sim": write_arm7_dataset(out / "stage2" / "arm7_sim", episodes=episodes // 2,
                                              length=length, size=size, seed=seed + 2),
        "stage3": write_g1_dataset(out / "stage3", episodes=episodes, length=length + 16, size=size,
                                   seed=seed + 3),
    }
    return roots
