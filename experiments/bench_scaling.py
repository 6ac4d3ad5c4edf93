"""`make bench-scaling`: FSDP scaling of the stage-1/2 train steps over 1, 2, 4, 8 GPUs of one host.

For each device count n that exists (GPUs counted with ``nvidia-smi -L``; ``--run.platform cpu`` uses n
fake CPU devices instead), a fresh subprocess runs ``wam_jax.train.bench.bench_step`` on an n-device mesh
(data x fsdp = 1 x n, per-device batch fixed), so per-device peak memory is clean per row. With
``--run.multiprocess`` each n > 1 runs as n processes of one device each, joined by
``jax.distributed.initialize`` (WAM_COORDINATOR_ADDRESS/WAM_NUM_PROCESSES/WAM_PROCESS_ID), i.e. the
multi-host code path on one host. NVLink multicast stays off (NCCL_NVLS_ENABLE=0).

Prints step time, samples/s, MFU, per-device peak memory and scaling efficiency vs 1 device
(samples/s per device relative to n = 1), and writes JSON.

    WAM_SYSTEM_PYTHON=1 make bench-scaling                              # GPUs, cosmos2b
    python -m experiments.bench_scaling --config tiny --run.platform cpu --run.per-device-batch 2
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time

import wam_jax.train  # noqa: F401  (registers the ablation presets; no jax import)


@dataclasses.dataclass(frozen=True)
class ScalingArgs:
    stages: tuple[int, ...] = (1, 2)
    counts: tuple[int, ...] = (1, 2, 4, 8)
    per_device_batch: int = 8
    steps: int = 5
    warmup: int = 2
    platform: str = "gpu"  # "gpu" (count with nvidia-smi) or "cpu" (fake devices, for a dry run)
    multiprocess: bool = False  # one process per device via jax.distributed (n > 1)
    timeout_s: int = 1800  # per row
    out: str = "runs/bench_scaling.json"
    worker: int = 0  # internal: >0 = run one row on this many devices and print RESULT


def parse_args(argv):
    from wam_jax.cli import parse_with_extra

    return parse_with_extra(ScalingArgs, argv, default_preset="cosmos2b", description=__doc__, print_config=False)


def _gpu_count() -> int:
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return 0
    return sum(1 for line in out.splitlines() if line.startswith("GPU "))


def _worker(cfg, args: ScalingArgs) -> None:
    from wam_jax.train import sharding

    sharding.initialize_distributed()
    import jax

    from wam_jax.train import bench

    stage = args.stages[0]
    r = bench.bench_step(cfg, stage, args.per_device_batch, devices=jax.devices(), steps=args.steps,
                         warmup=args.warmup)
    r["processes"] = jax.process_count()
    if jax.process_index() == 0:
        print("RESULT " + json.dumps({k: v for k, v in r.items() if k != "step_times_s"}), flush=True)


def _row(argv, n: int, stage: int, args: ScalingArgs) -> dict:
    base = [a for a in argv]
    cmd = [sys.executable, "-m", "experiments.bench_scaling", *base, "--run.worker", str(n),
           "--run.stages", str(stage)]
    env = {**os.environ, "NCCL_NVLS_ENABLE": "0"}
    nproc = n if (args.multiprocess and n > 1) else 1
    procs = []
    for i in range(nproc):
        e = dict(env)
        if args.platform == "cpu":
            e["JAX_PLATFORMS"] = "cpu"
            e["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n // nproc}"
        else:
            e["CUDA_VISIBLE_DEVICES"] = ",".join(str(j) for j in range(n)) if nproc == 1 else str(i)
        if nproc > 1:
            e.update(WAM_COORDINATOR_ADDRESS=f"localhost:{29500 + n}", WAM_NUM_PROCESSES=str(nproc),
                     WAM_PROCESS_ID=str(i))
        procs.append(subprocess.Popen(cmd, env=e, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    outs = []
    for p in procs:
        try:
            outs.append(p.communicate(timeout=args.timeout_s)[0])
        except subprocess.TimeoutExpired:
            p.kill()
            outs.append(p.communicate()[0] + "\nTIMEOUT")
    for o in outs:
        for line in o.splitlines():
            if line.startswith("RESULT "):
                return json.loads(line[len("RESULT "):])
    return {"devices": n, "stage": stage, "error": outs[0][-1500:]}


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    cfg, args = parse_args(argv)
    if args.worker:
        _worker(cfg, args)
        return {}
    avail = _gpu_count() if args.platform == "gpu" else max(args.counts)
    if avail == 0:
        raise SystemExit("bench-scaling: no GPU found (nvidia-smi -L lists none); for a dry run use "
                         "--run.platform cpu --config tiny")
    counts = [n for n in args.counts if n <= avail]
    skipped = [n for n in args.counts if n > avail]
    rows = []
    for stage in args.stages:
        for n in counts:
            t = time.perf_counter()
            r = _row(argv, n, stage, args)
            r["wall_s"] = time.perf_counter() - t
            rows.append(r)
            print(json.dumps({k: r.get(k) for k in ("stage", "devices", "processes", "step_time_s", "samples_per_s",
                                                      "mfu", "device_peak_gib", "error")}), flush=True)
    base = {r["stage"]: r for r in rows if r.get("devices") == 1 and "error" not in r}
    print("\n| stage | GPUs | processes | batch/dev | step ms | samples/s | MFU | peak GiB/dev | scaling eff. |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['stage']} | {r['devices']} | | | FAILED: {r['error'][-200:]!r} | | | | |")
            continue
        b = base.get(r["stage"])
        eff = (r["samples_per_s"] / r["devices"]) / b["samples_per_s"] if b else float("nan")
        r["scaling_efficiency"] = eff
        print(f"| {r['stage']} | {r['devices']} | {r.get('processes', 1)} | {r['per_device_batch']} | "
              f"{r['step_time_s'] * 1e3:.1f} | {r['samples_per_s']:.2f} | {r['mfu'] * 100:.1f}% | "
              f"{max(r['device_peak_gib']):.1f} | {eff:.2f} |")
    if skipped:
        print(f"\nnot run (only {avail} devices here): {skipped}")
    out = {"rows": rows, "skipped_counts": skipped, "config": cfg.name, "platform": args.platform,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    main()
