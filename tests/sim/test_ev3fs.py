"""Simulated EV3 motors behind a fake sysfs tree, read by the real ev3dev backend."""

import math

from agents.backends.ev3dev import Ev3devBackend
from sim.ev3fs import Ev3FsRobot


def test_the_ev3dev_backend_drives_the_simulated_robot(tmp_path):
    robot = Ev3FsRobot(str(tmp_path / "r1"), pose=(0.0, 0.0, 0.0))
    backend = Ev3devBackend(sysfs_root=str(tmp_path / "r1"))
    try:
        robot.step(100.0)
        backend.write(60.0, 60.0)  # run-direct + duty: the simulated motors turn
        for k in range(1, 101):
            robot.step(100.0 + 0.01 * k)
        reading = backend.read(101.0)
        assert reading.left_rad > 1.0 and reading.right_rad > 1.0
        assert abs(reading.left_radps - 0.6 * 16.0) < 2.0  # ~60 % of the loaded top speed
        assert robot.plant.pose[0] > 0.02  # the body moved forward (+x)
        # encoder counts are whole degrees of the plant's encoder
        assert math.isclose(
            reading.left_rad, round(math.degrees(reading.left_rad)) * math.pi / 180.0, abs_tol=1e-12
        )
        backend.stop()  # duty 0 + command stop: the simulated motors brake
        for k in range(101, 201):
            robot.step(100.0 + 0.01 * k)
        assert abs(backend.read(102.0).left_radps) < 0.1
    finally:
        backend.close()
        robot.close()
