"""Formation operations on a live cluster, as a user runs them: ``cluster up`` (router,
coordinator, simulated agents as real processes) and ``cluster formation`` against it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import free_port
from tests.integration.test_cluster_up import processes_mentioning

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def cluster(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "clusterspace", *args]
    return subprocess.run(
        argv, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout_s
    )


def start_up(tmp_path, endpoint: str, name: str, *extra: str) -> subprocess.Popen:
    argv = [sys.executable, "-m", "clusterspace", "--log-level", "WARNING", "up"]
    argv += ["--router", endpoint, "--cluster", name, *extra]
    return subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=str(tmp_path),
        start_new_session=True,
    )


def show(endpoint: str, name: str) -> dict | None:
    done = cluster("formation", "show", "--json", "--router", endpoint, "--cluster", name)
    return json.loads(done.stdout) if done.returncode == 0 else None


def wait_for_mode(endpoint: str, name: str, modes: set, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    reply = None
    while time.monotonic() < deadline:
        reply = show(endpoint, name)
        if reply is not None and reply["mode"] in modes:
            return reply
        time.sleep(0.3)
    raise AssertionError("mode never in %s: last reply %r" % (modes, reply))


def stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    return out.decode()


def test_formation_set_on_a_running_two_robot_cluster(tmp_path):
    endpoint = "tcp/127.0.0.1:%d" % free_port()
    up = start_up(tmp_path, endpoint, "flive", "--duration", "40")
    try:
        wait_for_mode(endpoint, "flive", {"running"}, 30.0)
        done = cluster(
            "formation", "set", "d_c=0.35", "--over", "3s",
            "--router", endpoint, "--cluster", "flive",
        )  # fmt: skip
        assert done.returncode == 0, done.stdout + done.stderr
        assert "accepted: d_c=0.35 over 3 s" in done.stdout
        reply = show(endpoint, "flive")
        assert reply is not None
        assert dict(zip(reply["names"], reply["targets"]))["d_c"] == pytest.approx(0.35)
        # after the transition the reference is there (it runs on the reference's clock)
        time.sleep(4.0)
        reply = show(endpoint, "flive")
        assert reply is not None
        assert dict(zip(reply["names"], reply["reference"]))["d_c"] == pytest.approx(0.35)

        # bodies 2 x 0.05 m apart with 0.10 m body radii: refused with the reason
        refused = cluster(
            "formation", "set", "d_c=0.05", "--router", endpoint, "--cluster", "flive"
        )
        assert refused.returncode == 1
        assert "refused" in refused.stderr and "closer" in refused.stderr, refused.stderr
        reply = show(endpoint, "flive")
        assert reply is not None
        assert dict(zip(reply["names"], reply["targets"]))["d_c"] == pytest.approx(0.35)
    finally:
        out = stop(up)
    assert "Traceback" not in out, out


def test_a_killed_agent_re_forms_the_cluster_and_its_restart_rejoins(tmp_path):
    endpoint = "tcp/127.0.0.1:%d" % free_port()
    up = start_up(
        tmp_path, endpoint, "freform", "--robots", "4", "--duration", "90",
        "--coordinator-set", "degraded_mode=reform",
        "--coordinator-set", "reform_after_s=1.0",
    )  # fmt: skip
    try:
        reply = wait_for_mode(endpoint, "freform", {"running"}, 40.0)
        assert len(reply["members"]) == 4
        victim = reply["members"][-1]
        agents = [
            (pid, cmd)
            for pid, cmd in processes_mentioning("--robot-id %s " % victim)
            if endpoint in cmd
        ]
        assert len(agents) == 1, agents
        pid, _ = agents[0]
        argv, env = _argv_env(pid)
        os.kill(pid, signal.SIGKILL)
        reply = wait_for_mode(endpoint, "freform", {"reformed"}, 20.0)
        assert victim not in reply["members"] and len(reply["members"]) == 3
        # the agent comes back (the same command line): it is taken in again
        again = subprocess.Popen(
            argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        try:
            reply = wait_for_mode(endpoint, "freform", {"running"}, 30.0)
            assert victim in reply["members"] and len(reply["members"]) == 4
        finally:
            again.send_signal(signal.SIGINT)
            again.wait(timeout=20)
    finally:
        out = stop(up)
    assert "Traceback" not in out, out


def _argv_env(pid: int) -> tuple[list[str], dict[str, str]]:
    with open("/proc/%d/cmdline" % pid, "rb") as fh:
        argv = [part.decode() for part in fh.read().split(b"\0") if part]
    with open("/proc/%d/environ" % pid, "rb") as fh:
        env = dict(
            part.decode(errors="replace").split("=", 1)
            for part in fh.read().split(b"\0")
            if b"=" in part
        )
    return argv, env


def test_robots_auto_takes_robots_in_as_they_appear(tmp_path):
    endpoint = "tcp/127.0.0.1:%d" % free_port()
    up = start_up(
        tmp_path, endpoint, "fauto", "--robots", "3", "--duration", "90",
        "--coordinator-set", "max_robots=4",
    )  # fmt: skip
    try:
        reply = wait_for_mode(endpoint, "fauto", {"running"}, 40.0)
        assert sorted(reply["members"]) == ["r1", "r2", "r3"]
        assert len(reply["names"]) == 6  # an n cluster of 3: x_c, y_c, Q_c, u2, w2, u3
        late = subprocess.Popen(
            [
                sys.executable, "-m", "clusterspace", "agent", "--robot-id", "r4",
                "--router", endpoint, "--cluster", "fauto", "--backend", "sim",
                "--set", "initial_pose=1.2,-0.6,1.5708",
            ],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline:
                reply = show(endpoint, "fauto")
                if reply is not None and len(reply["members"]) == 4:
                    break
                time.sleep(0.3)
            assert reply is not None and sorted(reply["members"]) == ["r1", "r2", "r3", "r4"]
            assert reply["mode"] == "running" and len(reply["names"]) == 8
        finally:
            late.send_signal(signal.SIGINT)
            late.wait(timeout=20)
    finally:
        out = stop(up)
    assert "Traceback" not in out, out
