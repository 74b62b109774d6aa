"""Load generator for ``cluster record``: N robots' ``state`` frames at R Hz each, plus the
coordinator's ``status``, from one process.

``python -m benchmarks.record_load --router EP --robots 100 --rate-hz 40 --duration S
[--cluster NAME] [--status-hz HZ] [--wait-matching S] [--json]``

What it sends is what a live cluster sends, only more of it:

* one publisher per robot on ``cs/<cluster>/robot/<id>/state`` and one on
  ``cs/<cluster>/status``, each with the channel's QoS (:data:`protocol.zenoh_link.QOS`:
  ``state`` best effort, congestion DROP, express);
* every frame is encoded by :func:`protocol.codec.encode` (so it decodes and validates as
  a real one); robot ids ``r001`` ... (``--robots``), each robot's ``seq`` 1, 2, 3 ...; the
  status' ``seq`` likewise, its ``robots`` map one summary entry;
* pacing by absolute deadlines: robot ``i``'s ``k``-th state is due at
  ``t0 + (k + i / N) / R`` (the robots are spread over the period, as unsynchronised agents
  are); a late loop catches up at once, so the rate never drifts; the generator reports the
  largest lateness.

At the end (``--duration`` or SIGINT/SIGTERM) it prints how many frames it published per
robot (``--json``: one JSON object on stdout with ``published`` robot -> count,
``status_published``, ``robots``, ``rate_hz``, ``elapsed_s``, ``late_max_s``,
``put_errors``).  ``--wait-matching S`` first waits up to S seconds until a subscriber
matches the publishers (so a recorder started before it sees seq 1).  The generator's
session has room in its transmit queues (:data:`GENERATOR_ZENOH`): it stands in for N
agent processes.

Other modes, for the measurements in BENCHMARKS.md ("Recorder"):

* ``--listen [--duration S] [--json]``: the zenoh floor, a subscriber to ``cs/NAME/**``
  whose callback only appends; reports the samples per key and the missing seqs;
* ``--serve-router ENDPOINT``: a zenoh router with room in its transmit queues
  (:data:`ROUTER_ZENOH`), so that what a receiver misses is not the router's drop;
* ``--bench 100x40,200x40,... [--duration S]``: router, ``cluster record``, floor and
  generator as processes per rate (then the first rate through ``cluster router``);
  prints one JSON object with the losses, samples/s written and CPU% (:func:`bench`).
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
import time

from protocol import codec, defaults, keys
from protocol.errors import DecodeError
from protocol.link import STATE, STATUS
from protocol.messages import STATUS_SUMMARY_KEY, State, Status


def robot_ids(n):
    """The ids of ``n`` generated robots: ``["r001", "r002", ...]`` (list of str)."""
    width = max(3, len(str(n)))
    return ["r%0*d" % (width, i + 1) for i in range(n)]


def state_frame(robot_id, seq, t_s):
    """One encoded ``state`` frame (bytes) of ``robot_id`` with ``seq`` at agent time
    ``t_s`` (s): the robot drives a slow circle of 1 m radius."""
    theta = math.remainder(0.1 * t_s, 2 * math.pi)
    msg = State(
        robot_id,
        seq,
        t_s,
        [math.cos(theta), math.sin(theta), theta],
        [0.1, 0.1],
        [1.8, 2.2],
        seq - 1,
        [],
    )
    return codec.encode(msg)


def status_frame(n_robots, seq, t_s):
    """One encoded ``status`` frame (bytes) of a coordinator of ``n_robots`` robots."""
    names = ["x_c", "y_c", "theta_c"]
    msg = Status(
        "load",
        seq,
        t_s,
        "running",
        names,
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        {STATUS_SUMMARY_KEY: {"robots": n_robots, "ok": n_robots}},
    )
    return codec.encode(msg)


def schedule(n_robots, rate_hz, status_hz):
    """The due times, relative to the start, of the frames to send: a generator of
    ``(due_s, index)`` in time order, ``index`` a robot index or -1 for the status."""
    period_s = 1.0 / rate_hz
    k = j = 0  # periods of the robots, status frames sent
    while True:
        base = k * period_s
        for i in range(n_robots):
            due = base + period_s * i / n_robots
            while status_hz > 0 and j / status_hz <= due:
                yield j / status_hz, -1
                j += 1
            yield due, i
        k += 1


#: zenoh settings of the roomy router (``--serve-router``): the default router's transmit
#: queue to each session holds 2 batches per priority and drops a best-effort sample
#: after waiting 1 ms for room; an express ``state`` sample is one batch, so a router
#: whose transmit thread was not scheduled for a few ms (a loaded machine) drops the burst
#: that came in meanwhile.  16 batches (zenoh's maximum) and 100 ms of patience let it
#: deliver everything at 100 robots x 40 Hz here (BENCHMARKS.md, "Recorder"; 20 ms still
#: lost one 90-sample burst at a load average of 9 on 2 cores)
ROUTER_ZENOH = {
    "transport/link/tx/queue/size/real_time": 16,
    "transport/link/tx/queue/size/data": 16,
    "transport/link/tx/queue/congestion_control/drop/wait_before_drop": 100000,  # us
}

#: zenoh settings of the generator's own session, the same: it stands in for N agent
#: processes, each with its own transmit queues, so its one session gets the room of many
#: (losses measured are then the router's and the receiver's, not an artefact of putting
#: N robots behind one transmit queue)
GENERATOR_ZENOH = ROUTER_ZENOH

#: seconds the session stays open after the last put, so zenoh sends what it has queued
LINGER_S = 0.5


def run(router, cluster, n_robots, rate_hz, duration_s, status_hz, wait_matching_s, stop):
    """Publish for ``duration_s`` seconds (or until ``stop()``); return the report dict."""
    import zenoh

    from clusterspace.toolsession import open_tool_session
    from protocol.zenoh_link import QOS

    ids = robot_ids(n_robots)
    session = open_tool_session(router, dict(GENERATOR_ZENOH))
    put_errors = 0
    published = [0] * n_robots
    status_published = 0
    late_max_s = 0.0
    try:
        pubs = [
            session.declare_publisher(
                keys.state_key(cluster, rid), **QOS[STATE].publisher_options()
            )
            for rid in ids
        ]
        status_pub = session.declare_publisher(
            keys.status_key(cluster), **QOS[STATUS].publisher_options()
        )
        if wait_matching_s > 0:
            until = time.monotonic() + wait_matching_s
            while not all(p.matching_status.matching for p in pubs + [status_pub]):
                if time.monotonic() >= until or stop():
                    break
                time.sleep(0.01)
        t0 = time.monotonic()
        end = t0 + duration_s
        for due_s, index in schedule(n_robots, rate_hz, status_hz):
            due = t0 + due_s
            if due >= end or stop():
                break
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
            else:
                late_max_s = max(late_max_s, now - due)
            try:
                if index < 0:
                    status_pub.put(status_frame(n_robots, status_published + 1, due))
                    status_published += 1
                else:
                    seq = published[index] + 1
                    pubs[index].put(state_frame(ids[index], seq, due))
                    published[index] = seq
            except zenoh.ZError:
                put_errors += 1
        elapsed_s = time.monotonic() - t0
        time.sleep(LINGER_S)  # the last frames are still queued: closing now drops them
    finally:
        session.close()
    return {
        "robots": n_robots,
        "rate_hz": rate_hz,
        "status_hz": status_hz,
        "cluster": cluster,
        "elapsed_s": round(elapsed_s, 3),
        "late_max_s": round(late_max_s, 4),
        "put_errors": put_errors,
        "status_published": status_published,
        "published": dict(zip(ids, published)),
        "published_total": sum(published),
    }


def listen(router, cluster, duration_s, stop):
    """The zenoh floor: subscribe to ``cs/<cluster>/**`` with a callback that only appends
    ``(key, payload)`` to a list, for ``duration_s`` s (or until ``stop()``); afterwards
    decode the ``seq`` of each frame.  Return the report dict ``{"received": {key: count},
    "received_total", "missing": {key: [seq, ...]} (the seqs absent between the first and
    the last one received, sorted), "elapsed_s"}``."""
    from clusterspace.toolsession import open_tool_session

    samples = []
    append = samples.append
    session = open_tool_session(router)

    def on_sample(sample):
        append((sample.key_expr, sample.payload.to_bytes()))

    try:
        session.declare_subscriber(keys.cluster_prefix(cluster) + "/**", on_sample)
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration_s and not stop():
            time.sleep(0.05)
        elapsed_s = time.monotonic() - t0
    finally:
        session.close()
    seqs = {}
    for key, payload in samples:
        try:
            seq = codec.decode(payload).seq
        except DecodeError:
            seq = None
        seqs.setdefault(str(key), []).append(seq)
    missing = {}
    for key, got in seqs.items():
        valid = sorted(s for s in got if s is not None)
        if valid:
            present = set(valid)
            absent = [s for s in range(valid[0], valid[-1] + 1) if s not in present]
            if absent:
                missing[key] = absent
    return {
        "received": {key: len(got) for key, got in sorted(seqs.items())},
        "received_total": len(samples),
        "missing": missing,
        "elapsed_s": round(elapsed_s, 3),
    }


def serve_router(listen, stop):
    """Run a zenoh router on the endpoint ``listen`` with :data:`ROUTER_ZENOH` until
    ``stop()``: the router of the lossless-recorder measurements (what ``cluster router``
    is, with room in its transmit queues)."""
    from protocol.zenoh_link import make_config, open_session

    session = open_session(make_config("router", listen=[listen], extra=dict(ROUTER_ZENOH)))
    print("router listening on %s" % listen, flush=True)
    try:
        while not stop():
            time.sleep(0.1)
    finally:
        session.close()


def _cpu_s(pid):
    """CPU seconds (user + system) process ``pid`` has used so far (Linux /proc)."""
    with open("/proc/%d/stat" % pid) as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _spawn(args, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", *map(str, args)],
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        **kwargs,
    )


def _end(proc, timeout_s=30.0):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def bench_one(n_robots, rate_hz, duration_s, folder, roomy=True):
    """One measured run: a router (``roomy``: :func:`serve_router`, else ``cluster
    router``), ``cluster record`` into ``folder``, the counting floor (:func:`listen`) and
    the generator at ``n_robots`` x ``rate_hz`` for ``duration_s`` s, each its own process.
    Returns a dict: published, recorder/floor missing states, the recorder's written and
    dropped counts, samples/s written, and the CPU% of the recorder and of the floor over
    the generator's run (100 % = one core)."""
    from clusterspace.bench.common import free_port
    from clusterspace.up import wait_for_port

    port = free_port()
    endpoint = "tcp/127.0.0.1:%d" % port
    path = os.path.join(folder, "load-%dx%g%s.mcap" % (n_robots, rate_hz, "" if roomy else "-d"))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    if roomy:
        router = _spawn(["benchmarks.record_load", "--serve-router", endpoint], **quiet)
    else:
        router = _spawn(["clusterspace", "router", "--listen", endpoint], **quiet)
    procs = [router]
    try:
        if not wait_for_port("127.0.0.1", port, 15.0):
            raise RuntimeError("the router did not listen on %s" % endpoint)
        recorder = _spawn(
            ["clusterspace", "record", path, "--router", endpoint, "--cluster", "load"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        floor = _spawn(
            ["benchmarks.record_load", "--listen", "--router", endpoint, "--cluster", "load"]
            + ["--duration", 3600, "--json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        procs += [recorder, floor]
        time.sleep(3.0)  # both subscribed (the generator also waits for a match)
        generator = _spawn(
            ["benchmarks.record_load", "--router", endpoint, "--cluster", "load"]
            + ["--robots", n_robots, "--rate-hz", rate_hz, "--duration", duration_s]
            + ["--wait-matching", 5, "--json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        procs.append(generator)
        t0, rec0, floor0 = time.monotonic(), _cpu_s(recorder.pid), _cpu_s(floor.pid)
        out, _ = generator.communicate(timeout=duration_s + 60)
        wall_s = time.monotonic() - t0
        rec_cpu_s, floor_cpu_s = _cpu_s(recorder.pid) - rec0, _cpu_s(floor.pid) - floor0
        published = json.loads(out)
        time.sleep(1.0)
        rec_out = _end(recorder)[0]
        floor_report = json.loads(_end(floor)[0])
    finally:
        for proc in procs:
            if proc.poll() is None:
                _end(proc)
    books = re.search(
        r"samples: (\d+) received, (\d+) written, (\d+) rejected, (\d+) dropped", rec_out
    )
    written, dropped = (int(books.group(2)), int(books.group(4))) if books else (None, None)
    audit = subprocess.run(
        [sys.executable, "-m", "clusterspace", "record", "--audit", path, "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    totals = json.loads(audit.stdout)["by_channel"].get("state", {})
    floor_states = sum(n for k, n in floor_report["received"].items() if k.endswith("/state"))
    os.remove(path)
    total = published["published_total"]
    return {
        "robots": n_robots,
        "rate_hz": rate_hz,
        "router": "roomy" if roomy else "cluster router",
        "published": total,
        "status_published": published["status_published"],
        "recorder_missing": total - totals.get("received", 0),
        "floor_missing": total - floor_states,
        "written": written,
        "dropped": dropped,
        "written_per_s": round(written / published["elapsed_s"]) if written else None,
        "recorder_cpu_pct": round(100 * rec_cpu_s / wall_s, 1),
        "floor_cpu_pct": round(100 * floor_cpu_s / wall_s, 1),
        "generator_late_max_s": published["late_max_s"],
    }


def bench(rates, duration_s, folder):
    """:func:`bench_one` for each ``(robots, rate_hz)`` of ``rates`` (roomy router), then
    once at the first rate with ``cluster router``; return ``{"machine", "load", "runs"}``."""
    from clusterspace.bench.common import machine

    runs = [bench_one(n, hz, duration_s, folder) for n, hz in rates]
    n, hz = rates[0]
    runs.append(bench_one(n, hz, duration_s, folder, roomy=False))
    return {"machine": machine(), "loadavg": os.getloadavg(), "runs": runs}


def _positive(text):
    value = float(text)
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError("must be a finite number > 0, got %s" % text)
    return value


def main(argv=None):
    """Command line entry point; returns the exit status (0)."""
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.record_load", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--router", default=defaults.ROUTER, metavar="ENDPOINT")
    p.add_argument("--cluster", default=defaults.CLUSTER, metavar="NAME")
    p.add_argument("--robots", type=int, default=100, metavar="N")
    p.add_argument("--rate-hz", type=_positive, default=40.0, metavar="HZ")
    p.add_argument("--duration", type=_positive, default=10.0, metavar="S")
    p.add_argument(
        "--status-hz",
        type=float,
        default=40.0,
        metavar="HZ",
        help="status rate (default 40: the coordinator's default, one per 25 ms tick; 0: none)",
    )
    p.add_argument("--wait-matching", type=float, default=0.0, metavar="S")
    p.add_argument(
        "--listen",
        action="store_true",
        help="do not publish: subscribe to cs/NAME/** for --duration s with a callback that "
        "only counts per key (the zenoh floor a recorder is compared with)",
    )
    p.add_argument(
        "--serve-router",
        metavar="ENDPOINT",
        default=None,
        help="do not publish: run a zenoh router listening on ENDPOINT with room in its "
        "transmit queues (ROUTER_ZENOH) until SIGINT/SIGTERM",
    )
    p.add_argument(
        "--bench",
        metavar="NxHZ,...",
        default=None,
        help="do not publish: measure router, recorder, counting floor and generator (each "
        "its own process) at each rate, e.g. 100x40,200x40, for --duration s each, then the "
        "first rate through `cluster router`; print one JSON object",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    args = p.parse_args(argv)
    if args.robots < 1:
        p.error("--robots must be >= 1")
    keys.validate_id(args.cluster, "cluster id")
    stopped = []

    def on_signal(signum, frame):
        stopped.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if args.bench:
        import tempfile

        rates = [(int(a), float(b)) for a, b in (r.split("x") for r in args.bench.split(","))]
        with tempfile.TemporaryDirectory() as folder:
            print(json.dumps(bench(rates, args.duration, folder), sort_keys=True))
        return 0
    if args.serve_router:
        serve_router(args.serve_router, lambda: bool(stopped))
        return 0
    if args.listen:
        report = listen(args.router, args.cluster, args.duration, lambda: bool(stopped))
        if args.json:
            print(json.dumps(report, sort_keys=True))
        else:
            print(
                "received %d samples on %d keys in %.2f s"
                % (report["received_total"], len(report["received"]), report["elapsed_s"])
            )
        sys.stdout.flush()
        return 0
    report = run(
        args.router,
        args.cluster,
        args.robots,
        args.rate_hz,
        args.duration,
        args.status_hz,
        args.wait_matching,
        lambda: bool(stopped),
    )
    if args.json:
        print(json.dumps(report, sort_keys=True))
    else:
        counts = sorted(set(report["published"].values()))
        print(
            "published %d states (%d robots x %g Hz, %s per robot) and %d status in %.2f s; "
            "late max %.1f ms, put errors %d"
            % (
                report["published_total"],
                args.robots,
                args.rate_hz,
                "/".join(map(str, counts)),
                report["status_published"],
                report["elapsed_s"],
                report["late_max_s"] * 1000,
                report["put_errors"],
            )
        )
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
