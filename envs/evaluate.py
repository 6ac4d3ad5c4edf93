"""Closed-loop evaluation over tasks x N parallel envs: results.json, results.md, bar chart, videos.

Backends: ``mjx`` (envs/rollout.py: vmap over envs, scan over control steps, rendering at policy
queries) and ``cpu`` (envs/cpu_sim.py: the same env functions on C MuJoCo, for CPU-only machines where
MJX compile of the G1 scene costs minutes); ``auto`` picks mjx when JAX sees an accelerator. Every
result records the root-assist strength used (0 = fully physical).

:func:`evaluate_tasks` runs the mjx backend as :class:`envs.rollout.StepRollout`: the policy query is
compiled ONCE for all tasks when it reads only task-independent observation keys (the MotionWAM policy:
image + raw proprio + prompt id, see :func:`wam_env_policy`; random tokens: nothing), and each task's
physics + render program is compiled in a background thread while the previous task runs. Each result
records its compile and run seconds.

``physics`` (mjx backend): "jax" (MJX-JAX) or "warp" (MJX-Warp, envs/env.py); a warp result whose
contacts overflowed Warp's buffers raises instead of being reported. ``renderer``: "jax" (the ray caster
of envs/render.py, the default) or "warp" (MuJoCo Warp's ray tracer, envs/render_warp.py; warp physics
only).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs import controller as ctl
from envs import tokenizer as tok
from envs.env import Env
from envs.experts import common
from envs.render_warp import RENDERERS, create_renderer
from envs.tasks.base import get_task, list_tasks


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95% interval for k successes out of n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def expert_policy(task_name: str):
    """envs/experts/<task>.py ``policy``; raises naming the file when the task has no expert."""
    try:
        mod = importlib.import_module(f"envs.experts.{task_name}")
    except ModuleNotFoundError as e:
        raise KeyError(f"task {task_name!r} has no scripted expert (expected envs/experts/{task_name}.py "
                       f"with a `policy(params, obs, rng)` function)") from e
    return mod.policy


def tasks_with_experts() -> list[str]:
    return [t for t in list_tasks() if importlib.util.find_spec(f"envs.experts.{t}") is not None]


def resolve_policy(kind: str, task_name: str):
    if kind == "expert":
        return expert_policy(task_name)
    if kind == "random":
        return common.random_token_policy
    raise ValueError(f"unknown --run.policy {kind!r}; choose 'expert' or 'random'")


def _write_video(path: Path, frames: np.ndarray, fps: int) -> None:
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height = frames.shape[2], frames.shape[1]
        s.pix_fmt = "yuv420p"
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


@dataclasses.dataclass
class TaskResult:
    task: str
    prompt: str
    n: int
    successes: int
    success_rate: float
    ci95: tuple[float, float]
    mean_time_to_success_s: float | None
    falls: int
    nan_envs: int
    seconds: float
    compile_seconds: float | None = None  # mjx: this task's physics + render compile (background thread)
    control_steps: int | None = None  # control steps run (the loop stops once every env is done)


def evaluate_task(task_name: str, policy_kind: str, *, n_envs: int, n_steps: int, exec_steps: int, seed: int,
                  root_assist: float, backend: str, render_size: int, micro_batch: int, latency_steps: int,
                  num_videos: int, out_dir: Path, progress=None, policy_fn=None,
                  policy_params=None, physics: str = "jax") -> TaskResult:
    task = get_task(task_name)
    params = tok.load()
    controller = ctl.TokenController(params, ctl.ControllerConfig(assist=root_assist))
    if physics != "jax" and backend != "mjx":
        raise ValueError(f"physics={physics!r} needs the mjx backend (the cpu backend steps C MuJoCo)")
    env = Env(task, controller, physics=physics, max_envs=n_envs)
    steps = n_steps or env.episode_steps
    policy = resolve_policy(policy_kind, task_name) if policy_fn is None else policy_fn
    pparams = params if policy_fn is None else policy_params  # e.g. wam_jax.policy.Policy.params
    t0 = time.time()
    rng = jax.random.PRNGKey(seed)
    video = None
    if backend == "mjx":
        from envs.render import Renderer
        from envs.rollout import make_rollout

        renderer = Renderer.create(env.sim.model, render_size, render_size)
        run = make_rollout(policy, task, n_envs, steps, exec_steps, env=env, renderer=renderer,
                           micro_batch=micro_batch, latency_steps=latency_steps, n_video=num_videos)
        out = jax.device_get(run(pparams, rng))
        check_overflow(task_name, out)
        succ, st, fell, nan = out["success"], out["success_t"], out["fell"], out["nan"]
        if num_videos:
            video = np.asarray(out["frames"])[:, 0]  # first env, one frame per policy query
            fps = max(1, round(50 / exec_steps))
    elif backend == "cpu":
        from envs.cpu_sim import rollout_cpu
        from envs.render import Renderer, View

        frames = []
        renderer = Renderer.create(env.sim.model, render_size, render_size) if num_videos else None
        render = jax.jit(renderer.render) if renderer else None

        def record(sim, state):
            if renderer is not None and int(state.t[0]) % 4 == 0:
                d = sim.datas[0]
                view = View(d.cam_xpos, d.cam_xmat, d.geom_xpos, d.geom_xmat)
                frames.append(np.asarray(render(view)[0]))

        if latency_steps:
            raise ValueError("latency_steps is only modelled by the mjx backend; use --run.backend mjx")
        state = rollout_cpu(env, policy, pparams, rng, n_envs, steps, exec_steps, record=record, progress=progress)
        succ, st, fell, nan = (np.asarray(x) for x in (state.success, state.success_t, state.fell, state.nan))
        if frames:
            video, fps = np.stack(frames), 12
    else:
        raise ValueError(f"unknown backend {backend!r}; choose auto, mjx or cpu")
    if video is not None:
        _write_video(out_dir / f"{task_name}.mp4", video, fps)
    return _result(task, np.asarray(succ), np.asarray(st), fell, nan, n_envs, time.time() - t0)


def check_overflow(task_name: str, out: dict) -> None:
    """Raise if any env of a rollout overflowed MJX-Warp's contact / constraint buffers."""
    n = int(np.sum(out["overflow"]))
    if n:
        raise RuntimeError(f"{task_name}: {n} of {len(out['overflow'])} envs overflowed MJX-Warp's contact or "
                           "constraint buffers (their physics dropped contacts); build the Env with larger "
                           "contacts_per_env / constraints_per_env (envs/env.py)")


def _result(task, succ, st, fell, nan, n_envs, seconds, **kw) -> TaskResult:
    k = int(np.sum(succ))
    tts = st[st >= 0]
    return TaskResult(task=task.name, prompt=task.prompt, n=n_envs, successes=k, success_rate=k / n_envs,
                      ci95=wilson(k, n_envs), mean_time_to_success_s=float(np.mean(tts) * 0.02) if len(tts) else None,
                      falls=int(np.sum(fell)), nan_envs=int(np.sum(nan)), seconds=seconds, **kw)


def wam_env_policy(policy):
    """The per-env rollout policy of a ``wam_jax.policy.Policy`` that reads only task-independent
    observation keys (``OBS_KEYS``): image, raw proprio and the task's prompt id, so ONE compiled query
    serves every task (``Policy.env_policy_fn`` bakes the prompt in: one program per task)."""
    if policy.state_fn_jax is None:
        raise ValueError("the MJX evaluator needs a policy with an on-device raw-state transform "
                         "(single-column embodiment)")

    def fn(params, obs, rng):
        batched = {"image": obs["image"][None], "state": obs["proprio"][None], "prompt_id": obs["prompt_id"][None]}
        return policy.sample_fn_raw(params, batched, rng)[0]

    return fn


WAM_OBS_KEYS = ("image", "proprio", "prompt_id")


def evaluate_tasks(tasks, policy_kind: str, *, n_envs: int, n_steps: int, exec_steps: int, seed: int,
                   root_assist: float, backend: str, render_size: int, micro_batch: int, latency_steps: int,
                   num_videos: int, out_dir: Path, wam_policy=None, progress=None, log=print,
                   chunk_shape: tuple[int, ...] | None = None, compile_only: bool = False,
                   physics: str = "jax", renderer: str = "jax") -> list[TaskResult]:
    """Evaluate ``tasks`` (names) with ``policy_kind`` (expert | random) or a ``wam_jax.policy.Policy``
    (``wam_policy``); mjx: shared policy compile + per-task physics compiled ahead of the runs in a
    background thread (see the module docstring); cpu: :func:`evaluate_task` per task.

    ``compile_only`` (mjx): only build, reset and compile every task's physics + render programs for
    action chunks of ``chunk_shape`` (n_envs, H, 66) and return [] -- with JAX's persistent compilation
    cache on, a later evaluation with the same eval settings loads them instead of compiling (``make
    demo`` does this while it trains; the programs do not depend on the policy)."""
    tasks = list(tasks)
    if backend == "cpu":
        if physics != "jax" or renderer != "jax":
            raise ValueError(f"physics={physics!r} / renderer={renderer!r} need the mjx backend (the cpu backend "
                             "steps C MuJoCo and draws with the JAX ray caster)")
        if wam_policy is not None:
            raise ValueError("the MotionWAM policy sees rendered images: use --run.backend mjx")
        out = []
        for name in tasks:
            r = evaluate_task(name, policy_kind, n_envs=n_envs, n_steps=n_steps, exec_steps=exec_steps, seed=seed,
                              root_assist=root_assist, backend="cpu", render_size=render_size,
                              micro_batch=micro_batch, latency_steps=latency_steps, num_videos=num_videos,
                              out_dir=out_dir, progress=None if progress is None else
                              (lambda it, n=name: progress(it, desc=n, leave=False)))
            log(_line(r))
            out.append(r)
        return out
    if backend != "mjx":
        raise ValueError(f"unknown backend {backend!r}; choose auto, mjx or cpu")
    if renderer not in RENDERERS or (renderer == "warp" and physics != "warp"):  # before any compile
        raise ValueError(f"renderer must be one of {RENDERERS} ('warp' with physics='warp'); got renderer="
                         f"{renderer!r}, physics={physics!r}")
    from concurrent.futures import ThreadPoolExecutor

    from envs.rollout import StepRollout, make_query

    params = tok.load()
    controller = ctl.TokenController(params, ctl.ControllerConfig(assist=root_assist))
    rng = jax.random.PRNGKey(seed)
    shared = None
    if wam_policy is not None:
        h, w, _ = wam_policy.image_shape
        if (h, w) != (render_size, render_size):
            raise ValueError(f"the policy expects {h}x{w} images; set --eval.render-size {h}")
        shared = make_query(wam_env_policy(wam_policy), n_envs, micro_batch, WAM_OBS_KEYS)
        pparams = wam_policy.params
        pids = {t: jnp.full((n_envs,), wam_policy.prompt_id(get_task(t).prompt), jnp.int32) for t in tasks}
    elif policy_kind == "random":
        shared = make_query(common.random_token_policy, n_envs, micro_batch, ())
        pparams = params
    else:
        pparams = params

    def query_for(name):
        if wam_policy is not None:
            return lambda p, obs, key: shared(p, {**obs, "prompt_id": pids[name]}, key)
        if shared is not None:
            return shared
        return make_query(resolve_policy(policy_kind, name), n_envs, micro_batch)

    if wam_policy is not None:
        chunk_shape = (n_envs, wam_policy.horizon, wam_policy.action_dim)

    def prepare(name):
        t0 = time.time()
        env = Env(get_task(name), controller, physics=physics, max_envs=n_envs)
        steps = n_steps or env.episode_steps
        sr = StepRollout(env.task, n_envs, steps, exec_steps, env=env, latency_steps=latency_steps,
                         renderer=create_renderer(renderer, env, n_envs, render_size, render_size),
                         n_video=num_videos)
        q = None if compile_only else query_for(name)
        shape = chunk_shape
        if shape is None:  # e.g. an expert: its chunk horizon from its traced output
            obs = jax.eval_shape(sr._observe, sr.reset(rng))
            shape = jax.eval_shape(q, pparams, obs, jax.random.PRNGKey(0)).shape
        sr.prepare(rng, tuple(shape))
        sr.compile_s = time.time() - t0  # model build + reset + trace + compile
        return sr, q

    if compile_only:
        if chunk_shape is None:
            raise ValueError("compile_only needs chunk_shape (n_envs, H, 66)")
        for name in tasks:
            log(f"{name}: physics + render programs compiled ({prepare(name)[0].compile_s:.0f} s)")
        return []

    results = []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mjx-compile") as pool:
        futures = [pool.submit(prepare, t) for t in tasks]  # compiled in order, ahead of the runs
        for name, fut in zip(tasks, futures, strict=True):
            sr, q = fut.result()
            t0 = time.time()
            out = jax.device_get(sr.run(q, pparams, rng, progress=None if progress is None else
                                        (lambda it, n=name: progress(it, desc=n, leave=False))))
            run_s = time.time() - t0
            check_overflow(name, out)
            if num_videos:
                _write_video(out_dir / f"{name}.mp4", np.asarray(out["frames"])[:, 0], max(1, round(50 / exec_steps)))
            r = _result(sr.env.task, out["success"], out["success_t"], out["fell"], out["nan"], n_envs, run_s,
                        compile_seconds=sr.compile_s, control_steps=int(min(out["queries"] * exec_steps, sr.n_steps)))
            log(_line(r))
            results.append(r)
    if shared is not None:
        log(f"policy query: {shared.jitted._cache_size()} compiled program(s) for {len(tasks)} tasks")
    return results


def _line(r: TaskResult) -> str:
    extra = "" if r.compile_seconds is None else f", compile {r.compile_seconds:.0f} s, {r.control_steps} control steps"
    return (f"{r.task}: {r.successes}/{r.n} = {r.success_rate:.2f} CI95 [{r.ci95[0]:.2f}, {r.ci95[1]:.2f}] "
            f"falls {r.falls} nan {r.nan_envs} (run {r.seconds:.0f} s{extra})")


def write_reports(results: list[TaskResult], meta: dict, out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"meta": meta, "tasks": [dataclasses.asdict(r) for r in results]},
                                                     indent=2))
    lines = [f"# MJX evaluation: policy `{meta['policy']}`, backend `{meta['backend']}`, root assist "
             f"{meta['root_assist']} (0 = fully physical)", "",
             "| task | prompt | success | 95% CI (Wilson) | n | mean time to success (s) | falls | NaN |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        tts = "-" if r.mean_time_to_success_s is None else f"{r.mean_time_to_success_s:.2f}"
        lines.append(f"| {r.task} | {r.prompt} | {r.success_rate:.2f} ({r.successes}/{r.n}) | "
                     f"[{r.ci95[0]:.2f}, {r.ci95[1]:.2f}] | {r.n} | {tts} | {r.falls} | {r.nan_envs} |")
    lines += ["", f"renderer: {meta['renderer']}", f"exec_steps {meta['exec_steps']}, latency_steps "
              f"{meta['latency_steps']}, seed {meta['seed']}"]
    (out_dir / "results.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(results) + 2), 3.2))
    x = np.arange(len(results))
    rates = [r.success_rate for r in results]
    err = np.array([[r.success_rate - r.ci95[0] for r in results], [r.ci95[1] - r.success_rate for r in results]])
    ax.bar(x, rates, yerr=err, capsize=4, color="#4a7bd0")
    ax.set_xticks(x, [r.task for r in results], rotation=20, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% CI)")
    ax.set_title(f"{meta['policy']} policy, root assist {meta['root_assist']}")
    fig.tight_layout()
    fig.savefig(out_dir / "success.png", dpi=120)
    plt.close(fig)
