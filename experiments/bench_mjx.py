"""MJX closed-loop throughput vs number of envs, against C MuJoCo in a process pool (`make bench-mjx`).

For each n_envs, with and without egocentric rendering: the full closed loop of envs/rollout.py
(``make_rollout``: one jitted program) on the Kick Soccer scene (G1 + ball + goal, token controller with
root assist ``--assist``, policy queries every ``exec_steps`` by the scripted expert, which runs the
tokenizer encoder; with rendering, the JAX ray caster at ``--size`` px at every query). Reported: control
steps/s (50 Hz ticks, 4 physics substeps each), physics steps/s, rendered frames/s.

Rendering is really measured: the expert reads privileged state, so the bench policy folds
``1e-30 * mean(image)`` into the chunk (a no-op on the values, but XLA cannot drop the renderer as dead
code), the rollout returns env 0's frames, whose pixel sum is reported (``frame_checksum``), and the
XLA cost analysis of each program is recorded (``flops``): the rendering program must cost more.

Baselines on the same machine, all CPU cores: (a) the same scene and gains stepped by C MuJoCo
(``mj_step``, 4 substeps per tick, PD targets + the same root-assist wrench recomputed per substep in
numpy, no policy, no rendering) in a process pool -- what a user would otherwise run; (b) C physics only
(``mujoco.rollout``, C threads, constant targets, no assist, no Python per step): the C upper bound.
Each baseline is the fastest of ``--cpu-reps`` timed runs of ``--cpu-ticks`` ticks.
Ratio = MJX full loop / (a); ``x C phys`` = MJX / (b).

One call compiles every (n_envs, render) program concurrently in threads (XLA compiles in C++, so the
compiles overlap on a many-core host), then times them one by one, then runs the CPU baselines.
``--deadline-s`` bounds the whole run: remaining timings are skipped (and said so) and the JSON is
written after every measurement, so a killed run still leaves its numbers.

``--physics jax,warp`` times each size with MJX-JAX and with MJX-Warp (``Env(physics="warp")``, needs
``warp-lang``; one warp Env sized for the largest batch). A physics that cannot run here is reported as
such in its rows and the others still run. ``--renderers jax,warp`` adds, for the warp physics, MuJoCo
Warp's ray tracer (envs/render_warp.py, one per batch size) next to the JAX ray caster.

Writes ``bench_mjx.json`` and ``bench_mjx.md`` (the table) into ``--out`` (a directory). Uses argparse
only (the GPU image has no tyro). Root assist: every row carries the ``assist`` it ran with.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import json
import os
import platform
import time


# ----------------------------------------------------------------------------------- C MuJoCo
def _cpu_worker(args):
    """Step ``n`` C MuJoCo envs of the kick scene for ``ticks`` control ticks; returns wall seconds."""
    n, ticks, seed, assist, opts = args
    import mujoco
    import numpy as np

    from envs import g1
    from envs.tasks.base import build_sim, get_task

    sim = build_sim(get_task("kick_soccer"), g1.RobotOptions(**opts))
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
                d.xfrc_applied[r.pelvis_body, :3] = assist * f
                d.xfrc_applied[r.pelvis_body, 3:] = -40 * assist * d.qvel[3:6]
                mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def bench_cpu(total_envs: int, ticks: int, procs: int, assist: float, opts: dict, reps: int = 3) -> dict:
    """(a) closed-loop C MuJoCo in a spawn process pool (one process per core); the fastest of ``reps``
    timed runs (a short run on a busy host reads slow, and the ratio should not gain from that)."""
    import multiprocessing as mp

    if reps < 1:
        raise ValueError(f"--cpu-reps must be >= 1, got {reps}")
    per = max(1, total_envs // procs)
    ctx = mp.get_context("spawn")
    walls = []
    with ctx.Pool(procs) as pool:
        pool.map(_cpu_worker, [(1, 2, i, assist, opts) for i in range(procs)])  # warm-up: imports, model build
        for _ in range(reps):
            t0 = time.perf_counter()
            pool.map(_cpu_worker, [(per, ticks, i, assist, opts) for i in range(procs)])
            walls.append(time.perf_counter() - t0)
    n, wall = per * procs, min(walls)
    return {"kind": "C MuJoCo closed loop (mj_step + numpy PD/assist per substep)", "envs": n, "procs": procs,
            "ticks": ticks, "assist": assist, "wall_s": wall, "walls_s": walls,
            "control_steps_per_s": n * ticks / wall, "physics_steps_per_s": n * ticks * 4 / wall}


def bench_cpu_physics(total_envs: int, ticks: int, threads: int, opts: dict, reps: int = 3) -> dict:
    """(b) C physics only: ``mujoco.rollout`` over ``threads`` C threads, constant PD targets, no assist;
    the fastest of ``reps`` timed runs."""
    import mujoco
    import numpy as np
    from mujoco import rollout

    from envs import g1
    from envs.tasks.base import build_sim, get_task

    if reps < 1:
        raise ValueError(f"--cpu-reps must be >= 1, got {reps}")
    sim = build_sim(get_task("kick_soccer"), g1.RobotOptions(**opts))
    m, r = sim.model, sim.robot
    d = mujoco.MjData(m)
    d.qpos[:] = sim.qpos0
    d.ctrl[r.act_joints] = g1.DEFAULT_POSE
    d.ctrl[r.act_fingers] = g1.GRIPPER_MAX
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    init = np.tile(state, (total_envs, 1))
    ctrl = np.tile(d.ctrl, (total_envs, 1, 1))
    datas = [mujoco.MjData(m) for _ in range(threads)]
    nstep = ticks * g1.N_SUBSTEPS
    rollout.rollout(m, datas, init, ctrl, nstep=8)  # warm-up (thread pool, allocations)
    walls = []
    for _ in range(reps):
        t0 = time.perf_counter()
        rollout.rollout(m, datas, init, ctrl, nstep=nstep)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    return {"kind": "C MuJoCo physics only (mujoco.rollout, C threads)", "envs": total_envs, "threads": threads,
            "ticks": ticks, "assist": 0.0, "wall_s": wall, "walls_s": walls,
            "control_steps_per_s": total_envs * ticks / wall,
            "physics_steps_per_s": total_envs * nstep / wall}


# ----------------------------------------------------------------------------------- MJX
def scene_info(env, opts: dict) -> dict:
    """Contact budget of the benchmark scene: candidate geom pairs, contacts, constraint rows."""
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver as cd

    from envs import g1

    m = env.sim.model
    d = mjx.make_data(env.mx)
    return {"task": env.task.name, "nv": int(m.nv), "geom_pairs": sum(len(v) for v in cd._geom_groups(m).values()),
            "contacts": int(d._impl.contact.dist.shape[0]), "constraint_rows": int(d._impl.efc_J.shape[0]),
            "solver": {"iterations": int(m.opt.iterations), "ls_iterations": int(m.opt.ls_iterations),
                       "cone": int(m.opt.cone), "jacobian": int(m.opt.jacobian)},
            "robot_options": dataclasses.asdict(g1.RobotOptions(**opts))}


def make_program(env, params, n_envs: int, n_steps: int, exec_steps: int, renderer):
    """The jitted closed loop for one size, lowered (not compiled yet)."""
    import jax

    from envs.experts import kick_soccer as expert
    from envs.rollout import make_rollout

    def policy(p, obs, rng):
        chunk = expert.policy(p, obs, rng)
        if "image" in obs:  # consume every pixel (see module docstring); 1e-30 keeps the values unchanged
            chunk = chunk + 1e-30 * obs["image"].astype(chunk.dtype).mean()
        return chunk

    run = make_rollout(policy, env.task, n_envs, n_steps, exec_steps, env=env, renderer=renderer,
                       micro_batch=min(n_envs, 4096), n_video=1 if renderer is not None else 0)
    return run.lower(params, jax.random.PRNGKey(0))


def time_program(compiled, params, n_envs, n_steps, exec_steps, render, min_s: float = 1.0) -> dict:
    import jax
    import numpy as np

    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(params, jax.random.PRNGKey(1)))  # first run: allocations
    first_s = time.perf_counter() - t0
    walls = []
    while not walls or (sum(walls) < min_s and len(walls) < 3):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(params, jax.random.PRNGKey(2 + len(walls))))
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    queries = -(-n_steps // exec_steps)
    res = {"n_envs": n_envs, "n_steps": n_steps, "render": render, "first_run_s": first_s, "wall_s": wall,
           "reps": len(walls), "control_steps_per_s": n_envs * n_steps / wall,
           "physics_steps_per_s": n_envs * n_steps * 4 / wall,
           "nan_envs": int(np.asarray(out["nan"]).sum()), "fell": int(np.asarray(out["fell"]).sum()),
           "overflow_envs": int(np.asarray(out["overflow"]).sum()),
           "success": int(np.asarray(out["success"]).sum())}
    if render:
        frames = np.asarray(out["frames"])
        res["frames_per_s"] = n_envs * queries / wall
        res["frame_checksum"] = int(frames.astype(np.int64).sum())
        res["frame_std"] = float(frames.std())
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


# ----------------------------------------------------------------------------------- report
def table(rows, cpu, cpu_phys) -> str:
    ref = cpu["control_steps_per_s"] if cpu else None
    refp = cpu_phys["control_steps_per_s"] if cpu_phys else None
    lines = ["| physics | n_envs | rendering | control steps/s | physics steps/s | frames/s | compile s | x C MuJoCo "
             "| x C phys | assist |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        rend = f"{r['render']}x{r['render']} {r.get('renderer', 'jax')}" if r["render"] else "off"
        if "error" in r or "skipped" in r:
            why = r.get("error") or r.get("skipped")
            lines.append(f"| {r['physics']} | {r['n_envs']} | {rend} | {why[:80]} | | | | | | {r['assist']} |")
            continue
        x = f"{r['control_steps_per_s'] / ref:.1f}" if ref else "-"
        xp = f"{r['control_steps_per_s'] / refp:.1f}" if refp else "-"
        fps = f"{r['frames_per_s']:,.0f}" if "frames_per_s" in r else "-"
        lines.append(f"| {r['physics']} | {r['n_envs']} | {rend} | {r['control_steps_per_s']:,.0f} | {r['physics_steps_per_s']:,.0f} "
                     f"| {fps} | {r.get('compile_s', float('nan')):.0f} | {x} | {xp} | {r['assist']} |")
    for c in (cpu, cpu_phys):
        if c:
            who = f"{c.get('procs', c.get('threads'))} {'procs' if 'procs' in c else 'threads'}"
            lines.append(f"| C MuJoCo | {c['kind']}, {who}, {c['envs']} envs | off | {c['control_steps_per_s']:,.0f} | "
                         f"{c['physics_steps_per_s']:,.0f} | - | - | - | - | {c['assist']} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="256,1024,4096,8192,16384")
    ap.add_argument("--render", default="both", choices=["both", "on", "off"])
    ap.add_argument("--physics", default="jax,warp", help="comma list of MJX physics: jax, warp")
    ap.add_argument("--renderers", default="jax,warp",
                    help="comma list of renderers when rendering: jax (ray caster), warp (warp physics only)")
    ap.add_argument("--steps", type=int, default=64, help="control steps per timed rollout")
    ap.add_argument("--exec-steps", type=int, default=8)
    ap.add_argument("--size", type=int, default=64, help="render resolution (square)")
    ap.add_argument("--assist", type=float, default=1.0, help="root-assist strength (reported with every row)")
    ap.add_argument("--iterations", type=int, default=None,
                    help="override RobotOptions.iterations (Newton iterations; C MuJoCo gets the same)")
    ap.add_argument("--ls-iterations", type=int, default=None, help="override RobotOptions.ls_iterations")
    ap.add_argument("--max-contact-points", type=int, default=None, help="override RobotOptions (-1 = all)")
    ap.add_argument("--arm-floor-contacts", action="store_true", help="arms collide with the floor (old scene)")
    ap.add_argument("--compile-workers", type=int, default=0, help="concurrent compiles (0 = all programs)")
    ap.add_argument("--cpu-envs", type=int, default=0, help="C MuJoCo envs (0 = 8 per core)")
    ap.add_argument("--cpu-ticks", type=int, default=100)
    ap.add_argument("--cpu-reps", type=int, default=3, help="C baselines: the fastest of this many timed runs")
    ap.add_argument("--skip-cpu", action="store_true")
    ap.add_argument("--deadline-s", type=float, default=1e9,
                    help="skip remaining MJX timings past this many seconds (CPU baselines still run)")
    ap.add_argument("--out", default="runs/bench_mjx", help="output directory (bench_mjx.json, bench_mjx.md)")
    a = ap.parse_args(argv)

    import jax

    from envs import controller as ctl
    from envs import g1
    from envs import tokenizer as tok
    from envs.env import PHYSICS, Env, warp_physics_status
    from envs.render import Renderer, warp_status
    from envs.render_warp import RENDERERS, create_renderer
    from envs.tasks.base import build_sim, get_task

    t_start = time.perf_counter()
    os.makedirs(a.out, exist_ok=True)
    json_path, md_path = os.path.join(a.out, "bench_mjx.json"), os.path.join(a.out, "bench_mjx.md")
    dev = jax.devices()[0]
    info = {"device": getattr(dev, "device_kind", str(dev)), "backend": jax.default_backend(),
            "cpu_cores": os.cpu_count(), "jax": jax.__version__, "python": platform.python_version(),
            "warp_renderer": warp_status(), "warp_physics": warp_physics_status(), "date": time.strftime("%Y-%m-%d %H:%M"), "assist": a.assist,
            "steps": a.steps, "exec_steps": a.exec_steps, "size": a.size}
    try:
        import mujoco

        info["mujoco"] = mujoco.__version__
    except ImportError:
        pass
    overrides = (("iterations", a.iterations), ("ls_iterations", a.ls_iterations),
                 ("max_contact_points", a.max_contact_points))
    opts = {k: v for k, v in overrides if v is not None}
    if a.arm_floor_contacts:
        opts["arm_floor_contacts"] = True
    physics = [p for p in a.physics.split(",") if p]
    if not physics or any(p not in PHYSICS for p in physics):
        ap.error(f"--physics takes a comma list of {PHYSICS}, got {a.physics!r}")
    sim = build_sim(get_task("kick_soccer"), g1.RobotOptions(**opts))
    controller = ctl.TokenController(cfg=ctl.ControllerConfig(assist=a.assist))
    env = Env(sim.task, sim=sim, controller=controller)
    info["scene"] = scene_info(env, opts)
    print(json.dumps(info), flush=True)
    params = tok.load()
    renderer = Renderer.create(env.sim.model, a.size, a.size)
    sizes = [int(x) for x in a.envs.split(",") if x]
    envs, unavailable = {"jax": env}, {}
    if "warp" in physics:
        try:
            envs["warp"] = Env(sim.task, sim=sim, controller=controller, physics="warp", max_envs=max(sizes))
        except Exception as e:  # noqa: BLE001 - e.g. warp-lang not installed on this machine: say so, go on
            unavailable["warp"] = f"{type(e).__name__}: {str(e)[:200]}"
            print(f"MJX-Warp physics unavailable: {unavailable['warp']}", flush=True)
    renderers = [x for x in a.renderers.split(",") if x]
    if not renderers or any(x not in RENDERERS for x in renderers):
        ap.error(f"--renderers takes a comma list of {RENDERERS}, got {a.renderers!r}")

    def render_modes(p):  # renderer names and/or "off"; the Warp renderer draws warp envs only
        on = [x for x in renderers if x == "jax" or p == "warp"]
        return {"both": on + ["off"], "on": on, "off": ["off"]}[a.render]

    configs = [(p, n, r) for p in physics for n in sizes for r in render_modes(p)]
    state = {"info": info, "mjx": [], "cpu": None, "cpu_physics": None, "sonic_decoder": None}

    def dump():
        with open(json_path, "w") as f:
            json.dump(state, f, indent=2)

    # 1. lower every program (tracing is Python: sequential), compile them concurrently in threads, and
    #    time each one as soon as it is compiled (largest sizes first: a deadline cuts the small ones)
    configs.sort(key=lambda c: (-c[1], c[2] == "off", c[0], c[2]))
    lowered, warp_renderers = {}, {}  # a WarpRenderer must outlive the programs that call it (its buffers)
    for p, n, r in configs:
        if p in envs:
            rend = None if r == "off" else renderer  # one JAX caster serves every size
            if r == "warp":
                rend = warp_renderers[n] = create_renderer("warp", envs[p], n, a.size, a.size)
            lowered[(p, n, r)] = make_program(envs[p], params, n, a.steps, a.exec_steps, rend)
    print(f"lowered {len(lowered)} programs in {time.perf_counter() - t_start:.0f} s", flush=True)

    def compile_one(key):
        t0 = time.perf_counter()
        return lowered[key].compile(), time.perf_counter() - t0

    workers = a.compile_workers or max(1, len(configs))
    pool = cf.ThreadPoolExecutor(max_workers=workers)
    futs = {k: pool.submit(compile_one, k) for k in configs if k in lowered}
    t_compile = time.perf_counter()
    for p, n, r in configs:
        size = 0 if r == "off" else a.size
        base = {"physics": p, "n_envs": n, "render": size, "renderer": r, "assist": a.assist}
        left = a.deadline_s - (time.perf_counter() - t_start)
        if p in unavailable:
            row = {**base, "error": f"unavailable: {unavailable[p]}"}
            print(json.dumps(row), flush=True)
            state["mjx"].append(row)
            continue
        try:
            c, cs = futs[(p, n, r)].result(timeout=max(left, 0.0))
        except cf.TimeoutError:
            row = {**base, "skipped": f"deadline {a.deadline_s:.0f} s reached (not compiled/timed)"}
        except Exception as e:  # noqa: BLE001 - e.g. out of memory at a large size: record, go on
            row = {**base, "error": f"compile: {type(e).__name__}: {str(e)[:300]}"}
        else:
            print(f"compiled physics={p} n_envs={n} renderer={r} in {cs:.0f} s", flush=True)
            if time.perf_counter() - t_start > a.deadline_s:
                row = {**base, "skipped": f"deadline {a.deadline_s:.0f} s reached (compiled, not timed)"}
            else:
                try:
                    row = {**base, **time_program(c, params, n, a.steps, a.exec_steps, size), "compile_s": cs}
                    cost = c.cost_analysis()
                    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
                    row["flops"] = float((cost or {}).get("flops", float("nan")))
                except Exception as e:  # noqa: BLE001 - OOM at run time
                    row = {**base, "error": f"{type(e).__name__}: {str(e)[:300]}"}
            del c
        print(json.dumps(row), flush=True)
        state["mjx"].append(row)
        dump()
    info["compile_and_time_wall_s"] = time.perf_counter() - t_compile
    pool.shutdown(wait=False, cancel_futures=True)
    lowered.clear()
    # rendering must cost something: same size with and without rendering
    for p, n in ((p, n) for p in physics for n in sizes):
        rows = [r for r in state["mjx"] if r["physics"] == p and r["n_envs"] == n and "flops" in r]
        off = next((r for r in rows if not r["render"]), None)
        for on in (r for r in rows if r["render"] and off):
            on["render_flops_extra"] = on["flops"] - off["flops"]
            if not on["flops"] > off["flops"]:
                print(f"WARNING physics={p} n_envs={n}: the rendering program is not more expensive than the plain one "
                      f"({on['flops']:.3g} vs {off['flops']:.3g} flops): was the renderer dropped?", flush=True)

    try:
        state["sonic_decoder"] = bench_sonic_decoder(max(sizes) if sizes else 1024)
    except Exception as e:  # noqa: BLE001
        state["sonic_decoder"] = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
    print(json.dumps({"sonic_decoder": state["sonic_decoder"]}), flush=True)
    dump()

    # 3. CPU baselines on every core of this machine
    if not a.skip_cpu:
        procs = os.cpu_count() or 1
        n_cpu = a.cpu_envs or 8 * procs
        for key, fn in (("cpu", lambda: bench_cpu(n_cpu, a.cpu_ticks, procs, a.assist, opts, a.cpu_reps)),
                        ("cpu_physics", lambda: bench_cpu_physics(n_cpu, a.cpu_ticks, procs, opts, a.cpu_reps))):
            try:
                state[key] = fn()
            except Exception as e:  # noqa: BLE001
                state[key] = None
                print(f"{key} baseline failed: {type(e).__name__}: {e}", flush=True)
            print(json.dumps({key: state[key]}), flush=True)
            dump()
    md = table(state["mjx"], state["cpu"], state["cpu_physics"])
    sc = info["scene"]
    head = (f"{info['device']} ({info['cpu_cores']} CPU cores), jax {info['jax']}, {info['date']}; scene "
            f"{sc['task']}: {sc['geom_pairs']} geom pairs, {sc['contacts']} contacts, {sc['constraint_rows']} "
            f"constraint rows; root assist {a.assist}; {a.steps} control steps, policy every {a.exec_steps}; "
            f"robot options {opts or 'default'}\n\n")
    with open(md_path, "w") as f:
        f.write(head + md + "\n")
    print("\n" + head + md, flush=True)
    info["total_s"] = time.perf_counter() - t_start
    dump()
    print(f"wrote {json_path} and {md_path} ({info['total_s']:.0f} s)", flush=True)
    if any(not f.done() for f in futs.values()):
        os._exit(0)  # compiles still running past the deadline: do not wait for them


if __name__ == "__main__":
    main()
