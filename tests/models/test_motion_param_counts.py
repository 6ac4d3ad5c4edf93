"""Full-size (cosmos2b) Motion DiT parameter counts vs the reference's per-module arithmetic (eval_shape)."""

import jax
import jax.numpy as jnp

from wam_jax.configs import get_config
from wam_jax.models.motion_dit import MotionDiT, param_breakdown


def lin(i, o):
    return i * o + o


def test_dit_b_counts_match_reference_arithmetic():
    c = get_config("cosmos2b").model.motion
    D, Hd, A, S, E, V = c.width, c.hidden_size, c.action_dim, c.state_dim, c.num_embodiments, 2048
    m = MotionDiT(c)
    args = (jnp.zeros((1, c.horizon, A)), jnp.zeros((1,)), jnp.zeros((1, S)), jnp.zeros((1, 588, V)),
            jnp.zeros((1,), jnp.int32))
    shapes = jax.eval_shape(m.init, jax.random.PRNGKey(0), *args)["params"]
    got = param_breakdown(shapes, E)

    ff = lin(D, 4 * D) + lin(4 * D, D)
    cross = lin(D, 2 * D) + lin(D, D) + 2 * lin(V, D) + lin(D, D) + ff  # AdaLN, q, k/v from 2048, out, FF
    self_ = lin(D, 2 * D) + 4 * lin(D, D) + ff
    assert round(cross / 1e6, 2) == 10.23 and round(self_ / 1e6, 2) == 8.27  # the reference's figures
    trunk = 8 * cross + 8 * self_ + lin(256, D) + lin(D, D) + lin(D, 2 * D) + lin(D, Hd)
    assert got["trunk"] == trunk and abs(trunk / 1e6 - 151.9) < 0.05
    assert got["position_table"] == c.max_seq_len * D
    assert got["state_encoder_per_slot"] == lin(S, Hd) + lin(Hd, D)
    assert got["action_encoder_per_slot"] == lin(A, D) + lin(2 * D, D) + lin(D, D)
    assert got["decoder_per_slot"] == lin(Hd, Hd) + lin(Hd, A)
    one = trunk + c.max_seq_len * D + got["state_encoder_per_slot"] + got["action_encoder_per_slot"] \
        + got["decoder_per_slot"]
    assert got["total_one_slot"] == one and abs(one / 1e6 - 163.4) < 0.1
    assert got["total"] == one + (E - 1) * (got["state_encoder_per_slot"] + got["action_encoder_per_slot"]
                                            + got["decoder_per_slot"])
