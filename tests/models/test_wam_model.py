"""MotionWAM composition: param tree, gradient routing (detach_video_features), losses, sampling."""

import dataclasses

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax.configs import get_config
from wam_jax.models.wam import (
    PARAM_KEYS,
    MotionWAM,
    cache_text,
    dummy_batch,
    dummy_prompt_rows,
    fuse_qkv,
    random_init,
    serving_text_kv,
    serving_time_conditioning,
)

CFG = get_config("tiny").model
B = 2


def _with_wam(**kw):
    return dataclasses.replace(CFG, wam=dataclasses.replace(CFG.wam, **kw))


@pytest.fixture(scope="module")
def env():
    model = MotionWAM(CFG)
    batch = jax.tree.map(jnp.asarray, dummy_batch(CFG, B, stage=2, seed=0))
    rows = jnp.asarray(np.random.default_rng(0).integers(1, 200, dummy_prompt_rows(CFG, B).shape), jnp.int32)
    params = random_init(model, jax.random.PRNGKey(0), batch, rows)
    side = CFG.wam.image_size // 8
    latents = jax.random.normal(jax.random.PRNGKey(5), (B, 3, side, side, CFG.vae.z_dim), jnp.float32)
    return model, params, batch, rows, latents


def test_param_tree_keys(env):
    _, params, _, _, _ = env
    assert set(params) == set(PARAM_KEYS)
    assert params["video"]["blocks"]["layers"]["self_attn"]["q_proj"]["kernel"].shape[0] == CFG.video.num_blocks
    assert "pos_embed" in params["motion"]


def _grads_of_motion_loss(cfg, params, batch, rows, latents, compiler_options=None):
    model = MotionWAM(cfg)

    def f(p):
        _, m = model.apply({"params": p}, latents, rows, batch, 2, jax.random.PRNGKey(1), 2, True,
                           method=MotionWAM.loss_from_latents)
        return m["motion_loss"], m

    return jax.jit(jax.grad(f, has_aux=True), compiler_options=compiler_options)(params)


def _absmax(tree):
    return max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(tree))


@pytest.mark.parametrize("detach", [False, True])
def test_motion_loss_gradient_reaches_video_unless_detached(env, detach, fast_cpu_compile):
    _, params, batch, rows, latents = env
    g, m = _grads_of_motion_loss(_with_wam(detach_video_features=detach), params, batch, rows, latents,
                                 fast_cpu_compile)
    assert np.isfinite(float(m["motion_loss"])) and float(m["motion_loss"]) > 0
    np.testing.assert_allclose(float(m["loss"]), float(m["motion_loss"]) + float(m["video_loss"]), rtol=1e-6)
    assert _absmax(g["motion"]) > 0
    assert _absmax(g["vae"]) == 0.0  # frozen VAE (latents given here; encode_frames stop-gradients)
    hook = CFG.video.hook_block
    layers = g["video"]["blocks"]["layers"]
    after = jax.tree.map(lambda x: x[hook + 1:], layers)
    assert _absmax(after) == 0.0  # blocks after the hook are not even computed
    if detach:
        assert _absmax(g["video"]) == 0.0 and _absmax(g["text"]) == 0.0  # exactly zero: stop-gradient
    else:
        upto = jax.tree.map(lambda x: x[: hook + 1], layers)
        assert _absmax(upto) > 0 and _absmax(g["video"]["x_embedder"]) > 0 and _absmax(g["text"]) > 0
        assert _absmax(g["video"]["final_layer"]) == 0.0  # the hooked pass has no output layer


def test_stage_losses(env):
    model, params, batch, rows, latents = env
    f = jax.jit(lambda p, b, stage: model.apply({"params": p}, latents, rows, b, stage, jax.random.PRNGKey(2), 1,
                                                True, method=MotionWAM.loss_from_latents), static_argnums=2)
    video_only = {"frames": batch["frames"]}
    l1, m1 = f(params, video_only, 1)  # stage 1 needs no motion keys
    assert set(m1) >= {"loss", "video_loss"} and "motion_loss" not in m1
    assert float(l1) == float(m1["video_loss"]) > 0
    with pytest.raises(KeyError, match="missing"):
        f(params, video_only, 2)
    with pytest.raises(ValueError, match="stage"):
        model.apply({"params": params}, latents, rows, batch, 4, jax.random.PRNGKey(2),
                    method=MotionWAM.loss_from_latents)


def _dots_with_operand(jaxpr, shape) -> int:
    """dot_generals (in nested jaxprs too) with an operand of ``shape``."""
    n = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general" and any(tuple(v.aval.shape) == shape for v in eqn.invars):
            n += 1
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            n += _dots_with_operand(sub, shape)
    return n


def test_stage2_loss_projects_the_text_once(env):
    """Both Video-DiT passes of a stage-2 loss read ONE text projection (its kernel meets one dot)."""
    model, params, batch, rows, latents = env
    kernel = params["video"]["crossattn_proj"]["kernel"].shape
    assert kernel == (CFG.video.text_embed_dim, CFG.video.crossattn_dim)
    jx = jax.make_jaxpr(lambda p: model.apply({"params": p}, latents, rows, batch, 2, jax.random.PRNGKey(2), 1,
                                              True, method=MotionWAM.loss_from_latents))(params)
    assert _dots_with_operand(jx.jaxpr, kernel) == 1


def test_sample_actions_fixed_seed(env):
    model, params, batch, rows, _ = env
    sample = jax.jit(lambda p, k: model.apply({"params": p}, batch["frames"][:, 0], batch["state"], rows,
                                              batch["embodiment_id"], k, method=MotionWAM.sample_actions))
    a = sample(params, jax.random.PRNGKey(11))
    b = sample(params, jax.random.PRNGKey(11))
    c = sample(params, jax.random.PRNGKey(12))
    assert a.shape == (B, CFG.motion.horizon, CFG.motion.action_dim) and np.isfinite(np.asarray(a)).all()
    np.testing.assert_array_equal(a, b)
    assert float(jnp.max(jnp.abs(a - c))) > 1e-3


def test_precomputed_time_conditioning_and_fused_qkv_same_chunk(env, fast_cpu_compile):
    """serving_time_conditioning (timestep embeddings + every AdaLN modulation of both DiTs, computed
    once at batch 1) and fuse_qkv (one q/k/v kernel per self-attention) give the same chunk as the
    training layout computing everything inside sample_actions, at batch B."""
    model, params, batch, rows, _ = env
    tc = serving_time_conditioning(CFG, params)
    n_video = CFG.video.hook_block + 1
    assert tc["video"]["block_mods"].shape == (n_video, 1, 3, 9 * CFG.video.model_channels)
    assert tc["motion"]["block_mods"].shape == (CFG.motion.num_inference_steps, CFG.motion.num_blocks, 1,
                                                2 * CFG.motion.width)
    sample = jax.jit(lambda p, t, k: model.apply({"params": p}, batch["frames"][:, 0], batch["state"], rows,
                                                 batch["embodiment_id"], k, time_cond=t,
                                                 method=MotionWAM.sample_actions),
                     compiler_options=fast_cpu_compile)
    key = jax.random.PRNGKey(11)
    np.testing.assert_allclose(sample(params, tc, key), sample(params, None, key), rtol=1e-5, atol=1e-5)
    # the constants are really used: modulations of another flow time change the chunk
    wrong = {**tc, "motion": jax.tree.map(lambda a: a[::-1], tc["motion"])}
    assert float(jnp.max(jnp.abs(sample(params, wrong, key) - sample(params, tc, key)))) > 1e-3
    with pytest.raises(ValueError, match="one-pass regime"):
        serving_time_conditioning(_with_wam(future_flow_steps=2), params)
    fused = fuse_qkv(params)
    sa = fused["video"]["blocks"]["layers"]["self_attn"]
    d = CFG.video.model_channels
    assert "q_proj" not in sa and sa["qkv_proj"]["kernel"].shape == (CFG.video.num_blocks, d, 3 * d)
    assert set(fused["motion"]["blocks_1"]["attn"]) == {"to_qkv", "to_out"}  # odd = self-attention
    assert "to_qkv" not in fused["motion"]["blocks_0"]["attn"]  # even = cross-attention, unchanged
    # + the prompts' cross-attention K/V cached per block (after wam.cache_text): the whole serving layout
    # (time_cond + fused q/k/v + text K/V) gives the same chunk
    c_cfg, c_params, ctx = cache_text(CFG, params, rows)
    kv = serving_text_kv(c_cfg, c_params, ctx)
    v = CFG.video
    assert kv[0].shape == (n_video, B, CFG.text.max_tokens, v.num_heads, v.model_channels // v.num_heads)
    c_model = MotionWAM(c_cfg)
    c_sample = jax.jit(lambda p, t, kv, k: c_model.apply({"params": p}, batch["frames"][:, 0], batch["state"], ctx,
                                                         batch["embodiment_id"], k, time_cond=t, text_kv=kv,
                                                         method=MotionWAM.sample_actions),
                       compiler_options=fast_cpu_compile)
    f_params = fuse_qkv(c_params)
    served = c_sample(f_params, tc, kv, key)
    np.testing.assert_allclose(served, sample(params, None, key), rtol=1e-5, atol=1e-5)
    swapped = tuple(a[:, ::-1] for a in kv)  # the other sample's prompt: the K/V are really read
    assert float(jnp.max(jnp.abs(c_sample(f_params, tc, swapped, key) - served))) > 1e-4


def test_cached_text_and_iterative_features(env):
    model, params, _, rows, latents = env
    cond = latents[:, :1]
    key = jax.random.PRNGKey(4)

    def feats(cfg, p, r):
        m = MotionWAM(cfg)
        return jax.jit(lambda p, r: m.apply({"params": p}, cond, r, key,
                                            method=lambda mod, c, r, k: mod.video_features(c, mod.text_embeddings(r), k))
                       )(p, r)

    f1 = feats(CFG, params, rows)
    L = 3 * (latents.shape[2] // 2) * (latents.shape[3] // 2)
    assert f1.shape == (B, L, CFG.video.model_channels)
    # text projection cached once per prompt: identical features
    c_cfg, c_params, ctx = cache_text(CFG, params, rows)
    assert "crossattn_proj" not in c_params["video"] and ctx.shape == (B, CFG.text.max_tokens, CFG.video.crossattn_dim)
    np.testing.assert_allclose(feats(c_cfg, c_params, ctx), f1, rtol=1e-5, atol=1e-5)
    # future_flow_steps = 2: one denoising pass first, then the hooked pass -> different features
    f2 = feats(_with_wam(future_flow_steps=2), params, rows)
    assert f2.shape == f1.shape and float(jnp.max(jnp.abs(f2 - f1))) > 1e-4
