"""Fewer argument arrays per policy call: same-shape param leaves stacked into one array each.

A jitted call costs the host time for every argument array: flattening the pytree, checking each array's
device and sharding, and PJRT's per-buffer bookkeeping before the program is launched. The full-size
serving params are ~470 arrays (the VAE encoder's convs and norms, the Motion DiT's 16 unstacked blocks,
biases), and the device waits for all of that before its first kernel. :class:`ParamGroups` stacks the
leaves of equal (shape, dtype) into one array per group, once, and the program takes its leaves back out
with static indices (exact: no arithmetic). Leaves the program never reads are dropped from the call
(zeros of their shape are traced in their place, and XLA removes them).

    groups = ParamGroups.of(params, used=used_leaves(fn, params, *other_args))
    arrays = groups.pack(params)                              # tuple of device arrays, built once
    fn_grouped = jax.jit(lambda a, *x: fn(groups.unpack(a), *x))
    fn_grouped(arrays, *other_args)                           # == fn(params, *other_args)

Leaves larger than ``max_leaf_bytes`` (the Video DiT's stacked blocks, the prompt table, text K/V) stay
arrays of their own: stacking them would only copy gigabytes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import Var

# slot kinds of a leaf
GROUP, SINGLE, UNUSED = "group", "single", "unused"


@dataclasses.dataclass(frozen=True)
class ParamGroups:
    """Static map from a params pytree to a tuple of arrays (hashable: keys compiled-program caches).

    ``slots[i]`` for leaf i (tree-flatten order): ``(GROUP, array index, row)``, ``(SINGLE, array index,
    -1)`` or ``(UNUSED, -1, -1)``. ``shapes[i]`` / ``dtypes[i]``: the leaf's shape and dtype name.
    ``members[k]``: the leaf indices held by array k (one for a single, in row order for a group).
    """

    treedef: Any
    slots: tuple[tuple[str, int, int], ...]
    shapes: tuple[tuple[int, ...], ...]
    dtypes: tuple[str, ...]
    members: tuple[tuple[int, ...], ...]

    @classmethod
    def of(cls, tree, used: Sequence[bool] | None = None, max_leaf_bytes: int = 16 << 20) -> ParamGroups:
        """Group ``tree``'s leaves (arrays or ShapeDtypeStructs). ``used``: per leaf whether the program
        reads it (:func:`used_leaves`; default all); leaves of at most ``max_leaf_bytes`` with the same
        (shape, dtype) as another share one stacked array."""
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        if used is None:
            used = [True] * len(leaves)
        if len(used) != len(leaves):
            raise ValueError(f"used has {len(used)} entries for {len(leaves)} leaves")
        shapes = tuple(tuple(int(d) for d in np.shape(x)) for x in leaves)
        dtypes = tuple(jnp.dtype(x.dtype).name for x in leaves)
        by_key: dict[tuple, list[int]] = {}
        for i, (shape, dt) in enumerate(zip(shapes, dtypes, strict=True)):
            if not used[i]:
                continue
            small = int(np.prod(shape, dtype=np.int64)) * jnp.dtype(dt).itemsize <= max_leaf_bytes
            # a large leaf keys on its own index: it never shares an array
            by_key.setdefault((shape, dt) if small else ("single", i), []).append(i)
        slots: list[tuple[str, int, int]] = [(UNUSED, -1, -1)] * len(leaves)
        members = []
        for idx in by_key.values():
            k = len(members)
            members.append(tuple(idx))
            for row, i in enumerate(idx):
                slots[i] = (SINGLE, k, -1) if len(idx) == 1 else (GROUP, k, row)
        return cls(treedef, tuple(slots), shapes, dtypes, tuple(members))

    @property
    def num_arrays(self) -> int:
        return len(self.members)

    def pack(self, tree) -> tuple[jax.Array, ...]:
        """``tree`` (the structure :meth:`of` saw) -> the call's arrays: groups stacked (on ``tree``'s
        device), singles as they are."""
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        if treedef != self.treedef:
            raise ValueError(f"params tree does not match the grouped structure: {treedef} vs {self.treedef}")
        out = []
        for idx in self.members:
            if self.slots[idx[0]][0] == SINGLE:
                out.append(leaves[idx[0]])
            else:
                out.append(jnp.stack([jnp.asarray(leaves[i]) for i in idx]))
        return tuple(out)

    def unpack(self, arrays: Sequence[jax.Array]):
        """The call's arrays -> the params tree (traceable; unused leaves become zeros of their shape)."""
        if len(arrays) != self.num_arrays:
            raise ValueError(f"expected {self.num_arrays} grouped arrays, got {len(arrays)}")
        leaves = []
        for (kind, k, row), shape, dt in zip(self.slots, self.shapes, self.dtypes, strict=True):
            if kind == UNUSED:
                leaves.append(jnp.zeros(shape, dt))
            elif kind == SINGLE:
                leaves.append(arrays[k])
            else:
                leaves.append(arrays[k][row])
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


def used_leaves(fn: Callable, tree, *args) -> list[bool]:
    """Per leaf of ``tree``: whether ``fn(tree, *args)`` reads it (a dead-code pass over the traced
    jaxpr's top level; a leaf passed into a nested call counts as read)."""
    closed = jax.make_jaxpr(fn)(tree, *args)
    jaxpr = closed.jaxpr
    n = len(jax.tree_util.tree_leaves(tree))
    live = {v for v in jaxpr.outvars if isinstance(v, Var)}
    for eqn in reversed(jaxpr.eqns):
        if eqn.effects or any(v in live for v in eqn.outvars):
            live.update(v for v in eqn.invars if isinstance(v, Var))
    return [v in live for v in jaxpr.invars[:n]]
