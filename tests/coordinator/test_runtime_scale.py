"""A coordinator of a big cluster (300 and 1000 robots) on an in-process bus: it ticks,
publishes a status that decodes and sends every robot its command (no timing here:
benchmarks time it)."""

import math

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.config import COORDINATOR_SCHEMA
from coordinator.controllers import make_controller
from coordinator.modes import Mode
from coordinator.reference import LineReference
from coordinator.runtime import CoordinatorRuntime
from coordinator.status import STATUS_ROBOT_ENTRIES
from protocol import codec
from protocol.inproc import InProcBus
from protocol.messages import (
    FLAG_WATCHDOG,
    MAX_STATUS_DIMS,
    MAX_STATUS_ROBOTS,
    STATUS_SUMMARY_KEY,
    State,
)


class BigCluster:
    def __init__(self, n):
        self.bus = InProcBus()
        self.ids = ["r%d" % (i + 1) for i in range(n)]
        self.links = dict((rid, self.bus.agent_link(rid)) for rid in self.ids)
        cluster = make_cluster_for("n", n)
        # 0.5 m apart, outside the safety filter's reach (its crowd QPs are the safety
        # tests' and benchmarks' business: at 0.3 m one 1000-robot tick took 25 s)
        self.poses = [(0.5 * (i % 40), 0.5 * (i // 40), math.pi / 2) for i in range(n)]
        c = cluster.forward(np.array([v for p in self.poses for v in p]))
        cfg = COORDINATOR_SCHEMA.defaults()._replace(robots=tuple(self.ids), kind="n")
        reference = LineReference(
            origin_m=(float(c[0]), float(c[1])),
            velocity_mps=(0.0, 0.1),
            heading_rad=float(c[2]),
            shape=tuple(float(v) for v in c[3 : cluster.n_pose]),
        )
        controller = make_controller({"kind": "pd"}, cluster)
        self.coordinator = CoordinatorRuntime(
            cfg, cluster, controller, reference, self.bus.coordinator_link()
        )
        self.k = 0

    def tick(self, silent=(), watchdog=()):
        now = 1.0 + 0.025 * self.k
        self.k += 1
        for rid, pose in zip(self.ids, self.poses):
            if rid in silent:
                continue
            # a watchdog after one of our commands was applied: the robot is not ok
            flags, cmd_seq = ([FLAG_WATCHDOG], 5) if rid in watchdog else ([], -1)
            self.links[rid].send(
                "state",
                codec.encode(
                    State(rid, self.k, now, list(pose), [0.0, 0.0], [0.0, 0.0], cmd_seq, flags)
                ),
                now,
            )
        mode = self.coordinator.step(now)
        return now, mode

    def commands(self, now):
        out = {}
        for rid, link in self.links.items():
            frames = [p for channel, p in link.receive(now) if channel == "cmd"]
            out[rid] = frames
        return out

    def status(self):
        return codec.decode(self.bus.status[-1], expected_kind="status")


@pytest.mark.parametrize("n", [300, 1000])
def test_a_big_cluster_ticks_publishes_status_and_commands_every_robot(n):
    big = BigCluster(n)
    for _ in range(3):
        now, mode = big.tick()
        assert mode == Mode.RUNNING
        sent = big.commands(now)
        assert all(len(frames) == 1 for frames in sent.values())
        for rid, (frame,) in sent.items():
            extras = {}
            cmd = codec.decode(frame, expected_kind="cmd", extras=extras)
            assert cmd.id == rid and extras["state_seq"] == big.k  # the state just sent
    assert big.bus.status_frames == 3 and big.coordinator.rejected == {}
    status = big.status()
    assert len(status.robots) == STATUS_ROBOT_ENTRIES + 1 <= MAX_STATUS_ROBOTS
    summary = status.robots[STATUS_SUMMARY_KEY]
    assert summary["robots"] == n and summary["ok"] == n and summary["not_ok"] == 0
    assert summary["listed"] == STATUS_ROBOT_ENTRIES and summary["not_ok_ids"] == []
    assert len(status.names) == min(2 * n, MAX_STATUS_DIMS) == len(status.error)
    assert summary["dims"] == 2 * n  # (n cluster: centroid, heading, 2n - 3 shape)
    assert list(status.robots)[0] == "r1"  # cluster order when all are ok


def test_a_big_cluster_status_lists_the_robots_that_are_not_ok_first():
    big = BigCluster(300)
    big.tick()
    big.commands(0.0)
    big.tick(watchdog=("r250", "r7"))  # watchdog after our command: not ok
    status = big.status()
    summary = status.robots[STATUS_SUMMARY_KEY]
    assert summary["not_ok"] == 2 and summary["not_ok_ids"] == ["r7", "r250"]
    assert summary["watchdog"] == 2
    assert list(status.robots)[:2] == ["r7", "r250"]
    assert status.robots["r250"]["ok"] is False and "r300" not in status.robots
    assert status.mode == "degraded"


def test_a_small_cluster_status_has_no_summary():
    big = BigCluster(STATUS_ROBOT_ENTRIES)
    big.tick()
    status = big.status()
    assert STATUS_SUMMARY_KEY not in status.robots
    assert len(status.robots) == STATUS_ROBOT_ENTRIES
