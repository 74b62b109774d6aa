"""The brick agent's UDP link on real loopback sockets, against a sealed peer."""

import socket
import time

import pytest

from protocol.errors import LinkError
from protocol.udp_frames import GATEWAY, KEY_BYTES, FrameAuth
from protocol.udp_link import UdpAgentLink, parse_udp_endpoint

KEY = bytes(range(KEY_BYTES))


class Peer:
    """A socket that speaks the gateway's side of the framing (the other end of the seam)."""

    def __init__(self, key=KEY):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.auth = FrameAuth(key, GATEWAY, "r1")
        self.address = self.sock.getsockname()

    def recv(self):
        datagram, source = self.sock.recvfrom(65535)
        return self.auth.open(datagram), source

    def send(self, to, channel, payload):
        datagram = self.auth.seal(channel, payload)
        self.sock.sendto(datagram, to)
        return datagram

    def close(self):
        self.sock.close()


@pytest.fixture
def peer():
    p = Peer()
    yield p
    p.close()


def drain(link, now_s, want=1, timeout_s=2.0):
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < deadline:
        out += link.receive(now_s)
        time.sleep(0.005)
    return out


def test_state_out_and_command_in(peer):
    link = UdpAgentLink("r1", peer.address, KEY, bind=("127.0.0.1", 0))
    try:
        link.send("state", b"STATE", 0.0)
        (channel, _seq, payload), source = peer.recv()
        assert (channel, payload) == ("state", b"STATE")
        assert source == link.local_address
        peer.send(source, "cmd", b"CMD")
        assert drain(link, 0.1) == [("cmd", b"CMD")]
        assert link.coordinator_present() is True
        link.receive(5.0)
        assert link.coordinator_present() is False  # nothing heard for 4.9 s
    finally:
        link.close()


def test_forged_foreign_and_replayed_frames_are_counted_not_delivered(peer):
    link = UdpAgentLink("r1", peer.address, KEY, bind=("127.0.0.1", 0))
    try:
        link.send("state", b"hello", 0.0)
        _, source = peer.recv()
        good = peer.send(source, "cmd", b"one")
        peer.sock.sendto(good, source)  # replay
        peer.sock.sendto(b"\x00" * 60, source)  # garbage
        forger = FrameAuth(bytes(KEY_BYTES), GATEWAY, "r1")  # another key, same address
        peer.sock.sendto(forger.seal("cmd", b"forged"), source)
        time.sleep(0.1)
        assert link.receive(0.2) == [("cmd", b"one")]
        assert link.rejected == {"replay": 1, "magic": 1, "mac": 1}
    finally:
        link.close()


def test_info_is_sent_and_repeated(peer):
    link = UdpAgentLink("r1", peer.address, KEY, bind=("127.0.0.1", 0), info_period_s=1.0)
    try:
        link.set_info(b"INFO")
        link.receive(0.0)
        assert peer.recv()[0][::2] == ("info", b"INFO")
        link.receive(0.5)  # not yet due
        link.receive(1.0)
        assert peer.recv()[0][::2] == ("info", b"INFO")
    finally:
        link.close()


def test_a_missing_gateway_is_counted_and_the_loop_goes_on():
    spare = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spare.bind(("127.0.0.1", 0))
    address = spare.getsockname()
    spare.close()  # nobody listens there now
    link = UdpAgentLink("r1", address, KEY, bind=("127.0.0.1", 0))
    try:
        for k in range(5):
            try:
                link.send("state", b"s", 0.01 * k)
            except LinkError:
                pass  # ECONNREFUSED from the previous datagram's ICMP
            link.receive(0.01 * k)
        assert sum(link.rejected.values()) >= 1
        with pytest.raises(ValueError):
            link.send("cmd", b"x", 0.1)
    finally:
        link.close()


def test_a_gateway_that_starts_just_after_the_agent_gets_the_info_at_once():
    """The agent's first info goes to a port nobody listens on yet (refused: ICMP); the
    gateway binds that port a moment later.  The info must come with the agent's next
    frames, not a whole info period (here 10 s) later: CI saw `cluster fault show` find a
    UDP robot present and publishing but without its info for that period."""
    spare = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spare.bind(("127.0.0.1", 0))
    address = spare.getsockname()
    spare.close()  # nobody listens there yet
    link = UdpAgentLink("r1", address, KEY, bind=("127.0.0.1", 0), info_period_s=10.0)
    gateway = None
    try:
        link.set_info(b"INFO")
        link.receive(0.0)  # the info goes out, into the void
        time.sleep(0.05)
        for k in range(1, 4):  # the refusal comes back on a receive or a send
            link.receive(0.01 * k)
            try:
                link.send("state", b"s", 0.01 * k)
            except LinkError:
                pass
        assert sum(link.rejected.values()) >= 1
        gateway = Peer()
        gateway.sock.close()
        gateway.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gateway.sock.bind(address)
        gateway.sock.settimeout(2.0)
        link.send("state", b"s", 0.05)  # 0.05 s: the info is not due again before 10 s
        got = [gateway.recv()[0][::2] for _ in range(2)]
        assert ("info", b"INFO") in got and ("state", b"s") in got
    finally:
        link.close()
        if gateway is not None:
            gateway.close()


def test_endpoint_parsing():
    assert parse_udp_endpoint("udp://10.0.0.2:9000") == ("10.0.0.2", 9000)
    assert parse_udp_endpoint("pc.local:1") == ("pc.local", 1)
    for bad in ("udp://host", "host:0", "host:99999", ":80", "udp://:80"):
        with pytest.raises(ValueError):
            parse_udp_endpoint(bad)
