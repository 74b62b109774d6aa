"""``cluster record`` of a live cluster (real router, coordinator and two simulated agents,
each its own process) and ``cluster plot`` of that file and of a lockstep-simulation
recording, all as real ``cluster`` processes."""

import json
import os
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args
from protocol import keys
from protocol.recording import read_metadata, read_recording
from tests.integration.conftest import free_port
from tests.protocol.test_recording import schema_errors

pytestmark = pytest.mark.integration

NAME = "rec"
ROBOTS = ("r1", "r2")
FIGURES = ("paths", "cluster", "errors", "commands", "links")
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cli(*args, timeout_s=60.0):
    """Run ``cluster ARGS...`` to completion; return the CompletedProcess (text)."""
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", *map(str, args)],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=ROOT,
    )


def poll(condition, timeout_s, what):
    """Return once ``condition()`` is true; fail after ``timeout_s`` seconds."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("timed out after %.0f s waiting for %s" % (timeout_s, what))
        time.sleep(0.05)


def start_cluster(processes, router):
    procs = {"coordinator": processes.start("coordinator", *coordinator_args(router, NAME))}
    for rid, pose in zip(ROBOTS, ((0.2, 0.0, 1.5708), (0.0, 0.0, 1.5708))):
        procs[rid] = processes.start("agent " + rid, *sim_agent_args(rid, router, NAME, pose))
    return procs


def mcap_contents(path):
    """``{topic: (schema name, schema encoding, message encoding, schema dict, [dict])}``
    straight from the mcap reader; every message must be a JSON object."""
    out = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None, "the file has no summary"
        for schema, channel, message in reader.iter_messages():
            entry = out.setdefault(
                channel.topic,
                (
                    schema.name,
                    schema.encoding,
                    channel.message_encoding,
                    json.loads(schema.data),
                    [],
                ),
            )
            value = json.loads(message.data.decode("utf-8"))
            assert isinstance(value, dict), channel.topic
            entry[4].append(value)
    return out


def check_figures(result, out_dir):
    assert result.returncode == 0, result.stderr
    printed = [line for line in result.stdout.splitlines() if line.startswith("figure: ")]
    expected = [os.path.join(str(out_dir), name + ".png") for name in FIGURES]
    assert printed == ["figure: " + p for p in expected]
    for path in expected:
        with open(path, "rb") as fh:
            data = fh.read()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", path
        assert len(data) > 15_000, path  # curves, axes and labels, not an empty canvas


@pytest.mark.slow
def test_record_a_live_cluster_then_plot_it(processes, router, tmp_path):
    timed, stopped = tmp_path / "timed.mcap", tmp_path / "stopped.mcap"
    procs = start_cluster(processes, router)
    # a second recorder without --duration, stopped by SIGINT at the end
    until_stopped = processes.start(
        "record-stopped", "record", stopped, "--router", router, "--cluster", NAME
    )
    monitor = StatusMonitor(router, NAME)
    try:
        poll(
            lambda: monitor.latest() is not None and monitor.latest().mode == "running",
            20.0,
            "the cluster to run",
        )
        poll(
            lambda: "recording cluster" in processes.log("record-stopped"),
            10.0,
            "the second recorder to subscribe",
        )

        start_unix_s = time.time()
        result = cli(
            "record", timed, "--duration", 4, "--router", router, "--cluster", NAME, timeout_s=30.0
        )
        end_unix_s = time.time()
        assert result.returncode == 0, result.stderr
        # the summary is all of stdout: zenoh's own (Rust) log lines go to stderr
        lines = result.stdout.splitlines()
        heads = [i for i, line in enumerate(lines) if line.startswith("recorded %s: " % timed)]
        assert heads == [0], result.stdout
        summary = lines[heads[0] :]
        assert "0 rejected" in summary[0]

        # r2 leaves: the running recorder sees its token go
        processes.stop(procs["r2"])
        liveliness = monitor.session.liveliness()
        poll(
            lambda: (
                not [
                    r
                    for r in liveliness.get(keys.alive_key(NAME, "r2"), timeout=1.0)
                    if r.ok is not None
                ]
            ),
            10.0,
            "r2's token to disappear",
        )
        assert processes.stop(until_stopped) == 0
    finally:
        monitor.close()

    # -- the timed recording: one JSON channel per key, with its JSON schema ------------
    contents = mcap_contents(timed)
    expected = {
        keys.robot_key(NAME, rid, ch) for rid in ROBOTS for ch in ("state", "cmd", "truth", "info")
    }
    expected |= {keys.status_key(NAME), "cs/%s/events" % NAME}
    assert set(contents) == expected
    for topic, (name, schema_encoding, encoding, schema, values) in contents.items():
        assert (schema_encoding, encoding) == ("jsonschema", "json"), topic
        assert schema["title"] == name
        for value in values:
            assert value["kind"] == name, topic
            assert schema_errors(schema, value) == [], topic
    for rid in ROBOTS:
        # 4 s at 40 Hz is 160 states; allow for a loaded 2-core machine
        assert len(contents[keys.state_key(NAME, rid)][4]) >= 60
        assert len(contents[keys.cmd_key(NAME, rid)][4]) >= 60
        info = contents[keys.info_key(NAME, rid)][4]
        assert [(i["id"], i["backend"]) for i in info] == [(rid, "sim")]
    statuses = contents[keys.status_key(NAME)][4]
    assert len(statuses) >= 60 and "running" in {s["mode"] for s in statuses}
    appeared = {
        (e["robot"], e["data"]["role"])
        for e in contents["cs/%s/events" % NAME][4]
        if e["name"] == "alive" and e["data"]["alive"]
    }
    assert appeared == {("r1", "robot"), ("r2", "robot"), (None, "coordinator")}
    # the summary counts messages per topic
    rows = [line.split() for line in summary[1:]]
    for topic in (keys.state_key(NAME, "r1"), keys.status_key(NAME)):
        assert [topic, str(len(contents[topic][4]))] in rows

    # Unix time base: every log time lies within the recorder's run
    assert read_metadata(timed)["clock"] == "unix"
    records = read_recording(timed)
    assert start_unix_s <= records[0].t_s <= records[-1].t_s <= end_unix_s

    # -- the SIGINT-stopped recording is complete and saw r2 leave ----------------------
    assert "recorded %s" % stopped in processes.log("record-stopped")
    events = [
        (r.robot_id, r.data["data"].get("alive"))
        for r in read_recording(stopped)
        if r.kind == "event" and r.data["name"] == "alive"
    ]
    assert ("r2", False) in events
    assert events.index(("r2", True)) < events.index(("r2", False))

    # -- cluster plot of the live recording ----------------------------------------------
    out_dir = tmp_path / "figures"
    check_figures(cli("plot", timed, "-o", out_dir), out_dir)


@pytest.mark.slow
def test_plot_a_lockstep_simulation_recording(tmp_path):
    path = tmp_path / "line.mcap"
    result = cli("sim", "run", "line-pd", "--record", path, "--set", "duration_s=5")
    assert result.returncode == 0, result.stderr
    assert read_metadata(path)["clock"] == "recorder"
    out_dir = tmp_path / "figures"
    result = cli("plot", path, "-o", out_dir)
    check_figures(result, out_dir)
    assert [
        line.split(":")[0] for line in result.stdout.splitlines() if line.startswith("states ")
    ] == ["states r1", "states r2"]


def test_plot_refuses_a_file_that_is_not_a_recording(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("not an MCAP file, only a few words of text in it\n")
    result = cli("plot", path, "-o", tmp_path / "figures")
    assert result.returncode == 2
    assert "not a readable MCAP recording" in result.stderr
    result = cli("plot", tmp_path / "missing.mcap")
    assert result.returncode == 2
    assert "no such recording" in result.stderr
    assert not (tmp_path / "figures").exists()


@pytest.mark.slow
def test_record_gives_up_on_an_unreachable_router_after_its_duration(tmp_path):
    path = tmp_path / "none.mcap"
    started = time.monotonic()
    result = cli(
        "record",
        path,
        "--duration",
        1.5,
        "--router",
        "tcp/127.0.0.1:%d" % free_port(),
        "--cluster",
        NAME,
        timeout_s=20.0,
    )
    assert result.returncode == 2
    assert "cannot reach the zenoh router" in result.stderr
    assert time.monotonic() - started < 10.0
    assert not path.exists()
