"""A loop over stacked blocks whose backward keeps its saved activations in uninitialised buffers.

``jax.lax.scan`` zero-fills every stacked output before its loop writes it, and under autodiff the
blocks' saved activations are such outputs (jax's ``_empty_array`` broadcasts a zero; its uninitialised
``lax.empty`` is not used there yet). For the full-size stage-2 step on an H200 (batch 56, session 23)
those fills are 38 ms of the 1734 ms step: one memset-like kernel per saved tensor per pass, e.g.
bf16[28, 56, 588, 8192] (15 GB) for the MLP's first matmul output. The forward loop writes every
element, so the fill buys nothing.

:func:`block_loop` runs the same blocks with a hand-written VJP. The forward loop takes
``jax.vjp`` of each block (under the block's ``jax.checkpoint`` policy) and writes the pullback's
per-block residuals into buffers from :func:`jax.lax.empty` (an ``AllocateBuffer`` custom call on
GPU and TPU: no fill; zeros on the CPU). The backward loop runs the blocks in reverse, rebuilds each
pullback from its slices and writes the per-block parameter gradients into uninitialised stacks as
well. The residuals that are the block's own inputs are not stacked: parameter slices and the
loop-invariant inputs are read again, as ``scan``'s autodiff does. Same numbers as the scan: the
same block, the same policy, the same pullback.

Caveat: the buffers carry no sharding annotation. XLA might then allocate them whole on every device
of a mesh, so the trainer accepts ``video.block_loop="vjp"`` on one device only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

tree_map, tree_leaves, tree_flatten = jax.tree_util.tree_map, jax.tree_util.tree_leaves, jax.tree_util.tree_flatten


def _index(tree, i):
    return tree_map(lambda a: lax.dynamic_index_in_dim(a, i, axis=0, keepdims=False), tree)


def _write(stacks, values, i):
    return [lax.dynamic_update_index_in_dim(s, v.astype(s.dtype), i, axis=0) for s, v in zip(stacks, values, strict=True)]


def _empty_stack(length: int, like) -> jax.Array:
    return lax.empty((length, *like.shape), like.dtype)


def _classify(leaves, params_i, consts, xs_i) -> tuple:
    """Each pullback leaf as ("saved",) (stacked per block), or (input group, leaf index) when it is one
    of the block's inputs: ("param", j) / ("const", j) / ("xs", j), found by identity."""
    groups = [("param", tree_leaves(params_i)), ("const", tree_leaves(consts)), ("xs", tree_leaves(xs_i))]
    kinds = []
    for leaf in leaves:
        kind = ("saved",)
        for name, inputs in groups:
            j = next((j for j, a in enumerate(inputs) if a is leaf), None)
            if j is not None:
                kind = (name, j)
                break
        kinds.append(kind)
    return tuple(kinds)


def block_loop(block_fn: Callable, params: Any, x: jax.Array, consts: Any, xs: Any, *, length: int,
               policy: Callable | None, unroll: int = 1) -> jax.Array:
    """``length`` applications of ``block_fn``, with the uninitialised-buffer VJP described above.

    Args:
      block_fn: ``(params_i, x, consts, xs_i) -> x`` for one block (a pure function; the carry keeps
        its shape and dtype).
      params: pytree of per-block params stacked on axis 0 (length ``length``).
      x: the carry, e.g. the residual stream (B, L, D).
      consts: pytree of loop-invariant inputs (differentiable; None leaves are fine).
      xs: pytree of per-block inputs stacked on axis 0, or None.
      length: the number of blocks run (the stacks' leading size).
      policy: the ``jax.checkpoint`` policy of each block, or None (keep everything).
      unroll: blocks per iteration of the undifferentiated loop (a ``lax.scan``: inference).
    Returns: x after the blocks, as ``lax.scan`` over the blocks would give it.
    """
    step = block_fn if policy is None else jax.checkpoint(block_fn, policy=policy, prevent_cse=False)

    def pullback_spec(params_i, x, consts, xs_i):
        """(kinds, pullback treedef, saved leaves) of one block's ``jax.vjp`` (traced, not run)."""
        _, pullback = jax.vjp(step, params_i, x, consts, xs_i)
        leaves, treedef = tree_flatten(pullback)
        kinds = _classify(leaves, params_i, consts, xs_i)
        return kinds, treedef, [a for a, k in zip(leaves, kinds, strict=True) if k == ("saved",)]

    def probe(params, x, consts, xs):
        """The static pullback structure and the saved leaves' shapes, from a trace of block 0."""
        found = {}

        def trace(params_i, x, consts, xs_i):
            kinds, treedef, saved = pullback_spec(params_i, x, consts, xs_i)
            found.update(kinds=kinds, treedef=treedef)
            return saved

        shapes = jax.eval_shape(trace, _index(params, 0), x, consts, _index(xs, 0))
        return found["kinds"], found["treedef"], shapes

    @jax.custom_vjp
    def run(params, x, consts, xs):
        def body(x, inputs):
            params_i, xs_i = inputs
            return block_fn(params_i, x, consts, xs_i), None

        return lax.scan(body, x, (params, xs), length=length, unroll=unroll)[0]

    def run_fwd(params, x, consts, xs):
        kinds, _, shapes = probe(params, x, consts, xs)

        def body(i, carry):
            x, stacks = carry
            params_i, xs_i = _index(params, i), _index(xs, i)
            y, pullback = jax.vjp(step, params_i, x, consts, xs_i)
            leaves = tree_leaves(pullback)
            here = _classify(leaves, params_i, consts, xs_i)
            if here != kinds:  # tracing is deterministic; a mismatch is a bug, not bad input
                raise AssertionError(f"block_loop: the pullback's structure changed between traces: {kinds} != {here}")
            return y, _write(stacks, [a for a, k in zip(leaves, kinds, strict=True) if k == ("saved",)], i)

        y, stacks = lax.fori_loop(0, length, body, (x, [_empty_stack(length, s) for s in shapes]))
        return y, (params, consts, xs, stacks)

    def run_bwd(residuals, g):
        params, consts, xs, stacks = residuals
        kinds, treedef, _ = probe(params, jax.ShapeDtypeStruct(g.shape, g.dtype), consts, xs)
        param_leaves, param_tree = tree_flatten(params)
        xs_leaves, xs_tree = tree_flatten(xs)

        def body(j, carry):
            g, d_consts, d_params, d_xs = carry
            i = length - 1 - j
            params_i, xs_i = _index(params, i), _index(xs, i)
            saved = iter([lax.dynamic_index_in_dim(s, i, axis=0, keepdims=False) for s in stacks])
            inputs = {"param": tree_leaves(params_i), "const": tree_leaves(consts), "xs": tree_leaves(xs_i)}
            leaves = [next(saved) if k == ("saved",) else inputs[k[0]][k[1]] for k in kinds]
            dp, dx, dc, dxs = jax.tree_util.tree_unflatten(treedef, leaves)(g)
            d_consts = tree_map(lambda acc, d: acc + d.astype(acc.dtype), d_consts, dc)
            return dx, d_consts, _write(d_params, tree_leaves(dp), i), _write(d_xs, tree_leaves(dxs), i)

        init = (g, tree_map(jnp.zeros_like, consts), [lax.empty(a.shape, a.dtype) for a in param_leaves],
                [lax.empty(a.shape, a.dtype) for a in xs_leaves])
        dx, d_consts, d_params, d_xs = lax.fori_loop(0, length, body, init)
        return (jax.tree_util.tree_unflatten(param_tree, d_params), dx, d_consts,
                jax.tree_util.tree_unflatten(xs_tree, d_xs))

    run.defvjp(run_fwd, run_bwd)
    return run(params, x, consts, xs)
