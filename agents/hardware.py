"""The hardware seam of an agent (ros2_control style ``read`` / ``write``).

A backend owns the motors and encoders of one differential-drive robot.  The agent
calls, once per tick::

    reading = hardware.read(now_s)     # wheel angles and speeds, SI units
    ...pure update...
    hardware.write(left_pct, right_pct)

and ``hardware.stop()`` on exit or error.  Degrees, encoder counts, gearing and
motor polarity are the backend's business only; everything above this seam is in
radians, rad/s and percent duty.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import abc
import collections

#: One sample of both wheels: angles in rad (positive = the wheel turning the robot
#: forward), speeds in rad/s.
WheelReading = collections.namedtuple("WheelReading", "left_rad right_rad left_radps right_radps")


class Hardware(metaclass=abc.ABCMeta):
    """Interface every backend implements.  Methods raise HardwareError on failure."""

    #: short backend name, reported in the agent's ``info`` message
    name = "abstract"

    @abc.abstractmethod
    def read(self, now_s):
        """Return a :class:`WheelReading` taken at local time ``now_s`` (seconds)."""

    @abc.abstractmethod
    def write(self, left_pct, right_pct):
        """Apply motor duty cycles in percent (-100..100, positive drives forward)."""

    @abc.abstractmethod
    def stop(self):
        """Stop both motors now (idempotent, must not raise)."""

    def close(self):
        """Stop the motors and release resources."""
        self.stop()

    def truth_pose(self):
        """Ground-truth pose ``(x_m, y_m, theta_rad)`` for simulated backends, else None."""
        return None
