"""VideoDiT (Cosmos-Predict2.5 MinimalV1LVGDiT) on the tiny preset: shapes, hook truncation, remat,
per-frame timesteps, logical axes, dtypes, input validation, and the exact 2B parameter count."""

from __future__ import annotations

import dataclasses
import math
import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax.configs import get_config
from wam_jax.models.video_dit import VideoDiT
from wam_jax.nn.init import numpy_init

B, T, H, W = 2, 3, 8, 6


@pytest.fixture(scope="module")
def setup():
    cfg = get_config("tiny").model.video
    model = VideoDiT(cfg)
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    lat = jax.random.normal(k1, (B, T, H, W, cfg.latent_channels))
    cm = jnp.zeros((B, T)).at[:, 0].set(1.0)
    ts = jnp.full((B, T), 0.7).at[:, 0].set(1e-4)
    txt = jax.random.normal(k2, (B, 5, cfg.text_embed_dim))
    boxed = numpy_init(jax.eval_shape(lambda: model.init(k3, lat, cm, ts, txt)), seed=3)
    params = jax.tree_util.tree_map(jnp.asarray, nn.unbox(boxed))
    fwd = jax.jit(lambda p, *a: model.apply(p, *a))
    fwd.hook = jax.jit(lambda p, *a: model.apply(p, *a, stop_after_block=cfg.hook_block))
    return cfg, model, boxed, params, fwd, (lat, cm, ts, txt)


def test_forward_shapes_and_features(setup):
    cfg, model, _, params, fwd, args = setup
    v = fwd(params, *args)
    assert v.shape == (B, T, H, W, cfg.latent_channels) and v.dtype == jnp.float32
    assert np.isfinite(np.asarray(v)).all()
    f = jax.jit(lambda p, *a: model.apply(p, *a, method=VideoDiT.features))(params, *args)
    assert f.shape == (B, T * (H // 2) * (W // 2), cfg.model_channels)
    f1 = fwd.hook(params, *args)
    np.testing.assert_array_equal(np.asarray(f), np.asarray(f1))


def _poison_blocks_from(params, k):
    """NaN every block param with layer index > k."""
    def poison(a):
        return a.at[k + 1:].set(jnp.nan)
    p = jax.tree_util.tree_map(lambda a: a, params)
    p["params"]["blocks"] = jax.tree_util.tree_map(poison, params["params"]["blocks"])
    return p


def test_hook_does_not_compute_later_blocks(setup):
    cfg, model, _, params, fwd, args = setup
    k = cfg.hook_block
    bad = _poison_blocks_from(params, k)
    f_bad = fwd.hook(bad, *args)
    f_ok = fwd.hook(params, *args)
    np.testing.assert_array_equal(np.asarray(f_bad), np.asarray(f_ok))  # NaN blocks never touched
    assert np.isnan(np.asarray(fwd(bad, *args))).all()  # ... but the full forward uses them
    # gradients of the hooked output w.r.t. later blocks are exactly zero (not computed)
    g = jax.jit(jax.grad(lambda p: model.apply(p, *args, stop_after_block=k).sum()))(params)
    later = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda a: a[k + 1:], g["params"]["blocks"]))
    earlier = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda a: a[: k + 1], g["params"]["blocks"]))
    assert all(float(jnp.abs(x).max()) == 0.0 for x in later)
    assert any(float(jnp.abs(x).max()) > 0.0 for x in earlier)


def test_remat_same_values_and_grads(setup, fast_cpu_compile):
    """Every remat spec ("full", "dots", "dots+norms", "dots+attn", "dots+lnstats", combinations) changes
    what is saved for the backward pass, never the numbers; a bad spec is refused naming the grammar."""
    cfg, _, _, _, _, _ = setup
    cfg = dataclasses.replace(cfg, num_blocks=2, hook_block=0)
    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    args = (jax.random.normal(k1, (1, 2, 4, 4, cfg.latent_channels)), jnp.array([[1.0, 0.0]]),
            jnp.array([[1e-4, 0.6]]), jax.random.normal(k2, (1, 3, cfg.text_embed_dim)))
    params = jax.tree_util.tree_map(
        jnp.asarray, nn.unbox(numpy_init(jax.eval_shape(lambda: VideoDiT(cfg).init(k1, *args)), seed=5)))

    def vg(remat):
        mod = VideoDiT(cfg, remat=remat)
        return jax.jit(jax.value_and_grad(lambda p: jnp.mean(mod.apply(p, *args) ** 2)),
                       compiler_options=fast_cpu_compile)(params)

    def saved(remat):  # the residuals the backward keeps (print_saved_residuals: one line each)
        import contextlib
        import io

        from jax.ad_checkpoint import print_saved_residuals

        buf, mod = io.StringIO(), VideoDiT(cfg, remat=remat)
        with contextlib.redirect_stdout(buf):
            print_saved_residuals(lambda p: jnp.mean(mod.apply(p, *args) ** 2), params)
        return len(buf.getvalue().splitlines())

    # "dots+norms" keeps the three modulated norms of the (scanned) block on top of what "dots" keeps,
    # "dots+lnstats" the three LayerNorms' mean and variance
    assert saved("dots_inputs") == saved("dots+norms") == saved("dots") + 3 and saved("full") < saved("dots")
    assert saved("dots+lnstats") == saved("dots") + 6

    def reductions(remat):  # reduce_sums in the grad program (the scanned body appears once)
        mod = VideoDiT(cfg, remat=remat)
        return str(jax.make_jaxpr(jax.grad(lambda p: jnp.mean(mod.apply(p, *args) ** 2)))(params)).count("reduce_sum")

    # with the stats kept, the backward no longer recomputes the three norms' mean and variance
    assert reductions("dots+lnstats") == reductions("dots") - 6
    assert saved("dots+attn") == saved("dots")  # XLA attention (this CPU) has no cuDNN forward to keep
    assert saved("dots+attn+lnstats+norms") == saved("dots") + 9
    for bad in ("dots_attn", "full+attn", "dots+attn+attn", "dots+flash"):
        with pytest.raises(ValueError, match=f"remat '{re.escape(bad)}': must be one of"):
            vg(bad)
    l1, g1 = vg("none")
    for remat in ("full", "dots", "dots_inputs", "dots+attn", "dots+lnstats", "dots+attn+lnstats+norms"):
        l2, g2 = vg(remat)
        np.testing.assert_allclose(l1, l2, rtol=1e-6)
        for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-7)


def test_dots_attn_keeps_the_attention_forward_for_the_backward():
    """The "dots+attn" policy saves the results of a primitive named like jax's cuDNN attention forward,
    traced (as jax's is) inside a custom VJP's forward, so the backward does not run it again; "dots"
    runs it twice. A stand-in primitive, since cuDNN does not exist on a CPU; jax's own names are checked."""
    from jax._src.cudnn import fused_attention_stablehlo as cudnn_attention
    from jax.extend.core import Primitive

    from wam_jax.models.remat import CUDNN_ATTENTION_FWD, block_policy

    for prim in (cudnn_attention._dot_product_attention_fwd_p, cudnn_attention._dot_product_attention_fwd_p_wrapper):
        assert prim.name.startswith(CUDNN_ATTENTION_FWD), f"jax renamed its cuDNN attention forward: {prim.name}"
    fake = Primitive(CUDNN_ATTENTION_FWD + "_wrapper")
    fake.def_impl(lambda q: jnp.tanh(q))
    fake.def_abstract_eval(lambda q: q)

    @jax.custom_vjp
    def attn(q):
        return fake.bind(q)

    def fwd(q):
        o = fake.bind(q)
        return o, o

    attn.defvjp(fwd, lambda o, g: (g * (1 - o * o),))

    def count(policy):
        f = jax.checkpoint(lambda q: jnp.sin(attn(jnp.cos(q))).sum(), policy=policy)
        return str(jax.make_jaxpr(jax.grad(f))(jnp.ones((3, 4)))).count(fake.name)

    assert count(block_policy("dots+attn")) == count(block_policy("dots+attn+lnstats")) == 1
    assert count(block_policy("dots")) == count(block_policy("dots+norms")) == 2


def test_unrolled_block_scan_same_numbers(setup):
    """video.scan_unroll (serving: a straight-line program) changes the program, never the numbers."""
    cfg, _, _, params, fwd, args = setup
    for unroll in (2, cfg.num_blocks):
        mod = VideoDiT(dataclasses.replace(cfg, scan_unroll=unroll))
        v = jax.jit(lambda p, *a, mod=mod: mod.apply(p, *a))(params, *args)
        f = jax.jit(lambda p, *a, mod=mod: mod.apply(p, *a, method=VideoDiT.features))(params, *args)
        np.testing.assert_allclose(np.asarray(v), np.asarray(fwd(params, *args)), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(f), np.asarray(fwd.hook(params, *args)), rtol=1e-5, atol=1e-5)
    hlo = jax.jit(lambda p, *a: VideoDiT(dataclasses.replace(cfg, scan_unroll=cfg.num_blocks)).apply(
        p, *a)).lower(params, *args).as_text()
    assert "while" not in hlo  # fully unrolled: no device loop left
    assert "while" in fwd.lower(params, *args).as_text()


def test_per_frame_timesteps_and_masks_matter(setup):
    _, _, _, params, fwd, (lat, cm, ts, txt) = setup
    base = np.asarray(fwd(params, lat, cm, ts, txt))
    # a different timestep on frame 0 only changes the output (per-frame modulation + attention mixing)
    ts2 = ts.at[:, 0].set(0.5)
    assert not np.allclose(base, np.asarray(fwd(params, lat, cm, ts2, txt)))
    # the condition-mask channel is an input
    assert not np.allclose(base, np.asarray(fwd(params, lat, jnp.zeros_like(cm), ts, txt)))
    # per-sample independence: batch row 1 does not depend on row 0
    lat2 = lat.at[0].set(0.0)
    np.testing.assert_allclose(base[1], np.asarray(fwd(params, lat2, cm, ts, txt))[1], rtol=1e-5, atol=1e-6)


def test_text_changes_output(setup):
    _, _, _, params, fwd, (lat, cm, ts, txt) = setup
    a = np.asarray(fwd(params, lat, cm, ts, txt))
    b = np.asarray(fwd(params, lat, cm, ts, txt * 0.5 + 1.0))
    assert not np.allclose(a, b)


def test_text_projected_once_gives_the_same_numbers(setup, fast_cpu_compile):
    """project_text + text_projected=True (a step's passes share one projection) == the inline projection,
    values and param gradients; a raw embedding passed as projected is refused by shape."""
    cfg, model, _, params, fwd, (lat, cm, ts, txt) = setup
    assert cfg.use_crossattn_projection

    def inline(p):
        return model.apply(p, lat, cm, ts, txt)

    def projected(p):
        ctx = model.apply(p, txt, method=VideoDiT.project_text)
        return model.apply(p, lat, cm, ts, ctx, text_projected=True)

    ctx = jax.jit(lambda p: model.apply(p, txt, method=VideoDiT.project_text))(params)
    assert ctx.shape == (B, 5, cfg.crossattn_dim)
    np.testing.assert_allclose(np.asarray(jax.jit(projected)(params)), np.asarray(jax.jit(inline)(params)),
                               rtol=1e-6, atol=1e-6)
    ga = jax.jit(jax.grad(lambda p: jnp.sum(inline(p) ** 2)), compiler_options=fast_cpu_compile)(params)
    gb = jax.jit(jax.grad(lambda p: jnp.sum(projected(p) ** 2)), compiler_options=fast_cpu_compile)(params)
    gp = ga["params"]["crossattn_proj"]["kernel"]
    assert float(jnp.abs(gp).max()) > 0  # the projection is trained through the projected path too
    for a, b in zip(jax.tree.leaves(ga), jax.tree.leaves(gb), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=f"text_emb must be .*{cfg.crossattn_dim}"):
        model.apply(params, lat, cm, ts, txt, text_projected=True)


def test_every_param_has_logical_axes(setup):
    _, _, boxed, _, _, _ = setup
    leaves = jax.tree_util.tree_leaves(boxed["params"], is_leaf=lambda x: isinstance(x, nn.Partitioned))
    assert leaves and all(isinstance(x, nn.Partitioned) for x in leaves)
    for x in leaves:
        assert len(x.names) == x.value.ndim
        assert x.value.dtype == jnp.float32
    block_leaves = jax.tree_util.tree_leaves(boxed["params"]["blocks"],
                                             is_leaf=lambda x: isinstance(x, nn.Partitioned))
    assert all(x.names[0] == "layers" for x in block_leaves)


def test_bf16_compute_close_to_fp32(setup):
    cfg, _, _, params, fwd, args = setup
    m16 = VideoDiT(cfg, jnp.bfloat16)
    v16 = jax.jit(lambda p, *a: m16.apply(p, *a))(params, *args)
    v32 = fwd(params, *args)
    assert v16.dtype == jnp.float32
    rel = float(jnp.linalg.norm(v16 - v32) / jnp.linalg.norm(v32))
    assert rel < 3e-2, rel


def test_compute_dtype_residual_stream(setup):
    """residual_dtype="compute": the block scan carries the stream in bf16 (half the traffic), and the
    output stays within bf16 noise of the fp32-stream bf16 run; with fp32 compute it changes nothing."""
    cfg, _, _, params, fwd, args = setup
    outs = {}
    for rd in ("float32", "compute"):
        m = VideoDiT(dataclasses.replace(cfg, residual_dtype=rd), jnp.bfloat16)
        f = lambda p, *a, m=m: m.apply(p, *a)  # noqa: E731
        scans = [e for e in jax.make_jaxpr(f)(params, *args).jaxpr.eqns if e.primitive.name == "scan"]
        carry = scans[0].outvars[0].aval
        assert carry.shape[-1] == cfg.model_channels
        assert carry.dtype == (jnp.bfloat16 if rd == "compute" else jnp.float32)
        outs[rd] = jax.jit(f)(params, *args)
        assert outs[rd].dtype == jnp.float32
    v32 = fwd(params, *args)
    rel = float(jnp.linalg.norm(outs["compute"] - v32) / jnp.linalg.norm(v32))
    assert 0 < float(jnp.abs(outs["compute"] - outs["float32"]).max()) and rel < 3e-2, rel
    m = VideoDiT(dataclasses.replace(cfg, residual_dtype="compute"))
    np.testing.assert_array_equal(jax.jit(lambda p, *a: m.apply(p, *a))(params, *args), v32)
    with pytest.raises(ValueError, match="residual_dtype"):
        VideoDiT(dataclasses.replace(cfg, residual_dtype="bf16")).apply(params, *args)


def test_fused_projections_same_params_values_and_grads(setup, fast_cpu_compile):
    """video.fused_projections: the same param tree (names, shapes, dtypes, logical axes) and the same
    outputs and gradients in fp32, with one matmul per self-attention q/k/v and cross-attention k/v."""
    cfg = dataclasses.replace(setup[0], num_blocks=2, hook_block=0)
    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    args = (jax.random.normal(k1, (1, 2, 4, 4, cfg.latent_channels)), jnp.array([[1.0, 0.0]]),
            jnp.array([[1e-4, 0.6]]), jax.random.normal(k2, (1, 3, cfg.text_embed_dim)))
    model, fused = VideoDiT(cfg), VideoDiT(dataclasses.replace(cfg, fused_projections=True))
    ref_init, fused_init = (jax.eval_shape(m.init, k1, *args) for m in (model, fused))
    boxed = lambda x: isinstance(x, nn.Partitioned)  # noqa: E731
    describe = lambda tree: jax.tree_util.tree_map(  # noqa: E731
        lambda a: (a.names, nn.unbox(a).shape, nn.unbox(a).dtype), tree, is_leaf=boxed)
    assert describe(ref_init) == describe(fused_init)  # the same checkpoint layout
    params = jax.tree_util.tree_map(jnp.asarray, nn.unbox(numpy_init(ref_init, seed=5)))

    def dots(m):  # matmuls in the block scan's body
        jaxpr = jax.make_jaxpr(lambda p: m.apply(p, *args))(params)
        return sum(e.primitive.name == "dot_general" for eqn in jaxpr.jaxpr.eqns
                   for sub in jax.extend.core.jaxprs_in_params(eqn.params) for e in sub.eqns)

    assert dots(model) - dots(fused) == 3  # q/k/v 3 -> 1, cross k/v 2 -> 1

    def vg(m):
        return jax.jit(jax.value_and_grad(lambda p: jnp.mean(m.apply(p, *args) ** 2)),
                       compiler_options=fast_cpu_compile)(params)

    (l_ref, g_ref), (l_fused, g_fused) = vg(model), vg(fused)
    np.testing.assert_allclose(l_ref, l_fused, rtol=1e-5)
    for a, b in zip(jax.tree_util.tree_leaves(g_ref), jax.tree_util.tree_leaves(g_fused), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-7)


def test_input_validation(setup):
    cfg, model, _, params, _, (lat, cm, ts, txt) = setup
    with pytest.raises(ValueError, match="timesteps"):
        model.apply(params, lat, cm, ts[:, :2], txt)
    with pytest.raises(ValueError, match="divisible"):
        model.apply(params, lat[:, :, :7], cm, ts, txt)
    with pytest.raises(ValueError, match="text_emb"):
        model.apply(params, lat, cm, ts, txt[..., :3])
    with pytest.raises(ValueError, match="stop_after_block"):
        model.apply(params, lat, cm, ts, txt, stop_after_block=cfg.num_blocks)
    with pytest.raises(ValueError, match="remat"):
        VideoDiT(cfg, remat="some").apply(params, lat, cm, ts, txt)
    with pytest.raises(ValueError, match="scan_unroll"):
        VideoDiT(dataclasses.replace(cfg, scan_unroll=0)).apply(params, lat, cm, ts, txt)


def test_cosmos2b_param_count_exact():
    cfg = get_config("cosmos2b").model.video
    model = VideoDiT(cfg, jnp.bfloat16)
    shapes = jax.eval_shape(lambda: model.init(
        jax.random.PRNGKey(0), jnp.zeros((1, 3, 28, 28, 16)), jnp.zeros((1, 3)), jnp.zeros((1, 3)),
        jnp.zeros((1, 8, cfg.text_embed_dim))))
    n = sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(nn.unbox(shapes)))
    assert n == 2_059_174_912


def test_exact_gelu_matches_torch_in_bf16():
    """exact_gelu on bf16 = torch's bf16 nn.GELU() (which computes in fp32) to one bf16 rounding for |h| < 3;
    in the far negative tail (GELU < 3e-4) 1 + erf cancels, within 2e-5 absolute. jax.nn.gelu's bf16 path
    rounds h / sqrt 2 to bf16 first and is off by up to 1.6e-2."""
    torch = pytest.importorskip("torch")
    from wam_jax.models.video_dit import exact_gelu

    x = np.random.default_rng(0).normal(0, 3, 20000).astype(np.float32)
    xb = jnp.asarray(x, jnp.bfloat16)
    xf = np.asarray(xb.astype(jnp.float32))
    ref = torch.nn.GELU()(torch.tensor(xf, dtype=torch.bfloat16)).float().numpy()
    assert exact_gelu(xb).dtype == jnp.bfloat16
    ours = np.asarray(exact_gelu(xb).astype(jnp.float32))
    core = np.abs(xf) < 3
    assert np.all(np.abs(ours - ref)[core] <= 2.0 ** -8 * np.abs(ref[core]))  # one bf16 ulp
    assert np.abs(ours - ref).max() < 2e-5
    jax_bf16 = np.asarray(jax.nn.gelu(xb, approximate=False).astype(jnp.float32))
    assert np.abs(jax_bf16 - ref).max() > 1e-3 and np.mean(jax_bf16 == ref) < np.mean(ours == ref)
    # fp32: the formula itself
    np.testing.assert_allclose(np.asarray(exact_gelu(jnp.asarray(x))), np.asarray(jax.nn.gelu(x, approximate=False)),
                               rtol=1e-6, atol=1e-6)
