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
    and the server's own ``infer_ms``;
  * ``closed_loop`` (``--run.closed-loop``): ``envs.rollout`` of ``--run.n-envs`` MJX envs x
    ``--run.n-steps`` control steps with this policy queried every ``--run.exec-steps`` steps (physics,
    controller, ray-cast rendering and policy in one jit) -> env-steps/s.
Prints a table and writes JSON to ``--run.out``. :func:`run_policy_bench` is importable so that
``experiments/bench_infer.py`` can run it in the same GPU process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from wam_jax import configs


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    iters: int = 20  # timed calls per measurement (after warm-up)
    warmup: int = 2
    max_batch: int = 4  # batch of the infer_batch measurement (also the server's max batch)
    websocket: bool = True
    closed_loop: bool = False  # also time MJX closed-loop rollouts with this policy in the loop (envs.rollout)
    task: str = "kick_soccer"  # closed-loop task
    physics: str = "jax"  # closed-loop physics: jax (MJX-JAX) | warp (MJX-Warp; needs warp-lang)
    renderer: str = "jax"  # closed-loop images: jax (ray caster) | warp (MuJoCo Warp's tracer; warp physics)
    n_envs: int = 8  # closed-loop parallel envs
    n_steps: int = 32  # closed-loop control steps (50 Hz)
    exec_steps: int = 8  # control steps executed per policy query
    micro_batch: int = 0  # envs per policy call inside the rollout (0 = all envs)
    # Policy.host_transfer modes timed for Policy.infer, alternating in rounds (the first is the policy's
    # mode for every other measurement; each mode is one more full-size compile, ~80 s on an H200).
    # "MODE+spin" = that mode with Policy(spin_wait=True) (the same program: no extra compile).
    # "MODE+tree" = that mode with Policy(group_params=False): the params passed as the tree's ~470
    # arrays instead of ParamGroups arrays. "pinned_host" measured the same as "device" in session 21
    # and is left out by default; "pinned_out" (the default in sessions 24-27) was 0.46 ms faster than
    # "device" on an H100 in session 24, and "pinned_view" (the default since session 28) 0.28 ms faster
    # than "pinned_out". "MODE+tree" rows ran in sessions 25-27 (the tree ~0.8 ms slower) and are left out.
    host_transfers: tuple[str, ...] = ("pinned_view", "pinned_view+spin", "pinned_out")
    rounds: int = 2
    profile_host: bool = True  # cProfile one more round of Policy.infer (first mode): the host's share
    out: str = "runs/bench_policy.json"


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms, np.float64)
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()),
            "min_ms": float(a.min()), "n": int(a.size), "hz": float(1e3 / np.median(a))}


def random_policy(cfg, *, max_batch: int = 4, seed: int = 0, prompts=("benchmark prompt",)):
    """A :class:`wam_jax.policy.Policy` with random-init params created on the default device (norm
    stats identity, raw state = the g1_sim layout through the spec with unit stats)."""
    import jax
    import jax.numpy as jnp

    from wam_jax.models.wam import MotionWAM, dummy_batch, dummy_prompt_rows, random_init
    from wam_jax.policy import Policy, state_transform_host, state_transform_jax

    model = MotionWAM(cfg.model)
    batch = jax.tree.map(jnp.asarray, dummy_batch(cfg.model, 1, stage=2, seed=seed))
    rows = dummy_prompt_rows(cfg.model, 1)
    # fan-in scaled random params drawn on device by one small jit (no 2B host copy, no model compile)
    params = random_init(model, jax.random.PRNGKey(seed), batch, rows)
    n = len(prompts)
    if rows.dtype == jnp.int32:  # builtin text: byte tokens
        table = jnp.arange(n * rows.shape[1], dtype=jnp.int32).reshape(n, -1) % 200
    else:  # cached Cosmos text embeddings (P, 512, 100352)
        table = jax.random.normal(jax.random.PRNGKey(seed + 1), (n, *rows.shape[1:]), jnp.float32).astype(rows.dtype)
    from wam_jax.data import transforms

    spec = transforms.get_embodiment("g1_sim")
    m = cfg.model.motion
    key = spec.state_keys[0]
    ones = {key: {"min": -np.ones(spec.raw_state_dim), "max": np.ones(spec.raw_state_dim)}}
    return Policy.create(cfg, params, list(prompts), table, max_batch=max_batch, seed=seed,
                         embodiment_id=spec.slot if spec.slot < m.num_embodiments else 0,
                         state_fn=state_transform_host(spec, ones),
                         state_fn_jax=state_transform_jax(spec, ones), raw_state_dim=spec.raw_state_dim)


def _obs(policy, rng):
    return {"image": rng.integers(0, 256, policy.image_shape, dtype=np.uint8),
            "state": rng.uniform(-1, 1, (policy.raw_state_dim,)).astype(np.float32),  # raw, transformed on host
            "prompt": policy.prompts[0]}


def _task_prompt(task: str) -> str:
    from envs.tasks.base import get_task

    return get_task(task).prompt


def run_policy_bench(cfg, out: str | None = None, args: BenchArgs = BenchArgs()) -> dict:
    """Run every measurement for ``cfg``; returns (and writes to ``out``) the results dict."""
    import jax

    rng = np.random.default_rng(0)
    t = time.perf_counter()
    policy = random_policy(cfg, max_batch=args.max_batch)
    res: dict = {"config": cfg.name, "device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
                 "date": time.strftime("%Y-%m-%d"), "init_s": time.perf_counter() - t}
    if not args.host_transfers:
        raise ValueError("--run.host-transfers needs at least one Policy.host_transfer mode")
    t = time.perf_counter()
    res["compile_s"] = {}
    # A mode other than the first that fails (e.g. pinned host memory on some runtime) is reported under
    # its name and dropped; the first mode is the policy's for every other measurement, so it must work.
    failed: dict[str, str] = {}

    def guarded(mode: str, fn) -> None:
        if mode in failed:
            return
        try:
            fn()
        except Exception as e:  # noqa: BLE001 - recorded in the JSON and printed, never hidden
            if mode == args.host_transfers[0]:
                raise
            failed[mode] = f"{type(e).__name__}: {e}"[:600]
            print(f"[bench_policy] host_transfer {mode!r} failed, dropped: {failed[mode]}", flush=True)

    def set_mode(mode: str) -> None:  # e.g. "pinned_view" / "pinned_out+tree" (see BenchArgs.host_transfers)
        transfer, *suffixes = mode.split("+")
        if not set(suffixes) <= {"tree", "spin"}:
            raise ValueError(f"--run.host-transfers entry {mode!r}: expected MODE, MODE+tree, MODE+spin or "
                             "MODE+tree+spin")
        policy.host_transfer = transfer
        policy.group_params = "tree" not in suffixes
        policy.spin_wait = "spin" in suffixes

    for mode in reversed(args.host_transfers):  # ends on the first mode: the one every later call uses
        set_mode(mode)
        sizes = [1, args.max_batch] if mode == args.host_transfers[0] else [1]
        guarded(mode, lambda m=mode, sz=sizes: res["compile_s"].update(
            {f"{m}/{k}": v for k, v in policy.warmup(sz).items()}))
    res["warmup_total_s"] = time.perf_counter() - t

    # in-process, one observation, per host-transfer mode in alternating rounds (drift shows)
    obs = [_obs(policy, rng) for _ in range(args.iters + args.warmup)]
    parts = ("prepare_ms", "pre_ms", "pack_ms", "compute_ms", "d2h_ms", "post_ms")
    by_mode = {m: {"lat": [], **{k: [] for k in parts}} for m in args.host_transfers}

    def measure(mode: str) -> None:
        # Policy.infer(o) is run_batch([prepare(o)])[0]; timed in its parts: prepare_ms (validation, the
        # state transform), run_batch's own policy_timing (pre/pack/compute/d2h), post_ms (the rest of
        # run_batch: the output dicts, views of one host copy; the FSQ rounding runs on device)
        set_mode(mode)
        for i, o in enumerate(obs):
            t = time.perf_counter()
            prep = policy.prepare(o)
            t1 = time.perf_counter()
            r = policy.run_batch([prep])[0]
            t2 = time.perf_counter()
            if i >= args.warmup:
                pt = r["policy_timing"]
                by_mode[mode]["lat"].append((t2 - t) * 1e3)
                by_mode[mode]["prepare_ms"].append((t1 - t) * 1e3)
                by_mode[mode]["post_ms"].append((t2 - t1) * 1e3 - pt["pre_ms"] - pt["infer_ms"])
                for k in ("pre_ms", "pack_ms", "compute_ms", "d2h_ms"):
                    by_mode[mode][k].append(pt[k])

    for _ in range(max(1, args.rounds)):
        for mode in args.host_transfers:
            guarded(mode, lambda m=mode: measure(m))
    res["infer_by_host_transfer"] = {
        m: {"error": failed[m]} if m in failed else
        {**_stats(v["lat"]), **{k: float(np.median(x)) for k, x in v.items() if k != "lat"}}
        for m, v in by_mode.items()}
    set_mode(args.host_transfers[0])
    res["infer"] = {**res["infer_by_host_transfer"][args.host_transfers[0]], "host_transfer": policy.host_transfer,
                    "group_params": policy.group_params, "spin_wait": policy.spin_wait}
    if args.profile_host:
        res["infer_host_profile"] = _host_profile(lambda: [policy.infer(o) for o in obs])
    res["transfer"] = transfer_bench(policy.image_shape, policy.state_dim, policy.horizon, policy.action_dim,
                                     iters=max(args.iters, 20))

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
    if args.closed_loop:
        cl_policy = random_policy(cfg, max_batch=args.max_batch, prompts=(_task_prompt(args.task),))
        res["closed_loop"] = run_closed_loop_bench(cl_policy, args)
    _print(res)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            json.dump(res, f, indent=2)
    return res


def _host_profile(fn, top: int = 25) -> list[dict]:
    """cProfile ``fn()``: the ``top`` functions by own time, [{function, calls, tottime_ms, cumtime_ms}]
    (time spent inside a jitted call's C++ dispatch and waits counts to the Python frame that made it)."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    st = pstats.Stats(prof)
    rows = [{"function": f"{path.split('/')[-1]}:{line}({name})", "calls": nc, "tottime_ms": tt * 1e3,
             "cumtime_ms": ct * 1e3} for (path, line, name), (_, nc, tt, ct, _) in st.stats.items()]
    return sorted(rows, key=lambda r: -r["tottime_ms"])[:top]


def transfer_bench(image_shape: tuple[int, ...], state_dim: int, horizon: int, action_dim: int,
                   iters: int = 50, warmup: int = 5) -> dict:
    """Fixed host<->device costs of one call, on a trivial jitted program of the policy's input and
    output shapes (so only the transfers and the dispatch are timed): the request as separate arrays
    (dict ``device_put`` + a numpy key) against ONE packed buffer (``Policy.run_batch``), and the result
    fetched after ``block_until_ready`` against fetched directly. Medians in ms."""
    import jax
    import jax.numpy as jnp

    from wam_jax.policy import request_layout

    layout = request_layout(image_shape, state_dim, 1)

    def body(obs, rng):
        z = (obs["image"].astype(jnp.float32).mean() + obs["state"].sum() + obs["prompt_id"][0]
             + obs["embodiment_id"][0] + rng[0].astype(jnp.float32))
        return jnp.zeros((1, horizon, action_dim), jnp.float32) + z

    f_dict = jax.jit(body)

    def packed(buf):
        obs = layout.unpack(buf)
        return body(obs, obs.pop("rng"))

    f_packed = jax.jit(packed)
    # Policy(host_transfer="pinned_host"): the buffer in pinned host memory, the copies inside the program
    from wam_jax.policy import host_transfer_shardings

    pinned, on_device, _ = host_transfer_shardings("pinned_host")

    def packed_from_host(buf):
        return packed(jax.device_put(buf, on_device))

    f_pinned_in = jax.jit(packed_from_host)
    f_pinned = jax.jit(packed_from_host, out_shardings=pinned)
    f_pinned_out = jax.jit(packed, out_shardings=pinned)
    rs = np.random.default_rng(0)
    host = {"image": rs.integers(0, 256, (1, *image_shape), dtype=np.uint8),
            "state": rs.standard_normal((1, state_dim)).astype(np.float32),
            "prompt_id": np.zeros(1, np.int32), "embodiment_id": np.zeros(1, np.int32)}
    key = np.asarray([0, 1], np.uint32)
    variants = {
        "dict_put+numpy_key/block+asarray": lambda: (f_dict(jax.device_put(host), key), True),
        "packed_put/block+asarray": lambda: (f_packed(jax.device_put(layout.pack({**host, "rng": key}))), True),
        "packed_put/asarray": lambda: (f_packed(jax.device_put(layout.pack({**host, "rng": key}))), False),
        "packed_numpy_arg/asarray": lambda: (f_packed(layout.pack({**host, "rng": key})), False),
        "pinned_in/asarray": lambda: (f_pinned_in(jax.device_put(layout.pack({**host, "rng": key}), pinned)), False),
        "packed_put/pinned_out+asarray": lambda: (f_pinned_out(jax.device_put(layout.pack({**host, "rng": key}))),
                                                  False),
        "pinned_in+out/asarray": lambda: (f_pinned(jax.device_put(layout.pack({**host, "rng": key}), pinned)), False),
        # Policy(host_transfer="pinned_out"): the numpy request into the call, the result in pinned memory
        "packed_numpy_arg/pinned_out+asarray": lambda: (f_pinned_out(layout.pack({**host, "rng": key})), False),
    }
    out = {}
    for name, call in variants.items():
        ms = []
        try:
            for i in range(iters + warmup):
                t = time.perf_counter()
                y, block = call()
                if block:
                    y.copy_to_host_async()
                    jax.block_until_ready(y)
                np.asarray(y)
                if i >= warmup:
                    ms.append((time.perf_counter() - t) * 1e3)
        except Exception as e:  # noqa: BLE001 - a variant this runtime refuses is reported by name
            out[name] = {"error": f"{type(e).__name__}: {e}"[:600]}
            continue
        out[name] = _stats(ms)
    return out


def run_closed_loop_bench(policy, args: BenchArgs) -> dict:
    """envs x control steps per second of ``envs.rollout`` (MJX physics + controller + ray-cast
    rendering at every policy query + this policy, all in one jit)."""
    import jax

    from envs.env import Env
    from envs.render_warp import create_renderer
    from envs.rollout import make_rollout

    env = Env(args.task, physics=args.physics, max_envs=args.n_envs)
    h, w, _ = policy.image_shape
    renderer = create_renderer(args.renderer, env, args.n_envs, w, h)
    fn = policy.env_policy_fn(env.task.prompt)
    mb = args.micro_batch or args.n_envs
    run = make_rollout(fn, env.task, args.n_envs, args.n_steps, args.exec_steps, env=env, renderer=renderer,
                       micro_batch=mb)
    t = time.perf_counter()
    jax.block_until_ready(run(policy.params, jax.random.PRNGKey(0)))
    first = time.perf_counter() - t
    times = []
    for i in range(max(1, args.iters // 10)):
        t = time.perf_counter()
        out = jax.block_until_ready(run(policy.params, jax.random.PRNGKey(i + 1)))
        times.append(time.perf_counter() - t)
    best = float(np.median(times))
    n_q = -(-args.n_steps // args.exec_steps)
    return {"task": args.task, "n_envs": args.n_envs, "n_steps": args.n_steps, "exec_steps": args.exec_steps,
            "micro_batch": mb, "compile_and_first_s": first, "rollout_s": best,
            "env_steps_per_s": args.n_envs * args.n_steps / best, "policy_queries_per_s": args.n_envs * n_q / best,
            "physics": args.physics, "renderer": args.renderer, "success_rate": float(np.mean(out["success"])),
            "overflow_envs": int(np.sum(out["overflow"]))}


def _print(res: dict) -> None:
    print(f"\npolicy benchmark: config={res['config']} device={res['device']} ({res['backend']})")
    print(f"{'measurement':<34}{'median ms':>11}{'p99 ms':>10}{'Hz':>10}")
    rows = [(f"Policy.infer (1 obs, {m})", r) for m, r in res["infer_by_host_transfer"].items() if "error" not in r]
    rows.append((f"Policy.infer_batch ({res['infer_batch']['batch']} obs)", res["infer_batch"]))
    if "websocket" in res:
        rows.append(("WebSocket round trip (loopback)", res["websocket"]))
    for name, r in rows:
        print(f"{name:<34}{r['median_ms']:>11.2f}{r['p99_ms']:>10.2f}{r['hz']:>10.1f}")
    for m, i in res["infer_by_host_transfer"].items():
        if "error" not in i:
            print(f"infer breakdown, {m} (medians, ms): prepare {i['prepare_ms']:.3f}, pre {i['pre_ms']:.3f}, "
                  f"pack {i['pack_ms']:.3f}, compute {i['compute_ms']:.2f}, d2h {i['d2h_ms']:.3f}, "
                  f"post {i['post_ms']:.3f}")
    print(f"batch: {res['infer_batch']['obs_per_s']:.1f} obs/s")
    for r in res.get("infer_host_profile", [])[:8]:
        print(f"host profile: {r['tottime_ms']:8.2f} ms own, {r['cumtime_ms']:8.2f} ms cum, {r['calls']:5d} calls  "
              f"{r['function']}")
    for name, r in res.get("transfer", {}).items():
        got = f"median {r['median_ms']:.3f} ms" if "error" not in r else f"FAILED {r['error'][:200]}"
        print(f"transfer only (trivial program), {name}: {got}")
    for m, r in res["infer_by_host_transfer"].items():
        if "error" in r:
            print(f"Policy.infer with host_transfer {m!r} FAILED: {r['error'][:300]}")
    if "websocket" in res:
        w = res["websocket"]
        print(f"websocket: server infer {w['server_infer_median_ms']:.2f} ms, protocol+socket overhead "
              f"{w['overhead_median_ms']:.2f} ms, request {w['request_bytes']} bytes")
    if "closed_loop" in res:
        c = res["closed_loop"]
        print(f"closed loop ({c['task']}, {c['n_envs']} envs x {c['n_steps']} steps, exec {c['exec_steps']}): "
              f"{c['env_steps_per_s']:.1f} env-steps/s, {c['policy_queries_per_s']:.1f} policy queries/s "
              f"(compile+first {c['compile_and_first_s']:.1f} s; {c['physics']} physics, {c['renderer']} renderer)")


@dataclasses.dataclass(frozen=True)
class _Args:
    cfg: configs.Config
    run: BenchArgs


def main(argv=None) -> None:
    import sys

    import tyro

    from wam_jax import cli

    # (module-level _Args instead of cli.parse_with_extra: its locally defined dataclass does not resolve
    # its postponed annotations under tyro)
    name, rest = cli.split_preset(sys.argv[1:] if argv is None else argv, "tiny")
    args = tyro.cli(_Args, default=_Args(configs.get_config(name), BenchArgs()), args=rest,
                    description="Policy.infer / WebSocket latency benchmark. --config NAME picks the preset.")
    print(f"# resolved config (preset {name!r})\n{configs.to_json(args.cfg)}", flush=True)
    run_policy_bench(args.cfg, args.run.out, args.run)


if __name__ == "__main__":
    main()
