"""`make plan`: AOT-compile the full-size stage-1/2 train steps for the paper's 16 x 8 mesh on CPU.

Runs in its own process with 128 fake CPU devices (set before jax is imported). Nothing is materialised:
the state and the batch are ``jax.ShapeDtypeStruct`` with shardings; ``jit(...).lower(...).compile()``
runs the real SPMD partitioner. For each stage it prints, per device, an analytic accounting (params,
optimizer state, gradients, activations under the remat policy) next to the CPU compiler's
``memory_analysis()``, and the collectives in the partitioned HLO.

The CPU compile is an ESTIMATE of GPU memory: XLA:CPU schedules and fuses differently from XLA:GPU
(no cuDNN flash attention, different buffer reuse), so `make bench-train` (one GPU) and
`make bench-scaling` (several) are what confirm it.

    python -m experiments.plan                                    # cosmos2b, 16x8 mesh, batch 8/device
    python -m experiments.plan --config tiny --run.devices 8 --run.data 2 --run.fsdp 4   # quick check
"""

from __future__ import annotations

import dataclasses
import os
import sys

import wam_jax.train  # noqa: F401  (registers the ablation presets; no jax import)
from wam_jax import configs  # no jax import: devices are set up in main()


@dataclasses.dataclass(frozen=True)
class PlanArgs:
    devices: int = 128  # fake CPU devices (the paper's 16 hosts x 8 GPUs)
    data: int = 16  # mesh data axis (across hosts)
    fsdp: int = 8  # mesh fsdp axis (inside a host)
    tensor: int = 1
    per_device_batch: int = 8
    stages: tuple[int, ...] = (1, 2)
    num_prompts: int = 1  # rows of the (replicated) prompt table in the plan
    out: str = ""  # optional JSON with every number


@dataclasses.dataclass(frozen=True)
class _Args:
    cfg: configs.Config
    run: PlanArgs


def parse_args(argv: list[str]) -> tuple[configs.Config, PlanArgs]:
    """``--config NAME`` + Config overrides + ``--run.*`` plan flags (tyro)."""
    import tyro

    from wam_jax.cli import split_preset

    name, rest = split_preset(argv, "cosmos2b")
    default = _Args(cfg=configs.get_config(name), run=PlanArgs())
    a = tyro.cli(_Args, default=default, args=rest, description=__doc__)
    return a.cfg, a.run


def _early_devices(argv: list[str]) -> int:
    for i, a in enumerate(argv):
        if a.startswith("--run.devices"):
            return int(a.split("=", 1)[1] if "=" in a else argv[i + 1])
    return PlanArgs.devices


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    n = _early_devices(argv)
    if "jax" in sys.modules:
        import jax

        if jax.device_count() != n:
            raise SystemExit(f"plan needs {n} devices but jax was already imported with {jax.device_count()}; "
                             "run `python -m experiments.plan` in its own process")
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}")
    from wam_jax.train.plan import format_plan, plan_stage

    cfg, args = parse_args(argv)
    results = [plan_stage(cfg, s, data=args.data, fsdp=args.fsdp, tensor=args.tensor,
                          per_device_batch=args.per_device_batch, num_prompts=args.num_prompts)
               for s in args.stages]
    print(format_plan(cfg, results))
    if args.out:
        import json

        with open(args.out, "w") as f:
            json.dump(results, f, indent=2)
    return {"results": results}


if __name__ == "__main__":
    main()
