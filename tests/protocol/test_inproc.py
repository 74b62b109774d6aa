"""Tests of the in-process bus (protocol/inproc.py) and the link channel constants."""

import pytest

from protocol import link
from protocol.errors import LinkError
from protocol.inproc import InProcBus
from protocol.link import CMD, FAULT, INFO, STATE, STATUS, TRUTH, AgentLink, CoordinatorLink


@pytest.fixture
def bus():
    return InProcBus()


def test_channel_constants():
    assert (STATE, CMD, INFO, FAULT, TRUTH, STATUS) == (
        "state",
        "cmd",
        "info",
        "fault",
        "truth",
        "status",
    )
    assert link.AGENT_OUT == (STATE, TRUTH)
    assert link.AGENT_IN == (CMD, FAULT)
    assert not set(link.AGENT_OUT) & set(link.AGENT_IN)


def test_links_implement_the_interfaces(bus):
    assert isinstance(bus.agent_link("r1"), AgentLink)
    assert isinstance(bus.coordinator_link(), CoordinatorLink)
    assert bus.agent_link("r2").robot_id == "r2"


def test_agent_to_coordinator_in_order(bus):
    a1, a2 = bus.agent_link("r1"), bus.agent_link("r2")
    coord = bus.coordinator_link()
    assert coord.receive(0.0) == []
    a1.send(STATE, b"s1", 0.0)
    a2.send(STATE, b"s2", 0.0)
    a1.send(TRUTH, b"t1", 0.0)
    assert coord.receive(0.0) == [("r1", STATE, b"s1"), ("r2", STATE, b"s2"), ("r1", TRUTH, b"t1")]
    assert coord.receive(0.0) == []  # drained


def test_coordinator_to_agent_only_to_the_addressed_robot(bus):
    a1, a2 = bus.agent_link("r1"), bus.agent_link("r2")
    coord = bus.coordinator_link()
    coord.send("r1", CMD, b"c1", 0.0)
    coord.send("r1", FAULT, b"f1", 0.0)
    coord.send("r2", CMD, b"c2", 0.0)
    coord.send("r1", CMD, b"c3", 0.0)
    assert a1.receive(0.0) == [(CMD, b"c1"), (FAULT, b"f1"), (CMD, b"c3")]
    assert a2.receive(0.0) == [(CMD, b"c2")]
    assert a1.receive(0.0) == [] and a2.receive(0.0) == []


def test_send_to_unknown_robot_is_dropped(bus):
    coord = bus.coordinator_link()
    coord.send("ghost", CMD, b"c", 0.0)  # like zenoh: nobody subscribed
    a = bus.agent_link("ghost")
    assert a.receive(0.0) == []  # not delivered late either


def test_presence(bus):
    coord = bus.coordinator_link()
    assert coord.present_robots() == frozenset()
    a1 = bus.agent_link("r1")
    bus.agent_link("r2")
    assert coord.present_robots() == frozenset({"r1", "r2"})
    assert a1.coordinator_present() is True
    a1.close()
    assert coord.present_robots() == frozenset({"r2"})


def test_info_query(bus):
    coord = bus.coordinator_link()
    a = bus.agent_link("r1")
    assert coord.query_info("r1") is None
    a.set_info(b"info1")
    assert coord.query_info("r1") == b"info1"
    a.set_info(b"info2")
    assert coord.query_info("r1", timeout_s=0.0) == b"info2"
    assert coord.query_info("r2") is None
    a.close()
    assert coord.query_info("r1") is None


def test_status_publishing_keeps_the_newest(bus):
    coord = bus.coordinator_link()
    coord.publish_status(b"st1", 0.0)
    coord.publish_status(b"st2", 0.1)
    assert list(bus.status) == [b"st2"]
    assert bus.status_frames == 2


def test_close(bus):
    a = bus.agent_link("r1")
    coord = bus.coordinator_link()
    coord.send("r1", CMD, b"pending", 0.0)
    a.close()
    a.close()  # idempotent
    with pytest.raises(LinkError):
        a.send(STATE, b"s", 0.0)
    coord.send("r1", CMD, b"after", 0.0)  # dropped: nobody there
    assert coord.receive(0.0) == []
    assert "r1" not in coord.present_robots()


def test_close_frees_the_id_for_a_new_link(bus):
    old = bus.agent_link("r1")
    old.close()
    new = bus.agent_link("r1")
    coord = bus.coordinator_link()
    coord.send("r1", CMD, b"c", 0.0)
    assert new.receive(0.0) == [(CMD, b"c")]
    new.send(STATE, b"s", 0.0)
    assert coord.receive(0.0) == [("r1", STATE, b"s")]


def test_closed_link_does_not_steal_frames_of_its_successor(bus):
    old = bus.agent_link("r1")
    old.close()
    new = bus.agent_link("r1")
    coord = bus.coordinator_link()
    coord.send("r1", CMD, b"for-new", 0.0)
    try:
        stolen = old.receive(0.0)
    except LinkError:  # raising on use after close would be fine too
        stolen = []
    assert stolen == []
    assert new.receive(0.0) == [(CMD, b"for-new")]


def test_closed_link_does_not_overwrite_info_of_its_successor(bus):
    old = bus.agent_link("r1")
    old.close()
    new = bus.agent_link("r1")
    new.set_info(b"new-info")
    try:
        old.set_info(b"old-info")
    except LinkError:
        pass
    assert bus.coordinator_link().query_info("r1") == b"new-info"


def test_duplicate_robot_id_rejected(bus):
    bus.agent_link("r1")
    with pytest.raises(LinkError) as info:
        bus.agent_link("r1")
    assert "r1" in str(info.value)


@pytest.mark.parametrize("channel", [CMD, FAULT, INFO, STATUS, "bogus"])
def test_agent_cannot_send_on_other_channels(bus, channel):
    a = bus.agent_link("r1")
    coord = bus.coordinator_link()
    with pytest.raises(ValueError):
        a.send(channel, b"x", 0.0)
    assert coord.receive(0.0) == []


@pytest.mark.parametrize("channel", [STATE, TRUTH, INFO, STATUS, "bogus"])
def test_coordinator_cannot_send_on_other_channels(bus, channel):
    a = bus.agent_link("r1")
    coord = bus.coordinator_link()
    with pytest.raises(ValueError):
        coord.send("r1", channel, b"x", 0.0)
    assert a.receive(0.0) == []


def test_payloads_pass_unchanged(bus):
    a = bus.agent_link("r1")
    coord = bus.coordinator_link()
    payload = bytes(range(256))
    coord.send("r1", CMD, payload, 0.0)
    ((channel, got),) = a.receive(0.0)
    assert got is payload
    a.send(STATE, payload, 0.0)
    assert coord.receive(0.0)[0][2] is payload


def test_two_buses_are_independent():
    b1, b2 = InProcBus(), InProcBus()
    a1 = b1.agent_link("r1")
    b2.agent_link("r1")  # same id on another bus is fine
    a1.send(STATE, b"s", 0.0)
    assert b2.coordinator_link().receive(0.0) == []
    assert b1.coordinator_link().receive(0.0) == [("r1", STATE, b"s")]
