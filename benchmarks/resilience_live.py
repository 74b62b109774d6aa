"""Live resilience run: the real processes under 20 % loss and 50 +- 10 ms delay.

``python -m benchmarks.resilience_live [--duration S] [--repeats N]`` starts a zenoh
router, the coordinator and two simulated agents (separate processes on loopback), puts
the same fault on both directions of every robot's link (through the ``fault`` key, as
``cluster fault set`` does), lets the line reference run, and measures from the
coordinator's status stream (10 Hz... 40 Hz):

* ``rms_d_c_m`` / ``max_d_c_m``: the *true* shape error |d_c - 0.25 m| from the robots'
  ground-truth poses (the sim agents publish them), after ``--settle`` seconds;
  (the centre error is not measured live: the truth reaches the coordinator one link
  delay late, so truth against the coordinator's reference shows a lag of speed x delay
  that the robots do not have; the lockstep sweep measures it exactly);
* ``watchdog_fraction``: the fraction of status samples in which a robot reported its
  watchdog tripped, and ``degraded_fraction`` of samples in degraded mode;
* the per-robot loss and round trip the coordinator measured.

It does that with ``delay_compensation`` off and on (alternating, ``--repeats`` times
each) and prints one JSON object.  Numbers go in docs/resilience.md; nothing here is a
test assertion.

``--detection`` instead measures, on one running cluster, how long each failure takes to
show: a one-way partition of r1 (its watchdog in its states; the coordinator degraded),
SIGSTOP and SIGKILL of r2's agent (degraded) and its restart (running again), SIGKILL of
the coordinator (every robot stopped) and a new coordinator (running again) -- wall
times from the act to the first status or state that shows it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import sys
import tempfile
import time

from clusterspace.bench.common import StateRecorder, free_port, machine
from clusterspace.faultspec import put_fault
from clusterspace.toolsession import open_tool_session
from clusterspace.up import (
    Child,
    StatusMonitor,
    cli_argv,
    coordinator_args,
    default_poses,
    sim_agent_args,
    wait_for_port,
)

SHAPE_D_C_M = 0.25


def one_run(
    fault: dict, compensation: bool, duration_s: float, settle_s: float, log_dir: str
) -> dict:
    """Run the cluster once under ``fault`` and return its figures."""
    port = free_port()
    router = "tcp/127.0.0.1:%d" % port
    cluster = "res%d" % port
    children = [Child("router", cli_argv("router", "--listen", router))]
    monitor = session = None
    try:
        if not wait_for_port("127.0.0.1", port, 20.0):
            raise RuntimeError("router did not start")
        children.append(
            Child(
                "coordinator",
                cli_argv(
                    *coordinator_args(
                        router,
                        cluster,
                        sets=["delay_compensation=%s" % ("true" if compensation else "false")],
                    )
                ),
                "%s/coordinator-%s.log" % (log_dir, compensation),
            )
        )
        ids = ["r1", "r2"]
        for rid, pose in zip(ids, default_poses(2)):
            children.append(
                Child(
                    "agent " + rid,
                    cli_argv(*sim_agent_args(rid, router, cluster, pose)),
                )
            )
        session = open_tool_session(router, connect_timeout_ms=None)
        monitor = StatusMonitor(router, cluster)
        deadline = time.monotonic() + 30.0
        while monitor.latest() is None or monitor.latest().mode != "running":
            if time.monotonic() > deadline:
                raise RuntimeError("the cluster did not start")
            time.sleep(0.05)
        t0 = time.monotonic()
        for rid in ids:
            put_fault(session, cluster, rid, fault)
        while time.monotonic() - t0 < duration_s:
            time.sleep(0.1)
        history = [(t - t0, m) for t, m in monitor.snapshot() if t >= t0]
    finally:
        if monitor is not None:
            monitor.close()
        if session is not None:
            session.close()
        for child in children[1:] + children[:1]:
            child.stop()
    window = [(t, m) for t, m in history if t >= settle_s]
    d_err = []
    watchdog = degraded = 0
    for _, msg in window:
        degraded += msg.mode == "degraded"
        watchdog += any("watchdog" in msg.robots[rid].get("flags", []) for rid in ids)
        truths = [msg.robots[rid].get("truth") for rid in ids]
        if None in truths:
            continue
        (x1, y1, _), (x2, y2, _) = truths
        d_err.append(abs(0.5 * math.hypot(x1 - x2, y1 - y2) - SHAPE_D_C_M))
    last = history[-1][1]
    return {
        "delay_compensation": compensation,
        "samples": len(window),
        "rms_d_c_m": math.sqrt(statistics.fmean(e * e for e in d_err)),
        "max_d_c_m": max(d_err),
        "watchdog_fraction": watchdog / max(1, len(window)),
        "degraded_fraction": degraded / max(1, len(window)),
        "loss": {rid: last.robots[rid].get("loss") for rid in ids},
        "rtt_s": {rid: last.robots[rid].get("rtt_s") for rid in ids},
        "completed": last.mode in ("running", "degraded"),
    }


def _until(predicate, timeout_s=20.0) -> float:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            return math.nan
        time.sleep(0.002)
    return time.monotonic() - t0


def detection(log_dir: str) -> dict:
    """Seconds from each failure (or repair) to the first sign of it; see the docstring."""
    port = free_port()
    router = "tcp/127.0.0.1:%d" % port
    cluster = "det%d" % port
    children = [Child("router", cli_argv("router", "--listen", router))]
    wait_for_port("127.0.0.1", port, 20.0)

    def coordinator(name):
        return Child(
            name,
            cli_argv(*coordinator_args(router, cluster)),
            "%s/%s.log" % (log_dir, name),
        )

    def agent(rid, pose):
        return Child(
            "agent " + rid,
            cli_argv(*sim_agent_args(rid, router, cluster, pose)),
        )

    poses = dict(zip(("r1", "r2"), default_poses(2)))
    children.append(coordinator("coordinator"))
    agents = {rid: agent(rid, pose) for rid, pose in poses.items()}
    children += list(agents.values())
    session = open_tool_session(router, connect_timeout_ms=None)
    monitor = StatusMonitor(router, cluster)
    states = StateRecorder(session, cluster)

    def mode(name):
        return lambda: monitor.latest() is not None and monitor.latest().mode == name

    out = {}
    try:
        _until(mode("running"), 30.0)
        time.sleep(5.0)
        t0 = time.monotonic()
        put_fault(
            session, cluster, "r1", {"direction": "to_robot", "partition": True, "for_s": 2.0}
        )
        out["partition_r1_watchdog_reported_s"] = _until(
            lambda: any(m.id == "r1" and "watchdog" in m.flags for _, m in states.since(t0))
        )
        _until(mode("degraded"))
        out["partition_r1_degraded_s"] = time.monotonic() - t0
        _until(mode("running"))
        out["partition_r1_running_again_after_end_s"] = time.monotonic() - t0 - 2.0
        time.sleep(3.0)
        os.kill(agents["r2"].proc.pid, signal.SIGSTOP)
        out["sigstop_r2_degraded_s"] = _until(mode("degraded"))
        os.kill(agents["r2"].proc.pid, signal.SIGCONT)
        out["sigcont_r2_running_s"] = _until(mode("running"))
        time.sleep(3.0)
        agents["r2"].proc.send_signal(signal.SIGKILL)
        out["sigkill_r2_degraded_s"] = _until(mode("degraded"))
        t0 = time.monotonic()
        children.append(agent("r2", poses["r2"]))
        out["restart_r2_running_s"] = _until(mode("running"), 30.0)
        time.sleep(3.0)
        t0 = time.monotonic()
        children[1].proc.send_signal(signal.SIGKILL)
        out["sigkill_coordinator_all_stopped_s"] = _until(
            lambda: all(
                any(
                    m.id == rid and "watchdog" in m.flags and abs(m.twist[0]) < 0.005
                    for _, m in states.since(t0)
                )
                for rid in poses
            )
        )
        children.append(coordinator("coordinator-2"))
        out["new_coordinator_running_s"] = _until(
            lambda: any(t > t0 and m.mode == "running" for t, m in monitor.snapshot()), 30.0
        )
    finally:
        monitor.close()
        session.close()
        for child in reversed(children):
            child.stop()
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.resilience_live", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--duration", type=float, default=40.0, help="seconds per run")
    parser.add_argument(
        "--settle", type=float, default=10.0, help="seconds after the fault before errors count"
    )
    parser.add_argument("--repeats", type=int, default=2, help="runs per setting")
    parser.add_argument("--loss", type=float, default=0.2)
    parser.add_argument("--delay-ms", type=float, default=50.0)
    parser.add_argument("--jitter-ms", type=float, default=10.0)
    parser.add_argument(
        "--detection",
        action="store_true",
        help="measure failure detection and recovery times instead",
    )
    args = parser.parse_args(argv)
    if args.detection:
        with tempfile.TemporaryDirectory() as log_dir:
            print(json.dumps({"machine": machine(), "detection_s": detection(log_dir)}, indent=2))
        return 0
    fault = {
        "direction": "both",
        "loss": args.loss,
        "delay_s": args.delay_ms / 1000.0,
        "jitter_s": args.jitter_ms / 1000.0,
    }
    runs = []
    with tempfile.TemporaryDirectory() as log_dir:
        for _ in range(args.repeats):
            for compensation in (False, True):
                runs.append(one_run(fault, compensation, args.duration, args.settle, log_dir))
                print(json.dumps(runs[-1]), file=sys.stderr)
    summary = {}
    for compensation in (False, True):
        mine = [r for r in runs if r["delay_compensation"] is compensation]
        summary["on" if compensation else "off"] = {
            key: statistics.fmean(r[key] for r in mine)
            for key in ("rms_d_c_m", "max_d_c_m", "watchdog_fraction", "degraded_fraction")
        }
    print(
        json.dumps(
            {
                "machine": machine(),
                "fault": fault,
                "duration_s": args.duration,
                "settle_s": args.settle,
                "summary": summary,
                "runs": runs,
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
