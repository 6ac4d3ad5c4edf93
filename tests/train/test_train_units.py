"""Fast in-process checks of the optimizer, the rule table, FLOP counting, config plumbing and the
full-size (cosmos2b) train step traced on abstract inputs."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import AbstractMesh
from jax.sharding import PartitionSpec as P

from wam_jax import configs
from wam_jax.train import metrics, optim, sharding


def test_schedule_matches_hf_cosine_with_min_lr():
    peak, floor, warm, total = 1e-5, 5e-7, 100, 1000
    f = optim.warmup_cosine(peak, warm, total, floor)
    for s in (0, 1, 50, 99, 100, 101, 550, 999, 1000, 5000):
        if s < warm:
            want = peak * s / warm
        else:
            prog = min((s - warm) / (total - warm), 1.0)
            want = floor + (peak - floor) * 0.5 * (1 + math.cos(math.pi * prog))
        assert float(f(s)) == pytest.approx(want, rel=1e-5, abs=1e-12), s


def test_frozen_groups_have_no_state_and_no_update():
    cfg = configs.tiny()
    params = {"video": {"w": jnp.ones((4, 4))}, "motion": {"w": jnp.ones((4, 2)), "b": jnp.ones((2,))},
              "vae": {"w": jnp.ones((3, 3))}, "text": {}}
    tx1, sched1 = optim.make_optimizer(cfg.train, cfg.train.stage1, 1, params)
    st = tx1.init(params)
    shapes = [x.shape for x in jax.tree.leaves(st)]
    # Adam mu + nu for the 16 video entries only (plus scalar counts): no motion/vae moments in stage 1
    assert sorted(s for s in shapes if s) == [(4, 4), (4, 4)]
    assert set(sched1) == {"video"}
    g = jax.tree.map(jnp.ones_like, params)
    st2 = tx1.init(params)
    for _ in range(3):
        upd, st2 = tx1.update(g, st2, params)
    assert all(float(jnp.abs(u).max()) == 0 for u in jax.tree.leaves(upd["vae"]) + jax.tree.leaves(upd["motion"]))
    assert float(jnp.abs(upd["video"]["w"]).max()) > 0
    tx2, sched2 = optim.make_optimizer(cfg.train, cfg.train.stage2, 2, params)
    assert set(sched2) == {"video", "motion"}
    assert float(sched2["motion"](1)) == pytest.approx(cfg.train.motion_lr * 1 / cfg.train.stage2.warmup_steps)
    with pytest.raises(ValueError, match="unexpected top-level keys"):
        optim.param_labels({"video": {}, "bogus": {}}, 2)


def test_logical_rules_on_the_paper_mesh():
    mesh = AbstractMesh((16, 8, 1), sharding.MESH_AXES)
    spec = lambda names, shape: sharding.logical_to_spec(names, shape, mesh)  # noqa: E731
    assert spec(("embed", "mlp"), (2048, 8192)) == P("fsdp", None)
    assert spec(("mlp", "embed"), (8192, 2048)) == P(None, "fsdp")
    assert spec(("layers", "embed", "heads"), (28, 2048, 2048)) == P(None, "fsdp", None)
    assert spec(("lora", "adaln"), (256, 6144)) == P(None, "fsdp")
    assert spec(("text_embed", "cross_embed"), (100352, 1024)) == P("fsdp", None)
    assert spec((None, "heads"), (2048, 768)) == P(None, "fsdp")  # tensor=1: heads falls back to fsdp
    assert spec(("embed",), (2048,)) == P()  # vectors stay replicated
    assert spec(("embed", "mlp"), (2047, 8192)) == P(None, None)  # non-divisible dim -> replicated
    tmesh = AbstractMesh((2, 2, 2), sharding.MESH_AXES)
    assert sharding.logical_to_spec(("embed", "mlp"), (2048, 8192), tmesh) == P("fsdp", "tensor")


def test_mesh_shape_resolution_errors():
    assert sharding.resolve_mesh_shape(configs.MeshConfig(data=16, fsdp=-1), 128) == (16, 8, 1)
    with pytest.raises(ValueError, match="not divisible"):
        sharding.resolve_mesh_shape(configs.MeshConfig(data=3, fsdp=-1), 8)
    with pytest.raises(ValueError, match="uses 4 devices"):
        sharding.resolve_mesh_shape(configs.MeshConfig(data=2, fsdp=2), 8)
    with pytest.raises(ValueError, match="WAM_NUM_PROCESSES"):
        sharding.initialize_distributed({"WAM_COORDINATOR_ADDRESS": "localhost:1"})
    assert sharding.initialize_distributed({}) is False


def test_flop_count_of_the_full_size_video_pass():
    m = configs.cosmos2b().model
    assert metrics.video_tokens(m) == 3 * 14 * 14
    L, D, N = 588, 2048, 512
    per_block = (2 * L * D * 3 * D + 4 * L * L * D + 2 * L * D * D  # self-attention
                 + 2 * L * D * D + 4 * N * 1024 * D + 4 * L * N * D + 2 * L * D * D  # cross-attention
                 + 4 * L * D * 4 * D)  # MLP
    assert metrics.video_block_flops(m) == pytest.approx(per_block, rel=0.01)
    full = metrics.video_pass_flops(m)
    assert 28 * per_block < full < 28 * per_block * 1.02
    s1 = metrics.train_flops_per_sample(configs.cosmos2b(), 1)
    s2 = metrics.train_flops_per_sample(configs.cosmos2b(), 2)
    assert s1.feature_pass == 0 and s1.motion == 0
    # stage 2 adds the hooked pass (18 of 28 blocks, fwd+bwd; the text is projected once for both passes)
    # and the motion head
    assert s2.feature_pass == pytest.approx(3 * metrics.video_pass_flops(m, 18))
    assert s2.text == s1.text == 3 * metrics.text_projection_flops(m)
    assert s2.total > s1.total
    thr = metrics.throughput(2.0, 16, s2.total, 1, 989.4e12, 588)
    assert thr["mfu"] == pytest.approx(16 * s2.total / 2.0 / 989.4e12)
    assert metrics.peak_flops("NVIDIA H100 80GB HBM3") == 989.4e12 and metrics.peak_flops("cpu") is None


def test_jaxpr_flop_counter_on_known_ops_and_the_full_size_model():
    import jax
    import jax.numpy as jnp

    S = jax.ShapeDtypeStruct
    # conv: 2 x out elements x taps x in channels; dot: 2 x M x N x K; a scan counts its body per step
    conv = lambda x, w: jax.lax.conv_general_dilated(x, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))  # noqa: E731
    assert metrics.jaxpr_matmul_flops(conv, S((2, 8, 6, 4), jnp.float32), S((3, 3, 4, 5), jnp.float32)) \
        == 2 * (2 * 8 * 6 * 5) * 9 * 4
    scan = lambda a, b: jax.lax.scan(lambda c, _: (c @ b, None), a, None, length=3)[0]  # noqa: E731
    assert metrics.jaxpr_matmul_flops(scan, S((7, 5), jnp.float32), S((5, 5), jnp.float32)) == 3 * 2 * 7 * 5 * 5
    branches = lambda p, a: jax.lax.cond(p, lambda x: x @ x, lambda x: x, a)  # noqa: E731
    assert metrics.jaxpr_matmul_flops(branches, S((), jnp.bool_), S((4, 4), jnp.float32)) == 2 * 4 * 4 * 4

    # the analytic count of the full-size Video-DiT passes equals the count of the real model's jaxpr
    from wam_jax.models.video_dit import VideoDiT

    m = configs.cosmos2b().model
    t, h, w = metrics.latent_grid(m)
    args = (S((1, t, h, w, m.video.latent_channels), jnp.float32), S((1, t), jnp.float32), S((1, t), jnp.float32),
            S((1, m.text.max_tokens, m.video.text_embed_dim), jnp.bfloat16))
    model = VideoDiT(m.video)
    params = jax.eval_shape(lambda *a: model.init(jax.random.PRNGKey(0), *a), *args)
    full = metrics.jaxpr_matmul_flops(lambda p, *a: model.apply(p, *a), params, *args)
    assert full == pytest.approx(metrics.video_pass_flops(m) + metrics.text_projection_flops(m), rel=1e-6)
    hooked = metrics.jaxpr_matmul_flops(lambda p, *a: model.apply(p, *a, stop_after_block=m.video.hook_block),
                                        params, *args)
    assert hooked == pytest.approx(metrics.video_pass_flops(m, m.video.hook_block + 1)
                                   + metrics.text_projection_flops(m), rel=1e-6)
    # the frozen VAE encode of the 9-frame window costs about one Video-DiT pass (GPU cost analysis: ~0)
    assert 1.5e12 < metrics.vae_encode_flops(m) < 3e12


def test_hlo_collective_parser():
    hlo = """
  %ag = bf16[8,2048]{1,0} all-gather(bf16[1,2048]{1,0} %p), replica_groups={}
  %ar = (f32[4]{0}, f32[2,2]{1,0}) all-reduce-start(f32[4]{0} %a, f32[2,2]{1,0} %b), to_apply=%sum
  %rs = f32[16]{0} reduce-scatter(f32[128]{0} %c), dimensions={0}
  %x = f32[16]{0} add(f32[16]{0} %rs, f32[16]{0} %rs)
"""
    c = metrics.hlo_collectives(hlo)
    assert {k: c["all-gather"][k] for k in ("count", "bytes")} == {"count": 1, "bytes": 8 * 2048 * 2}
    assert {k: c["all-reduce"][k] for k in ("count", "bytes")} == {"count": 1, "bytes": (4 + 4) * 4}
    assert {k: c["reduce-scatter"][k] for k in ("count", "bytes")} == {"count": 1, "bytes": 64}
    assert c["all-gather"]["largest"] == [(8 * 2048 * 2, "bf16[8,2048]{1,0}")]
    assert "add" not in c


def test_ablation_presets_registered():
    import wam_jax.train  # noqa: F401

    a = configs.get_config("cosmos2b_wo_stage2")
    assert a.train.init_from == "runs/cosmos2b/stage1" and a.train.workdir == "runs/cosmos2b_wo_stage2/stage3"
    b = configs.get_config("cosmos2b_wo_stage1")
    assert b.train.init_from == "" and b.model == configs.cosmos2b().model
    assert np.isclose(b.train.video_lr, 1e-5)


class _LinearWAM:
    """A deterministic stand-in with MotionWAM's param groups and loss signature, to test the step's
    gradient accumulation and EMA machinery in-process (the system tests use the real MotionWAM)."""

    def __new__(cls):
        import flax.linen as nn

        class M(nn.Module):
            def setup(self):
                self.video = nn.Dense(8, name="video")
                self.motion = nn.Dense(66, name="motion")
                self.vae = nn.Dense(8, name="vae")
                self.text = nn.Embed(256, 8, name="text")

            def init_all(self, rng, batch, rows):
                return self.init(rng, batch, rows, 2, rng, 1, method=M.loss)

            def loss(self, batch, rows, stage, rng, repeats=1, deterministic=False):
                x = batch["frames"].astype(jnp.float32).mean(axis=(1, 2, 3))  # (B, 3)
                z = jax.lax.stop_gradient(self.vae(jnp.pad(x, ((0, 0), (0, 5)))))
                h = jnp.tanh(self.video(z + self.text(rows[:, 0])))
                a = self.motion(h)
                per = ((a - batch["actions"].mean(1)) ** 2).mean(-1) + (h ** 2).mean(-1)
                return per.mean(), {"h": jnp.abs(h).mean()}

        return M()


def test_grad_accumulation_and_ema_match_the_full_batch_step():
    import dataclasses

    from wam_jax.train.loop import Trainer, example_batch, select_batch

    cfg = configs.tiny()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, wam=dataclasses.replace(cfg.model.wam,
                                                                                             image_size=16)))
    mesh = sharding.make_mesh(configs.MeshConfig(data=1, fsdp=1), jax.devices()[:1])
    table = jnp.zeros((3, cfg.model.text.max_tokens), jnp.int32)
    batch = {k: jnp.asarray(v) for k, v in select_batch(example_batch(cfg, 4, 2), 2).items()}
    out = {}
    for accum, ema in ((1, 0.0), (2, 0.9)):  # EMA does not change the params, so one run checks both
        c = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, grad_accum=accum, ema_decay=ema))
        tr = Trainer(c, 2, mesh, jax.ShapeDtypeStruct(table.shape, table.dtype), model=_LinearWAM())
        st = tr.init(jax.random.PRNGKey(0))
        p0 = jax.tree.map(np.asarray, st.params)
        for s in range(3):
            st, m = tr.jitted(batch)(st, batch, jax.random.PRNGKey(s), table)
        out[(accum, ema)] = (st, m, p0)
    (s1, m1, p0), (s2, m2, _) = out[(1, 0.0)], out[(2, 0.9)]
    s3 = s2
    assert float(m1["loss"]) == pytest.approx(float(m2["loss"]), rel=1e-5)
    for a, b in zip(jax.tree.leaves(s1.params), jax.tree.leaves(s2.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(s1.params["vae"]["kernel"]), p0["vae"]["kernel"])  # frozen
    assert not np.array_equal(np.asarray(s1.params["video"]["kernel"]), p0["video"]["kernel"])
    assert s1.ema == {} and set(s3.ema) == {"video", "motion"}
    # EMA after 3 steps: 0.9^3 p0 + sum of (0.1 * 0.9^k) p_k  -> strictly between p0 and p3
    e, p3, q0 = (np.asarray(s3.ema["video"]["kernel"]), np.asarray(s3.params["video"]["kernel"]),
                 p0["video"]["kernel"])
    assert np.abs(e - q0).max() < np.abs(p3 - q0).max() and not np.array_equal(e, q0)


def test_init_with_another_param_prng_changes_only_the_param_numbers():
    """Trainer.init(param_prng_impl=...) (the benchmarks' fast-compiling init): same tree, shapes, dtypes,
    step and state.rng (so the step's own randomness is unchanged); other, still random, param values."""
    from wam_jax.train.loop import Trainer

    cfg = configs.tiny()
    mesh = sharding.make_mesh(configs.MeshConfig(data=1, fsdp=1), jax.devices()[:1])
    spec = jax.ShapeDtypeStruct((3, cfg.model.text.max_tokens), jnp.int32)
    tr = Trainer(cfg, 2, mesh, spec, model=_LinearWAM())
    a, b = tr.init(jax.random.PRNGKey(0)), tr.init(jax.random.PRNGKey(0), "unsafe_rbg")
    assert jax.tree.structure(a) == jax.tree.structure(b)
    assert [(x.shape, x.dtype) for x in jax.tree.leaves(a)] == [(x.shape, x.dtype) for x in jax.tree.leaves(b)]
    np.testing.assert_array_equal(np.asarray(a.rng), np.asarray(b.rng))
    assert int(a.step) == int(b.step) == 0
    ka, kb = np.asarray(a.params["video"]["kernel"]), np.asarray(b.params["video"]["kernel"])
    assert not np.array_equal(ka, kb) and np.isfinite(kb).all()
    assert 0.5 < kb.std() / ka.std() < 2.0  # the same initializer, drawn from other bits
    np.testing.assert_array_equal(np.asarray(b.params["video"]["bias"]), 0.0)  # zeros stay zeros
    c = tr.init(jax.random.PRNGKey(0), "unsafe_rbg")
    np.testing.assert_array_equal(np.asarray(c.params["video"]["kernel"]), kb)  # deterministic per key


def test_init_with_params_drawn_on_the_host_equals_the_device_init():
    """Trainer.init(params_on="host") (the benchmarks' init: the CPU backend draws the params, the state
    is built on the devices): the same state as the device init, leaf for leaf, for both PRNGs, with the
    state's shardings and the EMA seeded from the drawn params; a bad value is refused by name."""
    from wam_jax.train.loop import Trainer

    cfg = configs.tiny()
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, ema_decay=0.9))
    mesh = sharding.make_mesh(configs.MeshConfig(data=1, fsdp=1), jax.devices()[:1])
    spec = jax.ShapeDtypeStruct((3, cfg.model.text.max_tokens), jnp.int32)
    tr = Trainer(cfg, 2, mesh, spec, model=_LinearWAM())
    for impl in (None, "unsafe_rbg"):
        dev, host = tr.init(jax.random.PRNGKey(3), impl), tr.init(jax.random.PRNGKey(3), impl, params_on="host")
        assert jax.tree.structure(dev) == jax.tree.structure(host)
        for a, b, sh in zip(jax.tree.leaves(dev), jax.tree.leaves(host), jax.tree.leaves(tr.state_shardings),
                            strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            assert b.sharding.is_equivalent_to(sh, b.ndim)
        assert set(host.ema) == {"video", "motion"}
        np.testing.assert_array_equal(np.asarray(host.ema["video"]["kernel"]), np.asarray(host.params["video"]["kernel"]))
    with pytest.raises(ValueError, match="params_on='gpu'.*must be one of \\('device', 'host'\\)"):
        tr.init(jax.random.PRNGKey(0), params_on="gpu")


def test_init_from_checkpoint_skips_random_init_and_seeds_ema_with_loaded_params(tmp_path):
    """--train.init-from a checkpoint dir: params are the checkpoint's, step 0, and the EMA starts at the
    loaded params (not at a random init that the load then overwrites)."""
    import dataclasses

    from wam_jax.train.checkpoint import Checkpointer
    from wam_jax.train.loop import Trainer

    cfg = configs.tiny()
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, ema_decay=0.9))
    mesh = sharding.make_mesh(configs.MeshConfig(data=1, fsdp=1), jax.devices()[:1])
    table = jnp.zeros((3, cfg.model.text.max_tokens), jnp.int32)
    spec = jax.ShapeDtypeStruct(table.shape, table.dtype)
    src = Trainer(cfg, 2, mesh, spec, model=_LinearWAM())
    st = src.init(jax.random.PRNGKey(0))
    st = st.replace(params=jax.tree.map(lambda p: p + 1.0, st.params), step=jnp.asarray(7, jnp.int32))
    ck = Checkpointer(tmp_path / "s1", async_save=False)
    ck.save(7, st, meta={"stage": 1})
    ck.close()
    dst = Trainer(cfg, 3, mesh, spec, model=_LinearWAM())
    new = dst.init_from(str(tmp_path / "s1"), jax.random.PRNGKey(1))
    assert int(new.step) == 0
    for a, b in zip(jax.tree.leaves(new.params), jax.tree.leaves(st.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert set(new.ema) == {"video", "motion"}
    np.testing.assert_array_equal(np.asarray(new.ema["video"]["kernel"]), np.asarray(st.params["video"]["kernel"]))
    with pytest.raises(FileNotFoundError, match="init-from"):
        dst.init_from(str(tmp_path / "missing"), jax.random.PRNGKey(1))


@pytest.mark.parametrize("stage,residual,remat,fused", [
    (1, "float32", "full", False), (2, "float32", "full", False),
    (2, "compute", "full", False), (2, "float32", "dots+attn+lnstats", True)])
def test_full_size_train_step_traces(stage, residual, remat, fused):
    """The cosmos2b train step (abstract state and batch, nothing allocated) traces end to end: the next
    state has the input state's shapes and dtypes (the step donates it), the metrics are scalars
    (``fused``: video.fused_projections, whose params are the unfused layout's)."""
    import dataclasses

    from wam_jax.train.loop import Trainer, example_batch, select_batch
    from wam_jax.train.plan import table_spec

    cfg = configs.cosmos2b()
    video = dataclasses.replace(cfg.model.video, residual_dtype=residual, fused_projections=fused)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, video=video),
                              train=dataclasses.replace(cfg.train, remat=remat),
                              mesh=dataclasses.replace(cfg.mesh, data=1, fsdp=-1, tensor=1))
    mesh = sharding.make_mesh(cfg.mesh, jax.devices()[:1])
    tr = Trainer(cfg, stage, mesh, table_spec(cfg, 1))
    state = jax.eval_shape(tr.init, jax.random.PRNGKey(0))
    batch = {k: jax.ShapeDtypeStruct(v.shape, v.dtype)
             for k, v in select_batch(example_batch(cfg, 2, stage), stage).items()}
    new_state, m = jax.eval_shape(tr.jitted(batch), state, batch, jax.random.PRNGKey(1), table_spec(cfg, 1))
    same = jax.tree.map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype), state, new_state)
    assert all(jax.tree.leaves(same))
    assert m["loss"].shape == () and m["loss"].dtype == jnp.float32


def test_bench_sweep_without_the_autotune_cache_option_says_so_and_runs(tmp_path, monkeypatch, fast_cpu_compile):
    """An XLA that does not know the autotune-cache option: the sweep notes it in its errors (the
    option changes compile time only) and times the point without it; nothing else is dropped."""
    from wam_jax.train import bench

    monkeypatch.setattr(bench, "AUTOTUNE_CACHE_OPTION", "xla_gpu_no_such_autotune_cache_dir")
    # fast to compile on 2 cores (the init numbers and the emitted CPU code do not matter here): the unsafe_rbg
    # param init (63 -> 13 s) and the point's own options, XLA:CPU at LLVM -O0 (37 -> 11 s); were the
    # unknown option not dropped, it would reach this compile too and fail the point
    fast = dict(fast_cpu_compile)
    results, errors = bench.bench_sweep(configs.tiny(), 2, [("dots", 1, None, fast)], devices=jax.devices()[:1],
                                        steps=1, warmup=0, autotune_cache_dir=str(tmp_path), params_on="host",
                                        param_prng_impl="unsafe_rbg")
    (err,) = errors
    assert "autotune cache" in err and "not used" in err and "xla_gpu_no_such_autotune_cache_dir" in err
    (r,) = results
    assert r["autotune_cache_dir"] is None and r["init_params_on"] == "host" and np.isfinite(r["loss"])
    assert r["compiler_options"] == fast  # the point's own options were kept
