"""``cluster up``: router + coordinator + N simulated agents as separate processes.

Children are started with ``subprocess`` (fork+exec of a fresh interpreter, which is
the ``spawn`` start method: no zenoh session is ever inherited) in their own
session, so a terminal Ctrl-C reaches only this supervisor, which then stops them in
order: coordinator (commands the robots to stop), agents (motors off), router.
Anything still alive after a grace period is killed; nothing is left behind.

While running it subscribes to the cluster's ``status`` key, prints one line per
second, keeps the status history, and at the end returns it for the summary and
figures.
"""

import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from clusterspace.certs import FAULT_TOOL, check_tls_endpoints, zenoh_security
from protocol import codec, keys
from protocol.errors import DecodeError, LinkError
from protocol.zenoh_link import make_config, open_session

log = logging.getLogger(__name__)

GRACE_S = 5.0


def endpoint_host_port(endpoint):
    """Split ``tcp/HOST:PORT`` into ``(host, port)`` (raises ValueError)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not host or not port.isdigit():
        raise ValueError("endpoint %r is not of the form tcp/HOST:PORT" % (endpoint,))
    return host.strip("[]"), int(port)


def wait_for_port(host, port, timeout_s):
    """Return True once a TCP connection to host:port succeeds within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class Child:
    """One supervised process."""

    def __init__(self, name, argv, log_path=None):
        self.name = name
        self.argv = argv
        out = open(log_path, "wb") if log_path else subprocess.DEVNULL
        self._out = out
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
        )

    def alive(self):
        return self.proc.poll() is None

    def stop(self, grace_s=GRACE_S):
        """SIGINT, wait, then SIGKILL.  Returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.1f s: killing it", self.name, grace_s)
                self.proc.kill()
                self.proc.wait()
        if self._out is not subprocess.DEVNULL:
            self._out.close()
        return self.proc.returncode


def cli_argv(*args):
    """argv that runs ``cluster ARGS...`` with this interpreter."""
    return [sys.executable, "-m", "clusterspace"] + [str(a) for a in args]


def sim_agent_args(robot_id, router, cluster, pose, sets=(), secure=()):
    """``cluster`` arguments (no interpreter: see :func:`cli_argv`) of one simulated agent.

    ``robot_id`` the agent's id, ``router`` its zenoh endpoint (``tcp/HOST:PORT`` or
    ``tls/...``), ``cluster`` the cluster name, ``pose`` its start pose ``(x_m, y_m,
    theta_rad)`` (written as floats in ``--set initial_pose=``), ``sets`` further
    ``key=value`` settings (each one ``--set``, after the pose), ``secure`` extra
    arguments such as ``["--certs", DIR]`` (before the settings).  Returns a list of
    str: ``["agent", "--robot-id", ID, "--router", ..., "--backend", "sim", ...]``.
    """
    args = [
        "agent",
        "--robot-id",
        robot_id,
        "--router",
        router,
        "--cluster",
        cluster,
        "--backend",
        "sim",
        "--set",
        "initial_pose=%r,%r,%r" % tuple(float(p) for p in pose),
    ] + list(secure)
    for kv in sets:
        args += ["--set", kv]
    return args


def coordinator_args(router, cluster, robots=None, sets=(), secure=()):
    """``cluster`` arguments (no interpreter: see :func:`cli_argv`) of the coordinator.

    ``router`` the zenoh endpoint, ``cluster`` the cluster name, ``robots`` the robot
    ids it drives (an iterable of str, written as one ``--robots a,b``; None: the
    coordinator's default), ``secure`` extra arguments such as ``["--certs", DIR]``,
    ``sets`` ``key=value`` settings (each one ``--set``, last).  Returns a list of str.
    """
    args = ["coordinator", "--router", router, "--cluster", cluster]
    if robots is not None:
        args += ["--robots", ",".join(robots)]
    args += list(secure)
    for kv in sets:
        args += ["--set", kv]
    return args


class StatusMonitor:
    """Collects decoded ``status`` messages of one cluster (thread-safe)."""

    def __init__(self, router, cluster, zenoh_extra=None):
        self.session = open_session(make_config("client", connect=[router], extra=zenoh_extra))
        self._lock = threading.Lock()
        self.history = []  # (local receive time s, Status)
        self.rejected = 0
        self._sub = self.session.declare_subscriber(keys.status_key(cluster), self._on_status)

    def _on_status(self, sample):
        try:
            msg = codec.decode(sample.payload.to_bytes(), expected_kind="status")
        except DecodeError:
            self.rejected += 1
            return
        with self._lock:
            self.history.append((time.monotonic(), msg))

    def latest(self):
        with self._lock:
            return self.history[-1][1] if self.history else None

    def snapshot(self):
        with self._lock:
            return list(self.history)

    def close(self):
        try:
            self.session.close()
        except Exception as exc:  # noqa: BLE001 - closing must never raise
            log.debug("closing status monitor: %s", exc)


def status_line(msg, elapsed_s):
    """One human line for a status message."""
    if msg is None:
        return "%6.1f s  waiting for the coordinator..." % elapsed_s
    errs = "  ".join("e_%s=%+.3f" % (n, e) for n, e in zip(msg.names, msg.error))
    flags = []
    for rid in sorted(msg.robots):
        entry = msg.robots[rid]
        f = ",".join(entry.get("flags", [])) or "-"
        flags.append("%s[%s age=%.0fms]" % (rid, f, 1000.0 * min(entry.get("age_s", 0.0), 99)))
    return "%6.1f s  %-8s %s  %s" % (elapsed_s, msg.mode, errs, " ".join(flags))


def _send_fault(session, cluster, robot_id, spec):
    """Publish one ``fault`` frame (what ``cluster fault set`` sends) on ``session``."""
    from clusterspace.faultspec import put_fault

    try:
        put_fault(session, cluster, robot_id, spec)
    except Exception as exc:  # noqa: BLE001 - zenoh errors: reported, the run goes on
        log.warning("could not send the fault for %s: %s", robot_id, exc)


def default_poses(n):
    """Start poses for ``n`` robots: the thesis's two-robot line experiment first."""
    thesis = [(0.2, 0.0, math.pi / 2), (0.0, 0.0, math.pi / 2)]
    poses = thesis[:n]
    for i in range(len(poses), n):
        poses.append((0.2 * i, -0.2, math.pi / 2))
    return poses


def run_up(
    router,
    cluster,
    robots,
    duration_s,
    stop,
    log_dir=None,
    coordinator_set=(),
    agent_set=(),
    print_fn=print,
    wait_s=20.0,
    robot_set=None,
    faults=(),
    certs=None,
):
    """Start router, coordinator and agents; supervise; return the status history.

    ``robots`` is a list of ``(robot_id, (x_m, y_m, theta_rad))``; ``duration_s`` None
    runs until ``stop()``; ``coordinator_set``/``agent_set`` are extra ``key=value``
    settings, ``robot_set`` maps a robot id to settings of that agent only.  ``faults``
    (:class:`clusterspace.uplan.ScheduledFault`) are sent as ``fault`` frames, each
    ``at_s`` after the coordinator first reports ``running`` (the agents clear a timed
    one themselves).  ``certs`` a folder of ``cluster certs init`` (None: plain tcp): then
    ``router`` is ``tls/...``, every child gets ``--certs``, the router enforces the ACL,
    the status monitor is the ``watch`` identity and faults are sent as ``fault``.
    Raises LinkError if the router does not come up.
    """
    host, port = endpoint_host_port(router)
    secure = ["--certs", certs] if certs else []
    if certs:
        check_tls_endpoints([router])
    if log_dir:
        os.makedirs(log_dir, exist_ok=True)

    def log_path(name):
        return os.path.join(log_dir, name + ".log") if log_dir else None

    children = []
    monitor = fault_session = None
    try:
        router_args = ["router", "--listen", router]
        if certs:
            router_args += ["--cluster", cluster] + secure
        children.append(Child("router", cli_argv(*router_args), log_path("router")))
        if not wait_for_port(host, port, wait_s):
            raise LinkError("the zenoh router did not start listening on %s" % router)
        coord_args = coordinator_args(
            router, cluster, [rid for rid, _ in robots], coordinator_set, secure
        )
        children.append(Child("coordinator", cli_argv(*coord_args), log_path("coordinator")))
        for rid, pose in robots:
            sets = list(agent_set) + list((robot_set or {}).get(rid, ()))
            args = sim_agent_args(rid, router, cluster, pose, sets, secure)
            children.append(Child("agent " + rid, cli_argv(*args), log_path("agent-" + rid)))
        monitor = StatusMonitor(router, cluster, zenoh_extra=zenoh_security(certs, "watch", router))
        start = time.monotonic()
        next_print = start
        pending = sorted(faults, key=lambda f: f.at_s)
        running_since = None
        while not stop():
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            latest = monitor.latest()
            if running_since is None and latest is not None and latest.mode == "running":
                running_since = now
            while pending and running_since is not None and now - running_since >= pending[0].at_s:
                fault = pending.pop(0)
                if fault_session is None:  # only the fault identity may publish faults
                    fault_session = (
                        monitor.session
                        if not certs
                        else open_session(
                            make_config(
                                "client",
                                connect=[router],
                                extra=zenoh_security(certs, FAULT_TOOL, router),
                            )
                        )
                    )
                _send_fault(fault_session, cluster, fault.robot, fault.spec)
                print_fn("%6.1f s  fault on %s: %s" % (now - start, fault.robot, fault.spec))
            dead = [c.name for c in children if not c.alive()]
            if dead:
                raise LinkError("process(es) exited unexpectedly: %s" % ", ".join(dead))
            if now >= next_print:
                print_fn(status_line(monitor.latest(), now - start))
                next_print += 1.0
            stop.wait(0.05)
        return monitor.snapshot()
    finally:
        if (
            fault_session is not None
            and monitor is not None
            and fault_session is not monitor.session
        ):
            try:
                fault_session.close()
            except Exception as exc:  # noqa: BLE001 - closing must never raise
                log.debug("closing the fault session: %s", exc)
        if monitor is not None:
            monitor.close()
        # coordinator first (it commands a stop), then agents, then the router
        order = children[1:2] + children[2:] + children[:1]
        for child in order:
            code = child.stop()
            if code not in (0, None):
                log.warning("%s exited with code %s", child.name, code)
