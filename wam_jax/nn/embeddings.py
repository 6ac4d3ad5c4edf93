"""Timestep embeddings."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def timestep_sinusoid(t: jax.Array, dim: int, max_period: float = 10000.0) -> jax.Array:
    """Sinusoidal embedding ``[cos | sin]`` of ``t`` (any shape) -> t.shape + (dim,), fp32.

    Frequencies exp(-ln(max_period) * k / (dim/2)), k = 0..dim/2-1 (Cosmos / diffusers ``Timesteps`` with
    ``flip_sin_to_cos=True, downscale_freq_shift=0``).
    """
    if dim % 2:
        raise ValueError(f"timestep embedding dim must be even, got {dim}")
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    ang = t.astype(jnp.float32)[..., None] * freqs
    return jnp.concatenate([jnp.cos(ang), jnp.sin(ang)], axis=-1)
