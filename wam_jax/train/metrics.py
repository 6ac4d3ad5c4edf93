"""Throughput metrics: analytic FLOP count of the architecture, MFU, samples/s and tokens/s.

FLOPs are counted from the architecture (2 FLOPs per multiply-add of every matmul and attention
product, what the MFU convention counts; elementwise work and rematerialised recompute are excluded) and
follow exactly the passes ``MotionWAM.loss`` runs:

  * frozen VAE encode of the F-frame window (forward only). Convolutions are awkward to count by hand,
    so :func:`vae_encode_flops` counts the encoder's jaxpr (:func:`jaxpr_matmul_flops`: every conv and
    dot, 2 x output elements x taps x input channels). XLA's cost analysis is not used: the compiled GPU
    module counts cuDNN convs as zero (7.9 GFLOP for the 2.3 TFLOP encoder, session 17);
  * stage >= 1: one full Video-DiT pass (all blocks + final layer) for the video FM loss, fwd + bwd;
  * stage >= 2: the hooked feature pass (``hook_block + 1`` blocks; ``future_flow_steps - 1`` extra full
    passes first), fwd + bwd unless ``detach_video_features`` (then fwd only); the Motion-DiT context
    (state encoder, K/V of every cross block) once per sample and the velocity network ``repeats`` times.

Training FLOPs = 3 x forward for everything that is differentiated (forward + 2 x backward), 1 x
forward for frozen parts. MFU = model FLOPs / (step time x peak FLOP/s x devices).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from wam_jax.configs import Config, ModelConfig
from wam_jax.models.remat import parse_remat

# Dense bf16 tensor-core peaks (FLOP/s) by device_kind substring, vendor datasheets (no sparsity).
PEAK_BF16 = (
    ("H200", 989.4e12),
    ("H100 PCIe", 756.0e12),
    ("H100", 989.4e12),  # SXM / HBM3
    ("A100", 312.0e12),
    ("L40S", 362.0e12),
)


def peak_flops(device_kind: str, dtype: str = "bfloat16") -> float | None:
    """Peak dense FLOP/s of one device for ``dtype`` compute, or None when unknown (e.g. CPU)."""
    if dtype != "bfloat16":
        return None
    for key, val in PEAK_BF16:
        if key.lower() in device_kind.lower():
            return val
    return None


def latent_grid(m: ModelConfig) -> tuple[int, int, int]:
    w = m.wam
    t = 1 + (w.num_frames - 1) // 4
    side = w.image_size // 8
    return t, side, side * w.num_views


def video_tokens(m: ModelConfig) -> int:
    t, h, w = latent_grid(m)
    p, pt = m.video.patch_spatial, m.video.patch_temporal
    return (t // pt) * (h // p) * (w // p)


def video_block_flops(m: ModelConfig) -> float:
    """Forward FLOPs of ONE Video-DiT block for one sample."""
    v = m.video
    L, N, D, Dc = video_tokens(m), m.text.max_tokens, v.model_channels, v.crossattn_dim
    T = latent_grid(m)[0] // v.patch_temporal
    mlp = int(v.mlp_ratio * D)
    self_attn = 2 * L * D * 3 * D + 2 * L * L * D * 2 + 2 * L * D * D
    cross_kv = 2 * N * Dc * D * 2
    cross = 2 * L * D * D + cross_kv + 2 * L * N * D * 2 + 2 * L * D * D
    ff = 2 * L * D * mlp * 2
    adaln = 3 * (2 * T * D * v.adaln_lora_dim + 2 * T * v.adaln_lora_dim * 3 * D)
    return float(self_attn + cross + ff + adaln)


def video_pass_flops(m: ModelConfig, n_blocks: int | None = None) -> float:
    """Forward FLOPs of one Video-DiT pass (``n_blocks`` blocks; None = all + final layer), one sample."""
    v = m.video
    L, D = video_tokens(m), v.model_channels
    T = latent_grid(m)[0] // v.patch_temporal
    pvec = (v.latent_channels + 2) * v.patch_temporal * v.patch_spatial ** 2
    embed = 2 * L * pvec * D
    temb = 2 * T * (D * D + D * 3 * D)
    final = 0.0
    if n_blocks is None:
        n_blocks = v.num_blocks
        final = 2 * L * D * v.patch_temporal * v.patch_spatial ** 2 * v.latent_channels \
            + 2 * T * (D * v.adaln_lora_dim + v.adaln_lora_dim * 2 * D)
    return float(embed + temb + n_blocks * video_block_flops(m) + final)


def text_projection_flops(m: ModelConfig) -> float:
    v = m.video
    if not v.use_crossattn_projection:
        return 0.0
    return float(2 * m.text.max_tokens * v.text_embed_dim * v.crossattn_dim)


def motion_context_flops(m: ModelConfig) -> float:
    """Motion-DiT flow-time-independent part per sample: state encoder + cross-block video K/V."""
    c = m.motion
    L, Dv, W = video_tokens(m), m.video.model_channels, c.width
    n_cross = (c.num_blocks + 1) // 2
    return float(2 * (c.state_dim * c.hidden_size + c.hidden_size * W) + n_cross * 2 * L * Dv * W * 2)


def motion_velocity_flops(m: ModelConfig) -> float:
    """One Motion-DiT velocity evaluation per sample (action encoder, 16 blocks, decoder)."""
    c = m.motion
    H, A, W, Hd = c.horizon, c.action_dim, c.width, c.hidden_size
    L = video_tokens(m)
    n = 1 + H
    mlp = int(c.mlp_ratio * W)
    enc = 2 * H * (A * W + 2 * W * W + W * W)
    temb = 2 * (256 * W + W * W)
    blocks = 0.0
    for i in range(c.num_blocks):
        if i % 2 == 0:  # cross-attention to the video tokens (K/V counted in the context)
            attn = 2 * n * W * W + 2 * n * L * W * 2 + 2 * n * W * W
        else:
            attn = 2 * n * W * 3 * W + 2 * n * n * W * 2 + 2 * n * W * W
        blocks += attn + 2 * n * W * mlp * 2 + 2 * W * 2 * W  # + per-block AdaLN (scale, shift)
    dec = 2 * H * (W * Hd + Hd * Hd + Hd * A) + 2 * W * 2 * W
    return float(enc + temb + blocks + dec)


def vae_encode_flops(m: ModelConfig) -> float:
    """Forward FLOPs of the VAE encoder for one F-frame window, counted from its jaxpr (backend-free)."""
    import jax
    import jax.numpy as jnp

    from wam_jax.models.vae import WanVAE

    w = m.wam
    vae = WanVAE(m.vae, jnp.dtype(m.compute_dtype))
    x = jax.ShapeDtypeStruct((1, w.num_frames, w.image_size, w.image_size * w.num_views, 3), jnp.float32)
    params = jax.eval_shape(lambda: vae.init(jax.random.PRNGKey(0), jnp.zeros(x.shape, x.dtype),
                                             method=WanVAE.encode))
    return jaxpr_matmul_flops(lambda p, a: vae.apply(p, a, method=WanVAE.encode), params, x)


def jaxpr_matmul_flops(fn, *args) -> float:
    """FLOPs of every ``dot_general`` and ``conv_general_dilated`` in ``fn``'s jaxpr (2 per multiply-add,
    padded taps included), recursing into nested jaxprs (jit, remat, custom rules; a scan counts its body
    ``length`` times, a cond its costliest branch, a while loop its body once: its trip count is not
    static). ``args`` may be ``jax.ShapeDtypeStruct``s: nothing
    is compiled or run."""
    import jax

    return _count_jaxpr(jax.make_jaxpr(fn)(*args).jaxpr)


def _count_jaxpr(jaxpr) -> float:
    import math

    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            (lhs_contract, _), _ = eqn.params["dimension_numbers"]
            k = math.prod(eqn.invars[0].aval.shape[d] for d in lhs_contract)
            total += 2.0 * math.prod(eqn.outvars[0].aval.shape) * k
        elif name == "conv_general_dilated":
            rhs = eqn.invars[1].aval.shape
            spec = eqn.params["dimension_numbers"].rhs_spec  # (out feature, in feature, spatial...)
            taps = math.prod(rhs[d] for d in spec[2:]) * rhs[spec[1]]
            total += 2.0 * math.prod(eqn.outvars[0].aval.shape) * taps
        if name == "cond":  # one branch runs: count the costliest
            total += max(_count_jaxpr(b.jaxpr) for b in eqn.params["branches"])
            continue
        repeat = eqn.params.get("length", 1) if name == "scan" else 1
        for sub in _sub_jaxprs(eqn):
            total += repeat * _count_jaxpr(sub)
    return total


def _sub_jaxprs(eqn):
    for value in eqn.params.values():
        for v in value if isinstance(value, tuple | list) else (value,):
            inner = getattr(v, "jaxpr", v)  # ClosedJaxpr -> Jaxpr
            if hasattr(inner, "eqns"):
                yield inner


@dataclasses.dataclass(frozen=True)
class StepFlops:
    """Per-sample training FLOPs, split by part (fwd+bwd already applied)."""

    vae: float
    text: float
    video_loss_pass: float
    feature_pass: float
    motion: float

    @property
    def total(self) -> float:
        return self.vae + self.text + self.video_loss_pass + self.feature_pass + self.motion

    def as_dict(self) -> dict[str, float]:
        return {**dataclasses.asdict(self), "total": self.total}


def train_flops_per_sample(cfg: Config, stage: int, *, vae_flops: float | None = None) -> StepFlops:
    """Model FLOPs of one training sample of ``stage`` (see module docstring)."""
    m = cfg.model
    vae = float(vae_flops) if vae_flops is not None else 0.0
    # the projection lives in the (trainable) Video DiT; projected once per step for all its passes
    text = text_projection_flops(m) * 3
    video = 3 * video_pass_flops(m)
    feat = motion = 0.0
    if stage >= 2:
        w = m.wam
        fwd = (w.future_flow_steps - 1) * video_pass_flops(m) + video_pass_flops(m, m.video.hook_block + 1)
        feat = fwd * (1 if w.detach_video_features else 3)
        reps = cfg.train.stage(stage).repeated_diffusion_steps
        motion = 3 * (motion_context_flops(m) + reps * motion_velocity_flops(m))
    return StepFlops(vae=vae, text=text, video_loss_pass=video, feature_pass=feat, motion=motion)


def tokens_per_sample(cfg: Config) -> int:
    """Video-DiT tokens one sample contributes (the unit of tokens/s)."""
    return video_tokens(cfg.model)


def throughput(step_time_s: float, global_batch: int, flops_per_sample: float, n_devices: int,
               peak: float | None, tokens_per_sample_: int) -> dict[str, Any]:
    sps = global_batch / step_time_s
    out = {"step_time_s": step_time_s, "samples_per_s": sps, "tokens_per_s": sps * tokens_per_sample_,
           "model_tflops_per_step": flops_per_sample * global_batch / 1e12,
           "achieved_tflops_per_device": flops_per_sample * global_batch / step_time_s / n_devices / 1e12}
    out["mfu"] = (flops_per_sample * global_batch / step_time_s / (n_devices * peak)) if peak else float("nan")
    return out


# ------------------------------------------------------------------------------- memory accounting
def sharded_bytes(tree) -> int:
    """Bytes one device holds of a tree of ``jax.ShapeDtypeStruct`` (or arrays) carrying shardings."""
    import jax
    import numpy as np

    total = 0
    for x in jax.tree.leaves(tree):
        shape = x.sharding.shard_shape(x.shape) if getattr(x, "sharding", None) is not None else x.shape
        total += int(np.prod(shape)) * np.dtype(x.dtype).itemsize
    return total


def activation_bytes_per_device(cfg: Config, stage: int, per_device_batch: int, remat: str) -> dict[str, float]:
    """Analytic activation memory of one device's micro-batch under ``remat`` (bytes).

    ``full``: each scanned block keeps only its fp32 input (B, L, D) for the backward; one block's internals
    are live while it is recomputed. ``dots``: also the bf16 matmul outputs of every block. ``none``: all
    block internals of every block. The frozen VAE keeps nothing for the backward (stop-gradient), but
    its largest conv activations set a forward peak (reported separately).
    """
    m = cfg.model
    v = m.video
    b, L, D, N = per_device_batch, video_tokens(m), v.model_channels, m.text.max_tokens
    cb = 2 if m.compute_dtype == "bfloat16" else 4
    mlp = int(v.mlp_ratio * D)
    n_blocks = v.num_blocks + (v.hook_block + 1 if stage >= 2 else 0)
    # one block's internals kept for its backward (normed inputs, q/k/v, attention probs, MLP hidden)
    heads = v.num_heads
    block_internal = b * (L * D * 4 * 6          # fp32 residual/norm/modulation temporaries
                          + L * 3 * D * cb + L * D * cb   # self-attn q, k, v, out
                          + heads * L * L * 4             # attention probabilities (xla attention)
                          + L * D * cb * 2 + heads * L * N * 4  # cross-attn q/out, probabilities
                          + L * mlp * cb * 2)             # MLP hidden pre/post GELU
    dots = b * (L * 3 * D + L * D * 3 + L * mlp + L * D) * cb  # matmul outputs saved under "dots"
    saved_inputs = n_blocks * b * L * D * 4
    base, extras = parse_remat(remat)
    if base == "full":
        blocks = saved_inputs + block_internal
    elif base == "dots":
        kept = dots
        if "norms" in extras:  # the three bf16 modulated norms fed to the matmuls
            kept += b * 3 * L * D * cb
        if "attn" in extras:  # the two attention outputs (bf16) and their softmax statistics (fp32)
            kept += b * (2 * L * D * cb + 2 * heads * L * 4)
        if "lnstats" in extras:  # the three LayerNorms' mean and variance (fp32)
            kept += b * 6 * L * 4
        blocks = saved_inputs + n_blocks * kept + block_internal
    else:
        blocks = n_blocks * (block_internal + b * L * D * 4)
    text = b * N * (v.text_embed_dim * cb + v.crossattn_dim * cb * 2) * (2 if stage >= 2 else 1)
    w = m.wam
    # largest VAE activation: full-resolution frames x base_dim channels, a few alive at once
    vae_peak = 3 * b * w.num_frames * w.image_size * w.image_size * w.num_views * m.vae.base_dim * cb
    motion = 0.0
    if stage >= 2:
        c = m.motion
        r = cfg.train.stage(stage).repeated_diffusion_steps
        n_cross = (c.num_blocks + 1) // 2
        motion = b * (n_cross * 2 * L * c.width * cb  # cross K/V once per sample
                      + r * c.num_blocks * (1 + c.horizon) * (c.width * 4 * 8 + c.num_heads * L * 4))
    return {"video_blocks": float(blocks), "text": float(text), "motion": float(motion), "vae_peak": float(vae_peak)}


_HLO_COLLECTIVE = None


def hlo_collectives(hlo_text: str) -> dict[str, dict[str, float]]:
    """Static count and result bytes of each collective kind in an (SPMD-partitioned) HLO module text.

    Ops inside a while loop (the scanned layers) appear once but run once per iteration.
    """
    import re

    global _HLO_COLLECTIVE
    if _HLO_COLLECTIVE is None:
        _HLO_COLLECTIVE = re.compile(
            r"=\s*(\([^=]*?\)|\S+)\s+(all-gather|all-reduce|reduce-scatter|all-to-all|collective-permute)"
            r"(?:-start)?\(")
    shape_re = re.compile(r"(bf16|f16|f32|f64|s32|u32|s8|u8|pred|s64|u64)\[([\d,]*)\]")
    size = {"bf16": 2, "f16": 2, "f32": 4, "f64": 8, "s32": 4, "u32": 4, "s8": 1, "u8": 1, "pred": 1,
            "s64": 8, "u64": 8}
    out: dict[str, dict[str, float]] = {}
    for line in hlo_text.splitlines():
        mt = _HLO_COLLECTIVE.search(line)
        if not mt:
            continue
        kind = mt.group(2)
        nbytes = 0
        for dt, dims in shape_re.findall(mt.group(1)):
            n = 1
            for d in dims.split(","):
                if d:
                    n *= int(d)
            nbytes += n * size[dt]
        e = out.setdefault(kind, {"count": 0, "bytes": 0.0, "largest": []})
        e["count"] += 1
        e["bytes"] += nbytes
        e["largest"].append((nbytes, mt.group(1)[:120]))
    for e in out.values():  # the five largest results of each kind, for reading a plan
        e["largest"] = sorted(e["largest"], key=lambda x: -x[0])[:5]
    return out
