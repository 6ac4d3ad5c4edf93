"""Scaled dot-product attention through ``jax.nn.dot_product_attention``.

``implementation``: "cudnn" (fused flash kernel, GPU, bf16/fp16 only), "xla" (portable), or "auto" =
cudnn when running on GPU with a half-precision compute dtype and a supported head_dim, else xla.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

ATTENTION_KINDS = ("auto", "xla", "cudnn")  # the config values resolve_attention_impl accepts


def resolve_attention_impl(kind: str, dtype: Any, head_dim: int) -> str:
    """Map a config value ("auto" | "xla" | "cudnn") to a concrete jax implementation name."""
    if kind not in ATTENTION_KINDS:
        raise ValueError(f"attention implementation must be one of {ATTENTION_KINDS}, got {kind!r}")
    half = jnp.dtype(dtype) in (jnp.dtype(jnp.bfloat16), jnp.dtype(jnp.float16))
    if kind == "cudnn":
        if not half:
            raise ValueError(f"attention='cudnn' needs a bf16/fp16 compute dtype, got {jnp.dtype(dtype).name}; "
                             "use attention='xla' or compute_dtype='bfloat16'")
        return "cudnn"
    if kind == "auto":
        on_gpu = jax.default_backend() in ("gpu", "cuda")
        return "cudnn" if (on_gpu and half and head_dim % 8 == 0 and head_dim <= 128) else "xla"
    return "xla"


def attention(q: jax.Array, k: jax.Array, v: jax.Array, implementation: str = "xla") -> jax.Array:
    """Full (unmasked, non-causal) attention. q (B, Lq, H, D), k/v (B, Lk, H, D) -> (B, Lq, H, D).

    Scale 1/sqrt(D). Inputs are used in their dtype (cast them to the compute dtype before calling).
    With "cudnn", odd sequence lengths go through ``attention_even_when_differentiated``: jax's cuDNN VJP
    rule takes every call for a biased one and refuses odd lengths when differentiated (the Motion DiT's
    1 + 16 tokens).
    """
    if implementation == "cudnn" and (q.shape[1] % 2 or k.shape[1] % 2):
        return attention_even_when_differentiated(q, k, v, implementation)
    return jax.nn.dot_product_attention(q, k, v, implementation=implementation)


@partial(jax.custom_vjp, nondiff_argnums=(3,))
def attention_even_when_differentiated(q: jax.Array, k: jax.Array, v: jax.Array, implementation: str) -> jax.Array:
    """Attention at the given lengths when not differentiated (serving: no pad, no mask); under
    differentiation the forward and backward run ``attention_padded_even`` (same values, same gradient)."""
    return jax.nn.dot_product_attention(q, k, v, implementation=implementation)


def _even_fwd(q, k, v, implementation):
    out, pullback = jax.vjp(partial(attention_padded_even, implementation=implementation), q, k, v)
    return out, pullback  # the pullback is a pytree of the padded call's residuals


def _even_bwd(implementation, pullback, cotangent):
    return pullback(cotangent)


attention_even_when_differentiated.defvjp(_even_fwd, _even_bwd)


def attention_padded_even(q: jax.Array, k: jax.Array, v: jax.Array, implementation: str) -> jax.Array:
    """``attention`` with Lq and Lk zero-padded up to even lengths; padded keys are masked through the
    per-example sequence lengths and padded query rows are dropped, so the result (and its gradient)
    equals the unpadded attention."""
    b, lq, lk = q.shape[0], q.shape[1], k.shape[1]

    def pad(x, n):
        return jnp.pad(x, ((0, 0), (0, n % 2), (0, 0), (0, 0)))

    o = jax.nn.dot_product_attention(
        pad(q, lq), pad(k, lk), pad(v, lk), implementation=implementation,
        query_seq_lengths=jnp.full((b,), lq, jnp.int32), key_value_seq_lengths=jnp.full((b,), lk, jnp.int32))
    return o[:, :lq]
