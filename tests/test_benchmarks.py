"""The GPU benchmark scripts run end to end on the tiny config (CPU), so a GPU session is not spent
finding that one of them broke. What they check as they time is asserted too: the fast inference
layouts equal the reference layout, and the train step's FLOP count adds up."""

import json
import math
import os
import re
import subprocess
import sys

import pytest
from fast_xla import FAST_XLA_FLAGS

# The scripts run with fast_xla's XLA:CPU options (bench_infer --run.quick 48 -> 22 s on 2 cores); their
# code paths are unchanged.


def _run(repo_root, module: str, *args: str) -> str:
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {FAST_XLA_FLAGS}".strip()}
    proc = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=900,
                          cwd=str(repo_root), env=env)
    assert proc.returncode == 0, f"{module} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout


def test_bench_infer_quick_runs_and_its_layouts_agree(tmp_path, repo_root):
    out = tmp_path / "bench_infer.json"
    stdout = _run(repo_root, "experiments.bench_infer", "--config", "tiny", "--run.out", str(out), "--run.iters", "2",
                  "--run.warmup", "1", "--run.no-torch-ref", "--run.quick", "--run.rounds", "2", "--run.warmup-s", "0.05")
    r = json.loads(out.read_text())
    timing = r["jax"]["timing"]
    for name in ("vae_encode", "video_hooked_unrolled", "motion_4steps", "chunk_serving_unrolled", "chunk_time_cond",
                 "chunk_policy", "chunk_policy_grouped"):
        assert timing[name]["median_ms"] > 0 and timing[name]["dispatch_median_ms"] > 0, name
        # timed in two interleaved rounds of one call each (--run.iters 2)
        assert len(timing[name]["round_medians_ms"]) == 2 and timing[name]["n"] == 2, timing[name]
    # the policy's program with its params as ParamGroups arrays: the same actions bit for bit, far fewer arrays
    g = r["jax"]["grouped_params"]
    assert g["max_abs_diff"] == 0.0 and g["arrays"] < g["leaves"] / 2, g
    # the serving layouts (time-conditioned motion steps, the policy's packed request) are the same function
    assert r["jax"]["time_cond_max_abs_diff"] < 1e-4
    assert r["jax"]["policy_layout_max_abs_diff"] < 1e-4
    assert r["policy"]["infer"]["median_ms"] > 0
    # Policy.infer timed in each default mode (the persistent pinned request, waited on by sleeping or by
    # polling, and the numpy request), and the transfer rows of the trivial program
    assert {m: v["median_ms"] > 0 for m, v in r["policy"]["infer_by_host_transfer"].items()} == {
        "pinned_view": True, "pinned_view+spin": True, "pinned_out": True}
    assert r["policy"]["infer"]["host_transfer"] == "pinned_view"
    assert r["policy"]["infer"]["group_params"] is True
    assert r["policy"]["transfer"]["packed_numpy_arg/pinned_out+asarray"]["median_ms"] > 0
    assert "n/a" in r["goal"] and "goal >= 100 Hz" in stdout  # the goal is never claimed off its card


def test_bench_train_sweep_points_parse_and_bad_ones_are_named():
    from experiments.bench_train import parse_sweep

    assert parse_sweep(["full:28", "dots:12:compute", "dots+attn+lnstats:32", "dots:8:fusedproj+compute"]) == [
        ("full", 28, None), ("dots", 12, {"residual_dtype": "compute"}), ("dots+attn+lnstats", 32, None),
        ("dots", 8, {"fused_projections": True, "residual_dtype": "compute"})]
    for bad in ("dots", "dots:0", "flash:4", "dots:4:bf16", "dots:4:compute:x", "dots@xla_a=1", "dots+bad:4",
                "full+attn:4", "dots:4:compute+float32", "dots:4:fusedproj+fusedproj", "dots:4:"):
        with pytest.raises(ValueError, match=f"entry '{re.escape(bad)}' must be REMAT:BATCH"):
            parse_sweep([bad])
    # per-point XLA options, typed as XLA wants them
    assert parse_sweep(["dots:4@xla_a=true,xla_b=2,xla_c=0.5,xla_d=x"]) == [
        ("dots", 4, None, {"xla_a": True, "xla_b": 2, "xla_c": 0.5, "xla_d": "x"})]
    assert parse_sweep(["dots:4:fusedproj@xla_a=1"]) == [("dots", 4, {"fused_projections": True}, {"xla_a": 1})]
    # a list-valued option keeps its commas before the next option
    assert parse_sweep(["dots:56:compute@xla_cmd=FUSION,CUBLAS,xla_b=2"]) == [
        ("dots", 56, {"residual_dtype": "compute"}, {"xla_cmd": "FUSION,CUBLAS", "xla_b": 2})]
    for bad, what in (("dots:4@", "nothing after '@'"), ("dots:4@fast=1", "'fast=1' must be xla_NAME=VALUE"),
                      ("dots:4@xla_a", "'xla_a' must be xla_NAME=VALUE"),
                      ("dots:4@xla_a=1,b=2", "'b=2' must be xla_NAME=VALUE"),
                      ("dots:4@FUSION,xla_a=1", "'FUSION' must be xla_NAME=VALUE")):
        with pytest.raises(ValueError, match=what):
            parse_sweep([bad])


def test_bench_train_refuses_an_unknown_init_prng():
    from experiments.bench_train import main

    with pytest.raises(SystemExit, match="--run.init-prng 'nope'.*unsafe_rbg"):
        main(["--config", "tiny", "--run.sweep", "dots:2", "--run.init-prng", "nope"])
    with pytest.raises(SystemExit, match="--run.init-on 'gpu': must be one of \\('device', 'host'\\)"):
        main(["--config", "tiny", "--run.sweep", "dots:2", "--run.init-on", "gpu"])


def test_bench_train_writes_each_sweep_point_as_it_ends(tmp_path, monkeypatch):
    """A sweep killed after its first point (the device call's time limit) still leaves that point in
    --run.out, marked incomplete."""
    from experiments.bench_train import main
    from wam_jax.train import bench

    point = {"device_kind": "cpu", "stage": 2, "per_device_batch": 2, "remat": "dots", "step_time_s": 1.0,
             "samples_per_s": 2.0, "tokens_per_s": 1.0, "achieved_tflops_per_device": 0.0, "mfu": float("nan"),
             "device_peak_gib": [0.0], "device_capacity_gib": 0.0, "compile_s": 1.0, "point_name": "dots_2"}

    def killed_after_one_point(*args, on_result, **kwargs):
        on_result(point)
        raise KeyboardInterrupt("the call's time limit")

    monkeypatch.setattr(bench, "bench_sweep", killed_after_one_point)
    out = tmp_path / "bench_train.json"
    with pytest.raises(KeyboardInterrupt):
        main(["--config", "tiny", "--run.sweep", "dots:2", "dots:4", "--run.out", str(out)])
    r = json.loads(out.read_text())
    assert r["complete"] is False and [p["point_name"] for p in r["results"]] == ["dots_2"]


def test_bench_train_sweep_runs_and_counts_flops(tmp_path, repo_root):
    out = tmp_path / "bench_train.json"
    _run(repo_root, "experiments.bench_train", "--config", "tiny", "--run.out", str(out), "--run.sweep",
         "dots:2:compute+fusedproj@xla_cpu_enable_fast_math=false", "dots:2@xla_no_such_option=true",
         "--run.steps", "2",
         "--run.warmup", "1", "--run.no-profile-vae", "--run.autotune-cache-dir", str(tmp_path / "autotune"))
    r = json.loads(out.read_text())
    assert r["complete"] is True
    # the point with an option XLA does not know fails alone, named, and does not take the state with it
    (err,) = r["errors"]
    assert "point dots_2_o1" in err and "xla_no_such_option" in err
    (p,) = r["results"]
    assert (p["remat"], p["per_device_batch"], p["residual_dtype"], p["fused_projections"]) == (
        "dots", 2, "compute", True)
    assert p["compiler_options"] == {"xla_cpu_enable_fast_math": False}
    assert p["point_name"] == "dots_2_compute-fusedproj_o0"
    assert p["init_param_prng"] == "unsafe_rbg"  # the sweep's default: the step is the same program
    assert p["init_params_on"] == "host"  # drawn by the CPU backend, then copied (the sweep's default)
    # the autotune cache option reached the compile (a GPU option: XLA:CPU accepts it and ignores it)
    assert p["autotune_cache_dir"] == str(tmp_path / "autotune")
    assert math.isfinite(p["loss"]) and p["step_time_s"] > 0 and p["step_time_sync_s"] > 0
    f = p["flops_per_sample"]
    parts = f["vae"] + f["text"] + f["video_loss_pass"] + f["feature_pass"] + f["motion"]
    assert f["total"] == parts > 0
    assert math.isclose(p["model_tflops_per_step"] * 1e12, f["total"] * p["global_batch"], rel_tol=1e-6)
    assert math.isnan(p["mfu"])  # no peak is known for a CPU: MFU is not made up


def test_flag_set_entries_parse_and_bad_ones_are_named():
    from experiments.bench_infer import parse_flag_set

    assert parse_flag_set("base=") == ("base", "", "")
    assert parse_flag_set("graphs=--xla_a=FUSION,CUBLAS;--xla_b=1") == ("graphs", "--xla_a=FUSION,CUBLAS --xla_b=1", "")
    assert parse_flag_set("video_xla=|--cfg.model.video.attention=xla") == (
        "video_xla", "", "--cfg.model.video.attention=xla")
    assert parse_flag_set("v=|--run.no-tree-chunk;--cfg.model.video.attention;xla") == (
        "v", "", "--run.no-tree-chunk --cfg.model.video.attention xla")
    with pytest.raises(ValueError, match="entry 'nameless' must be NAME=FLAGS"):
        parse_flag_set("nameless")


def test_stage_timing_interleaves_rounds_and_warms_up():
    from experiments.bench_infer import _time_rounds

    calls = []
    stages = {name: ((lambda n=name: calls.append(n)), ()) for name in ("a", "b")}
    r = _time_rounds(stages, iters=4, warmup=3, rounds=2, sync=lambda x: x, warmup_s=0.0)
    # 3 warm-up calls per stage, then a, a, b, b, a, a, b, b (two rounds of two calls each)
    assert calls == ["a"] * 3 + ["b"] * 3 + ["a", "a", "b", "b"] * 2
    assert r["a"]["n"] == 4 and len(r["b"]["round_medians_ms"]) == 2
    calls.clear()
    _time_rounds({"a": stages["a"]}, iters=1, warmup=0, rounds=1, sync=lambda x: x, warmup_s=0.02)
    assert len(calls) > 2  # the warm-up ran for its 20 ms, not for zero calls
    with pytest.raises(ValueError, match="--run.rounds must be >= 1"):
        _time_rounds(stages, iters=4, warmup=0, rounds=0, sync=lambda x: x)


def test_stage_timing_frees_each_result_before_the_next_call_unless_held():
    """A serving loop drops the chunk before the next one; `_held` stages keep it alive (another device
    address per call): the two regimes are timed apart."""
    import weakref

    from experiments.bench_infer import _time_rounds

    class Result:
        pass

    alive_at_call = {"free": [], "kept_held": []}
    last = {}

    def make(name):
        def fn():
            ref = last.get(name)
            alive_at_call[name].append(ref is not None and ref() is not None)
            out = Result()
            last[name] = weakref.ref(out)
            return out
        return fn

    stages = {name: (make(name), ()) for name in alive_at_call}
    _time_rounds(stages, iters=3, warmup=0, rounds=1, sync=lambda x: x, hold_previous=frozenset({"kept_held"}))
    assert alive_at_call["free"] == [False, False, False]
    assert alive_at_call["kept_held"] == [False, True, True]
    # the goal verdict and the profile never come from the held diagnostic
    from experiments.bench_infer import HELD_SUFFIX, _serving_chunk

    assert _serving_chunk("chunk_policy_grouped") and not _serving_chunk("chunk_policy_grouped" + HELD_SUFFIX)
    assert not _serving_chunk("vae_encode")


def test_bench_mjx_c_baselines_report_the_fastest_of_their_runs():
    """bench_mjx's C MuJoCo baselines (the denominator of the 10x goal) on the Kick Soccer scene."""
    import math

    from experiments.bench_mjx import bench_cpu, bench_cpu_physics

    for r in (bench_cpu(2, 3, 1, 1.0, {}, reps=2), bench_cpu_physics(2, 3, 1, {}, reps=2)):
        assert r["envs"] == 2 and r["ticks"] == 3
        assert len(r["walls_s"]) == 2 and r["wall_s"] == min(r["walls_s"]) > 0
        assert math.isclose(r["control_steps_per_s"], 2 * 3 / r["wall_s"])
        assert math.isclose(r["physics_steps_per_s"], 4 * r["control_steps_per_s"])
    with pytest.raises(ValueError, match="--cpu-reps must be >= 1"):
        bench_cpu_physics(2, 3, 1, {}, reps=0)
