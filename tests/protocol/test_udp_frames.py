"""Authenticated UDP frames: seal/open round trip, forgery, wrong key, replay, reflection."""

import os

import pytest

from protocol.udp_frames import GATEWAY, KEY_BYTES, ROBOT, WINDOW, FrameAuth, FrameError

KEY = bytes(range(KEY_BYTES))
OTHER_KEY = bytes(reversed(range(KEY_BYTES)))


def pair(key=KEY, robot_id="r1"):
    return (
        FrameAuth(key, ROBOT, robot_id, first_seq=1000),
        FrameAuth(key, GATEWAY, robot_id, first_seq=5000),
    )


def reason(auth, datagram):
    with pytest.raises(FrameError) as exc:
        auth.open(datagram)
    return exc.value.reason


def test_round_trip_both_ways():
    robot, gateway = pair()
    assert gateway.open(robot.seal("state", b"\x81\xa1v\x01")) == ("state", 1001, b"\x81\xa1v\x01")
    assert robot.open(gateway.seal("cmd", b"xyz")) == ("cmd", 5001, b"xyz")
    assert gateway.open(robot.seal("info", b"")) == ("info", 1002, b"")


def test_layout_is_as_documented():
    robot, _ = pair()
    d = robot.seal("state", b"PAY")
    # magic, version, role, channel code, seq (big-endian), id length, id, payload, tag
    assert d[:5] == b"CS\x01R\x01"
    assert int.from_bytes(d[5:13], "big") == 1001
    assert d[13] == 2 and d[14:16] == b"r1" and d[16:19] == b"PAY"
    assert len(d) == 19 + 32


def test_forged_corrupted_and_foreign_frames_are_rejected():
    robot, gateway = pair()
    d = bytearray(robot.seal("state", b"payload"))
    d[17] ^= 0x01  # one bit of the payload
    assert reason(gateway, bytes(d)) == "mac"
    foreign, _ = pair(OTHER_KEY)
    assert reason(gateway, foreign.seal("state", b"payload")) == "mac"
    assert reason(gateway, os.urandom(80)) in ("magic", "mac", "version", "short")
    assert reason(gateway, b"CS") == "short"
    assert reason(gateway, b"XX" + robot.seal("state", b"p")[2:]) == "magic"


def test_replays_and_reflections_are_rejected():
    robot, gateway = pair()
    d1, d2, d3 = (robot.seal("state", b"%d" % i) for i in range(3))
    assert gateway.open(d2)[1] == 1002
    assert gateway.open(d1)[1] == 1001  # reordered within the window: accepted once
    assert reason(gateway, d1) == "replay"
    assert reason(gateway, d2) == "replay"
    assert gateway.open(d3)[1] == 1003
    # a gateway frame sent back to the gateway (reflection)
    _, other_gateway = pair()
    assert reason(gateway, other_gateway.seal("cmd", b"x")) == "role"


def test_frames_older_than_the_window_are_rejected():
    robot, gateway = pair()
    old = robot.seal("state", b"old")
    for _ in range(WINDOW):
        gateway.open(robot.seal("state", b"new"))
    assert reason(gateway, old) == "replay"


def test_a_restarted_agent_outranks_its_predecessor():
    gateway = FrameAuth(KEY, GATEWAY, "r1", first_seq=0)
    first = FrameAuth(KEY, ROBOT, "r1")  # seq from the wall clock
    gateway.open(first.seal("state", b"a"))
    restarted = FrameAuth(KEY, ROBOT, "r1")
    assert gateway.open(restarted.seal("state", b"b"))[0] == "state"


def test_the_robot_id_and_channel_are_checked():
    robot, _ = pair(robot_id="r1")
    gateway_r2 = FrameAuth(KEY, GATEWAY, "r2")  # same key by mistake, other robot
    assert reason(gateway_r2, robot.seal("state", b"x")) == "robot"
    with pytest.raises(ValueError):
        robot.seal("status", b"x")
    with pytest.raises(ValueError):
        FrameAuth(b"short", ROBOT, "r1")
