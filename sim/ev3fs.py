"""``cluster sim ev3fs``: simulated EV3 robots behind fake ev3dev sysfs trees.

For end-to-end tests of the real brick agent (the bundle, its ev3dev backend, the UDP link
and the gateway) without a brick: each robot gets ``DIR/<id>/tacho-motor/motor0`` (port
``outB``, left wheel) and ``motor1`` (``outC``, right wheel) with the attribute files the
ev3dev backend uses.  A real-time loop reads every ``duty_cycle_sp`` (and ``command``:
anything but ``run-direct`` means duty 0), drives a :class:`sim.plant.RobotPlant` with it,
and writes back ``position`` (whole counts, 360 per turn, the plant's encoder) and ``speed``
(counts/s) in place, so an agent that keeps the files open sees them change.

Values are written fixed-width in one ``write`` each (the ev3dev backend strips the
padding), so a reader never sees a half-written number.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

from sim.backend import SimBackend
from sim.plant import PlantParams, RobotPlant

__all__ = ["Ev3FsRobot", "run_ev3fs"]

_PORTS = (("motor0", "outB"), ("motor1", "outC"))
_WIDTH = 12


def _write(path: str, value: str) -> None:
    with open(path, "w") as fh:
        fh.write(value + "\n")


class _HotFile:
    """An attribute file rewritten in place (same inode) with a fixed-width value."""

    def __init__(self, path: str, initial: int) -> None:
        _write(path, str(initial).ljust(_WIDTH))
        self.handle = open(path, "r+")

    def put(self, value: int) -> None:
        self.handle.seek(0)
        self.handle.write(str(value).ljust(_WIDTH) + "\n")
        self.handle.flush()

    def get(self) -> str:
        self.handle.seek(0)
        return self.handle.read().strip()

    def close(self) -> None:
        self.handle.close()


@dataclass(frozen=True)
class _MotorFiles:
    """One motor's files: the three kept open (rewritten or read in place every step) and
    the path of ``command``, read afresh on every step."""

    position: _HotFile
    speed: _HotFile
    duty: _HotFile
    command_path: str


class Ev3FsRobot:
    """One simulated robot and its sysfs tree under ``root`` (``root/tacho-motor/...``)."""

    def __init__(self, root: str, pose=(0.0, 0.0, 0.0), params: PlantParams | None = None):
        self.root = root
        self.plant = RobotPlant(params or PlantParams(), pose=pose)
        self.backend = SimBackend(self.plant)  # the plant's sensors, as the agent would see
        self.files: list[_MotorFiles] = []
        for name, port in _PORTS:
            d = os.path.join(root, "tacho-motor", name)
            os.makedirs(d, exist_ok=True)
            for attr, value in (
                ("address", "ev3-ports:" + port),
                ("driver_name", "lego-ev3-l-motor"),
                ("count_per_rot", "360"),
                ("command", ""),
                ("stop_action", "coast"),
                ("polarity", "normal"),
            ):
                _write(os.path.join(d, attr), value)
            self.files.append(
                _MotorFiles(
                    position=_HotFile(os.path.join(d, "position"), 0),
                    speed=_HotFile(os.path.join(d, "speed"), 0),
                    duty=_HotFile(os.path.join(d, "duty_cycle_sp"), 0),
                    command_path=os.path.join(d, "command"),
                )
            )

    def _duty(self, files: _MotorFiles) -> float:
        with open(files.command_path) as fh:
            running = fh.read().strip() == "run-direct"
        try:
            return float(int(files.duty.get() or 0)) if running else 0.0
        except ValueError:
            return 0.0

    def step(self, now_s: float) -> None:
        """Apply the written duties, advance the plant to ``now_s``, publish the sensors."""
        reading = self.backend.read(now_s)
        self.backend.write(self._duty(self.files[0]), self._duty(self.files[1]))
        deg = 180.0 / math.pi
        for files, angle, speed in (
            (self.files[0], reading.left_rad, reading.left_radps),
            (self.files[1], reading.right_rad, reading.right_radps),
        ):
            files.position.put(int(round(angle * deg)))
            files.speed.put(int(round(speed * deg)))

    def close(self) -> None:
        for files in self.files:
            for hot in (files.position, files.speed, files.duty):
                hot.close()


def run_ev3fs(out_dir: str, robots, stop, period_s: float = 0.002) -> dict:
    """Serve ``robots`` (``[(id, pose)]``) under ``out_dir/<id>`` until ``stop()``."""
    sims = {rid: Ev3FsRobot(os.path.join(out_dir, rid), pose) for rid, pose in robots}
    try:
        while not stop():
            now = time.monotonic()
            for sim in sims.values():
                sim.step(now)
            time.sleep(period_s)
    finally:
        for sim in sims.values():
            sim.close()
    return sims
