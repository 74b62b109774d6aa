"""``cluster deploy ev3`` against a real OpenSSH server on 127.0.0.1.

A temporary folder stands in for the brick: its home, its ``/etc/systemd/system`` and its
``/sys/class`` (a fake ev3dev sysfs tree).  systemd itself cannot run in a test, so a
small ``systemctl`` stand-in (below) starts the unit's ``ExecStart`` line, stops it with
SIGTERM and runs its ``ExecStopPost`` line, exactly as written in the installed unit;
``systemd-analyze verify`` checks the unit as systemd would parse it.
"""

import json
import os
import shlex
import stat
import subprocess
import sys
import time

import pytest

from clusterspace.deploy import DeployOptions, render_unit
from clusterspace.linkkeys import new_keys
from tests.agents.test_ev3dev_backend import attr, make_tree, put
from tests.integration.test_gateway import free_udp_port

pytestmark = pytest.mark.integration

UNIT = "clusterspace-agent-r1.service"

FAKE_SYSTEMCTL = r'''#!{python}
"""systemctl stand-in for the deploy test: runs a unit's Exec lines as written."""
import os, shlex, signal, subprocess, sys, time
UNIT_DIR, STATE = {unit_dir!r}, {state!r}
with open(os.path.join(STATE, "calls.log"), "a") as fh:
    fh.write(" ".join(sys.argv[1:]) + "\n")

def service(name):
    keys = {{}}
    with open(os.path.join(UNIT_DIR, name)) as fh:
        for line in fh:
            if "=" in line and not line.startswith("#"):
                key, _, value = line.rstrip("\n").partition("=")
                keys[key] = value
    return keys

def pid_of(name):
    try:
        with open(os.path.join(STATE, name + ".pid")) as fh:
            pid = int(fh.read())
        with open("/proc/%d/stat" % pid) as fh:
            return None if fh.read().split(")")[-1].split()[0] == "Z" else pid
    except (OSError, ValueError):
        return None

def stop(name):
    pid = pid_of(name)
    if pid is not None:
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + float(service(name)["TimeoutStopSec"])
        while pid_of(name) is not None and time.monotonic() < deadline:
            time.sleep(0.02)
        if pid_of(name) is not None:
            os.kill(pid, signal.SIGKILL)
    with open(os.path.join(STATE, name + ".stoppost.log"), "ab") as log:
        subprocess.run(shlex.split(service(name)["ExecStopPost"]), stdout=log, stderr=log)

verb, names = sys.argv[1], sys.argv[2:]
if verb == "daemon-reload":
    sys.exit(0)
if verb == "enable":
    wants = os.path.join(UNIT_DIR, "multi-user.target.wants")
    os.makedirs(wants, exist_ok=True)
    for name in names:
        if not os.path.lexists(os.path.join(wants, name)):
            os.symlink(os.path.join(UNIT_DIR, name), os.path.join(wants, name))
    sys.exit(0)
if verb == "restart":
    for name in names:
        stop(name)
        unit = service(name)
        env = dict(os.environ)
        env.update(dict([unit["Environment"].split("=", 1)]))
        log = open(os.path.join(STATE, name + ".log"), "ab")
        proc = subprocess.Popen(shlex.split(unit["ExecStart"]), cwd=unit["WorkingDirectory"],
                                env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                start_new_session=True)
        with open(os.path.join(STATE, name + ".pid"), "w") as fh:
            fh.write(str(proc.pid))
    sys.exit(0)
if verb == "stop":
    for name in names:
        stop(name)
    sys.exit(0)
if verb == "is-active":
    alive = all(pid_of(name) is not None for name in names)
    print("active" if alive else "failed")
    sys.exit(0 if alive else 3)
sys.exit("fake systemctl: unsupported %r" % verb)
'''


class Brick:
    """A folder standing in for an EV3: home, unit folder, sysfs tree and systemctl."""

    def __init__(self, tmp_path):
        self.root = tmp_path / "brick"
        self.remote_dir = self.root / "home" / "robot" / "clusterspace"
        self.unit_dir = self.root / "etc" / "systemd" / "system"
        self.unit_dir.mkdir(parents=True)
        self.state = self.root / "run"
        self.state.mkdir()
        self.sysfs, self.motors = make_tree(self.root)
        self.systemctl = self.root / "bin" / "systemctl"
        self.systemctl.parent.mkdir()
        self.systemctl.write_text(
            FAKE_SYSTEMCTL.format(
                python=sys.executable, unit_dir=str(self.unit_dir), state=str(self.state)
            )
        )
        self.systemctl.chmod(0o755)

    def args(self):
        return [
            "--remote-dir",
            str(self.remote_dir),
            "--unit-dir",
            str(self.unit_dir),
            "--sysfs-root",
            str(self.sysfs),
            "--systemctl",
            str(self.systemctl),
            "--sudo",
            "",
        ]

    def calls(self):
        path = self.state / "calls.log"
        return path.read_text().splitlines() if path.exists() else []


def deploy(*args, timeout_s=120.0):
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", "deploy", "ev3", *args],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def mode(path):
    return stat.S_IMODE(os.stat(str(path)).st_mode)


@pytest.mark.slow
def test_deploy_installs_and_starts_the_agent_and_its_unit_stops_the_motors(
    sshd, processes, router, tmp_path
):
    brick = Brick(tmp_path)
    keys = str(tmp_path / "keys")
    new_keys(["r1"], keys)
    config = tmp_path / "robot.toml"
    config.write_text("wheel_radius_m = 0.028\nbacklash_rad = 0.05\n")
    port = free_udp_port()
    processes.start(
        "gateway",
        "gateway",
        "--listen",
        "udp://127.0.0.1:%d" % port,
        "--keys",
        keys,
        "--router",
        router,
        "--cluster",
        "itdeploy",
    )
    done = deploy(
        "127.0.0.1",
        "--robot-id",
        "r1",
        "--gateway",
        "127.0.0.1:%d" % port,
        "--keys",
        keys,
        "--config",
        str(config),
        "--python",
        sys.executable,
        "--settle",
        "1.5",
        *sshd.client_args(),
        *brick.args(),
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "[14/14] check the agent stays active for 1.5 s: ok (active)" in done.stdout
    # one SSH connection for the whole deploy (the master), every step multiplexed over it
    assert sshd.log().count("Accepted publickey") == 1, sshd.log()

    # the files on the brick: the same bytes, private where they should be
    remote = brick.remote_dir
    assert mode(remote) == 0o700
    assert (remote / "r1.key").read_bytes() == (tmp_path / "keys" / "r1.key").read_bytes()
    assert mode(remote / "r1.key") == 0o600
    assert mode(remote / "agent.pyz") == 0o755
    # the TOML file is installed as JSON (the brick's Python 3.5 reads no TOML)
    assert json.loads((remote / "agent.json").read_text()) == {
        "wheel_radius_m": 0.028,
        "backlash_rad": 0.05,
    }
    assert not list(remote.glob("*.part"))

    # the unit is the rendered one, and systemd's own parser accepts it without a warning
    unit_path = brick.unit_dir / UNIT
    expected = render_unit(
        DeployOptions(
            host="127.0.0.1",
            robot_id="r1",
            gateway=("127.0.0.1", port),
            user=sshd.user,
            keys_dir=keys,
            config_file=str(config),
            remote_dir=str(remote),
            unit_dir=str(brick.unit_dir),
            python=sys.executable,
            sysfs_root=str(brick.sysfs),
        )
    )
    assert unit_path.read_text() == expected
    assert mode(unit_path) == 0o644
    verify = subprocess.run(
        ["systemd-analyze", "verify", str(unit_path)], capture_output=True, text=True, timeout=60
    )
    assert verify.returncode == 0 and verify.stderr.strip() == "", verify.stderr
    assert brick.calls()[:3] == ["daemon-reload", "enable " + UNIT, "restart " + UNIT]
    assert set(brick.calls()[3:]) == {"is-active " + UNIT} and len(brick.calls()) >= 5
    assert (brick.unit_dir / "multi-user.target.wants" / UNIT).exists()

    # the agent the unit started talks to the gateway with the deployed key
    deadline = time.monotonic() + 20.0
    while "robot r1 is up" not in processes.log("gateway"):
        assert time.monotonic() < deadline, processes.log("gateway")
        time.sleep(0.1)

    # stopping the unit: SIGTERM ends the agent cleanly, ExecStopPost stops every motor
    stopped = sshd.ssh("%s stop %s" % (shlex.quote(str(brick.systemctl)), UNIT))
    assert stopped.returncode == 0, stopped.stderr
    agent_log = (brick.state / (UNIT + ".log")).read_text()
    assert "agent stopped (motors off)" in agent_log, agent_log
    assert "stopped: outA, outB, outC" in (brick.state / (UNIT + ".stoppost.log")).read_text()
    # ... and it does so by itself, for an agent that died with the motors running
    for motor in brick.motors.values():
        put(motor, "duty_cycle_sp", 40)
        put(motor, "command", "run-direct")
    stop_post = unit_path.read_text().split("ExecStopPost=")[1].splitlines()[0]
    ran = sshd.ssh(stop_post)
    assert ran.returncode == 0, ran.stderr
    for motor in brick.motors.values():
        assert attr(motor, "duty_cycle_sp") == "0" and attr(motor, "command") == "stop"


def test_deploy_stops_before_copying_when_the_brick_lacks_msgpack(sshd, tmp_path):
    brick = Brick(tmp_path)
    keys = str(tmp_path / "keys")
    new_keys(["r1"], keys)
    bare = tmp_path / "python-without-msgpack"  # a Python that sees no site-packages
    bare.write_text('#!/bin/sh\nexec %s -I -S "$@"\n' % sys.executable)
    bare.chmod(0o755)
    done = deploy(
        "127.0.0.1",
        "--robot-id",
        "r1",
        "--gateway",
        "127.0.0.1:7448",
        "--keys",
        keys,
        "--python",
        str(bare),
        *sshd.client_args(),
        *brick.args(),
    )
    assert done.returncode == 2
    assert "[2/13] check the brick's Python (3.5 or newer): ok" in done.stdout
    assert "msgpack is missing on the brick" in done.stderr
    assert "apt-get install python3-msgpack" in done.stderr
    assert "archive.debian.org" in done.stderr
    assert not brick.remote_dir.exists() and brick.calls() == []


def test_deploy_says_when_the_brick_cannot_be_reached(sshd, tmp_path):
    keys = str(tmp_path / "keys")
    new_keys(["r1"], keys)
    args = sshd.client_args()
    args[args.index("--port") + 1] = str(free_udp_port())  # no SSH server there
    done = deploy(
        "127.0.0.1",
        "--robot-id",
        "r1",
        "--gateway",
        "127.0.0.1:7448",
        "--keys",
        keys,
        *args,
        timeout_s=60,
    )
    assert done.returncode == 2
    assert "cannot connect to %s@127.0.0.1" % sshd.user in done.stderr
    assert "Connection refused" in done.stderr


def test_dry_run_prints_every_step_and_touches_nothing(sshd, tmp_path):
    brick = Brick(tmp_path)
    keys = str(tmp_path / "keys")
    new_keys(["r1"], keys)
    done = deploy(
        "127.0.0.1",
        "--robot-id",
        "r1",
        "--gateway",
        "10.0.0.5:7448",
        "--keys",
        keys,
        "--dry-run",
        *sshd.client_args(),
        *brick.args(),
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert sum(1 for line in lines if line.startswith("[")) == 13
    assert any("ExecStart=" in line and "--link udp://10.0.0.5:7448" in line for line in lines)
    assert "ExecStopPost=" in done.stdout and "--stop-all" in done.stdout
    assert not brick.remote_dir.exists() and brick.calls() == []
    assert "Accepted" not in sshd.log()  # not even a connection
