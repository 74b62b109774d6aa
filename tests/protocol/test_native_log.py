"""Zenoh's own log lines go into our logging (stderr, our format), never onto stdout, which
is kept for results (issue 20: a zenoh ERROR line with ANSI colours as the first line of
``cluster bench``'s table, able to corrupt ``--json``)."""

import json
import logging
import os
import select
import subprocess
import sys

from protocol.native_log import parse_line, strip_rust_path

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SCRIPT = r"""
import json, logging, os, sys
logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
from protocol.native_log import route_native_stdout
routed = route_native_stdout()
import zenoh
zenoh.init_log_from_env_or("warn")
cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("connect/endpoints", '["tcp/127.0.0.1:1"]')
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("connect/timeout_ms", "200")
try:
    zenoh.open(cfg)
except Exception:
    pass
os.write(1, b"not a log line\n")
import time; time.sleep(0.3)  # (the pump passes it on from its own thread)
print(json.dumps({"routed": routed, "result": 42}))
"""


def test_zenoh_log_lines_reach_stderr_in_our_format_and_stdout_stays_clean():
    env = {**os.environ, "PYTHONPATH": ROOT, "RUST_LOG": "warn"}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "not a log line" in lines  # other native output passes through unchanged
    results = [json.loads(line) for line in lines if line.startswith("{")]
    assert results == [{"routed": True, "result": 42}]  # (order vs native output: any)
    assert all("zenoh" not in line and "\x1b[" not in line for line in lines)
    logged = [line for line in proc.stderr.splitlines() if line.startswith("WARNING zenoh: ")]
    assert logged, proc.stderr
    assert "Unable to connect" in logged[0] and "\x1b[" not in proc.stderr
    assert ".rs:" not in logged[0] and "ThreadId" not in logged[0]


def test_parse_line_and_strip_rust_path():
    line = (
        "\x1b[2m2026-12-20T05:50:00.123456Z\x1b[0m \x1b[31mERROR\x1b[0m ThreadId(03) "
        "zenoh::net::routing: Received Data for unknown expr_id 7 at /root/.cargo/x/y.rs:12."
    )
    assert parse_line(line) == (
        logging.ERROR,
        "zenoh::net::routing: Received Data for unknown expr_id 7",
    )
    assert parse_line("hello world\n") is None
    assert parse_line("2026-12-20T05:50:00Z WARN a: b")[0] == logging.WARNING
    assert strip_rust_path("Timeout! at /root/.cargo/git/o.rs:388.") == "Timeout!"
    assert strip_rust_path("no path here") == "no path here"
    wrapped = (  # (an endpoint zenoh refuses: its error wraps another)
        'Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: bogus '
        'at /root/.cargo/git/checkouts/z/commons/zenoh-protocol/src/core/endpoint.rs:615.", '
        "location: Some(Location { line: 1, column: 2 }) }) at /root/.cargo/a/config.rs:86."
    )
    assert strip_rust_path(wrapped) == (
        'Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: bogus", '
        "location: Some(Location { line: 1, column: 2 }) })"
    )
    assert strip_rust_path("listening at tcp/127.0.0.1:7447") == "listening at tcp/127.0.0.1:7447"


def test_stdout_keeps_its_buffering_after_routing():
    """``cluster up`` prints its status line every second without flushing; under
    PYTHONUNBUFFERED (what ``cluster up`` gives its children, and tests) or on a terminal
    it must appear at once, as before the routing."""
    script = (
        "import sys, time\n"
        "from protocol.native_log import route_native_stdout\n"
        "route_native_stdout()\n"
        "print('first', end='')\n"
        "time.sleep(30)\n"
    )
    env = {**os.environ, "PYTHONPATH": ROOT, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, env=env, bufsize=0
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 10.0)
        assert ready, "nothing within 10 s: stdout is buffered again"
        assert proc.stdout.read(5) == b"first"  # arrives without a flush or a newline
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
