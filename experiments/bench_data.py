"""Data pipeline throughput: our grain stage-2 pipeline vs lerobot's own LeRobotDataset loader.

    python -m experiments.bench_data [--episodes 16 --length 150 --size 224 --batch 8 --batches 40]

Both read the SAME LeRobot v3.0 dataset, written by lerobot 0.6.1's own writer (its default AV1 encoder,
GOP 2), and produce the same stage-2 sample: a 9-frame window at stride 2 (frame 0 = conditioning frame),
the state at t and the 16-step action chunk, clamped at episode ends. Ours additionally normalises and
pads state/actions to 64/66 with masks and looks up the prompt id; lerobot returns float frames in [0, 1]
and is driven by a torch DataLoader (shuffle, ``--workers`` processes). lerobot needs Python >= 3.12 and
torch < 2.12, so it runs in its own virtualenv (created on first use, see ``ensure_lerobot_venv``).
Prints a table and writes ``OUT/bench_data.json``. Rounds alternate between the two pipelines (the
machine is shared), and the best round of each is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
LEROBOT_REQ = "lerobot[dataset]==0.6.1"
DEFAULT_VENV = Path.home() / ".cache" / "wam_jax" / "lerobot-0.6.1-py312"
EGO = "observation.images.ego"


# ------------------------------------------------------------------------------ lerobot virtualenv
def _python312() -> str | None:
    for name in ("python3.12", "python3.13"):
        p = shutil.which(name)
        if p and subprocess.run([p, "--version"], capture_output=True).returncode == 0:
            return p
    for base in sorted((Path.home() / ".pyenv" / "versions").glob("3.1[23]*/bin/python3")):
        return str(base)
    return None


def ensure_lerobot_venv(venv: Path | None = None) -> Path:
    """Python of a virtualenv with lerobot 0.6.1 (created with pip on first use; ~5 GB: torch 2.11 + CUDA
    libraries from PyPI, as PyPI has no CPU-only torch). Raises with the reason when it cannot be made."""
    venv = Path(os.environ.get("WAM_LEROBOT_VENV", venv or DEFAULT_VENV))
    py = venv / "bin" / "python"
    check = [str(py), "-c", "import lerobot; assert lerobot.__version__ == '0.6.1'"]
    if py.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return py
    base = _python312()
    if base is None:
        raise RuntimeError("lerobot 0.6.1 requires Python >= 3.12 and no such interpreter is installed")
    if venv.exists():
        shutil.rmtree(venv)
    venv.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([base, "-m", "venv", str(venv)], check=True)
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", LEROBOT_REQ], capture_output=True, text=True,
                       timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"pip install {LEROBOT_REQ} into {venv} failed:\n{r.stderr[-3000:]}")
    return py


def _lerobot_env() -> dict:
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONPATH=str(REPO))
    env.setdefault("HF_HOME", str(Path.home() / ".cache" / "wam_jax" / "hf"))
    return env


# ------------------------------------------------------------------------- roles run in lerobot's venv
def lerobot_write(root: str, episodes: int, length: int, size: int) -> None:
    """Write the benchmark dataset with lerobot's own writer (G1 sim layout, procedural scenes)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from wam_jax.data.synthetic import G1_PROMPTS, g1_episode

    feats = {EGO: {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channels"]},
             "observation.state": {"dtype": "float32", "shape": (35,), "names": None},
             "action": {"dtype": "float32", "shape": (66,), "names": None}}
    ds = LeRobotDataset.create(repo_id="wam_jax/bench", fps=50, features=feats, root=root, robot_type="unitree_g1")
    rng = np.random.default_rng(0)
    for i in range(episodes):
        task = G1_PROMPTS[i % len(G1_PROMPTS)]
        ep = g1_episode(rng, task, length, size)
        for t in range(length):
            ds.add_frame({EGO: ep["frames"][t], "observation.state": ep["state"][t], "action": ep["action"][t],
                          "task": task})
        ds.save_episode()
    ds.finalize()
    info_p = Path(root) / "meta" / "info.json"
    info = json.loads(info_p.read_text())
    info["embodiment"] = "g1_sim"  # our tag (lerobot ignores unknown info keys)
    info_p.write_text(json.dumps(info, indent=4))


def lerobot_bench(root: str, batch: int, batches: int, warmup: int, workers: int) -> dict:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    backend = "torchcodec"
    try:
        import torchcodec.decoders  # noqa: F401  (needs the system FFmpeg libraries)
    except Exception as e:  # noqa: BLE001
        backend = "pyav"
        why = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
    else:
        why = ""
    fps = 50.0
    ds = LeRobotDataset("wam_jax/bench", root=root, video_backend=backend,
                        delta_timestamps={EGO: [2 * k / fps for k in range(9)], "action": [k / fps for k in range(16)]})
    loader = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers, drop_last=True,
                                         persistent_workers=workers > 0, generator=torch.Generator().manual_seed(0))
    it = iter(loader)
    for _ in range(warmup):
        b = next(it)
    t0 = time.perf_counter()
    for _ in range(batches):
        b = next(it)
    dt = time.perf_counter() - t0
    shapes = {k: list(v.shape) for k, v in b.items() if hasattr(v, "shape")}
    return {"samples_per_s": batches * batch / dt, "seconds": dt, "backend": backend, "backend_note": why,
            "workers": workers, "shapes": shapes, "torch": torch.__version__}


# ---------------------------------------------------------------------------------------------- ours
def ours_bench(root: str, size: int, batch: int, batches: int, warmup: int, workers: int, threads: int) -> dict:
    from dataclasses import replace

    from wam_jax import configs
    from wam_jax.data.loader import collect_prompts, make_iterator
    from wam_jax.data.mixture import Source

    cfg = configs.tiny()
    cfg = replace(cfg, model=replace(cfg.model, wam=replace(cfg.model.wam, image_size=size)),
                  data=replace(cfg.data, num_workers=workers, num_threads=threads))
    it = make_iterator(cfg, 2, collect_prompts([root]), batch_size=batch,
                       sources=[Source("bench", root, 1.0, embodiment="g1_sim")])
    try:
        for _ in range(warmup):
            b = next(it)
        t0 = time.perf_counter()
        for _ in range(batches):
            b = next(it)
        dt = time.perf_counter() - t0
    finally:
        it.close()
    return {"samples_per_s": batches * batch / dt, "seconds": dt, "workers": workers, "threads": threads,
            "shapes": {k: list(v.shape) for k, v in b.items()}}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--role", default="main", choices=["main", "lerobot-write", "lerobot-bench"], help=argparse.SUPPRESS)
    p.add_argument("--root", default="", help=argparse.SUPPRESS)
    p.add_argument("--out", default="runs/bench_data", help="output folder (dataset + bench_data.json)")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--length", type=int, default=150, help="frames per episode (50 fps)")
    p.add_argument("--size", type=int, default=224, help="frame size (square); the model resolution")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--batches", type=int, default=40, help="timed batches per round")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--workers", type=int, default=2, help="loader worker processes (both pipelines)")
    p.add_argument("--rounds", type=int, default=2)
    a = p.parse_args(argv)
    if a.role == "lerobot-write":
        lerobot_write(a.root, a.episodes, a.length, a.size)
        return
    if a.role == "lerobot-bench":
        print("RESULT " + json.dumps(lerobot_bench(a.root, a.batch, a.batches, a.warmup, a.workers)))
        return

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    py = ensure_lerobot_venv()
    root = out / f"dataset_v30_{a.episodes}x{a.length}_{a.size}"
    if not (root / "meta" / "info.json").is_file():
        shutil.rmtree(root, ignore_errors=True)
        print(f"writing {root} with lerobot's writer ...", flush=True)
        subprocess.run([str(py), "-m", "experiments.bench_data", "--role", "lerobot-write", "--root", str(root),
                        "--episodes", str(a.episodes), "--length", str(a.length), "--size", str(a.size)],
                       check=True, cwd=REPO, env=_lerobot_env(), capture_output=True)
    common = ["--batch", str(a.batch), "--batches", str(a.batches), "--warmup", str(a.warmup)]
    results: dict[str, list[dict]] = {"lerobot": [], "ours_threads": [], "ours_workers": []}
    loads = [os.getloadavg()[0]]
    for r in range(a.rounds):
        proc = subprocess.run([str(py), "-m", "experiments.bench_data", "--role", "lerobot-bench", "--root", str(root),
                               "--workers", str(a.workers), *common], cwd=REPO, env=_lerobot_env(),
                              capture_output=True, text=True)
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
        if proc.returncode != 0 or not line:
            raise RuntimeError(f"lerobot benchmark failed:\n{proc.stderr[-4000:]}")
        results["lerobot"].append(json.loads(line[0][7:]))
        results["ours_threads"].append(ours_bench(str(root), a.size, a.batch, a.batches, a.warmup, 0, 4))
        results["ours_workers"].append(ours_bench(str(root), a.size, a.batch, a.batches, a.warmup, a.workers, 2))
        loads.append(os.getloadavg()[0])
        print(f"round {r}: " + ", ".join(f"{k} {v[-1]['samples_per_s']:.1f}/s" for k, v in results.items()), flush=True)
    best = {k: max(v, key=lambda x: x["samples_per_s"]) for k, v in results.items()}
    ours_best_name = max(("ours_threads", "ours_workers"), key=lambda k: best[k]["samples_per_s"])
    ratio = best[ours_best_name]["samples_per_s"] / best["lerobot"]["samples_per_s"]
    import av
    import grain  # noqa: F401

    summary = {
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "machine": platform.node(),
        "cpu_cores": os.cpu_count(), "load_avg_1min_during": loads, "python": platform.python_version(), "av": av.__version__,
        "command": "python -m experiments.bench_data " + " ".join(argv if argv is not None else sys.argv[1:]),
        "dataset": {"path": str(root), "episodes": a.episodes, "length": a.length, "size": a.size,
                    "writer": "lerobot 0.6.1 (AV1 libsvtav1, g=2, crf 30)"},
        "batch": a.batch, "best": best, "rounds": results, "ours_best": ours_best_name, "ratio": ratio,
        "goal_ratio": 2.0, "goal_met": ratio >= 2.0,
    }
    (out / "bench_data.json").write_text(json.dumps(summary, indent=1))
    print()
    print(f"{'pipeline':28s} {'samples/s':>10s}  details")
    lb = best["lerobot"]
    print(f"{'lerobot LeRobotDataset':28s} {lb['samples_per_s']:10.1f}  torch DataLoader, {lb['workers']} workers, "
          f"backend {lb['backend']}{' (' + lb['backend_note'] + ')' if lb['backend_note'] else ''}")
    for k in ("ours_threads", "ours_workers"):
        b = best[k]
        print(f"{'wam_jax grain ' + k[5:]:28s} {b['samples_per_s']:10.1f}  {b['workers']} workers x {b['threads']} threads")
    print(f"ratio (best ours / lerobot): {ratio:.2f}x  (goal >= 2x: {'met' if ratio >= 2 else 'MISSED'}); "
          f"1-min load average during the rounds: {[round(x, 1) for x in loads]} on {os.cpu_count()} cores")
    print(f"wrote {out / 'bench_data.json'}")


if __name__ == "__main__":
    main()
