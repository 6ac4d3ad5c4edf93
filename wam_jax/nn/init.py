"""Fast host-side random parameter init for tests and smoke runs.

On CPU, ``jit(model.init)`` compiles one threefry RNG program per parameter, which costs tens of seconds
for a conv-heavy model even at toy width. :func:`numpy_init` draws the same kind of values with numpy
from the abstract shapes (``jax.eval_shape(model.init, ...)``), keeping the logical-axis boxes.
Real training inits use ``model.init`` on device as usual.
"""

from __future__ import annotations

import math
from typing import Any

import flax.linen as nn
import jax
import numpy as np


def numpy_init(abstract_variables: Any, seed: int = 0, scale: float = 1.0) -> Any:
    """Fill an abstract variables tree (ShapeDtypeStructs, possibly ``nn.Partitioned``-boxed).

    Leaves named ``kernel`` get N(0, scale^2 / fan_in) with fan_in = prod(shape[-2::-1] minus stacked
    ``layers`` axis); ``scale``/``gamma`` (norm weights) get 1 + N(0, 0.1^2) and ``bias`` N(0, 0.02^2)
    so that every parameter influences the output. Returns numpy float32 arrays in the same boxes.
    """
    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        box = leaf if isinstance(leaf, nn.Partitioned) else None
        val = box.value if box is not None else leaf
        shape = tuple(val.shape)
        name = str(getattr(path[-1], "key", path[-1])) if path else ""
        if box is not None and name == "value" and len(path) > 1:
            name = str(getattr(path[-2], "key", path[-2]))
        names = box.names if box is not None else (None,) * len(shape)
        if name == "kernel":
            fan_dims = [s for s, n in zip(shape[:-1], names[:-1], strict=True) if n != "layers"]
            fan_in = max(1, math.prod(fan_dims))
            arr = rng.normal(0.0, scale / math.sqrt(fan_in), shape)
        elif name in ("scale", "gamma"):
            arr = 1.0 + 0.1 * rng.normal(size=shape)
        else:
            arr = 0.02 * rng.normal(size=shape)
        arr = arr.astype(np.float32)
        return box.replace_boxed(arr) if box is not None else arr

    return jax.tree_util.tree_map_with_path(fill, abstract_variables,
                                            is_leaf=lambda x: isinstance(x, nn.Partitioned))
