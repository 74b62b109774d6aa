"""Ev3devBackend (agents/backends/ev3dev.py) against a fake ev3dev sysfs tree.

The fake tree holds regular files under ``tmp_path``.  Unplugging a motor on a real
EV3 removes its sysfs directory, and the attribute files the backend keeps open then
fail with ENODEV.  A deleted regular file stays readable through an open descriptor,
so the disconnection tests remove the directory *and* swap the backend's open hot
files for stand-ins that raise ``OSError(ENODEV)``, the kernel's answer.
"""

import errno
import math
import os
import shutil

import pytest

from agents.backends.ev3dev import Ev3devBackend, discover_motors, stop_all_motors
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.hardware import Hardware, WheelReading
from protocol.errors import ConfigError, HardwareError

TWO_PI = 2.0 * math.pi


def add_motor(
    root,
    index,
    port,
    count_per_rot=360,
    position=0,
    speed=0,
    driver="lego-ev3-l-motor",
    newline=True,
    extra_files=True,
):
    """Create ``<root>/tacho-motor/motor<index>`` as ev3dev would, return its path."""
    path = root / "tacho-motor" / ("motor%d" % index)
    path.mkdir(parents=True)
    end = "\n" if newline else ""
    files = {
        "address": "ev3-ports:" + port,
        "driver_name": driver,
        "position": str(position),
        "speed": str(speed),
        "duty_cycle_sp": "0",
        "command": "",
        "stop_action": "coast",
        "polarity": "normal",
    }
    if count_per_rot is not None:
        files["count_per_rot"] = str(count_per_rot)
    if not extra_files:
        del files["stop_action"], files["polarity"]
    for name, text in files.items():
        (path / name).write_text(text + end)
    return path


def make_tree(tmp_path):
    """Motors enumerated out of port order, an extra motor on outA, and a sensor."""
    root = tmp_path / "class"
    motors = {
        "outA": add_motor(root, 2, "outA", driver="lego-ev3-m-motor"),
        "outC": add_motor(root, 3, "outC"),
        "outB": add_motor(root, 5, "outB"),
    }
    sensor = root / "lego-sensor" / "sensor0"
    sensor.mkdir(parents=True)
    (sensor / "address").write_text("ev3-ports:in1\n")
    (sensor / "driver_name").write_text("lego-ev3-touch\n")
    return root, motors


def attr(path, name):
    return (path / name).read_text().strip()


def put(path, name, value):
    (path / name).write_text("%s\n" % (value,))


class NoDevice:
    """An open attribute file of an unplugged motor: every access fails with ENODEV."""

    def __init__(self, path):
        self.path = str(path)
        self.closed = False

    def _fail(self, *args):
        raise OSError(errno.ENODEV, os.strerror(errno.ENODEV), self.path)

    seek = read = write = truncate = _fail

    def close(self):
        self.closed = True


def unplug(backend, motor_dir):
    shutil.rmtree(str(motor_dir))
    for motor in backend.motors:
        if motor.path == str(motor_dir):
            motor.close_files()
            motor._position = NoDevice(motor_dir / "position")
            motor._speed = NoDevice(motor_dir / "speed")
            motor._duty = NoDevice(motor_dir / "duty_cycle_sp")


@pytest.fixture
def tree(tmp_path):
    return make_tree(tmp_path)


@pytest.fixture
def backend(tree):
    hw = Ev3devBackend(str(tree[0]), left_port="B", right_port="C")
    yield hw
    hw.close()


# -- discovery ----------------------------------------------------------------------
def test_is_a_hardware_backend(backend):
    assert isinstance(backend, Hardware)
    assert backend.name == "ev3dev"


def test_discovery_by_address_not_by_directory_name(tree, backend):
    root, motors = tree
    assert backend.left.path == str(motors["outB"])  # motor5
    assert backend.right.path == str(motors["outC"])  # motor3
    found = discover_motors(str(root))
    assert found == {port: str(path) for port, path in motors.items()}


def test_discovery_ignores_entries_without_address_and_non_motors(tmp_path):
    root, motors = make_tree(tmp_path)
    (root / "tacho-motor" / "motor7").mkdir()  # no address file
    (root / "tacho-motor" / "motor8").write_text("x")  # not a directory
    (root / "tacho-motor" / "README").mkdir()  # not motor*
    (root / "tacho-motor" / "README" / "address").write_text("ev3-ports:outD\n")
    found = discover_motors(str(root))
    assert sorted(found) == ["outA", "outB", "outC"]


def test_discovery_without_trailing_newlines(tmp_path):
    root = tmp_path / "class"
    add_motor(root, 0, "outC", newline=False)
    add_motor(root, 1, "outB", newline=False)
    hw = Ev3devBackend(str(root))
    assert hw.left.path.endswith("motor1") and hw.right.path.endswith("motor0")
    hw.close()


def test_ports_are_accepted_as_letter_or_outX(tree):
    hw = Ev3devBackend(str(tree[0]), left_port="outc", right_port="a")
    assert (hw.left_port, hw.right_port) == ("outC", "outA")
    hw.close()


def test_missing_port_lists_the_ports_found(tree):
    root, _ = tree
    with pytest.raises(HardwareError) as info:
        Ev3devBackend(str(root), left_port="B", right_port="D")
    message = str(info.value)
    assert "motor on port D not found under" in message
    assert os.path.join(str(root), "tacho-motor") in message
    assert "(found: outA, outB, outC)" in message


def test_no_tacho_motor_class_at_all(tmp_path):
    with pytest.raises(HardwareError, match=r"port B not found .*\(found: none\)"):
        Ev3devBackend(str(tmp_path))


def test_bad_arguments_are_config_errors(tree):
    root = str(tree[0])
    with pytest.raises(ConfigError, match="port"):
        Ev3devBackend(root, left_port="E")
    with pytest.raises(ConfigError, match="share port B"):
        Ev3devBackend(root, left_port="B", right_port="outB")
    with pytest.raises(ConfigError, match="right_polarity"):
        Ev3devBackend(root, right_polarity=0)


# -- start-up -----------------------------------------------------------------------
def test_start_writes_brake_zero_duty_and_run_direct(tree):
    root, motors = tree
    for port in ("outB", "outC"):
        put(motors[port], "duty_cycle_sp", 55)  # stale duty of an earlier process
        put(motors[port], "polarity", "inversed")
    hw = Ev3devBackend(str(root))
    for port in ("outB", "outC"):
        assert attr(motors[port], "command") == "run-direct"
        assert attr(motors[port], "duty_cycle_sp") == "0"
        assert attr(motors[port], "stop_action") == "brake"
        assert attr(motors[port], "polarity") == "normal"
    assert attr(motors["outA"], "command") == ""  # the unused motor is left alone
    hw.close()


def test_start_without_optional_files(tmp_path):
    root = tmp_path / "class"
    add_motor(root, 0, "outB", count_per_rot=None, extra_files=False)
    add_motor(root, 1, "outC", count_per_rot=None, extra_files=False)
    hw = Ev3devBackend(str(root))
    assert hw.left.count_per_rot == 360  # default when the file is absent
    assert not (root / "tacho-motor" / "motor0" / "stop_action").exists()
    hw.close()


def test_malformed_count_per_rot_names_the_file(tree):
    root, motors = tree
    put(motors["outC"], "count_per_rot", "lots")
    with pytest.raises(HardwareError) as info:
        Ev3devBackend(str(root))
    assert str(motors["outC"] / "count_per_rot") in str(info.value)
    assert "not an integer" in str(info.value)
    assert attr(motors["outB"], "command") == "stop"  # the left motor was stopped again


# -- units and polarity -------------------------------------------------------------
def test_read_converts_counts_to_radians_relative_to_start(tree):
    root, motors = tree
    put(motors["outB"], "position", 1000)  # counter not at zero at start
    hw = Ev3devBackend(str(root))
    r = hw.read(0.0)
    assert isinstance(r, WheelReading)
    assert r == (0.0, 0.0, 0.0, 0.0)
    put(motors["outB"], "position", 1360)  # +360 counts = one turn
    put(motors["outC"], "position", -90)  # -90 counts = -quarter turn
    put(motors["outB"], "speed", 180)  # 180 counts/s = pi rad/s
    put(motors["outC"], "speed", -720)
    r = hw.read(0.1)
    assert r.left_rad == pytest.approx(TWO_PI)
    assert r.right_rad == pytest.approx(-math.pi / 2.0)
    assert r.left_radps == pytest.approx(math.pi)
    assert r.right_radps == pytest.approx(-2.0 * TWO_PI)
    hw.close()


def test_read_uses_count_per_rot(tmp_path):
    root = tmp_path / "class"
    left = add_motor(root, 0, "outB", count_per_rot=720)
    add_motor(root, 1, "outC")
    hw = Ev3devBackend(str(root))
    put(left, "position", 360)  # half a turn of a 720-count motor
    put(left, "speed", 720)  # one turn per second
    r = hw.read(0.0)
    assert r.left_rad == pytest.approx(math.pi)
    assert r.left_radps == pytest.approx(TWO_PI)
    hw.close()


def test_negative_polarity_flips_read_and_write(tree):
    root, motors = tree
    hw = Ev3devBackend(str(root), left_polarity=-1, right_polarity=1)
    put(motors["outB"], "position", 360)
    put(motors["outB"], "speed", 360)
    put(motors["outC"], "position", 360)
    r = hw.read(0.0)
    assert r.left_rad == pytest.approx(-TWO_PI) and r.left_radps == pytest.approx(-TWO_PI)
    assert r.right_rad == pytest.approx(TWO_PI)
    hw.write(40.0, 40.0)
    assert attr(motors["outB"], "duty_cycle_sp") == "-40"
    assert attr(motors["outC"], "duty_cycle_sp") == "40"
    hw.close()


def test_malformed_position_names_the_file(tree, backend):
    _, motors = tree
    put(motors["outC"], "position", "12abc")
    with pytest.raises(HardwareError) as info:
        backend.read(0.0)
    assert str(motors["outC"] / "position") in str(info.value)


# -- writes -------------------------------------------------------------------------
def test_write_clamps_and_rounds(tree, backend):
    _, motors = tree
    backend.write(150.0, -37.6)
    assert attr(motors["outB"], "duty_cycle_sp") == "100"
    assert attr(motors["outC"], "duty_cycle_sp") == "-38"
    backend.write(-1000.0, 5.2)
    assert attr(motors["outB"], "duty_cycle_sp") == "-100"
    # shorter text than before: no stale digits left behind ("5" over "-38")
    assert (motors["outC"] / "duty_cycle_sp").read_text() == "5"
    backend.write(float("nan"), 0.4)
    assert attr(motors["outB"], "duty_cycle_sp") == "0"
    assert attr(motors["outC"], "duty_cycle_sp") == "0"


# The sentinels below are one character long: the backend truncates the duty file only
# when its own text gets shorter (sysfs ignores truncation; nobody else writes the duty).
def test_first_write_always_happens_even_if_zero(tree, backend):
    _, motors = tree
    put(motors["outB"], "duty_cycle_sp", "x")  # overwritten behind its back
    backend.write(0.0, 0.0)
    assert attr(motors["outB"], "duty_cycle_sp") == "0"
    assert attr(motors["outC"], "duty_cycle_sp") == "0"


def test_unchanged_duty_is_not_written_again(tree, backend):
    _, motors = tree
    backend.write(30.2, -10.0)
    assert attr(motors["outB"], "duty_cycle_sp") == "30"
    put(motors["outB"], "duty_cycle_sp", "x")
    put(motors["outC"], "duty_cycle_sp", "x")
    backend.write(29.8, -10.4)  # rounds to the same integers
    assert attr(motors["outB"], "duty_cycle_sp") == "x"
    assert attr(motors["outC"], "duty_cycle_sp") == "x"
    backend.write(31.0, -10.0)  # only the changed wheel is written
    assert attr(motors["outB"], "duty_cycle_sp") == "31"
    assert attr(motors["outC"], "duty_cycle_sp") == "x"


# -- stop and close -----------------------------------------------------------------
def test_stop_writes_zero_duty_and_stop_command(tree, backend):
    _, motors = tree
    backend.write(80.0, -80.0)
    backend.stop()
    for port in ("outB", "outC"):
        assert attr(motors[port], "duty_cycle_sp") == "0"
        assert attr(motors[port], "command") == "stop"
    backend.stop()  # idempotent
    assert attr(motors["outB"], "command") == "stop"


def test_write_after_stop_restarts_run_direct(tree, backend):
    _, motors = tree
    backend.write(50.0, 50.0)
    backend.stop()
    backend.write(50.0, 50.0)  # same value: still written
    for port in ("outB", "outC"):
        assert attr(motors[port], "command") == "run-direct"
        assert attr(motors[port], "duty_cycle_sp") == "50"


def test_close_stops_and_closes_files(tree):
    root, motors = tree
    hw = Ev3devBackend(str(root))
    handles = [m._position for m in hw.motors] + [m._duty for m in hw.motors]
    hw.write(60.0, 60.0)
    hw.close()
    assert all(h.closed for h in handles)
    assert all(m.closed for m in hw.motors)
    assert attr(motors["outB"], "command") == "stop"
    assert attr(motors["outB"], "duty_cycle_sp") == "0"
    hw.close()  # second close does not raise
    with pytest.raises(HardwareError, match="closed"):
        hw.read(0.0)


# -- disconnection ------------------------------------------------------------------
def test_read_after_unplug_raises_disconnected(tree, backend):
    _, motors = tree
    backend.read(0.0)
    unplug(backend, motors["outC"])
    with pytest.raises(HardwareError) as info:
        backend.read(0.01)
    message = str(info.value)
    assert "motor on port C disconnected" in message
    assert "position" in message
    assert isinstance(info.value.__cause__, OSError)
    assert info.value.__cause__.errno == errno.ENODEV


def test_write_after_unplug_raises_disconnected(tree, backend):
    _, motors = tree
    unplug(backend, motors["outB"])
    with pytest.raises(HardwareError, match="motor on port B disconnected"):
        backend.write(20.0, 20.0)


def test_other_os_errors_name_the_file(tree, backend):
    class Busy(NoDevice):
        def _fail(self, *args):
            raise OSError(errno.EBUSY, os.strerror(errno.EBUSY), self.path)

        seek = read = write = truncate = _fail

    backend.left._speed.close()
    backend.left._speed = Busy("x")
    with pytest.raises(HardwareError) as info:
        backend.read(0.0)
    assert "disconnected" not in str(info.value)
    assert "motor on port B: cannot read" in str(info.value)
    assert os.path.join(backend.left.path, "speed") in str(info.value)
    assert info.value.__cause__.errno == errno.EBUSY


def test_stop_and_close_never_raise_after_unplug(tree, backend, caplog):
    _, motors = tree
    backend.write(70.0, 70.0)
    unplug(backend, motors["outB"])
    backend.stop()
    backend.close()
    assert "port B" in caplog.text
    # the motor still plugged in was stopped
    assert attr(motors["outC"], "command") == "stop"
    assert attr(motors["outC"], "duty_cycle_sp") == "0"


def test_motor_directory_gone_at_start(tree):
    root, motors = tree
    shutil.rmtree(str(motors["outB"]))
    with pytest.raises(HardwareError, match=r"port B not found .*\(found: outA, outC\)"):
        Ev3devBackend(str(root))


def test_stop_all_motors(tree):
    root, motors = tree
    hw = Ev3devBackend(str(root))
    hw.write(90.0, 90.0)
    assert stop_all_motors(str(root)) == ["outA", "outB", "outC"]
    for path in motors.values():
        assert attr(path, "command") == "stop"
        assert attr(path, "duty_cycle_sp") == "0"
    hw.close()


# -- with the agent core ------------------------------------------------------------
def test_agent_core_ticks_and_odometry_moves_forward(tree):
    root, motors = tree
    config = AGENT_SCHEMA.defaults()
    hw = Ev3devBackend(str(root), left_polarity=-1, right_polarity=1)  # mirrored mounting
    core = AgentCore(config, hw)
    core.offer_command(0, (0.2, 0.0), 1.0, 0.0)  # 0.2 m/s straight ahead
    dt = 0.01
    counts = {"outB": 0.0, "outC": 0.0}
    signs = {"outB": -1, "outC": 1}
    for k in range(50):
        now = k * dt
        core.tick(now)
        for port, sign in signs.items():
            duty = sign * int(attr(motors[port], "duty_cycle_sp"))  # undo the polarity
            assert duty > 0
            # a crude motor: counts/s proportional to duty (17 rad/s at 100 %)
            speed = duty / 100.0 * config.full_duty_speed_radps * 360.0 / TWO_PI
            counts[port] += speed * dt
            put(motors[port], "position", int(round(sign * counts[port])))
            put(motors[port], "speed", int(round(sign * speed)))
        core.offer_command(k + 1, (0.2, 0.0), 1.0, now)
    x, y, theta = core.pose
    assert x > 0.05  # moved forward ~0.1 m
    assert abs(y) < 0.01 and abs(theta) < 0.1
    assert core.twist[0] > 0.1
    core.stop()
    assert attr(motors["outB"], "command") == "stop"
    hw.close()
