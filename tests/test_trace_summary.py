"""wam_jax.trace_summary on synthetic trace events (the GPU trace has the same event fields)."""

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
