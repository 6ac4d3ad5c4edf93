"""Cosmos-Predict2.5 video DiT (``MinimalV1LVGDiT``) in Flax linen.

Architecture (per block, pre-norm, AdaLN-LoRA modulated, no biases, no dropout)::

    x += gate1 * SelfAttn(LN(x) * (1 + scale1) + shift1)     # QK RMSNorm, 3D RoPE (rotate-half)
    x += gate2 * CrossAttn(LN(x) * (1 + scale2) + shift2)    # QK RMSNorm, no RoPE, 1024-d text K/V
    x += gate3 * MLP(LN(x) * (1 + scale3) + shift3)          # Linear D->4D, exact GELU, Linear 4D->D

with (shift_i, scale_i, gate_i) = Linear(Linear(SiLU(t_emb))) + adaln_lora (the shared term), t_emb =
RMSNorm(sinusoid(t)) and adaln_lora = Linear(SiLU(Linear(sinusoid(t)))), one (per-frame) timestep per
latent frame. Inputs are channels-last latents (B, T, H, W, 16) plus a condition-mask and a padding-mask
channel (18 channels, patchified 1x2x2 channel-major into 72-vectors); the output is unpatchified
channel-minor. Time semantics: ``timesteps`` is the network time sigma in [0, 1] (what diffusers 0.42.1
passes; the official net receives 1000 * sigma and multiplies by ``timestep_scale`` = 0.001).

Numerics: params fp32; the residual stream (unless ``cfg.residual_dtype="compute"``: then it is stored in
``dtype``, each residual add computed in fp32 and rounded), LayerNorm, modulation, timestep MLP, RoPE and
the final layer run in fp32; the big matmuls and attention run in ``dtype`` (bf16 on GPU).

Blocks are one ``nn.scan`` over stacked params (leading logical axis ``layers``), optionally rematerialised
(``remat``: "full", "dots", "dots+attn", ..., see :mod:`wam_jax.models.remat`); ``stop_after_block=k`` scans only over the first k + 1 slices, so later blocks are not
computed (nor differentiated). ``cfg.scan_unroll`` unrolls the scan (serving sets it to the blocks run: a
straight-line program without a per-block device loop; the params keep the stacked layout).
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from wam_jax.configs import VideoDiTConfig
from wam_jax.models.remat import LN_STATS, MATMUL_INPUT, block_policy, parse_remat
from wam_jax.nn.attention import attention, resolve_attention_impl
from wam_jax.nn.axes import Dense, DenseKernel
from wam_jax.nn.embeddings import timestep_sinusoid
from wam_jax.nn.norms import RMSNorm
from wam_jax.nn.rope import apply_rope_rotate_half, cosmos_rope_angles

LN_EPS = 1e-6
RESIDUAL_DTYPES = ("float32", "compute")  # VideoDiTConfig.residual_dtype: fp32, or the compute dtype


def _layer_norm(x: jax.Array) -> jax.Array:
    """``layer_norm(x, LN_EPS)`` (same numbers) with its mean and variance named ``LN_STATS``, so the
    "dots+lnstats" remat spec can keep them for the backward (the variance, not 1/std: rsqrt's VJP
    reads its own output, which a named copy would not stand in for)."""
    x = x.astype(jnp.float32)
    mean = checkpoint_name(jnp.mean(x, axis=-1, keepdims=True), LN_STATS)
    var = checkpoint_name(jnp.mean(jnp.square(x - mean), axis=-1, keepdims=True), LN_STATS)
    return (x - mean) * jax.lax.rsqrt(var + LN_EPS)


def _modulate(x: jax.Array, shift: jax.Array, scale: jax.Array, t: int) -> jax.Array:
    """LN(x) * (1 + scale) + shift with per-frame (B, T, D) modulation on tokens (B, T*S, D); fp32."""
    b, n, d = x.shape
    xn = _layer_norm(x).reshape(b, t, n // t, d)
    return (xn * (1.0 + scale[:, :, None]) + shift[:, :, None]).reshape(b, n, d)


def _gated(gate: jax.Array, y: jax.Array, t: int) -> jax.Array:
    b, n, d = y.shape
    return (gate[:, :, None] * y.astype(jnp.float32).reshape(b, t, n // t, d)).reshape(b, n, d)


class AdaLNModulation(nn.Module):
    """SiLU -> Linear(D -> lora) -> Linear(lora -> n*D), fp32 (Cosmos ``adaln_modulation_*``)."""

    n: int
    features: int
    lora_dim: int

    @nn.compact
    def __call__(self, t_emb: jax.Array) -> jax.Array:
        h = Dense(self.lora_dim, axes=("embed", "lora"), name="linear_1")(nn.silu(t_emb))
        return Dense(self.n * self.features, axes=("lora", "adaln"), name="linear_2")(h)


class Attention(nn.Module):
    """Multi-head attention with QK RMSNorm; RoPE on q/k when ``angles`` is given.

    Self-attention params may hold one fused ``qkv_proj`` kernel (D, 3D) instead of q/k/v_proj (the
    serving layout of :func:`wam_jax.models.wam.fuse_qkv`): one matmul instead of three, same numbers.
    ``kv``: precomputed (k, v) (B|1, S, heads, hd) in the compute dtype (k after its RMSNorm), as a
    ``kv_only=True`` call returns them (the serving cache of a prompt's cross-attention K/V, :class:`TextKV`).
    """

    cfg: VideoDiTConfig
    dtype: Any
    impl: str
    kv_axis: str  # logical axis of the K/V input ("embed" for self-attn, "cross_embed" for cross-attn)

    def _kv(self, context: jax.Array) -> tuple[jax.Array, jax.Array]:
        cfg = self.cfg
        d, nh = cfg.model_channels, cfg.num_heads
        b, lk, _ = context.shape
        if cfg.fused_projections:
            k, v = self._fused_dense(context, ("k_proj", "v_proj"), self.kv_axis)
        else:
            k = Dense(d, axes=(self.kv_axis, "heads"), dtype=self.dtype, name="k_proj")(context)
            v = Dense(d, axes=(self.kv_axis, "heads"), dtype=self.dtype, name="v_proj")(context)
        return k.reshape(b, lk, nh, d // nh), v.reshape(b, lk, nh, d // nh)

    def _fused_dense(self, x: jax.Array, names: tuple[str, ...], in_axis: str) -> list[jax.Array]:
        """``[Dense(D, name=n)(x) for n in names]`` as ONE matmul on the kernels concatenated along their
        output axis (``cfg.fused_projections``); the params are those separate Denses' (same names,
        shapes, initializer and axes). -> one (..., D) array per name."""
        d, dt = self.cfg.model_channels, self.dtype
        w = jnp.concatenate([DenseKernel((x.shape[-1], d), (in_axis, "heads"), name=n)().astype(dt) for n in names],
                            axis=1)
        y = jnp.dot(x.astype(dt), w, preferred_element_type=dt)
        return jnp.split(y, len(names), axis=-1)

    @nn.compact
    def __call__(self, x: jax.Array | None, context: jax.Array | None, angles: jax.Array | None,
                 kv: tuple[jax.Array, jax.Array] | None = None, kv_only: bool = False):
        """-> (B, Lq, D) output; with ``kv_only``, just the (k, v) of ``context`` (see the class docstring)."""
        cfg, dt = self.cfg, self.dtype
        d, nh = cfg.model_channels, cfg.num_heads
        hd = d // nh
        if kv_only:
            k, v = self._kv(context)
            return RMSNorm(cfg.qk_norm_eps, name="k_norm")(k).astype(dt), v.astype(dt)
        b, lq, _ = x.shape
        if kv is not None:
            q = Dense(d, axes=("embed", "heads"), dtype=dt, name="q_proj")(x).reshape(b, lq, nh, hd)
            q = RMSNorm(cfg.qk_norm_eps, name="q_norm")(q)
            k, v = kv
            o = attention(q.astype(dt), k.astype(dt), v.astype(dt), self.impl).reshape(b, lq, d)
            return Dense(d, axes=("heads", "embed"), dtype=dt, name="output_proj")(o)
        if self.has_variable("params", "qkv_proj"):
            if context is not x:
                raise ValueError("a fused qkv_proj only serves self-attention (its K/V input is the query input)")
            qkv = Dense(3 * d, axes=("embed", "heads"), dtype=dt, name="qkv_proj")(x)
            q, k, v = (y.reshape(b, lq, nh, hd) for y in jnp.split(qkv, 3, axis=-1))
        elif cfg.fused_projections and context is x:
            q, k, v = (y.reshape(b, lq, nh, hd) for y in self._fused_dense(x, ("q_proj", "k_proj", "v_proj"), "embed"))
        else:
            q = Dense(d, axes=("embed", "heads"), dtype=dt, name="q_proj")(x).reshape(b, lq, nh, hd)
            k, v = self._kv(context)
        q = RMSNorm(cfg.qk_norm_eps, name="q_norm")(q)  # fp32, one (head_dim,) scale shared by all heads
        k = RMSNorm(cfg.qk_norm_eps, name="k_norm")(k)
        if angles is not None:
            q = apply_rope_rotate_half(q, angles)
            k = apply_rope_rotate_half(k, angles)
        o = attention(q.astype(dt), k.astype(dt), v.astype(dt), self.impl).reshape(b, lq, d)
        return Dense(d, axes=("heads", "embed"), dtype=dt, name="output_proj")(o)


class MLP(nn.Module):
    cfg: VideoDiTConfig
    dtype: Any

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        hidden = int(self.cfg.model_channels * self.cfg.mlp_ratio)
        h = Dense(hidden, axes=("embed", "mlp"), dtype=self.dtype, name="layer1")(x)
        h = exact_gelu(h)
        return Dense(self.cfg.model_channels, axes=("mlp", "embed"), dtype=self.dtype, name="layer2")(h)


def exact_gelu(h: jax.Array) -> jax.Array:
    """Exact (erf) GELU, torch ``nn.GELU()``: 0.5 h (1 + erf(h / sqrt 2)), computed in fp32 and returned in
    ``h``'s dtype (torch computes a bf16 GELU in fp32 too). ``jax.nn.gelu(approximate=False)`` on bf16
    rounds h / sqrt 2 to bf16 before its erfc, and XLA ran it as two kernels over the (588, 8192) MLP
    activation on an H100 (23 us per block); this is one elementwise fusion. (In the far negative tail,
    GELU < 3e-4, 1 + erf cancels: within 2e-5 of torch there, tests/models/test_video_dit.py.)"""
    x = h.astype(jnp.float32)
    return (0.5 * x * (1.0 + jax.lax.erf(x * 0.7071067811865476))).astype(h.dtype)


MODULATION_NAMES = ("adaln_modulation_self_attn", "adaln_modulation_cross_attn", "adaln_modulation_mlp")


PRECOMPUTE_MODES = ("", "modulation", "text_kv")


class Block(nn.Module):
    """One DiT block; scan body signature (carry, *broadcast, mods, text_kv) -> (carry, output).

    ``mods`` (B|1, T, 9D): this block's precomputed (shift, scale, gate) x (self, cross, mlp) modulation
    (see :class:`TimeConditioning`), or None to compute it from ``t_emb`` / ``adaln_lora``. ``text_kv``:
    this block's precomputed cross-attention (k, v) of the text (see :class:`TextKV`), or None to project
    ``text``. ``precompute`` = "modulation" / "text_kv": compute only that and return it as the scan
    output (the carry passes through).
    """

    cfg: VideoDiTConfig
    dtype: Any
    impl: str
    precompute: str = ""

    @nn.compact
    def __call__(self, x, t_emb, adaln_lora, text, angles, mods=None, text_kv=None):
        cfg, dt = self.cfg, self.dtype
        if self.precompute == "text_kv":
            return x, Attention(cfg, dt, self.impl, "cross_embed", name="cross_attn")(None, text, None, kv_only=True)
        d, t = cfg.model_channels, t_emb.shape[1]
        if self.precompute == "modulation":
            m = [AdaLNModulation(3, d, cfg.adaln_lora_dim, name=n)(t_emb) + adaln_lora for n in MODULATION_NAMES]
            return x, jnp.concatenate(m, axis=-1)
        parts = iter(jnp.split(mods, 3, axis=-1)) if mods is not None else None

        def mod(name):
            m = next(parts) if parts is not None else \
                AdaLNModulation(3, d, cfg.adaln_lora_dim, name=name)(t_emb) + adaln_lora
            return jnp.split(m, 3, axis=-1)  # shift, scale, gate

        def normed(shift, scale):  # the modulated norm, cast for the matmuls ("dots_inputs" saves it)
            return checkpoint_name(_modulate(x, shift, scale, t).astype(dt), MATMUL_INPUT)

        def residual_add(x, y, gate):  # in fp32, stored in the stream's dtype
            return (x + _gated(gate, y, t)).astype(x.dtype)

        shift, scale, gate = mod("adaln_modulation_self_attn")
        h = normed(shift, scale)
        x = residual_add(x, Attention(cfg, dt, self.impl, "embed", name="self_attn")(h, h, angles), gate)

        shift, scale, gate = mod("adaln_modulation_cross_attn")
        h = normed(shift, scale)
        x = residual_add(x, Attention(cfg, dt, self.impl, "cross_embed", name="cross_attn")(h, text, None, text_kv), gate)

        shift, scale, gate = mod("adaln_modulation_mlp")
        h = normed(shift, scale)
        x = residual_add(x, MLP(cfg, dt, name="mlp")(h), gate)
        return x, None


class BlockStack(nn.Module):
    """``length`` blocks as one scan over stacked params (leading axis ``layers``)."""

    cfg: VideoDiTConfig
    dtype: Any
    impl: str
    remat: str
    length: int
    precompute: str = ""

    @nn.compact
    def __call__(self, x, t_emb, adaln_lora, text, angles, mods=None, text_kv=None):
        """-> x after the blocks; with ``precompute``, the blocks' stacked outputs of that mode (see
        :class:`Block`). ``mods`` / ``text_kv``: stacked per-block precomputed inputs (leading axis
        ``length``) or None."""
        if self.precompute not in PRECOMPUTE_MODES:
            raise ValueError(f"BlockStack precompute must be one of {PRECOMPUTE_MODES}, got {self.precompute!r}")
        policy = block_policy(self.remat)
        block = Block if policy is None else nn.remat(Block, prevent_cse=False, policy=policy)
        scanned = nn.scan(
            block,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=(nn.broadcast,) * 4 + (0, 0),
            length=self.length,
            unroll=max(1, min(self.cfg.scan_unroll, self.length)),
            metadata_params={nn.PARTITION_NAME: "layers"},
        )
        x, ys = scanned(self.cfg, self.dtype, self.impl, self.precompute, name="layers")(
            x, t_emb, adaln_lora, text, angles, mods, text_kv)
        return ys if self.precompute else x


def _block_stack(cfg: VideoDiTConfig, dt, impl: str, remat: str, n_run: int, initializing: bool,
                 precompute: str = "") -> BlockStack:
    """The ``blocks`` scan over the first ``n_run`` stacked block params (all of them at init)."""
    if n_run == cfg.num_blocks or initializing:
        return BlockStack(cfg, dt, impl, remat, cfg.num_blocks, precompute, name="blocks")
    return nn.map_variables(BlockStack, "params", trans_in_fn=_take_first(n_run))(
        cfg, dt, impl, remat, n_run, precompute, name="blocks")


def _take_first(n: int):
    def fn(variables):
        return jax.tree_util.tree_map(lambda a: a[:n], variables)

    return fn


class VideoDiT(nn.Module):
    """Cosmos-Predict2.5 DiT. See the module docstring for the architecture and numerics.

    Attributes:
      cfg: the network config (``cosmos2b`` preset = the released 2B).
      dtype: compute dtype of matmuls/attention (params stay fp32).
      remat: rematerialisation spec of each block, e.g. "none", "full", "dots", "dots+attn"
        (:mod:`wam_jax.models.remat`).
    """

    cfg: VideoDiTConfig
    dtype: Any = jnp.float32
    remat: str = "none"

    @nn.compact
    def __call__(
        self,
        latents: jax.Array,
        cond_mask: jax.Array,
        timesteps: jax.Array,
        text_emb: jax.Array,
        padding_mask: jax.Array | None = None,
        stop_after_block: int | None = None,
        time_cond: dict | None = None,
        text_kv: tuple[jax.Array, jax.Array] | None = None,
        text_projected: bool = False,
        project_text_only: bool = False,
    ) -> jax.Array:
        """Velocity prediction, or hooked block activations.

        Args:
          latents: (B, T, H, W, latent_channels) normalised VAE latents (clean on conditioning frames).
          cond_mask: (B, T) 1.0 on conditioning latent frames, else 0.0.
          timesteps: (B, T) network time sigma in [0, 1] per latent frame (NOT x1000; conditioning
            frames get e.g. 1e-4).
          text_emb: (B, N, text_embed_dim) raw text embeddings (projected to ``crossattn_dim`` inside when
            ``use_crossattn_projection``), or (B, N, crossattn_dim) otherwise.
          padding_mask: optional (B, H, W) padding mask at latent resolution (default zeros).
          stop_after_block: k -> return the (B, T*(H/p)*(W/p), model_channels) fp32 activations after block
            k (0-based) without computing blocks k+1..; None -> full forward.
          time_cond: the output of :class:`TimeConditioning` for these ``timesteps`` (batch 1 or B), or
            None. Everything that depends only on the timesteps is then read from it instead of being
            computed (serving: the policy's timesteps are fixed, so it is computed once at load). The
            caller guarantees it belongs to ``timesteps`` and covers the blocks run.
          text_kv: :class:`TextKV` of ``text_emb`` (each (n_blocks, B|1, N, heads, hd)), or None: the
            cross-attention then reads the precomputed K/V (serving: once per prompt, not per chunk).
          text_projected: ``text_emb`` is already :meth:`project_text`'s (B, N, crossattn_dim) output (a
            step with several passes over the same prompts projects them once).
          project_text_only: return :meth:`project_text` of ``text_emb`` (the other inputs are ignored).

        Returns:
          velocity (B, T, H, W, latent_channels) fp32, or the block-k activations.
        """
        cfg, dt = self.cfg, self.dtype
        if project_text_only:
            return self._text_context(text_emb)
        parse_remat(self.remat)  # a bad spec fails here, naming the grammar
        if cfg.scan_unroll < 1:
            raise ValueError(f"video.scan_unroll must be >= 1 (1 = rolled block loop), got {cfg.scan_unroll}")
        if cfg.residual_dtype not in RESIDUAL_DTYPES:
            raise ValueError(f"video.residual_dtype must be one of {RESIDUAL_DTYPES}, got {cfg.residual_dtype!r}")
        b, t, h, w, c = latents.shape
        p, pt = cfg.patch_spatial, cfg.patch_temporal
        d, nh = cfg.model_channels, cfg.num_heads
        hd = d // nh
        self._check_inputs(latents, cond_mask, timesteps, text_emb, padding_mask, stop_after_block, text_projected)
        tp, hp, wp = t // pt, h // p, w // p

        # 1. inputs: [latent | condition mask | padding mask] channels, then channel-major patches.
        cmask = jnp.broadcast_to(cond_mask.astype(jnp.float32)[:, :, None, None, None], (b, t, h, w, 1))
        pmask = jnp.zeros((b, h, w), jnp.float32) if padding_mask is None else padding_mask.astype(jnp.float32)
        pmask = jnp.broadcast_to(pmask[:, None, :, :, None], (b, t, h, w, 1))
        x = jnp.concatenate([latents.astype(jnp.float32), cmask, pmask], axis=-1)
        cin = x.shape[-1]
        x = x.reshape(b, tp, pt, hp, p, wp, p, cin).transpose(0, 1, 3, 5, 7, 2, 4, 6)
        x = x.reshape(b, tp * hp * wp, cin * pt * p * p)
        residual_dt = jnp.float32 if cfg.residual_dtype == "float32" else dt
        x = Dense(d, axes=("patch", "embed"), dtype=dt, name="x_embedder")(x).astype(residual_dt)

        # 2. RoPE table (fp32) for the (T, H/p, W/p) grid.
        ratios = (cfg.rope_t_extrapolation, cfg.rope_h_extrapolation, cfg.rope_w_extrapolation)
        angles = cosmos_rope_angles(tp, hp, wp, hd, ratios)

        # 3. time: sinusoid -> (a) adaln_lora = Linear(SiLU(Linear(.))) shared by all blocks; (b) t_emb.
        if time_cond is None:
            sin = timestep_sinusoid(timesteps.astype(jnp.float32), d)  # (B, T, D)
            adaln_lora = TimestepEmbedder(d, name="t_embedder")(sin)  # (B, T, 3D)
            t_emb = RMSNorm(LN_EPS, name="t_embedding_norm")(sin)  # (B, T, D)
            mods = None
        else:
            t_emb, adaln_lora, mods = time_cond["t_emb"], time_cond["adaln_lora"], time_cond["block_mods"]

        # 4. text: optional 100352 -> 1024 projection + exact GELU (unless the caller projected it).
        text = text_emb.astype(dt) if text_projected else self._text_context(text_emb)

        # 5. blocks (one scan; truncated at the hook when asked).
        impl = resolve_attention_impl(cfg.attention, dt, hd)
        n_run = cfg.num_blocks if stop_after_block is None else stop_after_block + 1
        if mods is not None and mods.shape[0] < n_run:
            raise ValueError(f"time_cond covers {mods.shape[0]} blocks, the pass runs {n_run}")
        stack = _block_stack(cfg, dt, impl, self.remat, n_run, self.is_initializing())
        if text_kv is not None and text_kv[0].shape[0] < n_run:
            raise ValueError(f"text_kv covers {text_kv[0].shape[0]} blocks, the pass runs {n_run}")
        x = stack(x, t_emb, adaln_lora, text, angles, None if mods is None else mods[:n_run],
                  None if text_kv is None else tuple(a[:n_run] for a in text_kv))
        x = x.astype(jnp.float32)
        if stop_after_block is not None and not self.is_initializing():
            return x

        # 6. final layer (fp32) and channel-minor unpatchify.
        x = FinalLayer(cfg, name="final_layer")(x, t_emb, adaln_lora)
        x = x.reshape(b, tp, hp, wp, p, p, pt, cfg.latent_channels)
        x = x.transpose(0, 1, 6, 2, 4, 3, 5, 7).reshape(b, t, h, w, cfg.latent_channels)
        return x

    def _text_context(self, text_emb: jax.Array) -> jax.Array:
        """(B, N, text_embed_dim) -> (B, N, crossattn_dim) cross-attention context in the compute dtype:
        ``crossattn_proj`` + exact GELU when ``use_crossattn_projection``, else a cast."""
        cfg, dt = self.cfg, self.dtype
        text = text_emb.astype(dt)
        if cfg.use_crossattn_projection:
            want = cfg.text_embed_dim
            if text.ndim != 3 or text.shape[-1] != want:
                raise ValueError(f"VideoDiT text_emb must be (B, N, {want}), got {text.shape}")
            text = Dense(cfg.crossattn_dim, axes=("text_embed", "cross_embed"), use_bias=True, dtype=dt,
                         name="crossattn_proj")(text)
            text = nn.gelu(text, approximate=False)
        return text.astype(dt)

    def project_text(self, text_emb: jax.Array) -> jax.Array:
        """The blocks' cross-attention context of ``text_emb`` (see :meth:`_text_context`); pass it back
        with ``text_projected=True`` to run several passes over the same prompts with one projection."""
        return self(None, None, None, text_emb, project_text_only=True)

    def features(self, latents, cond_mask, timesteps, text_emb, padding_mask=None, block: int | None = None,
                 time_cond: dict | None = None, text_kv=None, text_projected: bool = False):
        """Activations (B, L, model_channels) after ``block`` (default ``cfg.hook_block``); later blocks skipped."""
        k = self.cfg.hook_block if block is None else block
        return self(latents, cond_mask, timesteps, text_emb, padding_mask, stop_after_block=k, time_cond=time_cond,
                    text_kv=text_kv, text_projected=text_projected)

    def _check_inputs(self, latents, cond_mask, timesteps, text_emb, padding_mask, stop_after_block,
                      text_projected=False):
        cfg = self.cfg
        if latents.ndim != 5 or latents.shape[-1] != cfg.latent_channels:
            raise ValueError(f"VideoDiT latents must be (B, T, H, W, {cfg.latent_channels}), got {latents.shape}")
        b, t, h, w, _ = latents.shape
        p, pt = cfg.patch_spatial, cfg.patch_temporal
        if h % p or w % p or t % pt:
            raise ValueError(f"VideoDiT latent (T, H, W) = {(t, h, w)} must be divisible by the patch "
                             f"({pt}, {p}, {p})")
        if h // p > cfg.max_patches_hw or w // p > cfg.max_patches_hw or t // pt > cfg.max_latent_frames:
            raise ValueError(f"VideoDiT latent grid {(t // pt, h // p, w // p)} exceeds the RoPE caps "
                             f"(max_latent_frames={cfg.max_latent_frames}, max_patches_hw={cfg.max_patches_hw})")
        for name, arr in (("cond_mask", cond_mask), ("timesteps", timesteps)):
            if arr.shape != (b, t):
                raise ValueError(f"VideoDiT {name} must be (B, T) = {(b, t)}, got {arr.shape}")
        want = cfg.text_embed_dim if cfg.use_crossattn_projection and not text_projected else cfg.crossattn_dim
        if text_emb.ndim != 3 or text_emb.shape[0] != b or text_emb.shape[-1] != want:
            raise ValueError(f"VideoDiT text_emb must be (B={b}, N, {want}), got {text_emb.shape}")
        if padding_mask is not None and padding_mask.shape != (b, h, w):
            raise ValueError(f"VideoDiT padding_mask must be (B, H, W) = {(b, h, w)}, got {padding_mask.shape}")
        if stop_after_block is not None and not 0 <= stop_after_block < cfg.num_blocks:
            raise ValueError(f"stop_after_block must be in [0, {cfg.num_blocks}), got {stop_after_block}")


class FinalLayer(nn.Module):
    """LN -> modulate with (shift, scale) = AdaLN(t_emb) + adaln_lora[:2D] -> Linear(D -> p*p*pt*C), fp32."""

    cfg: VideoDiTConfig

    @nn.compact
    def __call__(self, x, t_emb, adaln_lora):
        cfg = self.cfg
        d = cfg.model_channels
        mod = AdaLNModulation(2, d, cfg.adaln_lora_dim, name="adaln_modulation")(t_emb) + adaln_lora[..., : 2 * d]
        shift, scale = jnp.split(mod, 2, axis=-1)
        x = _modulate(x, shift, scale, t_emb.shape[1])
        out = cfg.patch_temporal * cfg.patch_spatial**2 * cfg.latent_channels
        return Dense(out, axes=("embed", "patch"), name="linear")(x)


class TimestepEmbedder(nn.Module):
    """Cosmos ``t_embedder.1``: Linear(D -> D) -> SiLU -> Linear(D -> 3D), no biases, fp32."""

    features: int

    @nn.compact
    def __call__(self, sin: jax.Array) -> jax.Array:
        h = Dense(self.features, axes=("embed", "mlp"), name="linear_1")(sin)
        return Dense(3 * self.features, axes=("mlp", "adaln"), name="linear_2")(nn.silu(h))


class TimeConditioning(nn.Module):
    """Everything of a :class:`VideoDiT` pass that depends only on its ``timesteps``, from the same params.

    Apply it with the VideoDiT's params (the submodule names match): ``timesteps`` (B, T) ->
    ``{"t_emb": (B, T, D), "adaln_lora": (B, T, 3D), "block_mods": (n_blocks, B, T, 9D)}`` for the first
    ``n_blocks`` blocks (default all). Passing the result as ``VideoDiT(time_cond=...)`` gives the same
    numbers as computing it inside the pass; a policy whose timesteps are fixed computes it once.
    """

    cfg: VideoDiTConfig
    n_blocks: int | None = None

    @nn.compact
    def __call__(self, timesteps: jax.Array) -> dict:
        cfg = self.cfg
        d = cfg.model_channels
        n = cfg.num_blocks if self.n_blocks is None else self.n_blocks
        if not 1 <= n <= cfg.num_blocks:
            raise ValueError(f"TimeConditioning n_blocks must be in [1, {cfg.num_blocks}], got {n}")
        sin = timestep_sinusoid(timesteps.astype(jnp.float32), d)
        adaln_lora = TimestepEmbedder(d, name="t_embedder")(sin)
        t_emb = RMSNorm(LN_EPS, name="t_embedding_norm")(sin)
        stack = _block_stack(cfg, jnp.float32, "xla", "none", n, self.is_initializing(), precompute="modulation")
        mods = stack(jnp.zeros((), jnp.float32), t_emb, adaln_lora, None, None)
        return {"t_emb": t_emb, "adaln_lora": adaln_lora, "block_mods": mods}


class TextKV(nn.Module):
    """The cross-attention K/V of a text context in each of the first ``n_blocks`` blocks (from the
    VideoDiT's params): ``text`` (B, N, crossattn_dim) (the pass's ``text`` after the optional
    projection) -> (k, v), each (n_blocks, B, N, heads, head_dim) in ``dtype`` (k after its RMSNorm).
    Passing them as ``VideoDiT(text_kv=...)`` gives the same numbers as projecting inside the pass."""

    cfg: VideoDiTConfig
    dtype: Any
    n_blocks: int | None = None

    @nn.compact
    def __call__(self, text: jax.Array) -> tuple[jax.Array, jax.Array]:
        cfg = self.cfg
        n = cfg.num_blocks if self.n_blocks is None else self.n_blocks
        if not 1 <= n <= cfg.num_blocks:
            raise ValueError(f"TextKV n_blocks must be in [1, {cfg.num_blocks}], got {n}")
        stack = _block_stack(cfg, self.dtype, "xla", "none", n, self.is_initializing(), precompute="text_kv")
        return stack(jnp.zeros((), jnp.float32), None, None, text.astype(self.dtype), None)
