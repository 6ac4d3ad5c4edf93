"""Shared layers: logical-axis parameter helpers, norms, RoPE, attention, embeddings."""

from wam_jax.nn.attention import attention, resolve_attention_impl
from wam_jax.nn.axes import Dense, dense_init, logical_param
from wam_jax.nn.embeddings import timestep_sinusoid
from wam_jax.nn.norms import LayerNormNoAffine, RMSNorm, layer_norm, rms_norm
from wam_jax.nn.rope import apply_rope_rotate_half, cosmos_rope_angles

__all__ = [
    "Dense", "LayerNormNoAffine", "RMSNorm", "apply_rope_rotate_half", "attention", "cosmos_rope_angles",
    "dense_init", "layer_norm", "logical_param", "resolve_attention_impl", "rms_norm", "timestep_sinusoid",
]
