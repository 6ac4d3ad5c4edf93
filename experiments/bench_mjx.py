"""MJX closed-loop throughput vs number of envs, against C MuJoCo in a process pool (`make bench-mjx`).

For each n_envs: the full closed loop of envs/rollout.py on the Kick Soccer scene (G1 + ball + goal,
token controller with root assist, policy queries every ``exec_steps`` by the scripted expert, which
runs the tokenizer encoder) with and without egocentric rendering at policy queries (JAX ray caster,
``--size`` px). Reported: control steps/s (50 Hz ticks, 4 physics substeps each), physics steps/s, and
rendered frames/s. Baseline: the same scene and controller gains stepped by C MuJoCo (``mj_step``,
4 substeps per tick, PD targets + the same root-assist wrench in numpy, no policy, no rendering) in a
process pool over all CPU cores — what a user would otherwise run. Ratio = MJX full loop / C MuJoCo.

Writes a table to stdout and JSON to ``--out``. Uses argparse only (the GPU image has no tyro).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time


def _cpu_worker(args):
    """Step ``n`` C MuJoCo envs of the kick scene for ``ticks`` control ticks; returns wall seconds."""
    n, ticks, seed = args
    import mujoco
    import numpy as np

    from envs import g1
    from envs.tasks.base import build_sim, get_task

    sim = build_sim(get_task("kick_soccer"))
    m = sim.model
    r = sim.robot
    rng = np.random.default_rng(seed)
    datas = []
    for _ in range(n):
        d = mujoco.MjData(m)
        d.qpos[:] = sim.qpos0
        d.qpos[r.qpos_joints] += rng.uniform(-0.02, 0.02, g1.NJ)
        mujoco.mj_forward(m, d)
        datas.append(d)
    mass = float(m.body_subtreemass[r.pelvis_body])
    t0 = time.perf_counter()
    for t in range(ticks):
        target = g1.DEFAULT_POSE + 0.05 * np.sin(0.1 * t)
        for d in datas:
            d.ctrl[r.act_joints] = target
            for _ in range(g1.N_SUBSTEPS):
                pos, vel = d.qpos[0:3], d.qvel[0:3]
                f = np.array([1500 * (0 - pos[0]) - 150 * vel[0], 1500 * (0 - pos[1]) - 150 * vel[1],
                              3000 * (g1.DEFAULT_HEIGHT - pos[2]) - 250 * vel[2] + 0.85 * mass * 9.81])
                d.xfrc_applied[r.pelvis_body, :3] = f
                d.xfrc_applied[r.pelvis_body, 3:] = -40 * d.qvel[3:6]
                mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def bench_cpu(total_envs: int, ticks: int, procs: int) -> dict:
    import multiprocessing as mp

    per = max(1, total_envs // procs)
    ctx = mp.get_context("spawn")
    with ctx.Pool(procs) as pool:
        pool.map(_cpu_worker, [(1, 2, i) for i in range(procs)])  # warm-up: imports + model build
        t0 = time.perf_counter()
        pool.map(_cpu_worker, [(per, ticks, i) for i in range(procs)])
        wall = time.perf_counter() - t0
    n = per * procs
    return {"envs": n, "procs": procs, "ticks": ticks, "wall_s": wall, "control_steps_per_s": n * ticks / wall,
            "physics_steps_per_s": n * ticks * 4 / wall}


def bench_mjx(n_envs: int, n_steps: int, exec_steps: int, render_size: int) -> dict:
    import jax

    from envs import tokenizer as tok
    from envs.env import Env
    from envs.experts import kick_soccer as expert
    from envs.render import Renderer
    from envs.rollout import make_rollout

    env = Env("kick_soccer")
    params = tok.load()
    renderer = Renderer.create(env.sim.model, render_size, render_size) if render_size else None

    def policy(p, obs, rng):
        # the expert reads privileged state, not pixels: make the chunk depend on the image so XLA cannot
        # drop the rendering as dead code (a vision policy consumes it the same way)
        chunk = expert.policy(p, obs, rng)
        if "image" in obs:
            chunk = chunk + 0.0 * obs["image"].astype(chunk.dtype).mean()
        return chunk

    run = make_rollout(policy, "kick_soccer", n_envs, n_steps, exec_steps, env=env, renderer=renderer,
                       micro_batch=min(n_envs, 4096))
    t0 = time.perf_counter()
    jax.block_until_ready(run(params, jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(run(params, jax.random.PRNGKey(1)))
    wall = time.perf_counter() - t0
    queries = -(-n_steps // exec_steps)
    res = {"n_envs": n_envs, "n_steps": n_steps, "render": render_size, "compile_s": compile_s, "wall_s": wall,
           "control_steps_per_s": n_envs * n_steps / wall, "physics_steps_per_s": n_envs * n_steps * 4 / wall,
           "nan_envs": int(out["nan"].sum()), "fell": int(out["fell"].sum())}
    if render_size:
        res["frames_per_s"] = n_envs * queries / wall
    return res


def bench_sonic_decoder(n_envs: int, iters: int = 20) -> dict:
    """SONIC-shaped decoder MLP (994 -> ... -> 29, ~10 M params, random weights) at 50 Hz x n_envs."""
    import jax
    import jax.numpy as jnp

    from envs import controller as ctl

    params = ctl.sonic_init(0)
    f = jax.jit(ctl.sonic_apply)
    tok = jnp.zeros((n_envs, 64))
    hist = jnp.zeros((n_envs, ctl.SONIC_HIST, ctl.SONIC_PROPRIO))
    jax.block_until_ready(f(params, tok, hist))
    t0 = time.perf_counter()
    for _ in range(iters):
        out = f(params, tok, hist)
    jax.block_until_ready(out)
    dt = (time.perf_counter() - t0) / iters
    n_params = sum(w.size + b.size for w, b in params)
    return {"n_envs": n_envs, "params": int(n_params), "ms_per_call": dt * 1e3, "decodes_per_s": n_envs / dt}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="256,1024,4096,8192")
    ap.add_argument("--no-render-envs", default="1024,8192", help="sizes also measured without rendering")
    ap.add_argument("--steps", type=int, default=64, help="control steps per timed rollout")
    ap.add_argument("--exec-steps", type=int, default=8)
    ap.add_argument("--size", type=int, default=64, help="render resolution (square)")
    ap.add_argument("--cpu-envs", type=int, default=0, help="C MuJoCo envs (0 = 8 per core)")
    ap.add_argument("--cpu-ticks", type=int, default=100)
    ap.add_argument("--budget-s", type=float, default=1e9, help="skip remaining MJX sizes after this much time")
    ap.add_argument("--skip-cpu", action="store_true")
    ap.add_argument("--out", default="runs/bench_mjx.json")
    a = ap.parse_args(argv)

    import jax

    from envs.render import warp_status

    t_start = time.perf_counter()
    dev = jax.devices()[0]
    info = {"device": getattr(dev, "device_kind", str(dev)), "backend": jax.default_backend(),
            "cpu_cores": os.cpu_count(), "jax": jax.__version__, "python": platform.python_version(),
            "warp_renderer": warp_status(), "date": time.strftime("%Y-%m-%d")}
    print(json.dumps(info), flush=True)
    rows = []
    sizes = [int(x) for x in a.envs.split(",") if x]
    plain = {int(x) for x in a.no_render_envs.split(",") if x}
    for n in sizes:
        for size in ([a.size] if a.size else []) + ([0] if n in plain or not a.size else []):
            if time.perf_counter() - t_start > a.budget_s:
                print(f"budget reached: skipping n_envs={n} render={size}", flush=True)
                continue
            try:
                r = bench_mjx(n, a.steps, a.exec_steps, size)
            except Exception as e:  # noqa: BLE001 - record OOM etc. and go on
                r = {"n_envs": n, "render": size, "error": f"{type(e).__name__}: {str(e)[:300]}"}
            print(json.dumps(r), flush=True)
            rows.append(r)
    try:
        sonic = bench_sonic_decoder(max(sizes) if sizes else 1024)
    except Exception as e:  # noqa: BLE001
        sonic = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
    print(json.dumps({"sonic_decoder": sonic}), flush=True)
    cpu = None
    if not a.skip_cpu:
        procs = os.cpu_count() or 1
        cpu = bench_cpu(a.cpu_envs or 8 * procs, a.cpu_ticks, procs)
        print(json.dumps({"cpu": cpu}), flush=True)
    print("\n| n_envs | render | control steps/s | physics steps/s | frames/s | compile s | x C MuJoCo |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        if "error" in r:
            print(f"| {r['n_envs']} | {r['render']} | error: {r['error'][:60]} | | | | |")
            continue
        ratio = r["control_steps_per_s"] / cpu["control_steps_per_s"] if cpu else float("nan")
        fps = f"{r['frames_per_s']:.0f}" if "frames_per_s" in r else "-"
        print(f"| {r['n_envs']} | {r['render'] or 'off'} | {r['control_steps_per_s']:.0f} | "
              f"{r['physics_steps_per_s']:.0f} | {fps} | {r['compile_s']:.0f} | {ratio:.1f} |")
    if cpu:
        print(f"| C MuJoCo x{cpu['procs']} procs ({cpu['envs']} envs) | off | {cpu['control_steps_per_s']:.0f} | "
              f"{cpu['physics_steps_per_s']:.0f} | - | - | 1.0 |")
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out, "w") as f:
        json.dump({"info": info, "mjx": rows, "cpu": cpu, "sonic_decoder": sonic}, f, indent=2)
    print(f"wrote {a.out}", flush=True)


if __name__ == "__main__":
    main()
