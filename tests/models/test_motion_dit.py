"""Motion DiT (DiT-B head): shapes, per-embodiment routing, masked loss invariance, sampling."""

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax.configs import get_config
from wam_jax.models.motion_dit import MotionDiT

CFG = get_config("tiny").model.motion
DV = 48  # video feature width for these tests
B, L = 2, 12


@pytest.fixture(scope="module")
def setup():
    m = MotionDiT(CFG, jnp.float32)
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(B, CFG.horizon, CFG.action_dim)), jnp.float32)
    t = jnp.asarray([0.3, 0.9])
    state = jnp.asarray(rng.normal(size=(B, CFG.state_dim)), jnp.float32)
    feats = jnp.asarray(rng.normal(size=(B, L, DV)), jnp.float32)
    eid = jnp.asarray([0, 1], jnp.int32)
    params = nn.unbox(jax.jit(m.init)(jax.random.PRNGKey(0), x, t, state, feats, eid))["params"]
    apply = jax.jit(lambda p, x, t, s, f, e: m.apply({"params": p}, x, t, s, f, e))
    return m, params, (x, t, state, feats, eid), apply


def test_structure_and_shapes(setup):
    m, params, args, apply = setup
    out = apply(params, *args)
    assert out.shape == (B, CFG.horizon, CFG.action_dim) and out.dtype == jnp.float32
    assert np.isfinite(np.asarray(out)).all()
    blocks = [k for k in params if k.startswith("blocks_")]
    assert len(blocks) == CFG.num_blocks
    # even blocks cross-attend (K/V from the video width), odd blocks self-attend (K/V from the width)
    assert params["blocks_0"]["attn"]["to_k"]["kernel"].shape == (DV, CFG.width)
    assert params["blocks_1"]["attn"]["to_k"]["kernel"].shape == (CFG.width, CFG.width)
    assert params["pos_embed"].shape == (CFG.max_seq_len, CFG.width)
    assert params["decoder2"]["kernel"].shape == (CFG.num_embodiments, CFG.hidden_size, CFG.action_dim)
    # logical axis names are attached
    boxed = jax.eval_shape(m.init, jax.random.PRNGKey(0), *args)["params"]
    assert boxed["state_enc1"]["kernel"].names == ("embodiment", None, "motion_hidden")
    assert boxed["blocks_0"]["ff_in"]["kernel"].names == ("embed", "mlp")


def test_embodiment_projectors_route_by_id(setup):
    m, params, (x, t, state, feats, _), apply = setup
    same = lambda a: jnp.stack([a[0], a[0]])  # noqa: E731
    xs, ts, ss, fs = same(x), same(t), same(state), same(feats)
    out = apply(params, xs, ts, ss, fs, jnp.asarray([0, 1]))
    assert float(jnp.max(jnp.abs(out[0] - out[1]))) > 1e-4  # different ids -> different outputs
    # copy slot 0's projectors into slot 1: the shared trunk then gives identical outputs
    proj = ("state_enc1", "state_enc2", "action_enc1", "action_enc2", "action_enc3", "decoder1", "decoder2")
    p2 = jax.tree.map(lambda a: a, params)
    for k in proj:
        p2[k] = {n: v.at[1].set(v[0]) for n, v in params[k].items()}
    out2 = apply(p2, xs, ts, ss, fs, jnp.asarray([0, 1]))
    np.testing.assert_allclose(out2[0], out2[1], atol=1e-6)
    np.testing.assert_allclose(out2[0], out[0], atol=1e-6)  # slot 0 untouched
    # an id outside the slots poisons the output instead of silently reusing a slot
    bad = apply(params, xs, ts, ss, fs, jnp.asarray([0, CFG.num_embodiments]))
    assert np.isfinite(np.asarray(bad[0])).all() and np.isnan(np.asarray(bad[1])).all()


def test_padded_action_dims_change_neither_loss_nor_grads(setup):
    m, params, (x, _, state, feats, eid), _ = setup
    rng = np.random.default_rng(1)
    actions = jnp.asarray(rng.uniform(-1, 1, size=x.shape), jnp.float32)
    mask = np.ones(x.shape, bool)
    mask[..., 50:] = False  # an embodiment with 50 real dims, right-padded to 66
    mask = jnp.asarray(mask)

    def loss_fn(p, acts):
        def f(mod):
            ctx = mod.context(state, feats, eid)
            return mod.loss(ctx, acts, mask, jax.random.PRNGKey(3), repeats=3)[0]
        return nn.apply(f, m)({"params": p})

    vg = jax.jit(jax.value_and_grad(loss_fn))
    l1, g1 = vg(params, actions)
    junk = actions.at[..., 50:].set(jnp.asarray(rng.normal(size=(B, CFG.horizon, 16)) * 100, jnp.float32))
    l2, g2 = vg(params, junk)
    assert float(l1) > 0 and float(l1) == float(l2)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), g1, g2)
    # ...while a change on a valid dim does change the loss
    l3, _ = vg(params, actions.at[..., 0].add(0.5))
    assert float(l3) != float(l1)


def test_fixed_seed_gives_identical_samples(setup):
    m, params, (x, t, state, feats, eid), _ = setup

    @jax.jit
    def sample(p, key):
        return m.apply({"params": p}, state, feats, eid, key,
                       method=lambda mod, s, f, e, k: mod.sample(mod.context(s, f, e), k))

    a = sample(params, jax.random.PRNGKey(7))
    b = sample(params, jax.random.PRNGKey(7))
    c = sample(params, jax.random.PRNGKey(8))
    assert a.shape == (B, CFG.horizon, CFG.action_dim)
    np.testing.assert_array_equal(a, b)
    assert float(jnp.max(jnp.abs(a - c))) > 1e-3


def test_dropout_active_only_when_not_deterministic(setup):
    _, params, args, _ = setup
    m = MotionDiT(dataclasses.replace(CFG, dropout=0.5), jnp.float32)  # same params, dropout on
    det = jax.jit(lambda p: m.apply({"params": p}, *args, deterministic=True))
    rnd = jax.jit(lambda p, k: m.apply({"params": p}, *args, deterministic=False, rngs={"dropout": k}))
    d1 = det(params)
    np.testing.assert_array_equal(d1, det(params))
    r1 = rnd(params, jax.random.PRNGKey(1))
    r2 = rnd(params, jax.random.PRNGKey(2))
    assert float(jnp.max(jnp.abs(r1 - r2))) > 1e-4
    assert float(jnp.max(jnp.abs(r1 - d1))) > 1e-4


def test_repeated_copies_share_the_context_exactly(setup):
    """The loss's repeated diffusion steps feed r adjacent copies per context row; the grouped path
    (context and embodiment weights not repeated) must equal the explicitly repeated context."""
    from wam_jax import flow

    m, params, (x, t, state, feats, eid), _ = setup
    r = 3
    rng = np.random.default_rng(1)
    xr = jnp.asarray(rng.normal(size=(B * r, CFG.horizon, CFG.action_dim)), jnp.float32)
    tr = jnp.asarray(rng.uniform(size=(B * r,)), jnp.float32)

    def run(p, xr, tr, state, feats, eid, explicit):
        def f(mod):
            ctx = mod.context(state, feats, eid)
            return mod.velocity(flow.repeat_batch(ctx, r) if explicit else ctx, xr, tr)
        return nn.apply(f, m)({"params": p})

    grouped = jax.jit(lambda *a: run(*a, False))(params, xr, tr, state, feats, eid)
    explicit = jax.jit(lambda *a: run(*a, True))(params, xr, tr, state, feats, eid)
    assert grouped.shape == (B * r, CFG.horizon, CFG.action_dim)
    np.testing.assert_allclose(np.asarray(grouped), np.asarray(explicit), rtol=2e-5, atol=2e-5)
    # copies of one sample at different flow times differ (the time really is per copy)
    assert float(jnp.max(jnp.abs(grouped[0] - grouped[1]))) > 1e-4
