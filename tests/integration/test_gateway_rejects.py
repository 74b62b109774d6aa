"""The gateway drops and counts what does not authenticate or does not belong."""

import socket
import time

import pytest

from clusterspace.gateway import Gateway, load_keys
from clusterspace.linkkeys import new_keys
from protocol import codec
from protocol.errors import ConfigError
from protocol.messages import Fault, State
from protocol.udp_frames import ROBOT, FrameAuth, load_key
from protocol.zenoh_link import ZenohCoordinatorLink, make_config, open_session

pytestmark = pytest.mark.integration


def state(rid, seq):
    return codec.encode(
        State(
            id=rid,
            seq=seq,
            t=0.0,
            pose=[0.0, 0.0, 0.0],
            twist=[0.0, 0.0],
            wheel_speeds=[0.0, 0.0],
            cmd_seq=-1,
            flags=[],
        )
    )


def pump(gateway, seconds, now):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        gateway.step(now)
        time.sleep(0.01)


def test_unknown_forged_replayed_and_bad_fault_frames_are_counted(router, tmp_path):
    keys_dir = str(tmp_path / "keys")
    new_keys(["r1"], keys_dir)
    session = open_session(make_config("client", connect=[router]))
    gateway = Gateway(load_keys(keys_dir), ("127.0.0.1", 0), "itgr", session)
    coordinator = ZenohCoordinatorLink(cluster="itgr", router=router)
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        auth = FrameAuth(load_key(keys_dir + "/r1.key"), ROBOT, "r1")
        good = auth.seal("state", state("r1", 1))
        stranger = FrameAuth(bytes(32), ROBOT, "r9").seal("state", state("r9", 1))
        forged = FrameAuth(bytes(32), ROBOT, "r1").seal("state", state("r1", 2))
        for datagram in (good, good, stranger, forged, b"junk"):
            robot.sendto(datagram, gateway.address)
        pump(gateway, 0.3, 1.0)
        assert gateway.forwarded["to_zenoh"] == 1
        assert gateway.rejected == {"replay": 1, "unknown_robot": 2, "mac": 1}
        # the robot is present on zenoh now; a fault frame naming another robot is refused
        deadline = time.monotonic() + 5
        while "r1" not in coordinator.present_robots() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "r1" in coordinator.present_robots()
        bad = codec.encode(Fault(id="r2", seq=1, t=0.0, spec={"loss": 0.5}))
        coordinator.send("r1", "fault", bad, 1.0)
        ok = codec.encode(Fault(id="r1", seq=2, t=0.0, spec={"loss": 0.5}))
        coordinator.send("r1", "fault", ok, 1.0)
        pump(gateway, 0.5, 1.1)
        assert gateway.rejected.get("bad_fault") == 1
        assert gateway.robots["r1"].link.faults.to_robot.loss == 0.5
        # silence withdraws the robot's presence
        gateway.step(5.0)
        deadline = time.monotonic() + 5
        while "r1" in coordinator.present_robots() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "r1" not in coordinator.present_robots()
    finally:
        robot.close()
        coordinator.close()
        gateway.close()
        session.close()


def test_a_keys_folder_without_keys_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no <robot>.key"):
        load_keys(str(tmp_path))
    with pytest.raises(ConfigError, match="cannot read"):
        load_keys(str(tmp_path / "missing"))


def test_a_key_holders_garbage_and_bad_commands_stop_at_the_gateway(router, tmp_path):
    """Authenticated frames whose payload does not decode, is out of range or names
    another robot are not re-published; commands from zenoh that the brick would only
    reject are not sealed for it."""
    from protocol.messages import Cmd

    keys_dir = str(tmp_path / "keys")
    new_keys(["r1"], keys_dir)
    session = open_session(make_config("client", connect=[router]))
    gateway = Gateway(load_keys(keys_dir), ("127.0.0.1", 0), "itgk", session)
    coordinator = ZenohCoordinatorLink(cluster="itgk", router=router)
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(0.05)
    try:
        auth = FrameAuth(load_key(keys_dir + "/r1.key"), ROBOT, "r1")
        garbage = [
            b"\xc1\x00garbage",
            state("r2", 5),  # undecodable; another robot's
            codec.encode(
                State(
                    id="r1",
                    seq=6,
                    t=0.0,
                    pose=[0.0, 0.0, 0.0],
                    twist=[0.0, 0.0],
                    wheel_speeds=[0.0, 0.0],
                    cmd_seq=-1,
                    flags=[],
                )
            )[:-2],
        ]  # truncated
        robot.sendto(auth.seal("state", state("r1", 1)), gateway.address)
        for payload in garbage:
            robot.sendto(auth.seal("truth", payload), gateway.address)
        pump(gateway, 0.3, 1.0)
        assert gateway.forwarded["to_zenoh"] == 1
        assert gateway.rejected == {"bad_state": 3}
        deadline = time.monotonic() + 5
        while "r1" not in coordinator.present_robots() and time.monotonic() < deadline:
            time.sleep(0.05)
        good = codec.encode(Cmd(id="r1", seq=10, t=0.0, twist=[0.1, 0.0], ttl_s=0.25))
        wrong = codec.encode(Cmd(id="r2", seq=11, t=0.0, twist=[0.1, 0.0], ttl_s=0.25))
        for payload in (wrong, b"\x92junk", good):
            coordinator.send("r1", "cmd", payload, 1.0)
        pump(gateway, 0.5, 1.1)
        assert gateway.rejected.get("bad_cmd") == 2
        assert gateway.forwarded["to_robot"] == 1  # only the good one reached the brick
        received = []
        try:
            while True:
                received.append(robot.recv(65535))
        except TimeoutError:
            pass
        assert len(received) == 1
    finally:
        robot.close()
        coordinator.close()
        gateway.close()
        session.close()
