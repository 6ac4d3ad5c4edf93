"""ParamGroups: same-shape leaves stacked into one argument array, unread leaves dropped, exact."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax.serving.param_groups import GROUP, SINGLE, UNUSED, ParamGroups, used_leaves


def _tree():
    rs = np.random.default_rng(0)
    return {"blocks_0": {"w": jnp.asarray(rs.standard_normal((4, 4)), jnp.float32),
                         "b": jnp.asarray(rs.standard_normal(4), jnp.float32)},
            "blocks_1": {"w": jnp.asarray(rs.standard_normal((4, 4)), jnp.float32),
                         "b": jnp.asarray(rs.standard_normal(4), jnp.float32)},
            "half": jnp.asarray(rs.standard_normal((4, 4)), jnp.bfloat16),  # same shape, other dtype
            "big": jnp.asarray(rs.standard_normal((64, 64)), jnp.float32),
            "dead": jnp.ones((4, 4), jnp.float32)}


def _fn(p, x):
    for k in ("blocks_0", "blocks_1"):
        x = jnp.tanh(x @ p[k]["w"] + p[k]["b"])
    return x * p["half"][0].astype(jnp.float32) + p["big"][:4, 0]


def test_groups_stack_same_shape_leaves_and_drop_unread_ones():
    tree, x = _tree(), jnp.ones((2, 4), jnp.float32)
    used = used_leaves(_fn, tree, x)
    names = ["/".join(str(getattr(k, "key", k)) for k in path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]
    assert dict(zip(names, used, strict=True))["dead"] is False
    assert sum(used) == len(names) - 1
    groups = ParamGroups.of(tree, used=used, max_leaf_bytes=1024)
    kinds = dict(zip(names, (s[0] for s in groups.slots), strict=True))
    assert kinds == {"big": SINGLE, "blocks_0/b": GROUP, "blocks_0/w": GROUP, "blocks_1/b": GROUP,
                     "blocks_1/w": GROUP, "dead": UNUSED, "half": SINGLE}
    arrays = groups.pack(tree)
    assert groups.num_arrays == len(arrays) == 4  # w pair, b pair, half, big
    assert sorted(a.shape for a in arrays) == [(2, 4), (2, 4, 4), (4, 4), (64, 64)]
    assert arrays[[a.shape for a in arrays].index((64, 64))] is tree["big"]  # large leaves are not copied
    out = jax.jit(lambda a, x: _fn(groups.unpack(a), x))(arrays, x)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(jax.jit(_fn)(tree, x)))  # exact
    hash(groups)  # keys compiled-program caches


def test_unpack_restores_every_read_leaf_bit_for_bit():
    tree = _tree()
    groups = ParamGroups.of(tree)  # every leaf counted as read
    back = jax.jit(groups.unpack)(groups.pack(tree))
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(tree), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_mismatched_tree_and_array_count_raise():
    tree = _tree()
    groups = ParamGroups.of(tree)
    with pytest.raises(ValueError, match="does not match the grouped structure"):
        groups.pack({**tree, "extra": jnp.ones(2)})
    with pytest.raises(ValueError, match="expected 4 grouped arrays, got 3"):
        ParamGroups.of(tree, max_leaf_bytes=1024).unpack(groups.pack(tree)[:3])
    with pytest.raises(ValueError, match="used has 2 entries for 7 leaves"):
        ParamGroups.of(tree, used=[True, False])
