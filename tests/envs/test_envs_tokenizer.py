"""Motion tokenizer (committed weights): round trip on held-out motions, FSQ grid, shapes."""

import jax.numpy as jnp
import numpy as np
import pytest

from envs import tokenizer as tok
from envs import tokenizer_motions as tm


@pytest.fixture(scope="module")
def params():
    return tok.load()


def test_heldout_round_trip_rmse(params):
    held = tm.corpus(seed=987_654, n_clips=36)  # a seed the training script never uses
    rmse = tok.joint_rmse(params, held)
    assert rmse < 0.05, f"held-out joint RMSE {rmse:.4f} rad"
    # each motion family is represented, not only the average
    for mode in ("walk", "squat", "kick", "reach"):
        w = tm.windows(tm.random_clip(np.random.default_rng(5), 150, mode))
        assert tok.joint_rmse(params, w) < 0.08, mode


def test_tokens_on_sonic_grid(params):
    w = jnp.asarray(tm.corpus(seed=3, n_clips=9)[:64])
    t = np.asarray(tok.encode(params, w))
    assert t.shape == (64, 64)
    k = t * 16
    np.testing.assert_allclose(k, np.round(k), atol=1e-5)
    assert k.min() >= -16 and k.max() <= 15
    assert tok.decode(params, jnp.asarray(t)).shape == (64, tm.WINDOW, tm.FRAME_DIM)


def test_decode_rejects_wrong_token_size(params):
    with pytest.raises(ValueError, match="64"):
        tok.decode(params, jnp.zeros((3, 63)))
