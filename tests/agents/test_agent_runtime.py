"""Tests of the agent runtime (agents/runtime.py) on an in-process bus, virtual clock.

Ticks are at ``i * 0.01`` s (100 Hz); nothing sleeps.
"""

import json
import logging
import math

import msgpack
import pytest

from agents.backends.ideal import IdealBackend
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.runtime import AgentRuntime, run_realtime
from agents.watchdog import FAULT_FORGET_S, FAULT_REPLAY_SPAN, FaultReplayWindow
from protocol import codec
from protocol.faults import CLEAR_LINK, FaultSpec
from protocol.faulty_link import FaultyAgentLink
from protocol.inproc import InProcBus
from protocol.link import CMD, FAULT, STATE, TRUTH, AgentLink
from protocol.messages import Cmd, Fault, Info, State

DT = 0.01
LOGGER = "agents.runtime"


def tick_time(i):
    return round(i * DT, 9)


class Rig:
    """One agent runtime on an InProcBus plus the coordinator's end and a fake clock."""

    def __init__(self, faulty=False, link_wrapper=None, fault_layer=True, **overrides):
        self.config = AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), overrides)
        self.bus = InProcBus()
        self.coord = self.bus.coordinator_link()
        link = self.bus.agent_link(self.config.robot_id)
        if faulty:
            link = FaultyAgentLink(link, seed=1)
        if link_wrapper is not None:
            link = link_wrapper(link)
        self.link = link
        cfg = self.config
        self.hardware = IdealBackend(
            cfg.wheel_radius_m,
            cfg.wheel_separation_m,
            full_duty_speed_radps=cfg.full_duty_speed_radps,
            pose=cfg.initial_pose,
        )
        self.core = AgentCore(cfg, self.hardware)
        self.runtime = AgentRuntime(cfg, self.core, link, fault_layer=fault_layer)
        self.i = 0
        self.cmd_seq = 0
        self.states = []
        self.truths = []

    @property
    def now(self):
        return tick_time(self.i)

    def tick(self, n=1):
        for _ in range(n):
            self.runtime.step(self.now)
            for rid, channel, payload in self.coord.receive(self.now):
                assert rid == self.config.robot_id
                if channel == STATE:
                    self.states.append(codec.decode(payload, expected_kind="state"))
                elif channel == TRUTH:
                    self.truths.append(codec.decode(payload, expected_kind="state"))
            self.i += 1

    def cmd(self, v=0.1, w=0.0, seq=None, robot_id=None, ttl_s=0.25):
        if seq is None:
            self.cmd_seq += 1
            seq = self.cmd_seq
        frame = codec.encode(
            Cmd(id=robot_id or self.config.robot_id, seq=seq, t=self.now, twist=[v, w], ttl_s=ttl_s)
        )
        self.coord.send(self.config.robot_id, CMD, frame, self.now)
        return seq

    def raw(self, channel, payload):
        self.coord.send(self.config.robot_id, channel, payload, self.now)

    def fault(self, spec, robot_id=None, seq=1):
        frame = codec.encode(
            Fault(id=robot_id or self.config.robot_id, seq=seq, t=self.now, spec=spec)
        )
        self.raw(FAULT, frame)

    def info(self):
        return codec.decode(self.coord.query_info(self.config.robot_id), expected_kind="info")


def warnings_of(caplog):
    return [r for r in caplog.records if r.name == LOGGER and r.levelno == logging.WARNING]


# ------------------------------------------------------------------------ commands


def test_valid_command_is_applied_and_robot_moves():
    rig = Rig()
    rig.tick(5)
    assert rig.states[-1].cmd_seq == -1
    assert "watchdog" in rig.states[-1].flags
    x0 = rig.hardware.pose[0]
    for _ in range(50):  # 0.5 s at 0.1 m/s, refreshed every tick
        rig.cmd(v=0.1)
        rig.tick()
    assert rig.runtime.commands_applied == 50
    assert rig.runtime.rejected == {}
    assert rig.core.cmd_seq == rig.cmd_seq
    last = rig.states[-1]
    seqs = [st.cmd_seq for st in rig.states]
    assert seqs == sorted(seqs)  # cmd_seq in states follows the commands
    assert rig.cmd_seq - 3 <= last.cmd_seq <= rig.cmd_seq  # newest state <= 2.5 ticks old
    assert last.flags == []
    assert last.twist[0] == pytest.approx(0.1, rel=0.02)
    assert rig.hardware.pose[0] - x0 == pytest.approx(0.1 * 0.49, rel=0.05)
    assert rig.core.pose[0] == pytest.approx(rig.hardware.pose[0], abs=1e-3)  # odometry
    assert last.pose[0] == pytest.approx(rig.hardware.pose[0], abs=0.1 * 0.03)  # <= 3 ticks old
    assert abs(rig.hardware.pose[1]) < 1e-9


def test_state_cmd_seq_follows_commands():
    rig = Rig()
    seen = []
    for seq in (1, 2, 5, 9):
        rig.cmd(seq=seq)
        rig.tick(3)
        seen.append(rig.states[-1].cmd_seq)
    assert seen == [1, 2, 5, 9]


def test_turning_command():
    rig = Rig()
    for _ in range(100):
        rig.cmd(v=0.0, w=1.0)
        rig.tick()
    assert rig.states[-1].twist[1] == pytest.approx(1.0, rel=0.02)
    assert rig.hardware.pose[2] == pytest.approx(0.99, rel=0.05)


# ------------------------------------------------------------------------ rejection


def drive_then(rig, n=10):
    """Obey one command (seq 100, v 0.1) for a few ticks; returns its seq."""
    rig.cmd(seq=100, v=0.1, ttl_s=10.0)
    rig.tick(n)
    assert rig.states[-1].cmd_seq == 100
    return 100


@pytest.mark.parametrize(
    "reason,send",
    [
        ("decode", lambda rig: rig.raw(CMD, b"\xc1garbage")),
        ("decode", lambda rig: rig.raw(CMD, b"")),
        ("decode", lambda rig: rig.raw(CMD, b"\x81\xa1v\x01")),  # {"v": 1}: no kind
        ("wrong_id", lambda rig: rig.cmd(seq=1000, robot_id="r2", v=-0.5)),
        ("stale_seq", lambda rig: rig.cmd(seq=100, v=-0.5)),  # same seq again
        ("stale_seq", lambda rig: rig.cmd(seq=3, v=-0.5)),  # older seq
        # a message of the wrong kind on the cmd channel
        (
            "decode",
            lambda rig: rig.raw(
                CMD,
                codec.encode(
                    State(
                        id="r1",
                        seq=1000,
                        t=0.0,
                        pose=[0, 0, 0],
                        twist=[-0.5, 0],
                        wheel_speeds=[0, 0],
                        cmd_seq=-1,
                        flags=[],
                    )
                ),
            ),
        ),
        (
            "decode",
            lambda rig: rig.raw(CMD, codec.encode(Fault(id="r1", seq=1000, t=0.0, spec={}))),
        ),
    ],
)
def test_bad_command_frames_are_rejected_and_counted(reason, send):
    rig = Rig(cmd_timeout_s=10.0)
    drive_then(rig)
    twist_before = rig.core.watchdog.twist
    applied = rig.runtime.commands_applied
    for _ in range(25):
        send(rig)
        rig.tick()
    assert rig.runtime.rejected == {reason: 25}
    assert rig.runtime.commands_applied == applied
    assert rig.core.watchdog.twist == twist_before == (0.1, 0.0)
    assert rig.states[-1].cmd_seq == 100
    assert rig.states[-1].twist[0] == pytest.approx(0.1, rel=0.02)
    assert rig.states[-1].flags == []


def test_wrong_kind_on_fault_channel_is_rejected():
    rig = Rig(faulty=True)
    frame = codec.encode(Cmd(id="r1", seq=1, t=0.0, twist=[0.1, 0.0], ttl_s=0.25))
    rig.raw(FAULT, frame)
    rig.raw(FAULT, b"\x00\x01")
    rig.tick()
    assert rig.runtime.rejected == {"decode": 2}
    assert rig.runtime.commands_applied == 0
    assert rig.link.faults == CLEAR_LINK


def test_each_reason_logged_once_and_loop_keeps_running(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    rig = Rig(cmd_timeout_s=10.0)
    drive_then(rig)
    for _ in range(40):
        rig.raw(CMD, b"\xc1\xc1\xc1")
        rig.cmd(seq=7777, robot_id="someone_else", v=-1.0)
        rig.cmd(seq=50, v=-1.0)
        rig.tick()
    assert rig.runtime.rejected == {"decode": 40, "wrong_id": 40, "stale_seq": 40}
    warnings = warnings_of(caplog)
    assert len(warnings) == 3
    text = "\n".join(r.getMessage() for r in warnings)
    for reason in ("decode", "wrong_id", "stale_seq"):
        assert "(%s)" % reason in text
    # the loop still runs and still obeys the good command; a new good one is taken
    states_before = len(rig.states)
    rig.tick(10)
    assert len(rig.states) > states_before
    assert rig.states[-1].cmd_seq == 100
    rig.cmd(seq=101, v=0.05)
    rig.tick(20)
    assert rig.states[-1].cmd_seq == 101
    assert rig.states[-1].twist[0] == pytest.approx(0.05, rel=0.02)
    assert len(warnings_of(caplog)) == 3


def test_unexpected_channel_is_rejected():
    class Injecting(AgentLink):
        """Delivers one frame on a channel the agent never listens to."""

        def __init__(self, inner):
            self.inner = inner
            self.robot_id = inner.robot_id
            self.extra = [("status", b"x"), ("state", b"y")]

        def send(self, channel, payload, now_s):
            self.inner.send(channel, payload, now_s)

        def receive(self, now_s):
            out, self.extra = self.extra + self.inner.receive(now_s), []
            return out

        def set_info(self, payload):
            self.inner.set_info(payload)

    rig = Rig(link_wrapper=Injecting)
    rig.cmd(v=0.1)
    rig.tick(3)
    assert rig.runtime.rejected == {"channel": 2}
    assert rig.runtime.commands_applied == 1


# ------------------------------------------------------------------------ publishing


def test_state_published_every_state_period():
    rig = Rig(state_period_s=0.025)
    rig.tick(100)  # 1 s of ticks at 100 Hz
    assert len(rig.states) == 40
    assert [s.seq for s in rig.states] == list(range(1, 41))
    assert len(rig.truths) == 40  # ideal backend has a ground truth
    assert rig.states[0].t == 0.0


@pytest.mark.parametrize("period,expected", [(0.02, 50), (0.05, 20), (0.1, 10), (1.0, 1)])
def test_state_rate_other_periods(period, expected):
    rig = Rig(state_period_s=period)
    rig.tick(100)
    assert len(rig.states) == expected


def test_state_every_tick_when_period_equals_tick():
    # state_period_s == control_period_s (valid config) must publish on every tick.
    # The runtime accumulates next_state_s += period in floating point, so the deadline
    # drifts just above the tick time (0.01 * 6 summed = 0.060000000000000005 > 0.06)
    # and ticks are skipped: 98 states in the first 100 ticks.
    rig = Rig(state_period_s=0.01)
    rig.tick(100)
    assert len(rig.states) == 100
    gaps = [round(b.t - a.t, 9) for a, b in zip(rig.states, rig.states[1:])]
    assert max(gaps) == 0.01


def test_no_truth_when_disabled():
    rig = Rig(publish_truth=False)
    rig.tick(10)
    assert rig.truths == [] and len(rig.states) == 4


def test_state_messages_are_well_formed():
    rig = Rig(robot_id="bot_7", initial_pose=(1.0, 2.0, 0.5))
    rig.tick(3)
    s = rig.states[0]
    assert s.id == "bot_7"
    assert s.pose == pytest.approx([1.0, 2.0, 0.5])
    assert s.wheel_speeds == [0.0, 0.0]


# ------------------------------------------------------------------------ watchdog


def test_watchdog_flag_appears_when_commands_stop():
    rig = Rig(cmd_timeout_s=0.25)
    assert "watchdog" in rig.core.flags
    rig.tick(3)
    assert all("watchdog" in s.flags for s in rig.states)
    for _ in range(20):
        rig.cmd(v=0.1, ttl_s=1.0)
        rig.tick()
    assert "watchdog" not in rig.states[-1].flags
    last_cmd_s = rig.now - DT
    rig.tick(50)  # 0.5 s without commands
    flagged = [s for s in rig.states if s.t > last_cmd_s + 0.25 + 1e-9]
    fresh = [s for s in rig.states if last_cmd_s - 0.1 < s.t <= last_cmd_s + 0.25 - 1e-9]
    assert flagged and fresh
    assert all("watchdog" in s.flags for s in flagged)
    assert all("watchdog" not in s.flags for s in fresh)
    assert rig.states[-1].twist == [0.0, 0.0]  # ramped to a stop
    assert rig.states[-1].cmd_seq == rig.cmd_seq  # the last command is still reported


def test_short_ttl_trips_the_watchdog_early():
    rig = Rig(cmd_timeout_s=1.0)
    rig.cmd(v=0.1, ttl_s=0.05)
    rig.tick(4)
    assert "watchdog" not in rig.core.flags
    rig.tick(10)
    assert "watchdog" in rig.core.flags


# ------------------------------------------------------------------------ faults


def test_fault_frame_applies_on_a_faulty_link_and_shows_in_info():
    rig = Rig(faulty=True)
    assert rig.info().fault == {}
    assert isinstance(rig.info(), Info)
    spec = {"direction": "from_robot", "partition": True}
    rig.fault(spec)
    rig.tick()
    assert rig.runtime.rejected == {}
    assert rig.link.faults.from_robot == FaultSpec(partition=True)
    assert rig.runtime.fault_spec == spec
    assert rig.info().fault == spec
    n = len(rig.states)
    rig.tick(20)
    assert len(rig.states) == n  # partitioned: no state reaches the coordinator
    # commands still arrive and are obeyed
    rig.cmd(v=0.1)
    rig.tick(3)
    assert rig.core.cmd_seq == rig.cmd_seq
    # clearing
    rig.fault({}, seq=2)
    rig.tick(3)
    assert rig.link.faults == CLEAR_LINK
    assert rig.info().fault == {}
    assert len(rig.states) > n


def test_a_plain_link_gets_a_fault_layer_with_the_first_fault_frame():
    rig = Rig(faulty=False)
    rig.tick(3)
    assert rig.runtime.link is rig.link  # no fault yet: no layer, no cost
    rig.fault({"direction": "from_robot", "partition": True})
    rig.tick()
    assert isinstance(rig.runtime.link, FaultyAgentLink)
    assert rig.runtime.link.inner is rig.link
    assert rig.runtime.rejected == {}
    assert rig.info().fault == {"direction": "from_robot", "partition": True}
    n = len(rig.states)
    rig.tick(10)
    assert len(rig.states) == n
    rig.fault({}, seq=2)
    rig.tick()
    assert rig.info().fault == {}
    rig.tick(3)
    assert len(rig.states) > n


def test_a_faulty_link_is_not_wrapped_twice():
    rig = Rig(faulty=True)
    rig.fault({"loss": 0.5})
    rig.tick()
    assert rig.runtime.link is rig.link


def test_states_carry_the_fault_flag_while_a_fault_is_in_force():
    rig = Rig(faulty=True)
    rig.tick(5)
    assert all("fault" not in st.flags for st in rig.states)
    rig.fault({"direction": "to_robot", "delay_s": 0.05})
    rig.tick()
    n = len(rig.states)
    rig.tick(10)
    assert len(rig.states) > n
    assert all("fault" in st.flags for st in rig.states[n:])
    assert rig.runtime.fault_active
    rig.fault({}, seq=2)
    rig.tick()
    n = len(rig.states)
    rig.tick(10)
    assert len(rig.states) > n
    assert all("fault" not in st.flags for st in rig.states[n:])
    assert not rig.runtime.fault_active


def test_fault_flag_and_info_clear_when_a_timed_fault_expires():
    rig = Rig(faulty=True)
    rig.fault({"direction": "to_robot", "loss": 0.5, "for_s": 0.1})
    rig.tick(5)
    assert "fault" in rig.states[-1].flags
    assert rig.info().fault == {"direction": "to_robot", "loss": 0.5, "for_s": 0.1}
    rig.tick(15)  # 0.2 s after the fault arrived
    assert rig.link.faults == CLEAR_LINK
    assert "fault" not in rig.states[-1].flags
    assert rig.info().fault == {}


def test_a_spec_that_changes_nothing_is_reported_as_clear():
    rig = Rig(faulty=True)
    rig.fault({"direction": "both", "delay_s": 0.0, "burst_len": 3})
    rig.tick(5)
    assert rig.runtime.rejected == {}
    assert rig.info().fault == {}
    assert "fault" not in rig.states[-1].flags


def test_fault_frame_lifts_a_to_robot_partition():
    rig = Rig(faulty=True)
    rig.fault({"direction": "to_robot", "partition": True})
    rig.tick()
    rig.cmd(v=0.1)
    rig.tick(3)
    assert rig.runtime.commands_applied == 0
    rig.fault({}, seq=2)
    rig.tick()
    rig.cmd(v=0.1)
    rig.tick(2)
    assert rig.runtime.commands_applied == 1


def test_fault_frame_on_a_plain_link_is_rejected_without_a_fault_layer(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    rig = Rig(faulty=False, fault_layer=False)
    for seq in range(1, 6):
        rig.fault({"delay_s": 0.1}, seq=seq)
        rig.tick()
    assert rig.runtime.rejected == {"no_fault_layer": 5}
    assert rig.runtime.fault_spec == {}
    assert rig.info().fault == {}
    assert len(warnings_of(caplog)) == 1


def test_invalid_fault_is_rejected_and_old_fault_stays():
    rig = Rig(faulty=True)
    good = {"direction": "to_robot", "delay_s": 0.05}
    rig.fault(good)
    rig.tick()
    for seq, bad in enumerate(({"loss": 3.0}, {"bogus": 1}, {"direction": "up"}), 2):
        rig.fault(bad, seq=seq)
        rig.tick()
    assert rig.runtime.rejected == {"bad_fault": 3}
    assert rig.link.faults.to_robot == FaultSpec(delay_s=0.05)
    assert rig.info().fault == good


def test_fault_for_another_robot_is_rejected():
    rig = Rig(faulty=True)
    rig.fault({"partition": True}, robot_id="r2")
    rig.tick()
    assert rig.runtime.rejected == {"wrong_id": 1}
    assert rig.link.faults == CLEAR_LINK


def test_info_fault_field_clears_when_a_timed_fault_expires():
    rig = Rig(faulty=True)
    rig.fault({"direction": "from_robot", "partition": True, "for_s": 0.1})
    rig.tick()
    assert rig.info().fault["for_s"] == 0.1
    rig.tick(20)  # 0.2 s: the fault layer has expired the fault
    assert rig.link.faults == CLEAR_LINK
    # Info.fault is documented as "the fault spec currently active on the link"
    assert rig.info().fault == {}


def test_info_frame_describes_the_robot():
    rig = Rig(wheel_radius_m=0.03, wheel_separation_m=0.2, max_wheel_speed_radps=12.0)
    info = rig.info()
    assert info.id == "r1"
    assert info.backend == "ideal"
    assert info.wheel_radius_m == 0.03
    assert info.wheel_separation_m == 0.2
    assert info.max_wheel_speed_radps == 12.0


def test_stop_stops_the_motors():
    rig = Rig()
    for _ in range(10):
        rig.cmd(v=0.1)
        rig.tick()
    assert rig.hardware.left_radps != 0.0
    rig.runtime.stop()
    rig.runtime.stop()
    assert rig.hardware.left_radps == 0.0 and rig.hardware.right_radps == 0.0


# ------------------------------------------------------- value limits and robustness


def raw_cmd(**fields):
    """A cmd frame for r1 packed without validation, ``fields`` overriding the defaults."""
    frame = {
        "v": 1,
        "kind": "cmd",
        "id": "r1",
        "seq": 1000,
        "t": 0.0,
        "twist": [-0.5, 0.0],
        "ttl_s": 0.25,
    }
    frame.update(fields)
    return msgpack.packb(frame, use_bin_type=True)


@pytest.mark.parametrize(
    "fields",
    [
        {"twist": [150.0, 0.0]},
        {"twist": [0.0, -2000.0]},
        {"twist": [float("nan"), 0.0]},
        {"twist": [0.0, float("inf")]},
        {"ttl_s": 0.0},
        {"ttl_s": -1.0},
        {"ttl_s": 60.0},
        {"ttl_s": float("inf")},
        {"seq": 2**53},
        {"seq": 2**64 - 1},
        {"seq": -5},
        {"t": float("nan")},
    ],
)
def test_out_of_range_commands_are_rejected_and_change_nothing(fields):
    rig = Rig(cmd_timeout_s=10.0)
    drive_then(rig)
    for _ in range(5):
        rig.raw(CMD, raw_cmd(**fields))
        rig.tick()
    assert rig.runtime.rejected == {"out_of_range": 5}
    assert rig.core.watchdog.twist == (0.1, 0.0)
    assert rig.core.watchdog.last_seq == 100
    # a huge seq was not taken: the next ordinary command still is
    rig.cmd(seq=101, v=0.05)
    rig.tick(2)
    assert rig.states[-1].cmd_seq == 101


def test_out_of_range_fault_frames_are_counted():
    rig = Rig(faulty=True)
    frame = {"v": 1, "kind": "fault", "id": "r1", "seq": 2**60, "t": 0.0, "spec": {}}
    rig.raw(FAULT, msgpack.packb(frame, use_bin_type=True))
    rig.tick()
    assert rig.runtime.rejected == {"out_of_range": 1}
    assert rig.link.faults == CLEAR_LINK


def test_a_bad_fault_spec_does_not_wrap_a_plain_link():
    rig = Rig(faulty=False)
    link = rig.runtime.link
    rig.fault({"bogus": 1})
    rig.fault({"loss": 7.0}, seq=2)
    rig.tick()
    assert rig.runtime.rejected == {"bad_fault": 2}
    assert rig.runtime.link is link  # no fault layer for a frame that was refused
    assert rig.runtime.fault_spec == {}


def test_an_unexpected_error_in_one_frame_is_counted_and_the_loop_goes_on(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    rig = Rig(cmd_timeout_s=10.0)
    drive_then(rig)

    def broken_offer(*_args):
        raise RuntimeError("boom")

    original = rig.core.offer_command
    rig.core.offer_command = broken_offer
    rig.cmd(seq=200, v=-0.1)
    rig.cmd(seq=201, v=-0.1)
    rig.tick()
    assert rig.runtime.rejected == {"error": 2}
    warnings = warnings_of(caplog)
    assert len(warnings) == 1 and warnings[0].exc_info is not None
    rig.core.offer_command = original
    rig.cmd(seq=202, v=0.05)
    rig.tick(2)
    assert rig.states[-1].cmd_seq == 202


def test_headings_are_wrapped_before_publishing():
    rig = Rig(initial_pose=(0.0, 0.0, 7.0))  # an unwrapped start heading
    rig.tick(3)
    assert rig.runtime.rejected == {}
    for msg in rig.states + rig.truths:
        assert -math.pi <= msg.pose[2] <= math.pi
        assert msg.pose[2] == pytest.approx(7.0 - 2 * math.pi)


def test_a_state_beyond_the_codec_limits_is_skipped_and_counted(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    rig = Rig()
    rig.tick(3)
    published = len(rig.states)
    rig.core.odometry.x_m = 5e6  # beyond MAX_POSITION_M: a sensor gone mad
    rig.tick(10)
    assert rig.runtime.rejected.get("encode_failed", 0) >= 1
    assert len(rig.states) == published  # nothing invalid went out
    rig.core.odometry.x_m = 0.0
    rig.tick(5)
    assert len(rig.states) > published
    assert len(warnings_of(caplog)) == 1


def test_counters_are_logged_at_exit(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    rig = Rig()
    rig.raw(CMD, b"\xc1")
    rig.cmd(seq=5, robot_id="r9")
    clock = iter(tick_time(i) for i in range(1000))
    stops = iter([False, False, True])
    run_realtime(
        rig.runtime, DT, lambda: next(stops), clock=lambda: next(clock), sleep=lambda _s: None
    )
    lines = [r.getMessage() for r in caplog.records if "agent counters: " in r.getMessage()]
    assert len(lines) == 1
    counters = json.loads(lines[0].split("agent counters: ", 1)[1])
    assert counters["rejected"] == {"decode": 1, "wrong_id": 1}
    assert counters["robot"] == "r1" and counters["commands_applied"] == 0
    assert counters == rig.runtime.counters()


# -------------------------------------------------------------- loop latency (state_seq)


def cmd_for_state(rig, state_seq, seq, v=0.1):
    frame = codec.encode(
        Cmd(id=rig.config.robot_id, seq=seq, t=rig.now, twist=[v, 0.0], ttl_s=0.25),
        {"state_seq": state_seq},
    )
    rig.coord.send(rig.config.robot_id, CMD, frame, rig.now)


def test_loop_latency_is_recorded_from_the_state_a_command_names():
    rig = Rig()
    rig.tick()  # t = 0: state seq 1 published
    assert rig.states[-1].seq == 1
    cmd_for_state(rig, 1, seq=1)
    rig.tick()  # t = 0.01: taken, 10 ms after the state went out
    loop = rig.runtime.loop_latency
    assert loop.count == 1 and loop.samples() == [pytest.approx(0.01)]
    assert rig.runtime.pid_latency.samples() == [pytest.approx(0.01)]
    # taken between ticks (a woken driver): accepted at once, in force at the next tick
    assert rig.states[-1].seq == 1  # (the next state is due at 25 ms)
    cmd_for_state(rig, 1, seq=2)
    rig.runtime.ingest(0.013)
    assert loop.samples()[-1] == pytest.approx(0.013)
    rig.tick()  # t = 0.02
    assert rig.runtime.pid_latency.samples()[-1] == pytest.approx(0.02)
    assert rig.core.watchdog.last_seq == 2


def test_commands_without_a_known_state_record_nothing():
    rig = Rig()
    rig.tick()
    rig.cmd()  # an old coordinator: no state_seq
    cmd_for_state(rig, -1, seq=10)  # none
    cmd_for_state(rig, 999, seq=11)  # a state this agent never published
    rig.tick()
    assert rig.runtime.commands_applied == 3
    assert rig.runtime.loop_latency.count == 0
    summary = rig.runtime.latency_summary()
    assert summary["loop"]["count"] == 0 and summary["loop"]["p99_ms"] is None


def test_latency_record_is_bounded_and_summarised():
    from agents.runtime import LatencyStats, bucket_upper_ms

    stats = LatencyStats(size=8)
    for i in range(100):
        stats.add(0.001 * (i % 10))  # 0..9 ms
    assert stats.count == 100 and len(stats.samples()) == 8
    summary = stats.summary()
    assert summary["max_ms"] == pytest.approx(9.0)
    assert summary["mean_ms"] == pytest.approx(4.5)
    assert sum(summary["hist"].values()) == 100
    assert summary["hist"]["0.05"] == 10 and summary["hist"]["7"] == 10  # 0 ms; 6 ms
    assert bucket_upper_ms(0) == 0.05 and math.isinf(bucket_upper_ms(len(stats.hist) - 1))
    json.dumps(summary)


def test_following_commands_moves_the_state_phase():
    rig = Rig()
    rig.runtime.follow_commands = True
    rig.tick()  # t = 0: state 1; next due at 0.025
    assert rig.runtime.next_state_due_s() == pytest.approx(0.025)
    cmd_for_state(rig, 1, seq=1)
    rig.runtime.ingest(0.003)  # 3 ms loop: one period later, minus the lead (<= 2.5 ms)
    assert rig.runtime.next_state_due_s() == pytest.approx(0.003 + 0.025 - 0.0025)
    cmd_for_state(rig, 1, seq=2)
    rig.runtime.ingest(0.030)  # a period or more: a slow loop, the schedule stays
    assert rig.runtime.next_state_due_s() == pytest.approx(0.0255)
    rig.tick(3)  # t = 0.01 .. 0.03: state 2 published at 0.03 (due 0.0255)
    assert rig.states[-1].seq == 2
    cmd_for_state(rig, 1, seq=3)  # computed from an older state: no phase information
    rig.runtime.ingest(0.031)
    assert rig.runtime.next_state_due_s() == pytest.approx(0.0505)


def _exit_lines(caplog, level, answered=0):
    """The agent's log records at ``level`` and above of a short run_realtime after
    ``answered`` commands answered a state 3 ms after it went out (in force at the PID
    8 ms after it)."""
    caplog.set_level(level, logger=LOGGER)
    caplog.clear()
    rig = Rig()
    for _ in range(answered):
        rig.runtime.loop_latency.add(0.003)
        rig.runtime.pid_latency.add(0.008)
    clock = iter(tick_time(i) for i in range(1000))
    stops = iter([False, False, True])
    run_realtime(
        rig.runtime, DT, lambda: next(stops), clock=lambda: next(clock), sleep=lambda _s: None
    )
    return [r for r in caplog.records if r.levelno >= level]


def test_latency_is_one_readable_line_at_exit_and_the_record_at_debug(caplog):
    infos = [r.getMessage() for r in _exit_lines(caplog, logging.INFO, answered=5)]
    lines = [m for m in infos if "agent loop latency" in m]
    assert len(lines) == 1, infos
    assert lines[0] == (
        "[r1] agent loop latency: 5 commands, p50 3.00 ms, p90 3.00 ms, p99 3.00 ms, "
        "max 3.00 ms (to the wheel PID: p50 8.00 ms, p99 8.00 ms)"
    )
    debug = [r.getMessage() for r in _exit_lines(caplog, logging.DEBUG, answered=5)]
    records = [m for m in debug if "agent loop latency record: " in m]
    assert len(records) == 1
    record = json.loads(records[0].split("agent loop latency record: ", 1)[1])
    assert record["robot"] == "r1" and record["loop"]["count"] == 5
    assert record["loop"]["hist"] == {"3.05": 5}  # the histogram is in the record


def test_latency_before_any_command_says_so(caplog):
    infos = [r.getMessage() for r in _exit_lines(caplog, logging.INFO)]
    assert "[r1] agent loop latency: no command answered a known state" in infos


def test_a_woken_driver_takes_commands_as_they_arrive():
    """run_realtime on a link with wait_frames: a command is accepted when it arrives,
    not at the next tick (fake clock: wait_frames jumps it to the arrival)."""
    rig = Rig()
    now = [0.0]
    arrivals = []

    def wait_frames(timeout_s):
        if arrivals and arrivals[0] <= now[0] + timeout_s:
            now[0] = arrivals.pop(0)
            cmd_for_state(rig, rig.runtime._state_seq, seq=len(rig.runtime._published))
            return True
        now[0] += timeout_s
        return False

    rig.link.wait_frames = wait_frames
    arrivals[:] = [0.0015, 0.0265]
    stop_at = [0.06]
    run_realtime(
        rig.runtime, DT, lambda: now[0] >= stop_at[0], clock=lambda: now[0], sleep=lambda s: None
    )
    samples = rig.runtime.loop_latency.samples()
    assert samples[0] == pytest.approx(0.0015)
    assert len(samples) == 2 and samples[1] < 0.01  # the state phase followed the command
    assert rig.runtime.follow_commands


# ------------------------------------------------------------ fault frames' replay window


def test_a_replayed_fault_frame_is_refused_and_changes_nothing():
    rig = Rig(faulty=True)
    us = 1_766_200_000_000_000  # the tools' seq: their wall clock in microseconds
    rig.fault({"direction": "from_robot", "partition": True}, seq=us)
    rig.tick()
    rig.fault({}, seq=us + 3_000_000)  # cleared 3 s later
    rig.tick()
    assert rig.link.faults == CLEAR_LINK
    rig.fault({"direction": "from_robot", "partition": True}, seq=us)  # the replay
    rig.tick()
    assert rig.link.faults == CLEAR_LINK and rig.runtime.fault_spec == {}
    assert rig.runtime.rejected == {"fault_replayed": 1}
    # a frame from a second tool, sent a moment before the clear, is still taken
    rig.fault({"loss": 0.5}, seq=us + 2_999_000)
    rig.tick()
    assert rig.runtime.fault_spec == {"loss": 0.5}
    # one from more than the replay span (10 s) before the newest accepted is not
    rig.fault({}, seq=us + 3_000_000 - FAULT_REPLAY_SPAN)
    rig.tick()
    assert rig.runtime.rejected["fault_stale_seq"] == 1
    assert rig.runtime.fault_spec == {"loss": 0.5}


def test_a_forged_fault_frame_far_ahead_cannot_lock_the_tools_out():
    rig = Rig(faulty=True)
    us = 1_766_200_000_000_000
    rig.fault({"loss": 0.5}, seq=us)
    rig.tick()
    rig.fault({"direction": "to_robot", "partition": True}, seq=2**53 - 2)  # forged
    rig.tick()
    assert rig.runtime.rejected == {"fault_seq_jump": 1}
    assert rig.runtime.fault_spec == {"loss": 0.5}
    rig.fault({}, seq=us + 1_000_000)  # the real tool, a second later: obeyed
    rig.tick()
    assert rig.runtime.fault_spec == {} and rig.link.faults == CLEAR_LINK


def test_a_forged_first_fault_frame_locks_the_tools_out_for_at_most_the_forget_time():
    rig = Rig(faulty=True)
    rig.fault({"loss": 0.5}, seq=2**53 - 2)  # forged, before any real one: taken
    rig.tick()
    us = 1_766_200_000_000_000
    rig.fault({}, seq=us)  # the real tool: far below, refused for now
    rig.tick()
    assert rig.runtime.rejected == {"fault_stale_seq": 1}
    rig.tick(int(FAULT_FORGET_S / DT) + 2)  # quiet for FAULT_FORGET_S
    rig.fault({}, seq=us + int(FAULT_FORGET_S * 1e6))
    rig.tick()
    assert rig.runtime.fault_spec == {} and rig.link.faults == CLEAR_LINK


def test_replay_window_rules():
    w = FaultReplayWindow(span=100, kept=3, max_jump=1000, forget_after_s=5.0)
    assert w.offer(500, 0.0) and w.newest == 500
    assert not w.offer(500, 0.1) and w.refusal == "replayed"
    assert w.offer(450, 0.2)  # not seen, within the span below the newest
    assert not w.offer(400, 0.3) and w.refusal == "stale_seq"  # span or more below
    assert not w.offer(1501, 0.4) and w.refusal == "seq_jump"
    assert w.offer(1500, 0.5) and w.newest == 1500
    assert w.offer(1499, 0.6) and w.offer(1498, 0.7)  # keeps the last 3 accepted
    assert w.refused == {"replayed": 1, "stale_seq": 1, "seq_jump": 1}
    assert w.offer(10, 5.8)  # quiet for more than forget_after_s: anything goes
    assert w.newest == 10
    with pytest.raises(ValueError):
        FaultReplayWindow(span=0)


def test_a_live_agent_numbers_its_states_from_its_start_time():
    """agents.main.run (every live agent: sim backend, EV3) seeds the state seq from the
    wall clock, so a restarted agent's states are newer than its previous incarnation's;
    a runtime built without a seed (the lockstep simulation) numbers from 1."""
    from agents.main import run
    from protocol.messages import wall_clock_seq

    cfg = AGENT_SCHEMA.defaults()
    bus = InProcBus()
    coord = bus.coordinator_link()
    calls = []

    def stop():
        calls.append(1)
        return len(calls) > 5

    before = wall_clock_seq()
    hardware = IdealBackend(cfg.wheel_radius_m, cfg.wheel_separation_m)
    run(cfg, hardware, bus.agent_link(cfg.robot_id), stop)
    seqs = [
        codec.decode(payload, expected_kind="state").seq
        for _rid, channel, payload in coord.receive(0.0)
        if channel == STATE
    ]
    assert seqs and seqs[0] > before and seqs[0] <= wall_clock_seq()
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    rig = Rig()
    rig.tick(3)
    assert rig.states[0].seq == 1
