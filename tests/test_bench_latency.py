"""benchmarks/bench_latency.py runs end to end (real processes; no timing assertions)."""

import math

import pytest

from benchmarks import bench_latency

pytestmark = pytest.mark.integration


def test_loop_latency_bench_runs_and_reports_every_figure(tmp_path):
    # 6 s, not 2: the agents record from their start, and the first rounds (before they
    # line up) can exceed the histogram (> 100 ms, p99 = inf) when they are >= 1 % of it
    out = bench_latency.measure_loop_latency(quick=True, duration_s=6.0,
                                             log_dir=str(tmp_path))
    for key in ("p50", "p99", "floor_p50", "floor_p99"):
        assert out[key] is not None and math.isfinite(out[key]) and out[key] > 0.0, key
    assert out["p50"] <= out["p99"] and out["floor_p50"] <= out["floor_p99"]
    assert out["samples"] > 0 and out["floor_samples"] > 0
    assert out["robots"] == 3 and out["rate_hz"] == 40
    assert set(out["per_robot"]) == {"r1", "r2", "r3"}
    assert out["payload_bytes"] == bench_latency.state_frame_bytes()


def test_histogram_percentiles():
    hist = {"0.05": 50, "0.1": 49, "3": 1}
    assert bench_latency._hist_percentile(hist, 0.5) == 0.05
    assert bench_latency._hist_percentile(hist, 0.99) == 0.1
    assert bench_latency._hist_percentile(hist, 1.0) == 3.0
    assert bench_latency._hist_percentile({}, 0.5) is None
