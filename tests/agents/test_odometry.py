"""Odometry / arc_step / integrate_arc (agents/odometry.py): exact arc integration."""

import math

import pytest

from agents.odometry import Odometry, arc_step
from protocol.mathutil import integrate_arc

R = 0.028  # wheel radius, m
B = 0.118  # wheel separation, m


def assert_pose(actual, expected, tol=1e-12):
    assert actual[0] == pytest.approx(expected[0], abs=tol)
    assert actual[1] == pytest.approx(expected[1], abs=tol)
    # compare headings on the circle
    d = math.atan2(math.sin(actual[2] - expected[2]), math.cos(actual[2] - expected[2]))
    assert abs(d) <= tol
    assert -math.pi < actual[2] <= math.pi


def started(pose=(0.0, 0.0, 0.0), left=0.0, right=0.0):
    odo = Odometry(R, B, pose)
    odo.update(left, right, 0.01)
    return odo


def test_arc_step_hand_values():
    ds, dq = arc_step(1.0, 3.0, R, B)
    assert ds == pytest.approx(0.056)  # r*(dl+dr)/2 = 0.028*4/2 = 0.056
    assert dq == pytest.approx(0.056 / 0.118)  # r*(dr-dl)/b = 0.028*2/0.118 = 0.474576


def test_first_update_only_records_angles():
    odo = Odometry(R, B, (1.0, 2.0, 0.5))
    assert odo.update(5.0, 7.0, 0.01) == (1.0, 2.0, 0.5)  # big absolute angles ignored
    assert odo.twist == (0.0, 0.0)
    assert odo.update(5.0, 7.0, 0.01) == (1.0, 2.0, 0.5)  # no change since -> no motion
    assert odo.twist == (0.0, 0.0)
    # after reset the next update again only records
    odo.reset((0.0, 0.0, 0.0))
    assert odo.update(100.0, -100.0, 0.01) == (0.0, 0.0, 0.0)


def test_straight_line_along_heading():
    q0 = 0.3
    odo = started((1.0, -1.0, q0))
    odo.update(2.0, 2.0, 0.5)
    # ds = r*theta = 0.028*2 = 0.056 along heading 0.3; dq = 0
    assert_pose(odo.pose, (1.0 + 0.056 * math.cos(q0), -1.0 + 0.056 * math.sin(q0), q0))
    assert odo.twist == pytest.approx((0.056 / 0.5, 0.0))  # v = 0.056/0.5 = 0.112


def test_pure_rotation_no_translation():
    odo = started((0.5, 0.25, 0.0))
    odo.update(-1.0, 1.0, 0.1)
    # ds = r*(-1+1)/2 = 0; dq = r*(1-(-1))/b = 2*0.028/0.118 = 0.474576 (CCW, right faster)
    dq = 2.0 * R * 1.0 / B
    assert_pose(odo.pose, (0.5, 0.25, dq))
    assert odo.twist == pytest.approx((0.0, dq / 0.1))
    odo.update(0.0, 0.0, 0.1)  # back: left +1, right -1 -> dq = -0.474576 (CW)
    assert_pose(odo.pose, (0.5, 0.25, 0.0))


def _quarter_circle_wheel_angles(radius, sign):
    """Wheel angles (left, right) for a quarter circle of `radius`, CCW if sign>0."""
    # left wheel travels (R_c - s*b/2)*pi/2, right (R_c + s*b/2)*pi/2; angle = arc/r
    left = (radius - sign * B / 2.0) * (math.pi / 2.0) / R
    right = (radius + sign * B / 2.0) * (math.pi / 2.0) / R
    return left, right


@pytest.mark.parametrize("steps", [1, 7, 100])
def test_quarter_circle_ccw_ends_at_exact_point(steps):
    # CCW circle of radius 0.5 from the origin heading +x: centre (0, 0.5);
    # a quarter turn ends at (0.5, 0.5) heading pi/2.
    left, right = _quarter_circle_wheel_angles(0.5, +1.0)
    # check: ds = r*(l+r)/2 = (0.441+0.559)/2*pi/2 = 0.5*pi/2; dq = (0.559-0.441)/0.118*pi/2
    odo = started()
    for k in range(1, steps + 1):
        odo.update(left * k / steps, right * k / steps, 0.01)
    assert_pose(odo.pose, (0.5, 0.5, math.pi / 2.0))


@pytest.mark.parametrize("steps", [1, 100])
def test_quarter_circle_cw_from_other_pose(steps):
    # heading +y from (1, 2), turning right (CW) on radius 0.3: centre (1.3, 2);
    # after a quarter turn: (1.3, 2.3), heading 0.
    left, right = _quarter_circle_wheel_angles(0.3, -1.0)
    odo = started((1.0, 2.0, math.pi / 2.0))
    for k in range(1, steps + 1):
        odo.update(left * k / steps, right * k / steps, 0.01)
    assert_pose(odo.pose, (1.3, 2.3, 0.0))


def test_quarter_circle_across_the_wrap():
    # heading pi (-x) from the origin, turning left (CCW) on radius 0.5: centre (0, -0.5);
    # after a quarter turn: (-0.5, -0.5), heading 3pi/2 -> wrapped to -pi/2.
    left, right = _quarter_circle_wheel_angles(0.5, +1.0)
    odo = started((0.0, 0.0, math.pi))
    for k in range(1, 51):
        odo.update(left * k / 50, right * k / 50, 0.01)
    assert_pose(odo.pose, (-0.5, -0.5, -math.pi / 2.0))
    assert odo.pose[2] == pytest.approx(-math.pi / 2.0, abs=1e-12)


def test_one_step_equals_many_steps():
    # an arbitrary constant-curvature arc: integrating it in 1 or 100 pieces is identical
    one = integrate_arc(0.2, -0.3, 1.1, 0.8, 2.5)
    x, y, q = 0.2, -0.3, 1.1
    for _ in range(100):
        x, y, q = integrate_arc(x, y, q, 0.8 / 100, 2.5 / 100)
    assert_pose((x, y, q), one, tol=1e-12)
    # and against the chord form: chord 2*rho*sin(dq/2) in direction q + dq/2, rho = ds/dq
    rho = 0.8 / 2.5
    chord = 2.0 * rho * math.sin(1.25)
    assert_pose(
        one, (0.2 + chord * math.cos(1.1 + 1.25), -0.3 + chord * math.sin(1.1 + 1.25), 1.1 + 2.5)
    )


def test_zero_dq_is_straight():
    assert integrate_arc(1.0, 1.0, math.pi / 2.0, 0.5, 0.0) == pytest.approx(
        (1.0, 1.5, math.pi / 2.0)
    )  # x += 0.5*cos(pi/2) = 0, y += 0.5*sin(pi/2) = 0.5


@pytest.mark.parametrize("q0", [0.0, 0.7, -2.9, math.pi])
def test_tiny_dq_series_branch_continuous_with_exact_branch(q0):
    ds = 0.01
    below = integrate_arc(0.0, 0.0, q0, ds, 1e-6 * (1.0 - 1e-9))  # series branch
    above = integrate_arc(0.0, 0.0, q0, ds, 1e-6 * (1.0 + 1e-9))  # exact branch
    # the exact branch loses ~1e-16/1e-6 relative precision to cancellation, so the
    # two agree to ~1e-12 m; the series error ds*dq^2/24 = 0.01*1e-12/24 ~ 4e-16 m
    assert_pose(below, above, tol=1e-11)
    for dq, pose in ((1e-6 * (1.0 - 1e-9), below), (1e-6 * (1.0 + 1e-9), above)):
        chord = 2.0 * ds / dq * math.sin(0.5 * dq)  # closed form, no cancellation
        assert_pose(
            pose,
            (chord * math.cos(q0 + 0.5 * dq), chord * math.sin(q0 + 0.5 * dq), q0 + dq),
            tol=1e-11,
        )


def test_twist_estimate_uses_dt():
    odo = started()
    odo.update(1.0, 1.0, 0.02)
    assert odo.twist == pytest.approx((1.4, 0.0))  # ds = 0.028, v = 0.028/0.02 = 1.4
    odo.update(2.0, 2.0, 0.04)
    assert odo.twist == pytest.approx((0.7, 0.0))  # same ds, v = 0.028/0.04 = 0.7
    odo.update(1.5, 2.5, 0.05)
    # dl = -0.5, dr = +0.5: ds = 0; dq = 0.028*1/0.118 = 0.237288; w = dq/0.05 = 4.745763
    assert odo.twist == pytest.approx((0.0, R / B / 0.05))


def test_heading_wraps_to_minus_pi_pi():
    # from pi - 0.1 turn +0.2 -> pi + 0.1 -> wrapped to -pi + 0.1
    assert integrate_arc(0.0, 0.0, math.pi - 0.1, 0.0, 0.2)[2] == pytest.approx(
        -math.pi + 0.1, abs=1e-12
    )
    # from -pi + 0.1 turn -0.2 -> -pi - 0.1 -> wrapped to pi - 0.1
    assert integrate_arc(0.0, 0.0, -math.pi + 0.1, 0.0, -0.2)[2] == pytest.approx(
        math.pi - 0.1, abs=1e-12
    )
    # -pi is represented as +pi (interval is (-pi, pi])
    assert integrate_arc(0.0, 0.0, 0.0, 0.0, -math.pi)[2] == math.pi
    # many full turns
    q = integrate_arc(0.0, 0.0, 0.0, 0.0, 10.0 * math.pi + 0.5)[2]
    assert q == pytest.approx(0.5, abs=1e-12)


def test_odometry_pose_heading_wrapped_after_spinning():
    odo = started()
    for k in range(1, 201):  # spin CCW: dq per step = 2*0.028*0.1/0.118 = 0.04746
        odo.update(-0.1 * k, 0.1 * k, 0.01)
        assert -math.pi < odo.pose[2] <= math.pi
    total = 200 * 2.0 * R * 0.1 / B  # 9.4915 rad
    assert_pose(odo.pose, (0.0, 0.0, total), tol=1e-10)


@pytest.mark.parametrize("r,b", [(0.0, 0.1), (0.03, 0.0), (-0.03, 0.1)])
def test_invalid_geometry_raises(r, b):
    with pytest.raises(ValueError):
        Odometry(r, b)
