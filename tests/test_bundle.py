"""The brick bundle: exactly the brick modules, and it runs the real agent on ev3dev + UDP."""

import os
import signal
import socket
import subprocess
import sys
import time
import zipfile

from agents.brickside import BRICK_MODULES
from clusterspace.bundle import build_bundle
from clusterspace.linkkeys import new_keys
from protocol import codec
from protocol.messages import Cmd
from protocol.udp_frames import GATEWAY, FrameAuth, load_key
from tests.agents.test_ev3dev_backend import make_tree


def test_the_bundle_holds_exactly_the_brick_modules(tmp_path):
    out = tmp_path / "agent.pyz"
    build_bundle(str(out))
    with zipfile.ZipFile(str(out)) as z:
        files = [n for n in z.namelist() if not n.endswith("/")]  # folders aside
        assert sorted(files) == sorted(list(BRICK_MODULES) + ["__main__.py"])
    assert os.access(str(out), os.X_OK)
    help_text = subprocess.run(
        [sys.executable, "-I", str(out), "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=str(tmp_path),
    )
    assert help_text.returncode == 0 and "--key-file" in help_text.stdout


def test_the_bundled_agent_drives_ev3dev_motors_over_the_udp_link(tmp_path):
    out = tmp_path / "agent.pyz"
    build_bundle(str(out))
    root, motors = make_tree(tmp_path)
    (key_path,) = new_keys(["r1"], str(tmp_path / "keys"))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5.0)
    auth = FrameAuth(load_key(key_path), GATEWAY, "r1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-I",
            str(out),
            "--robot-id",
            "r1",
            "--link",
            "udp://127.0.0.1:%d" % peer.getsockname()[1],
            "--key-file",
            key_path,
            "--sysfs-root",
            str(root),
            "--log-level",
            "WARNING",
        ],
        cwd=str(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        channels = set()
        source = None
        deadline = time.monotonic() + 20.0
        while "state" not in channels and time.monotonic() < deadline:
            datagram, source = peer.recvfrom(65535)
            channels.add(auth.open(datagram)[0])
        assert {"info", "state"} <= channels
        # a forward command: both wheels get a positive duty on their sysfs files
        for seq in range(1, 30):
            cmd = Cmd(id="r1", seq=seq, t=0.0, twist=[0.1, 0.0], ttl_s=0.25)
            peer.sendto(auth.seal("cmd", codec.encode(cmd)), source)
            time.sleep(0.02)
        duty = {
            port: int((motors[port] / "duty_cycle_sp").read_text().strip() or 0)
            for port in ("outB", "outC")
        }
        assert duty["outB"] > 0 and duty["outC"] > 0, duty
        assert (motors["outA"] / "duty_cycle_sp").read_text().strip() in ("", "0")
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        peer.close()
    assert proc.returncode == 0, err
    # motors stopped on exit
    for port in ("outB", "outC"):
        assert (motors[port] / "duty_cycle_sp").read_text().strip() == "0"
        assert (motors[port] / "command").read_text().strip() == "stop"


def test_the_brick_defaults_sit_below_the_config_file(tmp_path):
    from agents.main import build_parser, load_brick_config

    config = load_brick_config(build_parser().parse_args(["--link", "udp://pc:7448"]))
    assert config.control_period_s == 0.02 and config.backend == "ev3dev"  # 50 Hz on a brick
    robot = tmp_path / "robot.toml"
    robot.write_text("control_period_s = 0.01\nwheel_radius_m = 0.0281\n")
    config = load_brick_config(
        build_parser().parse_args(
            ["--config", str(robot), "--set", "wheel_radius_m=0.0279", "--backend", "ideal"]
        )
    )
    assert config.control_period_s == 0.01  # the file wins over the brick default
    assert config.wheel_radius_m == 0.0279 and config.backend == "ideal"


def test_the_bundle_stops_every_motor_and_reports_its_versions(tmp_path):
    """``--stop-all`` is the systemd unit's ExecStopPost; ``--version`` is what deploy
    checks on the brick."""
    out = tmp_path / "agent.pyz"
    build_bundle(str(out))
    root, motors = make_tree(tmp_path)
    for motor in motors.values():
        (motor / "duty_cycle_sp").write_text("55\n")
        (motor / "command").write_text("run-direct\n")
    ran = subprocess.run(
        [sys.executable, "-I", str(out), "--stop-all", "--sysfs-root", str(root)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.strip() == "stopped: outA, outB, outC"
    for motor in motors.values():
        assert (motor / "duty_cycle_sp").read_text().strip() == "0"
        assert (motor / "command").read_text().strip() == "stop"
    # no motors at all (nothing plugged in): nothing to stop, still a clean exit
    empty = subprocess.run(
        [sys.executable, "-I", str(out), "--stop-all", "--sysfs-root", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (empty.returncode, empty.stdout.strip()) == (0, "stopped: none")
    version = subprocess.run(
        [sys.executable, "-I", str(out), "--version"], capture_output=True, text=True, timeout=60
    )
    assert version.returncode == 0
    assert version.stdout.startswith("clusterspace agent 0.1.0 (python 3.")
    assert "msgpack 1." in version.stdout
