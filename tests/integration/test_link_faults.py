"""Real faults on the real connections (issue 19): a TCP proxy (``tcp_proxy.py``) between
one agent and the zenoh router blackholes (connection open, nothing forwarded) and cuts
(connections closed, new ones refused) that agent's link; the router itself is killed
and restarted on the same port.  Router, coordinator and two simulated agents are real
processes; only r1 goes through the proxy.

Each fault lasts :data:`FAULT_S`.  Asserted: the cut-off robot stops by its own watchdog
(from the simulated ground truth: it travels no farther during the fault than
``cmd_timeout_s`` + one period at the speed it had, plus the stopping ramp); the other robot
behaves as ``degraded_mode`` says (``hold``: it keeps its place; ``stop``: it is commanded
to a stop, not stopped by its watchdog); the coordinator reports ``running`` again within
:data:`LINK_RECOVERY_S` of the link returning (:data:`ROUTER_RECOVERY_S` of the new
router accepting connections); no process exited.  The reconnection settings that make
those times are ``protocol.zenoh_link``'s ``RECONNECT_PERIOD_*``; measured figures in
docs/resilience.md, "Real link faults: blackhole, cut, router restart".
"""

import math
import signal
import threading
import time

import pytest

from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args
from clusterspace.up import wait_for_port as port_open
from protocol import codec, keys
from protocol.zenoh_link import AGENT_LEASE_MS, make_config, open_session
from tests.integration.tcp_proxy import TcpProxy
from tests.integration.test_cluster_processes import POSES

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CMD_TIMEOUT_S = 0.25  # the agents' default cmd_timeout_s
AGENT_PERIOD_S = 0.01  # the agents' default control period on a PC
STATE_PERIOD_S = 0.025  # the agents' default state (and truth) period
#: how long each fault lasts, s
FAULT_S = 4.0
#: the target: the cluster runs again this long after a cut or blackholed link returns, s
LINK_RECOVERY_S = 1.5
#: ... and this long after a restarted router accepts connections, s
ROUTER_RECOVERY_S = 2.5
#: what the watchdog's ramp to zero (200 rad/s^2 at the wheels: ~20 ms from 0.1 m/s) and
#: the simulated motors' lag add to a stopping distance, m (generous: a robot that did
#: not stop travels FAULT_S * 0.1 m/s = 0.4 m)
STOP_MARGIN_M = 0.01
#: from the coordinator going ``degraded`` to judging how the other robot behaves, s (it
#: is driving, maybe turning, when the fault starts: its wheels ramp down meanwhile; from
#: 0.5 s a fresh-clone CI run once saw 0.0502 rad of that ramp, from 1 s on a holding robot
#: turns at most ~0.006 rad, and the window left, ~3 s, still shows one that keeps turning)
SETTLE_S = 1.0
#: the proxied robot
CUT_OFF = "r1"
#: the robot on a direct connection to the router
OTHER = "r2"


class FrameWatcher:
    """Every simulated ground-truth frame (a ``State`` whose pose is the true pose) and every
    command the coordinator sends, of a cluster, with its local receive time
    (``time.monotonic``), on a session of its own (direct to the router)."""

    def __init__(self, router, cluster):
        self.session = open_session(make_config("client", connect=[router]))
        self._lock = threading.Lock()
        self.frames = {"truth": [], "cmd": []}
        self._subs = [
            self.session.declare_subscriber(
                keys.robot_wildcard(cluster, channel), self._on_frame(channel)
            )
            for channel in self.frames
        ]

    def _on_frame(self, channel):
        kind = "state" if channel == "truth" else channel  # (a truth frame is a state)

        def on(sample):
            msg = codec.decode(sample.payload.to_bytes(), expected_kind=kind)
            with self._lock:
                self.frames[channel].append((time.monotonic(), msg))

        return on

    def of(self, rid, t0=-math.inf, t1=math.inf, channel="truth"):
        """``(receive_s, State)`` (``channel`` ``"truth"``) or ``(receive_s, Cmd)``
        (``"cmd"``) of robot ``rid`` received in [t0, t1)."""
        with self._lock:
            return [(t, m) for t, m in self.frames[channel] if m.id == rid and t0 <= t < t1]

    def close(self):
        self.session.close()


def wait_for(predicate, timeout_s, what):
    """Poll ``predicate()`` every 2 ms until true; return the monotonic time it was."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("%s did not happen within %.1f s" % (what, timeout_s))
        time.sleep(0.002)
    return time.monotonic()


def first_status(monitor, mode, after_s):
    """Receive time of the first status in ``mode`` received at or after ``after_s``, or
    None."""
    times = [t for t, m in monitor.snapshot() if t >= after_s and m.mode == mode]
    return min(times) if times else None


def absent_since(monitor, rid, after_s):
    """True once a status received after ``after_s`` says ``rid`` is not present."""
    return any(
        t >= after_s and rid in m.robots and m.robots[rid].get("present") is False
        for t, m in monitor.snapshot()
    )


def wait_status(monitor, mode, after_s, timeout_s, what):
    """Wait for a status in ``mode`` received after ``after_s``; return its receive time."""
    wait_for(lambda: first_status(monitor, mode, after_s) is not None, timeout_s, what)
    return first_status(monitor, mode, after_s)


def start_cluster(processes, router, proxy, cluster, degraded_mode):
    """The coordinator (``degraded_mode``), r1 through ``proxy``, r2 direct; waits until the
    cluster runs and r1 drives forward; returns the processes."""
    procs = [
        processes.start(
            "coordinator",
            *coordinator_args(router, cluster, sets=["degraded_mode=%s" % degraded_mode]),
        ),
        processes.start(
            "agent-" + CUT_OFF, *sim_agent_args(CUT_OFF, proxy.endpoint, cluster, POSES[CUT_OFF])
        ),
        processes.start("agent-" + OTHER, *sim_agent_args(OTHER, router, cluster, POSES[OTHER])),
    ]
    return procs


def wait_driving(monitor, truth, timeout_s=30.0):
    """Wait until the cluster runs and r1 drives at over 5 cm/s."""
    wait_status(monitor, "running", 0.0, timeout_s, "the cluster running")

    def driving():
        frames = truth.of(CUT_OFF, time.monotonic() - 0.1)
        return frames and frames[-1][1].twist[0] > 0.05

    wait_for(driving, 10.0, "r1 driving")


def travel(frames):
    """Straight-line distance between the first and last frame's true positions, m."""
    (_, a), (_, b) = frames[0], frames[-1]
    return math.dist(a.pose[:2], b.pose[:2])


def assert_stopped_by_watchdog(truth, rid, t_fault, t_back):
    """``rid``, cut off from ``t_fault`` to ``t_back`` (monotonic s), stopped by its own
    watchdog: between its last truth frame before the fault and its first after, it
    travelled no farther than the fastest forward speed it was commanded around the fault
    (the coordinator's commands, heard directly: the robot's PID tracks them) times
    ``cmd_timeout_s`` + one control period + one state period (the age of that last frame)
    + the time from ``t_back`` to the first frame after (fresh commands may move it again by
    then), plus :data:`STOP_MARGIN_M`.  A robot that did not stop travels its speed times
    the whole fault.  Returns (travel m, bound m)."""
    before = truth.of(rid, t_fault - 0.5, t_fault)
    assert before, "no truth of %s before the fault" % rid
    t_after = wait_for(lambda: truth.of(rid, t_back), 5.0, "a truth frame of %s after" % rid)
    (_, last), (_, first) = before[-1], truth.of(rid, t_back)[0]
    commanded = truth.of(rid, t_fault - 0.5, t_fault + 0.5, channel="cmd")
    measured = [abs(m.twist[0]) for _, m in before]
    v_mps = max(measured + [abs(c.twist[0]) for _, c in commanded])
    moved_m = math.dist(last.pose[:2], first.pose[:2])
    allowed_s = CMD_TIMEOUT_S + AGENT_PERIOD_S + STATE_PERIOD_S + (t_after - t_back)
    bound_m = v_mps * allowed_s + STOP_MARGIN_M
    assert moved_m <= bound_m, (
        "%s travelled %.3f m while cut off (%.2f s, commanded up to %.3f m/s); a stop by "
        "its watchdog allows %.3f m" % (rid, moved_m, t_back - t_fault, v_mps, bound_m)
    )
    return moved_m, bound_m


def link_fault(proxy, kind):
    """Apply the proxy fault ``kind`` (``"blackhole"`` or ``"cut"``); return its time."""
    getattr(proxy, kind)()
    return proxy.changed_s


def run_link_fault(kind, proxy, monitor, truth, other_check):
    """One proxy fault of :data:`FAULT_S` on r1 and its recovery; ``other_check(t_from,
    t_back)`` asserts what r2 did from :data:`SETTLE_S` after the coordinator went
    ``degraded`` to the link's return.  Returns the recovery time, s."""
    t_fault = link_fault(proxy, kind)
    t_degraded = wait_status(monitor, "degraded", t_fault, 2.0, "degraded after the " + kind)
    assert t_degraded - t_fault < 1.0, t_degraded - t_fault
    # the router drops r1's session (its liveliness token with it): a cut at once (the
    # connection closes), a blackhole when the agent's lease runs out (nothing arrives)
    t_gone = wait_for(lambda: absent_since(monitor, CUT_OFF, t_fault), 3.0, "r1 gone")
    gone_within_s = AGENT_LEASE_MS / 1000.0 + 0.5 if kind == "blackhole" else 0.5
    assert t_gone - t_fault < gone_within_s, (kind, t_gone - t_fault)
    time.sleep(max(0.0, t_fault + FAULT_S - time.monotonic()))
    proxy.restore()
    t_back = proxy.changed_s
    other_check(t_degraded + SETTLE_S, t_back)
    t_running = wait_status(monitor, "running", t_back, 10.0, "running after the " + kind)
    recovery_s = t_running - t_back
    assert recovery_s <= LINK_RECOVERY_S, "%s: running %.2f s after the link returned" % (
        kind,
        recovery_s,
    )
    assert_stopped_by_watchdog(truth, CUT_OFF, t_fault, t_back)
    return recovery_s


def assert_commanded(frames, t_from):
    """r2's frames (``(receive_s, State)``) show it commanded throughout: its watchdog
    never tripped (the coordinator's commands kept coming)."""
    tripped = ["%.2f" % (t - t_from) for t, m in frames if "watchdog" in m.flags]
    assert not tripped, "r2's watchdog tripped at %s s into the window (of %d frames)" % (
        ", ".join(tripped[:10]),
        len(frames),
    )


def r2_held(truth):
    """hold: r2 keeps its place (< 1 cm, < 0.05 rad) from ``t_from`` to the fault's end."""

    def check(t_from, t_back):
        frames = truth.of(OTHER, t_from, t_back)
        assert len(frames) > 20, len(frames)
        assert travel(frames) < 0.01, travel(frames)
        turned = abs(math.remainder(frames[-1][1].pose[2] - frames[0][1].pose[2], math.tau))
        assert turned < 0.05, turned
        # it is commanded (no watchdog): the coordinator holds it
        assert_commanded(frames, t_from)

    return check


def r2_commanded_to_stop(truth):
    """stop: r2 stands (< 5 mm/s) from ``t_from`` to the fault's end, commanded (its
    watchdog never trips: the coordinator's stop commands keep coming)."""

    def check(t_from, t_back):
        frames = truth.of(OTHER, t_from, t_back)
        assert len(frames) > 20, len(frames)
        assert max(abs(m.twist[0]) for _, m in frames) < 0.005
        assert travel(frames) < 0.005, travel(frames)
        assert_commanded(frames, t_from)
        # and it was commanded throughout: its applied command seq kept advancing
        assert frames[-1][1].cmd_seq > frames[0][1].cmd_seq

    return check


def router_port(router):
    return int(router.rpartition(":")[2])


def test_blackholed_and_cut_link_hold_mode(processes, router):
    cluster = "itlinkhold"
    proxy = TcpProxy("127.0.0.1", router_port(router)).start()
    monitor = StatusMonitor(router, cluster)
    truth = FrameWatcher(router, cluster)
    try:
        procs = start_cluster(processes, router, proxy, cluster, "hold")
        wait_driving(monitor, truth)
        for kind in ("blackhole", "cut"):
            run_link_fault(kind, proxy, monitor, truth, r2_held(truth))
            wait_driving(monitor, truth)
        assert [p.name for p in procs if p.poll() is not None] == []
    finally:
        monitor.close()
        truth.close()
        proxy.close()


def test_cut_link_stop_mode_and_a_restarted_router(processes, router):
    cluster = "itlinkstop"
    port = router_port(router)
    proxy = TcpProxy("127.0.0.1", port).start()
    monitor = StatusMonitor(router, cluster)
    truth = FrameWatcher(router, cluster)
    try:
        procs = start_cluster(processes, router, proxy, cluster, "stop")
        wait_driving(monitor, truth)
        run_link_fault("cut", proxy, monitor, truth, r2_commanded_to_stop(truth))
        wait_driving(monitor, truth)
        # the router killed (SIGKILL) and started again on the same port after FAULT_S
        (old,) = [p for p in processes.procs if p.name == "router"]
        t_fault = time.monotonic()
        old.send_signal(signal.SIGKILL)
        old.wait(5.0)
        time.sleep(FAULT_S)
        new = processes.start("router-again", "router", "--listen", router)
        t_back = wait_for(lambda: port_open("127.0.0.1", port, 0.001), 15.0, "the new router")
        t_running = wait_status(monitor, "running", t_back, 10.0, "running after the restart")
        assert t_running - t_back <= ROUTER_RECOVERY_S, t_running - t_back
        for rid in POSES:  # every robot lost its router: each stopped by its watchdog
            assert_stopped_by_watchdog(truth, rid, t_fault, t_back)
        wait_driving(monitor, truth)
        procs.append(new)
        assert [p.name for p in procs if p.poll() is not None] == []
    finally:
        monitor.close()
        truth.close()
        proxy.close()
