"""Timing of the real sharded train step (used by ``make bench-train`` and ``make bench-scaling``).

:func:`bench_step` materialises the state (random init) on the given devices, compiles the stage's step
for a per-device batch, runs ``warmup`` + ``steps`` steps on a fixed random batch (data loading is not
part of the measurement: ``make bench-data`` measures the pipeline), each waited for
(``block_until_ready``; their median is ``step_time_sync_s``), then ``steps`` more dispatched back to
back as the training loop runs them (``step_time_s``). It reports those, samples/s, tokens/s, MFU
against the card's peak (from ``step_time_s``), the compiler's memory analysis and the device's peak
memory.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wam_jax import configs
from wam_jax.train import metrics, sharding

GiB = float(1 << 30)


AUTOTUNE_CACHE_OPTION = "xla_gpu_per_fusion_autotune_cache_dir"


def device_peak_bytes(devices) -> list[float]:
    out = []
    for d in devices:
        try:
            s = d.memory_stats() or {}
        except Exception:  # noqa: BLE001 - CPU devices have no stats
            s = {}
        out.append(float(s.get("peak_bytes_in_use", float("nan"))))
    return out


def device_capacity_bytes(device) -> float:
    try:
        s = device.memory_stats() or {}
    except Exception:  # noqa: BLE001
        s = {}
    return float(s.get("bytes_limit", float("nan")))


def bench_step(cfg: configs.Config, stage: int, per_device_batch: int, *, devices=None, data: int = 1,
               steps: int = 5, warmup: int = 2, vae_flops: float | None = None) -> dict[str, Any]:
    """Compile and time the stage's train step on ``devices`` (mesh data x fsdp, fsdp = rest)."""
    return bench_sweep(cfg, stage, [(cfg.train.remat, per_device_batch)], devices=devices, data=data,
                       steps=steps, warmup=warmup, vae_flops=vae_flops, raise_errors=True)[0][0]


def bench_sweep(cfg: configs.Config, stage: int, points: list[tuple], *, devices=None, data: int = 1,
                steps: int = 5, warmup: int = 2, vae_flops: float | None = None,
                raise_errors: bool = False, on_result=None,
                trace_dir: str | None = None,
                param_prng_impl: str | None = None,
                params_on: str = "device",
                autotune_cache_dir: str | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """Time the step at each ``(remat, per_device_batch[, video_overrides[, compiler_options]])`` point
    (``video_overrides``: the point's ``VideoDiTConfig`` fields, e.g. ``{"residual_dtype": "compute",
    "fused_projections": True}``, None = the config's; ``compiler_options``:
    a dict of XLA debug options for this point's compile only, e.g.
    ``{"xla_gpu_enable_dynamic_slice_fusion": True}``, so flag A/Bs share one process and one state)
    with ONE initialised state.

    The state (params, optimizer state, EMA) does not depend on the remat policy or the batch, so it is
    initialised once (at full size the init is minutes of device time) and carried from point to point:
    each step donates it and returns the next one. A point that fails (e.g. out of memory) is an entry
    in the returned error list and the sweep goes on (``raise_errors`` re-raises instead).
    ``device_peak_gib`` is the process-wide peak so far; ``compiled_*_gib`` is the point's own.
    ``step_time_s`` (and the throughput / MFU from it): ``steps`` steps dispatched back to back, as the
    training loop runs them; ``step_time_sync_s``: the median step when each is waited for before the
    next is dispatched (up to session 17 the reported step time), so ``sync_overhead_s`` is the host
    time per step that the device sat idle.
    ``trace_dir``: also trace two steps of each point (``wam_jax.trace_summary``) into
    ``trace_dir/NAME`` (NAME = ``REMAT_BATCH[_MODEL][_oN]``, "+" in REMAT spelt "-"; MODEL = the overridden
    residual dtype and/or "fusedproj", joined by "-"; N = the point's index when it has compiler
    options) and add the summary (busiest ops, idle gaps) as ``result["profile"]``.
    ``param_prng_impl``: see :meth:`Trainer.init` (e.g. ``"unsafe_rbg"``: other init numbers, a much
    shorter init compile on a CPU; the step's program and its RNG are unchanged); ``params_on``: "host" draws
    the params with the CPU backend and copies them over (:meth:`Trainer.init`: at full size minutes
    less of device time than "device"). ``autotune_cache_dir``: XLA's per-fusion autotune cache
    (``xla_gpu_per_fusion_autotune_cache_dir``) for every point's compile, so a point reuses the GEMM and
    fusion autotuning of the points before it (the same kernels at the same batch) instead of redoing
    it; it changes compile time only. An XLA that does not know the option is reported in the errors
    and the sweep runs without it.
    """
    from wam_jax.train.loop import Trainer

    devices = list(jax.devices() if devices is None else devices)
    mesh_cfg = dataclasses.replace(cfg.mesh, data=data, fsdp=-1, tensor=1)
    cfg = dataclasses.replace(cfg, mesh=mesh_cfg)
    mesh = sharding.make_mesh(mesh_cfg, devices)
    state, init_s = None, float("nan")
    results, errors = [], []
    shared_options = {}
    if autotune_cache_dir:
        shared_options = {AUTOTUNE_CACHE_OPTION: os.path.abspath(autotune_cache_dir)}
        try:  # once, on a trivial program: an unknown option would otherwise fail every point
            jax.jit(lambda x: x + 1).lower(jnp.float32(0)).compile(compiler_options=shared_options)
        except Exception as e:  # noqa: BLE001 - compile time only: the sweep goes on without it
            errors.append(f"autotune cache {autotune_cache_dir!r} not used: {type(e).__name__}: {str(e)[:200]}")
            print("NOTE", errors[-1], flush=True)
            shared_options = {}
    for index, point in enumerate(points):
        remat, b, video_overrides, options = (*point, None, None)[:4]
        video_overrides = dict(video_overrides or {})
        video = dataclasses.replace(cfg.model.video, **video_overrides)
        pcfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, remat=remat),
                                   model=dataclasses.replace(cfg.model, video=video))
        model_tag = "-".join(([video_overrides["residual_dtype"]] if "residual_dtype" in video_overrides else [])
                             + (["fusedproj"] if video_overrides.get("fused_projections") else []))
        name = (f"{remat.replace('+', '-')}_{b}" + (f"_{model_tag}" if model_tag else "")
                + (f"_o{index}" if options else ""))  # a file name: "dots+attn" -> "dots-attn"
        try:
            tr = Trainer(pcfg, stage, mesh, _table_spec(pcfg))
            if state is None:
                t0 = time.perf_counter()
                state = jax.block_until_ready(tr.init(jax.random.PRNGKey(0), param_prng_impl, params_on))
                init_s = time.perf_counter() - t0
                print(f"[bench] stage {stage} on {mesh.size} device(s): state initialised in {init_s:.0f}s "
                      f"(params drawn on the {params_on}, {param_prng_impl or 'threefry'})",
                      flush=True)
            r, state = _time_point(tr, pcfg, stage, b, mesh, state, devices, steps, warmup, vae_flops,
                                   None if trace_dir is None else os.path.join(trace_dir, name), options,
                                   shared_options)
            r.update(init_s=init_s, init_param_prng=param_prng_impl or "threefry", init_params_on=params_on,
                     point_name=name, autotune_cache_dir=shared_options.get(AUTOTUNE_CACHE_OPTION))
            results.append(r)
            if on_result is not None:
                on_result(r)
        except Exception as e:  # noqa: BLE001 - OOM at a batch size is a result, not a crash
            if raise_errors:
                raise
            errors.append(f"point {name}: {type(e).__name__}: {str(e)[:300]}")
            print("FAILED", errors[-1], flush=True)
            if state is not None and any(getattr(x, "is_deleted", lambda: False)()
                                         for x in jax.tree.leaves(state)):
                errors.append("the state was donated to the failed step; sweep stopped")
                break
        jax.clear_caches()
    return results, errors


def _table_spec(cfg: configs.Config) -> jax.ShapeDtypeStruct:
    from wam_jax.train.plan import table_spec

    return table_spec(cfg, 1)


def _time_point(tr, cfg: configs.Config, stage: int, per_device_batch: int, mesh, state, devices,
                steps: int, warmup: int, vae_flops: float | None,
                trace_dir: str | None = None,
                compiler_options: dict[str, Any] | None = None,
                shared_options: dict[str, Any] | None = None) -> tuple[dict[str, Any], Any]:
    """Compile (with ``compiler_options``, XLA debug options for this compile only, on top of the
    sweep's ``shared_options``) and time one point (and trace it into ``trace_dir``); returns (result,
    the state after the last step)."""
    from wam_jax.train.loop import example_batch, select_batch

    n = mesh.size
    gb = per_device_batch * sharding.data_parallel_size(mesh)
    host = select_batch(example_batch(cfg, gb, stage), stage)
    batch = {k: jax.device_put(v, sharding.batch_sharding(mesh, v.ndim)) for k, v in host.items()}
    table = jax.device_put(jnp.zeros(tr.table_spec.shape, tr.table_spec.dtype), sharding.replicated(mesh))
    fn = tr.jitted(batch)
    rng = jax.random.PRNGKey(1)
    t1 = time.perf_counter()
    options = {**(shared_options or {}), **(compiler_options or {})}
    compiled = fn.lower(state, batch, rng, table).compile(compiler_options=options or None)
    compile_s = time.perf_counter() - t1
    print(f"[bench] remat {cfg.train.remat} batch {per_device_batch}/device: step compiled in {compile_s:.0f}s",
          flush=True)
    ma = compiled.memory_analysis()
    times = []
    for i in range(warmup + steps):
        ts = time.perf_counter()
        state, m = compiled(state, batch, jax.random.fold_in(rng, i), table)
        jax.block_until_ready((state, m))
        if i >= warmup:
            times.append(time.perf_counter() - ts)
    loss = float(m["loss"])
    if not np.isfinite(loss):
        raise FloatingPointError(f"bench step produced a non-finite loss {loss}")
    # Pipelined, as the training loop runs: the next step is dispatched before the last one ends, so the
    # host's per-step work overlaps the device (the step time the throughput and MFU are computed from;
    # the first step's dispatch is not overlapped, so few steps read slightly slow).
    ts = time.perf_counter()
    for i in range(steps):
        state, m = compiled(state, batch, jax.random.fold_in(rng, warmup + steps + i), table)
    jax.block_until_ready((state, m))
    step_s = (time.perf_counter() - ts) / steps
    sync_s = float(np.median(times))
    flops = metrics.train_flops_per_sample(cfg, stage, vae_flops=vae_flops)
    kind = devices[0].device_kind
    peak = metrics.peak_flops(kind, cfg.model.compute_dtype)
    thr = metrics.throughput(step_s, gb, flops.total, n, peak, metrics.tokens_per_sample(cfg))
    cost = compiled.cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    result = {
        "stage": stage, "devices": n, "device_kind": kind, "mesh": dict(mesh.shape),
        "per_device_batch": per_device_batch, "global_batch": gb, "remat": cfg.train.remat,
        "residual_dtype": cfg.model.video.residual_dtype, "fused_projections": cfg.model.video.fused_projections,
        "compute_dtype": cfg.model.compute_dtype, "attention": cfg.model.video.attention,
        "compiler_options": dict(compiler_options or {}),
        "compile_s": compile_s, "step_times_s": times, "step_time_sync_s": sync_s,
        "sync_overhead_s": sync_s - step_s, **thr,
        "flops_per_sample": flops.as_dict(), "vae_flops_counted": vae_flops is not None,
        "xla_flops_per_device_step": float((cost or {}).get("flops", float("nan"))),
        "peak_flops_per_device": peak, "loss": loss,
        "compiled_temp_gib": float(ma.temp_size_in_bytes) / GiB if ma is not None else float("nan"),
        "compiled_args_gib": float(ma.argument_size_in_bytes) / GiB if ma is not None else float("nan"),
        "device_peak_gib": [b / GiB for b in device_peak_bytes(mesh.devices.flat)],
        "device_capacity_gib": device_capacity_bytes(devices[0]) / GiB,
    }
    if trace_dir is not None:
        from wam_jax.trace_summary import profile_calls

        held = {"state": state, "i": warmup + 2 * steps}

        def one_step():  # the step donates its state: thread it through the traced calls
            held["state"], out = compiled(held["state"], batch, jax.random.fold_in(rng, held["i"]), table)
            held["i"] += 1
            return out

        result["profile"] = profile_calls((one_step, ()), f"step_{os.path.basename(trace_dir)}", trace_dir,
                                          jax.block_until_ready, calls=2, hlo_text=compiled.as_text())
        state = held["state"]
    return result, state


def bench_vae_encode(cfg: configs.Config, batch: int, *, steps: int = 3) -> dict[str, float]:
    """Time the frozen VAE encode of ``batch`` windows alone (part of the step's profile)."""
    from wam_jax.models.vae import WanVAE, frames_to_unit

    w = cfg.model.wam
    vae = WanVAE(cfg.model.vae, jnp.dtype(cfg.model.compute_dtype))
    x = jnp.zeros((batch, w.num_frames, w.image_size, w.image_size * w.num_views, 3), jnp.uint8)
    params = vae.init(jax.random.PRNGKey(0), frames_to_unit(x[:1]), method=WanVAE.encode)
    f = jax.jit(lambda p, a: vae.apply(p, frames_to_unit(a), method=WanVAE.encode))
    jax.block_until_ready(f(params, x))
    ts = []
    for _ in range(steps):
        t = time.perf_counter()
        jax.block_until_ready(f(params, x))
        ts.append(time.perf_counter() - t)
    return {"vae_encode_s": float(np.median(ts)), "batch": batch}
