"""End-to-end policy latency: ``Policy.infer`` in-process and over the WebSocket on loopback.

    python -m experiments.bench_policy --config tiny                        # CPU smoke run
    WAM_SYSTEM_PYTHON=1 python -m experiments.bench_policy --config cosmos2b --run.iters 50   # GPU

Full-size params are a random init created directly on the device (jitted init; no checkpoint and no
host copy of 2B weights). Measured (every timer stops after the result is on the host):
  * ``infer``: ``Policy.infer`` of one observation -> median / p99 ms, Hz; the policy's own breakdown
    (host->device transfer, device compute, device->host transfer);
  * ``infer_batch``: one device call of ``max_batch`` observations -> ms, observations/s;
  * ``websocket``: round trip of :class:`wam_jax.serving.client.WebsocketClientPolicy` against
    :class:`wam_jax.serving.server.PolicyServer` on 127.0.0.1 (msgpack + socket + queue + infer),
    and the server's own ``infer_ms``.
Prints a table and writes JSON to ``--run.out``. :func:`run_policy_bench` is importable so that
``experiments/bench_infer.py`` can run it in the same GPU process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    iters: int = 20  # timed calls per measurement (after warm-up)
    warmup: int = 2
    max_batch: int = 4  # batch of the infer_batch measurement (also the server's max batch)
    websocket: bool = True
    out: str = "runs/bench_policy.json"


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms, np.float64)
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()),
            "min_ms": float(a.min()), "n": int(a.size), "hz": float(1e3 / np.median(a))}


def random_policy(cfg, *, max_batch: int = 4, seed: int = 0):
    """A :class:`wam_jax.policy.Policy` with random-init params created on the default device."""
    import jax
    import jax.numpy as jnp
    from flax import linen as nn

    from wam_jax.models.wam import MotionWAM, dummy_batch, dummy_prompt_rows
    from wam_jax.policy import Policy

    model = MotionWAM(cfg.model)
    batch = jax.tree.map(jnp.asarray, dummy_batch(cfg.model, 1, stage=2, seed=seed))
    rows = dummy_prompt_rows(cfg.model, 1)

    @jax.jit
    def init(rng):
        return nn.meta.unbox(model.init_all(rng, batch, rows))["params"]

    params = init(jax.random.PRNGKey(seed))
    table = jax.random.normal(jax.random.PRNGKey(seed + 1), rows.shape, jnp.float32).astype(rows.dtype) \
        if rows.dtype != jnp.int32 else jnp.arange(rows.size, dtype=jnp.int32).reshape(rows.shape) % 200
    return Policy.create(cfg, params, ["benchmark prompt"], table, max_batch=max_batch, seed=seed)


def _obs(policy, rng):
    return {"image": rng.integers(0, 256, policy.image_shape, dtype=np.uint8),
            "state_normalized": rng.uniform(-1, 1, (policy.state_dim,)).astype(np.float32),
            "prompt": policy.prompts[0]}


def run_policy_bench(cfg, out: str | None = None, args: BenchArgs = BenchArgs()) -> dict:
    """Run every measurement for ``cfg``; returns (and writes to ``out``) the results dict."""
    import jax

    rng = np.random.default_rng(0)
    t = time.perf_counter()
    policy = random_policy(cfg, max_batch=args.max_batch)
    res: dict = {"config": cfg.name, "device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
                 "date": time.strftime("%Y-%m-%d"), "init_s": time.perf_counter() - t}
    t = time.perf_counter()
    res["compile_s"] = {str(k): v for k, v in policy.warmup([1, args.max_batch]).items()}
    res["warmup_total_s"] = time.perf_counter() - t

    # in-process, one observation
    lat, parts = [], {"h2d_ms": [], "compute_ms": [], "d2h_ms": []}
    obs = [_obs(policy, rng) for _ in range(args.iters + args.warmup)]
    for i, o in enumerate(obs):
        t = time.perf_counter()
        r = policy.infer(o)
        dt = (time.perf_counter() - t) * 1e3
        if i >= args.warmup:
            lat.append(dt)
            for k in parts:
                parts[k].append(r["policy_timing"][k])
    res["infer"] = {**_stats(lat), **{k: float(np.median(v)) for k, v in parts.items()}}

    # one device call of max_batch observations
    bl = []
    for i in range(args.iters + args.warmup):
        t = time.perf_counter()
        policy.infer_batch(obs[: args.max_batch])
        if i >= args.warmup:
            bl.append((time.perf_counter() - t) * 1e3)
    s = _stats(bl)
    res["infer_batch"] = {**s, "batch": args.max_batch, "obs_per_s": args.max_batch * 1e3 / s["median_ms"]}

    if args.websocket:
        from wam_jax.serving.client import WebsocketClientPolicy
        from wam_jax.serving.server import PolicyServer

        with PolicyServer(policy, "127.0.0.1", 0, max_batch=args.max_batch) as srv, \
                WebsocketClientPolicy("127.0.0.1", srv.port, timeout=600) as client:
            rt, srv_ms = [], []
            for i, o in enumerate(obs):
                t = time.perf_counter()
                r = client.infer(o)
                dt = (time.perf_counter() - t) * 1e3
                if i >= args.warmup:
                    rt.append(dt)
                    srv_ms.append(r["server_timing"]["infer_ms"])
            req_bytes = len(__import__("wam_jax.serving.msgpack_numpy", fromlist=["packb"]).packb(obs[0]))
        res["websocket"] = {**_stats(rt), "server_infer_median_ms": float(np.median(srv_ms)),
                            "overhead_median_ms": float(np.median(rt) - np.median(srv_ms)), "request_bytes": req_bytes}
    _print(res)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            json.dump(res, f, indent=2)
    return res


def _print(res: dict) -> None:
    print(f"\npolicy benchmark: config={res['config']} device={res['device']} ({res['backend']})")
    print(f"{'measurement':<34}{'median ms':>11}{'p99 ms':>10}{'Hz':>10}")
    rows = [("Policy.infer (1 obs)", res["infer"])]
    rows.append((f"Policy.infer_batch ({res['infer_batch']['batch']} obs)", res["infer_batch"]))
    if "websocket" in res:
        rows.append(("WebSocket round trip (loopback)", res["websocket"]))
    for name, r in rows:
        print(f"{name:<34}{r['median_ms']:>11.2f}{r['p99_ms']:>10.2f}{r['hz']:>10.1f}")
    i = res["infer"]
    print(f"infer breakdown (median): h2d {i['h2d_ms']:.3f} ms, compute {i['compute_ms']:.2f} ms, "
          f"d2h {i['d2h_ms']:.3f} ms; batch {res['infer_batch']['obs_per_s']:.1f} obs/s")
    if "websocket" in res:
        w = res["websocket"]
        print(f"websocket: server infer {w['server_infer_median_ms']:.2f} ms, protocol+socket overhead "
              f"{w['overhead_median_ms']:.2f} ms, request {w['request_bytes']} bytes")


def main(argv=None) -> None:
    from wam_jax import cli

    cfg, args = cli.parse_with_extra(BenchArgs, argv, default_preset="tiny",
                                     description="Policy.infer / WebSocket latency benchmark")
    run_policy_bench(cfg, args.out, args)


if __name__ == "__main__":
    main()
