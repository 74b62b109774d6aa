"""``cluster up`` under signals, busy ports, bad durations and failing children.

Every test runs the real supervisor and its real children on a free loopback port;
the processes of one cluster are found by that port in their command lines (it is in
every child's ``--router``/``--listen``), and anything left is killed in the
finalizer, so a failing test leaves nothing behind.
"""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import free_port, wait_for_port
from tests.integration.test_cluster_up import processes_mentioning

pytestmark = pytest.mark.integration

RUNNING_TIMEOUT_S = 60.0  # generous: seven helpers share two cores
EXIT_TIMEOUT_S = 30.0  # the supervisor stops its children one by one, 5 s grace each


def _kill_all(text):
    """SIGKILL every process whose command line contains ``text``."""
    for pid, _cmdline in processes_mentioning(text):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


class Up:
    """One ``cluster up`` process (its own session) with its output in a file."""

    def __init__(self, tmp_path, *extra):
        self.port = free_port()
        self.endpoint = "tcp/127.0.0.1:%d" % self.port
        self.out_path = tmp_path / ("up-%d.out" % self.port)
        self._out = open(str(self.out_path), "wb")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "clusterspace",
                "--log-level",
                "WARNING",
                "up",
                "--router",
                self.endpoint,
                "--cluster",
                "sig%d" % self.port,
                *extra,
            ],
            stdin=subprocess.DEVNULL,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            cwd=str(tmp_path),
            start_new_session=True,
        )

    def output(self):
        return self.out_path.read_text(errors="replace")

    def wait_running(self):
        """Wait until the status line shows the coordinator ``running`` (and every
        child is up: the cluster's router, coordinator and two agents)."""
        deadline = time.monotonic() + RUNNING_TIMEOUT_S
        while time.monotonic() < deadline:
            if " running " in self.output():
                return
            assert self.proc.poll() is None, self.output()
            time.sleep(0.1)
        raise AssertionError("cluster up never reported running:\n" + self.output())

    def close(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self._out.close()
        _kill_all(self.endpoint)


@pytest.fixture
def start_up(tmp_path):
    """``start_up(*args)`` starts ``cluster up --router <free port> ARGS``; every one is
    killed (with what is left of its cluster) at the end."""
    started = []

    def start(*extra):
        up = Up(tmp_path, *extra)
        started.append(up)
        return up

    yield start
    for up in started:
        up.close()


@pytest.fixture
def spare_port():
    """A free loopback TCP port; whatever process mentions it is killed at the end (a
    `cluster up` that should have refused to start but did leaves nothing)."""
    port = free_port()
    yield port
    _kill_all("127.0.0.1:%d" % port)


def leftovers_after(text, window_s):
    """Poll for ``window_s`` seconds until no process mentions ``text``; return the
    ones still alive at the end (a list of ``(pid, cmdline)``)."""
    deadline = time.monotonic() + window_s
    while True:
        left = processes_mentioning(text)
        if not left or time.monotonic() >= deadline:
            return left
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP", "SIGKILL"])
def test_no_process_of_the_cluster_is_left_a_second_after_cluster_up_is_gone(start_up, sig):
    up = start_up()
    up.wait_running()
    children = processes_mentioning(up.endpoint)
    # router, coordinator, two agents (and the supervisor itself)
    assert len(children) >= 5, children
    up.proc.send_signal(getattr(signal, sig))
    code = up.proc.wait(EXIT_TIMEOUT_S)
    left = leftovers_after(up.endpoint, 1.0)
    assert left == [], (sig, left, up.output())
    if sig == "SIGKILL":
        assert code == -signal.SIGKILL
    else:
        # stopped by the user once it ran: the summary, and success
        assert code == 0, up.output()
        assert "final cluster errors" in up.output()


def _time_up_against_busy_port(tmp_path, port):
    """Run ``cluster up`` on the busy ``port``; return ``(exit code, output, seconds,
    seconds of the same command's start-up alone)``."""
    base = [sys.executable, "-m", "clusterspace", "up", "--router", "tcp/127.0.0.1:%d" % port]
    # the command's own start-up (imports, argument parsing): a refused duration
    t0 = time.monotonic()
    subprocess.run(base + ["--duration=-1"], capture_output=True, timeout=30, cwd=str(tmp_path))
    startup_s = time.monotonic() - t0
    t0 = time.monotonic()
    proc = subprocess.run(
        base + ["--duration", "5"],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=str(tmp_path),
    )
    return proc.returncode, proc.stdout + proc.stderr, time.monotonic() - t0, startup_s


def _assert_refused_for_busy_port(tmp_path, port):
    code, out, elapsed_s, startup_s = _time_up_against_busy_port(tmp_path, port)
    assert code != 0, out
    assert "port %d on 127.0.0.1 is already in use" % port in out, out
    assert "--router tcp/127.0.0.1:PORT" in out, out
    assert "Traceback" not in out
    # within a second of its own start-up (config checks and the bind test); the
    # start-up itself is measured, since a loaded machine can make it slow
    assert elapsed_s < startup_s + 1.0, (elapsed_s, startup_s)
    # nothing was started: no process carries the busy port besides the holder
    return out


def test_cluster_up_refuses_a_port_a_plain_tcp_server_listens_on(tmp_path, spare_port):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
        server.bind(("127.0.0.1", spare_port))
        server.listen(1)
        port = spare_port
        _assert_refused_for_busy_port(tmp_path, port)
        assert processes_mentioning("127.0.0.1:%d" % port) == []


def test_cluster_up_and_cluster_router_refuse_a_port_a_zenoh_router_listens_on(tmp_path, processes):
    port = free_port()
    holder = processes.start("router", "router", "--listen", "tcp/127.0.0.1:%d" % port)
    wait_for_port(port)
    _assert_refused_for_busy_port(tmp_path, port)
    # only the holder mentions the port: the refused `cluster up` started nothing
    assert [pid for pid, _ in processes_mentioning("127.0.0.1:%d" % port)] == [holder.pid]
    second = subprocess.run(
        [sys.executable, "-m", "clusterspace", "router", "--listen", "tcp/127.0.0.1:%d" % port],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert second.returncode != 0
    assert "port %d on 127.0.0.1 is already in use" % port in second.stderr, second.stderr
    assert "--listen tcp/127.0.0.1:PORT" in second.stderr
    assert holder.poll() is None  # the router that was there keeps running


def test_cluster_gateway_refuses_a_busy_udp_port(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "clusterspace",
                "gateway",
                "--listen",
                "udp://127.0.0.1:%d" % port,
                "--keys",
                str(tmp_path),
                "--router",
                "tcp/127.0.0.1:%d" % free_port(),
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert proc.returncode != 0
    assert "udp port %d on 127.0.0.1 is already in use" % port in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("duration", ["-5", "0", "nan", "inf", "-inf", "soon"])
def test_cluster_up_refuses_a_duration_that_is_not_finite_and_positive(
    tmp_path, duration, spare_port
):
    port = spare_port
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "clusterspace",
            "up",
            "--router",
            "tcp/127.0.0.1:%d" % port,
            "--duration=" + duration,
        ],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=str(tmp_path),
    )
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(lines) == 1 and "--duration" in lines[0], proc.stderr
    assert "finite number of seconds > 0" in lines[0]
    assert processes_mentioning("127.0.0.1:%d" % port) == []


def test_cluster_up_with_a_bad_gain_exits_non_zero_at_once_naming_it(tmp_path, spare_port):
    port = spare_port
    t0 = time.monotonic()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "clusterspace",
            "up",
            "--router",
            "tcp/127.0.0.1:%d" % port,
            "--duration",
            "5",
            "--coordinator-set",
            "controller.foo=1",
        ],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=str(tmp_path),
    )
    elapsed_s = time.monotonic() - t0
    assert proc.returncode != 0
    assert "'foo'" in proc.stderr, proc.stderr
    assert elapsed_s < 3.0
    assert processes_mentioning("127.0.0.1:%d" % port) == []


@pytest.mark.slow
def test_a_child_that_fails_at_start_fails_cluster_up_with_its_last_log_lines(start_up):
    # the agents accept the setting, then cannot read the file: exit 2 right away
    up = start_up("--duration", "20", "--agent-set", "plant_file=/nonexistent/plant.toml")
    t0 = time.monotonic()
    code = up.proc.wait(EXIT_TIMEOUT_S)
    out = up.output()
    assert code == 1, out
    assert time.monotonic() - t0 < 15.0, out  # not the 20 s asked for
    assert "agent r1 exited early (code 2)" in out
    # the failed child's own last lines, and where all the logs are kept
    assert "| cluster agent: error: cannot read plant file /nonexistent/plant.toml" in out
    assert "the cluster never ran" in out
    logs = [line for line in out.splitlines() if "the logs of every process are in" in line]
    assert len(logs) == 1, out
    folder = logs[0].rsplit(" ", 1)[1]
    assert os.path.isfile(os.path.join(folder, "agent-r1.log"))
    assert os.path.isfile(os.path.join(folder, "router.log"))
    assert leftovers_after(up.endpoint, 1.0) == []


@pytest.mark.slow
def test_a_signal_before_the_cluster_runs_exits_130(start_up):
    up = start_up()
    # as soon as the supervisor prints its first status line, before `running`
    deadline = time.monotonic() + RUNNING_TIMEOUT_S
    while "waiting for the coordinator" not in up.output():
        assert time.monotonic() < deadline and up.proc.poll() is None, up.output()
        time.sleep(0.02)
    if " running " in up.output():
        pytest.fail("the cluster ran before the test could interrupt it:\n" + up.output())
    up.proc.send_signal(signal.SIGINT)
    assert up.proc.wait(EXIT_TIMEOUT_S) == 130, up.output()
    assert "the cluster never ran" in up.output()
    assert leftovers_after(up.endpoint, 1.0) == []


_LIFELINE_CHILD = """
import os, signal, sys, time
from clusterspace import lifeline
signal.signal(signal.SIGTERM, lambda *a: (print("SIGTERM", flush=True), sys.exit(7)))
thread = lifeline.watch(hard_exit_s=float(sys.argv[1]))
print("watching" if thread else "not watching", lifeline.ENV in os.environ, flush=True)
if sys.argv[2] == "deaf":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
time.sleep(30)
"""


def _lifeline_child(env, fds, *args):
    return subprocess.Popen(
        [sys.executable, "-c", _LIFELINE_CHILD, *args],
        env=env,
        pass_fds=fds,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


@pytest.mark.parametrize("how", ["close", "kill"])
def test_a_lifeline_child_gets_sigterm_when_the_write_end_goes(how):
    from clusterspace import lifeline

    read_fd, write_fd = lifeline.open_lifeline()
    holder = None
    try:
        env = lifeline.child_env(os.environ, read_fd)
        child = _lifeline_child(env, (read_fd,), "10", "obeys")
        try:
            # the variable is consumed: the child's own children do not inherit it
            assert child.stdout.readline().split() == ["watching", "False"]
            if how == "kill":  # the write end held by a process that is SIGKILLed
                holder = subprocess.Popen(
                    [sys.executable, "-c", "import time; time.sleep(30)"], pass_fds=(write_fd,)
                )
            os.close(write_fd)
            write_fd = None
            t0 = time.monotonic()
            if holder is not None:
                time.sleep(0.3)
                assert child.poll() is None  # a live holder keeps the lifeline up
                t0 = time.monotonic()
                holder.kill()
            assert child.wait(5.0) == 7
            assert time.monotonic() - t0 < 1.0
            assert child.stdout.read().split() == ["SIGTERM"]
        finally:
            child.kill()
            child.wait()
            child.stdout.close()
    finally:
        os.close(read_fd)
        if write_fd is not None:
            os.close(write_fd)
        if holder is not None:
            holder.kill()
            holder.wait()


def test_a_lifeline_child_that_ignores_sigterm_is_killed_after_the_hard_exit_delay():
    from clusterspace import lifeline

    read_fd, write_fd = lifeline.open_lifeline()
    child = _lifeline_child(lifeline.child_env(os.environ, read_fd), (read_fd,), "0.5", "deaf")
    try:
        assert child.stdout.readline().split() == ["watching", "False"]
        os.close(read_fd)
        os.close(write_fd)
        assert child.wait(5.0) == -signal.SIGKILL
    finally:
        child.kill()
        child.wait()
        child.stdout.close()


def test_a_stale_lifeline_variable_is_ignored():
    from clusterspace import lifeline

    with open(os.devnull) as not_a_pipe:  # an open descriptor, but not a pipe
        for value in (str(not_a_pipe.fileno()), "999", "x"):
            environ = {lifeline.ENV: value}
            assert lifeline.watch(environ) is None
            assert environ == {}
    assert lifeline.watch({}) is None


@pytest.mark.slow
def test_a_run_whose_coordinator_never_runs_exits_1(start_up):
    # the coordinator waits for a robot no agent is: it never reaches `running`
    up = start_up("--duration", "3", "--coordinator-set", "robots=r1,r9")
    code = up.proc.wait(EXIT_TIMEOUT_S)
    out = up.output()
    assert code == 1, out
    assert "the cluster never ran" in out
    assert "the logs of every process are in" in out
    assert leftovers_after(up.endpoint, 1.0) == []
