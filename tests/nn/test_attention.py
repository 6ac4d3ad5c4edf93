"""The padded-to-even attention path (used for odd lengths under cuDNN when differentiated) equals plain
attention, values and gradients; on CPU it runs with the XLA implementation, the same masking cuDNN
receives. Undifferentiated calls (serving) do not pad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax.nn.attention import (
    attention,
    attention_even_when_differentiated,
    attention_padded_even,
    resolve_attention_impl,
)


@pytest.mark.parametrize("lq,lk", [(17, 17), (17, 40), (16, 33)])
def test_padded_even_matches_plain_attention(lq, lk):
    kq, kk, kv, kg = jax.random.split(jax.random.key(0), 4)
    q = jax.random.normal(kq, (2, lq, 3, 8))
    k = jax.random.normal(kk, (2, lk, 3, 8))
    v = jax.random.normal(kv, (2, lk, 3, 8))
    cot = jax.random.normal(kg, (2, lq, 3, 8))

    def loss(fn):
        return lambda q, k, v: jnp.sum(fn(q, k, v) * cot)

    plain = lambda q, k, v: attention(q, k, v, "xla")  # noqa: E731
    padded = lambda q, k, v: attention_padded_even(q, k, v, "xla")  # noqa: E731
    np.testing.assert_allclose(jax.jit(padded)(q, k, v), jax.jit(plain)(q, k, v), rtol=1e-5, atol=1e-5)
    g_plain = jax.jit(jax.grad(loss(plain), argnums=(0, 1, 2)))(q, k, v)
    g_padded = jax.jit(jax.grad(loss(padded), argnums=(0, 1, 2)))(q, k, v)
    for a, b in zip(g_padded, g_plain, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def _primitive_names(jaxpr) -> set[str]:
    """Every primitive in a jaxpr, nested call / custom_vjp jaxprs included."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for p in eqn.params.values():
            inner = getattr(p, "jaxpr", None)
            if inner is not None:
                names |= _primitive_names(getattr(inner, "jaxpr", inner))
    return names


def test_even_when_differentiated_pads_only_under_differentiation():
    kq, kk, kv, kg = jax.random.split(jax.random.key(1), 4)
    q = jax.random.normal(kq, (2, 17, 3, 8))
    k = jax.random.normal(kk, (2, 17, 3, 8))
    v = jax.random.normal(kv, (2, 17, 3, 8))
    cot = jax.random.normal(kg, (2, 17, 3, 8))
    fn = lambda q, k, v: attention_even_when_differentiated(q, k, v, "xla")  # noqa: E731
    plain = lambda q, k, v: attention(q, k, v, "xla")  # noqa: E731

    assert "pad" not in _primitive_names(jax.make_jaxpr(fn)(q, k, v).jaxpr)
    grad = jax.grad(lambda q, k, v: jnp.sum(fn(q, k, v) * cot), argnums=(0, 1, 2))
    assert "pad" in _primitive_names(jax.make_jaxpr(grad)(q, k, v).jaxpr)

    np.testing.assert_allclose(jax.jit(fn)(q, k, v), jax.jit(plain)(q, k, v), rtol=1e-6, atol=1e-6)
    g_plain = jax.jit(jax.grad(lambda q, k, v: jnp.sum(plain(q, k, v) * cot), argnums=(0, 1, 2)))(q, k, v)
    # also under a remat policy like the blocks' ("dots"): the padded call's residuals are recomputed or saved
    remat = jax.checkpoint(lambda q, k, v: jnp.sum(fn(q, k, v) * cot),
                           policy=jax.checkpoint_policies.dots_with_no_batch_dims_saveable)
    for g in (jax.jit(grad)(q, k, v), jax.jit(jax.grad(remat, argnums=(0, 1, 2)))(q, k, v)):
        for a, b in zip(g, g_plain, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_resolve_rejects_unknown_and_fp32_cudnn():
    with pytest.raises(ValueError, match=r"one of \('auto', 'xla', 'cudnn'\), got 'flash'"):
        resolve_attention_impl("flash", jnp.bfloat16, 64)
    with pytest.raises(ValueError, match="bf16/fp16"):
        resolve_attention_impl("cudnn", jnp.float32, 64)
    assert resolve_attention_impl("auto", jnp.float32, 64) == "xla"
