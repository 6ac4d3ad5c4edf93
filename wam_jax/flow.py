"""Flow matching: time sampling, interpolation, targets, masked loss, batch repeats, Euler sampling.

Convention (DESIGN.md, DiT4DiT/pi0): flow time ``t = 1`` is pure noise and ``t = 0`` is data,

    x_t = (1 - t) * x0 + t * eps,        target velocity v = eps - x0,

so integrating ``dx/dt = v`` from ``t = 1`` down to ``t = 0`` maps noise to data. The motion head
samples its training time as ``t = min(u / s, 1)`` with ``u ~ Beta(1.5, 1)`` and ``s = 0.999`` (the
high-noise end is oversampled, density ~ u^0.5) and embeds the integer bucket ``floor(1000 t)``.
Inference takes ``N`` Euler steps at ``t = 1, 1 - 1/N, ..., 1/N`` with ``x <- x - v / N``.

Everything here is a pure function on arrays (jit/vmap friendly); nothing owns parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array


# ------------------------------------------------------------------------------------ time sampling
def sample_motion_time(rng: Array, shape: tuple[int, ...], alpha: float = 1.5, beta: float = 1.0,
                       s: float = 0.999) -> Array:
    """Motion-head training time ``t = min(Beta(alpha, beta) / s, 1)``, f32 of ``shape``, in [0, 1].

    DiT4DiT's formula can exceed 1 by up to 1/s - 1; clipping keeps ``t`` a valid interpolation weight
    and the bucket <= 1000.
    """
    u = jax.random.beta(rng, alpha, beta, shape, dtype=jnp.float32)
    return jnp.minimum(u / s, 1.0)


def sample_uniform_time(rng: Array, shape: tuple[int, ...]) -> Array:
    """Video-loss training time ``t ~ U(0, 1)`` (the setting every DiT4DiT launch script uses)."""
    return jax.random.uniform(rng, shape, dtype=jnp.float32)


def time_bucket(t: Array, num_buckets: int = 1000) -> Array:
    """Integer bucket ``floor(num_buckets * t)`` clipped to ``[0, num_buckets]`` (int32, same shape).

    Both the motion head's timestep encoder and its action-encoder sinusoid see this integer.
    """
    return jnp.clip(jnp.floor(t.astype(jnp.float32) * num_buckets), 0, num_buckets).astype(jnp.int32)


def inference_times(num_steps: int) -> list[float]:
    """The Euler grid ``[1, 1 - 1/N, ..., 1/N]`` (python floats: the loop is unrolled at trace time)."""
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    return [1.0 - i / num_steps for i in range(num_steps)]


# ------------------------------------------------------------------------------- interpolation/loss
def _bcast(t: Array, like: Array) -> Array:
    """Right-pad ``t`` with singleton axes so it broadcasts against ``like``."""
    t = jnp.asarray(t, jnp.float32)
    return t.reshape(t.shape + (1,) * (like.ndim - t.ndim))


def interpolate(x0: Array, noise: Array, t: Array) -> Array:
    """``x_t = (1 - t) x0 + t eps``; ``t`` has a prefix of ``x0``'s shape (e.g. (B,) or (B, T))."""
    tb = _bcast(t, x0)
    return ((1.0 - tb) * x0.astype(jnp.float32) + tb * noise.astype(jnp.float32)).astype(x0.dtype)


def velocity_target(x0: Array, noise: Array) -> Array:
    """Flow-matching target ``v = eps - x0`` (f32)."""
    return noise.astype(jnp.float32) - x0.astype(jnp.float32)


def masked_mse(pred: Array, target: Array, mask: Array | None = None) -> Array:
    """Global masked mean ``sum(((pred - target)^2) * mask) / sum(mask)`` (f32 scalar).

    One mean over every valid element of the whole (repeated) batch, not a per-sample mean; padded
    dims (mask False) contribute neither to the value nor to the gradient. An all-False mask gives 0.
    """
    err = jnp.square(pred.astype(jnp.float32) - target.astype(jnp.float32))
    if mask is None:
        return jnp.mean(err)
    m = jnp.broadcast_to(mask, err.shape).astype(jnp.float32)
    return jnp.sum(err * m) / jnp.maximum(jnp.sum(m), 1.0)


def repeat_batch(tree: Any, repeats: int) -> Any:
    """Repeat every array leaf ``repeats`` times along axis 0, copies adjacent (order [b0, b0, .., b1, b1, ..]).

    DiT4DiT's "repeated diffusion steps": the motion head sees each sample ``repeats`` times with
    fresh noise and time per copy, while the video features are computed once. Copies are adjacent (not
    tiled [b0..bB-1, b0..bB-1, ..]) so that a batch sharded over devices stays sharded: each device
    repeats its own samples. A tiled batch cannot be block-sharded, and the SPMD partitioner then
    replicates the whole repeated batch (seen in the 16 x 8 stage-2 plan: all-reduces of
    (8 x 1024, 17, 3072) activations).
    """
    if repeats < 1:
        raise ValueError(f"repeated_diffusion_steps must be >= 1, got {repeats}")
    if repeats == 1:
        return tree
    return jax.tree.map(lambda x: jnp.repeat(x, repeats, axis=0), tree)


# -------------------------------------------------------------------------------------- sampling
def euler_sample(velocity_fn: Callable[..., Array], x_init: Array, num_steps: int, *,
                 with_step: bool = False) -> Array:
    """Integrate ``dx/dt = v`` from ``t = 1`` (``x_init`` = noise) to ``t = 0`` with ``num_steps`` steps.

    Args:
      velocity_fn: ``(x, t) -> v`` with ``x`` shaped like ``x_init`` and ``t`` a (B,) f32 array.
      x_init: (B, ...) starting noise.
      num_steps: N; step i evaluates at ``t = 1 - i/N`` and updates ``x <- x - v / N``.
      with_step: call ``velocity_fn(x, t, i)`` with the step index i (for per-step precomputed inputs).

    Returns ``x`` at ``t = 0`` in ``x_init``'s dtype. The loop is unrolled (N is small and static),
    which lets XLA fuse across steps and lets Flax modules be called inside ``velocity_fn``.
    """
    x = x_init.astype(jnp.float32)
    dt = 1.0 / num_steps
    for i, t in enumerate(inference_times(num_steps)):
        tb = jnp.full((x.shape[0],), t, jnp.float32)
        v = velocity_fn(x.astype(x_init.dtype), tb, *((i,) if with_step else ()))
        x = x - dt * v.astype(jnp.float32)
    return x.astype(x_init.dtype)
