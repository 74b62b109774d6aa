"""The agent core: one tick of ``read -> backlash -> odometry -> watchdog -> PID -> write``.

:class:`AgentCore` owns the pure parts of an agent (odometry, watchdog, wheel PIDs,
saturation) and a :class:`~agents.hardware.Hardware` backend.  It never reads a clock
or touches the network: a runtime (real-time or lockstep) calls :meth:`offer_command`
with decoded commands and :meth:`tick` with the current local time.

Brick-side module: Python 3.5 compatible, standard library only.
"""

from agents.backlash import PlayOperator
from agents.drive import saturate_wheels, twist_to_wheels, wheels_to_twist
from agents.odometry import Odometry
from agents.pid import PidGains, WheelPid
from agents.watchdog import CommandWatchdog

FLAG_WATCHDOG = "watchdog"
FLAG_SATURATED = "saturated"


def ramp_down_together(left_radps, right_radps, max_step_radps):
    """Reduce both set-points by one factor so the faster drops by ``max_step_radps``.

    Both wheels reach zero on the same tick and the stop keeps the commanded
    curvature (the robot does not swerve while the watchdog stops it).
    """
    peak = max(abs(left_radps), abs(right_radps))
    if peak <= max_step_radps:
        return 0.0, 0.0
    scale = (peak - max_step_radps) / peak
    return left_radps * scale, right_radps * scale


def _stopping_duty(pid, setpoint_radps, measured_radps, dt_s):
    if setpoint_radps == 0.0:
        pid.reset()
        return 0.0
    duty = pid.step(setpoint_radps, measured_radps, dt_s)
    if duty * setpoint_radps < 0.0:
        return 0.0
    return duty


class AgentCore(object):
    """Inner loop of one robot.

    ``config`` is an agent config (see :mod:`agents.config`); ``hardware`` a backend.
    After each :meth:`tick`: ``pose`` (odometry, x_m, y_m, theta_rad), ``twist``
    (measured v_mps, w_radps), ``wheel_speeds`` (measured left/right rad/s),
    ``flags`` (list of str), ``cmd_seq`` (last applied command, -1 if none),
    ``duty_pct`` (last written duty, left/right).
    """

    def __init__(self, config, hardware):
        self.config = config
        self.hardware = hardware
        gains = PidGains(
            kp_pct_per_radps=config.pid_kp,
            ki_pct_per_rad=config.pid_ki,
            kd_pct_per_radps2=config.pid_kd,
            ff_pct_per_radps=100.0 / config.full_duty_speed_radps,
        )
        self.pid_left = WheelPid(gains)
        self.pid_right = WheelPid(gains)
        self.backlash_left = PlayOperator(config.backlash_rad)
        self.backlash_right = PlayOperator(config.backlash_rad)
        self.odometry = Odometry(
            config.wheel_radius_m, config.wheel_separation_m, config.initial_pose
        )
        self.watchdog = CommandWatchdog(config.cmd_timeout_s)
        self.setpoint_radps = (0.0, 0.0)
        self.wheel_speeds = (0.0, 0.0)
        self.duty_pct = (0.0, 0.0)
        self.flags = [FLAG_WATCHDOG]
        self.cmd_seq = -1
        self.saturated_ticks = 0
        self.ticks = 0
        self._last_s = None

    # -- inputs -----------------------------------------------------------------
    def offer_command(self, seq, twist, ttl_s, now_s, epoch=-1):
        """Hand over a decoded command (its coordinator's ``epoch``: -1 none) received at
        local time ``now_s``; True if taken (why not: ``watchdog.refusal``)."""
        return self.watchdog.offer(seq, twist, ttl_s, now_s, epoch)

    # -- the loop ---------------------------------------------------------------
    def tick(self, now_s):
        """Run one inner-loop step at local time ``now_s`` (seconds, monotonic)."""
        cfg = self.config
        dt = 0.0 if self._last_s is None else max(0.0, now_s - self._last_s)
        self._last_s = now_s
        reading = self.hardware.read(now_s)
        self.odometry.update(
            self.backlash_left.update(reading.left_rad),
            self.backlash_right.update(reading.right_rad),
            dt,
        )
        self.wheel_speeds = (reading.left_radps, reading.right_radps)

        flags = []
        twist = self.watchdog.check(now_s)
        if twist is None:
            flags.append(FLAG_WATCHDOG)
            left, right = ramp_down_together(
                self.setpoint_radps[0], self.setpoint_radps[1], cfg.stop_decel_radps2 * dt
            )
        else:
            self.cmd_seq = self.watchdog.last_seq
            left, right = twist_to_wheels(
                twist[0], twist[1], cfg.wheel_radius_m, cfg.wheel_separation_m
            )
            left, right, saturated = saturate_wheels(left, right, cfg.max_wheel_speed_radps)
            if saturated:
                flags.append(FLAG_SATURATED)
                self.saturated_ticks += 1
        self.setpoint_radps = (left, right)

        if twist is None:
            # stopping: a wheel whose set-point reached zero brakes (duty 0, PID reset),
            # and no wheel is ever driven against its set-point's direction
            duty = (
                _stopping_duty(self.pid_left, left, reading.left_radps, dt),
                _stopping_duty(self.pid_right, right, reading.right_radps, dt),
            )
        else:
            duty = (
                self.pid_left.step(left, reading.left_radps, dt),
                self.pid_right.step(right, reading.right_radps, dt),
            )
        self.hardware.write(duty[0], duty[1])
        self.duty_pct = duty
        self.flags = flags
        self.ticks += 1

    def stop(self):
        """Stop the motors (called on exit, on error and on signals)."""
        self.setpoint_radps = (0.0, 0.0)
        self.hardware.stop()

    # -- outputs ----------------------------------------------------------------
    @property
    def pose(self):
        return self.odometry.pose

    @property
    def twist(self):
        """Measured body twist ``(v_mps, w_radps)`` from the wheel speed readings."""
        return wheels_to_twist(
            self.wheel_speeds[0],
            self.wheel_speeds[1],
            self.config.wheel_radius_m,
            self.config.wheel_separation_m,
        )
