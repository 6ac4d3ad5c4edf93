"""LeRobot writer/reader round trips and GR00T modality sub-keys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wam_jax.data.lerobot import DatasetError, LeRobotDataset, LeRobotWriter
from wam_jax.data.synthetic import g1_episode


def _episodes(n=3, length=23, size=32, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        ep = g1_episode(rng, ("walk forward", "turn left", "squat down")[i % 3], length + i, size)
        out.append(ep)
    return out


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_roundtrip_identical(tmp_path, version):
    eps = _episodes()
    w = LeRobotWriter(tmp_path / "ds", fps=50, version=version, embodiment="g1_sim", lossless=True)
    tasks = []
    for ep in eps:
        task = ("walk forward", "turn left", "walk forward")[len(tasks)]
        tasks.append(task)
        w.add_episode(videos={"observation.images.ego": ep["frames"]},
                      columns={"observation.state": ep["state"], "action": ep["action"]}, task=task)
    w.finalize()
    ds = LeRobotDataset(tmp_path / "ds")
    ds.validate()
    assert ds.version == version and ds.num_episodes == 3 and ds.fps == 50.0 and ds.embodiment == "g1_sim"
    assert sorted(ds.tasks.values()) == ["turn left", "walk forward"]
    for i, ep in enumerate(eps):
        cols = ds.episode_columns(i)
        np.testing.assert_array_equal(cols["observation.state"], ep["state"])
        np.testing.assert_array_equal(cols["action"], ep["action"])
        np.testing.assert_array_equal(cols["frame_index"], np.arange(len(ep["state"])))
        assert ds.task_of(int(cols["task_index"][0])) == tasks[i]
        n = len(ep["frames"])
        idx = np.array([n - 1, 0, 5, 5, 12])  # unordered, repeated, last frame
        np.testing.assert_array_equal(ds.read_frames(i, "observation.images.ego", idx), ep["frames"][idx])
    # the global stats the writer stores agree with the data
    st = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    allstate = np.concatenate([e["state"] for e in eps])
    np.testing.assert_allclose(st["observation.state"]["max"], allstate.max(0), rtol=1e-6)
    np.testing.assert_allclose(st["observation.state"]["mean"], allstate.mean(0), rtol=1e-5, atol=1e-6)


def test_lossy_video_close_and_resized(tmp_path):
    ep = _episodes(1, 30, 64)[0]
    w = LeRobotWriter(tmp_path / "ds", fps=30, embodiment="g1_sim")
    w.add_episode(videos={"observation.images.ego": ep["frames"]},
                  columns={"observation.state": ep["state"], "action": ep["action"]}, task="walk forward")
    w.finalize()
    ds = LeRobotDataset(tmp_path / "ds")
    f = ds.read_frames(0, "observation.images.ego", [3, 29]).astype(int)
    err = np.abs(f - ep["frames"][[3, 29]]).mean()
    assert err < 10  # h264 crf 18, yuv420p on sharp synthetic edges
    assert err < np.abs(f - ep["frames"][[4, 28]]).mean() / 2  # and it is that frame, not a neighbour
    small = ds.read_frames(0, "observation.images.ego", [3], size=16)
    assert small.shape == (1, 16, 16, 3)
    # area resize of the decoded frame ~ the block mean of the original frame
    ref = ep["frames"][3].reshape(16, 4, 16, 4, 3).mean((1, 3))
    assert np.abs(small[0] - ref).mean() < 8


def test_modality_subkeys(tmp_path):
    ep = _episodes(1)[0]
    modality = {"state": {"joints": {"start": 0, "end": 29}, "gripper": {"start": 29, "end": 31}},
                "action": {"token": {"start": 0, "end": 64}, "gripper": {"start": 64, "end": 66}},
                "video": {"ego_view": {"original_key": "observation.images.ego"}}}
    w = LeRobotWriter(tmp_path / "ds", fps=50, modality=modality)
    w.add_episode(videos={"observation.images.ego": ep["frames"]},
                  columns={"observation.state": ep["state"], "action": ep["action"]}, task="t")
    w.finalize()
    ds = LeRobotDataset(tmp_path / "ds")
    assert ds.resolve_key("state.gripper") == ("observation.state", slice(29, 31))
    cols = ds.episode_columns(0, ["state.gripper", "action.gripper", "action"])
    np.testing.assert_array_equal(cols["state.gripper"], ep["state"][:, 29:31])
    np.testing.assert_array_equal(cols["action.gripper"], ep["action"][:, 64:66])
    assert ds.video_key_for("video.ego_view") == "observation.images.ego"
    with pytest.raises(DatasetError, match=r"state\.elbow.*modality"):
        ds.resolve_key("state.elbow")
