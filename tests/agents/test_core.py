"""AgentCore (agents/core.py) with the ideal backend on a fake clock (t = k/100 s)."""

import math

import pytest

from agents.backends.ideal import IdealBackend
from agents.config import AGENT_SCHEMA
from agents.core import FLAG_SATURATED, FLAG_WATCHDOG, AgentCore
from agents.drive import twist_to_wheels, wheels_to_twist

PERIOD = 0.01  # control_period_s default


def make(**overrides):
    cfg = AGENT_SCHEMA.defaults()._replace(**overrides)
    hw = IdealBackend(
        cfg.wheel_radius_m, cfg.wheel_separation_m, cfg.full_duty_speed_radps, cfg.initial_pose
    )
    return AgentCore(cfg, hw), hw


class Driver:
    """Fake clock: tick k happens at t = k/100 s (exact decimal steps)."""

    def __init__(self, core):
        self.core = core
        self.k = 0
        self.seq = 0

    @property
    def now(self):
        return self.k / 100.0

    def run(self, n, cmd=None, ttl_s=0.25, each=None):
        """n ticks; offer `cmd` (fresh seq) before each tick when given."""
        for _ in range(n):
            if cmd is not None:
                self.seq += 1
                assert self.core.offer_command(self.seq, cmd, ttl_s, self.now)
            self.core.tick(self.now)
            if each is not None:
                each(self)
            self.k += 1


def test_no_command_no_motion_and_watchdog_flag():
    core, hw = make(initial_pose=(0.5, -0.2, 1.0))
    assert core.flags == [FLAG_WATCHDOG]  # before the first tick as well
    seen = []
    Driver(core).run(
        100, each=lambda d: seen.append((list(core.flags), core.duty_pct, core.setpoint_radps))
    )
    assert all(s == ([FLAG_WATCHDOG], (0.0, 0.0), (0.0, 0.0)) for s in seen)
    assert core.pose == (0.5, -0.2, 1.0)
    assert hw.truth_pose() == (0.5, -0.2, 1.0)
    assert core.twist == (0.0, 0.0)
    assert core.cmd_seq == -1
    assert core.ticks == 100


def test_first_tick_duty_hand_computed():
    core, hw = make()
    core.offer_command(0, (0.1, 0.0), 0.25, 0.0)
    core.tick(0.0)
    sp = 0.1 / 0.028  # 3.5714 rad/s each wheel
    assert core.setpoint_radps == pytest.approx((sp, sp))
    # dt = 0 on the first tick: duty = ff*sp + kp*e = (100/17 + 2)*3.5714 = 28.1513 %
    assert core.duty_pct == pytest.approx(((100.0 / 17.0 + 2.0) * sp,) * 2)
    assert core.flags == []
    assert core.cmd_seq == 0
    assert hw.left_radps == pytest.approx(28.151260504201684 / 100.0 * 17.0)  # 4.7857


def test_fresh_command_tracks_twist_and_odometry_advances_along_heading():
    q0 = 0.5
    core, hw = make(initial_pose=(1.0, -0.5, q0))
    d = Driver(core)
    truth_err = []
    d.run(
        201,
        cmd=(0.1, 0.0),
        each=lambda d: truth_err.append(
            max(abs(a - b) for a, b in zip(core.pose, hw.truth_pose()))
        ),
    )
    # odometry integrates exactly the arcs the ideal plant drove
    assert max(truth_err) < 1e-12
    assert core.flags == []
    # measured twist reaches the command (PID transient decays; observed 4e-6 at 2 s)
    v, w = core.twist
    assert v == pytest.approx(0.1, abs=1e-4)
    assert w == 0.0
    assert core.odometry.twist == pytest.approx((0.1, 0.0), abs=1e-4)
    # 0.1 m/s for 2 s along heading 0.5: (1 + 0.2 cos 0.5, -0.5 + 0.2 sin 0.5)
    x, y, q = core.pose
    assert x == pytest.approx(1.0 + 0.2 * math.cos(q0), abs=1e-4)
    assert y == pytest.approx(-0.5 + 0.2 * math.sin(q0), abs=1e-4)
    assert q == q0
    # and the last second alone covers 0.1 m
    before = core.pose
    d.run(100, cmd=(0.1, 0.0))
    assert math.hypot(core.pose[0] - before[0], core.pose[1] - before[1]) == pytest.approx(
        0.1, abs=1e-5
    )


def test_turning_command_follows_arc():
    core, hw = make()
    Driver(core).run(301, cmd=(0.1, 0.5))  # well under the 15 rad/s limit
    assert core.twist == pytest.approx((0.1, 0.5), abs=1e-4)
    assert core.pose == pytest.approx(hw.truth_pose(), abs=1e-12)
    left, right = core.wheel_speeds
    assert right > left  # CCW: right wheel faster


def test_saturated_straight_command_scales_to_limit():
    core, hw = make()
    flags = []
    d = Driver(core)
    d.run(101, cmd=(0.5, 0.0), each=lambda d: flags.append(list(core.flags)))
    # 0.5/0.028 = 17.857 rad/s > 15 -> both wheels scaled to 15
    assert core.setpoint_radps == pytest.approx((15.0, 15.0))
    assert all(f == [FLAG_SATURATED] for f in flags)
    assert core.saturated_ticks == 101
    assert core.wheel_speeds == pytest.approx((15.0, 15.0), abs=1e-2)
    assert core.twist[0] == pytest.approx(15.0 * 0.028, abs=1e-3)  # 0.42 m/s


def test_saturated_turn_keeps_curvature():
    core, hw = make()
    Driver(core).run(151, cmd=(0.4, 2.0))
    # wheels (0.4 -/+ 2*0.059)/0.028 = 10.0714, 18.5; scale = 15/18.5 = 0.81081
    left, right = twist_to_wheels(0.4, 2.0, 0.028, 0.118)
    scale = 15.0 / 18.5
    assert core.setpoint_radps == pytest.approx((left * scale, 15.0))  # (8.1660, 15)
    assert FLAG_SATURATED in core.flags
    sv, sw = wheels_to_twist(core.setpoint_radps[0], core.setpoint_radps[1], 0.028, 0.118)
    assert sw / sv == pytest.approx(2.0 / 0.4)  # curvature 5 1/m kept exactly
    v, w = core.twist
    assert w / v == pytest.approx(5.0, rel=1e-3)  # measured, after the PID transient
    assert v == pytest.approx(0.4 * scale, rel=1e-3)  # 0.3243 m/s


def _stop_after_commands(cmd):
    """Command `cmd` on ticks 0..100 (t = 0..1 s), then none until t = 1.6 s."""
    core, hw = make()
    d = Driver(core)
    d.run(101, cmd=cmd)
    log = []
    d.run(
        60,
        each=lambda d: log.append(
            (d.now, list(core.flags), core.setpoint_radps, core.wheel_speeds, core.pose)
        ),
    )
    return core, hw, log


def test_watchdog_stop_ramp_slope_and_robot_ends_stopped():
    core, hw, log = _stop_after_commands((0.5, 0.0))  # saturated: 15 rad/s per wheel
    cfg = core.config
    last_cmd_t = 1.0
    tripped = [t for t, flags, _, _, _ in log if FLAG_WATCHDOG in flags]
    # fresh while t <= 1.0 + 0.25, tripped from the first tick after: 1.26 s
    assert tripped[0] == pytest.approx(1.26)
    assert tripped[0] <= last_cmd_t + cfg.cmd_timeout_s + PERIOD + 1e-9
    assert all(FLAG_WATCHDOG in f for t, f, _, _, _ in log if t >= tripped[0])
    assert all(FLAG_WATCHDOG not in f for t, f, _, _, _ in log if t < tripped[0])
    # set-point ramp from 15 rad/s at stop_decel * dt = 200 * 0.01 = 2 rad/s per tick:
    # 13, 11, 9, 7, 5, 3, 1, 0
    sps = [sp[0] for t, f, sp, _, _ in log if t >= tripped[0]]
    assert sps[:9] == pytest.approx([13.0, 11.0, 9.0, 7.0, 5.0, 3.0, 1.0, 0.0, 0.0])
    slope = [(a - b) / PERIOD for a, b in zip([15.0] + sps[:6], sps[:7])]
    assert slope == pytest.approx([cfg.stop_decel_radps2] * 7)  # 200 rad/s^2
    assert all(sp[0] == sp[1] for _, _, sp, _, _ in log)
    # the measured wheels follow (one tick behind on the ideal plant), never speed up,
    # and reach zero one tick after the set-point does
    meas = [ws[0] for t, f, _, ws, _ in log if t >= tripped[0]]
    assert all(b <= a for a, b in zip(meas, meas[1:]))
    assert meas[8] == 0.0 and meas[7] > 0.0
    # average measured deceleration over the stop: 15 rad/s in 8 ticks = 187.5 rad/s^2
    assert (15.0 - meas[8]) / (8 * PERIOD) == pytest.approx(187.5, rel=0.01)
    # stopped: no motion, zero duty, integrators reset
    assert core.duty_pct == (0.0, 0.0)
    assert (hw.left_radps, hw.right_radps) == (0.0, 0.0)
    assert log[-1][4] == log[-20][4]  # pose frozen
    assert core.pid_left.integral_rad == 0.0 and core.pid_right.integral_rad == 0.0


def test_watchdog_stop_never_drives_a_wheel_backwards():
    # a saturated left turn: set-points (8.166, 15) rad/s.  While the watchdog ramps
    # both to zero no wheel may turn against its commanded direction.
    core, hw, log = _stop_after_commands((0.4, 2.0))
    ramp = [ws for t, f, _, ws, _ in log if FLAG_WATCHDOG in f]
    lefts = [ws[0] for ws in ramp]
    rights = [ws[1] for ws in ramp]
    assert min(rights) >= 0.0
    assert min(lefts) >= 0.0, "left wheel reversed during the stop: %r" % (lefts[:10],)
    assert all(b <= a for a, b in zip(lefts, lefts[1:]))
    assert (hw.left_radps, hw.right_radps) == (0.0, 0.0)


def test_short_ttl_trips_earlier():
    core, hw = make()
    core.offer_command(0, (0.1, 0.0), 0.05, 0.0)  # min(0.25, 0.05) = 0.05
    d = Driver(core)
    flags = []
    d.run(10, each=lambda d: flags.append(FLAG_WATCHDOG in core.flags))
    # fresh at t = 0 .. 0.05 (6 ticks), tripped from 0.06
    assert flags == [False] * 6 + [True] * 4


def test_resumes_on_next_fresh_command():
    core, hw = make()
    d = Driver(core)
    d.run(10, cmd=(0.1, 0.0))
    d.run(50)  # trips and stops
    assert core.flags == [FLAG_WATCHDOG] and core.wheel_speeds == (0.0, 0.0)
    d.run(100, cmd=(0.1, 0.0))
    assert core.flags == []
    assert core.twist[0] == pytest.approx(0.1, abs=1e-3)
    assert core.cmd_seq == d.seq
    assert core.watchdog.trips == 1


def test_stop_stops_backend():
    core, hw = make()
    d = Driver(core)
    d.run(50, cmd=(0.2, 0.3))
    assert hw.left_radps != 0.0 and hw.right_radps != 0.0
    core.stop()
    assert (hw.left_radps, hw.right_radps) == (0.0, 0.0)
    assert core.setpoint_radps == (0.0, 0.0)
    pose = hw.truth_pose()
    hw.read(d.now + 1.0)
    assert hw.truth_pose() == pose
