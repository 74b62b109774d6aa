"""IdealBackend (agents/backends/ideal.py): instant, exact kinematic plant."""

import math

import pytest

from agents.backends.ideal import IdealBackend
from agents.hardware import Hardware, WheelReading

R = 0.028
B = 0.118


def make(pose=(0.0, 0.0, 0.0)):
    return IdealBackend(R, B, full_duty_speed_radps=17.0, pose=pose)


def test_is_a_hardware_backend():
    hw = make()
    assert isinstance(hw, Hardware)
    assert hw.name == "ideal"


def test_write_duty_sets_speed():
    hw = make()
    hw.write(50.0, -25.0)
    assert hw.left_radps == pytest.approx(8.5)  # 50/100*17 = 8.5
    assert hw.right_radps == pytest.approx(-4.25)  # -25/100*17 = -4.25
    r = hw.read(0.0)
    assert isinstance(r, WheelReading)
    assert (r.left_radps, r.right_radps) == pytest.approx((8.5, -4.25))


def test_write_clamps_to_plus_minus_100():
    hw = make()
    hw.write(150.0, -1000.0)
    assert (hw.left_radps, hw.right_radps) == pytest.approx((17.0, -17.0))  # +/-100 % = 17


def test_first_read_does_not_integrate():
    hw = make((1.0, 2.0, 0.3))
    hw.write(100.0, 100.0)
    r = hw.read(5.0)
    assert (r.left_rad, r.right_rad) == (0.0, 0.0)
    assert hw.truth_pose() == (1.0, 2.0, 0.3)


def test_read_integrates_straight_exactly():
    hw = make((0.0, 0.0, math.pi / 3.0))
    hw.read(0.0)
    hw.write(50.0, 50.0)  # 8.5 rad/s each
    r = hw.read(1.0)
    assert (r.left_rad, r.right_rad) == pytest.approx((8.5, 8.5))  # 8.5 rad/s * 1 s
    d = R * 8.5  # 0.238 m along heading pi/3
    assert hw.truth_pose() == pytest.approx(
        (d * math.cos(math.pi / 3.0), d * math.sin(math.pi / 3.0), math.pi / 3.0), abs=1e-12
    )


def test_read_integrates_arc_exactly_independent_of_step():
    # constant duties -> one circular arc; 1 read or 100 reads give the same pose
    a, b = make(), make()
    for hw in (a, b):
        hw.read(0.0)
        hw.write(40.0, 60.0)  # 6.8 and 10.2 rad/s
    a.read(2.0)
    for k in range(1, 101):
        b.read(k * 0.02)
    assert b.truth_pose() == pytest.approx(a.truth_pose(), abs=1e-12)
    # closed form: v = r*(6.8+10.2)/2 = 0.238, w = r*(10.2-6.8)/b = 0.0952/0.118 = 0.80678
    v, w = R * 8.5, R * 3.4 / B
    q = w * 2.0
    assert a.truth_pose() == pytest.approx(
        (v / w * math.sin(q), v / w * (1.0 - math.cos(q)), q), abs=1e-12
    )
    assert (a.left_rad, a.right_rad) == pytest.approx((13.6, 20.4))  # 6.8*2, 10.2*2


def test_time_going_backwards_does_not_move():
    hw = make()
    hw.read(2.0)
    hw.write(100.0, 100.0)  # 17 rad/s
    hw.read(3.0)
    before = (hw.left_rad, hw.truth_pose())
    assert before[0] == pytest.approx(17.0)
    hw.read(2.5)  # backwards
    hw.read(3.0)  # back to the high-water mark: nothing new
    assert (hw.left_rad, hw.truth_pose()) == before
    hw.read(3.5)  # 0.5 s after 3.0 (not after 2.5): +8.5 rad
    assert hw.left_rad == pytest.approx(25.5)


def test_stop_stops():
    hw = make()
    hw.read(0.0)
    hw.write(80.0, -80.0)
    hw.stop()
    assert (hw.left_radps, hw.right_radps) == (0.0, 0.0)
    r = hw.read(1.0)
    assert (r.left_rad, r.right_rad, r.left_radps, r.right_radps) == (0.0, 0.0, 0.0, 0.0)
    assert hw.truth_pose() == (0.0, 0.0, 0.0)
    hw.close()  # close = stop, idempotent
    assert (hw.left_radps, hw.right_radps) == (0.0, 0.0)
