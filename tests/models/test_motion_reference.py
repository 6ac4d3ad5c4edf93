"""Motion DiT numerics vs a torch head assembled from the diffusers components GR00T/DiT4DiT use
(``Attention``, ``FeedForward("gelu-approximate")``, ``Timesteps(256, flip, shift 1)``, ``TimestepEmbedding``),
wired as in reference/dit4dit_gr00t.md section 1 (state MLP, action encoder with the [sin, cos] bucket sinusoid,
(scale, shift) AdaLN on attention, (shift, scale) final norm, learned positions, CategorySpecific gather)."""

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")
from diffusers.models.attention import FeedForward  # noqa: E402
from diffusers.models.attention_processor import Attention  # noqa: E402
from diffusers.models.embeddings import TimestepEmbedding, Timesteps  # noqa: E402

from wam_jax.configs import get_config  # noqa: E402
from wam_jax.models.motion_dit import MotionDiT  # noqa: E402

CFG = get_config("tiny").model.motion
DV = 40


def _lin(t_lin, p):
    with torch.no_grad():
        t_lin.weight.copy_(torch.from_numpy(np.asarray(p["kernel"]).T.copy()))
        t_lin.bias.copy_(torch.from_numpy(np.asarray(p["bias"]).copy()))


def _cat(p, eid):
    """CategorySpecificLinear gathered for one id -> kernel/bias dict."""
    return {"kernel": np.asarray(p["kernel"])[eid], "bias": np.asarray(p["bias"])[eid]}


def _action_sinusoid(t, dim):
    half = dim // 2
    f = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    a = t[..., None] * f
    return torch.cat([a.sin(), a.cos()], -1)


def _torch_reference(params, x, t, state, feats, eid):
    c, D = CFG, CFG.width
    F = torch.nn.functional
    H = x.shape[1]
    bucket = torch.floor(torch.from_numpy(t) * c.num_timestep_buckets)
    tproj = Timesteps(256, flip_sin_to_cos=True, downscale_freq_shift=1)
    temb_mlp = TimestepEmbedding(256, D)
    _lin(temb_mlp.linear_1, params["time_lin1"])
    _lin(temb_mlp.linear_2, params["time_lin2"])
    temb = temb_mlp(tproj(bucket))

    def cat_lin(name, inp, i_dim, o_dim):
        lin = torch.nn.Linear(i_dim, o_dim)
        _lin(lin, _cat(params[name], eid))
        return lin(inp)

    s = cat_lin("state_enc2", F.relu(cat_lin("state_enc1", state[:, None], c.state_dim, c.hidden_size)), c.hidden_size, D)
    a = cat_lin("action_enc1", x, c.action_dim, D)
    tau = _action_sinusoid(bucket, D)[:, None].expand(-1, H, -1)
    a = cat_lin("action_enc3", F.silu(cat_lin("action_enc2", torch.cat([a, tau], -1), 2 * D, D)), D, D)
    a = a + torch.from_numpy(np.asarray(params["pos_embed"])[:H])
    h = torch.cat([s, a], 1)
    for i in range(c.num_blocks):
        bp = params[f"blocks_{i}"]
        cross = i % 2 == 0
        ada = torch.nn.Linear(D, 2 * D)
        _lin(ada, bp["norm1"])
        attn = Attention(D, cross_attention_dim=DV if cross else None, heads=c.num_heads, dim_head=D // c.num_heads,
                         bias=True, out_bias=True)
        for tn, jn in (("to_q", "to_q"), ("to_k", "to_k"), ("to_v", "to_v")):
            _lin(getattr(attn, tn), bp["attn"][jn])
        _lin(attn.to_out[0], bp["attn"]["to_out"])
        ff = FeedForward(D, mult=int(c.mlp_ratio), activation_fn="gelu-approximate", final_dropout=True)
        _lin(ff.net[0].proj, bp["ff_in"])
        _lin(ff.net[2], bp["ff_out"])
        scale, shift = ada(F.silu(temb)).chunk(2, -1)  # GR00T AdaLayerNorm: (scale, shift)
        n = F.layer_norm(h, (D,), eps=1e-5) * (1 + scale[:, None]) + shift[:, None]
        h = h + attn(n, encoder_hidden_states=feats if cross else None)
        h = h + ff(F.layer_norm(h, (D,), eps=1e-5))
    out1 = torch.nn.Linear(D, 2 * D)
    _lin(out1, params["norm_out"])
    shift, scale = out1(F.silu(temb)).chunk(2, -1)  # final layer: (shift, scale)
    h = F.layer_norm(h, (D,), eps=1e-6) * (1 + scale[:, None]) + shift[:, None]
    proj = torch.nn.Linear(D, c.hidden_size)
    _lin(proj, params["proj_out"])
    y = proj(h)
    y = cat_lin("decoder2", F.relu(cat_lin("decoder1", y, c.hidden_size, c.hidden_size)), c.hidden_size, c.action_dim)
    return y[:, -H:]


def test_matches_diffusers_component_reference():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, CFG.horizon, CFG.action_dim)).astype(np.float32)
    t = np.asarray([0.6371, 0.05], np.float32)
    state = rng.normal(size=(2, CFG.state_dim)).astype(np.float32)
    feats = rng.normal(size=(2, 10, DV)).astype(np.float32)
    ids = np.asarray([0, 3], np.int32)
    m = MotionDiT(CFG, jnp.float32)
    params = nn.unbox(jax.jit(m.init)(jax.random.PRNGKey(0), x, t, state, feats, ids))["params"]
    # the CategorySpecific init is 0.02-scaled: make the projectors O(1) so the comparison is not trivially small
    for k in ("state_enc1", "state_enc2", "action_enc1", "action_enc2", "action_enc3", "decoder1", "decoder2"):
        fan = params[k]["kernel"].shape[1]
        params[k] = {"kernel": params[k]["kernel"] * (1 / math.sqrt(fan)) / 0.02,
                     "bias": jax.random.normal(jax.random.PRNGKey(9), params[k]["bias"].shape) * 0.1}
    params = jax.tree.map(lambda a: np.array(a), params)
    ours = np.asarray(jax.jit(lambda p: m.apply({"params": p}, x, t, state, feats, ids))(params))
    for b in range(2):
        with torch.no_grad():
            ref = _torch_reference(params, torch.from_numpy(x[b:b + 1]), t[b:b + 1], torch.from_numpy(state[b:b + 1]),
                                   torch.from_numpy(feats[b:b + 1]), int(ids[b])).numpy()
        assert np.abs(ref).mean() > 1e-2
        np.testing.assert_allclose(ours[b:b + 1], ref, rtol=2e-4, atol=2e-4 * np.abs(ref).max())
