"""The simulated G1 embodiment spec ("g1_sim", slot 0): raw LeRobot columns -> padded 64-d state / 66-d action.

Pure python + numpy (no mujoco, no jax): the data pipeline imports this lazily.

Raw ``observation.state`` (35 floats, what SIM/TASKS write):
    [0:29]  joint angles (rad), Menagerie order (envs/g1.py JOINT_NAMES)
    [29:31] gripper openings in [0, 1] (left, right; 1 = fully open)
    [31:34] projected gravity in the pelvis frame (unit vector, ~(0, 0, -1) upright)
    [34:35] pelvis height (m)
Model state (64): sin(q) 29 | cos(q) 29 | gripper 2 | gravity 3 | height 1  (sin/cos not rescaled, the
rest min-max to [-1, 1] from dataset stats). 29 + 29 + 2 + 3 + 1 = 64: no padding, mask all True.

Raw ``action`` (66): 64 motion-token values on the FSQ grid k/16 (2 tokens x 32 dims, already in
[-1, 15/16]: normalisation "none") + 2 gripper commands in [0, 1] (1 = open; min-max to [-1, 1]).
"""

from __future__ import annotations

import numpy as np

NAME = "g1_sim"
SLOT = 0
RAW_STATE_DIM = 35
STATE_DIM = 64
ACTION_DIM = 66
NUM_JOINTS = 29
FPS = 50

# (key, raw slice in observation.state, normalisation, model-state slice)
STATE_PARTS = (
    ("joint_pos", (0, 29), "sincos", (0, 58)),
    ("gripper", (29, 31), "min_max", (58, 60)),
    ("gravity", (31, 34), "min_max", (60, 63)),
    ("pelvis_height", (34, 35), "min_max", (63, 64)),
)
# (key, raw slice in action, normalisation, model-action slice)
ACTION_PARTS = (
    ("motion_token", (0, 64), "none", (0, 64)),
    ("gripper", (64, 66), "min_max", (64, 66)),
)
STATE_COLUMN = "observation.state"
ACTION_COLUMN = "action"
IMAGE_COLUMN = "observation.images.ego"

_SPEC_CACHE = None


def state_to_model(raw: np.ndarray, stats: dict | None = None) -> np.ndarray:
    """(..., 35) raw proprio -> (..., 64) model state. ``stats`` = {"min": (35,), "max": (35,)} of the raw
    column (dataset norm stats; the data pipeline's ``min_max`` rule, dims with max == min -> 0); None
    leaves the min-max parts unscaled (the simulator's raw view)."""
    raw = np.asarray(raw, np.float32)
    if raw.shape[-1] != RAW_STATE_DIM:
        raise ValueError(f"g1_sim {STATE_COLUMN} must have {RAW_STATE_DIM} values, got shape {raw.shape}")
    rest = raw[..., 29:35]
    if stats is not None:
        lo = np.asarray(stats["min"], np.float32)[29:35]
        hi = np.asarray(stats["max"], np.float32)[29:35]
        rng = hi - lo
        ok = rng > 1e-8  # as the data pipeline's min_max: a dim with max == min maps to 0
        rest = np.where(ok, 2 * (rest - lo) / np.where(ok, rng, 1.0) - 1, 0.0).astype(np.float32)
    return np.concatenate([np.sin(raw[..., :29]), np.cos(raw[..., :29]), rest], axis=-1)


def register() -> object | None:
    """Register "g1_sim" with wam_jax.data.transforms when that registry exists; returns the spec object.

    Builds the registry's own ``EmbodimentSpec`` from the tables above (the data engineer's type), so this
    file stays the single definition of the layout."""
    global _SPEC_CACHE
    if _SPEC_CACHE is not None:
        return _SPEC_CACHE
    try:
        from wam_jax.data import transforms
    except ImportError:
        return None
    build = getattr(transforms, "spec_from_parts", None)
    if build is not None:
        spec = build(name=NAME, slot=SLOT, state_column=STATE_COLUMN, action_column=ACTION_COLUMN,
                     state_parts=STATE_PARTS, action_parts=ACTION_PARTS, state_dim=STATE_DIM,
                     action_dim=ACTION_DIM, video_key=IMAGE_COLUMN,
                     description="simulated Unitree G1, 29 DoF + 2 parallel grippers (envs/g1_spec.py)")
        transforms.register_embodiment(spec)
        _SPEC_CACHE = spec
        return spec
    return None
