"""Write a small dataset with the real `lerobot` package's own writer (run with lerobot's Python).

    <lerobot-venv>/bin/python tests/data/lerobot_reference_writer.py OUT_DIR

Writes OUT_DIR/dataset (LeRobot's current format, written by LeRobotDataset.create/add_frame/
save_episode/finalize with its default AV1 encoder) and OUT_DIR/expected.npz with the exact arrays that
were fed in, so our reader can be checked against both. Only numpy + lerobot here: no wam_jax import.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def frames_for(ep: int, n: int, size: int = 32) -> np.ndarray:
    """Smooth, codec-friendly frames whose content encodes (episode, frame index)."""
    yy, xx = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    out = np.zeros((n, size, size, 3), np.uint8)
    for t in range(n):
        out[t, ..., 0] = (xx * 6 + 7 * t) % 256
        out[t, ..., 1] = (yy * 6 + 40 * ep) % 256
        out[t, ..., 2] = np.uint8(min(255, 8 * t))
    return out


def main(out: str) -> None:
    from lerobot import __version__
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(out)
    root = out / "dataset"
    features = {
        "observation.images.ego": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (35,), "names": None},
        "action": {"dtype": "float32", "shape": (66,), "names": None},
    }
    ds = LeRobotDataset.create(repo_id="wam_jax/lerobot_reference", fps=50, features=features, root=root,
                               robot_type="unitree_g1", use_videos=True)
    rng = np.random.default_rng(0)
    lengths, tasks = [24, 31, 27], ["walk forward", "turn left", "walk forward"]
    expected = {}
    for ep, (n, task) in enumerate(zip(lengths, tasks, strict=True)):
        state = rng.normal(size=(n, 35)).astype(np.float32)
        action = rng.uniform(-1, 1, size=(n, 66)).astype(np.float32)
        frames = frames_for(ep, n)
        for t in range(n):
            ds.add_frame({"observation.images.ego": frames[t], "observation.state": state[t], "action": action[t],
                          "task": task})
        ds.save_episode()
        expected[f"state_{ep}"], expected[f"action_{ep}"], expected[f"frames_{ep}"] = state, action, frames
    ds.finalize()
    np.savez_compressed(out / "expected.npz", **expected)
    (out / "writer.json").write_text(json.dumps({"lerobot": __version__, "lengths": lengths, "tasks": tasks}))
    print("wrote", root)


if __name__ == "__main__":
    main(sys.argv[1])
