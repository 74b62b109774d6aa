"""Coordinator runtime + real agent runtimes on an in-process bus and a virtual clock."""

import math

import numpy as np
import pytest

from agents.backends.ideal import IdealBackend
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.runtime import AgentRuntime
from coordinator.cluster import make_cluster
from coordinator.config import COORDINATOR_SCHEMA
from coordinator.controllers.pd import ClusterPD, PDGains
from coordinator.modes import Mode
from coordinator.reference import LineReference
from coordinator.runtime import CoordinatorRuntime
from protocol import codec
from protocol.inproc import InProcBus
from protocol.messages import State

TICK_S = 0.005  # base tick: agents every 2 (10 ms), coordinator every 5 (25 ms)
THESIS_POSES = {"r1": (0.2, 0.0, math.pi / 2), "r2": (0.0, 0.0, math.pi / 2)}


class Lockstep:
    """Two ideal robots and a coordinator on one virtual clock (integer ticks)."""

    def __init__(self, poses=THESIS_POSES, **coordinator_overrides):
        self.bus = InProcBus()
        self.agents = {}
        for rid, pose in poses.items():
            cfg = AGENT_SCHEMA.defaults()._replace(robot_id=rid, initial_pose=pose)
            hw = IdealBackend(
                cfg.wheel_radius_m, cfg.wheel_separation_m, cfg.full_duty_speed_radps, pose
            )
            self.agents[rid] = AgentRuntime(cfg, AgentCore(cfg, hw), self.bus.agent_link(rid))
        cfg = COORDINATOR_SCHEMA.defaults()._replace(**coordinator_overrides)
        cluster = make_cluster("two")
        reference = LineReference(
            origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2, shape=(0.25,)
        )
        self.coordinator = CoordinatorRuntime(
            cfg, cluster, ClusterPD(PDGains(), cluster), reference, self.bus.coordinator_link()
        )
        self.k = 0
        self.frozen = set()  # robots whose agent does not run (simulates a partition)

    @property
    def now(self):
        return self.k * TICK_S

    def run(self, seconds):
        for _ in range(int(round(seconds / TICK_S))):
            if self.k % 2 == 0:
                for rid, agent in self.agents.items():
                    if rid not in self.frozen:
                        agent.step(self.now)
            if self.k % 5 == 0:
                self.coordinator.step(self.now)
            self.k += 1

    def status(self):
        return codec.decode(self.bus.status[-1], expected_kind="status")


def test_waits_for_every_robot_before_running():
    sim = Lockstep()
    sim.frozen = {"r2"}
    sim.run(1.0)
    assert sim.coordinator.mode == Mode.WAITING
    assert sim.agents["r1"].core.cmd_seq == -1  # nobody was commanded
    sim.frozen = set()
    sim.run(0.1)
    assert sim.coordinator.mode == Mode.RUNNING


def test_pd_cluster_converges_on_the_thesis_line():
    sim = Lockstep()
    sim.run(30.0)
    status = sim.status()
    assert status.mode == Mode.RUNNING
    err = dict(zip(status.names, status.error))
    assert abs(err["d_c"]) < 0.01
    assert abs(err["Q_c"]) < 0.05
    assert abs(err["x_c"]) < 0.02 and abs(err["y_c"]) < 0.02
    # the reference advanced with the running time: y_c ~ 0.1 m/s * 30 s
    assert status.reference[1] == pytest.approx(3.0, abs=0.1)
    for agent in sim.agents.values():
        assert "watchdog" not in agent.core.flags


def test_a_silent_robot_degrades_the_cluster_stops_the_others_and_recovers():
    sim = Lockstep(state_timeout_s=0.3, degraded_mode="stop")
    sim.run(10.0)
    assert sim.coordinator.mode == Mode.RUNNING
    t_ref = sim.coordinator.reference_time_s
    sim.frozen = {"r2"}
    sim.run(0.3 + 0.05)  # timeout + two coordinator periods
    assert sim.coordinator.mode == Mode.DEGRADED
    assert sim.status().mode == Mode.DEGRADED
    sim.run(1.0)
    # r1 was commanded to stop: it stands still while r2 is away
    assert sim.agents["r1"].core.twist == pytest.approx((0.0, 0.0), abs=1e-3)
    # the reference clock paused (it advanced at most through the detection window)
    assert sim.coordinator.reference_time_s - t_ref < 0.4
    sim.frozen = set()
    sim.run(10.0)
    status = sim.status()
    assert status.mode == Mode.RUNNING
    err = dict(zip(status.names, status.error))
    assert abs(err["d_c"]) < 0.01 and abs(err["Q_c"]) < 0.05


def test_bad_state_frames_are_counted_and_change_nothing():
    sim = Lockstep()
    sim.run(5.0)
    sim.coordinator._ingest(sim.now)  # take in what the agents already sent
    before = sim.coordinator.robot_vector().copy()
    good = sim.coordinator.tracks["r1"].state
    inject = sim.bus._to_coordinator  # what a hostile or broken sender would put there
    inject.append(("r1", "state", b"\xc1garbage"))
    inject.append(("r1", "state", codec.encode(good._replace(id="r2", seq=good.seq + 99))))
    inject.append(("r1", "state", codec.encode(good._replace(seq=0))))
    inject.append(("intruder", "state", codec.encode(good._replace(id="intruder"))))
    inject.append(
        (
            "r1",
            "state",
            codec.encode(
                State(
                    id="r1",
                    seq=good.seq + 1,
                    t=0.0,
                    pose=[9.0, 9.0, 0.0],
                    twist=[0.0, 0.0],
                    wheel_speeds=[0.0, 0.0],
                    cmd_seq=-1,
                    flags=[],
                )
            )[:-3],
        )
    )  # truncated
    sim.coordinator._ingest(sim.now)
    rejected = sim.coordinator.rejected
    assert rejected["decode"] == 2
    assert rejected["wrong_id"] == 1
    assert rejected["stale_seq"] == 1
    assert rejected["unknown_robot"] == 1
    np.testing.assert_allclose(sim.coordinator.robot_vector(), before)
    sim.run(1.0)  # and the loop goes on
    assert sim.coordinator.mode == Mode.RUNNING


def test_commands_carry_increasing_seq_and_the_configured_ttl():
    sim = Lockstep(cmd_ttl_s=0.4)
    sim.run(1.0)
    link = sim.bus._to_agent["r1"]
    sim.coordinator.step(sim.now + TICK_S)
    channel, payload = link[-1]
    cmd = codec.decode(payload, expected_kind="cmd")
    assert channel == "cmd" and cmd.id == "r1" and cmd.ttl_s == 0.4
    sim.coordinator.step(sim.now + 2 * TICK_S)
    assert codec.decode(link[-1][1], expected_kind="cmd").seq > cmd.seq


def test_a_restarted_coordinator_is_obeyed_when_seeded_above_its_predecessor():
    """A newer epoch (the coordinator's start time) is obeyed at once; an older one once
    the robot has been without a command for cmd_timeout_s."""
    sim = Lockstep()
    sim.run(3.0)
    old = sim.coordinator
    applied = sim.agents["r1"].core.cmd_seq
    assert applied > 0
    # a new coordinator seeded like the service does it (higher than anything before)
    cfg, cluster = old.config, old.cluster
    sim.bus = sim.bus  # same bus, same agents
    sim.coordinator = CoordinatorRuntime(
        cfg,
        cluster,
        ClusterPD(PDGains(), cluster),
        old.reference,
        sim.bus.coordinator_link(),
        first_cmd_seq=applied + 1_000_000,
    )
    sim.run(1.0)
    assert sim.agents["r1"].core.cmd_seq > applied + 1_000_000
    assert "watchdog" not in sim.agents["r1"].core.flags
    # one that restarts its sequence at zero (a clock gone back) is refused while the
    # newer one's commands are fresh, and obeyed once the robot has stopped for
    # cmd_timeout_s: the high-water mark is forgotten (docs/protocol.md, command order)
    stale = CoordinatorRuntime(
        cfg,
        cluster,
        ClusterPD(PDGains(), cluster),
        old.reference,
        sim.bus.coordinator_link(),
        first_cmd_seq=0,
    )
    sim.coordinator = stale
    agent = sim.agents["r1"]
    timeout_s = agent.core.watchdog.cmd_timeout_s
    sim.run(timeout_s / 2)
    assert agent.rejected.get("stale_seq", 0) > 0
    sim.run(timeout_s)
    refused = agent.rejected["stale_seq"]
    sim.run(1.0)
    assert agent.rejected["stale_seq"] == refused  # (no more after the gap)
    assert agent.core.watchdog.epoch == 0 and agent.core.cmd_seq < applied
    assert "watchdog" not in agent.core.flags


def test_formation_requests_are_answered_refused_or_applied_by_the_tick():
    """A request on the in-process bus: refused while waiting (with the reason), applied
    while running (the reply carries the new target), refused for bodies too close (and
    nothing changes); an undecodable one gets a reply too."""
    from protocol.formation_wire import read_reply, request_payload

    sim = Lockstep()
    sim.frozen = {"r2"}
    sim.run(0.5)
    early = sim.bus.submit_formation(request_payload("operator", 1, 0.0, {"d_c": 0.3}, 2.0))
    sim.run(0.1)
    reply = read_reply(early.reply)
    assert not reply.ok and "waiting" in reply.reason and reply.seq == 1
    sim.frozen = set()
    sim.run(2.0)
    ok = sim.bus.submit_formation(request_payload("operator", 2, 0.0, {"d_c": 0.35}, 2.0))
    sim.run(0.1)
    reply = read_reply(ok.reply)
    assert reply.ok and reply.mode == "running" and reply.members == ["r1", "r2"]
    assert dict(zip(reply.names, reply.targets))["d_c"] == pytest.approx(0.35)
    close = sim.bus.submit_formation(request_payload("operator", 3, 0.0, {"d_c": 0.05}, 2.0))
    sim.run(0.1)
    reply = read_reply(close.reply)
    assert not reply.ok and "closer" in reply.reason
    assert dict(zip(reply.names, reply.targets))["d_c"] == pytest.approx(0.35)
    junk = sim.bus.submit_formation(b"\x93not a request")
    sim.run(0.1)
    reply = read_reply(junk.reply)
    assert not reply.ok and reply.seq == 0 and "bad formation request" in reply.reason
    assert sim.coordinator.rejected["formation_refused"] == 3
    sim.run(3.0)  # the change ran its course on the reference's clock
    status = sim.status()
    assert dict(zip(status.names, status.reference))["d_c"] == pytest.approx(0.35)
