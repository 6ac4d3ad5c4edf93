"""`make bench-train`: the full-size stage-2 train step on one GPU at the largest per-device batch that fits.

Reports step time, samples/s, tokens/s and MFU (model FLOPs counted from the architecture, see
``wam_jax/train/metrics.py``; peak = the measured card's dense bf16 datasheet number), plus the
compiler's memory analysis and the device's peak memory. Batch search: ``--run.batches 8,16`` tries each
in order until one runs; ``--run.auto-grow`` then extrapolates from its peak memory to the largest batch
expected to fit and tries it once (an OOM there is reported, not fatal).
A profile of the parts (VAE encode alone) is printed with the result.

    WAM_SYSTEM_PYTHON=1 make bench-train                       # cosmos2b on the GPU
    python -m experiments.bench_train --config tiny --run.batches 2     # CPU smoke run
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import traceback

import wam_jax.train  # noqa: F401  (registers the ablation presets; no jax import)


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    stage: int = 2
    batches: tuple[int, ...] = (16, 8)  # per-device batches to try in order until one runs
    auto_grow: bool = True  # after the first batch, try the largest batch its memory predicts
    mem_target: float = 0.90  # fraction of device memory the predicted batch may use
    steps: int = 5
    warmup: int = 2
    time_budget_s: float = 420.0  # stop trying new batch sizes after this much wall time
    count_vae_flops: bool = True  # include the frozen VAE forward in model FLOPs (counted from its jaxpr)
    profile_vae: bool = True
    out: str = "runs/bench_train.json"
    # "remat:batch[:model][@OPTION=VALUE,...]" points timed with ONE initialised state (e.g. "full:28
    # dots:12 dots:12:compute+fusedproj dots:12@xla_gpu_enable_dynamic_slice_fusion=true"; model = "+"-joined
    # video-config tokens for that point (a video.residual_dtype, "fusedproj" = video.fused_projections),
    # default the config's; after "@": XLA debug options for that
    # point's compile only); replaces the batches / auto_grow chain. Order them smallest-risk first: an
    # out-of-memory point may take the donated state with it and end the sweep.
    sweep: tuple[str, ...] = ()
    # PRNG of the sweep's one param init: "unsafe_rbg" (other numbers, the init compiles ~3x faster on
    # a CPU; the step is unchanged) or "threefry" (the training init's numbers)
    init_prng: str = "unsafe_rbg"
    # where the sweep draws the params: "host" (the CPU backend, then copied to the device: the device
    # init took 154-247 s of an H200 at full size) or "device" (the training loop's way)
    init_on: str = "host"
    # XLA's per-fusion autotune cache for the sweep's compiles ("" = off): later points reuse the GEMM and
    # fusion autotuning of earlier ones (compile time only; an XLA without the option is noted and skipped)
    autotune_cache_dir: str = ""
    trace_dir: str = ""  # with --run.sweep: trace two steps of each point here (busiest ops, idle gaps in the JSON)


def parse_args(argv):
    from wam_jax.cli import parse_with_extra

    return parse_with_extra(BenchArgs, argv, default_preset="cosmos2b", description=__doc__, print_config=False)


# MODEL tokens of a sweep point -> (video-config field, value); a residual dtype token sets residual_dtype
SWEEP_MODEL_TOKENS = {"fusedproj": ("fused_projections", True)}


def parse_sweep(points) -> list[tuple]:
    """("full:28", "dots:12:compute+fusedproj", "dots:12@xla_a=true,xla_b=2") -> [("full", 28, None),
    ("dots", 12, {"residual_dtype": "compute", "fused_projections": True}), ("dots", 12, None, {"xla_a":
    True, "xla_b": 2})]: (remat, batch, video-config overrides or None, XLA options). The third field
    takes "+"-joined model tokens: a residual dtype (video.residual_dtype) and/or "fusedproj"
    (video.fused_projections). After "@", a comma item without "="
    continues the value before it (a list option: "@xla_gpu_enable_command_buffer=FUSION,CUBLAS"). Raises
    naming the bad entry."""
    from wam_jax.models.remat import REMAT_POLICIES, parse_remat
    from wam_jax.models.video_dit import RESIDUAL_DTYPES

    def valid_remat(spec: str) -> bool:
        try:
            parse_remat(spec)
        except ValueError:
            return False
        return True

    def model_overrides(field: str) -> dict | None:
        """The video-config overrides of a MODEL field, or None when a token is unknown or repeats a key."""
        out = {}
        for tok in field.split("+"):
            key, value = ("residual_dtype", tok) if tok in RESIDUAL_DTYPES else SWEEP_MODEL_TOKENS.get(tok, (None, None))
            if key is None or key in out:
                return None
            out[key] = value
        return out

    out = []
    for p in points:
        spec, _, opts = str(p).partition("@")
        parts = spec.split(":")
        remat, b = parts[0], parts[1] if len(parts) > 1 else ""
        video = model_overrides(parts[2]) if len(parts) > 2 else None
        if (len(parts) not in (2, 3) or not valid_remat(remat) or not b.isdigit() or int(b) < 1
                or (len(parts) > 2 and video is None)):
            raise ValueError(f"--run.sweep entry {p!r} must be REMAT:BATCH[:MODEL][@OPTION=VALUE,...] with REMAT "
                             f"a remat spec such as {REMAT_POLICIES} (wam_jax.models.remat), BATCH a positive "
                             f"integer and MODEL '+'-joined tokens, at most one of {RESIDUAL_DTYPES} "
                             f"(video.residual_dtype) and {tuple(SWEEP_MODEL_TOKENS)}, e.g. full:28, "
                             "dots+attn:32 or dots:12:compute+fusedproj")
        if not opts:
            if "@" in str(p):
                raise ValueError(f"--run.sweep entry {p!r}: nothing after '@' (give OPTION=VALUE[,...] or drop the '@')")
            out.append((remat, int(b), video))
            continue
        options = {}
        # a comma item without "=" continues the value before it: a list value such as
        # xla_gpu_enable_command_buffer=FUSION,CUBLAS keeps its commas
        items = []
        for item in opts.split(","):
            if items and "=" not in item and item:
                items[-1] += "," + item
            else:
                items.append(item)
        for kv in items:
            k, eq, v = kv.partition("=")
            if not eq or not k.startswith("xla_") or not v:
                raise ValueError(f"--run.sweep entry {p!r}: compiler option {kv!r} must be xla_NAME=VALUE, e.g. "
                                 "xla_gpu_enable_dynamic_slice_fusion=true")
            options[k] = _option_value(v)
        out.append((remat, int(b), video, options))
    return out


def _option_value(v: str):
    """XLA wants typed option values: "true"/"false" -> bool, "3" -> int, "0.5" -> float, else the string."""
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return v


def _fmt_row(r: dict) -> str:
    mfu = r.get("mfu", float("nan"))
    residual = r.get("residual_dtype", "float32")
    remat = r["remat"] + ("" if residual == "float32" else f" + {residual} residual")
    remat += " + fused projections" if r.get("fused_projections") else ""
    remat += "".join(f" + {k}={v}" for k, v in (r.get("compiler_options") or {}).items())
    sync_ms = r.get("step_time_sync_s", float("nan")) * 1e3
    return (f"| {r['device_kind']} | {r['stage']} | {r['per_device_batch']} | {remat} | "
            f"{r['step_time_s'] * 1e3:.1f} | {sync_ms:.1f} | {r['samples_per_s']:.2f} | {r['tokens_per_s']:.0f} | "
            f"{r['achieved_tflops_per_device']:.1f} | {mfu * 100:.1f}% | "
            f"{max(r['device_peak_gib']):.1f} / {r['device_capacity_gib']:.1f} | {r['compile_s']:.0f} |")


def _print_point(r: dict) -> None:
    """One sweep point as JSON (without the per-step times and the profile), then its busiest ops."""
    print(json.dumps({k: v for k, v in r.items() if k not in ("step_times_s", "profile")}), flush=True)
    prof = r.get("profile") or {}
    for th in prof.get("threads", [])[:1]:
        print(f"profile {prof['stage']}: lane {th['lane']} busy {th['busy_ms_per_call']:.1f} ms/step, "
              f"{th['events_per_call']:.0f} kernels/step; idle {prof.get('gaps', {}).get('idle_ms_per_call')}")
        for op in th["top_ops"][:20]:
            print(f"| {op['ms_per_call']:9.2f} ms {op['count_per_call']:6.0f}x  {op['name'][:110]}")
    if prof.get("by_scope"):
        from wam_jax.trace_summary import format_scope_breakdown

        print("\n".join(format_scope_breakdown(prof["by_scope"], 16)))


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    cfg, args = parse_args(argv)
    if args.trace_dir and not args.sweep:
        raise SystemExit("--run.trace-dir traces the points of --run.sweep; add e.g. --run.sweep dots:16")
    # the train step owns the card: JAX's default preallocation (75 %) capped the 80 GB H100 at 59.4 GiB
    # in the 2026-12-14 run, which limits the largest batch that fits
    os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.92")
    import jax

    from wam_jax.train import bench, metrics

    t_start = time.perf_counter()
    vae_flops = metrics.vae_encode_flops(cfg.model) if args.count_vae_flops else None
    results, errors = [], []
    tried = [] if args.sweep else list(args.batches)
    from wam_jax.train.loop import PARAMS_ON

    if args.sweep and args.init_on not in PARAMS_ON:  # once, not at every sweep point's init
        raise SystemExit(f"--run.init-on {args.init_on!r}: must be one of {PARAMS_ON}")
    if args.sweep and args.init_prng != "threefry":
        try:  # a bad name fails here, once, not at every sweep point's init
            jax.random.key(0, impl=args.init_prng)
        except ValueError as e:
            raise SystemExit(f"--run.init-prng {args.init_prng!r}: {e} (or 'threefry', the training init)") from None
    def write_out(out: dict) -> None:
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as fh:
                json.dump(out, fh, indent=2)

    done: list[dict] = []

    def on_point(r: dict) -> None:  # each point as it ends: a run killed later (device time limit) keeps it
        _print_point(r)
        done.append(r)
        write_out({"results": done, "errors": [], "complete": False, "config": cfg.name,
                   "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())})

    if args.sweep:
        results, errors = bench.bench_sweep(
            cfg, args.stage, parse_sweep(args.sweep), devices=jax.devices()[:1], steps=args.steps,
            warmup=args.warmup, vae_flops=vae_flops, trace_dir=args.trace_dir or None,
            on_result=on_point, param_prng_impl=None if args.init_prng == "threefry" else args.init_prng,
            params_on=args.init_on, autotune_cache_dir=args.autotune_cache_dir or None)
    i = 0
    while i < len(tried):
        b = tried[i]
        i += 1
        if results and i <= len(args.batches):
            continue  # the list is a fallback chain: stop at the first batch that ran
        if results and time.perf_counter() - t_start > args.time_budget_s:
            errors.append(f"batch {b}: skipped, time budget {args.time_budget_s:.0f}s spent")
            continue
        try:
            r = bench.bench_step(cfg, args.stage, b, devices=jax.devices()[:1], steps=args.steps,
                                 warmup=args.warmup, vae_flops=vae_flops)
            results.append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "step_times_s"}), flush=True)
        except Exception as e:  # noqa: BLE001 - OOM at a batch size is a result, not a crash
            msg = f"batch {b}: {type(e).__name__}: {str(e)[:300]}"
            errors.append(msg)
            print("FAILED", msg, flush=True)
            if not results:
                traceback.print_exc()
        jax.clear_caches()
        if args.auto_grow and len(results) == 1 and len(tried) == len(args.batches) \
                and results[0]["device_capacity_gib"] > 0:
            r0 = results[0]
            fixed = r0["compiled_args_gib"]
            per = (max(r0["device_peak_gib"]) - fixed) / r0["per_device_batch"]
            if per > 0:
                nb = int((args.mem_target * r0["device_capacity_gib"] - fixed) / per)
                nb = nb - nb % 2
                if nb > r0["per_device_batch"]:
                    tried.append(nb)
    prof = {}
    if args.profile_vae and results:
        best = max(results, key=lambda r: r["per_device_batch"])
        try:
            prof = bench.bench_vae_encode(cfg, best["per_device_batch"])
            prof["share_of_step"] = prof["vae_encode_s"] / best["step_time_s"]
        except Exception as e:  # noqa: BLE001
            prof = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
    # step ms: steps dispatched back to back (as the training loop runs them); sync ms: each step waited
    # for before the next is dispatched (what bench_train reported up to session 17)
    print("\n| card | stage | batch/dev | remat | step ms | sync ms | samples/s | tokens/s | TFLOP/s/dev | MFU | "
          "peak GiB / cap | compile s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(_fmt_row(r))
    if prof:
        print(f"\nprofile: {json.dumps(prof)}")
    for e in errors:
        print("note:", e)
    if results:
        best = max(results, key=lambda r: r["per_device_batch"])
        f = best["flops_per_sample"]
        print(f"\nmodel FLOPs/sample: {f['total'] / 1e12:.2f} TFLOP (vae {f['vae'] / 1e12:.2f}, video loss pass "
              f"{f['video_loss_pass'] / 1e12:.2f}, feature pass {f['feature_pass'] / 1e12:.2f}, motion "
              f"{f['motion'] / 1e12:.2f}); XLA counts {best['xla_flops_per_device_step'] / 1e12:.2f} TFLOP per "
              "step (includes rematerialised recompute)")
        goal = 0.45
        top = max(results, key=lambda r: r["mfu"] if r["mfu"] == r["mfu"] else -1.0)  # NaN (no known peak) last
        if top["mfu"] == top["mfu"]:
            print(f"MFU goal {goal:.0%}: {'met' if top['mfu'] >= goal else 'MISSED'} (best point "
                  f"{top.get('point_name', top['per_device_batch'])}: {top['mfu']:.1%})")
    out = {"results": results, "errors": errors, "profile": prof, "complete": True, "config": cfg.name,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    write_out(out)
    return out


if __name__ == "__main__":
    main()
