"""What one jitted call costs the host per argument array (GPU question behind #4 / #9).

The serving program takes ~470 param arrays. This times trivial programs that read every one of N small
arrays (N = 1 .. 1024): the host time until the call returns (argument handling + launch) and until
the result is ready. Then programs of K dependent GEMM + elementwise steps (K = 64 .. 1024 kernels, as
the chunk's ~1400), called with the same input array each time or with a different one each call (as
Policy's request buffer): whether the host's launch time grows with the kernel count (kernels launched
one by one) or not (one CUDA graph), and whether a new argument address costs a graph update. Writes
JSON to argv[1] (default stdout only).

    python -m experiments.device.check_dispatch $OUT/dispatch.json
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def _time(fn, args, iters: int = 300, rotate: list | None = None, release: bool = False) -> dict:
    """Medians of the host time until ``fn(*args)`` returns and until its result is ready; ``rotate``:
    a list of alternatives for the first argument, a different one each call; ``release``: free each
    result before the next call (else it is alive during the next call, so that result gets another
    device address)."""
    for _ in range(20):
        jax.block_until_ready(fn(*args))
    d, t_all = [], []
    for i in range(iters):
        if rotate is not None:
            args = (rotate[i % len(rotate)], *args[1:])
        t = time.perf_counter()
        out = fn(*args)
        d.append(time.perf_counter() - t)
        jax.block_until_ready(out)
        t_all.append(time.perf_counter() - t)
        if release:
            del out
    return {"dispatch_us": float(np.median(d)) * 1e6, "total_us": float(np.median(t_all)) * 1e6}


def main() -> dict:
    res = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "rows": []}
    x = jnp.ones((8,), jnp.float32)
    for n in () if "--kernels-only" in sys.argv else (1, 16, 64, 256, 470, 1024):
        arrays = [jnp.full((256,), i, jnp.bfloat16) for i in range(n)]
        as_dict = {f"p{i:04d}": a for i, a in enumerate(arrays)}
        stacked = jnp.stack(arrays)
        f_list = jax.jit(lambda ps, x: x + sum(p[0].astype(jnp.float32) for p in ps))
        f_dict = jax.jit(lambda ps, x: x + sum(p[0].astype(jnp.float32) for p in ps.values()))
        f_one = jax.jit(lambda s, x: x + s[:, 0].astype(jnp.float32).sum())
        for kind, fn, a in (("list", f_list, (arrays, x)), ("dict", f_dict, (as_dict, x)),
                            ("one_stacked", f_one, (stacked, x))):
            row = {"n_arrays": n, "layout": kind, **_time(fn, a)}
            res["rows"].append(row)
            print(f"{n:5d} {kind:<12} dispatch {row['dispatch_us']:8.1f} us  total {row['total_us']:8.1f} us",
                  flush=True)
    res["kernel_rows"] = kernel_count_rows()
    return res


def kernel_count_rows() -> list[dict]:
    """Programs of K/2 dependent steps, each a GEMM and a tanh fusion (~K kernels), width 256."""
    rows = []
    w = jnp.asarray(np.random.default_rng(0).normal(0, 0.06, (256, 256)), jnp.bfloat16)
    inputs = [jnp.full((64, 256), 0.01 * (i + 1), jnp.bfloat16) for i in range(8)]
    for k in (64, 256, 1024):
        def chain(x, w, steps=k // 2):
            for i in range(steps):
                x = jnp.tanh(x @ w + jnp.bfloat16(0.001 * i))
            return x

        fn = jax.jit(chain)
        t = time.perf_counter()
        jax.block_until_ready(fn(inputs[0], w))
        compile_s = time.perf_counter() - t
        for arg in ("same", "rotating", "released"):  # released: the same input, each result freed first
            row = {"kernels": k, "input": arg, "compile_s": compile_s,
                   **_time(fn, (inputs[0], w), iters=100, rotate=inputs if arg == "rotating" else None,
                           release=arg == "released")}
            rows.append(row)
            print(f"{k:5d} kernels, {arg:<8} input: dispatch {row['dispatch_us']:8.1f} us  total "
                  f"{row['total_us']:8.1f} us  (compile {compile_s:.1f} s)", flush=True)
    return rows


if __name__ == "__main__":
    r = main()
    paths = [a for a in sys.argv[1:] if not a.startswith("--")]
    if paths:
        with open(paths[0], "w") as f:
            json.dump(r, f, indent=2)
