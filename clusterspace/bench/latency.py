"""The distributed loop's latency against its floor, with real processes on loopback.

``python -m clusterspace.bench.latency [--quick] [--no-wake]`` starts a zenoh router, the
coordinator and three simulated agents (``cluster agent --backend sim``; 40 Hz states
and ticks), and, in the same run and through the same router, two more processes that
play ping-pong with a payload of the size of a state frame. It prints one JSON object.

What is measured, all on the one CLOCK_MONOTONIC every process of this machine shares:

* **loop latency** (``p50``, ``p99``, ms): from an agent publishing a state to that agent
  accepting the command the coordinator computed from it (``Cmd.state_seq``). It holds
  two network hops (agent -> router -> coordinator, coordinator -> router -> agent), the
  coordinator's wait for its tick, its tick (decode, cluster maps, controller, encode)
  and the agent's wait until it takes the command. Each agent records it
  (:class:`agents.runtime.LatencyStats`) and logs it at exit (``agent loop latency
  record:``, JSON); the samples of the three agents are merged here (the bench runs them with
  ``CLUSTERSPACE_LATENCY_SAMPLES=1``: they log their kept samples with the publish
  time of each state). ``pid_p50``/``pid_p99``: the same up to the wheel PID's
  next tick, where the new set-point takes effect (the inner loop samples at 10 ms).
* **floor** (``floor_p50``, ``floor_p99``, ms): the *round trip* of a ping-pong between
  two processes through the same router, payload as big as a state frame -- the same
  two hops with no work in between, so like is compared with like. The pinger publishes
  best effort (as a state) at 40 Hz, the echo hands each ping from its zenoh callback to
  its own thread (as the runtimes do) and publishes it back reliable and express (as a
  command).

**The window** (``window_s``, ``warmup_s``): both figures come from one window of the
shared clock, from ``warmup_s`` (default 1 s) after the first ping to the last ping; a
loop sample belongs to it by the publish time of its state, a floor sample by the send
time of its ping.  The first second is steady-state hygiene applied to both alike: it
holds the start-up transients of each -- the floor's first round trips over fresh
zenoh routes (up to ~9 ms measured) and the cluster's first rounds, before the agents'
state phases have lined up with the coordinator's ticks (up to ~30 ms; most of them
come before the first ping anyway, as the pinger starts after the cluster runs) -- and
the end cuts off the shutdown (the coordinator stops first: the agents' last commands
answer states up to ~60 ms old).  Nothing else is dropped: a stall in the window
counts, in both.  ``all_p50``/``all_p99`` are the loop figures of the agents' whole
records (their histograms: start-up and shutdown included) for comparison;
``pid_p50``/``pid_p99`` are whole-record figures too.  The loop figures of the window
are nearest-rank percentiles of its samples, computed as the floor's.

The bench process follows the cluster's ``status`` only until it runs and again after
the floor has finished (``last_mode``): decoding 40 statuses a second, each right after
the commands went out, would load the 2-core machine in the very window measured
(measured: loop p99/floor p99 1.93-2.54 with it, 1.76-1.97 without, three runs each).

**Ground truth** (``truth``, ``--truth``): by default the sim agents run with
``publish_truth=false``, the traffic of a physical robot, which has no ground truth to
publish: the loop measured is the control loop as deployed.  With ``--truth`` they also
publish the simulator's ground truth on the ``truth`` key after each state (the
evaluation traffic of ``cluster up``: three more frames a round for the router and the
coordinator to handle; measured: loop p99/floor p99 1.66-2.15 with it, eleven runs).

``--no-wake`` runs the cluster with ``CLUSTERSPACE_WAKE=0``: strictly periodic loops (a
free-running 25 ms coordinator clock, commands taken on the agents' 10 ms ticks), the
design before event-driven scheduling.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

from agents.runtime import LATENCY_RECORD_PREFIX
from agents.runtime import LATENCY_SAMPLES_ENV as SAMPLES_ENV
from clusterspace.bench.common import free_port, machine

ROBOTS = 3
RATE_HZ = 40
QUICK_S = 8.0
FULL_S = 30.0
#: start of the window after the first ping, s (applied to the loop and the floor alike)
WARMUP_S = 1.0
#: the agents' latency record at exit (logged at INFO as the bench sets ``SAMPLES_ENV``)
_LATENCY_LINE = re.compile(re.escape(LATENCY_RECORD_PREFIX) + r"(\{.*\})")


def state_frame_bytes() -> int:
    """Size of a typical encoded state frame (what the agents publish)."""
    from protocol import codec
    from protocol.messages import State

    return len(
        codec.encode(
            State(
                "r1",
                12345,
                1234.567891,
                [0.2012345, 0.5123456, 1.5712345],
                [0.1012345, 0.0012345],
                [3.5712345, 3.5812345],
                1765756800123456,
                [],
            )
        )
    )


# ----------------------------------------------------------------- ping-pong processes


def _session(router: str):
    from clusterspace.toolsession import open_tool_session

    return open_tool_session(router, connect_timeout_ms=None)


def run_echo(router: str, prefix: str, stop: threading.Event) -> None:
    """Echo every ``<prefix>/ping`` sample back on ``<prefix>/pong`` until ``stop``."""
    import collections

    from protocol.link import CMD
    from protocol.zenoh_link import declare_publisher

    session = _session(router)
    inbox = collections.deque(maxlen=64)
    bell = threading.Event()

    def on_ping(sample):  # zenoh's thread: hand over, as the runtimes do
        inbox.append(sample.payload.to_bytes())
        bell.set()

    pub = declare_publisher(session, prefix + "/pong", CMD)  # the pong is a command
    sub = session.declare_subscriber(prefix + "/ping", on_ping)
    try:
        while not stop.is_set():
            if not bell.wait(0.2):
                continue
            bell.clear()
            while inbox:
                pub.put(inbox.popleft())
    finally:
        sub.undeclare()
        session.close()


def run_ping(
    router: str,
    prefix: str,
    payload_bytes: int,
    duration_s: float,
    rate_hz: float,
    stop: threading.Event,
) -> list:
    """Ping at ``rate_hz`` for ``duration_s``; return ``(sent_s, round trip s)`` pairs
    (``sent_s`` on the monotonic clock)."""
    from protocol.link import STATE
    from protocol.zenoh_link import declare_publisher

    session = _session(router)
    got = {}
    bell = threading.Event()

    def on_pong(sample):
        data = sample.payload.to_bytes()
        got[int.from_bytes(data[:8], "big")] = time.monotonic()
        bell.set()

    pub = declare_publisher(session, prefix + "/ping", STATE)  # the ping is a state
    sub = session.declare_subscriber(prefix + "/pong", on_pong)
    rtts = []
    try:
        # wait for the echo: until a pong comes back (or give up after 20 s)
        deadline = time.monotonic() + 20.0
        k = 0
        while not got and time.monotonic() < deadline and not stop.is_set():
            pub.put(k.to_bytes(8, "big") + bytes(payload_bytes - 8))
            bell.wait(0.1)
        got.clear()
        period = 1.0 / rate_hz
        start = next_s = time.monotonic()
        while time.monotonic() - start < duration_s and not stop.is_set():
            k += 1
            bell.clear()
            sent = time.monotonic()
            pub.put(k.to_bytes(8, "big") + bytes(payload_bytes - 8))
            while k not in got and time.monotonic() - sent < 0.5:
                bell.wait(0.5)
                bell.clear()
            if k in got:
                rtts.append((sent, got.pop(k) - sent))
            next_s += period
            delay = next_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        sub.undeclare()
        session.close()
    return rtts


def _child_main(argv) -> int:
    """``--echo ROUTER PREFIX`` / ``--ping ROUTER PREFIX BYTES SECONDS``: one side of the
    floor's ping-pong in its own process (the pinger prints its round trips as JSON)."""
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if argv[0] == "--echo":
        run_echo(argv[1], argv[2], stop)
        return 0
    pings = run_ping(argv[1], argv[2], int(argv[3]), float(argv[4]), RATE_HZ, stop)
    print(json.dumps({"sent_s": [t for t, _rtt in pings], "rtt_s": [rtt for _t, rtt in pings]}))
    return 0


# ------------------------------------------------------------------------ the bench


def _percentile(values, q):
    ordered = sorted(values)
    if not ordered:
        return None
    rank = int(q * len(ordered) + 0.5) - 1
    return ordered[min(len(ordered) - 1, max(0, rank))]


def _hist_percentile(hist: dict, q: float):
    """``q`` quantile (ms, the bucket's upper bound) of a merged histogram."""
    items = sorted((float(k), n) for k, n in hist.items())
    total = sum(n for _, n in items)
    if not total:
        return None
    rank = max(1, int(math.ceil(q * total)))
    seen = 0
    for upper, n in items:
        seen += n
        if seen >= rank:
            return upper
    return items[-1][0]


def in_window(pairs, start_s: float, end_s: float) -> list:
    """The values of ``(time_s, value)`` pairs whose time is in ``[start_s, end_s]``."""
    return [value for t, value in pairs if start_s <= t <= end_s]


def window_of(sent_s, warmup_s: float):
    """``(start_s, end_s)``: the window of the record (module docstring) from the
    floor's ping send times; None without pings."""
    if not sent_s:
        return None
    return sent_s[0] + warmup_s, sent_s[-1]


def loop_pairs(summary: dict, start_s: float) -> list:
    """``(published_s, latency_s)`` of one agent's logged samples; RuntimeError if its
    ring no longer holds the start of the window (a run too long for it)."""
    samples = summary.get("loop_samples")
    if samples is None:
        raise RuntimeError(
            "agent %s logged no samples (CLUSTERSPACE_LATENCY_SAMPLES)" % summary.get("robot")
        )
    pairs = list(zip(samples["published_s"], samples["latency_s"]))
    if summary["loop"]["count"] > len(pairs) and (not pairs or pairs[0][0] > start_s):
        raise RuntimeError(
            "agent %s kept only its newest %d samples: the window is longer "
            "than its record" % (summary.get("robot"), len(pairs))
        )
    return pairs


def _figures(values_s) -> dict:
    """``count``, ``p50_ms``, ``p99_ms``, ``max_ms`` of latencies in s."""
    ms = [1000.0 * v for v in values_s]
    return {
        "count": len(ms),
        "p50_ms": _percentile(ms, 0.5),
        "p99_ms": _percentile(ms, 0.99),
        "max_ms": max(ms) if ms else None,
    }


def _merge(summaries, key):
    hist = {}
    for summary in summaries:
        for bound, n in summary[key]["hist"].items():
            hist[bound] = hist.get(bound, 0) + n
    return hist


def measure_loop_latency(
    quick: bool = True,
    duration_s: float | None = None,
    wake: bool = True,
    log_dir: str | None = None,
    warmup_s: float = WARMUP_S,
    truth: bool = False,
) -> dict:
    """Run the cluster and the floor once; return the figures (module docstring).

    ``duration_s`` overrides the run time (quick: 8 s, full: 30 s: the floor's pinging,
    which starts once the cluster runs); ``wake`` False runs strictly periodic loops;
    ``warmup_s`` the start of the window after the first ping (both records alike);
    ``truth`` True lets the sim agents publish their ground truth too (module docstring).
    """
    from clusterspace.up import (
        Child,
        StatusMonitor,
        cli_argv,
        coordinator_args,
        sim_agent_args,
        wait_for_port,
    )
    from clusterspace.uplan import plan_from_robots

    run_s = duration_s if duration_s is not None else (QUICK_S if quick else FULL_S)
    own_dir = None
    if log_dir is None:
        own_dir = tempfile.TemporaryDirectory()
        log_dir = own_dir.name
    port = free_port()
    router = "tcp/127.0.0.1:%d" % port
    cluster = "lat%d" % port
    env_saved = dict((k, os.environ.get(k)) for k in ("CLUSTERSPACE_WAKE", SAMPLES_ENV))
    os.environ["CLUSTERSPACE_WAKE"] = "1" if wake else "0"
    os.environ[SAMPLES_ENV] = "1"  # the agents log their samples: the window is cut here
    children = []
    monitor = None
    pinger = None
    ping_out = os.path.join(log_dir, "ping.json")
    payload = state_frame_bytes()
    try:
        children.append(
            Child(
                "router",
                cli_argv("router", "--listen", router),
                os.path.join(log_dir, "router.log"),
            )
        )
        if not wait_for_port("127.0.0.1", port, 20.0):
            raise RuntimeError("the zenoh router did not start")
        plan = plan_from_robots(ROBOTS)  # what `cluster up --robots 3` runs
        coord_args = coordinator_args(
            router, cluster, [rid for rid, _pose in plan.robots], plan.coordinator_set
        )
        children.append(
            Child("coordinator", cli_argv(*coord_args), os.path.join(log_dir, "coordinator.log"))
        )
        for rid, pose in plan.robots:
            children.append(
                Child(
                    "agent " + rid,
                    cli_argv(
                        *sim_agent_args(
                            rid,
                            router,
                            cluster,
                            pose,
                            ["publish_truth=%s" % ("true" if truth else "false")],
                        )
                    ),
                    os.path.join(log_dir, "agent-%s.log" % rid),
                )
            )
        monitor = StatusMonitor(router, cluster)
        deadline = time.monotonic() + 40.0
        while monitor.latest() is None or monitor.latest().mode != "running":
            if time.monotonic() > deadline:
                raise RuntimeError("the cluster did not reach running (logs: %s)" % log_dir)
            dead = [c.name for c in children if not c.alive()]
            if dead:
                raise RuntimeError("exited: %s (logs: %s)" % (", ".join(dead), log_dir))
            time.sleep(0.05)
        # the bench itself stays out of the measurement: no status decoding in this
        # process (40 a second, each right after the commands went out) while it runs
        monitor.close()
        monitor = None
        # the floor runs while the cluster runs: same router, same machine load
        prefix = "bench/%s" % cluster
        children.append(
            Child(
                "echo",
                [sys.executable, "-m", "clusterspace.bench.latency", "--echo", router, prefix],
                os.path.join(log_dir, "echo.log"),
            )
        )
        with (
            open(ping_out, "wb") as ping_fh,
            open(os.path.join(log_dir, "ping.log"), "wb") as ping_err,
        ):
            pinger = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "clusterspace.bench.latency",
                    "--ping",
                    router,
                    prefix,
                    str(payload),
                    str(run_s),
                ],
                stdin=subprocess.DEVNULL,
                stdout=ping_fh,
                stderr=ping_err,
                start_new_session=True,
            )
        t0 = time.monotonic()
        while time.monotonic() - t0 < run_s:
            time.sleep(0.1)
        try:
            pinger.wait(30.0)
        except subprocess.TimeoutExpired:
            pinger.send_signal(signal.SIGINT)
            pinger.wait(10.0)
        monitor = StatusMonitor(router, cluster)  # (the mode the cluster ended in)
        deadline = time.monotonic() + 10.0
        while monitor.latest() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        last = monitor.latest()
    finally:
        if monitor is not None:
            monitor.close()
        if pinger is not None and pinger.poll() is None:
            pinger.kill()
            pinger.wait()
        # coordinator, agents (they log their latency at exit), echo, then the router
        for child in children[1:] + children[:1]:
            child.stop()
        for key, value in env_saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    summaries = []
    for rid, _pose in plan.robots:
        with open(os.path.join(log_dir, "agent-%s.log" % rid)) as fh:
            found = _LATENCY_LINE.findall(fh.read())
        if not found:
            raise RuntimeError("agent %s logged no latency (logs: %s)" % (rid, log_dir))
        summaries.append(json.loads(found[-1]))
    with open(ping_out) as fh:
        pings = json.loads(fh.read() or '{"rtt_s": [], "sent_s": []}')
    if own_dir is not None:
        own_dir.cleanup()
    window = window_of(pings["sent_s"], warmup_s)
    if window is None:
        raise RuntimeError("the floor's ping-pong got no answer")
    start_s, end_s = window
    windowed = dict(
        (s["robot"], in_window(loop_pairs(s, start_s), start_s, end_s)) for s in summaries
    )  # robot -> its loop latencies (s) in the window
    loop_ms = [1000.0 * x for values in windowed.values() for x in values]
    floor_ms = [1000.0 * x for x in in_window(zip(pings["sent_s"], pings["rtt_s"]), start_s, end_s)]
    loop_all = _merge(summaries, "loop")
    pid = _merge(summaries, "pid")
    return {
        "p50": _percentile(loop_ms, 0.5),
        "p99": _percentile(loop_ms, 0.99),
        "floor_p50": _percentile(floor_ms, 0.5),
        "floor_p99": _percentile(floor_ms, 0.99),
        "samples": len(loop_ms),
        "floor_samples": len(floor_ms),
        "warmup_s": warmup_s,
        "window_s": max(0.0, end_s - start_s),
        "all_p50": _hist_percentile(loop_all, 0.5),
        "all_p99": _hist_percentile(loop_all, 0.99),
        "all_samples": sum(s["loop"]["count"] for s in summaries),
        "pid_p50": _hist_percentile(pid, 0.5),
        "pid_p99": _hist_percentile(pid, 0.99),
        "robots": ROBOTS,
        "rate_hz": RATE_HZ,
        "duration_s": run_s,
        "wake": wake,
        "truth": truth,
        "payload_bytes": payload,
        "floor": "round trip (two hops, as the loop)",
        "per_robot": dict((rid, _figures(values)) for rid, values in windowed.items()),
        "last_mode": last.mode if last is not None else None,
        # (the coordinator lists a robot's truth in its status once it has received one)
        "truth_seen": last is not None
        and any(isinstance(entry, dict) and "truth" in entry for entry in last.robots.values()),
        "machine": machine(),
    }


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("--echo", "--ping"):
        return _child_main(argv)
    parser = argparse.ArgumentParser(
        prog="python -m clusterspace.bench.latency", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--quick", action="store_true", help="8 s instead of 30 s")
    parser.add_argument("--duration", type=float, default=None, help="seconds to run")
    parser.add_argument(
        "--warmup",
        type=float,
        default=WARMUP_S,
        help="start of the window after the first ping, s (loop and "
        "floor alike; default %(default)s)",
    )
    parser.add_argument(
        "--truth",
        action="store_true",
        help="the sim agents also publish their ground truth (default: no, as a physical robot)",
    )
    parser.add_argument(
        "--no-wake",
        action="store_true",
        help="strictly periodic loops (the design before wake-ups)",
    )
    args = parser.parse_args(argv)
    print(
        json.dumps(
            measure_loop_latency(
                args.quick, args.duration, not args.no_wake, warmup_s=args.warmup, truth=args.truth
            ),
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
