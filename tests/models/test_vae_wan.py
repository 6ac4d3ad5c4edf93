"""WanVAE (Wan2.1 causal 3D VAE) on a tiny width: shapes, causality of the first latent frame,
normalisation, input validation, logical axes. Numerics vs diffusers are in test_convert_conformance.py."""

from __future__ import annotations

import itertools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax.configs import get_config
from wam_jax.models.vae import WanVAE, frames_to_unit
from wam_jax.nn.init import numpy_init


@pytest.fixture(scope="module")
def vae():
    cfg = get_config("tiny").model.vae
    model = WanVAE(cfg)
    video = jax.random.uniform(jax.random.PRNGKey(0), (2, 9, 32, 24, 3), minval=-1.0, maxval=1.0)
    boxed = numpy_init(jax.eval_shape(lambda v: model.init(jax.random.PRNGKey(1), v, method=WanVAE.init_all),
                                      video[:, :1]), seed=1)
    params = jax.tree_util.tree_map(jnp.asarray, nn.unbox(boxed))
    enc = jax.jit(lambda p, v: model.apply(p, v, method=WanVAE.encode))
    dec = jax.jit(lambda p, z: model.apply(p, z, method=WanVAE.decode))
    return cfg, model, boxed, params, enc, dec, video


def test_shapes_and_decode(vae):
    cfg, _, _, params, enc, dec, video = vae
    z = enc(params, video)
    assert z.shape == (2, 3, 4, 3, cfg.z_dim) and z.dtype == jnp.float32
    x = dec(params, z)
    assert x.shape == video.shape
    assert float(x.max()) <= 1.0 and float(x.min()) >= -1.0


def test_first_latent_frame_is_causal(vae):
    """Latent frame 0 depends on pixel frame 0 only: one-frame encode == frame 0 of the 9-frame clip,
    and changing frames 1..8 leaves latent frame 0 untouched but changes the later latent frames."""
    _, _, _, params, enc, _, video = vae
    z9 = np.asarray(enc(params, video))
    z1 = np.asarray(enc(params, video[:, :1]))
    assert z1.shape[1] == 1
    np.testing.assert_allclose(z1[:, 0], z9[:, 0], rtol=1e-5, atol=1e-6)
    other = video.at[:, 1:].set(-video[:, 1:])
    z9b = np.asarray(enc(params, other))
    np.testing.assert_allclose(z9b[:, 0], z9[:, 0], rtol=1e-5, atol=1e-6)
    assert not np.allclose(z9b[:, 1:], z9[:, 1:], atol=1e-4)
    # frames 1..4 -> latent 1 only (latent 2 sees frames 5..8 plus causal context from the past)
    late = video.at[:, 5:].set(0.0)
    z9c = np.asarray(enc(params, late))
    np.testing.assert_allclose(z9c[:, :2], z9[:, :2], rtol=1e-5, atol=1e-6)


def test_latent_normalisation(vae):
    """encode() = (mu - mean) / std with the config constants; decode() inverts it."""
    cfg, model, _, params, enc, _, video = vae
    mu = jax.jit(lambda p, v: model.apply(p, v, method=lambda m, v: m.quant_conv(m.encoder(v))[..., : cfg.z_dim]))(
        params, video[:, :1])
    want = (np.asarray(mu) - np.asarray(cfg.latents_mean)) / np.asarray(cfg.latents_std)
    np.testing.assert_allclose(np.asarray(enc(params, video[:, :1])), want, rtol=1e-5, atol=1e-6)


def test_frames_to_unit():
    x = np.array([0, 127, 255], np.uint8)
    np.testing.assert_allclose(np.asarray(frames_to_unit(x)), [-1.0, 127 / 127.5 - 1, 1.0], atol=1e-6)
    with pytest.raises(ValueError, match="uint8"):
        frames_to_unit(np.zeros(3, np.float32))


def test_input_validation(vae):
    _, model, _, params, _, _, video = vae
    with pytest.raises(ValueError, match="1 \\+ 4k"):
        model.apply(params, video[:, :4], method=WanVAE.encode)
    with pytest.raises(ValueError, match="divisible"):
        model.apply(params, video[:, :1, :20], method=WanVAE.encode)
    with pytest.raises(ValueError, match="latents"):
        model.apply(params, jnp.zeros((1, 1, 2, 2, 3)), method=WanVAE.decode)


def test_logical_axes(vae):
    _, _, boxed, _, _, _, _ = vae
    leaves = jax.tree_util.tree_leaves(boxed["params"], is_leaf=lambda x: isinstance(x, nn.Partitioned))
    assert leaves and all(isinstance(x, nn.Partitioned) and len(x.names) == x.value.ndim for x in leaves)


def test_bf16_runs(vae):
    cfg, _, _, params, enc, _, video = vae
    m16 = WanVAE(cfg, jnp.bfloat16)
    z16 = jax.jit(lambda p, v: m16.apply(p, v, method=WanVAE.encode))(params, video[:, :1])
    z32 = enc(params, video[:, :1])
    rel = float(jnp.linalg.norm(z16 - z32) / jnp.linalg.norm(z32))
    assert z16.dtype == jnp.float32 and rel < 5e-2, rel


def test_conv_paths_equal_the_3d_conv():
    """Every CausalConv3d path (one-frame last tap, one-temporal-tap per frame, temporal taps folded into
    channels of a 2D conv, temporal stride 2 unpadded), with either conv_impl, equals lax's 3D conv."""
    from wam_jax.models.vae import CausalConv3d

    rs = np.random.default_rng(0)
    cases = [((3, 3, 3), (1, 1, 1), True, 1), ((3, 1, 1), (1, 1, 1), True, 1), ((1, 3, 3), (1, 2, 2), True, 1),
             ((3, 3, 3), (1, 1, 1), True, 5), ((3, 1, 1), (1, 1, 1), True, 4), ((1, 3, 3), (1, 2, 2), False, 5),
             ((3, 1, 1), (2, 1, 1), False, 5), ((3, 1, 1), (2, 1, 1), False, 8), ((3, 3, 3), (1, 2, 2), True, 3)]
    for (kernel, stride, causal_pad, frames), impl in itertools.product(cases, ("lax", "gemm")):
        conv = CausalConv3d(features=5, kernel=kernel, stride=stride, causal_pad=causal_pad, conv_impl=impl)
        x = jnp.asarray(rs.normal(size=(2, frames, 9, 7, 4)), jnp.float32)
        params = conv.init(jax.random.PRNGKey(0), x)
        params = jax.tree_util.tree_map(lambda a: jnp.asarray(rs.normal(size=a.shape), jnp.float32),
                                        nn.unbox(params))
        out = conv.apply(params, x)
        kt, kh, kw = kernel
        w, b = params["params"]["kernel"], params["params"]["bias"]
        pad = [(kt - 1, 0), (kh // 2, kh // 2), (kw // 2, kw // 2)] if causal_pad else [(0, 0)] * 3
        ref = jax.lax.conv_general_dilated(
            x, w, window_strides=stride, padding=pad,
            dimension_numbers=("NDHWC", "DHWIO", "NDHWC"), precision="highest") + b
        assert out.shape == ref.shape, (kernel, stride, frames)
        np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-4, atol=1e-4,
                                   err_msg=f"{kernel} {stride} {frames} {impl}")
    with pytest.raises(ValueError, match="fewer than the 3 temporal taps"):
        conv = CausalConv3d(features=5, kernel=(3, 1, 1), stride=(2, 1, 1), causal_pad=False)
        conv.init(jax.random.PRNGKey(0), jnp.zeros((1, 2, 4, 4, 4)))


def test_gemm_conv_impl_encodes_like_lax(vae):
    """VAEConfig.conv_impl="gemm" (im2col + one matmul per conv) gives the lax convs' latents on a 5-frame
    clip (every conv shape, decoder ones included, is compared one by one in test_conv_paths_...)."""
    import dataclasses

    cfg, _, _, params, enc = vae[:5]
    gemm = WanVAE(dataclasses.replace(cfg, conv_impl="gemm"))
    video = vae[6][:1, :5]
    z = jax.jit(lambda p, v: gemm.apply(p, v, method=WanVAE.encode))(params, video)
    np.testing.assert_allclose(np.asarray(z), np.asarray(enc(params, video)), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="VAEConfig.conv_impl must be one of"):
        WanVAE(dataclasses.replace(cfg, conv_impl="winograd")).apply(params, video, method=WanVAE.encode)
