"""Summaries of a ``jax.profiler`` device trace: the busiest ops, idle gaps between kernels, host events.

    from wam_jax.trace_summary import profile_calls
    summary = profile_calls((jitted_fn, args), "chunk", "/tmp/prof", jax.block_until_ready, calls=5)

Reads the Perfetto trace that ``jax.profiler.trace(create_perfetto_trace=True)`` writes; also saves the
optimised HLO of the traced program next to it, which :func:`scope_breakdown` uses to charge every kernel
(also those inside CUDA graphs, which carry no op name in the trace) to a model scope, a direction
(forward / backward) and a kind (GEMM, attention, conv layout transpose, copy, elementwise). Offline:

    python -m wam_jax.trace_summary perfetto_trace.json.gz program.hlo.txt.gz --calls 2
"""

from __future__ import annotations

import argparse
import glob
import gzip
import json
import os
import re

import numpy as np


def profile_calls(stage, name: str, log_dir: str, sync, calls: int = 5, top: int = 25,
                  hlo_text: str | None = None) -> dict:
    """Trace ``calls`` calls of ``stage`` = (fn, args); return the busiest device ops (summed over the
    calls), the device-busy time per call, the idle gaps of the busiest lane and the longest host events.
    The optimised HLO (``hlo_text``, or ``fn.lower(*args).compile()`` of a jitted ``fn``: cached, no
    recompile) is written to ``log_dir/NAME.hlo.txt.gz``."""
    import jax

    fn, a = stage
    out: dict = {"stage": name, "calls": calls, "log_dir": log_dir}
    try:  # the optimised HLO of the traced program, to map kernel names to ops
        os.makedirs(log_dir, exist_ok=True)
        text = hlo_text if hlo_text is not None else fn.lower(*a).compile().as_text()
        with gzip.open(os.path.join(log_dir, f"{name}.hlo.txt.gz"), "wt") as f:
            f.write(text)
    except Exception as e:  # noqa: BLE001 - the trace stands on its own
        out["hlo_error"] = f"{type(e).__name__}: {e}"
    with jax.profiler.trace(log_dir, create_perfetto_trace=True):
        for _ in range(calls):
            sync(fn(*a))
    found = sorted(glob.glob(os.path.join(log_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not found:
        out["error"] = "no perfetto_trace.json.gz written"
        return out
    with gzip.open(found[-1], "rt") as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    # device lanes: processes not named "/host..." (on GPU "/device:GPU:0", one thread per stream or
    # XLA op/module line); summarised per thread so op lines and kernel lines are not added together
    names = {(e.get("pid"), e.get("tid") if e.get("name") == "thread_name" else None): e.get("args", {}).get("name", "")
             for e in events if e.get("ph") == "M" and e.get("name") in ("process_name", "thread_name")}
    dev_pids = {p for (p, t), n in names.items() if t is None and "host" not in n.lower()}
    per_thread: dict[tuple, dict[str, list[float]]] = {}
    for e in events:
        if e.get("ph") == "X" and e.get("pid") in dev_pids and "dur" in e:
            per_thread.setdefault((e["pid"], e.get("tid")), {}).setdefault(e.get("name", "?"), []).append(float(e["dur"]))
    threads = []
    for (pid, tid), ops in per_thread.items():
        total_us = sum(sum(v) for v in ops.values())
        rows = sorted(((k, sum(v), len(v)) for k, v in ops.items()), key=lambda r: -r[1])
        threads.append({"lane": f"{names.get((pid, None), pid)} / {names.get((pid, tid), tid)}",
                        "busy_ms_per_call": total_us / 1e3 / calls,
                        "events_per_call": sum(len(v) for v in ops.values()) / calls,
                        "top_ops": [{"name": k[:160], "ms_per_call": us / 1e3 / calls, "count_per_call": n / calls,
                                     "share": us / total_us if total_us else 0.0} for k, us, n in rows[:top]]})
    out["threads"] = sorted(threads, key=lambda r: -r["busy_ms_per_call"])
    if out["threads"]:
        busiest = max(per_thread, key=lambda k: sum(sum(v) for v in per_thread[k].values()))
        out["gaps"] = gap_summary([e for e in events if e.get("ph") == "X" and "dur" in e
                                    and (e.get("pid"), e.get("tid")) == busiest])
    out["host"] = host_summary([e for e in events if e.get("ph") == "X" and "dur" in e
                                 and e.get("pid") not in dev_pids], calls)
    if out["threads"] and "hlo_error" not in out:
        out["by_scope"] = scope_breakdown([e for e in events if e.get("ph") == "X" and "dur" in e
                                           and (e.get("pid"), e.get("tid")) == busiest], text, calls)
    return out


# Model scopes, first match wins, tested against a kernel's op_name (the jax name stack of its HLO op).
DEFAULT_SCOPES = (("vae", "vae."), ("motion", "motion."), ("motion", "motion_loss"),
                  ("video_features", "video_features"), ("video_loss", "video_loss"), ("video", "video"),
                  ("text", "text"))


def hlo_op_names(hlo_text: str) -> dict[str, str]:
    """Instruction name -> op_name metadata of every instruction in an HLO module's text."""
    pat = re.compile(r'^\s*(?:ROOT )?%?([\w.\-]+) = [^\n]*?metadata=\{[^}]*?op_name="([^"]*)"', re.M)
    out: dict[str, str] = {}
    for m in pat.finditer(hlo_text):
        out.setdefault(m.group(1), m.group(2))
    return out


def kernel_kind(kernel: str) -> str:
    """Coarse kind of a GPU kernel from its name."""
    k = kernel.lower()
    if "sdpa" in k or "flash" in k or "cudnn::fusion" in k:
        return "attention"
    if "nchwtonhwc" in k or "nhwctonchw" in k:
        return "conv_layout"
    if "nvjet" in k or "gemm" in k or "xmma" in k or "cutlass" in k or "cublas" in k:
        return "gemm"
    if "memcpy" in k or "memset" in k:
        return "copy"
    return "elementwise"


def scope_breakdown(kernels: list[dict], hlo_text: str, calls: int,
                    scopes: tuple[tuple[str, str], ...] = DEFAULT_SCOPES) -> dict:
    """Device ms per call by (scope, direction, kind). A kernel's op_name comes from its event's ``name``
    arg, else from the HLO instruction its kernel name spells (``loop_convert_fusion_22`` ->
    ``loop_convert_fusion.22``), else from its ``hlo_op``; library kernels inside a CUDA graph (cuBLAS,
    cuDNN) have none of these and count as "unmapped". Backward = a ``transpose(`` in the name stack.
    XLA deduplicates identical computations: two scans with the same body (e.g. two passes through the
    same blocks) run one body, named after one of them, so their split by scope is not meaningful."""
    ops = hlo_op_names(hlo_text)
    rows: dict[tuple[str, str, str], float] = {}
    for e in kernels:
        args = e.get("args", {})
        name = e.get("name", "?")
        op = args.get("name") or ops.get(re.sub(r"_(\d+)$", r".\1", name)) or ops.get(name) \
            or ops.get(args.get("hlo_op", ""), "")
        if not op:
            scope = "unmapped"
        else:
            scope = next((label for label, sub in scopes if sub in op), "other")
        direction = "?" if not op else "backward" if "transpose(" in op else "forward"
        key = (scope, direction, kernel_kind(name))
        rows[key] = rows.get(key, 0.0) + float(e["dur"])
    total = sum(rows.values())
    table = [{"scope": s, "direction": d, "kind": k, "ms_per_call": us / 1e3 / calls,
              "share": us / total if total else 0.0}
             for (s, d, k), us in sorted(rows.items(), key=lambda kv: -kv[1])]
    by_kind: dict[str, float] = {}
    for r in table:
        by_kind[r["kind"]] = by_kind.get(r["kind"], 0.0) + r["ms_per_call"]
    return {"busy_ms_per_call": total / 1e3 / calls, "by_kind_ms_per_call": by_kind, "rows": table}


def gap_summary(kernels: list[dict], call_gap_us: float = 150.0) -> dict:
    """Where the busiest device lane is idle: kernels sorted by start, split into calls at idle gaps
    longer than ``call_gap_us``; per call its span (first kernel start -> last kernel end), the summed
    idle time between kernels, a histogram of those gaps and the kernels after the longest ones."""
    ks = sorted(kernels, key=lambda e: float(e["ts"]))
    spans, idle, hist, longest = [], [], {"<2us": 0, "2-5us": 0, "5-20us": 0, "20-500us": 0}, []
    start = prev_end = None
    for e in ks:
        ts, end = float(e["ts"]), float(e["ts"]) + float(e["dur"])
        if prev_end is not None and ts - prev_end > call_gap_us:
            spans.append(prev_end - start)
            start = None
        if start is None:
            start = ts
            idle.append(0.0)
        elif prev_end is not None:
            gap = max(0.0, ts - prev_end)
            idle[-1] += gap
            hist["<2us" if gap < 2 else "2-5us" if gap < 5 else "5-20us" if gap < 20 else "20-500us"] += 1
            longest.append((gap, e.get("name", "?")[:120]))
        prev_end = end if prev_end is None else max(prev_end, end)
    if start is not None:
        spans.append(prev_end - start)
    longest.sort(key=lambda r: -r[0])
    return {"calls_found": len(spans), "span_ms_per_call": float(np.median(spans)) / 1e3 if spans else None,
            "idle_ms_per_call": float(np.median(idle)) / 1e3 if idle else None,
            "gap_histogram_per_call": {k: v / max(1, len(spans)) for k, v in hist.items()},
            "longest_gaps_us": [{"gap_us": g, "next_kernel": n} for g, n in longest[:12]]}


def host_summary(events: list[dict], calls: int, top: int = 15) -> list[dict]:
    """The longest host-side events (dispatch, transfers, waits), summed over the traced calls."""
    acc: dict[str, list[float]] = {}
    for e in events:
        acc.setdefault(e.get("name", "?")[:120], []).append(float(e["dur"]))
    rows = sorted(acc.items(), key=lambda kv: -sum(kv[1]))[:top]
    return [{"name": k, "ms_per_call": sum(v) / 1e3 / calls, "count_per_call": len(v) / calls} for k, v in rows]


def format_scope_breakdown(out: dict, top: int = 30) -> list[str]:
    """Printable lines of a :func:`scope_breakdown` result."""
    lines = [f"busy {out['busy_ms_per_call']:.2f} ms per call; by kind: "
             + ", ".join(f"{k} {v:.2f}" for k, v in sorted(out["by_kind_ms_per_call"].items(), key=lambda kv: -kv[1])),
             f"{'ms/call':>9} {'share':>6}  scope / direction / kind"]
    lines += [f"{r['ms_per_call']:9.3f} {r['share']:6.1%}  {r['scope']} / {r['direction']} / {r['kind']}"
              for r in out["rows"][:top]]
    return lines


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="Device time of a Perfetto trace by model scope, direction "
                                 "and kernel kind (the busiest device lane).")
    ap.add_argument("trace", help="perfetto_trace.json.gz written by jax.profiler")
    ap.add_argument("hlo", help="the traced program's optimised HLO text (.txt or .txt.gz)")
    ap.add_argument("--calls", type=int, default=1, help="how many calls (steps) the trace holds")
    ap.add_argument("--module", default="", help="only kernels of HLO modules whose name starts with this")
    ap.add_argument("--top", type=int, default=30)
    a = ap.parse_args(argv)
    opener = gzip.open if a.trace.endswith(".gz") else open
    with opener(a.trace, "rt") as f:
        trace = json.load(f)
    opener = gzip.open if a.hlo.endswith(".gz") else open
    with opener(a.hlo, "rt") as f:
        hlo = f.read()
    events = [e for e in (trace["traceEvents"] if isinstance(trace, dict) else trace)
              if e.get("ph") == "X" and "dur" in e]
    names = {e.get("pid"): e.get("args", {}).get("name", "") for e in
             (trace["traceEvents"] if isinstance(trace, dict) else trace)
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    lanes: dict[tuple, float] = {}
    for e in events:
        if "host" not in names.get(e.get("pid"), "").lower():
            lanes[(e.get("pid"), e.get("tid"))] = lanes.get((e.get("pid"), e.get("tid")), 0.0) + float(e["dur"])
    if not lanes:
        raise SystemExit(f"{a.trace}: no device events (is this a jax.profiler Perfetto trace?)")
    busiest = max(lanes, key=lanes.get)
    kernels = [e for e in events if (e.get("pid"), e.get("tid")) == busiest
               and e.get("args", {}).get("hlo_module", "").startswith(a.module)]
    out = scope_breakdown(kernels, hlo, a.calls)
    print("\n".join(format_scope_breakdown(out, a.top)))
    return out


if __name__ == "__main__":
    main()
