"""Brick-style agents on the UDP link, through a real gateway, into a real zenoh cluster."""

import math
import signal
import socket
import time

import pytest

from clusterspace.bench.common import free_port
from clusterspace.linkkeys import new_keys
from clusterspace.up import StatusMonitor, coordinator_args
from protocol import codec
from protocol.udp_frames import GATEWAY, FrameAuth, FrameError, load_key
from tests.integration.conftest import start_gateway, start_udp_agents
from tests.integration.test_cluster_processes import POSES, wait_converged

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def free_udp_port():
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    return free_port(socket.SOCK_DGRAM)


def test_udp_agents_converge_through_the_gateway_and_stop_when_it_dies(processes, router, tmp_path):
    cluster = "itgw"
    keys_dir = str(tmp_path / "keys")
    new_keys(list(POSES), keys_dir)
    port = free_udp_port()
    listen = "udp://127.0.0.1:%d" % port
    gateway = start_gateway(processes, router, cluster, keys_dir, listen)
    monitor = StatusMonitor(router, cluster)
    try:
        processes.start("coordinator", *coordinator_args(router, cluster))
        start_udp_agents(processes, listen, keys_dir, POSES)
        status = wait_converged(monitor, timeout_s=40.0)
        for rid in POSES:  # the coordinator sees UDP robots like any other
            assert "watchdog" not in status.robots[rid]["flags"]
            assert math.dist(status.robots[rid]["truth"][:2], status.robots[rid]["pose"][:2]) < 0.01
    finally:
        monitor.close()

    # kill the gateway and listen on its port ourselves: the agents keep sending their states
    t_kill = time.monotonic()
    gateway.send_signal(signal.SIGKILL)
    gateway.wait(5)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    auths = {rid: FrameAuth(load_key("%s/%s.key" % (keys_dir, rid)), GATEWAY, rid) for rid in POSES}
    states = []
    try:
        while time.monotonic() < t_kill + 1.5:
            try:
                datagram, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for auth in auths.values():
                try:
                    channel, _seq, payload = auth.open(datagram)
                except FrameError:
                    continue
                if channel == "state":
                    states.append((time.monotonic(), codec.decode(payload, "state")))
                break
    finally:
        sock.close()
    for rid in POSES:
        mine = [(t, m) for t, m in states if m.id == rid]
        assert mine, "no states from %s after the gateway died" % rid
        tripped = [t for t, m in mine if "watchdog" in m.flags]
        assert tripped and tripped[0] - t_kill < 0.5, rid
        late = [m for t, m in mine if t > t_kill + 1.0]
        assert late and all(abs(m.twist[0]) < 1e-3 for m in late), rid
