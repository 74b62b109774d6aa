"""Wheel-speed PID controller (the agent's inner loop).

Output is a motor duty cycle in percent (-100..100).  Structure, per step of
length ``dt_s``::

    error  = setpoint - measured                       (rad/s)
    duty   = ff * setpoint + kp * error + ki * I - kd * d(measured)/dt
    I     += error * dt   only while the output is not saturated in the same
                          direction as the error (conditional-integration anti-windup)

* feed-forward ``ff_pct_per_radps`` maps the set-point to the duty an unloaded motor
  needs (100 % / no-load speed), so the feedback terms only correct the remainder;
* the derivative acts on the measurement, not the error, so set-point steps do not
  kick the output;
* the output is clamped to ``[-limit_pct, limit_pct]``.

Pure: no clock; time comes in as ``dt_s``.  Brick-side module (Python 3.5).
"""

from protocol import ev3


class PidGains(object):
    """Gains of :class:`WheelPid`.

    ``kp_pct_per_radps``  proportional gain, % duty per rad/s of error;
    ``ki_pct_per_rad``    integral gain, % duty per rad of integrated error;
    ``kd_pct_per_radps2`` derivative gain on the measurement, % duty per rad/s^2;
    ``ff_pct_per_radps``  feed-forward, % duty per rad/s of set-point;
    ``limit_pct``         output clamp, % (0 < limit <= 100).
    """

    __slots__ = (
        "kp_pct_per_radps",
        "ki_pct_per_rad",
        "kd_pct_per_radps2",
        "ff_pct_per_radps",
        "limit_pct",
    )

    def __init__(
        self,
        kp_pct_per_radps=2.0,
        ki_pct_per_rad=20.0,
        kd_pct_per_radps2=0.0,
        ff_pct_per_radps=100.0 / ev3.NO_LOAD_SPEED_RADPS,
        limit_pct=100.0,
    ):
        for name, value in (
            ("kp_pct_per_radps", kp_pct_per_radps),
            ("ki_pct_per_rad", ki_pct_per_rad),
            ("kd_pct_per_radps2", kd_pct_per_radps2),
            ("ff_pct_per_radps", ff_pct_per_radps),
        ):
            if not value >= 0.0:
                raise ValueError("PID gain %s must be >= 0, got %r" % (name, value))
        if not 0.0 < limit_pct <= 100.0:
            raise ValueError("PID limit_pct must be in (0, 100], got %r" % (limit_pct,))
        self.kp_pct_per_radps = float(kp_pct_per_radps)
        self.ki_pct_per_rad = float(ki_pct_per_rad)
        self.kd_pct_per_radps2 = float(kd_pct_per_radps2)
        self.ff_pct_per_radps = float(ff_pct_per_radps)
        self.limit_pct = float(limit_pct)


class WheelPid(object):
    """Speed PID for one wheel.  ``step(setpoint, measured, dt) -> duty_pct``."""

    __slots__ = ("gains", "integral_rad", "_last_measured", "saturated")

    def __init__(self, gains):
        self.gains = gains
        self.reset()

    def reset(self):
        """Forget the integral and the derivative history (e.g. after a stop)."""
        self.integral_rad = 0.0
        self._last_measured = None
        self.saturated = False

    def step(self, setpoint_radps, measured_radps, dt_s):
        """Return the duty cycle in % for one control step of ``dt_s`` seconds (> 0)."""
        g = self.gains
        error = setpoint_radps - measured_radps
        if self._last_measured is None or dt_s <= 0.0:
            derivative = 0.0
        else:
            derivative = (measured_radps - self._last_measured) / dt_s
        self._last_measured = measured_radps
        base = (
            g.ff_pct_per_radps * setpoint_radps
            + g.kp_pct_per_radps * error
            - g.kd_pct_per_radps2 * derivative
        )
        candidate_integral = self.integral_rad + error * max(dt_s, 0.0)
        out = base + g.ki_pct_per_rad * candidate_integral
        limit = g.limit_pct
        if out > limit:
            # integrate only if it pulls the output back inside the limit
            if error < 0.0:
                self.integral_rad = candidate_integral
            out = limit
            self.saturated = True
        elif out < -limit:
            if error > 0.0:
                self.integral_rad = candidate_integral
            out = -limit
            self.saturated = True
        else:
            self.integral_rad = candidate_integral
            self.saturated = False
        return out
