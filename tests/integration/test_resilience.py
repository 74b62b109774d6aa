"""The distributed runtime under faults, with real processes and real zenoh on loopback:
partitions, frozen and killed agents, a killed coordinator, and everything resuming."""

import math
import os
import signal
import time

import pytest

from clusterspace.faultspec import put_fault
from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args
from protocol.zenoh_link import make_config, open_session
from tests.integration.test_cluster_processes import POSES, StateWatcher, wait_converged

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CMD_TIMEOUT_S = 0.25  # the agents' default cmd_timeout_s
AGENT_PERIOD_S = 0.01  # the agents' default control period on a PC


def start(processes, router, cluster, coordinator_set=()):
    """Coordinator and two simulated agents of ``cluster``; returns the agents by id."""
    start_coordinator(processes, router, cluster, coordinator_set)
    return {rid: start_agent(processes, router, cluster, rid) for rid in POSES}


def start_coordinator(processes, router, cluster, coordinator_set=(), name="coordinator"):
    return processes.start(name, *coordinator_args(router, cluster, sets=coordinator_set))


def start_agent(processes, router, cluster, rid, name=None):
    return processes.start(
        name or "agent-" + rid, *sim_agent_args(rid, router, cluster, POSES[rid])
    )


def send_fault(router, cluster, rid, spec):
    """Publish a fault frame for ``rid`` (what ``cluster fault`` sends)."""
    session = open_session(make_config("client", connect=[router]))
    try:
        put_fault(session, cluster, rid, spec)
        time.sleep(0.1)  # let the put leave before the session closes
    finally:
        session.close()


def wait_for(predicate, timeout_s, what):
    """Poll ``predicate()`` until true; return the time it took (s)."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError("%s did not happen within %.1f s" % (what, timeout_s))
        time.sleep(0.005)
    return time.monotonic() - t0


def mode_is(monitor, mode):
    return lambda: monitor.latest() is not None and monitor.latest().mode == mode


def test_a_one_way_partition_degrades_holds_the_other_robot_and_resumes(processes, router):
    cluster = "itpart"
    monitor = StatusMonitor(router, cluster)
    watcher = StateWatcher(router, cluster)
    try:
        start(processes, router, cluster)
        wait_converged(monitor, timeout_s=30.0)
        t0 = time.monotonic()
        send_fault(
            router, cluster, "r1", {"direction": "to_robot", "partition": True, "for_s": 2.0}
        )
        # r1 stops hearing commands: its watchdog trips, and its states say so
        tripped_s = wait_for(
            lambda: any("watchdog" in m.flags for _, m in watcher.since(t0) if m.id == "r1"),
            2.0,
            "r1 reporting its watchdog",
        )
        # (from sending the fault: + the fault frame's trip + the state's way back)
        assert tripped_s < CMD_TIMEOUT_S + AGENT_PERIOD_S + 0.2, tripped_s
        degraded_s = wait_for(mode_is(monitor, "degraded"), 2.0, "degraded mode")
        assert degraded_s < 1.0
        # the other robot holds its place in the formation while r1 is cut off
        time.sleep(0.3)
        held = [m.pose for t, m in watcher.since(time.monotonic() - 0.05) if m.id == "r2"][-1]
        time.sleep(1.0)
        now = [m.pose for t, m in watcher.since(time.monotonic() - 0.05) if m.id == "r2"][-1]
        assert math.dist(held[:2], now[:2]) < 0.01, (held, now)
        # after the partition everything resumes and the formation re-converges
        wait_for(mode_is(monitor, "running"), 3.0, "running again")
        assert time.monotonic() - t0 >= 2.0  # not before the partition ended
        wait_converged(monitor, timeout_s=20.0)
    finally:
        monitor.close()
        watcher.close()


def test_frozen_killed_and_restarted_agents(processes, router):
    cluster = "itfreeze"
    monitor = StatusMonitor(router, cluster)
    try:
        agents = start(processes, router, cluster)
        wait_converged(monitor, timeout_s=30.0)
        # frozen (SIGSTOP): no more states; detected by their age (state_timeout_s 0.3 s)
        os.kill(agents["r2"].pid, signal.SIGSTOP)
        frozen_s = wait_for(mode_is(monitor, "degraded"), 3.0, "degraded after SIGSTOP")
        assert frozen_s < 1.0, frozen_s
        os.kill(agents["r2"].pid, signal.SIGCONT)
        wait_for(mode_is(monitor, "running"), 5.0, "running after SIGCONT")
        # killed (SIGKILL): its liveliness token goes at once
        t_kill = time.monotonic()
        agents["r2"].send_signal(signal.SIGKILL)
        wait_for(mode_is(monitor, "degraded"), 2.0, "degraded after SIGKILL")
        killed_s = time.monotonic() - t_kill
        assert killed_s < 0.1 + 0.05, killed_s  # 0.1 s, plus one 40 Hz status period
        status = monitor.latest()
        assert status.robots["r2"]["present"] is False
        # restarted: it rejoins and the cluster runs again
        start_agent(processes, router, cluster, "r2", name="agent-r2-again")
        wait_for(mode_is(monitor, "running"), 20.0, "running after the restart")
    finally:
        monitor.close()


def test_a_killed_coordinator_stops_every_robot_and_a_new_one_takes_over(processes, router):
    cluster = "itcoord"
    monitor = StatusMonitor(router, cluster)
    watcher = StateWatcher(router, cluster)
    try:
        agents = start(processes, router, cluster)
        wait_converged(monitor, timeout_s=30.0)
        (coordinator,) = [p for p in processes.procs if p.name == "coordinator"]
        t_kill = time.monotonic()
        coordinator.send_signal(signal.SIGKILL)

        def all_stopped():
            recent = watcher.since(t_kill)
            return all(
                any(
                    m.id == rid and "watchdog" in m.flags and abs(m.twist[0]) < 0.005
                    for _, m in recent
                )
                for rid in POSES
            )

        stopped_s = wait_for(all_stopped, 2.0, "every robot stopped")
        assert stopped_s < 0.5, stopped_s
        start_coordinator(processes, router, cluster, name="coordinator-2")
        wait_for(mode_is(monitor, "running"), 20.0, "the new coordinator running")
        wait_converged(monitor, timeout_s=20.0)
        assert all(a.poll() is None for a in agents.values())  # the same agent processes
    finally:
        monitor.close()
        watcher.close()


def test_twenty_percent_loss_and_50ms_delay_both_ways_stay_bounded(processes, router):
    """20 % loss with 50 +- 10 ms delay on both directions of every robot, with delay
    compensation on: the run goes on, no robot's watchdog stops it for longer than the
    losses explain, and the shape stays within a centimetre.  (The comparison with the
    compensation off is measured by benchmarks/resilience_live.py, docs/resilience.md.)"""
    cluster = "itloss"
    monitor = StatusMonitor(router, cluster)
    watcher = StateWatcher(router, cluster)
    try:
        agents = start(processes, router, cluster, coordinator_set=["delay_compensation=true"])
        wait_converged(monitor, timeout_s=30.0)
        fault = {"direction": "both", "loss": 0.2, "delay_s": 0.05, "jitter_s": 0.01}
        for rid in POSES:
            send_fault(router, cluster, rid, fault)
        t0 = time.monotonic()
        time.sleep(15.0)
        assert all(a.poll() is None for a in agents.values())
        history = [m for t, m in monitor.snapshot() if t >= t0 + 3.0]
        assert history and history[-1].mode == "running"
        # the coordinator sees the loss it was given, on both robots
        for rid in POSES:
            assert 0.05 < history[-1].robots[rid]["loss"] < 0.4
            assert history[-1].robots[rid]["rtt_s"] > 0.09  # 2 x 50 ms, give or take
        # watchdog: 10 commands in a row (0.25 s at 40 Hz) must be lost for one trip,
        # 0.2 ** 10 = 1e-7 per command: a trip in 15 s is not explained by the losses
        states = watcher.since(t0 + 0.5)
        for rid in POSES:
            flagged = [m for _, m in states if m.id == rid and "watchdog" in m.flags]
            assert len(flagged) <= 2, (rid, len(flagged))
        shape_errors = []
        for msg in history:
            (x1, y1, _), (x2, y2, _) = (msg.robots[rid]["truth"] for rid in POSES)
            shape_errors.append(abs(0.5 * math.hypot(x1 - x2, y1 - y2) - 0.25))
        assert max(shape_errors) < 0.01, max(shape_errors)
    finally:
        monitor.close()
        watcher.close()
