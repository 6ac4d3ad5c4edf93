"""Closed-loop evaluation of a policy in the MJX G1 simulator (`make eval-mjx`).

    python -m experiments.eval_mjx                                   # expert, every task with an expert
    python -m experiments.eval_mjx --run.policy random --eval.n-envs 64 --eval.tasks kick_soccer
    python -m experiments.eval_mjx --run.backend mjx --eval.n-envs 1024    # on a GPU
    python -m experiments.eval_mjx --run.backend mjx --run.physics warp    # MJX-Warp physics (warp-lang)
    python -m experiments.eval_mjx --checkpoint runs/tiny/stage3 --eval.tasks kick_soccer   # a trained policy

Writes <eval.out_dir>/results.json, results.md (Wilson 95% intervals), success.png and <task>.mp4.
The root-assist strength (``--eval.root-assist``, 0 = fully physical) is reported with every result.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    policy: str = "expert"  # expert | random (ignored when --run.checkpoint is given)
    checkpoint: str = ""  # a trained MotionWAM checkpoint dir: evaluate it through wam_jax.policy's sample_fn
    backend: str = "auto"  # auto (mjx on an accelerator, else cpu) | mjx | cpu (C MuJoCo, same env functions)
    physics: str = "jax"  # mjx backend: jax (MJX-JAX) | warp (MJX-Warp; needs warp-lang)
    renderer: str = "jax"  # mjx backend: jax (JAX ray caster) | warp (MuJoCo Warp's ray tracer; warp physics)
    compile_only: bool = False  # mjx: only compile the tasks' physics + render programs (for chunks of the
    # config's motion horizon) into JAX's persistent cache (JAX_COMPILATION_CACHE_DIR) and exit


def _parse(argv):
    """--config NAME + Config overrides + --run.* (cli.parse_with_extra's layout, with a module-level
    dataclass so tyro can resolve the annotations)."""
    import sys

    import tyro

    from wam_jax import cli, configs

    @dataclasses.dataclass(frozen=True)
    class Args:
        cfg: configs.Config
        run: EvalArgs

    from typing import Annotated

    Args.__annotations__ = {"cfg": Annotated[configs.Config, tyro.conf.arg(name="")], "run": EvalArgs}
    argv = sys.argv[1:] if argv is None else list(argv)
    # `--checkpoint DIR` is the documented spelling of --run.checkpoint
    argv = ["--run.checkpoint" if a == "--checkpoint" else a.replace("--checkpoint=", "--run.checkpoint=", 1)
            for a in argv]
    name, rest = cli.split_preset(argv, "tiny")
    default = Args(cfg=configs.get_config(name), run=EvalArgs())
    parsed = tyro.cli(Args, default=default, args=rest,
                      description="Evaluate a policy over tasks x N parallel G1 envs (--config NAME picks a preset).")
    print(f"# resolved config (preset {name!r})")
    print(configs.to_json(parsed.cfg), flush=True)
    return parsed.cfg, parsed.run


def main(argv=None) -> list:
    from envs import evaluate
    from envs.render import warp_status
    from wam_jax.log import progress

    cfg, run = _parse(argv)
    ev = cfg.eval
    if (run.backend == "mjx" or (run.backend == "auto" and run.checkpoint)) and run.physics == "jax" \
            and ev.n_envs >= 8:
        from envs.cpu_threads import pin_one_core_for_cpu_jax

        try:
            if pin_one_core_for_cpu_jax():
                print("MJX-JAX on CPU with >= 8 envs: pinned to one core (envs/cpu_threads.py: jaxlib's batched "
                      "CPU Cholesky can hang a larger thread pool)", flush=True)
        except RuntimeError:  # called in a process whose JAX already runs: it can no longer be pinned
            print("WARNING: MJX-JAX on CPU with >= 8 envs in a process whose JAX has started: not pinned to one "
                  "core, and jaxlib's batched CPU Cholesky may hang (envs/cpu_threads.py); run eval_mjx as its "
                  "own process or with `taskset -c 0`", flush=True)
    backend = run.backend
    if backend == "auto":
        backend = "mjx" if jax.default_backend() != "cpu" or run.checkpoint else "cpu"
    pol = None
    if run.checkpoint:  # the policy sees rendered images: MJX backend, render size = its image size
        from wam_jax.policy import load_policy

        pol = load_policy(run.checkpoint)
        if backend != "mjx" or pol.image_shape[:2] != (ev.render_size, ev.render_size):
            raise SystemExit(f"--run.checkpoint needs --run.backend mjx and --eval.render-size "
                             f"{pol.image_shape[0]} (the policy's image size); got {backend}, {ev.render_size}")
        from envs.tasks.base import get_task, list_tasks

        tasks = list(ev.tasks) or [t for t in list_tasks() if get_task(t).prompt in pol.prompts]
        if not tasks:
            raise SystemExit(f"no registered task's prompt is in the checkpoint's prompt table {pol.prompts}; "
                             "pass --eval.tasks")
    elif run.policy == "expert":
        tasks = list(ev.tasks) or evaluate.tasks_with_experts()
    else:
        from envs.tasks.base import list_tasks

        tasks = list(ev.tasks) or list_tasks()
    out = Path(ev.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    renderer = warp_status()
    print(f"backend {backend}, physics {run.physics}; MJX-Warp renderer: {renderer}; root assist {ev.root_assist}",
          flush=True)
    if run.compile_only:
        if backend != "mjx" or not jax.config.jax_compilation_cache_dir:
            raise SystemExit("--run.compile-only needs --run.backend mjx and a persistent compilation cache "
                             "(set JAX_COMPILATION_CACHE_DIR=DIR)")
        m = cfg.model.motion
        evaluate.evaluate_tasks(tasks, run.policy, n_envs=ev.n_envs, n_steps=ev.n_steps, exec_steps=ev.exec_steps,
                                seed=ev.seed, root_assist=ev.root_assist, backend=backend, render_size=ev.render_size,
                                micro_batch=ev.policy_micro_batch, latency_steps=ev.latency_steps,
                                num_videos=ev.num_videos, out_dir=out, log=lambda s: print(s, flush=True),
                                chunk_shape=(ev.n_envs, m.horizon, m.action_dim), compile_only=True,
                                physics=run.physics, renderer=run.renderer)
        return []
    results = evaluate.evaluate_tasks(tasks, run.policy, n_envs=ev.n_envs, n_steps=ev.n_steps,
                                      exec_steps=ev.exec_steps, seed=ev.seed, root_assist=ev.root_assist,
                                      backend=backend, render_size=ev.render_size, micro_batch=ev.policy_micro_batch,
                                      latency_steps=ev.latency_steps, num_videos=ev.num_videos, out_dir=out,
                                      wam_policy=pol, progress=progress, log=lambda m: print(m, flush=True),
                                      physics=run.physics, renderer=run.renderer)
    meta = {"policy": run.checkpoint or run.policy, "backend": backend, "physics": run.physics, "image_renderer": run.renderer, "root_assist": ev.root_assist, "renderer": renderer,
            "exec_steps": ev.exec_steps, "latency_steps": ev.latency_steps, "seed": ev.seed, "config": cfg.name,
            "n_envs": ev.n_envs, "n_steps": ev.n_steps or "episode"}
    evaluate.write_reports(results, meta, out)
    print(f"wrote {out}/results.json, results.md, success.png", flush=True)
    return results


if __name__ == "__main__":
    main()
