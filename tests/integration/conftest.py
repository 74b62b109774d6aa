"""Fixtures for tests with real processes and real zenoh sessions on 127.0.0.1."""

import os
import signal
import subprocess
import sys

import pytest

from clusterspace.bench.common import free_port  # noqa: F401 (the tests import it from here)
from clusterspace.up import wait_for_port as port_open


def wait_for_port(port, timeout_s=15.0):
    """Wait until something listens on 127.0.0.1:``port`` (AssertionError after
    ``timeout_s``)."""
    if not port_open("127.0.0.1", port, timeout_s):
        raise AssertionError("nothing listens on 127.0.0.1:%d after %.0f s" % (port, timeout_s))


class Processes:
    """Starts ``cluster ...`` processes and guarantees they are gone afterwards."""

    def __init__(self, log_dir):
        self.log_dir = log_dir
        self.procs = []

    def start(self, name, *args):
        log = open(os.path.join(self.log_dir, name + ".log"), "wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "clusterspace", *map(str, args)],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        proc.log_file = log
        proc.name = name
        self.procs.append(proc)
        return proc

    def log(self, name):
        with open(os.path.join(self.log_dir, name + ".log")) as fh:
            return fh.read()

    def stop(self, proc, sig=signal.SIGINT, timeout_s=10.0):
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError(
                "%s did not exit within %.0f s of %s" % (proc.name, timeout_s, sig)
            ) from None

    def cleanup(self):
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.log_file.close()


def start_gateway(processes, router, cluster, keys_dir, listen, secure=()):
    """Start ``cluster gateway`` (process name ``gateway``) serving the robots whose keys are
    in ``keys_dir`` on the UDP endpoint ``listen`` (``udp://HOST:PORT``) into ``cluster`` at
    ``router``; ``secure`` extra arguments such as ``["--certs", DIR]``.  Returns the
    process."""
    return processes.start(
        "gateway",
        "gateway",
        "--listen",
        listen,
        "--keys",
        keys_dir,
        "--router",
        router,
        "--cluster",
        cluster,
        *secure,
    )


def start_udp_agents(processes, listen, keys_dir, poses):
    """Start one agent (process ``agent-<id>``) per robot of ``poses`` (id -> start pose
    ``(x_m, y_m, theta_rad)``) on the UDP link to the gateway at ``listen``, each with its
    ``keys_dir/<id>.key``."""
    for rid, pose in poses.items():
        processes.start(
            "agent-" + rid,
            "agent",
            "--robot-id",
            rid,
            "--link",
            listen,
            "--key-file",
            "%s/%s.key" % (keys_dir, rid),
            "--set",
            "initial_pose=%r,%r,%r" % pose,
        )


@pytest.fixture
def processes(tmp_path):
    procs = Processes(str(tmp_path))
    yield procs
    procs.cleanup()


@pytest.fixture
def router(processes):
    """A real ``cluster router`` process on a free loopback port; yields its endpoint."""
    port = free_port()
    endpoint = "tcp/127.0.0.1:%d" % port
    processes.start("router", "router", "--listen", endpoint)
    wait_for_port(port)
    return endpoint


class SshServer:
    """A running OpenSSH ``sshd`` on 127.0.0.1 that lets ``user`` in with ``identity``."""

    def __init__(self, port, identity, known_hosts, user, log_path):
        self.port = port
        self.identity = identity
        self.known_hosts = known_hosts
        self.user = user
        self.log_path = log_path

    def client_args(self):
        """``cluster deploy`` flags that reach this server."""
        return [
            "--port",
            str(self.port),
            "--user",
            self.user,
            "--identity",
            self.identity,
            "--ssh-option",
            "UserKnownHostsFile=" + self.known_hosts,
        ]

    def ssh(self, command, timeout_s=30.0):
        """Run ``command`` through this server with the system's ssh client."""
        return subprocess.run(
            [
                "ssh",
                "-p",
                str(self.port),
                "-i",
                self.identity,
                "-o",
                "IdentitiesOnly=yes",
                "-o",
                "BatchMode=yes",
                "-o",
                "UserKnownHostsFile=" + self.known_hosts,
                "-o",
                "StrictHostKeyChecking=accept-new",
                "%s@127.0.0.1" % self.user,
                command,
            ],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )

    def log(self):
        with open(self.log_path) as fh:
            return fh.read()


@pytest.fixture
def sshd(tmp_path):
    """A real OpenSSH server (Debian's ``openssh-server``; ``make test`` installs it) on a
    free loopback port, with a fresh host key and a fresh client key for the current user."""
    import getpass

    binary = "/usr/sbin/sshd"
    if not os.access(binary, os.X_OK):
        pytest.fail(
            "OpenSSH's sshd is needed for the deploy tests: apt-get install "
            "openssh-server (make test runs tools/ensure-test-packages, which does "
            "it as root)"
        )
    folder = tmp_path / "sshd"
    folder.mkdir()
    for name in ("host_key", "client_key"):
        subprocess.run(
            ["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(folder / name)], check=True
        )
    authorized = folder / "authorized_keys"
    authorized.write_text((folder / "client_key.pub").read_text())
    authorized.chmod(0o600)
    if os.geteuid() == 0:
        os.makedirs("/run/sshd", mode=0o755, exist_ok=True)  # privilege separation folder
    port = free_port()
    config = folder / "sshd_config"
    config.write_text(
        "\n".join(
            [
                "Port %d" % port,
                "ListenAddress 127.0.0.1",
                "HostKey %s" % (folder / "host_key"),
                "AuthorizedKeysFile %s" % authorized,
                "PasswordAuthentication no",
                "KbdInteractiveAuthentication no",
                "UsePAM no",
                "StrictModes no",
                "PidFile %s" % (folder / "sshd.pid"),
                "MaxSessions 20",
                "",
            ]
        )
    )
    log_path = str(folder / "sshd.log")
    log = open(log_path, "wb")
    proc = subprocess.Popen(
        [binary, "-D", "-e", "-f", str(config)],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        wait_for_port(port)
        yield SshServer(
            port,
            str(folder / "client_key"),
            str(folder / "known_hosts"),
            getpass.getuser(),
            log_path,
        )
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def faulty_line_scenario(folder, duration_s, robot, start_s, end_s, loss):
    """Write ``folder/faulty.toml``: sim/scenarios/line-pd.toml for ``duration_s`` without its
    push, with one loss window (``loss`` on both directions of ``robot`` from ``start_s`` to
    ``end_s``); return its path as a str."""
    with open(
        os.path.join(os.path.dirname(__file__), "..", "..", "sim", "scenarios", "line-pd.toml")
    ) as fh:
        text = fh.read()
    head = text[: text.index("[[disturbances]]")].replace(
        "duration_s = 30.0", "duration_s = %r" % duration_s
    )
    path = os.path.join(str(folder), "faulty.toml")
    with open(path, "w") as fh:
        fh.write(
            head
            + "\n".join(
                [
                    "[[faults]]",
                    'robot = "%s"' % robot,
                    "start_s = %r" % start_s,
                    "end_s = %r" % end_s,
                    "loss = %r" % loss,
                    'direction = "both"',
                    "",
                ]
            )
        )
    return path
