"""clusterspace/bench/latency.py runs end to end (real processes; no timing assertions)."""

import math

import pytest

from clusterspace.bench import latency as bench_latency

pytestmark = pytest.mark.integration


@pytest.mark.slow
def test_loop_latency_bench_runs_and_reports_every_figure(tmp_path, monkeypatch):
    import time

    from clusterspace import up

    spans = []  # the bench's own status subscriptions: (opened, closed) monotonic s

    class Monitor(up.StatusMonitor):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            spans.append([time.monotonic(), None])
            self._span = spans[-1]

        def close(self):
            self._span[1] = time.monotonic()
            super().close()

    monkeypatch.setattr(up, "StatusMonitor", Monitor)
    # 6 s, not 2: the whole-record figures (all_*) include the agents' first rounds
    # (before they line up), which can exceed the histogram (> 100 ms, inf) when they
    # are >= 1 % of it
    out = bench_latency.measure_loop_latency(quick=True, duration_s=6.0, log_dir=str(tmp_path))
    for key in ("p50", "p99", "floor_p50", "floor_p99", "all_p50", "all_p99"):
        assert out[key] is not None and math.isfinite(out[key]) and out[key] > 0.0, key
    assert out["p50"] <= out["p99"] and out["floor_p50"] <= out["floor_p99"]
    assert out["samples"] > 0 and out["floor_samples"] > 0
    # one window for both records: the warm-up cut from the first ping, up to the last
    assert out["warmup_s"] == bench_latency.WARMUP_S
    assert 0.0 < out["window_s"] <= 6.0 - out["warmup_s"] + 0.1
    assert out["floor_samples"] <= out["window_s"] * out["rate_hz"] + 1
    assert out["samples"] <= out["all_samples"]
    assert sum(r["count"] for r in out["per_robot"].values()) == out["samples"]
    # no status decoding in the bench process while the floor (and the window) runs
    assert len(spans) == 2 and spans[0][1] is not None
    assert spans[1][0] - spans[0][1] >= 6.0
    assert out["last_mode"] == "running"
    # the agents send what a physical robot sends: no ground truth
    assert out["truth"] is False and out["truth_seen"] is False
    assert out["robots"] == 3 and out["rate_hz"] == 40
    assert set(out["per_robot"]) == {"r1", "r2", "r3"}
    assert out["payload_bytes"] == bench_latency.state_frame_bytes()


def test_histogram_percentiles():
    hist = {"0.05": 50, "0.1": 49, "3": 1}
    assert bench_latency._hist_percentile(hist, 0.5) == 0.05
    assert bench_latency._hist_percentile(hist, 0.99) == 0.1
    assert bench_latency._hist_percentile(hist, 1.0) == 3.0
    assert bench_latency._hist_percentile({}, 0.5) is None
