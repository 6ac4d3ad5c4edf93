"""Read samples with the real `lerobot` package's LeRobotDataset (run with lerobot's Python).

    <lerobot-venv>/bin/python tests/data/lerobot_reference_reader.py DATASET_ROOT OUT.npz FPS IDX...

For each global frame index: the 9-frame window at stride 2 and the 16-step action chunk (lerobot's
delta_timestamps, clamped at episode ends), the state and the task string. Only numpy + lerobot here.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(root: str, out: str, fps: float, idx: list[int]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/reference", root=root, video_backend="pyav",
                        delta_timestamps={"observation.images.ego": [2 * k / fps for k in range(9)],
                                          "action": [k / fps for k in range(16)]})
    res = {}
    tasks = []
    for j, i in enumerate(idx):
        item = ds[i]
        res[f"frames_{j}"] = np.round(item["observation.images.ego"].numpy().transpose(0, 2, 3, 1) * 255).astype(np.uint8)
        res[f"action_{j}"] = item["action"].numpy()
        res[f"state_{j}"] = item["observation.state"].numpy()
        res[f"episode_{j}"] = int(item["episode_index"])
        res[f"frame_{j}"] = int(item["frame_index"])
        tasks.append(item["task"])
    np.savez(out, **res)
    with open(out + ".json", "w") as f:
        json.dump({"tasks": tasks, "len": len(ds)}, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]), [int(x) for x in sys.argv[4:]])
