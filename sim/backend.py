"""The ``sim`` hardware backend: the real agent code driving a simulated EV3 robot.

:class:`SimBackend` implements :class:`agents.hardware.Hardware` over a
:class:`sim.plant.RobotPlant`: ``read(now_s)`` first integrates the plant up to ``now_s``
(with the duty written last), then returns the quantised encoder angles and speed readings;
``write`` applies duty cycles (rounded to whole percent, as ev3dev takes them); ``stop``
writes zero duty, which brakes the motors.  ``truth_pose`` is the plant's ground truth,
published on the ``truth`` key for evaluation and never used for control.

The plant's clock is the agent's: the first ``read`` sets the offset, so a real-time agent
(monotonic clock) and the lockstep runner (virtual clock from 0) both work.
"""

from __future__ import annotations

from agents.hardware import Hardware, WheelReading
from protocol.errors import HardwareError
from sim.plant import RobotPlant

__all__ = ["SimBackend"]


class SimBackend(Hardware):
    """Hardware over ``plant`` (a :class:`~sim.plant.RobotPlant`)."""

    name = "sim"

    def __init__(self, plant: RobotPlant) -> None:
        self.plant = plant
        self._origin_s: float | None = None
        self._closed = False

    def _plant_time(self, now_s: float) -> float:
        origin_s = self._origin_s
        if origin_s is None:
            origin_s = self._origin_s = now_s - self.plant.t_s
        return now_s - origin_s

    def read(self, now_s: float) -> WheelReading:
        if self._closed:
            raise HardwareError("sim backend is closed")
        self.plant.advance_to(self._plant_time(now_s))
        left, right = self.plant.encoders()
        left_speed, right_speed = self.plant.speeds()
        return WheelReading(left, right, left_speed, right_speed)

    def write(self, left_pct: float, right_pct: float) -> None:
        if self._closed:
            raise HardwareError("sim backend is closed")
        try:
            self.plant.set_duty(left_pct, right_pct)
        except (TypeError, ValueError) as exc:
            raise HardwareError("sim backend: invalid duty %r, %r" % (left_pct, right_pct)) from exc

    def stop(self) -> None:
        self.plant.set_duty(0.0, 0.0)

    def close(self) -> None:
        self.stop()
        self._closed = True

    def truth_pose(self):
        return self.plant.pose
