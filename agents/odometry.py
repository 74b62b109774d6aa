"""Wheel odometry by exact arc integration.

Given the change of the left and right wheel angles over one step, the robot moved
along a circular arc (constant wheel speeds over the step).  With
``ds = r (dl + dr) / 2`` and ``dq = r (dr - dl) / b`` the exact pose update is::

    dq != 0:  x += ds/dq * (sin(q + dq) - sin(q)),  y -= ds/dq * (cos(q + dq) - cos(q))
    dq == 0:  x += ds cos(q),                        y += ds sin(q)

(for tiny ``dq`` a series form avoids the 0/0).  The twist is estimated as
``(ds/dt, dq/dt)`` using the explicit step length ``dt``.

Pure: no clock.  Brick-side module (Python 3.5).
"""

from protocol.mathutil import integrate_arc


class Odometry(object):
    """Integrates wheel angles (rad, already backlash-compensated) into a pose.

    ``pose`` is ``(x_m, y_m, theta_rad)`` in the odometry frame (REP-103), theta
    wrapped to (-pi, pi]; ``twist`` is ``(v_mps, w_radps)`` over the last step.
    """

    __slots__ = (
        "wheel_radius_m",
        "wheel_separation_m",
        "x_m",
        "y_m",
        "theta_rad",
        "v_mps",
        "w_radps",
        "_last_left_rad",
        "_last_right_rad",
    )

    def __init__(self, wheel_radius_m, wheel_separation_m, pose=(0.0, 0.0, 0.0)):
        if not wheel_radius_m > 0.0 or not wheel_separation_m > 0.0:
            raise ValueError("wheel radius and separation must be > 0")
        self.wheel_radius_m = float(wheel_radius_m)
        self.wheel_separation_m = float(wheel_separation_m)
        self.reset(pose)

    def reset(self, pose=(0.0, 0.0, 0.0)):
        """Set the pose; the next update only records the wheel angles."""
        self.x_m, self.y_m, self.theta_rad = float(pose[0]), float(pose[1]), float(pose[2])
        self.v_mps = 0.0
        self.w_radps = 0.0
        self._last_left_rad = None
        self._last_right_rad = None

    @property
    def pose(self):
        return (self.x_m, self.y_m, self.theta_rad)

    @property
    def twist(self):
        return (self.v_mps, self.w_radps)

    def update(self, left_rad, right_rad, dt_s):
        """Advance the pose with the new absolute wheel angles after a step of ``dt_s``."""
        if self._last_left_rad is None:
            self._last_left_rad, self._last_right_rad = left_rad, right_rad
            return self.pose
        d_left = left_rad - self._last_left_rad
        d_right = right_rad - self._last_right_rad
        self._last_left_rad, self._last_right_rad = left_rad, right_rad
        ds, dq = arc_step(d_left, d_right, self.wheel_radius_m, self.wheel_separation_m)
        self.x_m, self.y_m, self.theta_rad = integrate_arc(
            self.x_m, self.y_m, self.theta_rad, ds, dq
        )
        if dt_s > 0.0:
            self.v_mps = ds / dt_s
            self.w_radps = dq / dt_s
        return self.pose


def arc_step(d_left_rad, d_right_rad, wheel_radius_m, wheel_separation_m):
    """Return ``(ds_m, dq_rad)`` travelled for wheel angle increments."""
    ds = 0.5 * wheel_radius_m * (d_left_rad + d_right_rad)
    dq = wheel_radius_m * (d_right_rad - d_left_rad) / wheel_separation_m
    return ds, dq
