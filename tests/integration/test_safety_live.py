"""The safety filter in a live cluster: real router, coordinator and agent processes.

Two simulated robots are told to shrink their spacing to 8 cm (``d_c = 0.04 m``), far
below their 20 cm bodies.  Their ground truth (published by the simulated agents, carried
in the coordinator's status) must never overlap, and the status must show the filter
acting on them.  The same run with ``--set safety.enabled=false`` shows the robots do
overlap without it: the test would catch a filter that does nothing.
"""

import math
import time

import pytest

from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args

pytestmark = [pytest.mark.integration, pytest.mark.slow]

POSES = {"r1": (0.2, 0.0, math.pi / 2), "r2": (-0.2, 0.0, math.pi / 2)}
BODY_RADIUS_M = 0.10  # the agents' default (the EV3 driving base)


def _run(processes, router, cluster, sets, duration_s):
    """Start the cluster with coordinator ``sets``; return every status seen in
    ``duration_s`` after it first runs."""
    monitor = StatusMonitor(router, cluster)
    try:
        shrink = [
            "reference_shape=0.04",
            "reference_velocity_mps=0.0,0.05",
            "reference_origin_m=0.0,0.0",
        ]
        processes.start(
            "coordinator-" + cluster, *coordinator_args(router, cluster, sets=shrink + sets)
        )
        for rid, pose in POSES.items():
            processes.start(
                "agent-%s-%s" % (cluster, rid),
                *sim_agent_args(rid, router, cluster, pose, sets=["publish_truth=true"]),
            )
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            msg = monitor.latest()
            if msg is not None and msg.mode == "running":
                break
            time.sleep(0.05)
        else:
            raise AssertionError("the cluster never ran: %r" % (monitor.latest(),))
        start = time.monotonic()
        time.sleep(duration_s)
        return [m for t, m in monitor.snapshot() if t >= start]
    finally:
        monitor.close()


def _gaps(statuses):
    """Body-to-body gap (m) of the two robots' ground truth in every status."""
    gaps = []
    for msg in statuses:
        a, b = (msg.robots[rid].get("truth") for rid in POSES)
        if a and b:
            gaps.append(math.dist(a[:2], b[:2]) - 2 * BODY_RADIUS_M)
    return gaps


def test_robots_told_to_overlap_never_touch_and_the_status_shows_the_filter(processes, router):
    statuses = _run(processes, router, "isafe", [], duration_s=8.0)
    gaps = _gaps(statuses)
    assert len(gaps) > 50, "too few statuses with ground truth: %d" % len(gaps)
    assert min(gaps) >= 0.0, "bodies overlapped by %.3f m" % -min(gaps)
    # they did close in (from 0.20 m) and the filter holds them at its distance
    # (margin 0.05 m plus both look-ahead offsets, 0.04 m each), not where the controller
    # wanted them (0.12 m into each other)
    assert 0.11 < gaps[-1] < 0.16
    acting = [msg.robots["r1"].get("safety") for msg in statuses]
    assert any(acting), "the status never showed the filter acting"


def test_without_the_filter_the_same_robots_overlap(processes, router):
    statuses = _run(processes, router, "iunsafe", ["safety.enabled=false"], duration_s=8.0)
    gaps = _gaps(statuses)
    assert len(gaps) > 50
    assert min(gaps) < -0.05, "without the filter the bodies should overlap: %r" % min(gaps)
    assert not any(msg.robots["r1"].get("safety") for msg in statuses)
