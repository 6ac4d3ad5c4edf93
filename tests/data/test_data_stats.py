"""Streaming stats vs numpy, merging, JSON round trip, the compute_stats entry point."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wam_jax.data.stats import (
    RunningStats,
    load_norm_stats,
    merge_stats,
    save_norm_stats,
)


def test_streaming_matches_numpy():
    rng = np.random.default_rng(0)
    # batches whose range grows (forces re-binning), a skewed dim, a constant dim
    chunks = [np.stack([rng.normal(0, 1 + i, 3000), rng.exponential(1.0, 3000), np.full(3000, 2.5)], 1)
              for i in range(5)]
    r = RunningStats()
    for c in chunks:
        r.update(c)
    s = r.result()
    x = np.concatenate(chunks)
    assert s.count == len(x)
    np.testing.assert_allclose(s.min, x.min(0))
    np.testing.assert_allclose(s.max, x.max(0))
    np.testing.assert_allclose(s.mean, x.mean(0), rtol=1e-10)
    np.testing.assert_allclose(s.std, x.std(0), rtol=1e-8, atol=1e-12)
    span = x.max(0) - x.min(0)
    for q, got in ((0.01, s.q01), (0.99, s.q99)):
        exact = np.quantile(x, q, axis=0)
        assert np.all(np.abs(got - exact) <= 2e-3 * span + 1e-12), (q, got, exact)
    assert s.q01[2] == 2.5 and s.q99[2] == 2.5


def test_non_finite_rejected():
    r = RunningStats()
    with pytest.raises(ValueError, match="non-finite value at row 1, dim 0"):
        r.update(np.array([[0.0], [np.nan]]))


def test_merge_equals_pooled():
    rng = np.random.default_rng(1)
    a, b = rng.normal(0, 1, (500, 4)), rng.normal(3, 2, (1500, 4))
    ra, rb, rab = RunningStats(), RunningStats(), RunningStats()
    ra.update(a)
    rb.update(b)
    rab.update(np.concatenate([a, b]))
    m, ref = merge_stats([ra.result(), rb.result()]), rab.result()
    np.testing.assert_allclose(m.mean, ref.mean, rtol=1e-10)
    np.testing.assert_allclose(m.std, ref.std, rtol=1e-8)
    np.testing.assert_allclose(m.min, ref.min)
    np.testing.assert_allclose(m.max, ref.max)
    assert np.all(m.q01 <= ref.q01 + 1e-9) and np.all(m.q99 >= ref.q99 - 1e-9)  # min/max mixing


def test_json_roundtrip(tmp_path):
    r = RunningStats()
    r.update(np.arange(12.0).reshape(6, 2))
    stats = {"g1_sim": {"action": r.result()}}
    p = save_norm_stats(tmp_path / "s.json", stats)
    back = load_norm_stats(p)
    for f in ("min", "max", "mean", "std", "q01", "q99"):
        np.testing.assert_array_equal(getattr(back["g1_sim"]["action"], f), getattr(stats["g1_sim"]["action"], f))
    with pytest.raises(FileNotFoundError, match="nope.json does not exist.*compute_stats"):
        load_norm_stats(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text(json.dumps({"format": "x"}))
    with pytest.raises(ValueError, match="bad.json: format 'x'"):
        load_norm_stats(tmp_path / "bad.json")


def test_compute_stats_cli_and_loader_cache(default_data, tmp_path):
    import shutil

    from experiments.compute_stats import main
    from wam_jax.data.lerobot import LeRobotDataset
    from wam_jax.data.stats import dataset_stats_cached

    root = tmp_path / "s3"
    shutil.copytree(default_data / "stage3", root)
    main([str(root)])
    d = json.loads((root / "meta" / "wam_stats.json").read_text())
    ds = LeRobotDataset(root)
    assert d["total_frames"] == ds.num_frames and set(d["embodiments"]) == {"g1_sim"}
    allst = np.concatenate([ds.episode_columns(e.index)["observation.state"] for e in ds.episodes])
    np.testing.assert_allclose(d["embodiments"]["g1_sim"]["observation.state"]["max"], allst.max(0), rtol=1e-6)
    # the loader uses the file: poison it and the poisoned value comes back
    d["embodiments"]["g1_sim"]["action"]["max"][0] = 123.0
    (root / "meta" / "wam_stats.json").write_text(json.dumps(d))
    assert dataset_stats_cached(ds, "g1_sim")["action"].max[0] == 123.0
