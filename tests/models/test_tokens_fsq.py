"""SONIC-shaped motion tokens: FSQ grid, rounding, 66-d layout, vocabulary round trips."""

import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax import motion_tokens as mt


def test_levels_map_back_to_themselves():
    lv = mt.fsq_levels()
    assert lv.shape == (32,) and lv[0] == -1.0 and lv[-1] == 15 / 16
    np.testing.assert_array_equal(mt.quantize(lv), lv)
    np.testing.assert_array_equal(mt.values_to_codes(lv), np.arange(-16, 16))
    np.testing.assert_array_equal(np.asarray(mt.quantize(jnp.asarray(lv))), lv)  # jax path too


def test_random_vectors_round_to_nearest_grid_point():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.2, 1.2, size=(1000, 64)).astype(np.float32)
    q = mt.quantize(x)
    lv = mt.fsq_levels()
    brute = lv[np.argmin(np.abs(x[..., None] - lv), axis=-1)]  # nearest level by exhaustive search
    # exact ties (x exactly half-way) are measure-zero for random floats
    np.testing.assert_array_equal(q, brute)
    assert np.all(np.abs(q - np.clip(x, -1, 15 / 16)) <= 1 / 32 + 1e-7)


def test_action_layout_and_mask():
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, size=(4, 16, 66)).astype(np.float32)
    tok, grip = mt.split_action(a)
    assert tok.shape == (4, 16, 2, 32) and grip.shape == (4, 16, 2)
    np.testing.assert_array_equal(mt.join_action(tok, grip), a)
    r = mt.round_action(a)
    np.testing.assert_array_equal(r[..., 64:], a[..., 64:])
    np.testing.assert_array_equal(r[..., :64], mt.quantize(a[..., :64]))
    m = mt.action_mask(16)
    assert m.shape == (16, 66) and m.all()
    assert mt.action_mask(grippers=False).sum() == 64
    with pytest.raises(ValueError, match="last dim 66"):
        mt.split_action(np.zeros((2, 65)))


def test_vocab_round_trip_and_persistence(tmp_path):
    rng = np.random.default_rng(2)
    base = rng.integers(-16, 16, size=(37, 64))
    data = base[rng.integers(0, 37, size=500)]  # 500 steps drawn from 37 distinct codes
    vocab = mt.MotionVocab.build(mt.codes_to_values(data))
    assert vocab.size == 37
    assert np.all(np.diff(vocab.counts) <= 0) and vocab.counts.sum() == 500
    idx = np.arange(vocab.size)
    decoded = vocab.decode(idx)  # (K, 2, 32) values
    np.testing.assert_array_equal(vocab.encode(decoded, exact=True), idx)  # index -> code -> index
    np.testing.assert_array_equal(mt.values_to_codes(decoded.reshape(-1, 64)), vocab.codes)  # code -> index -> code
    # every data token maps to an index whose code is itself
    di = vocab.encode(mt.codes_to_values(data).reshape(-1, 2, 32))
    np.testing.assert_array_equal(vocab.codes[di], data)
    # a token off the vocabulary goes to the nearest code, or raises with exact=True
    off = data[:1].copy()
    off[0, 0] = np.clip(off[0, 0] + 1, -16, 15) if off[0, 0] < 15 else 14
    assert vocab.encode(off)[0] == di[0]
    if not any((c == off[0]).all() for c in vocab.codes):
        with pytest.raises(KeyError):
            vocab.encode(off, exact=True)
    # persistence
    vocab.save(tmp_path)
    loaded = mt.MotionVocab.load(tmp_path)
    np.testing.assert_array_equal(loaded.codes, vocab.codes)
    np.testing.assert_array_equal(loaded.counts, vocab.counts)
    with pytest.raises(FileNotFoundError, match="motion_vocab.json"):
        mt.MotionVocab.load(tmp_path / "nope")
    # max_size keeps the most frequent codes
    small = mt.MotionVocab.build(data, max_size=5)
    np.testing.assert_array_equal(small.codes, vocab.codes[:5])


def test_index_slot_layout_round_trip():
    rng = np.random.default_rng(3)
    vocab = mt.MotionVocab.build(rng.integers(-16, 16, size=(50, 64)))
    k = np.arange(vocab.size)
    slot = vocab.index_to_slot(k)
    assert slot.min() == -1.0 and slot.max() == 1.0
    np.testing.assert_array_equal(vocab.slot_to_index(slot), k)
    # a regressed slot within half a step of k's value rounds back to k
    half = 1.0 / (vocab.size - 1)
    noisy = slot + rng.uniform(-0.99 * half, 0.99 * half, size=slot.shape)
    np.testing.assert_array_equal(vocab.slot_to_index(noisy), k)
    # full 66-d action -> index layout -> back
    idx = rng.integers(0, vocab.size, size=(3, 16))
    act = mt.join_action(vocab.decode(idx), rng.uniform(0, 1, size=(3, 16, 2)).astype(np.float32))
    lay, mask = mt.to_index_layout(act, vocab)
    assert lay.shape == (3, 16, 66) and mask[..., :3].all() and not mask[..., 3:].any()
    np.testing.assert_allclose(mt.from_index_layout(lay, vocab), act, atol=1e-7)
