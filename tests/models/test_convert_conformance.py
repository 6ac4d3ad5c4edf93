"""Conformance of our Flax Cosmos DiT and Wan VAE with diffusers 0.42.1 (CPU, fp32, small random
configs): the same random torch weights imported through our converters must give the same velocity,
hooked block features, latents and decodes (relative error < 1e-4). Also: official-layout imports equal
diffusers-layout imports, and full-size (2B / released VAE) state dicts convert abstractly."""

from __future__ import annotations

import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")
diffusers = pytest.importorskip("diffusers")

from wam_jax.configs import VAEConfig, VideoDiTConfig, get_config  # noqa: E402
from wam_jax.convert.cosmos_dit import convert_dit, diffusers_to_official_dit, dit_param_shapes  # noqa: E402
from wam_jax.convert.wan_vae import convert_vae, diffusers_to_official_vae, vae_param_shapes  # noqa: E402
from wam_jax.models.vae import WanVAE  # noqa: E402
from wam_jax.models.video_dit import VideoDiT  # noqa: E402

TOL = 1e-4


def test_diffusers_version_pinned():
    assert diffusers.__version__ == "0.42.1"


def _rel(ours, ref):
    return float(np.abs(ours - ref).max() / np.abs(ref).max())


def _randomise(module, seed):
    """Every parameter random (norm weights around 1) so each one matters."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if name.endswith("gamma") or "norm" in name.split(".")[-2]:
                p.copy_(1.0 + 0.2 * torch.randn(p.shape, generator=g))
            elif p.ndim == 1:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
            else:
                fan_in = math.prod(p.shape[1:])
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(fan_in))


def _dit_kwargs(cfg: VideoDiTConfig) -> dict:
    return dict(
        in_channels=cfg.latent_channels + 1, out_channels=cfg.latent_channels,
        num_attention_heads=cfg.num_heads, attention_head_dim=cfg.model_channels // cfg.num_heads,
        num_layers=cfg.num_blocks, mlp_ratio=cfg.mlp_ratio, text_embed_dim=cfg.crossattn_dim,
        adaln_lora_dim=cfg.adaln_lora_dim,
        max_size=(cfg.max_latent_frames, 2 * cfg.max_patches_hw, 2 * cfg.max_patches_hw),
        patch_size=(cfg.patch_temporal, cfg.patch_spatial, cfg.patch_spatial),
        rope_scale=(cfg.rope_t_extrapolation, cfg.rope_h_extrapolation, cfg.rope_w_extrapolation),
        concat_padding_mask=True, extra_pos_embed_type=None,
        use_crossattn_projection=cfg.use_crossattn_projection, crossattn_proj_in_channels=cfg.text_embed_dim,
        encoder_hidden_states_channels=cfg.crossattn_dim,
    )


def _install_resize_shim():
    """diffusers' Cosmos forward resizes the padding mask with torchvision (not installed here); the
    mask is already at latent size, so nearest interpolation by torch is the identical operation."""
    import diffusers.models.transformers.transformer_cosmos as tc

    if not hasattr(tc, "transforms"):
        tc.transforms = types.SimpleNamespace(
            InterpolationMode=types.SimpleNamespace(NEAREST="nearest"),
            functional=types.SimpleNamespace(
                resize=lambda x, size, interpolation: torch.nn.functional.interpolate(x, size=size, mode="nearest")),
        )


# ---------------------------------------------------------------------------------------------- DiT
DIT_CFG = VideoDiTConfig(
    num_blocks=3, model_channels=48, num_heads=2, adaln_lora_dim=8, text_embed_dim=40, crossattn_dim=32,
    mlp_ratio=2.0, max_latent_frames=8, max_patches_hw=16, hook_block=1,
    qk_norm_eps=1e-5,  # diffusers' Attention(qk_norm="rms_norm") uses eps 1e-5 (official Cosmos: 1e-6)
    attention="xla",
)


@pytest.fixture(scope="module")
def dit():
    from diffusers import CosmosTransformer3DModel

    _install_resize_shim()
    torch.manual_seed(0)
    ref = CosmosTransformer3DModel(**_dit_kwargs(DIT_CFG)).eval()
    _randomise(ref, 0)
    sd = ref.state_dict()
    params = jax.tree_util.tree_map(jnp.asarray, convert_dit(sd, DIT_CFG, layout="diffusers"))
    model = VideoDiT(DIT_CFG)
    fwd = jax.jit(lambda p, *a: model.apply(p, *a))
    hook = jax.jit(lambda p, *a: model.apply(p, *a, method=VideoDiT.features))
    return ref, sd, params, fwd, hook


# (B, T, H, W, number of conditioning latent frames, padding mask)
DIT_CASES = [(2, 3, 6, 8, 1, False), (1, 4, 8, 4, 2, True), (3, 2, 4, 4, 0, False)]


@pytest.mark.parametrize("case", DIT_CASES, ids=lambda c: "B{}_T{}_{}x{}_cond{}_pad{}".format(*c))
def test_dit_velocity_and_hook_match_diffusers(dit, case):
    ref, _, params, fwd, hook = dit
    b, t, h, w, ncond, use_pad = case
    g = torch.Generator().manual_seed(10 + b * t)
    lat = torch.randn(b, 16, t, h, w, generator=g)
    txt = torch.randn(b, 7, DIT_CFG.text_embed_dim, generator=g)
    cond = torch.zeros(b, t)
    cond[:, :ncond] = 1.0
    sigma = torch.rand(b, generator=g) * 0.9 + 0.05
    ts = cond * 1e-4 + (1 - cond) * sigma[:, None]  # per-frame net time sigma (conditioning frames 1e-4)
    pad = (torch.rand(1, 1, h, w, generator=g) > 0.5).float() if use_pad else torch.zeros(1, 1, h, w)
    feats = {}
    handle = ref.transformer_blocks[DIT_CFG.hook_block].register_forward_hook(
        lambda mod, inp, out: feats.setdefault("x", out))
    try:
        with torch.no_grad():
            v_ref = ref(hidden_states=lat, timestep=ts[:, None, :, None, None], encoder_hidden_states=txt,
                        condition_mask=cond[:, None, :, None, None].expand(b, 1, t, h, w), padding_mask=pad,
                        return_dict=False)[0].numpy()
    finally:
        handle.remove()
    args = (jnp.asarray(lat.numpy().transpose(0, 2, 3, 4, 1)), jnp.asarray(cond.numpy()),
            jnp.asarray(ts.numpy()), jnp.asarray(txt.numpy()),
            jnp.asarray(np.broadcast_to(pad[:, 0].numpy(), (b, h, w))))
    v = np.asarray(fwd(params, *args)).transpose(0, 4, 1, 2, 3)
    assert v.shape == v_ref.shape
    assert _rel(v, v_ref) < TOL
    f = np.asarray(hook(params, *args))
    f_ref = feats["x"].numpy()
    assert f.shape == f_ref.shape == (b, t * (h // 2) * (w // 2), DIT_CFG.model_channels)
    assert _rel(f, f_ref) < TOL


def test_dit_official_layout_equals_diffusers_layout(dit):
    _, sd, params, _, _ = dit
    off = diffusers_to_official_dit(sd, DIT_CFG.num_blocks)
    assert all(k.startswith("net.") for k in off)
    # buffers of the official file are ignored
    off["net.pos_embedder.seq"] = torch.zeros(128)
    off["net.accum_iteration"] = torch.zeros((), dtype=torch.int64)
    off["net.blocks.0.self_attn.q_norm._extra_state"] = torch.zeros(0)
    p2 = convert_dit(off, DIT_CFG)  # layout auto-detected
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(p2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_dit_strict_errors_list_everything(dit):
    from wam_jax.convert.common import ConversionError

    _, sd, _, _, _ = dit
    bad = dict(sd)
    del bad["transformer_blocks.1.attn2.to_k.weight"]
    bad["transformer_blocks.0.attn1.extra.weight"] = torch.zeros(3)
    bad["proj_out.weight"] = torch.zeros(63, 48)
    with pytest.raises(ConversionError) as e:
        convert_dit(bad, DIT_CFG)
    msg = str(e.value)
    assert "1 missing keys" in msg and "transformer_blocks.1.attn2.to_k.weight" in msg
    assert "1 unexpected keys" in msg and "transformer_blocks.0.attn1.extra.weight" in msg
    assert "1 mis-shaped keys" in msg and "proj_out.weight" in msg and "(63, 48)" in msg


def _official_2b_shapes(cfg: VideoDiTConfig) -> dict[str, tuple[int, ...]]:
    """The released 2B ``net.*`` names and shapes, written out from the reference (§1.8)."""
    d, m, lo, cd, td = cfg.model_channels, int(cfg.model_channels * cfg.mlp_ratio), cfg.adaln_lora_dim, \
        cfg.crossattn_dim, cfg.text_embed_dim
    out = {
        "x_embedder.proj.1.weight": (d, 72), "t_embedder.1.linear_1.weight": (d, d),
        "t_embedder.1.linear_2.weight": (3 * d, d), "t_embedding_norm.weight": (d,),
        "crossattn_proj.0.weight": (cd, td), "crossattn_proj.0.bias": (cd,), "final_layer.linear.weight": (64, d),
        "final_layer.adaln_modulation.1.weight": (lo, d), "final_layer.adaln_modulation.2.weight": (2 * d, lo),
    }
    for i in range(cfg.num_blocks):
        p = f"blocks.{i}."
        for a in ("self_attn", "cross_attn"):
            out[p + f"{a}.q_proj.weight"] = (d, d)
            out[p + f"{a}.output_proj.weight"] = (d, d)
            kv_in = d if a == "self_attn" else cd
            out[p + f"{a}.k_proj.weight"] = (d, kv_in)
            out[p + f"{a}.v_proj.weight"] = (d, kv_in)
            out[p + f"{a}.q_norm.weight"] = (128,)
            out[p + f"{a}.k_norm.weight"] = (128,)
        out[p + "mlp.layer1.weight"] = (m, d)
        out[p + "mlp.layer2.weight"] = (d, m)
        for s in ("self_attn", "cross_attn", "mlp"):
            out[p + f"adaln_modulation_{s}.1.weight"] = (lo, d)
            out[p + f"adaln_modulation_{s}.2.weight"] = (3 * d, lo)
    return {"net." + k: v for k, v in out.items()}


def test_dit_full_2b_official_state_dict_converts_abstractly():
    cfg = get_config("cosmos2b").model.video
    shapes = _official_2b_shapes(cfg)
    assert len(shapes) == 569
    sd = {k: jax.ShapeDtypeStruct(s, jnp.bfloat16) for k, s in shapes.items()}
    sd.update({
        "net.pos_embedder.seq": jax.ShapeDtypeStruct((128,), jnp.float32),
        "net.pos_embedder.dim_spatial_range": jax.ShapeDtypeStruct((21,), jnp.float32),
        "net.pos_embedder.dim_temporal_range": jax.ShapeDtypeStruct((22,), jnp.float32),
        "net.accum_video_sample_counter": jax.ShapeDtypeStruct((), jnp.int64),
        "net.accum_image_sample_counter": jax.ShapeDtypeStruct((), jnp.int64),
        "net.accum_iteration": jax.ShapeDtypeStruct((), jnp.int64),
        "net.accum_train_in_hours": jax.ShapeDtypeStruct((), jnp.float32),
        "net.blocks.3.self_attn.q_norm._extra_state": jax.ShapeDtypeStruct((0,), jnp.uint8),
    })
    params = convert_dit(sd, cfg, layout="official")
    from wam_jax.convert.common import flatten_tree

    flat = flatten_tree(params["params"])
    assert {k: tuple(v.shape) for k, v in flat.items()} == dit_param_shapes(cfg)
    assert sum(math.prod(v.shape) for v in flat.values()) == 2_059_174_912


def test_dit_full_2b_diffusers_state_dict_converts_abstractly():
    from diffusers import CosmosTransformer3DModel

    cfg = get_config("cosmos2b").model.video
    with torch.device("meta"):
        ref = CosmosTransformer3DModel(**_dit_kwargs(cfg))
    sd = {k: jax.ShapeDtypeStruct(tuple(v.shape), jnp.bfloat16) for k, v in ref.state_dict().items()}
    params = convert_dit(sd, cfg)
    from wam_jax.convert.common import flatten_tree

    assert sum(math.prod(v.shape) for v in flatten_tree(params["params"]).values()) == 2_059_174_912


# ---------------------------------------------------------------------------------------------- VAE
VAE_MEAN = tuple(float(x) for x in np.linspace(-0.6, 0.8, 4))
VAE_STD = tuple(float(x) for x in np.linspace(0.7, 2.1, 4))
VAE_CFG = VAEConfig(base_dim=8, z_dim=4, dim_mult=(1, 2, 2, 2), num_res_blocks=1,
                    latents_mean=VAE_MEAN, latents_std=VAE_STD)


@pytest.fixture(scope="module")
def vae():
    from diffusers import AutoencoderKLWan

    torch.manual_seed(0)
    ref = AutoencoderKLWan(base_dim=8, z_dim=4, dim_mult=[1, 2, 2, 2], num_res_blocks=1,
                           temperal_downsample=[False, True, True], latents_mean=list(VAE_MEAN),
                           latents_std=list(VAE_STD)).eval()
    _randomise(ref, 1)
    sd = ref.state_dict()
    params = jax.tree_util.tree_map(jnp.asarray, convert_vae(sd, VAE_CFG, layout="diffusers"))
    model = WanVAE(VAE_CFG)
    enc = jax.jit(lambda p, v: model.apply(p, v, method=WanVAE.encode))
    dec = jax.jit(lambda p, z: model.apply(p, z, method=WanVAE.decode))
    return ref, sd, params, enc, dec


# (B, F, H, W)
VAE_CASES = [(2, 9, 16, 24), (1, 5, 24, 16)]


@pytest.mark.parametrize("case", VAE_CASES, ids=lambda c: "B{}_F{}_{}x{}".format(*c))
def test_vae_latents_and_decode_match_diffusers(vae, case):
    ref, _, params, enc, dec = vae
    b, f, h, w = case
    g = torch.Generator().manual_seed(f)
    video = torch.rand(b, 3, f, h, w, generator=g) * 2 - 1
    mean = torch.tensor(VAE_MEAN).view(1, 4, 1, 1, 1)
    std = torch.tensor(VAE_STD).view(1, 4, 1, 1, 1)
    with torch.no_grad():
        mu = ref.encode(video).latent_dist.mode()  # deterministic encode = posterior mean
        z_ref = ((mu - mean) / std).numpy()
        x_ref = ref.decode(mu).sample.numpy()
    z = np.asarray(enc(params, jnp.asarray(video.numpy().transpose(0, 2, 3, 4, 1)))).transpose(0, 4, 1, 2, 3)
    assert z.shape == z_ref.shape == (b, 4, 1 + (f - 1) // 4, h // 8, w // 8)
    assert _rel(z, z_ref) < TOL
    x = np.asarray(dec(params, jnp.asarray(z_ref.transpose(0, 2, 3, 4, 1)))).transpose(0, 4, 1, 2, 3)
    assert x.shape == x_ref.shape == (b, 3, f, h, w)
    assert _rel(x, x_ref) < TOL


def test_vae_official_layout_equals_diffusers_layout(vae):
    _, sd, params, _, _ = vae
    off = diffusers_to_official_vae(sd, VAE_CFG)
    assert "encoder.downsamples.0.residual.0.gamma" in off and "conv1.weight" in off
    p2 = convert_vae(off, VAE_CFG)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(p2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_vae_strict_errors(vae):
    from wam_jax.convert.common import ConversionError

    _, sd, _, _, _ = vae
    bad = dict(sd)
    del bad["decoder.up_blocks.1.upsamplers.0.time_conv.bias"]
    bad["encoder.conv_in.weight"] = torch.zeros(8, 3, 3, 3)
    with pytest.raises(ConversionError) as e:
        convert_vae(bad, VAE_CFG)
    msg = str(e.value)
    assert "decoder.up_blocks.1.upsamplers.0.time_conv.bias" in msg and "encoder.conv_in.weight" in msg


def test_vae_full_size_official_state_dict_converts_abstractly():
    """The released Wan2.1 VAE layout: 194 tensors, names/shapes per the reference (§3.3)."""
    from diffusers import AutoencoderKLWan

    cfg = get_config("cosmos2b").model.vae
    with torch.device("meta"):
        ref = AutoencoderKLWan()
    diff = {k: jax.ShapeDtypeStruct(tuple(v.shape), jnp.bfloat16) for k, v in ref.state_dict().items()}
    off = diffusers_to_official_vae(diff, cfg)
    assert len(off) == 194
    spot = {
        "encoder.conv1.weight": (96, 3, 3, 3, 3), "encoder.downsamples.2.resample.1.weight": (96, 96, 3, 3),
        "encoder.downsamples.5.time_conv.weight": (192, 192, 3, 1, 1),
        "encoder.downsamples.3.shortcut.weight": (192, 96, 1, 1, 1),
        "encoder.middle.1.to_qkv.weight": (1152, 384, 1, 1), "encoder.middle.1.norm.gamma": (384, 1, 1),
        "encoder.head.2.weight": (32, 384, 3, 3, 3), "conv1.weight": (32, 32, 1, 1, 1),
        "conv2.weight": (16, 16, 1, 1, 1), "decoder.conv1.weight": (384, 16, 3, 3, 3),
        "decoder.upsamples.3.resample.1.weight": (192, 384, 3, 3),
        "decoder.upsamples.3.time_conv.weight": (768, 384, 3, 1, 1),
        "decoder.upsamples.4.residual.2.weight": (384, 192, 3, 3, 3),
        "decoder.upsamples.11.resample.1.weight": (96, 192, 3, 3), "decoder.head.0.gamma": (96, 1, 1, 1),
        "decoder.head.2.weight": (3, 96, 3, 3, 3),
    }
    for k, s in spot.items():
        assert tuple(off[k].shape) == s, k
    params = convert_vae(off, cfg)
    from wam_jax.convert.common import flatten_tree

    flat = flatten_tree(params["params"])
    assert {k: tuple(v.shape) for k, v in flat.items()} == vae_param_shapes(cfg)
    n_enc = sum(math.prod(v.shape) for k, v in flat.items() if k[0] in ("encoder", "quant_conv"))
    n_dec = sum(math.prod(v.shape) for k, v in flat.items() if k[0] in ("decoder", "post_quant_conv"))
    assert round(n_enc / 1e6, 1) == 53.6 and round(n_dec / 1e6, 1) == 73.3
