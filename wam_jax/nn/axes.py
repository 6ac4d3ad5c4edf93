"""Parameters with logical axis names.

Every parameter is created through :func:`logical_param` / :class:`Dense`, which wrap the initializer in
``nn.with_logical_partitioning`` so the train-time rule table (``wam_jax/train/sharding.py``) can map the
logical names (``embed``, ``heads``, ``mlp``, ...) onto mesh axes. Params are stored in ``param_dtype``
(fp32); :class:`Dense` casts kernel and input to the compute ``dtype`` for the matmul.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

Axes = Sequence[str | None]


def dense_init(scale: float = 1.0):
    """Lecun-normal-like default for Dense kernels (fan-in scaled), as torch/flax defaults are."""
    return nn.initializers.variance_scaling(scale, "fan_in", "truncated_normal")


def logical_param(module: nn.Module, name: str, init, shape: Sequence[int], axes: Axes,
                  dtype: Any = jnp.float32) -> jax.Array:
    """``module.param(name, ...)`` with logical axis names attached (len(axes) == len(shape))."""
    if len(axes) != len(shape):
        raise ValueError(f"param {name!r}: {len(axes)} axis names {tuple(axes)} for shape {tuple(shape)}")
    return module.param(name, nn.with_logical_partitioning(init, tuple(axes)), tuple(shape), dtype)


class Dense(nn.Module):
    """y = x @ kernel (+ bias). kernel (in, out) with logical ``axes`` = (in_axis, out_axis).

    ``dtype`` is the compute dtype (inputs and kernel are cast to it; fp32 matmuls stay fp32).
    """

    features: int
    axes: tuple[str | None, str | None]
    use_bias: bool = False
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    kernel_init: Any = None
    bias_init: Any = nn.initializers.zeros

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kinit = self.kernel_init or dense_init()
        kernel = logical_param(self, "kernel", kinit, (x.shape[-1], self.features), self.axes, self.param_dtype)
        y = jnp.dot(x.astype(self.dtype), kernel.astype(self.dtype), preferred_element_type=self.dtype)
        if self.use_bias:
            bias = logical_param(self, "bias", self.bias_init, (self.features,), (self.axes[1],), self.param_dtype)
            y = y + bias.astype(self.dtype)
        return y


class DenseKernel(nn.Module):
    """The kernel of a :class:`Dense` with the same name, shape (in, out), initializer and logical ``axes``,
    declared but not applied: for callers that concatenate several Denses' kernels into one matmul while
    the params keep the separate layout (``VideoDiTConfig.fused_projections``). -> the fp32 kernel."""

    shape: tuple[int, int]
    axes: tuple[str | None, str | None]
    param_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self) -> jax.Array:
        return logical_param(self, "kernel", dense_init(), self.shape, self.axes, self.param_dtype)
