"""Embodiment specs: layout, masks, normalisation and its inverse."""

from __future__ import annotations

import numpy as np
import pytest

from wam_jax.data.stats import RunningStats
from wam_jax.data.transforms import (
    EmbodimentSpec,
    Part,
    get_embodiment,
    list_embodiments,
    register_embodiment,
    resize_frames,
    to_model_range,
)


def _stats(x):
    r = RunningStats()
    r.update(x)
    return r.result()


def test_g1_layout_matches_team_contract():
    spec = get_embodiment("g1_sim")
    assert spec.slot == 0 and spec.video_key == "observation.images.ego"
    assert spec.raw_state_dim == 35 and spec.state_out_dim == 64  # 58 sincos + 2 + 3 + 1
    assert spec.raw_action_dim == 66 and spec.action_out_dim == 66
    rng = np.random.default_rng(0)
    state = rng.normal(size=(100, 35))
    action = np.concatenate([rng.integers(-16, 16, (100, 64)) / 16, rng.uniform(0, 1, (100, 2))], 1)
    stats = {"observation.state": _stats(state), "action": _stats(action)}
    s, m = spec.normalize_state({"observation.state": state[7]}, stats)
    assert s.shape == (64,) and m.all()
    np.testing.assert_allclose(s[:29], np.sin(state[7, :29]), rtol=1e-6)
    np.testing.assert_allclose(s[29:58], np.cos(state[7, :29]), rtol=1e-6)
    lo, hi = state[:, 29:31].min(0), state[:, 29:31].max(0)
    np.testing.assert_allclose(s[58:60], 2 * (state[7, 29:31] - lo) / (hi - lo) - 1, rtol=1e-5)
    # gravity: TEAM.md says "none"; envs/g1_spec.py (SIM, preferred when present) says min_max
    grav = spec.state[2]
    assert grav.name == "gravity" and (grav.start, grav.end) == (31, 34)
    if grav.norm == "none":
        np.testing.assert_allclose(s[60:63], state[7, 31:34], rtol=1e-6)
    else:
        lo, hi = state[:, 31:34].min(0), state[:, 31:34].max(0)
        np.testing.assert_allclose(s[60:63], 2 * (state[7, 31:34] - lo) / (hi - lo) - 1, rtol=1e-5)
    a, am = spec.normalize_actions({"action": action[:16]}, stats)
    assert a.shape == (16, 66) and am.shape == (16, 66) and am.all()
    np.testing.assert_allclose(a[:, :64], action[:16, :64], rtol=1e-6)  # tokens pass through
    assert a[:, 64:].min() >= -1 - 1e-6 and a[:, 64:].max() <= 1 + 1e-6
    np.testing.assert_allclose(spec.unnormalize_actions(a, stats), action[:16], atol=1e-5)


def test_short_spec_is_padded_and_masked():
    spec = get_embodiment("arm7_sim")
    rng = np.random.default_rng(1)
    st, ac = rng.normal(size=(50, 8)), rng.normal(size=(50, 8))
    stats = {"observation.state": _stats(st), "action": _stats(ac)}
    s, m = spec.normalize_state({"observation.state": st[:4]}, stats)
    assert s.shape == (4, 64) and m.sum() == 15 and not s[:, 15:].any()
    a, am = spec.normalize_actions({"action": ac[:16]}, stats)
    assert a.shape == (16, 66) and am[:, :8].all() and not am[:, 8:].any() and not a[:, 8:].any()
    np.testing.assert_allclose(spec.unnormalize_actions(a, stats), ac[:16], atol=1e-5)


def test_q01_q99_and_constant_dims():
    spec = EmbodimentSpec("t_q", 9, state=(Part("s", 0, 2, "min_max"),), action=(Part("a", 0, 2, "min_max"),))
    spec = spec.with_normalization("q01_q99")
    x = np.linspace(0, 1, 1001)[:, None] * np.array([[1.0, 0.0]]) + np.array([[0.0, 3.0]])  # dim 1 constant
    stats = {"a": _stats(x)}
    a, _ = spec.normalize_actions({"a": x[[10, 500, 990]]}, stats)
    np.testing.assert_allclose(a[:, 0], [-1, 0, 1], atol=0.01)
    assert not a[:, 1].any()  # max == min -> 0


def _part_by_part(parts, columns, stats, dim):
    """Reference: each part on its own, in float64 (the definition compile_forward merges segments of)."""
    pieces = []
    for p in parts:
        x = np.asarray(columns[p.key], np.float64)[..., p.start:p.end]
        if p.norm == "sincos":
            pieces.append(np.concatenate([np.sin(x), np.cos(x)], -1))
        elif p.norm == "none":
            pieces.append(x)
        else:
            lo_k, hi_k = ("min", "max") if p.norm == "min_max" else ("q01", "q99")
            lo = np.asarray(getattr(stats[p.key], lo_k), np.float64)[p.start:p.end]
            rng = np.asarray(getattr(stats[p.key], hi_k), np.float64)[p.start:p.end] - lo
            pieces.append(np.where(rng > 1e-8, 2.0 * (x - lo) / np.where(rng > 1e-8, rng, 1.0) - 1.0, 0.0))
    cat = np.concatenate(pieces, -1)
    out = np.zeros((*cat.shape[:-1], dim), np.float32)
    out[..., : cat.shape[-1]] = cat
    return out


def test_compiled_normalizer_is_the_part_by_part_transform_bit_for_bit():
    # adjacent min_max parts of one column merge into one segment, sincos parts never do, a second column
    # interleaves; a constant dim maps to 0
    parts = (Part("s", 0, 3, "sincos"), Part("s", 3, 5, "sincos"), Part("s", 5, 7, "min_max"),
             Part("s", 7, 9, "min_max"), Part("t", 0, 2, "none"), Part("s", 9, 12, "min_max"))
    spec = EmbodimentSpec("t_seg", 9, state=parts, action=(Part("a", 0, 2, "min_max"),))
    rng = np.random.default_rng(3)
    s_data = rng.normal(size=(200, 12))
    s_data[:, 8] = 2.5  # constant
    stats = {"s": _stats(s_data), "t": _stats(rng.normal(size=(200, 2)))}
    columns = {"s": s_data[:5], "t": rng.normal(size=(5, 2))}
    ref = _part_by_part(parts, columns, stats, spec.state_dim)
    got = spec.state_normalizer(stats)(columns)
    assert got.dtype == np.float32 and np.array_equal(got, ref)
    assert np.array_equal(spec.normalize_state(columns, stats)[0], ref) and not got[:, 13].any()  # s[8]
    one = {k: v[2] for k, v in columns.items()}  # one row, as a server sees it
    assert np.array_equal(spec.state_normalizer(stats)(one), ref[2])
    with pytest.raises(ValueError, match=r"column 's' has 10 dims, part .* needs \[9, 12\)"):
        spec.state_normalizer(stats)({"s": s_data[0, :10], "t": columns["t"][0]})
    with pytest.raises(KeyError, match="state column 't' missing"):
        spec.state_normalizer(stats)({"s": s_data[0]})


def test_registry_errors():
    with pytest.raises(KeyError, match="unknown embodiment 'nope'"):
        get_embodiment("nope")
    with pytest.raises(ValueError, match="slot 0 already used"):
        register_embodiment(EmbodimentSpec("other", 0, state=(), action=()))
    assert list_embodiments()[:2] == ["g1_sim", "arm7_sim"]


def test_image_transforms():
    img = np.zeros((2, 48, 64, 3), np.uint8)
    img[:, :, 8:56] = 200  # the centre square is bright, the side bands (cropped away) dark
    out = resize_frames(img, 24)
    assert out.shape == (2, 24, 24, 3) and out.min() == 200
    x = to_model_range(np.array([0, 255], np.uint8))
    np.testing.assert_allclose(x, [-1, 1])


def test_registry_prefers_envs_spec_without_mujoco():
    """g1_sim comes from envs/g1_spec.py when it exists, and looking it up imports neither mujoco nor jax."""
    import subprocess
    import sys

    code = ("import sys; from wam_jax.data.transforms import get_embodiment, is_provisional;"
            "s = get_embodiment('g1_sim'); import importlib.util as u;"
            "has = u.find_spec('envs.g1_spec') is not None;"
            "assert is_provisional('g1_sim') == (not has), (has, s);"
            "assert 'mujoco' not in sys.modules and 'jax' not in sys.modules and 'grain' not in sys.modules;"
            "print('ok', has)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(
        __import__("pathlib").Path(__file__).resolve().parents[2]))
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok")


def test_spec_from_parts_checks_tiling():
    from wam_jax.data.transforms import spec_from_parts

    good = spec_from_parts(name="x", slot=7, state_column="s", action_column="a",
                           state_parts=(("q", (0, 3), "sincos", (0, 6)), ("g", (3, 4), "min_max", (6, 7))),
                           action_parts=(("t", (0, 2), "none", (0, 2)),))
    assert good.state_out_dim == 7 and good.action_out_dim == 2
    with pytest.raises(ValueError, match="part 'g' declares model slice"):
        spec_from_parts(name="x", slot=7, state_column="s", action_column="a",
                        state_parts=(("q", (0, 3), "sincos", (0, 6)), ("g", (3, 4), "min_max", (7, 8))),
                        action_parts=())
