"""Loop-latency records (issue 9): timed samples in the agents' record, their opt-in
log line, the benchmark's common window of loop and floor, and the frozen heap the
services start their real-time loops with."""

import gc
import json
import logging

import pytest

from agents.runtime import (
    LATENCY_RECORD_PREFIX,
    LATENCY_SAMPLES_ENV,
    LatencyStats,
    run_realtime,
)
from clusterspace.bench import latency as bench_latency
from tests.agents.test_agent_runtime import DT, LOGGER, cmd_for_state, tick_time
from tests.agents.test_agent_runtime import Rig as AgentRig


def test_timed_samples_keep_their_times_through_the_ring():
    stats = LatencyStats(size=3)
    for i in range(5):
        stats.add(0.001 * i, 10.0 + i)
    stats.add(0.009)  # no time
    assert stats.timed_samples() == [(13.0, 0.003), (14.0, 0.004), (None, 0.009)]
    assert stats.samples() == [0.003, 0.004, 0.009]
    assert stats.count == 6


def test_loop_samples_carry_the_publish_time_of_their_state():
    rig = AgentRig()
    rig.tick()  # t = 0: state 1
    cmd_for_state(rig, 1, seq=1)
    rig.runtime.ingest(0.004)
    summary = rig.runtime.latency_summary(samples=True)
    assert summary["loop_samples"] == {"published_s": [0.0], "latency_s": [0.004]}
    assert "loop_samples" not in rig.runtime.latency_summary()


def _logged_summary(caplog, monkeypatch, value):
    if value is None:
        monkeypatch.delenv(LATENCY_SAMPLES_ENV, raising=False)
    else:
        monkeypatch.setenv(LATENCY_SAMPLES_ENV, value)
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    caplog.clear()
    rig = AgentRig()
    clock = iter(tick_time(i) for i in range(1000))
    stops = iter([False, False, True])
    run_realtime(
        rig.runtime, DT, lambda: next(stops), clock=lambda: next(clock), sleep=lambda _s: None
    )
    (record,) = [r for r in caplog.records if LATENCY_RECORD_PREFIX in r.getMessage()]
    return record.levelno, json.loads(record.getMessage().split(LATENCY_RECORD_PREFIX, 1)[1])


def test_samples_are_logged_only_when_asked_for(caplog, monkeypatch):
    level, logged = _logged_summary(caplog, monkeypatch, None)
    assert level == logging.DEBUG and "loop_samples" not in logged
    level, logged = _logged_summary(caplog, monkeypatch, "1")
    assert level == logging.INFO  # where the benchmark, which asks for them, reads them
    assert logged["loop_samples"] == {"published_s": [], "latency_s": []}


def test_the_benchmark_reads_the_record_line():
    line = '2026-12-20 06:00:00,000 INFO agents.runtime: [r1] %s{"robot": "r1"}' % (
        LATENCY_RECORD_PREFIX
    )
    text = "x INFO agents.runtime: [r1] agent loop latency: 5 commands, p50 1.00 ms\n" + line
    assert bench_latency._LATENCY_LINE.findall(text) == ['{"robot": "r1"}']


def test_the_window_cuts_loop_and_floor_alike():
    sent = [100.0 + 0.025 * k for k in range(200)]  # 5 s of pings
    start, end = bench_latency.window_of(sent, 1.0)
    assert start == pytest.approx(101.0) and end == sent[-1]
    assert bench_latency.window_of([], 1.0) is None
    pairs = [
        (99.9, 0.03),
        (100.5, 0.02),
        (101.0, 0.002),
        (103.0, 0.004),
        (104.975, 0.001),
        (105.2, 0.06),
    ]  # before the pings, warm-up, window, window, last, shutdown
    assert bench_latency.in_window(pairs, start, end) == [0.002, 0.004, 0.001]
    floor = list(zip(sent, [0.001] * len(sent)))
    assert len(bench_latency.in_window(floor, start, end)) == 160


def test_a_window_longer_than_the_ring_is_refused():
    summary = {
        "robot": "r1",
        "loop": {"count": 10},
        "loop_samples": {"published_s": [5.0, 6.0], "latency_s": [0.002, 0.002]},
    }
    with pytest.raises(RuntimeError, match="newest 2 samples"):
        bench_latency.loop_pairs(summary, 4.0)
    assert bench_latency.loop_pairs(summary, 5.0) == [(5.0, 0.002), (6.0, 0.002)]
    with pytest.raises(RuntimeError, match="no samples"):
        bench_latency.loop_pairs({"robot": "r1", "loop": {"count": 0}}, 0.0)


def test_services_freeze_the_heap_before_their_real_time_loops(monkeypatch):
    from agents.config import AGENT_SCHEMA
    from clusterspace import services
    from coordinator.config import COORDINATOR_SCHEMA
    from protocol.inproc import InProcBus

    frozen = []
    monkeypatch.setattr(
        services, "run_agent_loop", lambda *args: frozen.append(("agent", gc.get_freeze_count()))
    )
    monkeypatch.setattr(
        services,
        "run_coordinator_realtime",
        lambda *args: frozen.append(("coordinator", gc.get_freeze_count())),
    )
    bus = InProcBus()
    try:
        gc.unfreeze()
        services.run_agent(AGENT_SCHEMA.defaults(), lambda: True, link=bus.agent_link("r1"))
        gc.unfreeze()
        services.run_coordinator(
            COORDINATOR_SCHEMA.defaults(), lambda: True, link=bus.coordinator_link()
        )
    finally:
        gc.unfreeze()
    assert [who for who, _n in frozen] == ["agent", "coordinator"]
    assert all(n > 0 for _who, n in frozen)
