"""WheelPid / PidGains (agents/pid.py): hand-computed steps, clamp, anti-windup."""

import math

import pytest

from agents.pid import PidGains, WheelPid

FF = 100.0 / 17.0  # default feed-forward, % per rad/s (100 % at the 17 rad/s no-load speed)


def make(**kw):
    return WheelPid(PidGains(**kw))


def test_default_gains_one_step_p_i_ff():
    pid = make()  # kp=2, ki=20, kd=0, ff=100/17, limit=100
    out = pid.step(10.0, 4.0, 0.01)
    # e = 10 - 4 = 6; I = 6*0.01 = 0.06
    # duty = ff*sp + kp*e + ki*I = 100/17*10 + 2*6 + 20*0.06 = 58.8235 + 12 + 1.2 = 72.0235
    assert out == pytest.approx(FF * 10.0 + 12.0 + 1.2, abs=1e-12)
    assert pid.integral_rad == pytest.approx(0.06, abs=1e-15)
    assert not pid.saturated
    out = pid.step(10.0, 8.0, 0.01)
    # e = 2; I = 0.06 + 2*0.01 = 0.08; duty = 58.8235 + 2*2 + 20*0.08 = 64.4235
    assert out == pytest.approx(FF * 10.0 + 4.0 + 1.6, abs=1e-12)
    assert pid.integral_rad == pytest.approx(0.08, abs=1e-15)


def test_proportional_only():
    pid = make(kp_pct_per_radps=3.0, ki_pct_per_rad=0.0, ff_pct_per_radps=0.0)
    assert pid.step(5.0, 2.0, 0.1) == pytest.approx(9.0)  # kp*e = 3*(5-2) = 9
    assert pid.step(-5.0, 2.0, 0.1) == pytest.approx(-21.0)  # 3*(-5-2) = -21


def test_feed_forward_only():
    pid = make(kp_pct_per_radps=0.0, ki_pct_per_rad=0.0, ff_pct_per_radps=4.0)
    assert pid.step(5.0, 5.0, 0.1) == pytest.approx(20.0)  # ff*sp = 4*5 = 20
    assert pid.step(-2.5, 0.0, 0.1) == pytest.approx(-10.0)  # 4*(-2.5) = -10


def test_integral_only_accumulates_error_times_dt():
    pid = make(kp_pct_per_radps=0.0, ki_pct_per_rad=10.0, ff_pct_per_radps=0.0)
    assert pid.step(5.0, 3.0, 0.1) == pytest.approx(2.0)  # I = 2*0.1 = 0.2; ki*I = 10*0.2 = 2
    assert pid.step(5.0, 3.0, 0.1) == pytest.approx(4.0)  # I = 0.4; 10*0.4 = 4
    assert pid.step(5.0, 3.0, 0.05) == pytest.approx(5.0)  # I = 0.4 + 2*0.05 = 0.5; 10*0.5 = 5
    assert pid.step(5.0, 3.0, 0.0) == pytest.approx(5.0)  # dt = 0: I unchanged = 0.5


def test_derivative_acts_on_measurement_not_setpoint():
    pid = make(
        kp_pct_per_radps=0.0, ki_pct_per_rad=0.0, kd_pct_per_radps2=0.5, ff_pct_per_radps=0.0
    )
    assert pid.step(0.0, 0.0, 0.01) == 0.0  # first step: no derivative history
    # set-point step 0 -> 10, measurement unchanged: d(meas)/dt = 0 -> no kick
    # (a derivative on the error would give kd*de/dt = 0.5*10/0.01 = 500 -> clamped 100)
    assert pid.step(10.0, 0.0, 0.01) == 0.0
    # measurement 0 -> 0.2 in 0.01 s: d(meas)/dt = 20; duty = -kd*20 = -0.5*20 = -10
    assert pid.step(10.0, 0.2, 0.01) == pytest.approx(-10.0)
    # measurement steady again: derivative 0
    assert pid.step(10.0, 0.2, 0.01) == pytest.approx(0.0)
    # measurement falls 0.2 -> 0.1 in 0.02 s: d/dt = -5; duty = -0.5*(-5) = +2.5
    assert pid.step(10.0, 0.1, 0.02) == pytest.approx(2.5)


def test_first_step_and_zero_dt_have_no_derivative():
    pid = make(
        kp_pct_per_radps=0.0, ki_pct_per_rad=0.0, kd_pct_per_radps2=1.0, ff_pct_per_radps=0.0
    )
    assert pid.step(0.0, 5.0, 0.01) == 0.0  # no previous measurement
    assert pid.step(0.0, 7.0, 0.0) == 0.0  # dt = 0: derivative undefined -> 0
    # history was still updated to 7.0: (7.5 - 7)/0.01 = 50; duty = -1*50 = -50
    assert pid.step(0.0, 7.5, 0.01) == pytest.approx(-50.0)


@pytest.mark.parametrize("limit", [100.0, 60.0])
def test_output_clamped_to_plus_minus_limit(limit):
    pid = make(kp_pct_per_radps=50.0, ki_pct_per_rad=0.0, ff_pct_per_radps=0.0, limit_pct=limit)
    assert pid.step(10.0, 0.0, 0.01) == limit  # kp*e = 50*10 = 500 -> +limit
    assert pid.saturated
    pid.reset()
    assert pid.step(-10.0, 0.0, 0.01) == -limit  # 50*(-10) = -500 -> -limit
    assert pid.saturated
    assert pid.step(0.5, 0.0, 0.01) == pytest.approx(25.0)  # 50*0.5 = 25, inside
    assert not pid.saturated


def _naive(ki, limit, errors, dt):
    """Reference integrator without anti-windup: I += e*dt always, output clamped."""
    integral, outs = 0.0, []
    for e in errors:
        integral += e * dt
        outs.append(max(-limit, min(limit, ki * integral)))
    return integral, outs


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_anti_windup_holds_integral_and_recovers_promptly(sign):
    # ki = 10, limit 50, dt = 0.1, error = 10 each step -> e*dt = 1 per step
    pid = make(kp_pct_per_radps=0.0, ki_pct_per_rad=10.0, ff_pct_per_radps=0.0, limit_pct=50.0)
    outs = [pid.step(sign * 10.0, 0.0, 0.1) for _ in range(20)]
    # steps 1..5: I = 1..5, duty = 10*I = 10..50 (50 == limit is not saturated)
    assert outs[:5] == pytest.approx([sign * v for v in (10.0, 20.0, 30.0, 40.0, 50.0)])
    # steps 6..20: candidate 10*6 = 60 > 50 in the direction of the error -> I held at 5
    assert outs[5:] == [sign * 50.0] * 15
    assert pid.integral_rad == pytest.approx(sign * 5.0)
    assert pid.saturated
    naive_i, _ = _naive(10.0, 50.0, [sign * 10.0] * 20, 0.1)
    assert naive_i == pytest.approx(sign * 20.0)  # naive: I = 20*1 = 20 (duty 200)

    # the error reverses: e = -10 (set-point 0, wheel at 10 rad/s)
    back = [pid.step(0.0, sign * 10.0, 0.1) for _ in range(5)]
    # I = 5 - 1 = 4 -> duty 40: out of saturation on the very first step
    assert back == pytest.approx([sign * v for v in (40.0, 30.0, 20.0, 10.0, 0.0)])
    assert not pid.saturated
    # naive: I = 20 - k -> duty 10*(20-k) stays clamped at 50 for k = 1..15 (I = 19..5)
    _, naive_outs = _naive(10.0, 50.0, [sign * 10.0] * 20 + [-sign * 10.0] * 20, 0.1)
    assert naive_outs[20:35] == pytest.approx([sign * 50.0] * 15)
    assert naive_outs[35] == pytest.approx(sign * 40.0)


def test_saturated_but_error_opposite_still_integrates():
    # saturated by the feed-forward while the error pulls back: the integral may unwind
    pid = make(kp_pct_per_radps=0.0, ki_pct_per_rad=10.0, ff_pct_per_radps=10.0, limit_pct=50.0)
    out = pid.step(10.0, 11.0, 0.1)
    # e = -1; candidate I = -0.1; duty = 10*10 + 10*(-0.1) = 99 > 50 -> 50, I accepted
    assert out == 50.0
    assert pid.integral_rad == pytest.approx(-0.1)
    out = pid.step(-10.0, -11.0, 0.1)
    # e = +1; I = -0.1 + 0.1 = 0; duty = -100 + 0 = -100 -> -50, error > 0 -> I accepted
    assert out == -50.0
    assert pid.integral_rad == pytest.approx(0.0, abs=1e-15)


def test_reset_forgets_integral_derivative_and_saturation():
    pid = make(
        kp_pct_per_radps=0.0,
        ki_pct_per_rad=10.0,
        kd_pct_per_radps2=1.0,
        ff_pct_per_radps=0.0,
        limit_pct=50.0,
    )
    for _ in range(10):
        pid.step(10.0, 0.0, 0.1)
    assert pid.integral_rad == pytest.approx(5.0) and pid.saturated
    pid.reset()
    assert pid.integral_rad == 0.0
    assert not pid.saturated
    # no derivative against the pre-reset measurement 0.0 (that would be
    # -kd*(2-0)/0.1 = -20): only ki*I = 10*((1-2)*0.1) = -1
    assert pid.step(1.0, 2.0, 0.1) == pytest.approx(-1.0)
    assert pid.integral_rad == pytest.approx(-0.1)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kp_pct_per_radps": -1.0},
        {"ki_pct_per_rad": -0.1},
        {"kd_pct_per_radps2": -1e-9},
        {"ff_pct_per_radps": -5.0},
        {"kp_pct_per_radps": math.nan},
        {"ki_pct_per_rad": math.nan},
        {"limit_pct": 0.0},
        {"limit_pct": -10.0},
        {"limit_pct": 100.5},
        {"limit_pct": math.nan},
    ],
)
def test_invalid_gains_raise(kwargs):
    with pytest.raises(ValueError):
        PidGains(**kwargs)


def test_valid_gain_edges_accepted():
    g = PidGains(
        kp_pct_per_radps=0.0,
        ki_pct_per_rad=0.0,
        kd_pct_per_radps2=0.0,
        ff_pct_per_radps=0.0,
        limit_pct=100.0,
    )
    assert g.limit_pct == 100.0
    assert PidGains(limit_pct=1e-6).limit_pct == 1e-6
