"""`make demo`: the whole pipeline on the embedded default, on the `tiny` preset.

Phases (each printed with its wall time):
  1. data    collect small simulated demonstration sets (stage1 video-only, stage2 two embodiments,
             stage3 nine tasks) as LeRobot v2.1 with the scripted experts (``experiments.collect``);
  2. stage1  video DiT on egocentric video;
  3. stage2  video + motion DiT on the two-embodiment mixture, initialised from stage 1;
  4. stage3  fine-tune on the nine-task G1 demonstrations, initialised from stage 2;
  5. eval    closed-loop MJX evaluation of the trained policy on every task, next to the scripted
             expert and random tokens on the same seeds and horizon; one results table, plots and videos.
Each phase is the same command a user would run by hand, so the demo exercises the real entry points.

Wall time on a 2-core CPU: the MJX programs of the nine task scenes (physics + renderer) take most of
the evaluation's time to compile and do not depend on the trained weights, so by default
(``--overlap``) a background chain starts with phase 1 and runs, one after the other,
``eval_mjx --run.compile-only`` (compiles the nine scenes' programs into JAX's persistent compilation
cache under ``<out>/jax_cache``, which starts empty in a fresh ``--out``) and the expert / random-token
evaluations on C MuJoCo; the foreground runs data -> stage1 -> stage2 -> stage3 -> policy evaluation,
whose scene programs then load from the cache. Every phase's own wall time and its start offset are
printed; the total is the wall time of the whole demo. ``--no-overlap`` runs everything in sequence.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import tyro


@dataclasses.dataclass(frozen=True)
class DemoArgs:
    out: str = "runs/demo"  # checkpoints, evaluation reports, the JAX compilation cache
    data: str = "data/default"  # embedded default datasets (collected if missing)
    config: str = "tiny"
    episodes_per_task: int = 2
    max_steps: int = 300  # collect: control steps per demonstration episode (6 s at 50 Hz)
    eval_envs: int = 4
    eval_steps: int = 300  # control steps per evaluation episode, all three policies (0 = each task's length)
    rebuild_data: bool = False
    overlap: bool = True  # compile the eval scenes + run the expert/random evals beside data + training
    compile_cache: str = ""  # JAX persistent compilation cache dir (default <out>/jax_cache)


class Timings:
    def __init__(self):
        self.t0 = time.perf_counter()
        self.rows: list[tuple[str, float, float, str, float]] = []  # name, start offset, wall, lane, cpu
        self.lock = threading.Lock()

    def run(self, name: str, cmd: list[str], env: dict, lane: str = "main", log=None) -> None:
        start = time.perf_counter()
        head = f"\n=== demo phase: {name} ({lane}) ===\n$ {' '.join(cmd)}"
        if log is None:
            print(head, flush=True)
            proc = subprocess.Popen(cmd, env=env)
        else:
            log.write(head + "\n")
            log.flush()
            proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)  # the phase's own CPU seconds (user + system)
        proc.returncode = os.waitstatus_to_exitcode(status)
        dt, cpu = time.perf_counter() - start, usage.ru_utime + usage.ru_stime
        with self.lock:
            self.rows.append((name, start - self.t0, dt, lane, cpu))
        if proc.returncode != 0:
            raise SystemExit(f"demo phase {name!r} failed with exit code {proc.returncode} after {dt:.1f}s"
                             + (f" (log: {log.name})" if log is not None else ""))
        print(f"=== {name} ({lane}): {dt:.1f}s wall, {cpu:.0f} CPU-s ===", flush=True)


def phases(args: DemoArgs) -> tuple[list[tuple[str, list[str]]], list[tuple[str, list[str]]]]:
    """(foreground phases, background phases); without --overlap run them all in this order."""
    py = sys.executable
    data, out, c = args.data, args.out, args.config
    fg: list[tuple[str, list[str]]] = []
    if args.rebuild_data or not (Path(data) / "stage3" / "meta" / "info.json").exists():
        fg.append(("data", [py, "-m", "experiments.collect", "--out", data, "--episodes-per-task",
                            str(args.episodes_per_task), "--image-size", "64", "--max-steps", str(args.max_steps)]))
    common = ["--config", c, f"--data.stage1-dataset={data}/stage1", f"--data.stage2-dataset={data}/stage2",
              f"--data.dataset={data}/stage3"]
    fg.append(("stage1", [py, "-m", "experiments.stage1", *common, f"--train.workdir={out}/stage1"]))
    fg.append(("stage2", [py, "-m", "experiments.stage2", *common, f"--train.workdir={out}/stage2",
                          f"--train.init-from={out}/stage1"]))
    fg.append(("stage3", [py, "-m", "experiments.stage3", *common, f"--train.workdir={out}/stage3",
                          f"--train.init-from={out}/stage2"]))
    ev = ["--config", c, f"--eval.n-envs={args.eval_envs}", f"--eval.n-steps={args.eval_steps}", "--eval.seed=0"]
    mjx = ["--run.backend", "mjx", "--eval.render-size", "64"]
    fg.append(("eval-policy", [py, "-m", "experiments.eval_mjx", *ev, "--checkpoint", f"{out}/stage3", *mjx,
                               f"--eval.out-dir={out}/eval/policy"]))
    bg = [("eval-compile", [py, "-m", "experiments.eval_mjx", *ev, *mjx, "--run.compile-only",
                            f"--eval.out-dir={out}/eval/compile"])]
    for kind in ("expert", "random"):
        bg.append((f"eval-{kind}", [py, "-m", "experiments.eval_mjx", *ev, "--run.policy", kind,
                                    "--run.backend", "cpu", f"--eval.out-dir={out}/eval/{kind}"]))
    return fg, bg


def summary_table(out: Path) -> str:
    """Per-task success of the trained policy, the expert and random tokens (same seeds)."""
    cols = ("policy", "expert", "random")
    rates: dict[str, dict[str, str]] = {}
    for col in cols:
        path = out / "eval" / col / "results.json"
        if not path.exists():
            continue
        for t in json.loads(path.read_text())["tasks"]:
            rates.setdefault(t["task"], {})[col] = f"{t['successes']}/{t['n']}"
    lines = ["| task | MotionWAM (tiny) | expert | random tokens |", "|---|---|---|---|"]
    for task in sorted(rates):
        lines.append("| " + " | ".join([task, *(rates[task].get(c, "-") for c in cols)]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(DemoArgs, args=argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    cache = args.compile_cache or env.get("JAX_COMPILATION_CACHE_DIR") or str(out / "jax_cache")
    env["JAX_COMPILATION_CACHE_DIR"] = cache
    print(f"demo: out {out}, data {args.data}, JAX compilation cache {cache}, overlap {args.overlap}", flush=True)
    fg, bg = phases(args)
    tm = Timings()
    if not args.overlap:
        for name, cmd in fg + bg[1:]:  # in sequence: a compile-only pass would only add time
            tm.run(name, cmd, env)
    else:
        errors: list[BaseException] = []
        compiled = threading.Event()
        log = open(out / "demo_background.log", "w")  # noqa: SIM115 - closed below

        def background():
            try:
                for i, (name, cmd) in enumerate(bg):
                    tm.run(name, cmd, env, lane="background", log=log)
                    if i == 0:
                        compiled.set()
            except BaseException as e:  # noqa: BLE001 - re-raised in the main thread
                errors.append(e)
            finally:
                compiled.set()

        print(f"background lane (log {log.name}): " + ", ".join(n for n, _ in bg), flush=True)
        th = threading.Thread(target=background, daemon=True)
        th.start()
        for name, cmd in fg:
            if name == "eval-policy":
                t_wait = time.perf_counter()
                compiled.wait()  # the scene programs are in the cache (or the background failed)
                if errors:
                    raise SystemExit(f"demo background lane failed: {errors[0]}")
                print(f"(waited {time.perf_counter() - t_wait:.1f}s for eval-compile)", flush=True)
            tm.run(name, cmd, env)
        th.join()
        log.close()
        if errors:
            raise SystemExit(f"demo background lane failed: {errors[0]}")
    total = time.perf_counter() - tm.t0
    print("\n## demo results (success / envs, closed loop in MJX (policy) / C MuJoCo (expert, random), "
          f"same seeds, {args.eval_steps or 'episode-length'} control steps)\n")
    print(summary_table(out))
    print(f"\nreports, plots and videos: {out}/eval/{{policy,expert,random}}/")
    load = os.getloadavg()
    print(f"\n(CPU-s: the phase's user + system seconds on all cores; machine load average at the end "
          f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} on {os.cpu_count()} cores)")
    print("\n| phase | lane | start (s) | wall time (s) | CPU-s |\n|---|---|---|---|---|")
    for name, start, dt, lane, cpu in sorted(tm.rows, key=lambda r: r[1]):
        print(f"| {name} | {lane} | {start:.0f} | {dt:.1f} | {cpu:.0f} |")
    print(f"| total | | | {total:.1f} | {sum(r[4] for r in tm.rows):.0f} |")


if __name__ == "__main__":
    main()
