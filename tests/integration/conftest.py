"""Fixtures for tests with real processes and real zenoh sessions on 127.0.0.1."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest


def free_port():
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port, timeout_s=15.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise AssertionError("nothing listens on 127.0.0.1:%d after %.0f s" % (port, timeout_s))


class Processes:
    """Starts ``cluster ...`` processes and guarantees they are gone afterwards."""

    def __init__(self, log_dir):
        self.log_dir = log_dir
        self.procs = []

    def start(self, name, *args):
        log = open(os.path.join(self.log_dir, name + ".log"), "wb")
        proc = subprocess.Popen([sys.executable, "-m", "clusterspace", *map(str, args)],
                                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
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
            raise AssertionError("%s did not exit within %.0f s of %s"
                                 % (proc.name, timeout_s, sig)) from None

    def cleanup(self):
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.log_file.close()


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
