"""Router, coordinator and two agents as real processes over zenoh on loopback."""

import math
import signal
import time

import pytest

from clusterspace.bench.common import StateRecorder
from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args
from protocol.zenoh_link import make_config, open_session

pytestmark = [pytest.mark.integration, pytest.mark.slow]

POSES = {"r1": (0.2, 0.0, math.pi / 2), "r2": (0.0, 0.0, math.pi / 2)}


class StateWatcher(StateRecorder):
    """Records (local receive time, State) for every robot of a cluster, on a session of
    its own to ``router``."""

    def __init__(self, router, cluster):
        self.session = open_session(make_config("client", connect=[router]))
        super().__init__(self.session, cluster)

    def close(self):
        self.session.close()


def start_cluster(processes, router, cluster):
    """Start the coordinator and the two simulated agents of ``POSES`` in ``cluster``."""
    processes.start("coordinator", *coordinator_args(router, cluster))
    for rid, pose in POSES.items():
        processes.start("agent-" + rid, *sim_agent_args(rid, router, cluster, pose))


def wait_converged(monitor, timeout_s):
    """Wait until the formation errors are small; return the status that showed it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = monitor.latest()
        if msg is not None and msg.mode == "running":
            err = dict(zip(msg.names, msg.error))
            if (
                abs(err["d_c"]) < 0.01
                and abs(err["Q_c"]) < 0.05
                and abs(err["x_c"]) < 0.02
                and abs(err["y_c"]) < 0.02
            ):
                return msg
        time.sleep(0.05)
    raise AssertionError(
        "no convergence within %.0f s; last status: %r" % (timeout_s, monitor.latest())
    )


def test_two_agent_processes_converge_and_stop_when_the_coordinator_dies(processes, router):
    cluster = "itp"
    monitor = StatusMonitor(router, cluster)
    watcher = StateWatcher(router, cluster)
    try:
        start_cluster(processes, router, cluster)
        status = wait_converged(monitor, timeout_s=30.0)
        for rid in POSES:
            entry = status.robots[rid]
            assert "watchdog" not in entry["flags"]
            # the simulated robots publish their ground truth; odometry stays close to it
            assert math.dist(entry["truth"][:2], entry["pose"][:2]) < 0.01

        (coordinator,) = [p for p in processes.procs if p.name == "coordinator"]
        t_kill = time.monotonic()
        coordinator.send_signal(signal.SIGKILL)
        coordinator.wait(5)
        time.sleep(1.0)
        for rid in POSES:
            tripped = [t for t, m in watcher.since(t_kill) if m.id == rid and "watchdog" in m.flags]
            assert tripped, "%s never reported the watchdog after the coordinator died" % rid
            delay = tripped[0] - t_kill
            assert delay < 0.5, "%s reported the watchdog after %.3f s" % (rid, delay)
            # and it is stopped: the newest states show no motion
            last = [m for t, m in watcher.since(t_kill + 0.8) if m.id == rid]
            assert last and all(abs(m.twist[0]) < 1e-3 for m in last)
        # agents keep running (they are not the ones that died)
        agents = [p for p in processes.procs if p.name.startswith("agent-")]
        for proc in agents:
            assert proc.poll() is None
        for proc in agents:
            assert processes.stop(proc) == 0
    finally:
        monitor.close()
        watcher.close()


@pytest.mark.parametrize("controller", ["fasmc", "mpc"])
def test_thesis_controllers_drive_real_agent_processes(processes, router, controller):
    """A torque controller behind its integrator filter, and the MPC, over real zenoh."""
    cluster = "itc" + controller
    monitor = StatusMonitor(router, cluster)
    try:
        processes.start(
            "coordinator", *coordinator_args(router, cluster, sets=["controller=%s" % controller])
        )
        for rid, pose in POSES.items():
            processes.start("agent-" + rid, *sim_agent_args(rid, router, cluster, pose))
        status = wait_converged(monitor, timeout_s=40.0)
        assert status.mode == "running"
    finally:
        monitor.close()
