"""Frozen dataclass configs and named presets.

Every entry point takes ``--config NAME`` (a preset from :data:`PRESETS`) plus field overrides
(``--model.motion.num-blocks 4``), prints the resolved config and runs. Configs are plain frozen
dataclasses so they hash, compare, and round-trip through JSON (:func:`to_dict` / :func:`from_dict`),
which is how every checkpoint stores the config it was trained with.

Presets:
  * ``tiny``      runs the whole pipeline on 2 CPU cores in minutes (64x64 images).
  * ``small``     a one-GPU preset that trains for longer on the simulated data.
  * ``cosmos2b``  the paper's full size: Cosmos-Predict2.5-2B video DiT (28 x 2048), Wan2.1 VAE,
                  DiT-B motion head, and the paper's Table of model and training configurations.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field, replace
from typing import Any, Literal

# Wan2.1 VAE latent normalisation constants (per channel; applied to the encoder mean).
WAN21_LATENTS_MEAN = (
    -0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508,
    0.4134, -0.0715, 0.5517, -0.3632, -0.1922, -0.9497, 0.2503, -0.2921,
)  # fmt: skip
WAN21_LATENTS_STD = (
    2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743,
    3.2687, 2.1526, 2.8652, 1.5579, 1.6382, 1.1253, 2.8251, 1.9160,
)  # fmt: skip


# --------------------------------------------------------------------------------------------- model
@dataclass(frozen=True)
class VideoDiTConfig:
    """Cosmos-Predict2.5 DiT (MinimalV1LVGDiT). Defaults are the released 2B network."""

    num_blocks: int = 28
    model_channels: int = 2048
    num_heads: int = 16
    mlp_ratio: float = 4.0
    latent_channels: int = 16  # VAE z_dim; input adds condition-mask + padding-mask channels
    patch_spatial: int = 2
    patch_temporal: int = 1
    adaln_lora_dim: int = 256
    text_embed_dim: int = 100352  # raw per-token text embedding width (28 x 3584 Reason1 layers)
    crossattn_dim: int = 1024  # K/V width after the text projection
    use_crossattn_projection: bool = True
    rope_h_extrapolation: float = 3.0
    rope_w_extrapolation: float = 3.0
    rope_t_extrapolation: float = 1.0
    max_latent_frames: int = 128
    max_patches_hw: int = 120  # 240 latent pixels / patch 2
    timestep_scale: float = 0.001  # checkpoint multiplies its 0..1000 input by this
    hook_block: int = 17  # 0-based block whose output the motion head reads
    attention: Literal["xla", "cudnn", "auto"] = "auto"  # auto = cudnn on GPU, xla elsewhere
    qk_norm_eps: float = 1e-6  # official Cosmos QK-RMSNorm eps (diffusers' port uses 1e-5)
    # blocks unrolled per iteration of the block scan: 1 = one rolled loop (training: small program);
    # >= the blocks run = straight-line program (inference: no per-block loop overhead). Same numbers.
    scan_unroll: int = 1
    # dtype of the residual stream between and inside the blocks: "float32", or "compute" = the compute
    # dtype (bf16 on GPU; as the official bf16 network, whose norms and modulation still run in fp32).
    # "compute" halves the stream's memory traffic (the carry, the scan's saved inputs, the fp32 adds).
    residual_dtype: Literal["float32", "compute"] = "float32"
    # one matmul for the self-attention's q/k/v and one for the cross-attention's k/v, on the kernels
    # concatenated at compute time (the checkpoint keeps q_proj/k_proj/v_proj): the backward then sums
    # the three input gradients inside one GEMM and the weight gradients come
    # from one GEMM each. Same numbers up to the GEMMs' summation order. Meant for data / FSDP meshes: with
    # mesh.tensor > 1 the kernels' "heads" axis is split across devices and XLA reshards the concatenation
    # (correct, but extra communication). Measured slower (H200, batch 56, session 23: 1745.3 against
    # 1733.7 ms per step, two machines; the trace agrees): the backward concatenates the three
    # activation-sized gradients for the one GEMM (43 ms per step), and the GEMM time does not drop. Off.
    fused_projections: bool = False


@dataclass(frozen=True)
class VAEConfig:
    """Wan2.1 causal 3D VAE."""

    base_dim: int = 96
    z_dim: int = 16
    dim_mult: tuple[int, ...] = (1, 2, 4, 4)
    num_res_blocks: int = 2
    temporal_downsample: tuple[bool, ...] = (False, True, True)
    latents_mean: tuple[float, ...] = WAN21_LATENTS_MEAN
    latents_std: tuple[float, ...] = WAN21_LATENTS_STD
    # How convs run: "lax" (lax.conv_general_dilated: cuDNN on GPU) or "gemm" (the taps gathered along
    # channels, im2col, then one matmul: on GPU a GEMM that XLA captures into its CUDA graphs, where cuDNN
    # convs are launched one by one from the host). "gemm" holds kh x kw x kt copies of each conv input:
    # meant for the policy's one-frame encode, not for training's 9-frame batches. Same numbers either way.
    conv_impl: str = "lax"


@dataclass(frozen=True)
class TextConfig:
    """Text conditioning.

    ``cosmos_cache``: per-prompt (max_tokens, VideoDiTConfig.text_embed_dim) embeddings computed offline
    by ``python -m experiments.embed_prompts`` and cached in safetensors. ``builtin``: a small byte-level
    transformer trained with the model, for the tiny preset (no 7B text tower needed).
    """

    kind: Literal["cosmos_cache", "builtin"] = "cosmos_cache"
    max_tokens: int = 512
    cache_path: str = ""  # safetensors file of prompt embeddings (cosmos_cache)
    builtin_width: int = 64
    builtin_layers: int = 2
    builtin_heads: int = 4


@dataclass(frozen=True)
class MotionDiTConfig:
    """DiT-B motion head (DiT4DiT / GR00T FlowmatchingActionHead shape)."""

    num_blocks: int = 16
    width: int = 768
    num_heads: int = 12
    mlp_ratio: float = 4.0
    hidden_size: int = 2560  # state/action encoder and decoder hidden width
    state_dim: int = 64
    action_dim: int = 66
    horizon: int = 16
    max_seq_len: int = 1024  # learned position table rows
    num_embodiments: int = 32
    dropout: float = 0.2
    final_dropout: bool = True
    num_timestep_buckets: int = 1000
    num_inference_steps: int = 4
    noise_beta_alpha: float = 1.5
    noise_beta_beta: float = 1.0
    noise_s: float = 0.999
    # SDPA kernel of the head's 16 attentions (wam_jax.nn.attention): auto = the fused cuDNN kernel on GPU
    # with a bf16 compute dtype (one kernel instead of XLA's score GEMM / softmax / value GEMM), else xla
    attention: Literal["xla", "cudnn", "auto"] = "auto"


@dataclass(frozen=True)
class WAMConfig:
    """How the Video DiT and the Motion DiT are composed."""

    image_size: int = 224  # square per view, uint8 in, [-1, 1] into the VAE
    num_views: int = 1
    num_frames: int = 9  # pixel frames per training window (1 + 4k for the causal VAE)
    frame_stride: int = 2
    num_cond_latent_frames: int = 1
    cond_frame_time: float = 1e-4  # net time of conditioning latent frames
    feature_sigma: float = 200.0 / 201.0  # net time of the pure-noise future latents in the feature pass
    future_flow_steps: int = 1  # >1: denoise the future latents this many Euler steps first
    detach_video_features: bool = False  # True = DiT4DiT stop-gradient on the hooked features
    motion_loss_weight: float = 1.0
    video_loss_weight: float = 1.0


@dataclass(frozen=True)
class ModelConfig:
    video: VideoDiTConfig = field(default_factory=VideoDiTConfig)
    vae: VAEConfig = field(default_factory=VAEConfig)
    text: TextConfig = field(default_factory=TextConfig)
    motion: MotionDiTConfig = field(default_factory=MotionDiTConfig)
    wam: WAMConfig = field(default_factory=WAMConfig)
    compute_dtype: Literal["bfloat16", "float32"] = "bfloat16"
    param_dtype: Literal["float32"] = "float32"


# ---------------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class DataConfig:
    """Where samples come from and how they are shaped."""

    dataset: str = "data/default/stage3"  # LeRobot dataset root (or a mixture preset's default)
    stage1_dataset: str = "data/default/stage1"
    stage2_dataset: str = "data/default/stage2"
    mixture: str = ""  # named mixture preset (e.g. "paper_stage1"); empty = the single dataset above
    embodiment: str = "g1_sim"  # embodiment spec name used for state/action layout
    frame_stride_seconds: float = 0.0  # >0 overrides WAMConfig.frame_stride per source fps
    normalization: Literal["min_max", "q01_q99"] = "min_max"
    per_device_batch: int = 2
    num_workers: int = 0  # grain worker processes (0 = in-process)
    shuffle_seed: int = 0
    prompt_dropout: float = 0.0
    # DATA additions: camera override, mixture source binding ("NAME=PATH"), stats file, short episodes.
    video_key: str = ""  # empty = the embodiment spec's video_key, or the dataset's only camera
    mixture_root: str = ""  # folder holding one sub-folder per mixture source (named by the source slug)
    mixture_sources: tuple[str, ...] = ()  # "SOURCE=PATH" bindings; override mixture_root per source
    norm_stats_path: str = ""  # stats JSON to use instead of computing from the data (e.g. a base checkpoint's)
    skip_short_episodes: bool = False  # drop (and report) episodes shorter than the window instead of erroring
    num_threads: int = 4  # grain read threads per process


# --------------------------------------------------------------------------------------------- train
@dataclass(frozen=True)
class StageConfig:
    """Per-stage schedule (paper Table of model and training configurations)."""

    steps: int = 20
    warmup_steps: int = 2
    repeated_diffusion_steps: int = 1
    num_devices: int = 1  # the paper's GPU count for this stage (for plans and docs)


@dataclass(frozen=True)
class TrainConfig:
    video_lr: float = 1e-5
    motion_lr: float = 1e-4
    min_lr: float = 5e-7
    b1: float = 0.9
    b2: float = 0.95
    eps: float = 1e-8
    weight_decay: float = 1e-8
    grad_clip: float = 1.0
    grad_accum: int = 1
    ema_decay: float = 0.0  # 0 = no EMA
    # Video-DiT block remat spec: "none", "full", "dots" or "dots+EXTRA[+EXTRA]" (wam_jax.models.remat).
    # Default "dots+attn+lnstats": the fastest measured (45.5 % MFU, stage 2, batch 56 on an H200,
    # BENCHMARKS.md session 24), ~1.4-1.55 GiB of activations per sample on one device; "full" keeps only
    # each block's input (least memory, one more forward of every block in the backward).
    remat: str = "dots+attn+lnstats"
    seed: int = 0
    log_every: int = 1
    ckpt_every: int = 10
    keep_checkpoints: int = 2
    workdir: str = "runs/tiny"
    init_from: str = ""  # checkpoint dir (previous stage) or converted Cosmos weights
    stage1: StageConfig = field(default_factory=StageConfig)
    stage2: StageConfig = field(default_factory=lambda: StageConfig(repeated_diffusion_steps=8))
    stage3: StageConfig = field(default_factory=lambda: StageConfig(repeated_diffusion_steps=4))

    def stage(self, n: int) -> StageConfig:
        if n not in (1, 2, 3):
            raise ValueError(f"stage must be 1, 2 or 3, got {n}")
        return getattr(self, f"stage{n}")


@dataclass(frozen=True)
class MeshConfig:
    """Device mesh. -1 on one axis means 'all remaining devices'."""

    data: int = 1
    fsdp: int = -1
    tensor: int = 1
    min_shard_bytes: int = 1 << 20  # params smaller than this stay replicated (train/sharding.py)


# ---------------------------------------------------------------------------------------------- eval
@dataclass(frozen=True)
class EvalConfig:
    tasks: tuple[str, ...] = ()  # empty = every registered task
    n_envs: int = 4
    n_steps: int = 200  # control steps (50 Hz); 0 = each task's own episode length
    exec_steps: int = 8  # control steps executed per policy query (of the H-step chunk)
    latency_steps: int = 0  # control steps the robot keeps executing the old chunk while inferring
    policy_micro_batch: int = 64
    render_size: int = 64
    root_assist: float = 0.0  # virtual pelvis wrench strength, 0 = fully physical
    seed: int = 0
    num_videos: int = 1
    out_dir: str = "runs/eval"


@dataclass(frozen=True)
class Config:
    name: str = "custom"
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


# ------------------------------------------------------------------------------------------- presets
def cosmos2b() -> Config:
    """The paper's full size (Cosmos-Predict2.5-2B + Wan2.1 VAE + DiT-B), paper hyper-parameters."""
    return Config(
        name="cosmos2b",
        model=ModelConfig(),
        data=DataConfig(per_device_batch=8, num_workers=8),
        train=TrainConfig(
            workdir="runs/cosmos2b",
            ckpt_every=1000,
            keep_checkpoints=3,
            log_every=10,
            stage1=StageConfig(steps=100_000, warmup_steps=5_000, repeated_diffusion_steps=1, num_devices=128),
            stage2=StageConfig(steps=50_000, warmup_steps=2_500, repeated_diffusion_steps=8, num_devices=32),
            stage3=StageConfig(steps=15_000, warmup_steps=750, repeated_diffusion_steps=4, num_devices=8),
        ),
        eval=EvalConfig(n_envs=1024, n_steps=1500, render_size=224, policy_micro_batch=32),
    )


def tiny() -> Config:
    """Same architecture family at toy width: the whole pipeline runs on 2 CPU cores in minutes."""
    return Config(
        name="tiny",
        model=ModelConfig(
            video=VideoDiTConfig(
                num_blocks=4, model_channels=64, num_heads=4, adaln_lora_dim=16,
                text_embed_dim=64, crossattn_dim=32, hook_block=2,
                max_latent_frames=16, max_patches_hw=32,
            ),
            vae=VAEConfig(base_dim=8, dim_mult=(1, 2, 2, 2), num_res_blocks=1),
            text=TextConfig(kind="builtin", max_tokens=16, builtin_width=64, builtin_layers=1, builtin_heads=4),
            motion=MotionDiTConfig(
                num_blocks=2, width=64, num_heads=4, hidden_size=128, max_seq_len=64,
                num_embodiments=4, dropout=0.0,
            ),
            wam=WAMConfig(image_size=64),
            compute_dtype="float32",
        ),
        data=DataConfig(per_device_batch=2),
        train=TrainConfig(
            video_lr=1e-3, motion_lr=1e-3, workdir="runs/tiny", ckpt_every=10, remat="none",
            stage1=StageConfig(steps=20, warmup_steps=2),
            stage2=StageConfig(steps=20, warmup_steps=2, repeated_diffusion_steps=2),
            stage3=StageConfig(steps=30, warmup_steps=2, repeated_diffusion_steps=2),
        ),
        eval=EvalConfig(n_envs=8, n_steps=0, render_size=64, policy_micro_batch=8, root_assist=1.0),
    )


def small() -> Config:
    """A one-GPU preset for longer training on the simulated data (128x128 images)."""
    base = tiny()
    return replace(
        base,
        name="small",
        model=replace(
            base.model,
            video=VideoDiTConfig(
                num_blocks=8, model_channels=384, num_heads=6, adaln_lora_dim=64,
                text_embed_dim=256, crossattn_dim=256, hook_block=5,
                max_latent_frames=32, max_patches_hw=64,
            ),
            vae=VAEConfig(base_dim=32, dim_mult=(1, 2, 4, 4), num_res_blocks=1),
            text=TextConfig(kind="builtin", max_tokens=32, builtin_width=256, builtin_layers=2, builtin_heads=4),
            motion=MotionDiTConfig(
                num_blocks=8, width=384, num_heads=6, hidden_size=768, max_seq_len=128,
                num_embodiments=8, dropout=0.1,
            ),
            wam=WAMConfig(image_size=128),
            compute_dtype="bfloat16",
        ),
        data=DataConfig(per_device_batch=16, num_workers=4),
        train=replace(
            base.train,
            video_lr=3e-4, motion_lr=3e-4, workdir="runs/small", ckpt_every=1000, remat="none",
            stage1=StageConfig(steps=5_000, warmup_steps=200),
            stage2=StageConfig(steps=5_000, warmup_steps=200, repeated_diffusion_steps=8),
            stage3=StageConfig(steps=5_000, warmup_steps=200, repeated_diffusion_steps=4),
        ),
        eval=EvalConfig(n_envs=256, n_steps=1000, render_size=128, policy_micro_batch=64),
    )


PRESETS: dict[str, Any] = {"tiny": tiny, "small": small, "cosmos2b": cosmos2b}


def get_config(name: str) -> Config:
    """Return the named preset; unknown names raise with the list of valid ones."""
    if name not in PRESETS:
        raise ValueError(f"unknown config preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]()


def register_preset(name: str, factory) -> None:
    """Add a preset (used by ablations and tests). Re-registering a name is an error."""
    if name in PRESETS:
        raise ValueError(f"config preset {name!r} already exists")
    PRESETS[name] = factory


# ----------------------------------------------------------------------------------- serialisation
def to_dict(cfg: Any) -> dict:
    """Dataclass -> JSON-able dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def to_json(cfg: Any) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_dict(cls: type, data: dict, _path: str = "") -> Any:
    """Inverse of :func:`to_dict`. Unknown keys raise (a config from a newer version must not be
    silently truncated); missing keys take the dataclass default."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"config {cls.__name__}{' at ' + _path if _path else ''} has unknown keys {unknown}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        kwargs[f.name] = _coerce(hints[f.name], data[f.name], f"{_path}.{f.name}".lstrip("."))
    return cls(**kwargs)


def _coerce(tp: Any, value: Any, path: str) -> Any:
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path)
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        elem = args[0] if args else Any
        return tuple(_coerce(elem, v, path) for v in value)
    if origin in (typing.Union, types.UnionType):
        return value
    return value


def config_from_json(text: str) -> Config:
    return from_dict(Config, json.loads(text))
