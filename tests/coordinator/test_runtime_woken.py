"""The coordinator's event-driven real-time driver (run_realtime on a link with
``wait_frames``) on an in-process bus and a fake clock: it ticks when the round of
states is complete, within its rate cap, and at its deadline when a robot is late."""

import math

import pytest

from coordinator.cluster import make_cluster
from coordinator.config import COORDINATOR_SCHEMA
from coordinator.controllers.pd import ClusterPD, PDGains
from coordinator.realtime import LATE_TICK_FRACTION, MIN_TICK_FRACTION, run_realtime
from coordinator.reference import LineReference
from coordinator.runtime import CoordinatorRuntime
from protocol import codec
from protocol.inproc import InProcBus
from protocol.messages import State

PERIOD = 0.025
POSES = {"r1": (0.2, 0.0, math.pi / 2), "r2": (0.0, 0.0, math.pi / 2)}


class Rig:
    def __init__(self, arrivals):
        """``arrivals``: sorted ``(time_s, robot_id)`` of the states the robots send."""
        self.bus = InProcBus()
        self.links = dict((rid, self.bus.agent_link(rid)) for rid in POSES)
        link = self.bus.coordinator_link()
        link.wait_frames = self.wait_frames
        cfg = COORDINATOR_SCHEMA.defaults()
        cluster = make_cluster("two")
        reference = LineReference(
            origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2, shape=(0.25,)
        )
        self.coordinator = CoordinatorRuntime(
            cfg, cluster, ClusterPD(PDGains(), cluster), reference, link
        )
        self.now = 0.0
        self.arrivals = list(arrivals)
        self.seq = dict((rid, 0) for rid in POSES)
        self.ticks = []
        step = self.coordinator.step

        def spy(now_s):
            self.ticks.append(now_s)
            return step(now_s)

        self.coordinator.step = spy

    def wait_frames(self, timeout_s):
        if self.arrivals and self.arrivals[0][0] <= self.now + timeout_s:
            self.now, rid = self.arrivals.pop(0)
            self.seq[rid] += 1
            self.links[rid].send(
                "state",
                codec.encode(
                    State(
                        rid,
                        self.seq[rid],
                        self.now,
                        list(POSES[rid]),
                        [0.0, 0.0],
                        [0.0, 0.0],
                        -1,
                        [],
                    )
                ),
                self.now,
            )
            return True
        self.now += timeout_s
        return False

    def run(self, until_s):
        run_realtime(
            self.coordinator,
            PERIOD,
            lambda: self.now >= until_s,
            clock=lambda: self.now,
            sleep=lambda s: None,
        )


def rounds(n, start=0.001, spread=0.0005, late=()):
    out = []
    for k in range(n):
        t = start + k * PERIOD
        out.append((t, "r1"))
        out.append((t + spread + (0.012 if k in late else 0.0), "r2"))
    return sorted(out)


def test_ticks_follow_the_completed_rounds():
    rig = Rig(rounds(12))
    rig.run(0.3)
    assert rig.coordinator.mode == "running"
    # once running, every tick comes right after r2's state completed its round
    r2 = [t for t, rid in rounds(12) if rid == "r2"]
    late_ticks = [t for t in rig.ticks if t > 0.06]
    assert late_ticks and all(min(abs(t - a) for a in r2) < 1e-9 for t in late_ticks)
    gaps = [b - a for a, b in zip(rig.ticks, rig.ticks[1:])]
    assert min(gaps) >= MIN_TICK_FRACTION * PERIOD - 1e-9
    assert max(gaps) <= (1.0 + LATE_TICK_FRACTION) * PERIOD + 1e-9


def test_a_late_robot_does_not_hold_the_cluster_beyond_the_deadline():
    rig = Rig(rounds(12, late=(6,)))
    rig.run(0.3)
    gaps = [b - a for a, b in zip(rig.ticks, rig.ticks[1:])]
    assert max(gaps) == pytest.approx((1.0 + LATE_TICK_FRACTION) * PERIOD)


def test_without_wait_frames_the_loop_is_periodic():
    rig = Rig([])
    del rig.coordinator.link.wait_frames
    sleeps = []
    stops = iter([False] * 4 + [True])
    run_realtime(
        rig.coordinator,
        PERIOD,
        lambda: next(stops),
        clock=lambda: rig.now,
        sleep=lambda s: sleeps.append(s),
    )
    assert len(rig.ticks) == 4 and sleeps  # run_periodic's fixed cadence
