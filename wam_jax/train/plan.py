"""Memory/collective plan of a sharded train step from an AOT compile on abstract inputs.

:func:`plan_stage` builds the :class:`~wam_jax.train.loop.Trainer` for a ``data x fsdp x tensor`` mesh
over the visible devices (fake CPU devices in ``make plan``), lowers and compiles the step on
``jax.ShapeDtypeStruct`` inputs (no weights are ever created), and returns the analytic per-device
accounting next to ``compiled.memory_analysis()`` and the collectives of the partitioned HLO.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wam_jax import configs
from wam_jax.train import metrics, optim, sharding

GiB = float(1 << 30)


def table_spec(cfg: configs.Config, num_prompts: int) -> jax.ShapeDtypeStruct:
    """Abstract prompt table: builtin = byte tokens, cosmos_cache = per-token embeddings."""
    t = cfg.model.text
    if t.kind == "builtin":
        return jax.ShapeDtypeStruct((num_prompts, t.max_tokens), jnp.int32)
    return jax.ShapeDtypeStruct((num_prompts, t.max_tokens, cfg.model.video.text_embed_dim),
                                jnp.dtype(cfg.model.compute_dtype))


def batch_spec(cfg: configs.Config, stage: int, global_batch: int) -> dict[str, jax.ShapeDtypeStruct]:
    from wam_jax.train.loop import example_batch, select_batch

    ex = select_batch(example_batch(cfg, 1, stage), stage)
    return {k: jax.ShapeDtypeStruct((global_batch, *v.shape[1:]), v.dtype) for k, v in ex.items()}


def plan_stage(cfg: configs.Config, stage: int, *, data: int, fsdp: int, tensor: int = 1,
               per_device_batch: int = 8, num_prompts: int = 1, compile: bool = True) -> dict[str, Any]:
    from wam_jax.train.loop import Trainer

    mesh_cfg = dataclasses.replace(cfg.mesh, data=data, fsdp=fsdp, tensor=tensor)
    cfg = dataclasses.replace(cfg, mesh=mesh_cfg)
    mesh = sharding.make_mesh(mesh_cfg)
    n = mesh.size
    t0 = time.perf_counter()
    tr = Trainer(cfg, stage, mesh, table_spec(cfg, num_prompts))
    st = tr.abstract_state
    groups = optim.trainable_groups(stage)
    trainable = {k: st.params[k] for k in groups}
    frozen = {k: v for k, v in st.params.items() if k not in groups}
    gb = per_device_batch * sharding.data_parallel_size(mesh)
    bspec = batch_spec(cfg, stage, gb)
    acts = metrics.activation_bytes_per_device(cfg, stage, per_device_batch // cfg.train.grad_accum,
                                               cfg.train.remat)
    batch_bytes = sum(int(np.prod(v.shape)) * np.dtype(v.dtype).itemsize for v in bspec.values()) / \
        sharding.data_parallel_size(mesh)
    tspec = tr.table_spec
    analytic = {
        "params_trainable": metrics.sharded_bytes(trainable),
        "params_frozen": metrics.sharded_bytes(frozen),
        "opt_state": metrics.sharded_bytes(st.opt_state) + metrics.sharded_bytes(st.ema),
        "grads": metrics.sharded_bytes(trainable),  # fp32, same sharding as the params
        "batch": batch_bytes,
        "prompt_table": float(np.prod(tspec.shape) * np.dtype(tspec.dtype).itemsize),
        **{f"act_{k}": v for k, v in acts.items()},
    }
    analytic["total"] = float(sum(analytic.values()))
    n_params = {"trainable": sum(int(np.prod(x.shape)) for x in jax.tree.leaves(trainable)),
                "frozen": sum(int(np.prod(x.shape)) for x in jax.tree.leaves(frozen))}
    out: dict[str, Any] = {
        "stage": stage, "mesh": dict(mesh.shape), "devices": n, "per_device_batch": per_device_batch,
        "global_batch": gb, "remat": cfg.train.remat, "compute_dtype": cfg.model.compute_dtype,
        "num_params": n_params, "analytic_bytes": analytic,
        "replicated_large_params": sharding.sharding_report(tr.param_logical, tr.state_shardings.params,
                                                            min_bytes=cfg.mesh.min_shard_bytes),
    }
    lowered = tr.lower(bspec)
    out["lower_s"] = time.perf_counter() - t0
    if compile:
        t1 = time.perf_counter()
        compiled = lowered.compile()
        out["compile_s"] = time.perf_counter() - t1
        ma = compiled.memory_analysis()
        if ma is not None:
            out["compiled_bytes"] = {
                "arguments": float(ma.argument_size_in_bytes), "outputs": float(ma.output_size_in_bytes),
                "aliased": float(ma.alias_size_in_bytes), "temp": float(ma.temp_size_in_bytes),
                "generated_code": float(ma.generated_code_size_in_bytes),
                "peak_estimate": float(ma.argument_size_in_bytes + ma.output_size_in_bytes
                                       - ma.alias_size_in_bytes + ma.temp_size_in_bytes),
            }
        out["collectives"] = metrics.hlo_collectives(compiled.as_text())
        cost = compiled.cost_analysis()
        if isinstance(cost, list | tuple):
            cost = cost[0] if cost else {}
        out["xla_flops_per_device"] = float((cost or {}).get("flops", float("nan")))
    out["model_flops_per_sample"] = metrics.train_flops_per_sample(cfg, stage).as_dict()
    return out


def format_plan(cfg: configs.Config, results: list[dict[str, Any]]) -> str:
    """Markdown tables: analytic vs compiled per-device memory, then collectives."""
    lines = [f"## plan: preset {cfg.name!r}, remat {cfg.train.remat!r}, compute {cfg.model.compute_dtype}", ""]
    for r in results:
        a, c = r["analytic_bytes"], r.get("compiled_bytes", {})
        lines.append(f"### stage {r['stage']}: mesh {r['mesh']} ({r['devices']} devices), per-device batch "
                     f"{r['per_device_batch']} (global {r['global_batch']}); params trainable "
                     f"{r['num_params']['trainable'] / 1e9:.3f} B, frozen {r['num_params']['frozen'] / 1e9:.3f} B"
                     + (f"; lower {r['lower_s']:.0f} s, compile {r.get('compile_s', 0):.0f} s" if 'lower_s' in r else ""))
        lines.append("")
        lines.append("| per device | analytic (GiB) | | XLA:CPU memory_analysis (GiB) |")
        lines.append("|---|---|---|---|")
        rows_a = [(k, a[k]) for k in a if k != "total"] + [("total", a["total"])]
        rows_c = [(k, c[k]) for k in ("arguments", "outputs", "aliased", "temp", "peak_estimate") if k in c]
        for i in range(max(len(rows_a), len(rows_c))):
            ka, va = rows_a[i] if i < len(rows_a) else ("", None)
            kc, vc = rows_c[i] if i < len(rows_c) else ("", None)
            lines.append(f"| {ka} | {'' if va is None else f'{va / GiB:.2f}'} | {kc} | "
                         f"{'' if vc is None else f'{vc / GiB:.2f}'} |")
        lines.append("")
        if r.get("collectives"):
            lines.append("| collective (static HLO count; ops in the layer scan run once per layer) | count | "
                         "result GiB |")
            lines.append("|---|---|---|")
            for k, v in sorted(r["collectives"].items()):
                lines.append(f"| {k} | {v['count']} | {v['bytes'] / GiB:.3f} |")
            lines.append("")
            for k, v in sorted(r["collectives"].items()):
                big = ", ".join(f"{b / GiB:.2f} GiB {shape}" for b, shape in v.get("largest", []))
                lines.append(f"largest {k}: {big}")
            lines.append("")
        f = r["model_flops_per_sample"]
        lines.append(f"model FLOPs per sample (fwd+bwd): {f['total'] / 1e12:.2f} TFLOP; XLA cost analysis per "
                     f"device per step: {r.get('xla_flops_per_device', float('nan')) / 1e12:.2f} TFLOP")
        if r["replicated_large_params"]:
            lines.append(f"params >= min_shard_bytes left replicated: {len(r['replicated_large_params'])} "
                         f"(e.g. {r['replicated_large_params'][0]})")
        lines.append("")
    lines.append("NOTE: the compiled numbers come from XLA:CPU on fake devices; they ESTIMATE GPU memory "
                 "(XLA:GPU fuses/schedules differently and uses cuDNN attention). `make bench-train` and "
                 "`make bench-scaling` measure the real thing.")
    return "\n".join(lines)
