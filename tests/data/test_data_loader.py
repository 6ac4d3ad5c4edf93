"""grain pipeline: batch layout per stage, resume, per-host slicing, window content."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from wam_jax.data.lerobot import LeRobotDataset
from wam_jax.data.loader import collect_prompts, make_iterator


@pytest.fixture(scope="module")
def prompts(default_data):
    return collect_prompts([default_data / "stage1", default_data / "stage2", default_data / "stage3"])


def test_batch_layout_all_stages(tiny_cfg, prompts):
    for stage in (1, 2, 3):
        it = make_iterator(tiny_cfg, stage, prompts, batch_size=3)
        b = next(it)
        assert b["frames"].shape == (3, 9, 32, 32, 3) and b["frames"].dtype == np.uint8
        assert b["prompt_id"].dtype == np.int32 and b["prompt_id"].max() < len(prompts)
        if stage == 1:
            assert set(b) == {"frames", "prompt_id"}
            continue
        assert b["state"].shape == (3, 64) and b["state"].dtype == np.float32
        assert b["state_mask"].shape == (3, 64) and b["state_mask"].dtype == bool
        assert b["actions"].shape == (3, 16, 66) and b["actions"].dtype == np.float32
        assert b["action_mask"].shape == (3, 16, 66) and b["action_mask"].dtype == bool
        assert b["embodiment_id"].dtype == np.int32
        assert np.all(np.abs(b["actions"][b["action_mask"]]) <= 1 + 1e-5)
        assert not b["actions"][~b["action_mask"]].any() and not b["state"][~b["state_mask"]].any()
        assert set(it.norm_stats) == set(it.specs)


def test_stage2_mixes_two_embodiments(tiny_cfg, prompts):
    it = make_iterator(tiny_cfg, 2, prompts, batch_size=8)
    ids = np.concatenate([next(it)["embodiment_id"] for _ in range(4)])
    assert set(ids.tolist()) == {0, 1}
    b = next(it)
    for i, e in enumerate(b["embodiment_id"]):
        assert b["action_mask"][i].sum() == (66 if e == 0 else 8) * 16


def test_resume_exact(tiny_cfg, prompts):
    it = make_iterator(tiny_cfg, 3, prompts, batch_size=2)
    for _ in range(3):
        next(it)
    state = it.get_state()
    want = [next(it) for _ in range(3)]
    it2 = make_iterator(tiny_cfg, 3, prompts, batch_size=2)
    it2.set_state(state)
    for w in want:
        g = next(it2)
        for k in w:
            np.testing.assert_array_equal(w[k], g[k])


def test_per_host_slices_partition_global_stream(tiny_cfg, prompts):
    def key(b):
        return [(int(p), b["frames"][i].tobytes()) for i, p in enumerate(b["prompt_id"])]

    full = make_iterator(tiny_cfg, 1, prompts, batch_size=4)
    glob = key(next(full)) + key(next(full))
    h0 = make_iterator(tiny_cfg, 1, prompts, batch_size=2, process_index=0, process_count=2)
    h1 = make_iterator(tiny_cfg, 1, prompts, batch_size=2, process_index=1, process_count=2)
    a, b = key(next(h0)) + key(next(h0)), key(next(h1)) + key(next(h1))
    assert a == glob[0::2] and b == glob[1::2]


def test_window_content_matches_dataset(tiny_cfg, prompts, default_data):
    """One sample against a direct read: frame stride, clamped end, repeated actions, state at t."""
    from wam_jax.data.loader import SampleBuilder, Window, build_dataset

    _, info, stats, specs = build_dataset(tiny_cfg, 3, prompts, batch_size=1)
    ds = LeRobotDataset(default_data / "stage3")
    L = ds.episode(0).length
    t = L - 5  # near the end: frames clamp, actions repeat the last step
    spec = specs["g1_sim"]
    sb = SampleBuilder(3, [ds], [Window(9, 2, 16, 32)], ["observation.images.ego"], [spec], stats,
            {p: i for i, p in enumerate(prompts)})
    s = sb((0, 0, t))
    fidx = np.minimum(t + 2 * np.arange(9), L - 1)
    np.testing.assert_array_equal(s["frames"], ds.read_frames(0, "observation.images.ego", fidx, size=32))
    cols = ds.episode_columns(0)
    raw = cols["action"][np.minimum(t + np.arange(16), L - 1)]
    exp, _ = spec.normalize_actions({"action": raw}, stats["g1_sim"])
    np.testing.assert_allclose(s["actions"], exp)
    assert np.array_equal(s["actions"][4], s["actions"][15])  # repeated past the end
    st, _ = spec.normalize_state({"observation.state": cols["observation.state"][t]}, stats["g1_sim"])
    np.testing.assert_allclose(s["state"], st)
    assert prompts[s["prompt_id"]] == ds.task_of(int(cols["task_index"][t]))
    np.testing.assert_array_equal(s["state_mask"], spec.state_mask())
    np.testing.assert_array_equal(s["action_mask"], spec.action_mask(16))
    # the builder caches compiled normalizers (closures) after its first sample; it still pickles (grain
    # workers) and the copy gives the same sample
    import pickle
    s2 = pickle.loads(pickle.dumps(sb))((0, 0, t))
    for k in s:
        np.testing.assert_array_equal(s2[k], s[k])


def test_stride_in_seconds(tiny_cfg, prompts):
    cfg = replace(tiny_cfg, data=replace(tiny_cfg.data, frame_stride_seconds=0.06))
    it = make_iterator(cfg, 2, prompts, batch_size=1)
    strides = {s["name"]: s["stride"] for s in it.info["sources"]}
    assert strides == {"g1_sim": 3, "arm7_sim": 2}  # 50 fps and 30 fps sources, ~0.06 s


def test_mixture_weights_respected(tiny_cfg, prompts, default_data):
    from wam_jax.data.mixture import Source

    srcs = [Source("g1", str(default_data / "stage2" / "g1_sim"), 0.8, embodiment="g1_sim"),
            Source("arm", str(default_data / "stage2" / "arm7_sim"), 0.2, embodiment="arm7_sim")]
    it = make_iterator(tiny_cfg, 2, prompts, batch_size=20, sources=srcs)
    ids = np.concatenate([next(it)["embodiment_id"] for _ in range(5)])
    assert abs((ids == 0).mean() - 0.8) <= 0.02


def test_relative_action_parts_zero_padded(tiny_cfg, prompts, default_data):
    """Past the episode end absolute parts repeat the last action, relative parts are zero."""
    from wam_jax.data.loader import SampleBuilder, Window, build_dataset
    from wam_jax.data.mixture import Source
    from wam_jax.data.transforms import EmbodimentSpec, Part, register_embodiment

    try:
        spec = register_embodiment(EmbodimentSpec(
            "arm7_rel_test", 3, state=(Part("observation.state", 0, 8, "none"),),
            action=(Part("action", 0, 7, "none", "delta_q", relative=True), Part("action", 7, 8, "none", "grip"))))
    except ValueError:  # already registered by an earlier run in this process
        from wam_jax.data.transforms import get_embodiment

        spec = get_embodiment("arm7_rel_test")
    src = [Source("arm", str(default_data / "stage2" / "arm7_sim"), 1.0, embodiment="arm7_rel_test")]
    _, _, stats, specs = build_dataset(tiny_cfg, 2, prompts, batch_size=1, sources=src)
    ds = LeRobotDataset(default_data / "stage2" / "arm7_sim")
    sb = SampleBuilder(2, [ds], [Window(9, 2, 16, 32)], ["observation.images.ego"], [spec], stats,
                       {p: i for i, p in enumerate(prompts)})
    L = ds.episode(1).length
    s = sb((0, 1, L - 3))
    raw = ds.episode_columns(1)["action"]
    np.testing.assert_allclose(s["actions"][:3, :8], raw[L - 3:])  # real steps
    assert not s["actions"][3:, :7].any()  # relative: zeros past the end
    np.testing.assert_allclose(s["actions"][3:, 7], raw[L - 1, 7])  # absolute: last value repeated
    assert s["embodiment_id"] == 3


def test_v30_dataset_through_loader(tiny_cfg, tmp_path):
    from wam_jax.data.synthetic import write_g1_dataset

    root = write_g1_dataset(tmp_path / "v3", episodes=2, length=30, size=32, version="v3.0")
    cfg = replace(tiny_cfg, data=replace(tiny_cfg.data, dataset=str(root)))
    b = next(make_iterator(cfg, 3, collect_prompts([root]), batch_size=4))
    assert b["frames"].shape == (4, 9, 32, 32, 3) and b["actions"].shape == (4, 16, 66)


def test_worker_process_same_batches(tiny_cfg, prompts):
    """Reading in a grain worker process (pickled SampleBuilder, readers re-opened there) gives exactly the
    batches of in-process reading (one worker reads every element, in order)."""
    cfg = replace(tiny_cfg, data=replace(tiny_cfg.data, num_workers=1))
    ref = make_iterator(tiny_cfg, 2, prompts, batch_size=2)
    mp = make_iterator(cfg, 2, prompts, batch_size=2)
    try:
        for _ in range(3):
            a, b = next(ref), next(mp)
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
        assert "grain" in mp.get_state()
    finally:
        mp.close()


def test_window_index_enumerates_every_start():
    from wam_jax.data.loader import WindowIndex

    w = WindowIndex(2, [4, 7, 9], [3, 1, 2])
    assert len(w) == 6
    assert [w[i] for i in range(6)] == [(2, 4, 0), (2, 4, 1), (2, 4, 2), (2, 7, 0), (2, 9, 0), (2, 9, 1)]
    with pytest.raises(IndexError):
        w[6]
