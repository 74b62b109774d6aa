"""``cluster up``: router + coordinator + N simulated agents as separate processes.

Children are started with ``subprocess`` (fork+exec of a fresh interpreter, which is
the ``spawn`` start method: no zenoh session is ever inherited) in their own
session, so a terminal Ctrl-C reaches only this supervisor, which then stops them in
order with SIGTERM: coordinator (commands the robots to stop), agents (motors off),
router.
Anything still alive after a grace period is killed; nothing is left behind.  If the
supervisor itself dies (SIGKILL included), every child sees its lifeline
(:mod:`clusterspace.lifeline`) reach end-of-file and stops as on SIGTERM.

Before starting anything the router's port is checked (:func:`check_port_free`).
Each child's output goes to ``LOG_DIR/NAME.log``; the result (:class:`UpRun`) says
whether the cluster ran as asked, and :func:`log_tail` shows the end of a failed
child's log.

While running it subscribes to the cluster's ``status`` key, prints one line per
second, keeps the status history, and at the end returns it for the summary and
figures.
"""

import errno
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from clusterspace import lifeline
from clusterspace.certs import FAULT_TOOL, check_tls_endpoints, zenoh_security
from protocol import codec, keys
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.zenoh_link import make_config, open_session

log = logging.getLogger(__name__)

GRACE_S = 5.0

#: exit codes of a child that obeyed :meth:`Child.stop`: a clean exit, or the SIGTERM
#: itself when it came before the child had installed its handlers (still importing)
STOPPED_CODES = (0, -signal.SIGTERM, 128 + signal.SIGTERM)


def endpoint_host_port(endpoint):
    """Split ``tcp/HOST:PORT`` into ``(host, port)`` (raises ConfigError, a ValueError:
    ``cluster up`` starts its own router, on a tcp or tls endpoint)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not host or not port.isdigit():
        raise ConfigError("endpoint %r is not of the form tcp/HOST:PORT" % (endpoint,))
    return host.strip("[]"), int(port)


def check_port_free(host, port, kind="tcp", hint=None):
    """Raise LinkError (one line) unless this host can listen on ``host``:``port``.

    ``kind`` ``"tcp"`` (bound with SO_REUSEADDR, as zenoh's listener is: a port left in
    TIME_WAIT counts as free, one another process listens on does not) or ``"udp"``;
    ``hint`` what to do instead, e.g. ``"choose another port with --router
    tcp/127.0.0.1:PORT"``.  Returns None when every address of ``host`` can be bound.
    """
    sock_type = socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
    where = "%s port %d on %s" % (kind, port, host)
    try:
        infos = socket.getaddrinfo(host, port, type=sock_type)
    except OSError as exc:
        raise LinkError("cannot listen on %s: %s" % (where, exc)) from exc
    for family, stype, proto, _name, addr in infos:
        sock = socket.socket(family, stype, proto)
        try:
            if kind == "tcp":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(addr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                who = "a router or `cluster up`" if kind == "tcp" else "a gateway"
                raise LinkError(
                    "%s is already in use (%s still running, or another program): stop it%s"
                    % (where, who, ", or " + hint if hint else "")
                ) from exc
            raise LinkError("cannot listen on %s: %s" % (where, exc)) from exc
        finally:
            sock.close()


def wait_for_port(host, port, timeout_s, alive=None, stop=None):
    """Return True once a TCP connection to host:port succeeds within timeout_s.

    ``alive`` (optional, no arguments) False: give up at once (the process that should
    listen has exited); ``stop`` (optional, no arguments) True: give up at once.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (alive is not None and not alive()) or (stop is not None and stop()):
            return False
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def log_tail(path, lines=20):
    """The last ``lines`` lines (a list of str) of the text file ``path`` ([] if none)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - 64 * 1024))
            text = fh.read().decode(errors="replace")
    except OSError:
        return []
    return text.splitlines()[-lines:]


class Child:
    """One supervised process."""

    def __init__(self, name, argv, log_path=None, lifeline_fd=None):
        """Start ``argv`` (a list of str) in its own session, stdout and stderr to
        ``log_path`` (None: discarded); ``lifeline_fd`` the read end of the
        supervisor's lifeline pipe (:mod:`clusterspace.lifeline`; None: no lifeline)."""
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self.killed = False
        out = open(log_path, "wb") if log_path else subprocess.DEVNULL
        self._out = out
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        fds = ()
        if lifeline_fd is not None:
            env = lifeline.child_env(env, lifeline_fd)
            fds = (lifeline_fd,)
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
            pass_fds=fds,
        )

    def alive(self):
        return self.proc.poll() is None

    def stop(self, grace_s=GRACE_S):
        """SIGTERM, wait up to ``grace_s`` seconds, then SIGKILL (and :attr:`killed`
        True).  Returns the exit code (negative: the signal that ended it)."""
        if self.alive():
            # SIGTERM, not SIGINT: a child still importing dies of it quietly, where
            # SIGINT would print a KeyboardInterrupt traceback into its log
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.1f s: killing it", self.name, grace_s)
                self.killed = True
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


def auto_join(coordinator_set):
    """True when the coordinator settings ``coordinator_set`` (``key=value`` strings, the
    last one of a key wins) give ``max_robots`` > 0: ``cluster up`` then runs the
    coordinator with ``robots = auto`` (the robots join as they appear, docs/formations.md)."""
    value = "0"
    for item in coordinator_set:
        key, _, text = str(item).partition("=")
        if key.strip() == "max_robots":
            value = text.strip()
    try:
        return int(value) > 0
    except ValueError:
        return False  # (the coordinator config names the bad value)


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
    """One human line for the status message ``msg`` (a :class:`protocol.messages.Status`;
    None: none yet) ``elapsed_s`` s after the start: the mode, each cluster variable's
    error with its unit (``e_d_c=+0.012 m``, :func:`clusterspace.report.unit_of`), and per
    robot its state's flags and age (``r2[- age=12ms]``; ``r2[no state yet]`` before the
    coordinator got its first state).  The whole-cluster summary entry of a big cluster's
    status is no robot and is left out."""
    from clusterspace.report import unit_of
    from protocol.messages import STATUS_SUMMARY_KEY

    if msg is None:
        return "%6.1f s  waiting for the coordinator..." % elapsed_s
    errs = "  ".join("e_%s=%+.3f %s" % (n, e, unit_of(n)) for n, e in zip(msg.names, msg.error))
    flags = []
    for rid in sorted(msg.robots):
        if rid == STATUS_SUMMARY_KEY:
            continue
        entry = msg.robots[rid]
        age_s = entry.get("age_s")
        # before the robot's first state the coordinator reports an age of 1e9 s
        if not isinstance(age_s, (int, float)) or not age_s < 1e9:
            flags.append("%s[no state yet]" % rid)
            continue
        f = ",".join(entry.get("flags", [])) or "-"
        flags.append("%s[%s age=%.0fms]" % (rid, f, 1000.0 * min(age_s, 99)))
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


class UpRun:
    """What :func:`run_up` saw: ``history`` the status history (list of ``(receive
    time s, Status)``), ``ran`` True once the coordinator reported ``running``,
    ``stopped`` True when ``stop()`` ended the run (a signal) rather than the duration,
    ``failed`` ``(name, exit code, log path or None, reason)`` of every child that
    exited early or with a non-zero code."""

    def __init__(self):
        self.history = []
        self.ran = False
        self.stopped = False
        self.failed = []

    def exit_code(self):
        """0 when the cluster ran as asked; 1 when a child failed or the coordinator
        never ran; 130 when a signal stopped it before it ran."""
        if self.failed:
            return 1
        if not self.ran:
            return 130 if self.stopped else 1
        return 0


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
    """Start router, coordinator and agents; supervise; return an :class:`UpRun`.

    ``robots`` is a list of ``(robot_id, (x_m, y_m, theta_rad))``; ``duration_s`` None
    runs until ``stop()``; ``coordinator_set``/``agent_set`` are extra ``key=value``
    settings, ``robot_set`` maps a robot id to settings of that agent only.  ``faults``
    (:class:`clusterspace.uplan.ScheduledFault`) are sent as ``fault`` frames, each
    ``at_s`` after the coordinator first reports ``running`` (the agents clear a timed
    one themselves).  ``certs`` a folder of ``cluster certs init`` (None: plain tcp): then
    ``router`` is ``tls/...``, every child gets ``--certs``, the router enforces the ACL,
    the status monitor is the ``watch`` identity and faults are sent as ``fault``.
    ``log_dir`` receives ``NAME.log`` of every child (None: discarded).  Raises
    LinkError (nothing started) if the router's port is in use; a child that exits
    early ends the run and is listed in :attr:`UpRun.failed`.
    """
    host, port = endpoint_host_port(router)
    secure = ["--certs", certs] if certs else []
    if certs:
        check_tls_endpoints([router])
    check_port_free(
        host, port, hint="choose a free port with --router %s:PORT" % router.rsplit(":", 1)[0]
    )
    if log_dir:
        os.makedirs(log_dir, exist_ok=True)

    def log_path(name):
        return os.path.join(log_dir, name + ".log") if log_dir else None

    result = UpRun()
    # an agent that exits is a robot lost: the coordinator re-forms without it
    reform = "degraded_mode=reform" in [str(item).replace(" ", "") for item in coordinator_set]
    children = []
    early = {}  # child name -> why it counts as failed
    monitor = fault_session = None
    # the write end stays open as long as this process lives (module docstring)
    line_r, line_w = lifeline.open_lifeline()

    def start(name, args, log_name):
        children.append(Child(name, cli_argv(*args), log_path(log_name), lifeline_fd=line_r))

    try:
        router_args = ["router", "--listen", router]
        if certs:
            router_args += ["--cluster", cluster] + secure
        start("router", router_args, "router")
        if not wait_for_port(host, port, wait_s, alive=children[0].alive, stop=stop):
            if stop():
                result.stopped = True
                return result
            if children[0].alive():
                early["router"] = "did not listen on %s within %.0f s" % (router, wait_s)
            else:
                early["router"] = "exited before listening on %s" % router
            return result
        coord_args = coordinator_args(
            router,
            cluster,
            ["auto"] if auto_join(coordinator_set) else [rid for rid, _ in robots],
            coordinator_set,
            secure,
        )
        start("coordinator", coord_args, "coordinator")
        for rid, pose in robots:
            sets = list(agent_set) + list((robot_set or {}).get(rid, ()))
            start(
                "agent " + rid,
                sim_agent_args(rid, router, cluster, pose, sets, secure),
                "agent-" + rid,
            )
        monitor = StatusMonitor(router, cluster, zenoh_extra=zenoh_security(certs, "watch", router))
        begin = time.monotonic()
        next_print = begin
        pending = sorted(faults, key=lambda f: f.at_s)
        running_since = None
        while True:
            if stop():
                result.stopped = True
                break
            now = time.monotonic()
            if duration_s is not None and now - begin >= duration_s:
                break
            latest = monitor.latest()
            if running_since is None and latest is not None and latest.mode == "running":
                running_since = now
                result.ran = True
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
                print_fn("%6.1f s  fault on %s: %s" % (now - begin, fault.robot, fault.spec))
            dead = [c for c in children if not c.alive()]
            if dead and not (reform and all(c.name.startswith("agent ") for c in dead)):
                break  # the stop below reports each one that exited on its own
            for child in dead:  # degraded_mode = reform: the others go on without it
                if child.name not in early:
                    code = child.stop()
                    early[child.name] = "exited early (code %s)" % code
                    print_fn(
                        "%6.1f s  %s exited (code %s): the formation re-forms without it "
                        "(degraded_mode = reform)" % (now - begin, child.name, code)
                    )
            if now >= next_print:
                print_fn(status_line(monitor.latest(), now - begin))
                next_print += 1.0
            stop.wait(0.05)
        result.history = monitor.snapshot()
        return result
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
            exited_on_its_own = not child.alive()  # before we asked it to stop, at any phase
            code = child.stop()
            if exited_on_its_own:
                early.setdefault(child.name, "exited early (code %s)" % code)
            if child.killed:
                early.setdefault(child.name, "did not stop within %.0f s: killed" % GRACE_S)
            if child.name in early or code not in STOPPED_CODES:
                reason = early.get(child.name, "exited with code %s" % code)
                result.failed.append((child.name, code, child.log_path, reason))
        os.close(line_r)
        os.close(line_w)
