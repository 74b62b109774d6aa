"""Tests of the fault layer around an agent link (protocol/faulty_link.py).

Virtual time only: every ``send``/``receive`` carries ``now_s``; nothing sleeps.
"""

import math

import pytest

from protocol.errors import ConfigError, LinkError
from protocol.faults import CLEAR_LINK, FaultSpec, LinkFaults
from protocol.faulty_link import FaultyAgentLink
from protocol.inproc import InProcBus
from protocol.link import CMD, FAULT, STATE, TRUTH, AgentLink


def make(seed=1, faults=CLEAR_LINK, robot_id="r1"):
    bus = InProcBus()
    inner = bus.agent_link(robot_id)
    return FaultyAgentLink(inner, seed=seed, faults=faults), bus.coordinator_link(), inner


def test_is_an_agent_link_with_the_inner_id():
    link, _coord, inner = make(robot_id="r5")
    assert isinstance(link, AgentLink)
    assert link.robot_id == "r5"
    assert link.faults == CLEAR_LINK


def test_clear_spec_passes_through_immediately():
    link, coord, _inner = make()
    link.send(STATE, b"s1", 0.0)
    link.send(TRUTH, b"t1", 0.0)
    assert coord.receive(0.0) == [("r1", STATE, b"s1"), ("r1", TRUTH, b"t1")]
    coord.send("r1", CMD, b"c1", 0.0)
    coord.send("r1", CMD, b"c2", 0.0)
    assert link.receive(0.0) == [(CMD, b"c1"), (CMD, b"c2")]
    assert link.receive(0.0) == []


def test_delay_from_robot_holds_states_until_due():
    # dyadic times and delays, so "due" is exact in binary floating point
    link, coord, _inner = make()
    link.apply_fault({"direction": "from_robot", "delay_s": 0.25}, 0.0)
    link.send(STATE, b"s0", 0.0)  # due at 0.25
    assert coord.receive(0.0) == []
    link.receive(0.125)  # a tick before the due time releases nothing
    assert coord.receive(0.125) == []
    link.send(STATE, b"s1", 0.1875)  # due at 0.4375
    assert coord.receive(0.1875) == []
    link.receive(0.25)  # released by receive() at the agent's tick, exactly when due
    assert coord.receive(0.25) == [("r1", STATE, b"s0")]
    link.send(STATE, b"s2", 0.5)  # due at 0.75; s1 is released by this send()
    assert coord.receive(0.5) == [("r1", STATE, b"s1")]
    link.receive(0.625)
    assert coord.receive(0.625) == []
    link.receive(0.75)
    assert coord.receive(0.75) == [("r1", STATE, b"s2")]


def test_delay_to_robot_holds_commands_until_due():
    link, coord, _inner = make()
    link.apply_fault({"direction": "to_robot", "delay_s": 0.05}, 0.0)
    coord.send("r1", CMD, b"c0", 0.0)
    assert link.receive(0.0) == []
    assert link.receive(0.03) == []
    coord.send("r1", CMD, b"c1", 0.03)
    assert link.receive(0.03) == []
    assert link.receive(0.05) == [(CMD, b"c0")]
    assert link.receive(0.07) == []
    assert link.receive(0.08) == [(CMD, b"c1")]
    # states are not delayed by a to_robot fault
    link.send(STATE, b"s", 0.08)
    assert coord.receive(0.08) == [("r1", STATE, b"s")]


def test_delay_both_directions():
    link, coord, _inner = make()
    link.apply_fault({"delay_s": 0.1}, 0.0)  # direction defaults to both
    link.send(STATE, b"s", 0.0)
    coord.send("r1", CMD, b"c", 0.0)
    assert link.receive(0.0) == []  # the frame enters the fault layer at this poll
    assert link.receive(0.05) == []
    assert coord.receive(0.05) == []
    assert link.receive(0.1) == [(CMD, b"c")]
    assert coord.receive(0.1) == [("r1", STATE, b"s")]


def test_loss_with_fixed_seed_drops_about_the_right_fraction():
    n, loss = 5000, 0.2
    link, coord, _inner = make(seed=7)
    link.apply_fault({"direction": "from_robot", "loss": loss}, 0.0)
    delivered = 0
    for i in range(n):
        t = i * 0.01
        link.send(STATE, b"%d" % i, t)
        delivered += len(coord.receive(t))
    lost = 1.0 - delivered / n
    sigma = math.sqrt(loss * (1 - loss) / n)  # ~0.0057
    assert abs(lost - loss) < 4 * sigma
    stats = link.stats()["from_robot"]
    assert stats["sent"] == n
    assert stats["dropped"] == n - delivered
    assert stats["delivered"] == delivered


def test_loss_is_reproducible_with_the_same_seed():
    def run(seed):
        link, coord, _inner = make(seed=seed)
        link.apply_fault({"direction": "to_robot", "loss": 0.5}, 0.0)
        got = []
        for i in range(200):
            coord.send("r1", CMD, b"%d" % i, i * 0.01)
            got.extend(p for _c, p in link.receive(i * 0.01))
        return got

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_partition_from_robot_blocks_states_but_commands_arrive():
    link, coord, _inner = make()
    link.apply_fault({"direction": "from_robot", "partition": True}, 0.0)
    for i in range(10):
        t = i * 0.01
        link.send(STATE, b"s", t)
        coord.send("r1", CMD, b"c%d" % i, t)
        assert link.receive(t) == [(CMD, b"c%d" % i)]
    assert coord.receive(0.1) == []
    stats = link.stats()
    assert stats["from_robot"]["dropped"] == 10
    assert stats["to_robot"]["delivered"] == 10


def test_fault_frames_bypass_a_to_robot_partition():
    link, coord, _inner = make()
    link.apply_fault({"direction": "to_robot", "partition": True}, 0.0)
    coord.send("r1", CMD, b"c0", 0.0)
    coord.send("r1", FAULT, b"clear-me", 0.0)
    assert link.receive(0.0) == [(FAULT, b"clear-me")]
    link.apply_fault({}, 0.01)  # what the runtime does with that frame
    assert link.faults == CLEAR_LINK
    coord.send("r1", CMD, b"c1", 0.02)
    assert link.receive(0.02) == [(CMD, b"c1")]


def test_fault_frames_bypass_delay_and_loss():
    link, coord, _inner = make()
    link.apply_fault({"direction": "to_robot", "delay_s": 1.0, "loss": 1.0}, 0.0)
    for i in range(20):
        coord.send("r1", FAULT, b"f%d" % i, 0.0)
    assert link.receive(0.0) == [(FAULT, b"f%d" % i) for i in range(20)]
    assert link.stats()["to_robot"]["sent"] == 0


def test_apply_fault_nested_form():
    link, coord, _inner = make()
    link.apply_fault({"to_robot": {"delay_s": 0.05}, "from_robot": {"partition": True}}, 0.0)
    assert link.faults.to_robot == FaultSpec(delay_s=0.05)
    assert link.faults.from_robot == FaultSpec(partition=True)
    link.send(STATE, b"s", 0.0)
    coord.send("r1", CMD, b"c", 0.0)
    assert link.receive(0.0) == []
    assert link.receive(0.05) == [(CMD, b"c")]
    assert coord.receive(0.05) == []


@pytest.mark.parametrize(
    "spec",
    [
        {"loss": 1.5},
        {"loss": -0.1},
        {"delay_s": -1.0},
        {"delay_s": "50ms"},
        {"delay_s": True},
        {"partition": "yes"},
        {"direction": "sideways", "delay_s": 0.1},
        {"bogus": 1},
        {"for_s": 0.0, "delay_s": 0.1},
        {"for_s": -1.0},
        {"to_robot": {"loss": 2.0}},
        {"to_robot": {}, "delay_s": 0.1},
        {"to_robot": 3},
        {"delay_s": float("nan")},
        [("delay_s", 0.1)],
    ],
)
def test_invalid_fault_map_raises_and_keeps_old_faults(spec):
    link, coord, _inner = make()
    link.apply_fault({"direction": "from_robot", "partition": True}, 0.0)
    before = link.faults
    with pytest.raises(ConfigError):
        link.apply_fault(spec, 0.01)
    assert link.faults == before
    link.send(STATE, b"s", 0.02)  # the partition is still in force
    assert coord.receive(0.02) == []


def test_for_s_expiry_clears_all_faults():
    link, coord, _inner = make()
    link.apply_fault({"direction": "from_robot", "partition": True, "for_s": 0.5}, 1.0)
    link.send(STATE, b"s1", 1.0)
    link.send(STATE, b"s2", 1.49)
    assert coord.receive(1.49) == []
    assert link.faults.from_robot.partition
    link.send(STATE, b"s3", 1.5)  # expiry at 1.0 + 0.5, measured on the agent's clock
    assert coord.receive(1.5) == [("r1", STATE, b"s3")]
    assert link.faults == CLEAR_LINK


def test_for_s_expiry_on_receive():
    link, coord, _inner = make()
    link.apply_fault({"direction": "to_robot", "partition": True, "for_s": 0.2}, 0.0)
    coord.send("r1", CMD, b"c0", 0.1)
    assert link.receive(0.1) == []
    coord.send("r1", CMD, b"c1", 0.25)
    assert link.receive(0.25) == [(CMD, b"c1")]
    assert link.faults == CLEAR_LINK


def test_newer_fault_replaces_older_and_restarts_timer():
    link, coord, _inner = make()
    link.apply_fault({"direction": "from_robot", "partition": True, "for_s": 0.1}, 0.0)
    link.apply_fault({"direction": "from_robot", "partition": True}, 0.05)  # no expiry
    link.send(STATE, b"s", 10.0)
    assert coord.receive(10.0) == []
    assert link.faults.for_s is None


def test_initial_faults_in_constructor():
    bus = InProcBus()
    faults = LinkFaults.on("from_robot", FaultSpec(partition=True))
    link = FaultyAgentLink(bus.agent_link("r1"), seed=1, faults=faults)
    coord = bus.coordinator_link()
    link.send(STATE, b"s", 0.0)
    assert coord.receive(0.0) == []
    assert link.faults == faults


def test_stats_counts_both_directions():
    link, coord, _inner = make()
    stats = link.stats()
    assert set(stats) == {"to_robot", "from_robot"}
    for d in stats.values():
        assert d == {"sent": 0, "delivered": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
    link.apply_fault({"direction": "to_robot", "delay_s": 0.1}, 0.0)
    for _ in range(3):
        link.send(STATE, b"s", 0.0)
        coord.send("r1", CMD, b"c", 0.0)
    link.receive(0.0)
    stats = link.stats()
    assert stats["from_robot"]["sent"] == 3 and stats["from_robot"]["delivered"] == 3
    assert stats["to_robot"]["sent"] == 3 and stats["to_robot"]["delivered"] == 0
    link.receive(0.1)
    assert link.stats()["to_robot"]["delivered"] == 3


def test_duplicate_fault():
    link, coord, _inner = make()
    link.apply_fault({"direction": "from_robot", "duplicate": 1.0}, 0.0)
    link.send(STATE, b"s", 0.0)
    assert coord.receive(0.0) == [("r1", STATE, b"s"), ("r1", STATE, b"s")]
    assert link.stats()["from_robot"]["duplicated"] == 1


def test_passes_through_info_presence_and_close():
    link, coord, inner = make()
    link.set_info(b"info")
    assert coord.query_info("r1") == b"info"
    assert link.coordinator_present() is True
    link.close()
    assert "r1" not in coord.present_robots()
    with pytest.raises(LinkError):
        link.send(STATE, b"s", 0.0)


def test_channels_still_checked_by_the_inner_link():
    link, _coord, _inner = make()
    with pytest.raises(ValueError):
        link.send(CMD, b"c", 0.0)
