"""End to end: bundled brick agents on fake ev3dev sysfs trees driven by simulated EV3
motors, over the UDP link, through the gateway, with the coordinator over zenoh."""

import os
import signal
import subprocess
import sys
import time

import pytest

from clusterspace.bundle import build_bundle
from clusterspace.linkkeys import new_keys
from clusterspace.up import StatusMonitor, coordinator_args
from tests.integration.conftest import start_gateway
from tests.integration.test_cluster_processes import POSES, wait_converged
from tests.integration.test_gateway import free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def duty(tree, rid, motor):
    path = os.path.join(tree, rid, "tacho-motor", motor, "duty_cycle_sp")
    with open(path) as fh:
        text = fh.read().strip()
    return int(text or 0)


def test_bundled_agents_on_ev3fs_converge_and_stop_when_the_gateway_dies(
    processes, router, tmp_path
):
    cluster = "itev3"
    bundle = str(tmp_path / "agent.pyz")
    build_bundle(bundle)
    keys_dir = str(tmp_path / "keys")
    new_keys(list(POSES), keys_dir)
    tree = str(tmp_path / "ev3fs")
    port = free_udp_port()
    processes.start("ev3fs", "sim", "ev3fs", tree, "--robots", ",".join(POSES))
    gateway = start_gateway(processes, router, cluster, keys_dir, "udp://127.0.0.1:%d" % port)
    processes.start("coordinator", *coordinator_args(router, cluster))
    deadline = time.monotonic() + 20
    while not all(
        os.path.exists(os.path.join(tree, rid, "tacho-motor", "motor1", "speed")) for rid in POSES
    ):
        assert time.monotonic() < deadline, "the ev3fs trees did not appear"
        time.sleep(0.05)
    agents, logs = [], []
    for rid, pose in POSES.items():
        log = open(str(tmp_path / ("brick-%s.log" % rid)), "wb")
        logs.append(log)
        agents.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-I",
                    bundle,
                    "--robot-id",
                    rid,
                    "--link",
                    "udp://127.0.0.1:%d" % port,
                    "--key-file",
                    os.path.join(keys_dir, rid + ".key"),
                    "--sysfs-root",
                    os.path.join(tree, rid),
                    "--set",
                    "initial_pose=%r,%r,%r" % pose,
                    "--set",
                    "control_period_s=0.01",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )
    monitor = StatusMonitor(router, cluster)
    try:
        wait_converged(monitor, timeout_s=40.0)
        moving = [duty(tree, rid, "motor0") for rid in POSES]
        assert all(d != 0 for d in moving), moving  # the formation is driving along the line
        t_kill = time.monotonic()
        gateway.send_signal(signal.SIGKILL)
        stopped_at = {}
        while time.monotonic() < t_kill + 2.0 and len(stopped_at) < len(POSES):
            for rid in POSES:
                if (
                    rid not in stopped_at
                    and duty(tree, rid, "motor0") == 0
                    and duty(tree, rid, "motor1") == 0
                ):
                    stopped_at[rid] = time.monotonic() - t_kill
            time.sleep(0.005)
        assert set(stopped_at) == set(POSES), stopped_at
        assert max(stopped_at.values()) < 0.5, stopped_at  # the watchdog, on the brick side
    finally:
        monitor.close()
        for proc in agents:
            proc.send_signal(signal.SIGTERM)
        codes = []
        for proc in agents:
            try:
                codes.append(proc.wait(10))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes.append(proc.wait())
        for log in logs:
            log.close()
    assert codes == [0] * len(agents)  # motors stopped, clean exit on SIGTERM
