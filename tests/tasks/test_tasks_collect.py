"""experiments.collect writes the three stage sets as LeRobot v2.1 datasets that the DATA reader reads."""

from __future__ import annotations

import numpy as np

from envs.tasks.base import get_task


def test_collect_writes_readable_stage_sets(tmp_path):
    from experiments.collect import collect_default
    from wam_jax.data.lerobot import LeRobotDataset

    roots = collect_default(tmp_path / "sim", episodes_per_task=1, image_size=16, tasks=["toss_garbage"],
                            max_steps=12, wander_episodes=1, log=lambda *_: None)
    assert set(roots) == {"stage1", "stage2/g1_sim", "stage2/arm7_sim", "stage3"}
    prompt = get_task("toss_garbage").prompt

    s3 = LeRobotDataset(roots["stage3"])
    assert s3.embodiment == "g1_sim" and s3.fps == 50.0 and s3.version == "v2.1"
    cols = s3.episode_columns(0)
    assert cols["observation.state"].shape == (12, 35) and cols["action"].shape == (12, 66)
    tokens = cols["action"][:, :64]
    np.testing.assert_allclose(tokens * 16, np.round(tokens * 16), atol=1e-5)  # on the FSQ grid k/16
    assert tokens.min() >= -1.0 and tokens.max() <= 15 / 16
    assert s3.task_of(int(cols["task_index"][0])) == prompt
    frames = s3.read_frames(0, "observation.images.ego", [0, 11])
    assert frames.shape == (2, 16, 16, 3) and frames.dtype == np.uint8 and frames.std() > 1.0

    s1 = LeRobotDataset(roots["stage1"])
    assert s1.embodiment is None and s1.num_episodes == 2  # task episode + non-task motion
    assert "action" not in s1.episode_columns(0)

    arm = LeRobotDataset(roots["stage2/arm7_sim"])
    acols = arm.episode_columns(0)
    assert arm.embodiment == "arm7_sim"
    assert acols["observation.state"].shape == (12, 8) and acols["action"].shape == (12, 8)
    np.testing.assert_allclose(acols["observation.state"][:, :7], cols["observation.state"][:, 22:29], atol=1e-6)
    assert LeRobotDataset(roots["stage2/g1_sim"]).embodiment == "g1_sim"
