"""The GPU benchmark scripts run end to end on the tiny config (CPU), so a GPU session is not spent
finding that one of them broke. What they check as they time is asserted too: the fast inference
layouts equal the reference layout, and the train step's FLOP count adds up."""

import json
import math
import subprocess
import sys

import pytest


def _run(repo_root, module: str, *args: str) -> str:
    proc = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=900,
                          cwd=str(repo_root))
    assert proc.returncode == 0, f"{module} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout


def test_bench_infer_quick_runs_and_its_layouts_agree(tmp_path, repo_root):
    out = tmp_path / "bench_infer.json"
    stdout = _run(repo_root, "experiments.bench_infer", "--config", "tiny", "--run.out", str(out), "--run.iters", "2",
                  "--run.warmup", "1", "--run.no-torch-ref", "--run.quick")
    r = json.loads(out.read_text())
    timing = r["jax"]["timing"]
    for name in ("vae_encode", "video_hooked_unrolled", "motion_4steps", "chunk_serving_unrolled", "chunk_time_cond",
                 "chunk_policy"):
        assert timing[name]["median_ms"] > 0, name
    # the serving layouts (time-conditioned motion steps, the policy's packed request) are the same function
    assert r["jax"]["time_cond_max_abs_diff"] < 1e-4
    assert r["jax"]["policy_layout_max_abs_diff"] < 1e-4
    assert r["policy"]["infer"]["median_ms"] > 0
    assert "n/a" in r["goal"] and "goal >= 100 Hz" in stdout  # the goal is never claimed off its card


def test_bench_train_sweep_points_parse_and_bad_ones_are_named():
    from experiments.bench_train import parse_sweep

    assert parse_sweep(["full:28", "dots:12:compute"]) == [("full", 28, None), ("dots", 12, "compute")]
    for bad in ("dots", "dots:0", "flash:4", "dots:4:bf16", "dots:4:compute:x"):
        with pytest.raises(ValueError, match=f"entry '{bad}' must be REMAT:BATCH"):
            parse_sweep([bad])


def test_bench_train_sweep_runs_and_counts_flops(tmp_path, repo_root):
    out = tmp_path / "bench_train.json"
    _run(repo_root, "experiments.bench_train", "--config", "tiny", "--run.out", str(out), "--run.sweep",
         "dots:2:compute", "--run.steps", "2", "--run.warmup", "1", "--run.no-profile-vae")
    r = json.loads(out.read_text())
    assert not r["errors"], r["errors"]
    (p,) = r["results"]
    assert (p["remat"], p["per_device_batch"], p["residual_dtype"]) == ("dots", 2, "compute")
    assert math.isfinite(p["loss"]) and p["step_time_s"] > 0 and p["step_time_sync_s"] > 0
    f = p["flops_per_sample"]
    parts = f["vae"] + f["text"] + f["video_loss_pass"] + f["feature_pass"] + f["motion"]
    assert f["total"] == parts > 0
    assert math.isclose(p["model_tflops_per_step"] * 1e12, f["total"] * p["global_batch"], rel_tol=1e-6)
    assert math.isnan(p["mfu"])  # no peak is known for a CPU: MFU is not made up
