"""wam_jax.trace_summary on synthetic trace events (the GPU trace has the same event fields)."""

import pytest

from wam_jax.trace_summary import gap_summary, host_summary


def _k(ts, dur, name="k"):
    return {"ph": "X", "ts": ts, "dur": dur, "name": name}


def test_gap_summary_splits_calls_and_sums_idle_time():
    # two calls 1 ms apart; call 1: kernels [0,10] [11,20] [30,40] -> idle 1 + 10 us; call 2: [1040,1050] [1053,1060]
    events = [_k(11, 9), _k(0, 10), _k(30, 10, "after_long_gap"), _k(1040, 10), _k(1053, 7)]
    g = gap_summary(events)
    assert g["calls_found"] == 2
    assert g["span_ms_per_call"] == (40 + 20) / 2 / 1e3
    assert g["idle_ms_per_call"] == (11 + 3) / 2 / 1e3
    assert g["gap_histogram_per_call"] == {"<2us": 0.5, "2-5us": 0.5, "5-20us": 0.5, "20-500us": 0.0}
    assert g["longest_gaps_us"][0] == {"gap_us": 10.0, "next_kernel": "after_long_gap"}
    # overlapping kernels (another stream on the same lane) are not idle time
    assert gap_summary([_k(0, 10), _k(5, 10), _k(15, 1)])["idle_ms_per_call"] == 0.0


def test_host_summary_ranks_by_total_time_per_call():
    rows = host_summary([_k(0, 100, "dispatch"), _k(200, 100, "dispatch"), _k(50, 150, "wait")], calls=2)
    assert rows[0] == {"name": "dispatch", "ms_per_call": 0.1, "count_per_call": 1.0}
    assert rows[1]["name"] == "wait" and rows[1]["ms_per_call"] == 0.075


def test_scope_breakdown_maps_graph_kernels_through_the_hlo():
    from wam_jax.trace_summary import scope_breakdown

    hlo = "\n".join([
        'ENTRY %main {',
        '  %loop_convert_fusion.22 = bf16[4]{0} fusion(%p), kind=kLoop, calls=%c, '
        'metadata={op_name="jit(fn)/transpose(jvp(MotionWAM.loss))/MotionWAM.video_loss/video/blocks/mlp/convert"}',
        '  ROOT %fusion.3 = f32[4]{0} fusion(%q), kind=kLoop, calls=%d, '
        'metadata={op_name="jit(fn)/jvp(MotionWAM.loss)/MotionWAM.encode_frames/vae.encode/encoder/conv_in/add"}',
        '}'])
    kernels = [
        # inside a CUDA graph: no name arg, the kernel name spells the HLO fusion with "_" for "."
        {"name": "loop_convert_fusion_22", "dur": 30.0, "args": {"hlo_op": "command_buffer_1"}},
        {"name": "fusion_3", "dur": 10.0, "args": {"hlo_op": "command_buffer_1"}},
        # outside graphs the event names its op
        {"name": "sm90_xmma_fprop_implicit_gemm_bf16", "dur": 40.0,
         "args": {"name": "jit(fn)/MotionWAM.encode_frames/vae.encode/encoder/down_0/conv1/conv_general_dilated"}},
        {"name": "void cudnn::engines_precompiled::nchwToNhwcKernel<bf16>", "dur": 20.0,
         "args": {"name": "jit(fn)/MotionWAM.encode_frames/vae.encode/encoder/down_0/conv1/conv_general_dilated"}},
        # a cuBLAS kernel inside a graph: nothing names it
        {"name": "nvjet_sm90_tst_256x128", "dur": 100.0, "args": {"hlo_op": "command_buffer_1"}},
    ]
    out = scope_breakdown(kernels, hlo, calls=2)
    rows = {(r["scope"], r["direction"], r["kind"]): r["ms_per_call"] for r in out["rows"]}
    assert rows == {("video_loss", "backward", "elementwise"): 0.015, ("vae", "forward", "elementwise"): 0.005,
                    ("vae", "forward", "gemm"): 0.02, ("vae", "forward", "conv_layout"): 0.01,
                    ("unmapped", "?", "gemm"): 0.05}
    assert out["busy_ms_per_call"] == 0.1
    assert out["by_kind_ms_per_call"] == {"gemm": 0.07, "elementwise": 0.02, "conv_layout": 0.01}
    assert out["rows"][0]["scope"] == "unmapped" and abs(sum(r["share"] for r in out["rows"]) - 1) < 1e-12


def test_trace_summary_cli_reads_a_trace_and_hlo(tmp_path, capsys):
    import gzip
    import json

    from wam_jax.trace_summary import main

    trace = {"traceEvents": [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/host:CPU"}},
        {"ph": "X", "pid": 1, "tid": 7, "ts": 0, "dur": 5.0, "name": "fusion_1", "args": {"hlo_module": "jit_fn"}},
        {"ph": "X", "pid": 1, "tid": 7, "ts": 9, "dur": 3.0, "name": "fusion_1", "args": {"hlo_module": "jit_other"}},
        {"ph": "X", "pid": 2, "tid": 1, "ts": 0, "dur": 500.0, "name": "host work", "args": {}},
    ]}
    with gzip.open(tmp_path / "t.json.gz", "wt") as f:
        json.dump(trace, f)
    (tmp_path / "p.hlo.txt").write_text('  %fusion.1 = f32[] fusion(), metadata={op_name="jit(fn)/MotionWAM.motion_loss/motion.loss/add"}\n')
    out = main([str(tmp_path / "t.json.gz"), str(tmp_path / "p.hlo.txt"), "--module", "jit_fn"])
    assert out["rows"] == [{"scope": "motion", "direction": "forward", "kind": "elementwise",
                            "ms_per_call": 0.005, "share": 1.0}]
    assert "motion / forward / elementwise" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no device events"):
        with gzip.open(tmp_path / "h.json.gz", "wt") as f:
            json.dump({"traceEvents": [trace["traceEvents"][1], trace["traceEvents"][4]]}, f)
        main([str(tmp_path / "h.json.gz"), str(tmp_path / "p.hlo.txt")])
