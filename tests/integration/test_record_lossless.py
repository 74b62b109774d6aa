"""``cluster record`` keeps every sample the router delivers at 100 robots x 40 Hz: a real
zenoh router, the recorder as a real ``cluster record`` process and the load generator
(``benchmarks.record_load``) as a real process; the file is audited with ``cluster record
--audit --json`` and held against what the generator says it published and what the
recorder says it wrote.

The router is a zenoh router with room in its transmit queues
(``benchmarks.record_load --serve-router``, :data:`benchmarks.record_load.ROUTER_ZENOH`):
``state`` is best effort with congestion DROP, and the default router drops bursts when it
is not scheduled for a few ms on a loaded machine (BENCHMARKS.md, "Recorder") - loss that
is the router's, before the recorder, which this test is not about."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import free_port, wait_for_port
from tests.integration.test_record import poll

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NAME = "lossless"
ROBOTS, RATE_HZ, DURATION_S = 100, 40, 10


def python(*args, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", *map(str, args)],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        **kwargs,
    )


def test_the_recorder_writes_every_sample_of_100_robots_at_40_hz(processes, tmp_path):
    port = free_port()
    endpoint = "tcp/127.0.0.1:%d" % port
    path = tmp_path / "load.mcap"
    router = python(
        "benchmarks.record_load",
        "--serve-router",
        endpoint,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_for_port(port)
        recorder = processes.start(
            "record", "record", path, "--router", endpoint, "--cluster", NAME
        )
        poll(lambda: "recording cluster" in processes.log("record"), 15.0, "the recorder")
        # a bare subscriber that only counts, to tell the router's losses from the recorder's
        floor = python(
            "benchmarks.record_load",
            "--listen",
            "--router",
            endpoint,
            "--cluster",
            NAME,
            "--duration",
            120,
            "--json",
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        generator = python(
            "benchmarks.record_load",
            "--router",
            endpoint,
            "--cluster",
            NAME,
            "--robots",
            ROBOTS,
            "--rate-hz",
            RATE_HZ,
            "--duration",
            DURATION_S,
            "--wait-matching",
            5,
            "--json",
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        out, err = generator.communicate(timeout=60)
        assert generator.returncode == 0, err
        published = json.loads(out)
        time.sleep(0.5)  # the last samples on their way
        assert processes.stop(recorder, signal.SIGINT, timeout_s=30.0) == 0
        floor.send_signal(signal.SIGINT)
        floor_report = json.loads(floor.communicate(timeout=30)[0])
    finally:
        if router.poll() is None:
            router.send_signal(signal.SIGINT)
            try:
                router.wait(10)
            except subprocess.TimeoutExpired:
                router.kill()
                router.wait()

    # the generator published what it was asked, on time
    assert published["put_errors"] == 0
    assert published["published_total"] >= ROBOTS * RATE_HZ * DURATION_S * 0.99
    assert published["status_published"] >= 40 * DURATION_S * 0.99

    audit = subprocess.run(
        [sys.executable, "-m", "clusterspace", "record", "--audit", str(path), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    report = json.loads(audit.stdout)
    floor_missing = published["published_total"] - sum(
        n for key, n in floor_report["received"].items() if key.endswith("/state")
    )
    assert audit.returncode == 0, (
        "recorder: %d states missing; a bare counting subscriber on the same router: %d"
        % (report["by_channel"]["state"]["missing"], floor_missing)
    )
    totals = report["totals"]
    assert (totals["missing"], totals["gaps"], totals["restarts"], totals["duplicates"]) == (
        0,
        0,
        0,
        0,
    )
    streams = {(s["channel"], s["robot"]): s for s in report["streams"]}
    # every robot's every seq, from the first one (1) to the last one published
    for robot, count in published["published"].items():
        segment = streams[("state", robot)]["segments"]
        assert [(g["first"], g["last"], g["received"]) for g in segment] == [(1, count, count)]
    status = streams[("status", None)]["segments"]
    assert [(g["first"], g["last"]) for g in status] == [(1, published["status_published"])]
    assert len(streams) == ROBOTS + 1

    # the recorder's own books agree with the file
    log = processes.log("record")
    samples = re.search(
        r"samples: (\d+) received, (\d+) written, (\d+) rejected, (\d+) dropped", log
    )
    assert samples, log
    received, written, rejected, dropped = map(int, samples.groups())
    assert (rejected, dropped) == (0, 0)
    assert written == received == totals["received"]
    assert written == published["published_total"] + published["status_published"]
    assert re.search(
        r"wrote %d samples \(%d received, 0 rejected, 0 dropped\)" % (written, written), log
    )
    by_channel = re.search(r"written by channel: (.*)", log).group(1)
    assert by_channel == "state %d, status %d" % (
        published["published_total"],
        published["status_published"],
    )
    rows = dict(re.findall(r"^\s+(cs/\S+/state)\s+(\d+)$", log, re.M))
    assert len(rows) == ROBOTS
    for robot, count in published["published"].items():
        assert int(rows["cs/%s/robot/%s/state" % (NAME, robot)]) == count
