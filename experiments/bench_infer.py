"""Inference latency of one MotionWAM action chunk (batch 1), JAX vs a PyTorch/diffusers reference.

    WAM_SYSTEM_PYTHON=1 make bench-infer ARGS="--config cosmos2b --run.out $OUT/bench_infer.json"   # GPU
    python -m experiments.bench_infer --config tiny --run.iters 3 --run.warmup 1                    # CPU smoke

One chunk = one-frame VAE encode (224x224 -> 1x28x28x16) + the hooked Video-DiT pass (3 latent frames,
588 tokens, blocks 0..hook_block, pure-noise future latents) + 4 Euler steps of the Motion DiT -> (1, 16, 66).
Params are random (:func:`wam_jax.models.wam.random_init`: fan-in scaled normal), created on the device
in the compute dtype (no checkpoint, no host copy of 2B weights). Measured, each after warm-up (``--run.warmup``
calls and at least ``--run.warmup-s``), in ``--run.rounds`` interleaved rounds, timer stopped on ``block_until_ready``:

  * JAX stages, each its own jit: ``vae_encode``, ``video_hooked`` (text embedding + projection +
    blocks 0..k), ``motion_4steps`` (state token, video K/V, 4 velocity passes);
  * ``chunk``: the whole chunk as ONE jit (``MotionWAM.sample_actions``), prompt rows in;
  * ``chunk_cached_text``: the same with the prompt's text projection computed once per prompt
    (:func:`wam_jax.models.wam.cache_text`);
  * ``chunk_serving``: + Video-DiT block params sliced to blocks 0..hook_block once
    (:func:`wam_jax.models.wam.truncate_video_blocks`), the layout a policy server would hold;
  * ``chunk_serving_unrolled`` / ``video_hooked_unrolled`` (``--run.unroll``, default on): the same with
    the block scan unrolled (``video.scan_unroll``);
  * ``chunk_time_cond``: + the flow-time constants (timestep embeddings and every block's AdaLN
    modulation) computed once (:func:`wam_jax.models.wam.serving_time_conditioning`);
  * ``chunk_policy`` / ``motion_4steps_time_cond``: + one fused q/k/v kernel per self-attention
    (:func:`wam_jax.models.wam.fuse_qkv`) and the prompt's cross-attention K/V cached per block
    (:func:`wam_jax.models.wam.serving_text_kv`), and (``chunk_policy`` only, unless
    ``--run.no-serving-kernels``) ``Policy.create``'s kernel choices (:func:`wam_jax.models.wam.serving_kernels_config`:
    on GPU the VAE convs as GEMMs and the motion attention as XLA ops): what ``Policy.create`` compiles;
  * ``--run.profile-dir DIR``: a device trace of the fastest chunk variant, its busiest ops in the JSON;
  * the PyTorch reference in the same process: diffusers ``AutoencoderKLWan`` (one frame) +
    ``CosmosTransformer3DModel`` built with hook_block + 1 blocks (output = block-k activations) + a
    torch DiT-B head of the same shape (K/V cached across the 4 steps), bf16, eager and torch.compile.

  * ``policy`` (``--run.policy``, default on): ``Policy.infer`` (pack / compute / d2h) and the loopback
    WebSocket round trip, through :func:`experiments.bench_policy.run_policy_bench` in the same process.
  * ``--run.policy-chunk-only``: build, compile and time ``chunk_policy`` alone (no other variant);
  * ``--run.xla-flag-sets NAME=FLAGS[|ARGS] ...``: run ``chunk_policy`` once per flag set, each in its
    own process with ``XLA_FLAGS=FLAGS`` (XLA reads its flags once per process) and the extra
    command-line ``ARGS`` (e.g. ``--cfg.model.motion.attention xla``), and tabulate them (``base=`` = no
    extra flags); the subprocesses use the preset named by ``--config``.
Prints a table and writes JSON (median / p99 / mean ms, Hz, XLA FLOP counts, ratios) to ``--run.out``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
import traceback

import numpy as np

from wam_jax import configs
from wam_jax.trace_summary import profile_calls


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    out: str = "runs/bench_infer.json"
    iters: int = 50  # timed calls per measurement
    warmup: int = 5
    # the JAX stages are timed in this many interleaved rounds (iters split between them): a stage is not
    # charged for the machine's state at one moment (session 25: one program 12.7 ms in one process,
    # 10.1 ms in session 24's); each round's median is in the JSON ("round_medians_ms")
    rounds: int = 2
    warmup_s: float = 1.0  # and each stage's warm-up runs for at least this long (clocks settle)
    batch: int = 1
    seed: int = 0
    torch_ref: bool = True  # run the PyTorch/diffusers reference pipeline
    torch_compile: bool = True  # also time the torch.compile'd reference (GPU only)
    iterative_steps: int = 0  # >1: also time a chunk with wam.future_flow_steps = this (Cosmos-Policy-like)
    torch_compile_deadline_s: float = 300.0  # skip torch.compile when the run is older than this
    policy: bool = True  # also time Policy.infer and the WebSocket round trip (experiments.bench_policy)
    unroll: bool = True  # also time the serving chunk with the Video-DiT block scan unrolled
    quick: bool = False  # only the serving variants: vae_encode, *_unrolled, motion_4steps*, chunk_policy
    profile_dir: str = ""  # write a device trace of the fastest chunk variant here (+ top kernels in the JSON)
    policy_chunk_only: bool = False  # only chunk_policy (Policy.create's layout); for flag sweeps
    # chunk_policy with Policy.create's kernel choices (wam.serving_kernels_config: on GPU, GEMM VAE convs
    # and XLA motion attention); --run.no-serving-kernels keeps the config's (cuDNN convs and attention)
    serving_kernels: bool = True
    # also time chunk_policy_grouped: the same program with its params as ParamGroups arrays
    # (Policy(group_params=True)'s call; same-shape leaves stacked, unread ones dropped)
    grouped_params: bool = True
    # with --run.policy-chunk-only: also compile and time chunk_policy with the params tree (~80 s of
    # compile on an H100); --run.no-tree-chunk times the grouped program alone (a short device call)
    tree_chunk: bool = True
    xla_flag_sets: tuple[str, ...] = ()  # NAME=FLAGS[|ARGS] (parse_flag_set): chunk_policy, a subprocess each
    flag_set_timeout_s: float = 240.0  # per subprocess of --run.xla-flag-sets


def _stats(ms: list[float], dispatch_ms: list[float] | None = None) -> dict:
    a = np.asarray(ms, np.float64)
    med = float(np.median(a))
    out = {"median_ms": med, "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()),
           "min_ms": float(a.min()), "n": int(a.size), "hz": 1e3 / med}
    if dispatch_ms:
        out["dispatch_median_ms"] = float(np.median(dispatch_ms))
    return out


HELD_SUFFIX = "_held"  # a stage timed with each result kept alive during the next call (_time's hold_previous)


def _serving_chunk(stage: str) -> bool:
    """A whole-chunk stage timed as a serving loop runs it (the goal and the profile come from these;
    a held stage is only the A/B beside its twin)."""
    return stage.startswith("chunk") and not stage.endswith(HELD_SUFFIX)


def _time(fn, args, iters: int, warmup: int, sync, raw: bool = False, hold_previous: bool = False):
    """Median etc. of ``sync(fn(*args))``; ``dispatch_median_ms``: until ``fn`` returns (the host's
    argument handling and launch; the device may still be running). ``raw``: the two lists of ms.

    Each call's result is freed before the next call, as in a serving loop (the chunk is copied to the
    host and dropped). ``hold_previous`` keeps it alive during the next call instead (this loop before
    session 27): each result then gets another device address, and XLA re-records the program's CUDA
    graphs on every call. Measured in session 28 on an H100: the chunk 10.40 ms held against 9.15 ms
    released (dispatch 2.40 against 1.11 ms), one process, interleaved rounds."""
    for _ in range(warmup):
        sync(fn(*args))
    ms, dispatch = [], []
    held = None
    for _ in range(iters):
        t = time.perf_counter()
        out = fn(*args)
        dispatch.append((time.perf_counter() - t) * 1e3)
        sync(out)
        ms.append((time.perf_counter() - t) * 1e3)
        held = out if hold_previous else None
        del out
    del held
    return (ms, dispatch) if raw else _stats(ms, dispatch)


def _time_rounds(stages: dict, iters: int, warmup: int, rounds: int, sync, warmup_s: float = 0.0,
                 hold_previous: frozenset = frozenset()) -> dict:
    """:func:`_time` for every stage of ``stages`` (name -> (fn, args)), in ``rounds`` interleaved rounds
    of ``ceil(iters / rounds)`` calls each, after a warm-up of ``warmup`` calls and at least ``warmup_s``
    seconds per stage; the stages named in ``hold_previous`` keep each result alive during the next call.
    -> name -> stats over all its calls + ``round_medians_ms``."""
    if rounds < 1:
        raise ValueError(f"--run.rounds must be >= 1, got {rounds}")
    for fn, a in stages.values():
        t_end = time.perf_counter() + warmup_s
        n = 0
        while n < warmup or time.perf_counter() < t_end:
            sync(fn(*a))
            n += 1
    per_round = max(1, math.ceil(iters / rounds))
    ms: dict = {k: [] for k in stages}
    dispatch: dict = {k: [] for k in stages}
    round_medians: dict = {k: [] for k in stages}
    for _ in range(rounds):
        for name, (fn, a) in stages.items():
            r = _time(fn, a, per_round, 0, sync, raw=True, hold_previous=name in hold_previous)
            ms[name] += r[0]
            dispatch[name] += r[1]
            round_medians[name].append(float(np.median(r[0])))
    return {k: {**_stats(ms[k], dispatch[k]), "round_medians_ms": round_medians[k]} for k in stages}


def _flops(jitted, *args) -> float | None:
    """XLA's FLOP count of the lowered (not recompiled) computation; None when unavailable."""
    try:
        ca = jitted.lower(*args).cost_analysis()
        ca = ca[0] if isinstance(ca, list | tuple) else ca
        return float(ca.get("flops")) if ca and ca.get("flops") is not None else None
    except Exception:  # noqa: BLE001 - cost analysis is optional information
        return None


# ------------------------------------------------------------------------------------------ JAX
def _log(msg: str) -> None:
    print(f"[bench_infer {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def bench_jax(cfg, args: BenchArgs, partial: dict | None = None) -> dict:
    import jax
    import jax.numpy as jnp

    from wam_jax.models.wam import (
        MotionWAM,
        cache_text,
        dummy_batch,
        dummy_prompt_rows,
        fuse_qkv,
        random_init,
        serving_kernels_config,
        serving_text_kv,
        serving_time_conditioning,
        truncate_video_blocks,
        unrolled_video_config,
    )

    m = cfg.model
    dt = jnp.dtype(m.compute_dtype)
    model = MotionWAM(m)

    def policy_chunk_fn(c_cfg):
        """The chunk program Policy.create compiles: unrolled blocks, its kernel choices, precomputed
        time conditioning and text K/V (params in the fused-q/k/v layout)."""
        u_cfg = unrolled_video_config(c_cfg)
        p_model = MotionWAM(serving_kernels_config(u_cfg) if args.serving_kernels else u_cfg)
        return jax.jit(lambda p, t, kv, *a: p_model.apply({"params": p}, *a, time_cond=t, text_kv=kv,
                                                          method=MotionWAM.sample_actions))

    def grouped_call(f_chunk_p, p, t, kv, frame, state, ctx, eid, key):
        """chunk_policy with (params, time_cond, text K/V, prompt context) passed as ParamGroups arrays,
        as Policy(group_params=True) calls it: -> (jitted fn, its args, number of argument arrays)."""
        from wam_jax.serving.param_groups import ParamGroups, used_leaves

        body = f_chunk_p.__wrapped__ if hasattr(f_chunk_p, "__wrapped__") else f_chunk_p

        def fn(tree, frame, state, eid, key):
            p, t, kv, ctx = tree
            return body(p, t, kv, frame, state, ctx, eid, key)

        tree = (p, t, kv, ctx)
        groups = ParamGroups.of(tree, used=used_leaves(fn, tree, frame, state, eid, key))
        f_grouped = jax.jit(lambda arrays, *a: fn(groups.unpack(arrays), *a))
        return f_grouped, (groups.pack(tree), frame, state, eid, key), groups.num_arrays
    B = args.batch
    rs = np.random.default_rng(args.seed)
    hw = (m.wam.image_size, m.wam.image_size * m.wam.num_views)
    frame = jnp.asarray(rs.integers(0, 256, (B, *hw, 3), dtype=np.uint8))
    state = jnp.asarray(rs.uniform(-1, 1, (B, m.motion.state_dim)), jnp.float32)
    eid = jnp.zeros((B,), jnp.int32)
    rows0 = dummy_prompt_rows(m, B)
    if rows0.dtype == jnp.int32:
        rows = jnp.asarray(rs.integers(0, 256, rows0.shape), jnp.int32)
    else:
        rows = jax.random.normal(jax.random.PRNGKey(1), rows0.shape, jnp.float32).astype(rows0.dtype)
    key = jax.random.PRNGKey(args.seed)

    t0 = time.perf_counter()
    batch = jax.tree.map(jnp.asarray, dummy_batch(m, B, stage=2))
    params = random_init(model, jax.random.PRNGKey(args.seed), batch, rows, dt)
    jax.block_until_ready(params)
    res: dict = partial if partial is not None else {}
    res["serving_kernels"] = args.serving_kernels
    res["param_init_s"] = time.perf_counter() - t0
    _log(f"random params on device in {res['param_init_s']:.1f} s")
    n_params = sum(x.size for x in jax.tree.leaves(params))
    res["params_total"] = int(n_params)

    def app(method):
        return lambda p, *a: model.apply({"params": p}, *a, method=method)

    f_vae = jax.jit(app(lambda mod, f: mod.encode_frames(f[:, None])))
    f_video = jax.jit(app(lambda mod, c, r, k: mod.video_features(c, mod.text_embeddings(r), k)))
    f_motion = jax.jit(app(lambda mod, f, s, e, k: mod.motion.sample(mod.motion.context(s, f, e), k)))
    f_chunk = jax.jit(app(MotionWAM.sample_actions))
    sync = jax.block_until_ready

    compile_s: dict[str, float] = {}
    stages: dict[str, tuple] = {}

    def first_call(name, fn, *a):
        """Compile + run ``fn`` once (timed as its compile time) and register it as a timed stage."""
        t = time.perf_counter()
        out = sync(fn(*a))
        compile_s[name] = time.perf_counter() - t
        stages[name] = (fn, a)
        return out

    def max_diff(x, y) -> float:
        return float(jnp.max(jnp.abs(x.astype(jnp.float32) - y.astype(jnp.float32))))

    def add_grouped(f_chunk_p, chunk_f, *call_args):
        """Register chunk_policy_grouped (grouped_call) and check it gives chunk_policy's actions
        (``chunk_f``; None: chunk_policy was not run, only finiteness is checked)."""
        f_g, g_args, n_arrays = grouped_call(f_chunk_p, *call_args)
        res["grouped_params"] = {"arrays": n_arrays, "leaves": len(jax.tree.leaves(call_args[:3] + call_args[5:6]))}
        chunk_g = first_call("chunk_policy_grouped", f_g, *g_args)
        if not np.isfinite(np.asarray(chunk_g, np.float32)).all():
            raise RuntimeError("non-finite actions from the grouped random-param chunk")
        if chunk_f is not None:
            res["grouped_params"]["max_abs_diff"] = max_diff(chunk_g, chunk_f)
        # the same program timed with the previous result alive during each call (the loop before
        # session 27; see _time): the A/B that tells whether a new output address costs time
        stages["chunk_policy_grouped" + HELD_SUFFIX] = stages["chunk_policy_grouped"]
        _log(f"grouped params: {res['grouped_params']}")

    if args.policy_chunk_only:
        c_cfg, c_params, ctx = cache_text(m, params, rows)
        s_params = truncate_video_blocks(c_cfg, c_params)
        del params, c_params
        f_chunk_p = policy_chunk_fn(c_cfg)
        tc = serving_time_conditioning(c_cfg, s_params)
        text_kv = serving_text_kv(c_cfg, s_params, ctx)
        f_params = fuse_qkv(s_params)
        del s_params
        if not (args.tree_chunk or args.grouped_params):
            raise ValueError("--run.no-tree-chunk needs --run.grouped-params: nothing would be timed")
        chunk_f = None
        if args.tree_chunk:
            chunk_f = first_call("chunk_policy", f_chunk_p, f_params, tc, text_kv, frame, state, ctx, eid, key)
            if not np.isfinite(np.asarray(chunk_f, np.float32)).all():
                raise RuntimeError("non-finite actions from the random-param chunk; the benchmark would time garbage")
        if args.grouped_params:
            add_grouped(f_chunk_p, chunk_f, f_params, tc, text_kv, frame, state, ctx, eid, key)
        return _finish(res, stages, compile_s, args, sync)
    cond = first_call("vae_encode", f_vae, params, frame)
    # text projection cached once per prompt (exact; see wam.cache_text); blocks 0..hook_block sliced once
    c_cfg, c_params, ctx = cache_text(m, params, rows)
    s_params = truncate_video_blocks(c_cfg, c_params)
    u_model = MotionWAM(unrolled_video_config(c_cfg))
    if args.quick:
        f_video_u = jax.jit(lambda p, *a: u_model.apply(
            {"params": p}, *a, method=lambda mod, c, x, k: mod.video_features(c, x, k)))
        feats = first_call("video_hooked_unrolled", f_video_u, s_params, cond, ctx, key)
    else:
        feats = first_call("video_hooked", f_video, params, cond, rows, key)
    acts = first_call("motion_4steps", f_motion, params, feats, state, eid, key)
    if not np.isfinite(np.asarray(acts, np.float32)).all():
        raise RuntimeError("non-finite actions from the random-param chunk; the benchmark would time garbage")
    chunk_s = None
    if not args.quick:
        chunk = first_call("chunk", f_chunk, params, frame, state, rows, eid, key)
        res["shapes"] = {"cond_latent": list(cond.shape), "features": list(feats.shape), "actions": list(chunk.shape)}
        c_model = MotionWAM(c_cfg)
        f_chunk_c = jax.jit(lambda p, *a: c_model.apply({"params": p}, *a, method=MotionWAM.sample_actions))
        chunk_c = first_call("chunk_cached_text", f_chunk_c, c_params, frame, state, ctx, eid, key)
        res["cached_text_max_abs_diff"] = max_diff(chunk_c, chunk)
        # + Video-DiT block params sliced to 0..hook_block once (no per-call slice of the stacked params);
        # the same program as chunk_cached_text, so no compile time of its own
        chunk_s = sync(f_chunk_c(s_params, frame, state, ctx, eid, key))
        res["serving_max_abs_diff"] = max_diff(chunk_s, chunk)
        stages["chunk_serving"] = (f_chunk_c, (s_params, frame, state, ctx, eid, key))
    if args.unroll or args.quick:
        # the serving layout with the block scan fully unrolled
        f_chunk_u = jax.jit(lambda p, *a: u_model.apply({"params": p}, *a, method=MotionWAM.sample_actions))
        chunk_u = first_call("chunk_serving_unrolled", f_chunk_u, s_params, frame, state, ctx, eid, key)
        if chunk_s is not None:
            res["unrolled_max_abs_diff"] = max_diff(chunk_u, chunk_s)
        if not args.quick:
            f_video_u = jax.jit(lambda p, *a: u_model.apply(
                {"params": p}, *a, method=lambda mod, c, x, k: mod.video_features(c, x, k)))
            first_call("video_hooked_unrolled", f_video_u, s_params, cond, ctx, key)
        # + the flow-time constants computed once (wam.serving_time_conditioning): what Policy.create compiles
        tc = serving_time_conditioning(c_cfg, s_params)
        f_chunk_t = jax.jit(lambda p, t, kv, *a: u_model.apply({"params": p}, *a, time_cond=t, text_kv=kv,
                                                               method=MotionWAM.sample_actions))
        chunk_t = first_call("chunk_time_cond", f_chunk_t, s_params, tc, None, frame, state, ctx, eid, key)
        res["time_cond_max_abs_diff"] = max_diff(chunk_t, chunk_u)
        # + one fused q/k/v kernel per self-attention (wam.fuse_qkv) + the prompt's cross-attention K/V
        # cached (wam.serving_text_kv): what Policy.create compiles
        f_params = fuse_qkv(s_params)
        text_kv = serving_text_kv(c_cfg, s_params, ctx)
        f_chunk_p = policy_chunk_fn(c_cfg)
        chunk_f = first_call("chunk_policy", f_chunk_p, f_params, tc, text_kv, frame, state, ctx, eid, key)
        res["policy_layout_max_abs_diff"] = max_diff(chunk_f, chunk_u)
        if args.grouped_params:
            add_grouped(f_chunk_p, chunk_f, f_params, tc, text_kv, frame, state, ctx, eid, key)
        f_motion_t = jax.jit(lambda p, t, *a: u_model.apply(
            {"params": p}, *a, method=lambda mod, f, s, e, k: mod.motion.sample(mod.motion.context(s, f, e), k,
                                                                             time_cond=t["motion"])))
        first_call("motion_4steps_time_cond", f_motion_t, f_params, tc, feats, state, eid, key)
    if args.iterative_steps > 1:
        it_model = MotionWAM(dataclasses.replace(m, wam=dataclasses.replace(m.wam, future_flow_steps=args.iterative_steps)))
        f_it = jax.jit(lambda p, *a: it_model.apply({"params": p}, *a, method=MotionWAM.sample_actions))
        first_call(f"chunk_iterative_{args.iterative_steps}", f_it, params, frame, state, rows, eid, key)
    return _finish(res, stages, compile_s, args, sync)


def _finish(res: dict, stages: dict, compile_s: dict, args: BenchArgs, sync) -> dict:
    """Time every registered stage (+ XLA FLOPs, the profile of the fastest chunk, stage sums)."""
    res["compile_s"] = compile_s
    _log(f"compiled: {compile_s}")

    flops = {}
    held = frozenset(k for k in stages if k.endswith(HELD_SUFFIX))
    timing = _time_rounds(stages, args.iters, args.warmup, args.rounds, sync, args.warmup_s, held)
    res["timing"], res["xla_flops"] = timing, flops
    res["timing_rounds"] = args.rounds
    flops_of_fn: dict = {}  # a held stage is its twin's program: lowered once
    for name, (fn, a) in stages.items():
        rounds = " / ".join(f"{m:.3f}" for m in timing[name]["round_medians_ms"])
        _log(f"jax/{name}: median {timing[name]['median_ms']:.3f} ms (rounds {rounds})")
        if id(fn) not in flops_of_fn:
            flops_of_fn[id(fn)] = _flops(fn, *a)
        fl = flops_of_fn[id(fn)]
        if fl:
            flops[name] = fl
            timing[name]["tflop_per_s"] = fl / (timing[name]["median_ms"] * 1e-3) / 1e12
    res["timing"] = timing
    res["xla_flops"] = flops
    if args.profile_dir:
        best = min(timing, key=lambda k: timing[k]["median_ms"] if _serving_chunk(k) else math.inf)
        res["profile"] = profile_calls(stages[best], best, args.profile_dir, sync)
    parts = ("vae_encode", "video_hooked", "motion_4steps")
    if all(k in timing for k in parts):
        res["stage_sum_ms"] = sum(timing[k]["median_ms"] for k in parts)
    parts = ("vae_encode", "video_hooked_unrolled", "motion_4steps_time_cond")
    if all(k in timing for k in parts):
        res["policy_stage_sum_ms"] = sum(timing[k]["median_ms"] for k in parts)
    return res


# ----------------------------------------------------------------------------------------- torch
def _torch_head(torch, mcfg, video_dim: int, dtype, device):
    """A torch DiT-B motion head of the same shape (one embodiment slot gathered, K/V cached)."""
    nn = torch.nn
    F = torch.nn.functional
    D, Hd, heads = mcfg.width, mcfg.hidden_size, mcfg.num_heads

    def sinus(t, dim, flip, shift):
        half = dim // 2
        f = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - shift))
        a = t.float()[..., None] * f
        return torch.cat([a.cos(), a.sin()] if flip else [a.sin(), a.cos()], -1)

    class Block(nn.Module):
        def __init__(self, cross):
            super().__init__()
            self.cross = cross
            self.ada = nn.Linear(D, 2 * D)
            self.q, self.o = nn.Linear(D, D), nn.Linear(D, D)
            kv_in = video_dim if cross else D
            self.k, self.v = nn.Linear(kv_in, D), nn.Linear(kv_in, D)
            self.ff1, self.ff2 = nn.Linear(D, int(mcfg.mlp_ratio * D)), nn.Linear(int(mcfg.mlp_ratio * D), D)

        def kv(self, f):
            b, s, _ = f.shape
            return (self.k(f).view(b, s, heads, -1).transpose(1, 2), self.v(f).view(b, s, heads, -1).transpose(1, 2))

        def forward(self, x, temb, kv):
            scale, shift = self.ada(F.silu(temb)).chunk(2, -1)
            h = F.layer_norm(x, (D,), eps=1e-5) * (1 + scale[:, None]) + shift[:, None]
            b, n, _ = h.shape
            q = self.q(h).view(b, n, heads, -1).transpose(1, 2)
            k, v = kv if self.cross else self.kv(h)
            a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, D)
            x = x + self.o(a)
            return x + self.ff2(F.gelu(self.ff1(F.layer_norm(x, (D,), eps=1e-5)), approximate="tanh"))

    class Head(nn.Module):
        def __init__(self):
            super().__init__()
            self.s1, self.s2 = nn.Linear(mcfg.state_dim, Hd), nn.Linear(Hd, D)
            self.a1, self.a2, self.a3 = nn.Linear(mcfg.action_dim, D), nn.Linear(2 * D, D), nn.Linear(D, D)
            self.pos = nn.Parameter(torch.randn(mcfg.max_seq_len, D) * 0.02)
            self.t1, self.t2 = nn.Linear(256, D), nn.Linear(D, D)
            self.blocks = nn.ModuleList([Block(i % 2 == 0) for i in range(mcfg.num_blocks)])
            self.norm_out, self.proj = nn.Linear(D, 2 * D), nn.Linear(D, Hd)
            self.d1, self.d2 = nn.Linear(Hd, Hd), nn.Linear(Hd, mcfg.action_dim)

        def forward(self, feats, state, noise):
            H = mcfg.horizon
            s = self.s2(F.relu(self.s1(state[:, None])))
            kvs = [blk.kv(feats) if blk.cross else None for blk in self.blocks]
            x_a = noise
            n = mcfg.num_inference_steps
            for i in range(n):
                t = torch.full((noise.shape[0],), 1.0 - i / n, device=noise.device)
                bucket = torch.floor(t * mcfg.num_timestep_buckets)
                temb = self.t2(F.silu(self.t1(sinus(bucket, 256, True, 1.0).to(dtype))))
                a = self.a1(x_a.to(dtype))
                tau = sinus(bucket, D, False, 0.0).to(dtype)[:, None].expand(-1, H, -1)
                a = self.a3(F.silu(self.a2(torch.cat([a, tau], -1)))) + self.pos[:H]
                x = torch.cat([s, a], 1)
                for blk, kv in zip(self.blocks, kvs, strict=True):
                    x = blk(x, temb, kv)
                shift, scale = self.norm_out(F.silu(temb)).chunk(2, -1)
                x = F.layer_norm(x, (D,), eps=1e-6) * (1 + scale[:, None]) + shift[:, None]
                v = self.d2(F.relu(self.d1(self.proj(x[:, -H:]))))
                x_a = x_a - v.float() / n
            return x_a

    return Head().to(device=device, dtype=dtype).eval()


def bench_torch(cfg, args: BenchArgs, deadline: float) -> dict:
    """Reference pipeline in PyTorch (diffusers 0.42.1 modules + a torch DiT-B head)."""
    import torch
    from diffusers import AutoencoderKLWan, CosmosTransformer3DModel

    m = cfg.model
    v, vae_c, w = m.video, m.vae, m.wam
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    dtype = torch.bfloat16 if m.compute_dtype == "bfloat16" else torch.float32
    B = args.batch
    res: dict = {"device": torch.cuda.get_device_name() if dev == "cuda" else "cpu", "torch": torch.__version__,
                 "dtype": str(dtype)}
    import diffusers

    res["diffusers"] = diffusers.__version__
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    with torch.device(dev):
        tr = CosmosTransformer3DModel(
            # 16 latent + condition-mask + padding-mask channels; the zero padding channel is concatenated
            # here (concat_padding_mask=False) so diffusers needs no torchvision resize: same compute.
            in_channels=v.latent_channels + 2, out_channels=v.latent_channels, num_attention_heads=v.num_heads,
            attention_head_dim=v.model_channels // v.num_heads, num_layers=v.hook_block + 1,  # truncated at the hook
            mlp_ratio=v.mlp_ratio, text_embed_dim=v.crossattn_dim, adaln_lora_dim=v.adaln_lora_dim,
            max_size=(v.max_latent_frames, v.max_patches_hw * v.patch_spatial, v.max_patches_hw * v.patch_spatial),
            patch_size=(v.patch_temporal, v.patch_spatial, v.patch_spatial),
            rope_scale=(v.rope_t_extrapolation, v.rope_h_extrapolation, v.rope_w_extrapolation),
            concat_padding_mask=False, extra_pos_embed_type=None, use_crossattn_projection=v.use_crossattn_projection,
            crossattn_proj_in_channels=v.text_embed_dim, encoder_hidden_states_channels=v.crossattn_dim,
        )
        vae = AutoencoderKLWan(base_dim=vae_c.base_dim, z_dim=vae_c.z_dim, dim_mult=list(vae_c.dim_mult),
                               num_res_blocks=vae_c.num_res_blocks, temperal_downsample=list(vae_c.temporal_downsample),
                               latents_mean=list(vae_c.latents_mean), latents_std=list(vae_c.latents_std))

    class PassNorm(torch.nn.Module):
        def forward(self, x, *a, **k):
            return x

    tr.norm_out, tr.proj_out = PassNorm(), torch.nn.Identity()  # the output is the block-k activations
    tr = tr.to(dtype).eval()
    vae = vae.to(dtype).eval()
    head = _torch_head(torch, m.motion, v.model_channels, dtype, dev)
    res["init_s"] = time.perf_counter() - t0
    res["params"] = {"transformer_hooked": sum(p.numel() for p in tr.parameters()),
                     "vae": sum(p.numel() for p in vae.parameters()), "head_one_slot": sum(p.numel() for p in head.parameters())}

    hw = (w.image_size, w.image_size * w.num_views)
    h, wl = hw[0] // 8, hw[1] // 8
    T = 1 + (w.num_frames - 1) // 4
    p, pt = v.patch_spatial, v.patch_temporal
    mean = torch.tensor(vae_c.latents_mean, device=dev, dtype=torch.float32).view(1, -1, 1, 1, 1)
    std = torch.tensor(vae_c.latents_std, device=dev, dtype=torch.float32).view(1, -1, 1, 1, 1)
    frame = torch.randint(0, 256, (B, *hw, 3), dtype=torch.uint8, device=dev)
    state = torch.rand(B, m.motion.state_dim, device=dev, dtype=dtype) * 2 - 1
    text = torch.randn(B, m.text.max_tokens, v.text_embed_dim if v.use_crossattn_projection else v.crossattn_dim,
                       device=dev, dtype=dtype)
    cond_mask = torch.zeros(B, 2, T, h, wl, device=dev, dtype=dtype)  # [condition mask, padding mask]
    cond_mask[:, 0, 0] = 1
    timestep = torch.full((B, 1, T, 1, 1), w.feature_sigma, device=dev, dtype=torch.float32)
    timestep[:, :, 0] = w.cond_frame_time
    inv = (0, 2, 4, 6, 5, 7, 3, 1)  # inverse of diffusers' unpatchify permutation

    def encode(fr):
        x = (fr.permute(0, 3, 1, 2)[:, :, None].to(torch.float32) / 127.5 - 1.0).to(dtype)
        z = vae.encode(x).latent_dist.mode().float()
        return ((z - mean) / std).to(dtype)

    def video(cond):
        noise = torch.randn(B, v.latent_channels, T - 1, h, wl, device=dev, dtype=dtype)
        hs = torch.cat([cond, noise], 2)
        out = tr(hs, timestep, text, condition_mask=cond_mask, return_dict=False)[0]
        # (B, C/(p*p*pt), T, H, W) view of the activations -> tokens (B, T*H/p*W/p, D)
        x = out.view(B, -1, T // pt, pt, h // p, p, wl // p, p).permute(*inv)
        return x.reshape(B, (T // pt) * (h // p) * (wl // p), v.model_channels)

    def motion(feats):
        noise = torch.randn(B, m.motion.horizon, m.motion.action_dim, device=dev, dtype=torch.float32)
        return head(feats, state, noise)

    def chunk(fr):
        return motion(video(encode(fr)))

    sync = (lambda x: torch.cuda.synchronize()) if dev == "cuda" else (lambda x: None)
    timing = {}
    with torch.inference_mode():
        cond = encode(frame)
        feats = video(cond)
        res["shapes"] = {"cond_latent": list(cond.shape), "features": list(feats.shape)}
        fns = {"vae_encode": (encode, (frame,)), "video_hooked": (video, (cond,)), "motion_4steps": (motion, (feats,)),
               "chunk": (chunk, (frame,))}
        iters = min(args.iters, 20)  # eager torch is slow; its spread is small next to the JAX/torch gap
        for name, (fn, a) in fns.items():
            timing[f"eager/{name}"] = _time(fn, a, iters, min(args.warmup, 3), sync)
            _log(f"torch/eager/{name}: median {timing[f'eager/{name}']['median_ms']:.3f} ms")
        if args.torch_compile and dev == "cuda":
            for name, fn_src in (("chunk", chunk),):  # one compile of the whole chunk (compile time is device time)
                if time.perf_counter() > deadline:
                    timing[f"compile/{name}"] = {"skipped": "time budget"}
                    continue
                try:
                    t = time.perf_counter()
                    fn = torch.compile(fn_src)
                    a = fns[name][1]
                    for _ in range(2):
                        sync(fn(*a))
                    cs = time.perf_counter() - t
                    timing[f"compile/{name}"] = {**_time(fn, a, iters, 3, sync), "compile_s": cs}
                except Exception as e:  # noqa: BLE001 - report the failure, keep the eager numbers
                    timing[f"compile/{name}"] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
    res["timing"] = timing
    return res


# ------------------------------------------------------------------------------------------ main
def _print(res: dict) -> None:
    print(f"\ninference benchmark: config={res['config']} device={res['device']} batch={res['batch']} "
          f"dtype={res['compute_dtype']}")
    print(f"{'measurement':<40}{'median ms':>11}{'p99 ms':>10}{'Hz':>10}{'TFLOP/s':>10}{'dispatch ms':>13}")
    for name, r in res.get("jax", {}).get("timing", {}).items():
        print(f"{'jax/' + name:<40}{r['median_ms']:>11.3f}{r['p99_ms']:>10.3f}{r['hz']:>10.1f}"
              f"{r.get('tflop_per_s', float('nan')):>10.1f}{r.get('dispatch_median_ms', float('nan')):>13.3f}")
    for name, r in res.get("torch", {}).get("timing", {}).items():
        if "median_ms" in r:
            print(f"{'torch/' + name:<40}{r['median_ms']:>11.3f}{r['p99_ms']:>10.3f}{r['hz']:>10.1f}")
        else:
            print(f"{'torch/' + name:<40}  {r}")
    for k, val in res.get("ratios", {}).items():
        print(f"ratio {k}: {val:.2f}x")
    prof = res.get("jax", {}).get("profile")
    for th in (prof or {}).get("threads", [])[:4]:
        print(f"profile of jax/{prof['stage']}, lane {th['lane']}: busy {th['busy_ms_per_call']:.2f} ms/call, "
              f"{th['events_per_call']:.0f} events/call; top (ms/call, count/call):")
        for r in th["top_ops"][:12]:
            print(f"| {r['ms_per_call']:8.3f} {r['count_per_call']:6.0f}  {r['name'][:100]}")
    gaps = (prof or {}).get("gaps")
    if gaps:
        print(f"busiest lane: span {gaps['span_ms_per_call']:.2f} ms/call, idle between kernels "
              f"{gaps['idle_ms_per_call']:.2f} ms/call over {gaps['calls_found']} calls; gaps/call "
              f"{gaps['gap_histogram_per_call']}")
    if (prof or {}).get("by_scope"):
        from wam_jax.trace_summary import format_scope_breakdown

        print("\n".join(format_scope_breakdown(prof["by_scope"], 16)))
    for r in (prof or {}).get("host", [])[:8]:
        print(f"| host {r['ms_per_call']:8.3f} ms/call {r['count_per_call']:6.1f}x  {r['name'][:90]}")
    if "goal" in res:
        print(res["goal"])


def run(cfg, args: BenchArgs) -> dict:
    import jax

    # torch.compile is skipped once this many seconds have passed since the start (compile = device time)
    deadline = time.perf_counter() + args.torch_compile_deadline_s
    res: dict = {"config": cfg.name, "device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
                 "jax": jax.__version__, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                 "batch": args.batch, "compute_dtype": cfg.model.compute_dtype, "command": " ".join(sys.argv)}

    def dump():
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(res, f, indent=2)

    import signal

    def on_term(signum, frame):  # `timeout` sends SIGTERM: keep what was measured so far
        res["terminated"] = f"signal {signum} before the run finished"
        dump()
        sys.exit(124)

    signal.signal(signal.SIGTERM, on_term)
    try:
        res["jax"] = {}
        bench_jax(cfg, args, res["jax"])
    except Exception as e:  # noqa: BLE001 - retry once with portable attention, and say so
        if cfg.model.video.attention == "xla" and cfg.model.motion.attention == "xla":
            raise
        res["jax_error"] = (f"attention video={cfg.model.video.attention!r} motion={cfg.model.motion.attention!r}: "
                            f"{type(e).__name__}: {str(e)[:1500]}")
        print(res["jax_error"], flush=True)
        video = dataclasses.replace(cfg.model.video, attention="xla")
        motion = dataclasses.replace(cfg.model.motion, attention="xla")
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, video=video, motion=motion))
        res["jax"] = bench_jax(cfg, args)
        res["jax"]["attention_fallback"] = "xla"
    dump()
    if args.policy:
        try:
            from experiments.bench_policy import BenchArgs as PolicyArgs
            from experiments.bench_policy import run_policy_bench

            _log("Policy.infer + WebSocket (experiments.bench_policy)")
            res["policy"] = run_policy_bench(cfg, None, PolicyArgs(iters=args.iters, warmup=3, max_batch=1))
        except Exception as e:  # noqa: BLE001 - the chunk numbers stand on their own; say why this failed
            res["policy"] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:]}
        dump()
    if args.torch_ref:
        try:
            res["torch"] = bench_torch(cfg, args, deadline)
        except Exception as e:  # noqa: BLE001 - the JAX numbers stand on their own; say why torch failed
            res["torch"] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:]}
    jt = res["jax"]["timing"]
    tt = res.get("torch", {}).get("timing", {})
    ratios = {}
    for tname in ("eager/chunk", "compile/chunk"):
        if "median_ms" in tt.get(tname, {}):
            ratios[f"torch_{tname.replace('/', '_')}_over_jax_chunk"] = tt[tname]["median_ms"] / jt["chunk"]["median_ms"]
    res["ratios"] = ratios
    best = min(v["median_ms"] for k, v in jt.items() if _serving_chunk(k) and "iterative" not in k)
    if cfg.name != "cosmos2b" or res["backend"] != "gpu":
        verdict = "n/a (the goal is for cosmos2b on one H100)"
    elif "H100" not in str(res["device"]):  # the goal names its card; an H200 has faster HBM
        verdict = f"not judged ({'under' if best <= 10.0 else 'over'} 10 ms here; the goal is on an H100)"
    else:
        verdict = "MET" if best <= 10.0 else "MISSED"
    res["goal"] = (f"goal >= 100 Hz (10 ms) per chunk: {verdict} "
                   f"(best JAX chunk {best:.2f} ms = {1e3 / best:.1f} Hz on {res['device']})")
    dump()
    _print(res)
    return res


def parse_flag_set(item: str) -> tuple[str, str, str]:
    """``NAME=FLAGS`` or ``NAME=FLAGS|ARGS`` -> (name, XLA flags, extra command-line args). FLAGS may be
    empty, and may join several flags with ``;`` (a device script word-splits its FLAG_SETS on spaces);
    ARGS likewise joins its words with ``;`` or spaces."""
    name, sep, rest = item.partition("=")
    flags, _, extra = rest.partition("|")
    if not sep or not name:
        raise ValueError(f"--run.xla-flag-sets entry {item!r} must be NAME=FLAGS or NAME=FLAGS|ARGS (FLAGS may "
                         "be empty or several flags joined by ';'; ARGS are extra command-line args, e.g. "
                         "--cfg.model.motion.attention xla)")
    return name, " ".join(f for f in flags.split(";") if f), " ".join(a for a in extra.split(";") if a)


def run_flag_sets(preset: str, args: BenchArgs) -> dict:
    """``chunk_policy`` of ``preset`` once per ``NAME=FLAGS`` in ``args.xla_flag_sets``, each in its own
    process with those ``XLA_FLAGS`` (appended to the inherited ones); JAX is never imported here, so the
    parent holds no device memory. Returns (and writes to ``args.out``) {name: flags, timing, compile}."""
    import subprocess
    import tempfile

    res: dict = {"config": preset, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                 "command": " ".join(sys.argv), "flag_sets": {}}
    tmp = tempfile.mkdtemp(prefix="xla_flag_sets_")
    for item in args.xla_flag_sets:
        name, flags, extra = parse_flag_set(item)
        out = os.path.join(tmp, f"{name}.json")
        cmd = [sys.executable, "-m", "experiments.bench_infer", "--config", preset, "--run.policy-chunk-only",
               "--run.no-policy", "--run.no-torch-ref", "--run.iters", str(args.iters), "--run.warmup",
               str(args.warmup), "--run.out", out, *extra.split()]
        env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()}
        _log(f"flag set {name!r}: XLA_FLAGS={env['XLA_FLAGS']!r}")
        entry: dict = {"xla_flags": env["XLA_FLAGS"], "extra_args": extra.strip()}
        t = time.perf_counter()
        try:
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.flag_set_timeout_s)
            entry["rc"] = p.returncode
            if p.returncode:
                entry["stderr_tail"] = p.stderr[-1500:]
        except subprocess.TimeoutExpired:
            entry["rc"] = "timeout"
        entry["wall_s"] = time.perf_counter() - t
        if os.path.exists(out):
            with open(out) as f:
                sub = json.load(f)
            jx = sub.get("jax", {})
            entry["timing"] = jx.get("timing", {}).get("chunk_policy")
            entry["compile_s"] = jx.get("compile_s", {}).get("chunk_policy")
            if "chunk_policy_grouped" in jx.get("timing", {}):  # the same program on ParamGroups arrays
                entry["grouped"] = {"timing": jx["timing"]["chunk_policy_grouped"],
                                    "compile_s": jx.get("compile_s", {}).get("chunk_policy_grouped"),
                                    **jx.get("grouped_params", {})}
            entry["device"] = sub.get("device")
        res["flag_sets"][name] = entry
        med = (entry.get("timing") or {}).get("median_ms")
        _log(f"flag set {name!r}: rc {entry['rc']}, chunk_policy median {med} ms, wall {entry['wall_s']:.0f} s")
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(res, f, indent=2)
    print(f"\n{'flag set':<16}{'median ms':>11}{'p99 ms':>10}{'Hz':>9}{'dispatch ms':>13}{'compile s':>11}  XLA_FLAGS")
    for name, e in res["flag_sets"].items():
        failed = "" if e["rc"] == 0 else f"  (rc {e['rc']})"
        rows = [(name, e.get("timing") or {}, e.get("compile_s"))]
        if "grouped" in e:
            rows.append((f"{name}+grouped", e["grouped"]["timing"], e["grouped"].get("compile_s")))
        for label, tm, comp in rows:
            print(f"{label:<16}{tm.get('median_ms', float('nan')):>11.3f}{tm.get('p99_ms', float('nan')):>10.3f}"
                  f"{tm.get('hz', float('nan')):>9.1f}{tm.get('dispatch_median_ms', float('nan')):>13.3f}"
                  f"{comp or float('nan'):>11.1f}  {e['xla_flags']} {e['extra_args']}{failed}")
    return res


@dataclasses.dataclass(frozen=True)
class _Args:
    cfg: configs.Config
    run: BenchArgs


def main(argv=None) -> None:
    # JAX and torch share the GPU in this process: leave torch room (JAX's default preallocates 75%).
    os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.5")
    import tyro

    from wam_jax import cli

    # module-level _Args (cli.parse_with_extra's locally defined dataclass does not resolve its postponed
    # annotations under tyro)
    name, rest = cli.split_preset(sys.argv[1:] if argv is None else list(argv), "cosmos2b")
    args = tyro.cli(_Args, default=_Args(configs.get_config(name), BenchArgs()), args=rest,
                    description="MotionWAM chunk-inference latency benchmark (JAX vs PyTorch). "
                                "--config NAME picks the preset (default cosmos2b).")
    if args.run.xla_flag_sets:
        run_flag_sets(name, args.run)
        return
    print(f"# resolved config (preset {name!r})\n{configs.to_json(args.cfg)}", flush=True)
    run(args.cfg, args.run)


if __name__ == "__main__":
    main()
