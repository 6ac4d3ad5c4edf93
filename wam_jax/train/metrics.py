"""Throughput metrics: analytic FLOP count of the architecture, MFU, samples/s and tokens/s.

FLOPs are counted from the architecture (2 FLOPs per multiply-add of every matmul and attention
product, what the MFU convention counts; elementwise work and rematerialised recompute are excluded) and
follow exactly the passes ``MotionWAM.loss`` runs:

  * frozen VAE encode of the F-frame window (forward only). Convolutions are awkward to count by hand,
    so :func:`vae_encode_flops` asks XLA's HLO cost analysis of the encoder alone (no compile needed);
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
    """Forward FLOPs of the VAE encoder for one F-frame window (XLA HLO cost analysis, no compile)."""
    import jax
    import jax.numpy as jnp

    from wam_jax.models.vae import WanVAE

    w = m.wam
    vae = WanVAE(m.vae, jnp.dtype(m.compute_dtype))
    x = jax.ShapeDtypeStruct((1, w.num_frames, w.image_size, w.image_size * w.num_views, 3), jnp.float32)
    params = jax.eval_shape(lambda: vae.init(jax.random.PRNGKey(0), jnp.zeros(x.shape, x.dtype),
                                             method=WanVAE.encode))
    lowered = jax.jit(lambda p, a: vae.apply(p, a, method=WanVAE.encode)).lower(params, x)
    cost = lowered.cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0]
    return float(cost.get("flops", 0.0))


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
    text = text_projection_flops(m) * 3  # the projection lives in the (trainable) Video DiT
    video = 3 * video_pass_flops(m)
    feat = motion = 0.0
    if stage >= 2:
        w = m.wam
        fwd = (w.future_flow_steps - 1) * video_pass_flops(m) + video_pass_flops(m, m.video.hook_block + 1)
        # the feature pass re-projects the text (same tokens) inside the Video DiT
        fwd += text_projection_flops(m)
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
