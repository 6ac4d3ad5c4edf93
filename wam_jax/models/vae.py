"""Wan2.1 causal 3D VAE (the Cosmos-Predict2.5 tokenizer) in Flax linen, channels-last.

Video (B, F, H, W, 3) in [-1, 1] with F = 1 + 4k  <->  latents (B, 1 + k, H/8, W/8, z_dim).

* Causal convs pad time by (2, 0) (two zero frames in front), space by 1; 1x1x1 convs are unpadded.
* "RMS norm" = L2-normalise over channels * sqrt(C) * gamma, in fp32.
* Temporal down/up-sampling lets the first frame bypass the temporal conv, so latent frame 0 depends
  on pixel frame 0 only: encoding the first frame alone gives latent frame 0 of any clip (tested).
* Wan runs the clip in chunks (1 frame, then 4) with a 2-frame feature cache; that is exactly a
  one-shot causal convolution over the whole clip, which is what this module computes.
* ``encode`` returns the normalised posterior mean ((mu - mean_c) / std_c, deterministic);
  ``decode`` inverts the normalisation and clamps to [-1, 1] (as Wan and diffusers do).
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from wam_jax.configs import VAEConfig
from wam_jax.nn.attention import attention
from wam_jax.nn.axes import Dense, dense_init, logical_param


def frames_to_unit(frames: Any) -> jax.Array:
    """uint8 frames (any shape, values 0..255) -> float32 in [-1, 1]."""
    frames = jnp.asarray(frames)
    if frames.dtype != jnp.uint8:
        raise ValueError(f"frames_to_unit expects uint8 frames, got {frames.dtype}")
    return frames.astype(jnp.float32) / 127.5 - 1.0


CONV_IMPLS = ("lax", "gemm")


def conv2d_nhwc(x: jax.Array, w: jax.Array, strides, padding, dtype, impl: str) -> jax.Array:
    """2D conv, x (N, H, W, Cin), w (kh, kw, Cin, Cout) HWIO, padding ((top, bottom), (left, right))
    -> (N, Ho, Wo, Cout) in ``dtype``. ``impl`` "lax": ``lax.conv_general_dilated``; "gemm": the kh x kw
    shifted (strided) windows concatenated along channels, then one matmul with K = kh kw Cin."""
    if impl == "lax":
        return jax.lax.conv_general_dilated(x, w, window_strides=strides, padding=padding,
                                            dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                            preferred_element_type=dtype)
    if impl != "gemm":
        raise ValueError(f"VAEConfig.conv_impl must be one of {CONV_IMPLS}, got {impl!r}")
    kh, kw, cin, cout = w.shape
    sh, sw = strides
    x = jnp.pad(x, ((0, 0), tuple(padding[0]), tuple(padding[1]), (0, 0)))
    ho, wo = (x.shape[1] - kh) // sh + 1, (x.shape[2] - kw) // sw + 1
    cols = [x[:, i:i + sh * (ho - 1) + 1:sh, j:j + sw * (wo - 1) + 1:sw] for i in range(kh) for j in range(kw)]
    patches = cols[0] if len(cols) == 1 else jnp.concatenate(cols, axis=-1)  # (N, Ho, Wo, kh kw Cin)
    return jax.lax.dot_general(patches, w.reshape(kh * kw * cin, cout), (((3,), (0,)), ((), ())),
                               preferred_element_type=dtype)


class CausalConv3d(nn.Module):
    """3D conv on (B, F, H, W, C); kernel (kt, kh, kw) stored DHWIO with axes (.., conv_in, conv_out).

    ``causal_pad``: pad time by (kt - 1, 0) and space by (kh // 2, kw // 2); False = no padding at all
    (the stride-2 temporal conv of ``downsample3d``).
    """

    features: int
    kernel: tuple[int, int, int] = (3, 3, 3)
    stride: tuple[int, int, int] = (1, 1, 1)
    causal_pad: bool = True
    dtype: Any = jnp.float32
    conv_impl: str = "lax"  # VAEConfig.conv_impl

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kt, kh, kw = self.kernel
        w = logical_param(self, "kernel", dense_init(), (kt, kh, kw, x.shape[-1], self.features),
                          (None, None, None, "conv_in", "conv_out"))
        b = logical_param(self, "bias", nn.initializers.zeros, (self.features,), ("conv_out",))
        spatial_pad = [(kh // 2, kh // 2), (kw // 2, kw // 2)] if self.causal_pad else [(0, 0), (0, 0)]
        one_frame = self.causal_pad and x.shape[1] == 1
        if self.stride[0] == 1 and (kt == 1 or one_frame):
            # A per-frame 2D conv is exact when the kernel has one temporal tap, and for a one-frame clip
            # (inference encodes frame 0 alone), where every tap but the last sees only the causal zero
            # padding. Frames fold into the batch. The 2D NHWC conv kernels are much better tuned: run as
            # 3D (NCDHW in XLA's layout), the stride-2 downsample convs got cuDNN layout transposes.
            bsz, f = x.shape[:2]
            y = conv2d_nhwc(x.reshape((bsz * f,) + x.shape[2:]).astype(self.dtype), w[kt - 1].astype(self.dtype),
                            self.stride[1:], spatial_pad, self.dtype, self.conv_impl)
            return (y + b.astype(self.dtype)).reshape((bsz, f) + y.shape[1:])
        # Any other case (kt > 1 over several frames, or a temporal stride): the kt temporal taps are
        # concatenated along channels and run as ONE 2D NHWC conv with kh x kw x (kt C) taps. XLA lowers
        # a bf16 3D conv to cuDNN with NCDHW <-> NDHWC transposes around it (38 ms of a 692 ms stage-2
        # step on an H200, session 17); the 2D form has none and the same FLOPs.
        if self.causal_pad:
            x = jnp.pad(x, ((0, 0), (kt - 1, 0), (0, 0), (0, 0), (0, 0)))
        st = self.stride[0]
        bsz, c = x.shape[0], x.shape[-1]
        f_out = (x.shape[1] - kt) // st + 1
        if f_out < 1:
            raise ValueError(f"CausalConv3d: {x.shape[1]} (padded) frames are fewer than the {kt} temporal taps")
        stop = st * (f_out - 1) + 1
        taps = jnp.concatenate([x[:, dt:dt + stop:st] for dt in range(kt)], axis=-1).astype(self.dtype)
        w2d = w.transpose(1, 2, 0, 3, 4).reshape(kh, kw, kt * c, self.features).astype(self.dtype)
        y = conv2d_nhwc(taps.reshape((bsz * f_out,) + taps.shape[2:]), w2d, self.stride[1:], spatial_pad,
                        self.dtype, self.conv_impl)
        return (y + b.astype(self.dtype)).reshape((bsz, f_out) + y.shape[1:])


class ChannelRMSNorm(nn.Module):
    """Wan "RMS_norm": x / max(||x||_2, 1e-12) * sqrt(C) * gamma over channels (fp32 math)."""

    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        gamma = logical_param(self, "gamma", nn.initializers.ones, (c,), ("norm",))
        xf = x.astype(jnp.float32)
        nrm = jnp.sqrt(jnp.sum(jnp.square(xf), axis=-1, keepdims=True))
        return (xf / jnp.maximum(nrm, 1e-12) * np.sqrt(c) * gamma).astype(self.dtype)


class ResidualBlock(nn.Module):
    """[norm, SiLU, conv3, norm, SiLU, (dropout 0), conv3] + shortcut (1x1x1 conv when in != out)."""

    out_dim: int
    dtype: Any = jnp.float32
    conv_impl: str = "lax"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dt = self.dtype
        if x.shape[-1] != self.out_dim:
            h = CausalConv3d(self.out_dim, (1, 1, 1), dtype=dt, conv_impl=self.conv_impl, name="shortcut")(x)
        else:
            h = x
        y = nn.silu(ChannelRMSNorm(dt, name="norm1")(x))
        y = CausalConv3d(self.out_dim, dtype=dt, conv_impl=self.conv_impl, name="conv1")(y)
        y = nn.silu(ChannelRMSNorm(dt, name="norm2")(y))
        y = CausalConv3d(self.out_dim, dtype=dt, conv_impl=self.conv_impl, name="conv2")(y)
        return y + h


class AttentionBlock(nn.Module):
    """Per-frame single-head spatial self-attention (1x1 qkv / proj convs as Dense), residual."""

    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        b, f, h, w, c = x.shape
        y = ChannelRMSNorm(self.dtype, name="norm")(x).reshape(b * f, h * w, c)
        qkv = Dense(3 * c, axes=("conv_in", "conv_out"), use_bias=True, dtype=self.dtype, name="to_qkv")(y)
        q, k, v = jnp.split(qkv, 3, axis=-1)
        o = attention(q[:, :, None], k[:, :, None], v[:, :, None], "xla")[:, :, 0]  # head_dim = C
        o = Dense(c, axes=("conv_in", "conv_out"), use_bias=True, dtype=self.dtype, name="proj")(o)
        return x + o.reshape(b, f, h, w, c).astype(x.dtype)


class Resample(nn.Module):
    """downsample2d/3d (zero-pad right/bottom, 3x3 stride-2 conv; 3d adds a stride-2 temporal conv that
    frame 0 bypasses) and upsample2d/3d (3d: temporal conv C -> 2C, frames 1.. only, whose halves become
    two output frames; then nearest x2 and 3x3 conv C -> C/2)."""

    mode: str
    dtype: Any = jnp.float32
    conv_impl: str = "lax"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        b, f, h, w, c = x.shape
        dt = self.dtype
        if self.mode == "upsample3d" and f > 1:
            y = CausalConv3d(2 * c, (3, 1, 1), dtype=dt, conv_impl=self.conv_impl, name="time_conv")(x[:, 1:])
            y = y.reshape(b, f - 1, h, w, 2, c).transpose(0, 1, 4, 2, 3, 5).reshape(b, 2 * (f - 1), h, w, c)
            x = jnp.concatenate([x[:, :1].astype(y.dtype), y], axis=1)
        elif self.mode == "upsample3d" and self.is_initializing():
            CausalConv3d(2 * c, (3, 1, 1), dtype=dt, conv_impl=self.conv_impl, name="time_conv")(
                jnp.zeros((b, 1, h, w, c), x.dtype))
        if self.mode.startswith("upsample"):
            x = jnp.repeat(jnp.repeat(x, 2, axis=2), 2, axis=3)  # nearest(-exact) x2
            return CausalConv3d(c // 2, (1, 3, 3), dtype=dt, conv_impl=self.conv_impl, name="conv")(x)
        if self.mode not in ("downsample2d", "downsample3d"):
            raise ValueError(f"unknown resample mode {self.mode!r}")
        x = jnp.pad(x, ((0, 0), (0, 0), (0, 1), (0, 1), (0, 0)))
        x = CausalConv3d(c, (1, 3, 3), (1, 2, 2), causal_pad=False, dtype=dt, conv_impl=self.conv_impl,
                         name="conv")(x)
        if self.mode == "downsample3d":
            tc = CausalConv3d(c, (3, 1, 1), (2, 1, 1), causal_pad=False, dtype=dt, conv_impl=self.conv_impl,
                              name="time_conv")
            if f >= 3:
                x = jnp.concatenate([x[:, :1], tc(x).astype(x.dtype)], axis=1)
            elif self.is_initializing():
                tc(jnp.zeros((b, 3) + x.shape[2:], x.dtype))
        return x


def _mid(x, dtype, name, conv_impl):
    x = ResidualBlock(x.shape[-1], dtype, conv_impl, name=f"{name}_res_0")(x)
    x = AttentionBlock(dtype, name=f"{name}_attn")(x)
    return ResidualBlock(x.shape[-1], dtype, conv_impl, name=f"{name}_res_1")(x)


class Encoder(nn.Module):
    cfg: VAEConfig
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        cfg, dt = self.cfg, self.dtype
        dims = [cfg.base_dim * u for u in (1, *cfg.dim_mult)]
        x = CausalConv3d(dims[0], dtype=dt, conv_impl=cfg.conv_impl, name="conv_in")(x)
        k = 0
        for i, out_dim in enumerate(dims[1:]):
            for _ in range(cfg.num_res_blocks):
                x = ResidualBlock(out_dim, dt, cfg.conv_impl, name=f"down_{k}")(x)
                k += 1
            if i != len(cfg.dim_mult) - 1:
                mode = "downsample3d" if cfg.temporal_downsample[i] else "downsample2d"
                x = Resample(mode, dt, cfg.conv_impl, name=f"down_{k}")(x)
                k += 1
        x = _mid(x, dt, "mid", cfg.conv_impl)
        x = nn.silu(ChannelRMSNorm(dt, name="norm_out")(x))
        return CausalConv3d(2 * cfg.z_dim, dtype=dt, conv_impl=cfg.conv_impl, name="conv_out")(x)


class Decoder(nn.Module):
    cfg: VAEConfig
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        cfg, dt = self.cfg, self.dtype
        mult = cfg.dim_mult
        dims = [cfg.base_dim * u for u in (mult[-1], *mult[::-1])]
        up_t = tuple(cfg.temporal_downsample[::-1])
        x = CausalConv3d(dims[0], dtype=dt, conv_impl=cfg.conv_impl, name="conv_in")(z)
        x = _mid(x, dt, "mid", cfg.conv_impl)
        k = 0
        for i, out_dim in enumerate(dims[1:]):
            for _ in range(cfg.num_res_blocks + 1):
                x = ResidualBlock(out_dim, dt, cfg.conv_impl, name=f"up_{k}")(x)
                k += 1
            if i != len(mult) - 1:
                x = Resample("upsample3d" if up_t[i] else "upsample2d", dt, cfg.conv_impl, name=f"up_{k}")(x)
                k += 1
        x = nn.silu(ChannelRMSNorm(dt, name="norm_out")(x))
        return CausalConv3d(3, dtype=dt, conv_impl=cfg.conv_impl, name="conv_out")(x)


class WanVAE(nn.Module):
    """Wan2.1 VAE. ``init`` via ``method=WanVAE.init_all`` (creates encoder and decoder params)."""

    cfg: VAEConfig
    dtype: Any = jnp.float32

    def setup(self):
        cfg = self.cfg
        if len(cfg.latents_mean) != cfg.z_dim or len(cfg.latents_std) != cfg.z_dim:
            raise ValueError(f"VAEConfig latents_mean/latents_std need z_dim={cfg.z_dim} entries, got "
                             f"{len(cfg.latents_mean)}/{len(cfg.latents_std)}")
        if cfg.conv_impl not in CONV_IMPLS:
            raise ValueError(f"VAEConfig.conv_impl must be one of {CONV_IMPLS}, got {cfg.conv_impl!r}")
        self.encoder = Encoder(cfg, self.dtype)
        self.quant_conv = CausalConv3d(2 * cfg.z_dim, (1, 1, 1), dtype=self.dtype, conv_impl=cfg.conv_impl)
        self.post_quant_conv = CausalConv3d(cfg.z_dim, (1, 1, 1), dtype=self.dtype, conv_impl=cfg.conv_impl)
        self.decoder = Decoder(cfg, self.dtype)

    @property
    def spatial_factor(self) -> int:
        return 2 ** (len(self.cfg.dim_mult) - 1)

    @property
    def temporal_factor(self) -> int:
        return 2 ** sum(bool(t) for t in self.cfg.temporal_downsample)

    def _stats(self):
        mean = jnp.asarray(self.cfg.latents_mean, jnp.float32)
        std = jnp.asarray(self.cfg.latents_std, jnp.float32)
        return mean, std

    def encode(self, video: jax.Array) -> jax.Array:
        """video (B, F, H, W, 3) in [-1, 1], F = 1 + 4k -> normalised latent mean (B, 1+k, H/8, W/8, z) fp32."""
        if video.ndim != 5 or video.shape[-1] != 3:
            raise ValueError(f"WanVAE.encode expects video (B, F, H, W, 3), got {video.shape}")
        _, f, h, w, _ = video.shape
        s, tf = self.spatial_factor, self.temporal_factor
        if (f - 1) % tf or h % s or w % s:
            raise ValueError(f"WanVAE.encode: frames F={f} must be 1 + {tf}k and H, W = {h}, {w} divisible by {s}")
        moments = self.quant_conv(self.encoder(video))
        mu = moments[..., : self.cfg.z_dim].astype(jnp.float32)
        mean, std = self._stats()
        return (mu - mean) / std

    def decode(self, latents: jax.Array) -> jax.Array:
        """normalised latents (B, T, h, w, z) -> video (B, 1 + 4(T-1), 8h, 8w, 3) fp32 clamped to [-1, 1]."""
        if latents.ndim != 5 or latents.shape[-1] != self.cfg.z_dim:
            raise ValueError(f"WanVAE.decode expects latents (B, T, h, w, {self.cfg.z_dim}), got {latents.shape}")
        mean, std = self._stats()
        z = latents.astype(jnp.float32) * std + mean
        x = self.decoder(self.post_quant_conv(z))
        return jnp.clip(x.astype(jnp.float32), -1.0, 1.0)

    def init_all(self, video: jax.Array) -> jax.Array:
        """Touch encoder and decoder (for ``init``); returns the reconstruction."""
        return self.decode(self.encode(video))
