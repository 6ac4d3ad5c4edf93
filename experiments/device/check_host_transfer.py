"""GPU check of Policy.host_transfer on the tiny config (seconds of device time): each mode in turn,
several calls each, errors caught and printed per call; then jit with a pinned_host in_sharding given a
numpy argument (the path that failed at full size on an H200), and the trivial-program transfer rows
at the full-size request shape (224x224). Prints one line per check; JSON to argv[1]."""

import json
import sys
import traceback

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench_policy import _obs, random_policy, transfer_bench
from wam_jax import configs
from wam_jax.policy import host_transfer_shardings

out: dict = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "calls": []}
policy = random_policy(configs.get_config("tiny"), max_batch=1)
rng = np.random.default_rng(0)
ref = None
for mode in ("device", "pinned_host", "device", "pinned_host"):
    policy.host_transfer = mode
    for i in range(3):
        try:
            policy._calls = 0
            a = policy.infer(_obs(policy, np.random.default_rng(1)))["actions"]
            ref = a if ref is None else ref
            rec = {"mode": mode, "i": i, "ok": True, "same": bool(np.array_equal(a, ref))}
        except Exception as e:  # noqa: BLE001 - reported, not hidden
            rec = {"mode": mode, "i": i, "ok": False, "error": repr(e)[:300]}
        print(rec, flush=True)
        out["calls"].append(rec)
pinned, on_device, _ = host_transfer_shardings("pinned_host")
f = jax.jit(lambda b: jax.device_put(b, on_device).astype(jnp.float32).sum(), in_shardings=pinned)
x = np.arange(1000, dtype=np.uint8)
for i in range(3):
    try:
        rec = {"check": "numpy arg, pinned in_sharding", "i": i, "value": float(f(x))}
    except Exception:  # noqa: BLE001
        rec = {"check": "numpy arg, pinned in_sharding", "i": i, "error": traceback.format_exc()[-300:]}
    print(rec, flush=True)
    out["calls"].append(rec)
out["transfer_224"] = transfer_bench((224, 224, 3), 64, 16, 66, iters=50)
for k, v in out["transfer_224"].items():
    print(f"transfer 224x224 {k}: median {v['median_ms']:.3f} ms, p99 {v['p99_ms']:.3f}", flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
