"""Datasets written by the real `lerobot` package (0.6.1, LeRobot v3.0, AV1 video) read by our reader.

Two checks:
* the committed fixture ``fixtures/lerobot_0.6.1_v30`` (written by ``lerobot_reference_writer.py`` with
  lerobot 0.6.1), always;
* a fresh dataset written now by lerobot 0.6.1 from its own virtualenv. lerobot 0.6.1 needs Python >= 3.12
  and torch < 2.12, while our environment is Python 3.11 + torch 2.13, so it lives in a separate venv
  (``$WAM_LEROBOT_VENV``, default ``~/.cache/wam_jax/lerobot-0.6.1-py312``), created on first use with
  ``pip install lerobot[dataset]==0.6.1`` (downloads torch 2.11 from PyPI, ~5 GB, a few minutes once).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wam_jax.data.lerobot import LeRobotDataset

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "fixtures" / "lerobot_0.6.1_v30"
WRITER = HERE / "lerobot_reference_writer.py"
VENV = Path(os.environ.get("WAM_LEROBOT_VENV", Path.home() / ".cache" / "wam_jax" / "lerobot-0.6.1-py312"))


def check_reference(out: Path) -> None:
    """Our reader vs the arrays that were fed to lerobot's writer."""
    meta = json.loads((out / "writer.json").read_text())
    expected = np.load(out / "expected.npz")
    ds = LeRobotDataset(out / "dataset")
    ds.validate()
    assert ds.version == "v3.0" and ds.fps == 50.0
    assert [e.length for e in ds.episodes] == meta["lengths"]
    for i, n in enumerate(meta["lengths"]):
        cols = ds.episode_columns(i)
        np.testing.assert_array_equal(cols["observation.state"], expected[f"state_{i}"])
        np.testing.assert_array_equal(cols["action"], expected[f"action_{i}"])
        assert ds.task_of(int(cols["task_index"][0])) == meta["tasks"][i]
        ref = expected[f"frames_{i}"].astype(np.int32)
        got = ds.read_frames(i, "observation.images.ego", np.arange(n)).astype(np.int32)
        err = np.abs(got - ref).mean(axis=(1, 2, 3))
        assert err.max() < 12, err  # AV1 crf 30 on 32x32 frames
        # frame-accurate: every decoded frame is closest to its own index (not a neighbour)
        for t in range(n):
            cand = [c for c in (t - 1, t, t + 1) if 0 <= c < n]
            d = [np.abs(got[t] - ref[c]).mean() for c in cand]
            assert cand[int(np.argmin(d))] == t, (i, t, d)
        # random access inside the concatenated file (episode i starts at from_timestamp)
        sel = np.array([n - 1, 0, n // 2])
        np.testing.assert_array_equal(ds.read_frames(i, "observation.images.ego", sel), got[sel])


def test_reads_committed_lerobot_fixture():
    assert json.loads((FIXTURE / "writer.json").read_text())["lerobot"] == "0.6.1"
    check_reference(FIXTURE)


@pytest.fixture(scope="session")
def lerobot_python() -> Path:
    from experiments.bench_data import _python312, ensure_lerobot_venv

    if _python312() is None and not (VENV / "bin" / "python").exists():
        pytest.skip("lerobot 0.6.1 requires Python >= 3.12 and none is installed on this machine; the committed "
                    "fixture written by lerobot 0.6.1 is still checked")
    return ensure_lerobot_venv(VENV)


def test_reads_dataset_written_now_by_lerobot(lerobot_python, tmp_path):
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path / "hf"))
    env.pop("PYTHONPATH", None)
    r = subprocess.run([str(lerobot_python), str(WRITER), str(tmp_path)], capture_output=True, text=True,
                       env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    check_reference(tmp_path)


def test_our_v30_writer_matches_lerobot_layout(tmp_path):
    """Files our v3.0 writer produces have the same names/columns as lerobot's (so lerobot can read them)."""
    import pyarrow.parquet as pq

    from wam_jax.data.lerobot import LeRobotWriter

    exp = np.load(FIXTURE / "expected.npz")
    w = LeRobotWriter(tmp_path / "ours", fps=50, version="v3.0")
    for i in range(2):
        w.add_episode(videos={"observation.images.ego": exp[f"frames_{i}"]},
                      columns={"observation.state": exp[f"state_{i}"], "action": exp[f"action_{i}"]}, task="t")
    w.finalize()
    ours, theirs = tmp_path / "ours", FIXTURE / "dataset"
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        a = set(pq.read_schema(ours / rel).names)
        b = {n for n in pq.read_schema(theirs / rel).names if not n.startswith("stats/") and n != "__index_level_0__"}
        assert b <= a | {"meta/episodes/chunk_index", "meta/episodes/file_index"}, (rel, b - a)
    assert (ours / "videos/observation.images.ego/chunk-000/file-000.mp4").is_file()
    info_o, info_t = (json.loads((d / "meta/info.json").read_text()) for d in (ours, theirs))
    assert info_o["data_path"] == info_t["data_path"] and info_o["video_path"] == info_t["video_path"]


def test_lerobot_reads_our_v30_dataset_same_windows(lerobot_python, tmp_path):
    """lerobot's own LeRobotDataset on a dataset our writer made: same state, same action chunks (clamped at
    episode ends) and the same frame windows as our pipeline's SampleBuilder."""
    from wam_jax.data.loader import SampleBuilder, Window
    from wam_jax.data.synthetic import write_g1_dataset

    root = write_g1_dataset(tmp_path / "ours", episodes=3, length=30, size=32, version="v3.0", lossless=True)
    ours = LeRobotDataset(root)
    picks = [(0, 0), (0, 17), (1, 29), (2, 5)]  # (episode, t): includes windows running past the end
    gidx = [sum(e.length for e in ours.episodes[:ep]) + t for ep, t in picks]
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path / "hf"))
    env.pop("PYTHONPATH", None)
    out = tmp_path / "theirs.npz"
    r = subprocess.run([str(lerobot_python), str(HERE / "lerobot_reference_reader.py"), str(root), str(out), "50",
                        *map(str, gidx)], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    theirs = np.load(out)
    tasks = json.loads(Path(str(out) + ".json").read_text())["tasks"]
    sb = SampleBuilder(1, [ours], [Window(9, 2, 16, 32)], ["observation.images.ego"], [None], {},
                       {p: i for i, p in enumerate(sorted(set(ours.tasks.values())))})
    for j, (ep, t) in enumerate(picks):
        assert (int(theirs[f"episode_{j}"]), int(theirs[f"frame_{j}"])) == (ep, t)
        cols = ours.episode_columns(ep)
        n = len(cols["action"])
        np.testing.assert_array_equal(theirs[f"state_{j}"], cols["observation.state"][t])
        np.testing.assert_array_equal(theirs[f"action_{j}"], cols["action"][np.minimum(t + np.arange(16), n - 1)])
        mine = sb((0, ep, t))["frames"].astype(int)
        # lerobot returns float frames in [0, 1]; after *255 and rounding they match ours to +-1
        assert np.abs(mine - theirs[f"frames_{j}"].astype(int)).max() <= 1
        assert tasks[j] == ours.task_of(int(cols["task_index"][t]))


if __name__ == "__main__":  # regenerate the committed fixture: python tests/data/test_data_lerobot_reference.py
    shutil.rmtree(FIXTURE, ignore_errors=True)
    subprocess.run([str(VENV / "bin" / "python"), str(WRITER), str(FIXTURE)], check=True)
    shutil.rmtree(FIXTURE / "dataset" / "images", ignore_errors=True)
    sys.exit(0)
