"""`make demo`: the whole pipeline on the embedded default, on the `tiny` preset.

Phases (each printed with its wall time):
  1. data    collect small simulated demonstration sets (stage1 video-only, stage2 two embodiments,
             stage3 nine tasks) as LeRobot v2.1 with the scripted experts (``experiments.collect``);
  2. stage1  video DiT on egocentric video;
  3. stage2  video + motion DiT on the two-embodiment mixture, initialised from stage 1;
  4. stage3  fine-tune on the nine-task G1 demonstrations, initialised from stage 2;
  5. eval    closed-loop MJX evaluation of the trained policy on every task, next to the scripted
             expert and random tokens on the same seeds; one results table, plots and videos.
Each phase is the same command a user would run by hand, so the demo exercises the real entry points.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import tyro


@dataclasses.dataclass(frozen=True)
class DemoArgs:
    out: str = "runs/demo"  # checkpoints, evaluation reports
    data: str = "data/default"  # embedded default datasets (collected if missing)
    config: str = "tiny"
    episodes_per_task: int = 2
    eval_envs: int = 4
    rebuild_data: bool = False


def _run(name: str, cmd: list[str], timings: list[tuple[str, float]]) -> None:
    print(f"\n=== demo phase: {name} ===\n$ {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd)
    dt = time.perf_counter() - t0
    timings.append((name, dt))
    if proc.returncode != 0:
        raise SystemExit(f"demo phase {name!r} failed with exit code {proc.returncode} after {dt:.1f}s")
    print(f"=== {name}: {dt:.1f}s ===", flush=True)


def phases(args: DemoArgs) -> list[tuple[str, list[str]]]:
    py = sys.executable
    data, out, c = args.data, args.out, args.config
    steps: list[tuple[str, list[str]]] = []
    if args.rebuild_data or not (Path(data) / "stage3" / "meta" / "info.json").exists():
        steps.append(("data", [py, "-m", "experiments.collect", "--out", data,
                               "--episodes-per-task", str(args.episodes_per_task), "--image-size", "64"]))
    common = ["--config", c, f"--data.stage1-dataset={data}/stage1", f"--data.stage2-dataset={data}/stage2",
              f"--data.dataset={data}/stage3"]
    steps.append(("stage1", [py, "-m", "experiments.stage1", *common, f"--train.workdir={out}/stage1"]))
    steps.append(("stage2", [py, "-m", "experiments.stage2", *common, f"--train.workdir={out}/stage2",
                             f"--train.init-from={out}/stage1"]))
    steps.append(("stage3", [py, "-m", "experiments.stage3", *common, f"--train.workdir={out}/stage3",
                             f"--train.init-from={out}/stage2"]))
    ev = ["--config", c, f"--eval.n-envs={args.eval_envs}", "--eval.seed=0"]
    steps.append(("eval-policy", [py, "-m", "experiments.eval_mjx", *ev, "--checkpoint", f"{out}/stage3",
                                  "--run.backend", "mjx", "--eval.render-size", "64",
                                  f"--eval.out-dir={out}/eval/policy"]))
    for kind in ("expert", "random"):
        steps.append((f"eval-{kind}", [py, "-m", "experiments.eval_mjx", *ev, "--run.policy", kind,
                                       "--run.backend", "cpu", f"--eval.out-dir={out}/eval/{kind}"]))
    return steps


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
    timings: list[tuple[str, float]] = []
    t0 = time.perf_counter()
    for name, cmd in phases(args):
        _run(name, cmd, timings)
    total = time.perf_counter() - t0
    print("\n## demo results (success / envs, closed loop in MJX / C MuJoCo, same seeds)\n")
    print(summary_table(Path(args.out)))
    print(f"\nreports, plots and videos: {args.out}/eval/{{policy,expert,random}}/")
    print("\n| phase | wall time (s) |\n|---|---|")
    for name, dt in timings:
        print(f"| {name} | {dt:.1f} |")
    print(f"| total | {total:.1f} |")


if __name__ == "__main__":
    main()
