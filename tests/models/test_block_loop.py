"""wam_jax.models.block_loop: the hand-written VJP over stacked blocks gives scan's numbers under every
kind of checkpoint policy, and its saved activations and per-block gradients come from lax.empty
(an uninitialised AllocateBuffer on GPU) instead of scan's zero-filled stacks."""

from __future__ import annotations

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from wam_jax.models.block_loop import block_loop

L = 3
DOTS = jax.checkpoint_policies.dots_with_no_batch_dims_saveable


def block(p, x, c, xs_i):
    """A block with the shapes of a DiT block's parts: per-block params, a carry, loop-invariant
    inputs (one of them None) and a per-block input."""
    h = jnp.tanh((x * (1 + c["scale"])) @ p["w1"] + xs_i)
    return x + jnp.sin(h @ p["w2"]) * c["gate"]


@pytest.fixture(scope="module")
def inputs():
    k = jax.random.split(jax.random.key(0), 6)
    params = {"w1": jax.random.normal(k[0], (L, 4, 8)), "w2": jax.random.normal(k[1], (L, 8, 4))}
    consts = {"scale": jax.random.normal(k[3], (4,)), "gate": jax.random.normal(k[4], (4,)), "none": None}
    return params, jax.random.normal(k[2], (5, 4)), consts, jax.random.normal(k[5], (L, 5, 8))


def scan_blocks(params, x, consts, xs, policy):
    step = block if policy is None else jax.checkpoint(block, policy=policy, prevent_cse=False)
    return lax.scan(lambda x, a: (step(a[0], x, consts, a[1]), None), x, (params, xs))[0]


def loop_blocks(params, x, consts, xs, policy):
    return block_loop(block, params, x, consts, xs, length=L, policy=policy)


def loss(run, policy):
    return lambda *a: jnp.sum(run(*a, policy) ** 2)


@pytest.mark.parametrize("policy", [None, DOTS, jax.checkpoint_policies.nothing_saveable],
                         ids=["none", "dots", "full"])
def test_same_values_and_grads_as_scan(inputs, policy):
    np.testing.assert_array_equal(loop_blocks(*inputs, policy), scan_blocks(*inputs, policy))
    want = jax.jit(jax.grad(loss(scan_blocks, policy), argnums=(0, 1, 2, 3)))(*inputs)
    got = jax.jit(jax.grad(loss(loop_blocks, policy), argnums=(0, 1, 2, 3)))(*inputs)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def test_saved_activations_and_grads_live_in_uninitialised_buffers(inputs):
    """Under "dots" a block keeps its input and its two matmul outputs, stacked per block; the params
    and the loop-invariant inputs are read again, not stacked. The backward's per-block param and
    per-block-input gradients are uninitialised stacks too. scan instead zero-fills its stacks."""
    params, x, consts, xs = inputs
    grad = jax.grad(loss(loop_blocks, DOTS), argnums=(0, 3))
    empties = sorted(tuple(e.params["shape"]) for e in _eqns(jax.make_jaxpr(grad)(*inputs).jaxpr)
                     if e.primitive.name == "empty")
    saved = [(L, 5, 4), (L, 5, 8), (L, 5, 4)]  # x, the first and the second matmul's output
    grads = [params["w1"].shape, params["w2"].shape, xs.shape]
    assert empties == sorted(saved + grads)
    lowered = jax.jit(grad).trace(*inputs).lower(lowering_platforms=("cuda",)).as_text()
    assert lowered.count("@AllocateBuffer") == len(empties)
    scan_lowered = jax.jit(jax.grad(loss(scan_blocks, DOTS), argnums=(0, 3))).trace(*inputs).lower(
        lowering_platforms=("cuda",)).as_text()
    assert "@AllocateBuffer" not in scan_lowered  # what the loop is for


def _eqns(jaxpr):
    for e in jaxpr.eqns:
        yield e
        for sub in jax.extend.core.jaxprs_in_params(e.params):
            yield from _eqns(sub)
