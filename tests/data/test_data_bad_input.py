"""Bad input: each case raises an error naming the dataset and the episode/file, never a wrong batch."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from wam_jax.data.lerobot import DatasetError, LeRobotDataset, LeRobotWriter
from wam_jax.data.loader import collect_prompts, make_iterator
from wam_jax.data.synthetic import write_g1_dataset
from wam_jax.data.video import encode_video

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "lerobot_0.6.1_v30" / "dataset"
EGO = "observation.images.ego"


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return write_g1_dataset(tmp_path_factory.mktemp("bad") / "good", episodes=3, length=30, size=32, seed=3)


@pytest.fixture
def ds_copy(good, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(good, dst)
    return dst


def _cfg(root, **data):
    from wam_jax import configs

    cfg = configs.tiny()
    return replace(cfg, model=replace(cfg.model, wam=replace(cfg.model.wam, image_size=32)),
                   data=replace(cfg.data, dataset=str(root), num_threads=1, **data))


def _first_batch(root, stage=3, **data):
    it = make_iterator(_cfg(root, **data), stage, collect_prompts([root]), batch_size=2)
    return next(it)


def _video(root, ep):
    return root / f"videos/chunk-000/{EGO}/episode_{ep:06d}.mp4"


# ----------------------------------------------------------------------------------------- missing files
def test_missing_dataset_dir(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"stage 3 dataset .*nope does not exist.*make_default_data"):
        make_iterator(_cfg(tmp_path / "nope"), 3, [], batch_size=1)
    with pytest.raises(FileNotFoundError, match=r"collect_prompts: .*nope does not exist"):
        collect_prompts([tmp_path / "nope"])


def test_missing_info_json(ds_copy):
    (ds_copy / "meta" / "info.json").unlink()
    with pytest.raises(DatasetError, match=rf"{ds_copy}: missing meta/info.json"):
        LeRobotDataset(ds_copy)


def test_missing_episodes_jsonl(ds_copy):
    (ds_copy / "meta" / "episodes.jsonl").unlink()
    with pytest.raises(DatasetError, match=rf"{ds_copy}: missing meta/episodes.jsonl"):
        LeRobotDataset(ds_copy)


def test_missing_parquet(ds_copy):
    (ds_copy / "data/chunk-000/episode_000001.parquet").unlink()
    ds = LeRobotDataset(ds_copy)
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 1: data file data/chunk-000/episode_000001.parquet "
                                           "does not exist"):
        ds.validate()


def test_missing_video(ds_copy):
    _video(ds_copy, 2).unlink()
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 2, camera {EGO}: video file .*episode_000002.mp4 "
                                           "does not exist"):
        LeRobotDataset(ds_copy).validate()


# ------------------------------------------------------------------------------------ corrupt / truncated
def test_truncated_mp4_moov_lost(ds_copy):
    """Our writer puts the index (moov) at the end: a cut file cannot be opened at all."""
    p = _video(ds_copy, 1)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 1, camera {EGO}: video file .*episode_000001.mp4 "
                                           "cannot be opened.*corrupt or truncated"):
        LeRobotDataset(ds_copy).read_frames(1, EGO, [0])


def test_truncated_mp4_faststart(tmp_path):
    """lerobot's files keep the index at the front: a cut file opens but its last frames are missing."""
    dst = tmp_path / "lr"
    shutil.copytree(FIXTURE, dst)
    p = dst / f"videos/{EGO}/chunk-000/file-000.mp4"
    p.write_bytes(p.read_bytes()[: int(p.stat().st_size * 0.6)])
    ds = LeRobotDataset(dst)
    ds.read_frames(0, EGO, [0, 5])  # the start of the file is intact
    last = ds.episodes[-1]
    with pytest.raises(DatasetError, match=rf"{dst}: episode 2, camera {EGO}: video file .*file-000.mp4.*"
                                           "(not in the stream; the file is truncated|decoding failed)"):
        ds.read_frames(2, EGO, [last.length - 1])


def test_garbage_mp4(ds_copy):
    _video(ds_copy, 0).write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 0, camera {EGO}: .*episode_000000.mp4 cannot be opened"):
        LeRobotDataset(ds_copy).validate()


def test_corrupt_parquet(ds_copy):
    (ds_copy / "data/chunk-000/episode_000000.parquet").write_bytes(b"not a parquet file")
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 0: data file data/chunk-000/episode_000000.parquet "
                                           "is not a readable parquet"):
        LeRobotDataset(ds_copy).episode_columns(0)


# --------------------------------------------------------------------------------------- lengths / windows
def test_episode_shorter_than_window(tmp_path):
    root = write_g1_dataset(tmp_path / "short", episodes=2, length=12, size=32)  # window = 9 x stride 2 = 17
    with pytest.raises(DatasetError, match=rf"{root}: episodes \[0, 1\] are shorter than the frame window .*17 "
                                           "frames.*skip-short-episodes"):
        _first_batch(root)


def test_short_episode_skipped_when_asked(tmp_path, capsys):
    w = LeRobotWriter(tmp_path / "mixed", fps=50, embodiment="g1_sim")
    from wam_jax.data.synthetic import g1_episode

    rng = np.random.default_rng(0)
    for n in (30, 10):
        ep = g1_episode(rng, "walk forward", n, 32)
        w.add_episode(videos={EGO: ep["frames"]}, columns={"observation.state": ep["state"], "action": ep["action"]},
                      task="walk forward")
    root = w.finalize()
    it = make_iterator(_cfg(root, skip_short_episodes=True), 3, ["walk forward"], batch_size=2)
    assert it.info["sources"][0]["windows"] == 30  # only episode 0's starts
    assert "skipping 1 episodes shorter than 17 frames: [1]" in capsys.readouterr().out


def test_parquet_video_length_mismatch(ds_copy):
    ds = LeRobotDataset(ds_copy)
    frames = ds.read_frames(1, EGO, np.arange(25))  # re-encode episode 1 with 5 frames fewer than its 30 rows
    encode_video(_video(ds_copy, 1), frames, 50)
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 1: video videos/chunk-000/{EGO}/episode_000001.mp4 "
                                           "has 25 frames but the parquet/meta length is 30"):
        LeRobotDataset(ds_copy).validate()


def test_meta_length_mismatch(ds_copy):
    p = ds_copy / "meta" / "episodes.jsonl"
    rows = [json.loads(x) for x in p.read_text().splitlines()]
    rows[2]["length"] = 33
    p.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 2: data/chunk-000/episode_000002.parquet has 30 rows "
                                           "but meta/episodes says length 33"):
        LeRobotDataset(ds_copy).episode_columns(2)


def test_timestamps_not_constant_rate(ds_copy):
    import pyarrow as pa
    import pyarrow.parquet as pq

    f = ds_copy / "data/chunk-000/episode_000001.parquet"
    t = pq.read_table(f)
    ts = t.column("timestamp").to_numpy().copy()
    ts[10:] += 0.04  # two frames dropped at row 10
    pq.write_table(t.set_column(t.column_names.index("timestamp"), "timestamp", pa.array(ts)), f)
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 1: data/chunk-000/episode_000001.parquet row "
                                           r"\d+ has timestamp .* not at a constant 50.0 fps"):
        LeRobotDataset(ds_copy).episode_columns(1)


# ------------------------------------------------------------------------------------------ keys / dims
def test_missing_key_for_spec(tmp_path):
    """A video-only dataset tagged g1_sim has no observation.state / action for stage 3."""
    root = write_g1_dataset(tmp_path / "vo", episodes=1, length=30, size=32, video_only=True)
    with pytest.raises(DatasetError, match=rf"{root}: key 'observation.state' is neither a feature.*embodiment g1_sim "
                                           "state part 'joint_pos'"):
        _first_batch(root, embodiment="g1_sim")


def test_missing_info_key(ds_copy):
    p = ds_copy / "meta" / "info.json"
    info = json.loads(p.read_text())
    del info["fps"]
    p.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=rf"{ds_copy}: meta/info.json lacks required key 'fps'"):
        LeRobotDataset(ds_copy)


def test_column_missing_from_parquet(ds_copy):
    import pyarrow.parquet as pq

    f = ds_copy / "data/chunk-000/episode_000000.parquet"
    t = pq.read_table(f)
    pq.write_table(t.drop(["action"]), f)
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 0: data/chunk-000/episode_000000.parquet lacks "
                                           r"columns \['action'\]"):
        LeRobotDataset(ds_copy).episode_columns(0)


def test_unexpected_dims_vs_spec(tmp_path):
    """A 30-d state column cannot feed the 35-d g1_sim spec."""
    w = LeRobotWriter(tmp_path / "dims", fps=50, embodiment="g1_sim")
    rng = np.random.default_rng(0)
    w.add_episode(videos={EGO: rng.integers(0, 255, (20, 32, 32, 3), dtype=np.uint8)},
                  columns={"observation.state": rng.normal(size=(20, 30)), "action": rng.normal(size=(20, 66))},
                  task="t")
    root = w.finalize()
    with pytest.raises(DatasetError, match=rf"{root}: state key 'observation.state' has 30 dims .* embodiment g1_sim "
                                           r"part 'gripper' reads \[29, 31\)"):
        _first_batch(root)


def test_unexpected_dims_vs_info(ds_copy):
    p = ds_copy / "meta" / "info.json"
    info = json.loads(p.read_text())
    info["features"]["action"]["shape"] = [64]
    p.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=rf"{ds_copy}: episode 0: column 'action' in data/chunk-000/episode_000000"
                                           r".parquet has 66 dims but meta/info.json says shape \[64\]"):
        LeRobotDataset(ds_copy).episode_columns(0)


def test_unknown_prompt(ds_copy):
    it = make_iterator(_cfg(ds_copy), 3, ["some other prompt"], batch_size=1)
    with pytest.raises(KeyError, match=rf"{ds_copy}: episode \d+: prompt '.*' is not in the prompt table.*collect_prompts"):
        next(it)


def test_unknown_embodiment_tag(ds_copy):
    p = ds_copy / "meta" / "info.json"
    info = json.loads(p.read_text())
    info["embodiment"] = "h1_real"
    p.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=rf"{ds_copy}: unknown embodiment 'h1_real'"):
        _first_batch(ds_copy)
