"""The wheel is complete: built from this tree, installed into a fresh venv, every shipped
command runs from a folder that is not the source tree, and writes only where it is told.

The new venv gets the wheel with ``--no-deps`` and a ``.pth`` line pointing at this
interpreter's site-packages for numpy, scipy, zenoh, ... (no download).  A path added by a
``.pth`` line does not have its own ``.pth`` files processed, so this checkout's editable
install is invisible there: the project comes from the wheel only, which the test asserts.

Every command runs with the foreign folder ``work`` as its working directory and without
``PYTHONPATH``; each test ends by listing ``work``: nothing but what the commands were told
to write.  This test process only observes (a status monitor of its own to know when a live
cluster is running); every command under test is a process of the wheel's venv.
"""

import argparse
import hashlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import sysconfig
import time
import zipfile

import pytest

from agents.brickside import BRICK_MODULES
from clusterspace.cli import build_parser
from clusterspace.up import StatusMonitor
from protocol.recording import read_recording
from tests.integration.conftest import Processes, free_port, wait_for_port
from tests.integration.test_cluster_processes import POSES
from tests.integration.test_gateway import free_udp_port

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow, pytest.mark.integration]

#: every command and subcommand of ``cluster``, and the test here that runs it from the wheel
_LIVE = "test_secure_up_with_watch_fault_record_and_plot"
_PROCESSES = "test_router_gateway_coordinator_agent_ev3fs_and_a_bundled_brick"
_OFFLINE = "test_keys_deploy_bundle_certs_and_the_coordinator_dry_run"
EXERCISED = {
    "router": _PROCESSES,
    "coordinator": _PROCESSES,  # and its --dry-run in _OFFLINE
    "agent": _PROCESSES,
    "up": _LIVE,
    "sim run": "test_sim_list_run_and_grid",
    "sim list": "test_sim_list_run_and_grid",
    "sim grid": "test_sim_list_run_and_grid",
    "sim ev3fs": _PROCESSES,
    "gateway": _PROCESSES,
    "bundle": _OFFLINE,  # and in _PROCESSES, whose brick runs it
    "deploy ev3": _OFFLINE,
    "keys new": _OFFLINE,
    "certs init": _OFFLINE,  # and in _LIVE, whose cluster uses them
    "certs acl": _OFFLINE,
    "fault set": _LIVE,
    "fault partition": _LIVE,
    "fault clear": _LIVE,
    "fault show": _LIVE,
    "formation set": _LIVE,
    "formation show": _LIVE,
    "watch": _LIVE,
    "record": _LIVE,
    "plot": _LIVE,
    "report": "test_report_thesis_writes_where_it_is_told",
    "bench": "test_bench_quick",
}


def _commands(parser, prefix=""):
    """Every leaf command of ``parser``: ``["router", ..., "sim run", ...]``."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += _commands(sub, prefix + name + " ") or [prefix + name]
    return found


def _env():
    """This process's environment without ``PYTHONPATH`` (the project from the wheel only)."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def _run(argv, cwd, timeout_s=300):
    """Run ``argv`` in ``cwd`` to completion; assert exit 0; return the CompletedProcess."""
    proc = subprocess.run(
        [str(a) for a in argv],
        cwd=str(cwd),
        env=_env(),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert proc.returncode == 0, (argv, proc.stdout[-2000:], proc.stderr[-3000:])
    return proc


def _listing(folder):
    """Sorted names of the entries of ``folder``."""
    return sorted(p.name for p in folder.iterdir())


def _poll(condition, timeout_s, what):
    """Return once ``condition()`` is true; AssertionError naming ``what`` after
    ``timeout_s`` seconds."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("%s: not within %.0f s" % (what, timeout_s))
        time.sleep(0.05)


class WheelProcesses(Processes):
    """tests/integration's :class:`Processes` (logs, SIGINT stop, cleanup), but each
    process is ``CLUSTER ARGS...`` of the wheel's venv, run in the foreign folder ``cwd``
    without ``PYTHONPATH``."""

    def __init__(self, log_dir, cluster, cwd):
        super().__init__(str(log_dir))
        self.cluster = cluster
        self.cwd = cwd

    def start(self, name, *args):
        return self.start_argv(name, [self.cluster, *args])

    def start_argv(self, name, argv):
        """Start ``argv`` as it is (e.g. a bundle run by the venv's python)."""
        log = open(os.path.join(self.log_dir, name + ".log"), "wb")
        proc = subprocess.Popen(
            [str(a) for a in argv],
            cwd=str(self.cwd),
            env=_env(),
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        proc.log_file = log
        proc.name = name
        self.procs.append(proc)
        return proc


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """``(python, cluster, site-packages)`` of a fresh venv with the wheel of this tree."""
    base = tmp_path_factory.mktemp("wheel")
    # the venv inside a git repository of its own, as a project's .venv often is: the
    # installed code is not that repository's
    _run(["git", "init", "-q", base], base)
    git_commit = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q"]
    _run(git_commit + ["--allow-empty", "-m", "a project that has a venv"], base)
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, ROOT], base)
    (wheel,) = dist.glob("clusterspace-*.whl")
    env_dir = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", env_dir], base)
    python = env_dir / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", python]
    _run(pip + ["install", "--no-deps", "--no-index", "-q", wheel], base)
    purelib = _run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base
    )
    site = pathlib.Path(purelib.stdout.strip())
    (site / "_dev_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(pip + ["check"], base)
    return python, env_dir / "bin" / "cluster", site


@pytest.fixture
def work(tmp_path):
    """The foreign folder the commands run in (empty; nothing of the source tree)."""
    folder = tmp_path / "work"
    folder.mkdir()
    return folder


def test_the_project_comes_from_the_wheel(venv, tmp_path):
    python, _, site = venv
    out = _run(
        [
            python,
            "-c",
            "import agents, coordinator, protocol, sim, clusterspace, clusterspace.bench\n"
            "for m in (agents, coordinator, protocol, sim, clusterspace, clusterspace.bench):\n"
            "    print(m.__file__)",
        ],
        tmp_path,
    )
    files = out.stdout.split()
    assert len(files) == 6
    for path in files:
        assert pathlib.Path(path).resolve().is_relative_to(site.resolve()), path
    # benchmarks/ (developer scripts) and tests/ are not shipped
    assert not (site / "benchmarks").exists() and not (site / "tests").exists()
    assert (site / "sim" / "scenarios" / "thesis" / "line-bafc-hold.toml").is_file()


def test_every_command_is_exercised_here(venv, work):
    _, cluster, _ = venv
    text = _run([cluster, "--help"], work).stdout
    assert "COMMAND" in text and "watch" in text
    assert sorted(_commands(build_parser())) == sorted(EXERCISED)
    names = {name for name in globals() if name.startswith("test_")}
    assert set(EXERCISED.values()) <= names
    assert _listing(work) == []


def test_sim_list_run_and_grid(venv, work):
    _, cluster, _ = venv
    listed = _run([cluster, "sim", "list"], work).stdout.splitlines()
    names = [line.split()[0] for line in listed]
    assert "thesis/line-bafc-hold" in names and "line-pd" in names

    run = _run(
        [
            cluster,
            "--log-level",
            "ERROR",
            "sim",
            "run",
            "thesis/line-bafc-hold",
            "--json",
            "--set",
            "duration_s=2",
            "--plot",
            "RUNFIGS",
            "--record",
            "RUN.mcap",
        ],
        work,
    )
    metrics = json.loads(run.stdout)
    assert metrics["scenario"] == "line-bafc-hold" and metrics["duration_s"] == 2.0
    assert any(m.kind == "status" for m in read_recording(work / "RUN.mcap"))
    pngs = sorted((work / "RUNFIGS").glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs), pngs

    # the smallest grid on the shipped default scenario: one cell of 2 simulated seconds
    grid = [cluster, "--log-level", "ERROR", "sim", "grid", "--controllers", "pd"]
    grid += ["--loss", "10", "--delay-ms", "50", "--duration", "2", "--settle", "0.5"]
    grid += ["--final-window", "0.5", "--workers", "1"]
    done = _run(grid + ["--json", "G.json", "--figures", "GFIGS", "--doc", "RES.md"], work)
    assert "[  1/1] pd" in done.stdout
    sweep = json.loads((work / "G.json").read_text())
    (cell,) = sweep["cells"]
    assert cell["completed"] and cell["loss"] == 0.1 and cell["delay_s"] == 0.05
    # installed code has no commit (not the one of the git repository around the venv)
    assert sweep["code"] == {"commit": None, "uncommitted": None}, sweep["code"]
    assert "## Lockstep sweep: loss and delay" in (work / "RES.md").read_text()
    assert _listing(work / "GFIGS") == ["heatmap-pd.png", "summary.png"]
    assert _listing(work) == ["G.json", "GFIGS", "RES.md", "RUN.mcap", "RUNFIGS"]


def test_report_thesis_writes_where_it_is_told(venv, work):
    _, cluster, _ = venv
    # shortened (--set duration_s=1 on every run): the full report takes minutes
    report = [cluster, "--log-level", "ERROR", "report", "thesis", "-o", "OUT.md"]
    _run(report + ["--figures", "FIGS", "--set", "duration_s=1"], work)
    text = (work / "OUT.md").read_text()
    assert "**Shortened**" in text and "](FIGS/line-bafc-hold.png)" in text
    assert (work / "FIGS" / "line-bafc-hold.png").stat().st_size > 10_000
    assert _listing(work) == ["FIGS", "OUT.md"]
    # by default: into the current folder, the figures next to the document
    _run([cluster, "--log-level", "ERROR", "report", "thesis", "--set", "duration_s=1"], work)
    text = (work / "thesis-reproduction.md").read_text()
    assert "](figures/line-bafc-hold.png)" in text
    assert (work / "figures" / "line-bafc-hold.png").stat().st_size > 10_000
    assert _listing(work) == ["FIGS", "OUT.md", "figures", "thesis-reproduction.md"]


def test_bench_quick(venv, work):
    _, cluster, _ = venv
    bench = _run([cluster, "--log-level", "ERROR", "bench", "--quick", "--json"], work)
    result = json.loads(bench.stdout)
    for key in (
        "machine",
        "controller_step_us",
        "loop_latency_ms",
        "sim_rtf",
        "plant_rtf",
        "irsim_rtf",
        "coordinator_tick_ms",
        "agent_tick_us",
        "agent_rss_mb",
    ):
        assert key in result, key
    for part in ("loop_latency_ms", "agent_rss_mb", "agent_tick_us", "sim_rtf"):
        assert "error" not in result[part], (part, result[part])
    assert _listing(work) == []


def test_keys_deploy_bundle_certs_and_the_coordinator_dry_run(venv, work):
    python, cluster, _ = venv
    printed = _run([cluster, "keys", "new", "-o", "keys", "r1", "r2"], work).stdout
    assert printed.split() == ["key:", "keys/r1.key", "key:", "keys/r2.key"]
    assert (work / "keys" / "r1.key").stat().st_mode & 0o777 == 0o600

    deploy = [cluster, "deploy", "ev3", "ev3-1.local", "--robot-id", "r1"]
    deploy += ["--gateway", "10.0.0.5:7448", "--keys", "keys", "--dry-run"]
    # without --bundle it builds one of its own: into a temporary file, not here
    lines = _run(deploy, work).stdout.splitlines()
    assert sum(1 for line in lines if line.startswith("[")) == 13
    assert any("ExecStart=" in line and "--link udp://10.0.0.5:7448" in line for line in lines)
    assert _listing(work) == ["keys"]

    assert _run([cluster, "bundle", "-o", "agent.pyz"], work).stdout.startswith("bundle: agent.pyz")
    with zipfile.ZipFile(str(work / "agent.pyz")) as z:
        files = [n for n in z.namelist() if not n.endswith("/")]
    assert sorted(files) == sorted(list(BRICK_MODULES) + ["__main__.py"])
    assert "--key-file" in _run([python, "-I", "agent.pyz", "--help"], work).stdout
    version = _run([python, "-I", "agent.pyz", "--version"], work).stdout
    assert version.startswith("clusterspace agent ")
    digest = hashlib.sha256((work / "agent.pyz").read_bytes()).hexdigest()
    assert digest in _run(deploy + ["--bundle", "agent.pyz"], work).stdout

    _run([cluster, "certs", "init", "certs", "--robots", "r1,r2"], work)
    for name in ("ca", "router", "coordinator", "gateway", "r1", "r2", "watch", "fault"):
        assert (work / "certs" / (name + ".pem")).is_file(), name
    acl = json.loads(_run([cluster, "certs", "acl", "certs", "--json"], work).stdout)
    assert acl["default_permission"] == "deny" and acl["rules"], acl

    dry = _run([cluster, "coordinator", "--dry-run", "--set", "controller=bafc"], work)
    assert "controller = 'bafc'" in dry.stdout.splitlines(), dry.stdout
    assert _listing(work) == ["agent.pyz", "certs", "keys"]


def test_secure_up_with_watch_fault_record_and_plot(venv, work, tmp_path):
    """``cluster up --secure`` with the certificates of the wheel's ``cluster certs init``;
    while it runs, ``watch``, ``fault set/partition/show/clear``, ``formation set/show`` and
    ``record`` against it as the tools' identities; then ``plot`` of the recording."""
    _, cluster, _ = venv
    _run([cluster, "certs", "init", "certs", "--robots", "r1,r2"], work)
    name = "wheelup"
    endpoint = "tls/127.0.0.1:%d" % free_port()
    tool = ["--router", endpoint, "--cluster", name, "--certs", "certs"]
    up_out = tmp_path / "up.out"
    with open(str(up_out), "wb") as out:
        up = subprocess.Popen(
            [str(a) for a in [cluster, "--log-level", "WARNING", "up", "--secure"]]
            + ["--certs", "certs", "--router", endpoint, "--cluster", name]
            + ["--duration", "15", "--log-dir", "logs", "--summary-json", "summary.json"]
            + ["--plot", "upfigs"],
            cwd=str(work),
            env=_env(),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    record = None
    try:
        _poll(lambda: " running " in up_out.read_text(), 30.0, "cluster up running")
        record = subprocess.Popen(
            [str(a) for a in [cluster, "record", "--duration", "3", *tool, "x.mcap"]],
            cwd=str(work),
            env=_env(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        snap = json.loads(_run([cluster, "watch", *tool, "--json", "--once"], work).stdout)
        assert snap["cluster"] == name and snap["mode"] == "running", snap
        assert all(snap["robots"][rid]["present"] for rid in ("r1", "r2")), snap

        fault = [cluster, "fault", *tool]
        out = _run(fault + ["set", "r1", "--delay", "10ms"], work).stdout
        assert "r1: both: delay 10 ms (confirmed" in out
        out = _run(fault + ["partition", "r2"], work).stdout
        assert "r2: both: partition (confirmed" in out
        robots = json.loads(_run(fault + ["show", "--json"], work).stdout)["robots"]
        assert robots["r1"]["fault"] == {"direction": "both", "delay_s": 0.01}, robots
        assert robots["r2"]["fault"] == {"direction": "both", "partition": True}, robots
        out = _run(fault + ["clear"], work).stdout
        assert "r1: clear (confirmed" in out and "r2: clear (confirmed" in out

        formation = [cluster, "formation"]  # as the operator identity (certs init's)
        out = _run(formation + ["set", "d_c=0.3", "--over", "2s", *tool], work).stdout
        assert "accepted: d_c=0.3 over 2 s" in out, out
        shown = json.loads(_run(formation + ["show", "--json", *tool], work).stdout)
        assert shown["ok"] and dict(zip(shown["names"], shown["targets"]))["d_c"] == 0.3

        rec_out, rec_err = record.communicate(timeout=60)
        assert record.returncode == 0, (rec_out, rec_err)
        assert up.wait(60) == 0, up_out.read_text()
    finally:
        for proc in (record, up):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    text = up_out.read_text()
    assert "final cluster errors" in text and "exited with code" not in text, text
    summary = json.loads((work / "summary.json").read_text())
    assert summary["ran"] is True and summary["modes"]["running"] > 0, summary
    assert _listing(work / "logs") == [
        "agent-r1.log",
        "agent-r2.log",
        "coordinator.log",
        "router.log",
    ]
    assert "zenoh router stopped" in (work / "logs" / "router.log").read_text()
    for f in ("paths", "errors"):
        assert "figure: upfigs/%s.png" % f in text, text
        assert (work / "upfigs" / (f + ".png")).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    assert rec_out.startswith("recorded x.mcap: ")
    topics = {m.topic for m in read_recording(work / "x.mcap")}
    for key in ("status", "robot/r1/state", "robot/r2/state", "robot/r1/cmd"):
        assert "cs/%s/%s" % (name, key) in topics, (key, sorted(topics))
    plotted = _run([cluster, "plot", "x.mcap", "-o", "figs"], work).stdout
    figures = ("paths", "cluster", "errors", "commands", "links")
    expected = ["figure: figs/%s.png" % f for f in figures]
    assert [line for line in plotted.splitlines() if line.startswith("figure: ")] == expected
    for f in figures:
        assert (work / "figs" / (f + ".png")).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f
    assert _listing(work) == ["certs", "figs", "logs", "summary.json", "upfigs", "x.mcap"]


def duty(work, rid, motor):
    """The duty cycle (%) an agent last wrote into the ev3fs tree ``work/fs/rid``."""
    path = work / "fs" / rid / "tacho-motor" / motor / "duty_cycle_sp"
    return int(path.read_text().strip() or 0)


def test_router_gateway_coordinator_agent_ev3fs_and_a_bundled_brick(venv, work, tmp_path):
    """A cluster of separate wheel processes, the EV3 way for r1: the bundle built by the
    wheel, on an ``ev3fs`` tree, over UDP through the gateway with a key of ``cluster keys
    new``; r2 a plain ``cluster agent`` over zenoh; each stopped by its signal, exit 0."""
    python, cluster, _ = venv
    name = "wheelgw"
    _run([cluster, "keys", "new", "-o", "keys", "r1"], work)
    _run([cluster, "bundle", "-o", "agent.pyz"], work)
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = WheelProcesses(logs, cluster, work)
    monitor = None
    try:
        port = free_port()
        endpoint = "tcp/127.0.0.1:%d" % port
        udp = "udp://127.0.0.1:%d" % free_udp_port()
        started = {
            "router": procs.start("router", "router", "--listen", endpoint),
            "ev3fs": procs.start("ev3fs", "sim", "ev3fs", "fs", "--robots", "r1,r2"),
        }
        wait_for_port(port)
        at = ["--router", endpoint, "--cluster", name]
        started["gateway"] = procs.start(
            "gateway", "gateway", "--listen", udp, "--keys", "keys", *at
        )
        started["coordinator"] = procs.start("coordinator", "coordinator", *at)
        started["agent"] = procs.start(
            "agent-r2",
            "agent",
            "--robot-id",
            "r2",
            *at,
            "--backend",
            "sim",
            "--set",
            "initial_pose=%r,%r,%r" % POSES["r2"],
        )
        motor = work / "fs" / "r1" / "tacho-motor" / "motor1" / "speed"
        _poll(motor.exists, 20.0, "the ev3fs tree of r1")
        started["brick"] = procs.start_argv(
            "brick-r1",
            [python, "-I", "agent.pyz", "--robot-id", "r1", "--link", udp]
            + ["--key-file", "keys/r1.key", "--sysfs-root", "fs/r1"]
            + ["--set", "initial_pose=%r,%r,%r" % POSES["r1"]],
        )
        monitor = StatusMonitor(endpoint, name)
        _poll(
            lambda: monitor.latest() is not None and monitor.latest().mode == "running",
            40.0,
            "the coordinator running with both robots",
        )
        snap = json.loads(_run([cluster, "watch", *at, "--json", "--once"], work).stdout)
        assert snap["mode"] == "running", snap
        for rid in ("r1", "r2"):
            robot = snap["robots"][rid]
            assert robot["present"] and robot["rate_hz"] > 10.0, (rid, robot)
        # the brick drives the motors of its tree (the formation moves along the line)
        _poll(lambda: duty(work, "r1", "motor0") != 0, 5.0, "a duty cycle on r1's motor")
        monitor.close()
        monitor = None
        codes = {
            "brick": procs.stop(started["brick"], signal.SIGTERM),  # as systemd stops it
            "agent": procs.stop(started["agent"]),
            "coordinator": procs.stop(started["coordinator"]),
            "gateway": procs.stop(started["gateway"]),
            "ev3fs": procs.stop(started["ev3fs"]),
            "router": procs.stop(started["router"]),
        }
        assert codes == dict.fromkeys(codes, 0), codes
    finally:
        if monitor is not None:
            monitor.close()
        procs.cleanup()
    assert "gateway stopped" in procs.log("gateway")
    assert duty(work, "r1", "motor0") == 0 and duty(work, "r1", "motor1") == 0
    assert _listing(work) == ["agent.pyz", "fs", "keys"]
