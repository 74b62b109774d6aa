"""Two zenoh routers connected to each other (a site with two access points), with real
processes on loopback: router B connects to router A (``cluster router --connect``), the
coordinator and r1 are clients of A, r2 a client of B.  The cluster runs across both; a
router that dies takes the robots behind it down to a stop by their own watchdog, the rest
degrades as configured, and once the router is back (same port) everything runs again
without any process restarting."""

import math
import signal
import time

import pytest

from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args
from protocol import codec, keys
from protocol.zenoh_link import make_config, open_session
from tests.integration.conftest import free_port, wait_for_port
from tests.integration.test_cluster_processes import POSES, StateWatcher, wait_converged
from tests.integration.test_resilience import CMD_TIMEOUT_S, mode_is, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

#: the speed of the coordinator's default reference (a line at 0.1 m/s along y), m/s
REFERENCE_SPEED_MPS = 0.1
#: how long a router stays dead in these tests, s
DEAD_S = 2.0
#: the longest recovery accepted after a router listens again, s (measured 0.02 to 3.5 s:
#: the clients' reconnection back-off, protocol/zenoh_link.make_config, sets it)
RECOVERY_BOUND_S = 8.0
#: the longest accepted time from a restarted router A listening to router B (which
#: lived on) being linked to it again, s: B retries at most every 300 ms
#: (clusterspace.services.ROUTER_RETRY_PERIOD_MAX_MS), plus a connect and a fresh client
RELINK_BOUND_S = 1.0


class TruthWatcher:
    """Every ground-truth pose (the ``truth`` key of simulated agents) of ``cluster``
    heard through ``router``, as (local receive time s, State); thread-safe via a list
    append.  ``close()`` ends the session."""

    def __init__(self, router, cluster):
        self.session = open_session(make_config("client", connect=[router]))
        self.samples = []
        self.sub = self.session.declare_subscriber(
            keys.robot_wildcard(cluster, "truth"),
            lambda s: self.samples.append(
                (time.monotonic(), codec.decode(s.payload.to_bytes(), expected_kind="state"))
            ),
        )

    def of(self, rid, since_s=0.0):
        return [(t, m) for t, m in list(self.samples) if m.id == rid and t >= since_s]

    def close(self):
        self.session.close()


class ProbeListener:
    """A client of ``router`` (kept through the faults) subscribed to a probe key of
    ``cluster``; :meth:`heard_from` publishes on that key from a fresh client of another
    router until the probe is heard, and returns when (``time.monotonic``, s)."""

    def __init__(self, router, cluster):
        self.key = keys.cluster_prefix(cluster) + "/test/probe"
        self.session = open_session(make_config("client", connect=[router]))
        self.heard = []
        self.sub = self.session.declare_subscriber(
            self.key, lambda s: self.heard.append(time.monotonic())
        )

    def heard_from(self, other_router, timeout_s=RECOVERY_BOUND_S):
        sender = open_session(make_config("client", connect=[other_router]))
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < timeout_s:
                sender.put(self.key, b"probe")
                fresh = [t for t in self.heard if t >= t0]
                if fresh:
                    return fresh[0]
                time.sleep(0.005)
        finally:
            sender.close()
        raise AssertionError("no probe via %s within %.1f s" % (other_router, timeout_s))

    def close(self):
        self.session.close()


def start_routers(processes, b_first=False):
    """Router A, and router B connecting to A, on free loopback ports (``b_first``: B
    starts while A is not there yet, and connects once A listens); returns
    ``(endpoint_a, endpoint_b, port_a, port_b)``."""
    port_a, port_b = free_port(), free_port()
    a, b = "tcp/127.0.0.1:%d" % port_a, "tcp/127.0.0.1:%d" % port_b
    if b_first:
        processes.start("router-b", "router", "--listen", b, "--connect", a)
        wait_for_port(port_b)
    processes.start("router-a", "router", "--listen", a)
    wait_for_port(port_a)
    if not b_first:
        processes.start("router-b", "router", "--listen", b, "--connect", a)
        wait_for_port(port_b)
    return a, b, port_a, port_b


def start_split_cluster(processes, a, b, cluster, sets=()):
    """The coordinator and r1 on router ``a``, r2 on router ``b``; returns the processes."""
    return [
        processes.start("coordinator", *coordinator_args(a, cluster, sets=sets)),
        processes.start("agent-r1", *sim_agent_args("r1", a, cluster, POSES["r1"])),
        processes.start("agent-r2", *sim_agent_args("r2", b, cluster, POSES["r2"])),
    ]


def newest_pose(watcher, rid, within_s=0.5):
    """The odometry pose of ``rid``'s newest state heard by ``watcher``; AssertionError
    when none came in the last ``within_s`` seconds."""
    recent = [m for _, m in watcher.since(time.monotonic() - within_s) if m.id == rid]
    assert recent, "no state of %s in the last %.1f s" % (rid, within_s)
    return recent[-1].pose


def driven_again(watcher, since_s):
    """True once every robot's states since ``since_s`` end in a run of commanded motion:
    no watchdog flag and the reference's speed, within half of it."""

    def check():
        for rid in POSES:
            recent = [m for t, m in watcher.since(since_s) if m.id == rid][-10:]
            if len(recent) < 10 or any(
                "watchdog" in m.flags or abs(m.twist[0]) < 0.5 * REFERENCE_SPEED_MPS for m in recent
            ):
                return False
        return True

    return check


@pytest.mark.parametrize("degraded_mode", ["hold", "stop"])
def test_router_b_dies_its_robot_stops_the_others_degrade_and_all_run_again(
    processes, degraded_mode
):
    """Router B dies: r2 behind it stops by its own watchdog, the coordinator and r1
    (behind A) degrade as ``degraded_mode`` says (hold: r1 keeps its place under control;
    stop: r1 is commanded to stand still); B restarted on its port: all run again."""
    cluster = "it2rb" + degraded_mode
    a, b, _, port_b = start_routers(processes)
    monitor = StatusMonitor(a, cluster)  # everything watched from router A's side
    watcher = StateWatcher(a, cluster)
    truth = TruthWatcher(a, cluster)
    try:
        procs = start_split_cluster(
            processes, a, b, cluster, sets=["degraded_mode=%s" % degraded_mode]
        )
        # the cluster runs across both routers: r2's states reach the coordinator via B->A
        # and its commands go back A->B
        status = wait_converged(monitor, timeout_s=30.0)
        assert all(status.robots[rid]["present"] for rid in POSES)
        (router_b,) = [p for p in processes.procs if p.name == "router-b"]
        t_kill = time.monotonic()
        router_b.send_signal(signal.SIGKILL)
        router_b.wait(5)
        # r2's liveliness token goes with the link A-B: degraded at once
        wait_for(mode_is(monitor, "degraded"), 1.0, "degraded after router B died")
        assert monitor.latest().robots["r2"]["present"] is False
        last_r2 = truth.of("r2")[-1][1].pose  # where r2 was when B died
        # r1 (behind A) holds its place in the formation while r2 is cut off
        time.sleep(0.3)
        held = newest_pose(watcher, "r1")
        time.sleep(DEAD_S - 0.3)
        now = newest_pose(watcher, "r1")
        assert math.dist(held[:2], now[:2]) < 0.01, (held, now)
        r1_states = [m for _, m in watcher.since(t_kill + 0.3) if m.id == "r1"]
        assert r1_states and not any("watchdog" in m.flags for m in r1_states)  # commanded
        if degraded_mode == "stop":
            assert all(abs(m.twist[0]) < 0.005 for m in r1_states), r1_states[-1]
        assert monitor.latest().mode == "degraded"
        assert all(p.poll() is None for p in procs)
        # router B again, on the same port
        t_restart = time.monotonic()
        processes.start("router-b-again", "router", "--listen", b, "--connect", a)
        wait_for_port(port_b)
        t_back = time.monotonic()
        # r2's first states through the new B: its own watchdog stopped it while it was
        # cut off: it moved no farther than one command timeout's worth at the reference's
        # speed in the DEAD_S and more it was alone (driving on, it would have gone
        # REFERENCE_SPEED_MPS * alone_s), and it stands still.  (Its first state need not
        # carry the watchdog flag: the coordinator's stop for a robot that is not ok may
        # reach it first.)
        wait_for(lambda: truth.of("r2", t_back), RECOVERY_BOUND_S, "r2's truth via the new B")
        first_truth = truth.of("r2", t_back)[0][1].pose
        moved_m = math.dist(last_r2[:2], first_truth[:2])
        alone_s = t_back - t_kill
        # (cmd_timeout_s, the wheels' ramp down and the age of the last truth before B died)
        bound_m = REFERENCE_SPEED_MPS * (CMD_TIMEOUT_S + 0.25)
        assert REFERENCE_SPEED_MPS * alone_s > 3.0 * bound_m  # the check can tell
        assert moved_m < bound_m, (moved_m, alone_s)
        wait_for(lambda: any(m.id == "r2" for _, m in watcher.since(t_restart)), 1.0, "r2's state")
        first = [m for _, m in watcher.since(t_restart) if m.id == "r2"][0]
        assert max(map(abs, first.twist + first.wheel_speeds)) < 0.005, first
        running_s = wait_for(mode_is(monitor, "running"), RECOVERY_BOUND_S, "running again")
        wait_for(driven_again(watcher, t_back), 5.0, "every robot driven again")
        print(
            "r2 moved %.3f m alone for %.2f s; router B back: running after %.2f s"
            % (moved_m, alone_s, running_s)
        )
        assert all(p.poll() is None for p in procs)  # the same processes throughout
    finally:
        monitor.close()
        watcher.close()
        truth.close()


def test_router_a_dies_and_b_reconnects_to_its_replacement_by_itself(processes):
    """Router B starts before A (and links once A listens).  Router A (with the
    coordinator behind it) dies: r2, behind B, stops by its own
    watchdog (seen through B, which lives on); A restarted on its port is reconnected by B
    without B restarting (``--connect`` retries forever), and the cluster runs again."""
    cluster = "it2ra"
    a, b, port_a, _ = start_routers(processes, b_first=True)
    watcher = StateWatcher(b, cluster)  # everything watched from router B's side
    monitor = StatusMonitor(b, cluster)
    probe = ProbeListener(b, cluster)
    try:
        procs = start_split_cluster(processes, a, b, cluster)
        wait_converged(monitor, timeout_s=30.0)
        (router_a,) = [p for p in processes.procs if p.name == "router-a"]
        t_kill = time.monotonic()
        router_a.send_signal(signal.SIGKILL)
        router_a.wait(5)

        def r2_stopped():
            return any(
                "watchdog" in m.flags and abs(m.twist[0]) < 0.005
                for _, m in watcher.since(t_kill)
                if m.id == "r2"
            )

        stopped_s = wait_for(r2_stopped, 2.0, "r2 stopped by its watchdog")
        # cmd_timeout_s, one agent period, the ramp to standstill and the state's way
        assert stopped_s < CMD_TIMEOUT_S + 0.25, stopped_s
        time.sleep(DEAD_S)
        assert all(
            "watchdog" in m.flags and abs(m.twist[0]) < 0.005
            for _, m in watcher.since(time.monotonic() - 0.5)
            if m.id == "r2"
        )
        assert all(p.poll() is None for p in procs)
        processes.start("router-a-again", "router", "--listen", a)
        wait_for_port(port_a)
        t_back = time.monotonic()
        # B's own reconnection: a fresh client of the new A (connected at once) publishes
        # a probe, a client of B that lived through it all hears it once B is linked again
        relinked_s = probe.heard_from(a) - t_back
        assert relinked_s < RELINK_BOUND_S, relinked_s
        # the status reaches B's side again only once B reconnected to the new A
        running_s = wait_for(
            lambda: any(m.mode == "running" for t, m in monitor.snapshot() if t >= t_back),
            RECOVERY_BOUND_S,
            "running again, seen through B",
        )
        wait_for(driven_again(watcher, t_back), 5.0, "every robot driven again")
        print(
            "r2 stopped %.3f s after A died; router A back: B relinked after %.2f s, "
            "running after %.2f s" % (stopped_s, relinked_s, running_s)
        )
        assert all(p.poll() is None for p in procs)
        assert "connecting to %s" % a in processes.log("router-b")
    finally:
        monitor.close()
        watcher.close()
        probe.close()
