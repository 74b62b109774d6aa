"""Differential-drive kinematics (agents/drive.py)."""

import pytest

from agents.drive import ramp_toward, saturate_wheels, twist_to_wheels, wheels_to_twist

R = 0.028  # wheel radius, m
B = 0.118  # wheel separation, m


@pytest.mark.parametrize(
    "v,w,left,right",
    [
        (0.1, 0.0, 0.1 / 0.028, 0.1 / 0.028),  # both 3.5714 rad/s
        (0.0, 1.0, -0.059 / 0.028, 0.059 / 0.028),  # -/+ w*b/2/r = -/+ 2.1071 rad/s
        (0.1, 1.0, 0.041 / 0.028, 0.159 / 0.028),  # (0.1 -/+ 0.059)/0.028 = 1.4643, 5.6786
        (-0.2, -2.0, -0.082 / 0.028, -0.318 / 0.028),  # (-0.2 +/- 0.118)/0.028 = -2.9286, -11.357
    ],
)
def test_twist_to_wheels_hand_values(v, w, left, right):
    assert twist_to_wheels(v, w, R, B) == pytest.approx((left, right), abs=1e-12)


def test_wheels_to_twist_hand_values():
    v, w = wheels_to_twist(1.0, 3.0, R, B)
    assert v == pytest.approx(0.056)  # r*(l+r)/2 = 0.028*4/2 = 0.056
    assert w == pytest.approx(0.056 / 0.118)  # r*(r-l)/b = 0.028*2/0.118 = 0.474576


@pytest.mark.parametrize("v,w", [(0.1, 0.0), (0.0, 1.0), (0.3, -2.5), (-0.15, 0.7), (0, 0)])
def test_round_trip(v, w):
    left, right = twist_to_wheels(v, w, R, B)
    assert wheels_to_twist(left, right, R, B) == pytest.approx((v, w), abs=1e-12)


def test_sign_convention_positive_yaw_rate_right_wheel_faster():
    left, right = twist_to_wheels(0.1, 0.5, R, B)
    assert right > left  # CCW (left turn): right wheel (at -b/2) outer
    left, right = twist_to_wheels(0.1, -0.5, R, B)
    assert left > right
    assert wheels_to_twist(0.0, 1.0, R, B)[1] > 0.0  # only right turning -> CCW


def test_saturation_scales_both_by_same_factor():
    left, right, sat = saturate_wheels(10.0, 20.0, 15.0)
    assert sat
    assert (left, right) == pytest.approx((7.5, 15.0))  # scale = 15/20 = 0.75
    assert right / left == pytest.approx(2.0)  # ratio kept
    left, right, sat = saturate_wheels(-30.0, 12.0, 15.0)
    assert sat
    assert (left, right) == pytest.approx((-15.0, 6.0))  # scale = 15/30 = 0.5


def test_saturation_keeps_curvature():
    v, w = 0.4, 2.0  # curvature w/v = 5 1/m
    left, right = twist_to_wheels(v, w, R, B)  # 10.0714, 18.5 rad/s
    sl, sr, sat = saturate_wheels(left, right, 15.0)
    assert sat
    assert max(abs(sl), abs(sr)) == pytest.approx(15.0)
    assert (sl, sr) == pytest.approx((left * 15.0 / 18.5, 15.0))  # scale = 15/18.5
    v2, w2 = wheels_to_twist(sl, sr, R, B)
    assert w2 / v2 == pytest.approx(w / v)  # still 5 1/m
    assert v2 == pytest.approx(v * 15.0 / 18.5)  # 0.3243 m/s


@pytest.mark.parametrize("left,right", [(3.0, -4.0), (15.0, -15.0), (0.0, 0.0), (-14.9, 2.0)])
def test_no_saturation_under_or_at_the_limit(left, right):
    assert saturate_wheels(left, right, 15.0) == (left, right, False)


@pytest.mark.parametrize(
    "current,target,step,expected",
    [
        (5.0, 0.0, 2.0, 3.0),  # 5 - 2
        (-5.0, 0.0, 2.0, -3.0),  # -5 + 2
        (1.0, 0.0, 2.0, 0.0),  # within one step -> target
        (0.0, 0.0, 2.0, 0.0),
        (0.0, 10.0, 2.5, 2.5),  # upward: 0 + 2.5
        (3.0, 0.0, 0.0, 3.0),  # zero step: stays
        (2.0, 0.0, 2.0, 0.0),  # exactly one step
    ],
)
def test_ramp_toward(current, target, step, expected):
    assert ramp_toward(current, target, step) == expected


def test_ramp_toward_repeated_reaches_target_without_overshoot():
    values, x = [], 7.0
    for _ in range(6):
        x = ramp_toward(x, 0.0, 2.0)
        values.append(x)
    assert values == [5.0, 3.0, 1.0, 0.0, 0.0, 0.0]
