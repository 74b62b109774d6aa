"""Every long-running ``cluster`` process starts, fails and stops cleanly (issue 16), as real
processes: without a router the agent and the coordinator say "waiting for the router at
..." and obey SIGINT, SIGTERM and SIGHUP within 2 s (the agent's motors stopped); a bad
configuration exits non-zero at once naming its key; an early Ctrl-C exits 130 without a
traceback; ``cluster record`` leaves a finished MCAP file whichever signal ends it."""

import os
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from tests.agents.test_ev3dev_backend import attr, make_tree, put
from tests.integration.conftest import free_port

pytestmark = pytest.mark.integration

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
WAITING = "waiting for the router at"
#: a stopped service ends within this many seconds of the signal (issue 16)
STOP_BOUND_S = 2.0
#: interpreter start-up plus the imports (numpy, zenoh) on a loaded 2-core machine: the
#: bound on seeing the waiting line after spawning; the line itself is due 0.5 s after the
#: session starts opening (protocol.zenoh_link.WAITING_NOTICE_S, checked in-process below)
STARTUP_BOUND_S = 15.0
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _default_sigint():
    # a child of a background shell job inherits SIGINT ignored; a terminal's user has it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def spawn(args, log_path, prefix=(sys.executable, "-m", "clusterspace")):
    """Start ``cluster ARGS`` in its own process group, stdout and stderr into
    ``log_path``; return the Popen (with ``.log_path``)."""
    log = open(log_path, "wb")
    proc = subprocess.Popen(
        [*prefix, *map(str, args)],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=ROOT,
        start_new_session=True,
        preexec_fn=_default_sigint,
    )
    log.close()
    proc.log_path = log_path
    return proc


@pytest.fixture
def spawned():
    """Collects spawned processes and kills each process group that is still alive."""
    procs = []
    yield procs
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def text(proc):
    with open(proc.log_path, encoding="utf-8", errors="replace") as fh:
        return fh.read()


def wait_for_text(proc, needle, timeout_s):
    """Poll ``proc``'s log until it contains ``needle``; AssertionError after
    ``timeout_s`` or if the process exits first."""
    deadline = time.monotonic() + timeout_s
    while needle not in text(proc):
        if proc.poll() is not None:
            raise AssertionError("exited %s before %r:\n%s" % (proc.returncode, needle, text(proc)))
        if time.monotonic() > deadline:
            raise AssertionError("no %r after %.0f s:\n%s" % (needle, timeout_s, text(proc)))
        time.sleep(0.02)


def stop_within(proc, sig, bound_s=STOP_BOUND_S):
    """Send ``sig``; return the exit code, AssertionError unless it exits within
    ``bound_s``."""
    start = time.monotonic()
    proc.send_signal(sig)
    try:
        code = proc.wait(bound_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(
            "still running %.1f s after %s:\n%s" % (bound_s, sig.name, text(proc))
        ) from None
    assert time.monotonic() - start < bound_s
    return code


def closed_port_endpoint():
    return "tcp/127.0.0.1:%d" % free_port()


def waits_then_stops(proc, router, sig):
    """``proc`` says it waits for ``router``, then ``sig`` stops it cleanly (exit 0, no
    traceback) within the bound of :func:`stop_within`."""
    wait_for_text(proc, "%s %s" % (WAITING, router), STARTUP_BOUND_S)
    assert stop_within(proc, sig) == 0, text(proc)
    assert "Traceback" not in text(proc)


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_coordinator_without_router_waits_and_stops_on_signal(tmp_path, spawned, sig):
    router = closed_port_endpoint()
    proc = spawn(["coordinator", "--robots", "r1,r2", "--router", router], tmp_path / "c.log")
    spawned.append(proc)
    waits_then_stops(proc, router, sig)


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_agent_without_router_waits_with_motors_stopped_and_stops_on_signal(tmp_path, spawned, sig):
    root, motors = make_tree(tmp_path)
    for port in ("outB", "outC"):  # as a crashed earlier run left them: driving
        put(motors[port], "duty_cycle_sp", 60)
        put(motors[port], "command", "run-direct")
    router = closed_port_endpoint()
    args = ["agent", "--robot-id", "r1", "--backend", "ev3dev", "--router", router]
    args += ["--set", "sysfs_root=%s" % root]
    proc = spawn(args, tmp_path / "a.log")
    spawned.append(proc)
    wait_for_text(proc, "%s %s" % (WAITING, router), STARTUP_BOUND_S)
    for port in ("outB", "outC"):  # stopped while it waits
        assert attr(motors[port], "duty_cycle_sp") == "0"
        assert attr(motors[port], "command") == "stop"
    assert stop_within(proc, sig) == 0, text(proc)
    assert "motors off" in text(proc)
    assert "Traceback" not in text(proc)
    for port in ("outB", "outC"):
        assert attr(motors[port], "duty_cycle_sp") == "0"


def test_open_session_says_waiting_within_a_second_and_obeys_its_stop_flag(caplog):
    import threading

    from protocol.zenoh_link import ConnectCancelled, make_config, open_session

    router = closed_port_endpoint()
    flag = threading.Event()
    caplog.set_level("WARNING", logger="protocol.zenoh_link")
    timer = threading.Timer(1.0, flag.set)
    start = time.monotonic()
    timer.start()
    try:
        with pytest.raises(ConnectCancelled, match=router):
            open_session(make_config("client", connect=[router]), stop=flag.is_set, endpoint=router)
    finally:
        timer.cancel()
    assert time.monotonic() - start < 1.5  # the stop at 1.0 s is noticed within STOP_POLL_S
    (record,) = [r for r in caplog.records if WAITING in r.getMessage()]
    assert record.getMessage() == "%s %s ..." % (WAITING, router)
    assert record.created - start_wall(start) < 1.0


def start_wall(monotonic_s):
    """The wall-clock time (``time.time()``) that was ``monotonic_s`` on the monotonic clock."""
    return time.time() - (time.monotonic() - monotonic_s)


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, key",
    [
        (["coordinator", "--set", "controller.foo=1"], "foo"),
        (["coordinator", "--set", "controller.horizon=-3"], "horizon"),
        (["coordinator", "--set", "controller.actuation=torque"], "controller.actuation"),
        (["coordinator", "--set", "control_period_s=-1"], "control_period_s"),
        (["agent", "--robot-id", "r1", "--set", "foo=1"], "foo"),
        (["agent", "--robot-id", "r1", "--set", "control_period_s=-1"], "control_period_s"),
        (["gateway", "--keys", ".", "--listen", "udp://nowhere"], "--listen"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_a_configuration_error_exits_at_once_naming_its_key(tmp_path, spawned, args, key):
    router = closed_port_endpoint()  # nothing listens: the error must come first
    proc = spawn(args + ["--router", router], tmp_path / "p.log")
    spawned.append(proc)
    start = time.monotonic()
    try:
        code = proc.wait(STARTUP_BOUND_S)
    except subprocess.TimeoutExpired:
        raise AssertionError("still running:\n%s" % text(proc)) from None
    out = text(proc)
    assert code == 2, out
    assert key in out and "error" in out, out
    assert "Traceback" not in out and WAITING not in out, out
    assert len(out.strip().splitlines()) == 1, out
    assert time.monotonic() - start < STARTUP_BOUND_S


def interpreter_startup_s():
    """Seconds a bare ``python -c pass`` takes here now: before that, a Ctrl-C lands in
    the interpreter's own start-up, which no program can catch."""
    start = time.monotonic()
    subprocess.run([sys.executable, "-S", "-c", "pass"], check=True)
    return time.monotonic() - start


@pytest.mark.slow
@pytest.mark.parametrize(
    "prefix",
    [
        (sys.executable, "-m", "clusterspace"),
        # what the console script ``cluster`` runs
        (sys.executable, "-c", "import sys; from clusterspace.cli import main; sys.exit(main())"),
    ],
    ids=["python-m", "console-script"],
)
def test_an_early_ctrl_c_exits_130_quietly(tmp_path, spawned, prefix):
    router = closed_port_endpoint()
    codes = []
    for i, delay_s in enumerate((0.05, 0.1, 0.15, 0.2)):
        proc = spawn(
            ["agent", "--robot-id", "r1", "--router", router],
            tmp_path / ("%d.log" % i),
            prefix=prefix,
        )
        spawned.append(proc)
        time.sleep(interpreter_startup_s() + delay_s)
        proc.send_signal(signal.SIGINT)
        try:
            codes.append(proc.wait(10.0))
        except subprocess.TimeoutExpired:
            raise AssertionError("ignored an early SIGINT:\n%s" % text(proc)) from None
        assert "Traceback" not in text(proc), text(proc)
        assert "KeyboardInterrupt" not in text(proc), text(proc)
    # 130 while importing; 0 (a clean stop) once the stop flag is installed; -SIGINT when
    # the signal beat the interpreter's own handler (a loaded machine: the calibration above
    # runs without site) - killed by SIGINT, which a shell reports as 130, silently
    assert set(codes) <= {130, 0, -signal.SIGINT}, codes
    assert 130 in codes, codes


def wait_for_port(port, timeout_s):
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            sock.settimeout(0.2)
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError("no router on port %d after %.0f s" % (port, timeout_s))


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_record_leaves_a_finished_mcap_file_on_every_signal(tmp_path, spawned, sig):
    port = free_port()
    router = "tcp/127.0.0.1:%d" % port
    spawned.append(spawn(["router", "--listen", router], tmp_path / "router.log"))
    wait_for_port(port, STARTUP_BOUND_S)
    path = tmp_path / "run.mcap"
    proc = spawn(["record", str(path), "--router", router], tmp_path / "record.log")
    spawned.append(proc)
    wait_for_text(proc, "recording cluster", STARTUP_BOUND_S)
    assert stop_within(proc, sig) == 0, text(proc)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None, "the file was not closed"
        assert reader.get_header() is not None


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_gateway_without_router_waits_and_stops_on_signal(tmp_path, spawned, sig):
    from clusterspace.linkkeys import new_keys

    new_keys(["r1"], str(tmp_path / "keys"))
    router = closed_port_endpoint()
    args = ["gateway", "--keys", tmp_path / "keys", "--router", router]
    args += ["--listen", "udp://127.0.0.1:%d" % free_port()]
    proc = spawn(args, tmp_path / "g.log")
    spawned.append(proc)
    waits_then_stops(proc, router, sig)


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_router_and_watch_stop_on_signal(tmp_path, spawned, sig):
    port = free_port()
    router = "tcp/127.0.0.1:%d" % port
    proc = spawn(["router", "--listen", router], tmp_path / "router.log")
    spawned.append(proc)
    wait_for_port(port, STARTUP_BOUND_S)
    watch = spawn(["watch", "--json", "--router", router], tmp_path / "watch.log")
    spawned.append(watch)
    wait_for_text(watch, '"cluster"', STARTUP_BOUND_S)
    assert stop_within(watch, sig) == 0, text(watch)
    assert stop_within(proc, sig) == 0, text(proc)
    assert "zenoh router stopped" in text(proc)


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_watch_stopped_while_connecting_exits_at_once(tmp_path, spawned, sig):
    # no router: watch gives up after 3 s; a signal before that ends it at once, cleanly
    proc = spawn(
        ["--log-level", "DEBUG", "watch", "--router", closed_port_endpoint()],
        tmp_path / "w.log",
    )
    spawned.append(proc)
    wait_for_text(proc, "opening a zenoh session to", STARTUP_BOUND_S)
    assert stop_within(proc, sig, bound_s=1.0) == 0, text(proc)
    assert "Traceback" not in text(proc)
