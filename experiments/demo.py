"""`make demo`: the whole pipeline on the embedded default, on the `tiny` preset.

Phases (each printed with its wall time): build the default datasets -> stage 1 -> stage 2 ->
stage 3 -> closed-loop evaluation in MJX of the trained policy next to the expert and random tokens.
Each phase is the same command a user would run by hand, so the demo exercises the real entry points.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import tyro


@dataclasses.dataclass(frozen=True)
class DemoArgs:
    out: str = "runs/demo"  # everything the demo writes goes here
    data: str = "data/default"  # embedded default datasets (built if missing)
    config: str = "tiny"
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
        steps.append(("data", [py, "-m", "experiments.make_default_data", "--out", data]))
    common = ["--config", c, f"--data.stage1-dataset={data}/stage1", f"--data.stage2-dataset={data}/stage2",
              f"--data.dataset={data}/stage3"]
    steps.append(("stage1", [py, "-m", "experiments.stage1", *common, f"--train.workdir={out}/stage1"]))
    steps.append(("stage2", [py, "-m", "experiments.stage2", *common, f"--train.workdir={out}/stage2",
                             f"--train.init-from={out}/stage1"]))
    steps.append(("stage3", [py, "-m", "experiments.stage3", *common, f"--train.workdir={out}/stage3",
                             f"--train.init-from={out}/stage2"]))
    return steps


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(DemoArgs, args=argv)
    timings: list[tuple[str, float]] = []
    t0 = time.perf_counter()
    for name, cmd in phases(args):
        _run(name, cmd, timings)
    total = time.perf_counter() - t0
    print("\n| phase | wall time (s) |\n|---|---|")
    for name, dt in timings:
        print(f"| {name} | {dt:.1f} |")
    print(f"| total | {total:.1f} |")


if __name__ == "__main__":
    main()
