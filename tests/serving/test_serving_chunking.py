"""Chunk execution (execute k of H, temporal ensembling) against hand-computed sequences."""

from __future__ import annotations

import numpy as np
import pytest

from wam_jax.serving.chunking import ChunkExecutor, ensemble_weights


class CountingPolicy:
    """Chunk of query q: actions[t, :] = 100 q + t (every dim)."""

    def __init__(self, horizon=6, dim=3):
        self.h, self.d, self.q = horizon, dim, 0

    def __call__(self, obs):
        chunk = 100.0 * self.q + np.arange(self.h, dtype=np.float32)[:, None] * np.ones((1, self.d), np.float32)
        self.q += 1
        return {"actions": chunk}


def test_execute_k_of_h():
    pol = CountingPolicy()
    ex = ChunkExecutor(pol, exec_steps=4)
    got = [ex.step({})[0] for _ in range(10)]
    assert got == [0, 1, 2, 3, 100, 101, 102, 103, 200, 201]
    assert ex.num_queries == 3
    ex.reset()
    assert ex.step({})[0] == 300 and ex.num_queries == 1
    with pytest.raises(ValueError, match="exceeds the chunk horizon"):
        ChunkExecutor(CountingPolicy(horizon=3), exec_steps=4).step({})


def test_temporal_ensembling_matches_act_weights():
    m = 0.5
    pol = CountingPolicy(horizon=3)
    ex = ChunkExecutor(pol, exec_steps=1, ensemble="exp", ensemble_m=m, quantize_tokens=False)
    out = [ex.step({})[0] for _ in range(4)]
    w2, w3 = ensemble_weights(2, m), ensemble_weights(3, m)
    np.testing.assert_allclose(w3, np.exp(-m * np.arange(3)) / np.exp(-m * np.arange(3)).sum(), rtol=1e-6)
    # t=0: chunk0[0]; t=1: chunk0[1], chunk1[0]; t=2: chunk0[2], chunk1[1], chunk2[0]; t=3: c1[2], c2[1], c3[0]
    expect = [0.0, w2 @ [1, 100], w3 @ [2, 101, 200], w3 @ [102, 201, 300]]
    np.testing.assert_allclose(out, expect, rtol=1e-5)


def test_ensembled_tokens_are_snapped_to_the_fsq_grid():
    calls = {"q": 0}

    def infer(obs):
        calls["q"] += 1
        a = np.full((4, 66), 0.5 if calls["q"] % 2 else 0.5 + 1 / 16, np.float32)
        return {"actions": a}

    ex = ChunkExecutor(infer, exec_steps=1, ensemble="exp", ensemble_m=0.0)
    ex.step({})
    a = ex.step({})  # mean of 8/16 and 9/16 = 8.5/16 -> grid
    k = a[:64] * 16
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    np.testing.assert_allclose(a[64:], 0.5 + 1 / 32)  # grippers are averaged, not snapped
