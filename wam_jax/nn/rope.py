"""3D rotary position embedding of Cosmos-Predict2.5 (``VideoRopePosition3DEmb``).

head_dim D splits into dim_h = dim_w = (D // 6) * 2 and dim_t = D - 2 * dim_h (44/42/42 for D = 128).
Each axis uses inverse frequencies 1 / theta^(2j / dim) with NTK-scaled theta = 10000 * r^(dim / (dim - 2))
(r = extrapolation ratio: 3 for h/w, 1 for t in the 2B). The per-token angle vector is laid out
``[t | h | w]`` (dim/2 entries) and repeated twice to D, applied with the non-interleaved "rotate-half"
pairing (channel i with i + D/2).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _inv_freq(dim: int, ratio: float) -> jax.Array:
    theta = 10000.0 * ratio ** (dim / (dim - 2))
    return 1.0 / theta ** (jnp.arange(0, dim, 2, dtype=jnp.float32)[: dim // 2] / dim)


def cosmos_rope_angles(t: int, h: int, w: int, head_dim: int,
                       ratios: tuple[float, float, float] = (1.0, 3.0, 3.0)) -> jax.Array:
    """Angles (t*h*w, head_dim) fp32 for a (t, h, w) token grid flattened in t, h, w order.

    ``ratios`` = (t, h, w) extrapolation ratios. Positions are integer indices (no fps modulation).
    """
    dim_h = head_dim // 6 * 2
    dim_t = head_dim - 2 * dim_h
    ft = jnp.arange(t, dtype=jnp.float32)[:, None] * _inv_freq(dim_t, ratios[0])  # (t, dim_t/2)
    fh = jnp.arange(h, dtype=jnp.float32)[:, None] * _inv_freq(dim_h, ratios[1])
    fw = jnp.arange(w, dtype=jnp.float32)[:, None] * _inv_freq(dim_h, ratios[2])
    grid = jnp.concatenate(
        [
            jnp.broadcast_to(ft[:, None, None, :], (t, h, w, ft.shape[-1])),
            jnp.broadcast_to(fh[None, :, None, :], (t, h, w, fh.shape[-1])),
            jnp.broadcast_to(fw[None, None, :, :], (t, h, w, fw.shape[-1])),
        ],
        axis=-1,
    ).reshape(t * h * w, head_dim // 2)
    return jnp.concatenate([grid, grid], axis=-1)


def apply_rope_rotate_half(x: jax.Array, angles: jax.Array) -> jax.Array:
    """x (..., L, heads, D) rotated by angles (L, D) in fp32: x*cos + rotate_half(x)*sin (fp32 out)."""
    x = x.astype(jnp.float32)
    half = x.shape[-1] // 2
    rot = jnp.concatenate([-x[..., half:], x[..., :half]], axis=-1)
    cos = jnp.cos(angles)[:, None, :]
    sin = jnp.sin(angles)[:, None, :]
    return x * cos + rot * sin
