"""What one jitted call costs the host per argument array (GPU question behind #4 / #9).

The serving program takes ~470 param arrays. This times trivial programs that read every one of N small
arrays (N = 1 .. 1024): the host time until the call returns (argument handling + launch) and until
the result is ready. Writes JSON to argv[1] (default stdout only).

    python -m experiments.device.check_dispatch $OUT/dispatch.json
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def _time(fn, args, iters: int = 300) -> dict:
    for _ in range(20):
        jax.block_until_ready(fn(*args))
    d, t_all = [], []
    for _ in range(iters):
        t = time.perf_counter()
        out = fn(*args)
        d.append(time.perf_counter() - t)
        jax.block_until_ready(out)
        t_all.append(time.perf_counter() - t)
    return {"dispatch_us": float(np.median(d)) * 1e6, "total_us": float(np.median(t_all)) * 1e6}


def main() -> dict:
    res = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "rows": []}
    x = jnp.ones((8,), jnp.float32)
    for n in (1, 16, 64, 256, 470, 1024):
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
    return res


if __name__ == "__main__":
    r = main()
    if len(sys.argv) > 1:
        with open(sys.argv[1], "w") as f:
            json.dump(r, f, indent=2)
