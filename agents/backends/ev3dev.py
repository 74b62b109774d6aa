"""LEGO EV3 backend: two tacho motors driven through the ev3dev sysfs interface.

Sysfs layout (ev3dev, kernel ``4.14-ev3dev``)::

    <sysfs_root>/tacho-motor/motor<N>/    N is an enumeration index, NOT the port: it
                                          grows with every plug-in, motor5 may be outB
        address         "ev3-ports:outB"  (read-only; the port is the last ":" field)
        driver_name     "lego-ev3-l-motor"
        count_per_rot   360 on the EV3 large and medium motor (read once; 360 if absent)
        position        tacho counts, int (read every tick; never written here)
        speed           counts/s, int     (read every tick)
        duty_cycle_sp   -100..100, int    (written every tick it changes)
        command         run-direct | stop | ...   (written at start and stop only)
        stop_action     coast | brake | hold
        polarity        normal | inversed (set to "normal" if present, see below)

The motors are found by their ``address`` (``outA``..``outD``), never by the directory
name.  Directories without an ``address`` file, or not named ``motor*``, are ignored.

Units.  Counts become radians only in :meth:`Ev3devBackend.read`:
``rad = (position - position_at_start) * 2 pi / count_per_rot * polarity`` and
``rad/s = speed * 2 pi / count_per_rot * polarity``.  Wheel angles are zero at start
(``position`` cannot be written while a motor runs, so the backend keeps the start
offset instead of resetting the counter); the agent's odometry only uses differences.

Polarity.  ``left_polarity`` / ``right_polarity`` (+1 or -1) are applied in software to
both the readings and the duty, so that positive always means "this wheel drives the
robot forward".  The kernel's own ``polarity`` attribute is reset to ``normal`` at start
(it persists between processes and would otherwise silently double-invert).

Order of commands at start, per motor: ``stop_action`` = ``brake`` (a stopped motor
shorts its windings: it stops quickly but holds no position and draws no current,
unlike ``hold``; unlike ``coast`` the robot does not roll on), ``polarity`` = ``normal``,
``duty_cycle_sp`` = 0, then ``command`` = ``run-direct`` (so the motor never starts
with a stale duty left by an earlier process).  In ``run-direct`` a write to
``duty_cycle_sp`` takes effect immediately: it is the lowest-latency actuation.
:meth:`Ev3devBackend.write` after :meth:`Ev3devBackend.stop` re-issues this sequence.

File handling.  The hot files (``position``, ``speed``, ``duty_cycle_sp``) are opened
once, unbuffered; a read is ``seek(0)`` + one ``read``, a write is ``seek(0)`` + one
``write`` of the integer as ASCII text (sysfs wants the whole value in one write).  The
duty file is truncated after a write only when the new text is shorter than the
previous one (first write included): kernfs accepts and ignores size changes (as with
``open(..., "w")``), and the regular files of a fake tree under test stay exact.  An
unchanged integer duty is not written again (saves syscalls on the 300 MHz brick);
the first write always happens.

Errors.  ``ENODEV`` / ``ENOENT`` / ``ENXIO`` (what an open attribute of an unplugged
motor returns) become ``HardwareError("motor on port B disconnected (...)")``; other
``OSError``\\ s a ``HardwareError`` naming the file; a non-integer content a
``HardwareError`` naming the file.  :meth:`Ev3devBackend.stop` never raises.

Exit.  A motor keeps its last duty when the process dies, so :meth:`close` (and
:meth:`stop`) write duty 0 and ``command`` = ``stop`` to both motors; the runtime
calls it on every exit path, and :func:`stop_all_motors` (``python3 -m
agents.backends.ev3dev --stop-all``) stops every tacho motor for a systemd
``ExecStopPost`` after a crash or ``SIGKILL``.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import errno
import io
import logging
import math
import os
import sys

from agents.hardware import Hardware, WheelReading
from protocol import ev3
from protocol.errors import ConfigError, HardwareError

log = logging.getLogger(__name__)

PORTS = ("outA", "outB", "outC", "outD")
DEFAULT_COUNT_PER_ROT = ev3.COUNT_PER_ROT
STOP_ACTION = "brake"
DISCONNECTED_ERRNOS = (errno.ENODEV, errno.ENOENT, errno.ENXIO)
_READ_SIZE = 64


def normalize_port(port):
    """``"B"``, ``"b"``, ``"outB"`` -> ``"outB"``; ConfigError for anything else."""
    text = str(port).strip()
    if text[:3].lower() == "out":
        text = text[3:]
    name = "out" + text.upper()
    if name not in PORTS:
        raise ConfigError("motor port %r is not one of A, B, C, D" % (port,))
    return name


def _short(port):
    return port[3:]


def _motor_sort_key(name):
    digits = name[len("motor") :]
    return (int(digits) if digits.isdigit() else sys.maxsize, name)


def _read_text(path):
    with open(path, "r") as handle:
        return handle.read().strip()


def _write_attr(path, text):
    """One ``write`` of ``text`` to an existing attribute file (never creates it)."""
    fd = os.open(path, os.O_WRONLY | os.O_TRUNC)
    try:
        os.write(fd, text.encode("ascii"))
    finally:
        os.close(fd)


def discover_motors(sysfs_root):
    """Map port (``outA``..) -> motor directory for every tacho motor under ``sysfs_root``.

    Directories are visited in numeric order; the first motor claiming a port wins.
    A missing ``tacho-motor`` class directory yields an empty map.
    """
    class_dir = os.path.join(sysfs_root, "tacho-motor")
    try:
        names = os.listdir(class_dir)
    except OSError as exc:
        if exc.errno in DISCONNECTED_ERRNOS or exc.errno == errno.ENOTDIR:
            return {}
        raise HardwareError("cannot list %s: %s" % (class_dir, exc)) from exc
    found = {}
    for name in sorted((n for n in names if n.startswith("motor")), key=_motor_sort_key):
        motor_dir = os.path.join(class_dir, name)
        if not os.path.isdir(motor_dir):
            continue
        try:
            address = _read_text(os.path.join(motor_dir, "address"))
        except OSError:  # no address (or vanished meanwhile): not a usable motor
            continue
        port = address.split(":")[-1].strip()
        if port in PORTS and port not in found:
            found[port] = motor_dir
    return found


class TachoMotor(object):
    """One ev3dev tacho motor in ``run-direct`` mode, with its hot files kept open.

    ``polarity`` (+1/-1) is applied to readings and duty.  Used by
    :class:`Ev3devBackend`; constructing it configures and starts the motor.
    """

    def __init__(self, port, path, polarity=1):
        self.port = port
        self.path = path
        self.polarity = polarity
        self.count_per_rot = DEFAULT_COUNT_PER_ROT
        self.rad_per_count = 2.0 * math.pi / DEFAULT_COUNT_PER_ROT
        self.position_at_start = 0
        self.running = False
        self.last_duty = None  # last integer duty written; None forces the next write
        self._last_len = None  # length of the last duty text written
        self._position = None
        self._speed = None
        self._duty = None
        try:
            self._open()
        except HardwareError:
            self.close_files()
            raise

    # -- set-up -----------------------------------------------------------------
    def _attr(self, name):
        return os.path.join(self.path, name)

    def _open(self):
        counts = self._read_once("count_per_rot", optional=True)
        if counts is not None:
            if counts <= 0:
                raise HardwareError(
                    "motor on port %s: %s holds %d, not a positive count"
                    % (_short(self.port), self._attr("count_per_rot"), counts)
                )
            self.count_per_rot = counts
        self.rad_per_count = 2.0 * math.pi / self.count_per_rot
        self._position = self._open_file("position", "rb")
        self._speed = self._open_file("speed", "rb")
        self._duty = self._open_file("duty_cycle_sp", "r+b")
        self.position_at_start = self._read_int(self._position, "position")
        self.start()

    def _open_file(self, name, mode):
        try:
            return io.FileIO(self._attr(name), mode)
        except OSError as exc:
            raise self._error("open", name, exc) from exc

    def _read_once(self, name, optional=False):
        path = self._attr(name)
        try:
            text = _read_text(path)
        except OSError as exc:
            if optional and exc.errno == errno.ENOENT and os.path.isdir(self.path):
                return None
            raise self._error("read", name, exc) from exc
        return self._parse(text, name)

    def _write_text(self, name, text, optional=False):
        """Open, write ``text`` in one write, close (rarely written attributes)."""
        path = self._attr(name)
        if optional and not os.path.exists(path):
            return
        try:
            _write_attr(path, text)
        except OSError as exc:
            raise self._error("write", name, exc) from exc

    def start(self):
        """``stop_action`` brake, ``polarity`` normal, duty 0, then ``run-direct``."""
        self._write_text("stop_action", STOP_ACTION, optional=True)
        self._write_text("polarity", "normal", optional=True)
        self.last_duty = None
        self.write_duty(0)
        self._write_text("command", "run-direct")
        self.running = True
        self.last_duty = None  # the first write after start always happens

    # -- errors -----------------------------------------------------------------
    def _error(self, action, name, exc):
        path = self._attr(name)
        if exc.errno in DISCONNECTED_ERRNOS:
            err = HardwareError(
                "motor on port %s disconnected (%s %s: %s)" % (_short(self.port), action, path, exc)
            )
        else:
            err = HardwareError(
                "motor on port %s: cannot %s %s: %s" % (_short(self.port), action, path, exc)
            )
        return err

    def _parse(self, raw, name):
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        try:
            return int(raw.strip())
        except ValueError as exc:
            raise HardwareError(
                "motor on port %s: %s holds %r, not an integer"
                % (_short(self.port), self._attr(name), raw)
            ) from exc

    # -- hot path ---------------------------------------------------------------
    def _read_int(self, handle, name):
        if handle is None:
            raise HardwareError(
                "motor on port %s: %s is closed" % (_short(self.port), self._attr(name))
            )
        try:
            handle.seek(0)
            raw = handle.read(_READ_SIZE)
        except OSError as exc:
            raise self._error("read", name, exc) from exc
        return self._parse(raw, name)

    def read(self):
        """``(angle_rad, speed_radps)``, polarity applied, angle relative to start."""
        position = self._read_int(self._position, "position")
        speed = self._read_int(self._speed, "speed")
        scale = self.rad_per_count * self.polarity
        return (position - self.position_at_start) * scale, speed * scale

    def write_duty(self, duty):
        """Write the integer ``duty`` (already clamped, polarity applied) unless unchanged."""
        if duty == self.last_duty:
            return False
        if self._duty is None:
            raise HardwareError(
                "motor on port %s: %s is closed" % (_short(self.port), self._attr("duty_cycle_sp"))
            )
        data = str(duty).encode("ascii")
        try:
            self._duty.seek(0)
            self._duty.write(data)
            if self._last_len is None or len(data) < self._last_len:
                self._duty.truncate(len(data))
        except OSError as exc:
            self.last_duty = None
            raise self._error("write", "duty_cycle_sp", exc) from exc
        self.last_duty = duty
        self._last_len = len(data)
        return True

    # -- shutdown ---------------------------------------------------------------
    def stop(self):
        """Duty 0 and ``command`` stop; never raises (errors are logged)."""
        self.running = False
        try:
            if self._duty is not None:
                self.last_duty = None
                self.write_duty(0)
            else:
                self._write_text("duty_cycle_sp", "0")
        except (OSError, ValueError) as exc:
            log.warning("motor on port %s: stop: cannot zero the duty: %s", _short(self.port), exc)
        try:
            self._write_text("command", "stop")
        except (OSError, ValueError) as exc:
            log.warning(
                "motor on port %s: stop: cannot write the stop command: %s", _short(self.port), exc
            )
        self.last_duty = None

    def close_files(self):
        for attr in ("_position", "_speed", "_duty"):
            handle = getattr(self, attr)
            setattr(self, attr, None)
            if handle is not None:
                try:
                    handle.close()
                except OSError as exc:
                    log.warning("motor on port %s: close: %s", _short(self.port), exc)

    @property
    def closed(self):
        return self._position is None and self._speed is None and self._duty is None


class Ev3devBackend(Hardware):
    """Two EV3 tacho motors on ``left_port`` / ``right_port`` (``"A"``..``"D"``).

    ``sysfs_root`` is the sysfs class directory (``/sys/class``; a fake tree in tests).
    ``left_polarity`` / ``right_polarity`` are +1 or -1 so that a positive duty drives
    the robot forward.  Raises HardwareError if a motor is missing or unreadable.
    """

    name = "ev3dev"

    def __init__(
        self,
        sysfs_root="/sys/class",
        left_port="B",
        right_port="C",
        left_polarity=1,
        right_polarity=1,
    ):
        self.sysfs_root = sysfs_root
        self.left_port = normalize_port(left_port)
        self.right_port = normalize_port(right_port)
        if self.left_port == self.right_port:
            raise ConfigError("left and right motor share port %s" % _short(self.left_port))
        for label, value in (("left_polarity", left_polarity), ("right_polarity", right_polarity)):
            if value not in (1, -1):
                raise ConfigError("%s must be 1 or -1, not %r" % (label, value))
        found = discover_motors(sysfs_root)
        class_dir = os.path.join(sysfs_root, "tacho-motor")
        for port in (self.left_port, self.right_port):
            if port not in found:
                raise HardwareError(
                    "motor on port %s not found under %s (found: %s)"
                    % (_short(port), class_dir, ", ".join(sorted(found)) or "none")
                )
        self.left = TachoMotor(self.left_port, found[self.left_port], int(left_polarity))
        try:
            self.right = TachoMotor(self.right_port, found[self.right_port], int(right_polarity))
        except HardwareError:
            self.left.stop()
            self.left.close_files()
            raise
        self.motors = (self.left, self.right)

    def read(self, now_s):
        left_rad, left_radps = self.left.read()
        right_rad, right_radps = self.right.read()
        return WheelReading(left_rad, right_rad, left_radps, right_radps)

    def write(self, left_pct, right_pct):
        for motor, pct in ((self.left, left_pct), (self.right, right_pct)):
            if not motor.running:
                motor.start()
            pct = float(pct)
            if pct != pct:  # NaN from a broken controller: do not drive
                pct = 0.0
            pct = max(-100.0, min(100.0, pct)) * motor.polarity
            motor.write_duty(int(round(pct)))

    def stop(self):
        for motor in self.motors:
            try:
                motor.stop()
            except Exception as exc:  # stop must never raise
                log.warning("motor on port %s: stop failed: %s", _short(motor.port), exc)

    def close(self):
        self.stop()
        for motor in self.motors:
            motor.close_files()


def stop_all_motors(sysfs_root="/sys/class"):
    """Write duty 0 and ``stop`` to every tacho motor (systemd ``ExecStopPost``).

    Returns the ports stopped; never raises for a single motor.
    """
    stopped = []
    for port, path in sorted(discover_motors(sysfs_root).items()):
        ok = True
        for name, text in (("duty_cycle_sp", "0"), ("command", "stop")):
            try:
                _write_attr(os.path.join(path, name), text)
            except OSError as exc:
                ok = False
                log.warning("motor on port %s: %s: %s", _short(port), name, exc)
        if ok:
            stopped.append(port)
    return stopped


if __name__ == "__main__":
    if sys.argv[1:] == ["--stop-all"]:
        print("stopped: %s" % (", ".join(stop_all_motors()) or "none"))
    else:
        sys.stderr.write("usage: python3 -m agents.backends.ev3dev --stop-all\n")
        sys.exit(2)
