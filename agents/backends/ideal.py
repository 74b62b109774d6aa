"""Ideal kinematic differential-drive plant.

Each wheel turns at ``duty / 100 * full_duty_speed_radps`` instantly (no inertia, no
play, no quantisation); the body follows the wheels by exact arc integration.  With
the PID's feed-forward matched to ``full_duty_speed_radps`` the wheels follow their
speed set-points exactly, within the duty limit.  It is the stand-in robot of the
walking skeleton; the EV3 motor model lives in the simulator.

Brick-side module: Python 3.5 compatible, standard library only.
"""

from agents.hardware import Hardware, WheelReading
from agents.odometry import arc_step
from protocol import ev3
from protocol.mathutil import integrate_arc


class IdealBackend(Hardware):
    """Ideal plant starting at ``pose`` = (x_m, y_m, theta_rad)."""

    name = "ideal"

    def __init__(
        self,
        wheel_radius_m,
        wheel_separation_m,
        full_duty_speed_radps=ev3.NO_LOAD_SPEED_RADPS,
        pose=(0.0, 0.0, 0.0),
    ):
        self.wheel_radius_m = float(wheel_radius_m)
        self.wheel_separation_m = float(wheel_separation_m)
        self.full_duty_speed_radps = float(full_duty_speed_radps)
        self.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.left_rad = 0.0
        self.right_rad = 0.0
        self.left_radps = 0.0
        self.right_radps = 0.0
        self._last_s = None

    def read(self, now_s):
        if self._last_s is not None and now_s > self._last_s:
            dt = now_s - self._last_s
            d_left = self.left_radps * dt
            d_right = self.right_radps * dt
            self.left_rad += d_left
            self.right_rad += d_right
            ds, dq = arc_step(d_left, d_right, self.wheel_radius_m, self.wheel_separation_m)
            self.pose = integrate_arc(self.pose[0], self.pose[1], self.pose[2], ds, dq)
        self._last_s = now_s if self._last_s is None else max(self._last_s, now_s)
        return WheelReading(self.left_rad, self.right_rad, self.left_radps, self.right_radps)

    def write(self, left_pct, right_pct):
        left_pct = max(-100.0, min(100.0, left_pct))
        right_pct = max(-100.0, min(100.0, right_pct))
        self.left_radps = left_pct / 100.0 * self.full_duty_speed_radps
        self.right_radps = right_pct / 100.0 * self.full_duty_speed_radps

    def stop(self):
        self.left_radps = 0.0
        self.right_radps = 0.0

    def truth_pose(self):
        return self.pose
