"""References: values, derivatives against finite differences, validation, make_reference."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.reference import (
    CircleReference,
    ConstantReference,
    LineReference,
    PathHeadingError,
    Reference,
    SinusoidReference,
    WaypointsReference,
    make_reference,
    path_heading,
)
from protocol.errors import ConfigError
from protocol.mathutil import wrap_to_pi

num = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
time_s = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)


def thesis_line():
    return LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2, shape=(0.25,)
    )


def finite_difference(fun, t, h=1e-4):
    return (fun(t + h) - fun(t - h)) / (2 * h)


def test_thesis_line_values():
    ref = thesis_line()
    assert isinstance(ref, Reference)
    assert ref.n_pose == 4
    c_d, c_dot, c_ddot = ref.evaluate(10.0)
    np.testing.assert_allclose(c_d, [0.3, 1.0, math.pi / 2, 0.25])
    np.testing.assert_allclose(c_dot, [0.0, 0.1, 0.0, 0.0])
    np.testing.assert_array_equal(c_ddot, np.zeros(4))
    for arr in (c_d, c_dot, c_ddot):
        assert arr.shape == (4,) and arr.dtype == np.float64


@settings(max_examples=200, deadline=None)
@given(num, num, num, num, st.one_of(st.just("path"), num), time_s)
def test_line_derivatives_match_finite_differences(x0, y0, vx, vy, heading, t):
    if heading == "path" and vx == 0.0 and vy == 0.0:
        vx = 1.0
    ref = LineReference(origin_m=(x0, y0), velocity_mps=(vx, vy), heading_rad=heading, shape=(0.3,))
    c_d, c_dot, c_ddot = ref.evaluate(t)

    def pose(s):
        return ref.evaluate(s)[0]

    def vel(s):
        return ref.evaluate(s)[1]

    np.testing.assert_allclose(finite_difference(pose, t), c_dot, atol=1e-6)
    np.testing.assert_allclose(finite_difference(vel, t), c_ddot, atol=1e-9)
    assert -math.pi < c_d[2] <= math.pi


@settings(max_examples=200, deadline=None)
@given(num, num, num, num, time_s)
def test_path_heading_follows_the_motion(x0, y0, vx, vy, t):
    if math.hypot(vx, vy) < 1e-3:
        vx, vy = 0.5, -0.2
    ref = LineReference(origin_m=(x0, y0), velocity_mps=(vx, vy), heading_rad="path", shape=(0.2,))
    a, b = ref.evaluate(t)[0], ref.evaluate(t + 1.0)[0]
    motion = math.atan2(b[1] - a[1], b[0] - a[0])
    assert abs(wrap_to_pi(a[2] - motion)) < 1e-6
    assert a[2] == b[2]  # constant along a line


def test_path_heading_examples():
    def heading(v):
        return LineReference(origin_m=(0, 0), velocity_mps=v, shape=(0.2,)).evaluate(0)[0][2]

    assert heading((0.0, 0.1)) == pytest.approx(math.pi / 2)  # thesis: +y motion, Q_c = pi/2
    assert heading((1.0, 0.0)) == pytest.approx(0.0)
    assert heading((-1.0, 0.0)) == pytest.approx(math.pi)
    assert heading((0.0, -2.0)) == pytest.approx(-math.pi / 2)


def test_fixed_heading_is_wrapped_and_shape_is_passed_through():
    ref = LineReference(
        origin_m=(1, 2), velocity_mps=(0, 0), heading_rad=3 * math.pi, shape=(0.1, 0.2, 0.3)
    )
    assert ref.heading_rad == pytest.approx(math.pi)
    assert ref.n_pose == 6
    c_d, c_dot, _ = ref.evaluate(5.0)
    np.testing.assert_allclose(c_d, [1, 2, math.pi, 0.1, 0.2, 0.3])
    np.testing.assert_array_equal(c_dot, np.zeros(6))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(origin_m=(0, 0, 0)), "origin_m"),
        (dict(origin_m=(0, float("nan"))), "origin_m"),
        (dict(origin_m=1.0), "origin_m"),
        (dict(velocity_mps=(0.1,)), "velocity_mps"),
        (dict(velocity_mps=(0.1, float("inf"))), "velocity_mps"),
        (dict(velocity_mps=(0, 0), heading_rad="path"), "velocity_mps"),
        (dict(heading_rad="north"), "heading_rad"),
        (dict(heading_rad=float("nan")), "heading_rad"),
        (dict(heading_rad=None), "heading_rad"),
        (dict(shape=()), "shape"),
        (dict(shape=("a",)), "shape"),
        (dict(shape=(float("nan"),)), "shape"),
    ],
)
def test_line_validation_names_the_argument(kwargs, name):
    base = dict(origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad="path", shape=(0.25,))
    base.update(kwargs)
    with pytest.raises(ValueError, match=name):
        LineReference(**base)


def test_references_are_frozen_and_keyword_only():
    ref = thesis_line()
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.shape = (1.0,)
    with pytest.raises(TypeError):
        LineReference((0, 0), (0, 1), "path", (0.2,))
    assert ref == thesis_line() and hash(ref) == hash(thesis_line())
    with pytest.raises(dataclasses.FrozenInstanceError):
        ConstantReference((0, 0, 0, 1)).pose = (1, 1, 1, 1)


def test_evaluate_rejects_non_finite_time():
    with pytest.raises(ValueError, match="t_s"):
        thesis_line().evaluate(float("nan"))
    with pytest.raises(ValueError, match="t_s"):
        ConstantReference((0, 0, 0, 1)).evaluate(float("inf"))


def test_constant_reference():
    ref = ConstantReference((0.5, -0.2, -3 * math.pi / 2, 0.3))
    assert isinstance(ref, Reference)
    assert ref.n_pose == 4
    for t in (0.0, 7.5, -3.0):
        c_d, c_dot, c_ddot = ref.evaluate(t)
        np.testing.assert_allclose(c_d, [0.5, -0.2, math.pi / 2, 0.3])
        np.testing.assert_array_equal(c_dot, np.zeros(4))
        np.testing.assert_array_equal(c_ddot, np.zeros(4))
    # returned arrays are copies: mutating them does not change the reference
    ref.evaluate(0.0)[0][0] = 99.0
    assert ref.evaluate(0.0)[0][0] == 0.5


@pytest.mark.parametrize("pose", [(0, 0, 0), (0, 0, 0, float("nan")), "abcd", 3.0])
def test_constant_validation_names_pose(pose):
    with pytest.raises(ValueError, match="pose"):
        ConstantReference(pose)


# --- sinusoid, circle, waypoints, path heading, make_reference --------------------------

H_S = 1e-3  # step of the 5-point central differences below


def central_difference(fun, t, h=H_S, wrap_index=None):
    """5-point central difference of ``fun`` at ``t``; entry ``wrap_index`` is an angle."""
    f = [np.asarray(fun(t + k * h), dtype=np.float64) for k in (-2, -1, 1, 2)]
    diffs = [f[3] - f[0], f[2] - f[1]]  # (t+2h) - (t-2h), (t+h) - (t-h)
    if wrap_index is not None:
        for d in diffs:
            d[wrap_index] = wrap_to_pi(d[wrap_index])
    return (-diffs[0] + 8.0 * diffs[1]) / (12.0 * h)


def assert_derivatives_match(ref, t, rtol=1e-6):
    """c_dot_d and c_ddot_d of ``ref`` at ``t`` against differences of c_d and c_dot_d."""
    c_d, c_dot, c_ddot = ref.evaluate(t)
    for arr in (c_d, c_dot, c_ddot):
        assert arr.shape == (ref.n_pose,) and arr.dtype == np.float64
    assert -math.pi < c_d[2] <= math.pi
    d_pose = central_difference(lambda s: ref.evaluate(s)[0], t, wrap_index=2)
    d_vel = central_difference(lambda s: ref.evaluate(s)[1], t)
    scale_v = 1.0 + float(np.max(np.abs(c_dot)))
    scale_a = 1.0 + float(np.max(np.abs(c_ddot)))
    np.testing.assert_allclose(d_pose, c_dot, rtol=rtol, atol=rtol * scale_v)
    np.testing.assert_allclose(d_vel, c_ddot, rtol=rtol, atol=rtol * scale_a)
    return c_d, c_dot, c_ddot


def motion_direction(ref, t, h=1e-6):
    a, b = ref.evaluate(t - h)[0], ref.evaluate(t + h)[0]
    return math.atan2(b[1] - a[1], b[0] - a[0])


# path_heading formula ---------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2.0, 2.0), min_size=8, max_size=8), st.floats(-1.0, 1.0))
def test_path_heading_derivatives_on_random_polynomials(coefficients, t):
    # x(t), y(t) quartics; the heading of motion is atan2(y', x')
    px = np.polynomial.Polynomial(coefficients[:4] + [0.5])
    py = np.polynomial.Polynomial(coefficients[4:] + [-0.3])
    d = [(px.deriv(k), py.deriv(k)) for k in (1, 2, 3)]

    def triple(s):
        return path_heading(*[(dx(s), dy(s)) for dx, dy in d])

    speed = math.hypot(d[0][0](t), d[0][1](t))
    accel = math.hypot(d[1][0](t), d[1][1](t))
    if speed < 0.2 or accel / speed > 10.0:
        return  # near a stop the heading derivatives explode; nothing to check well there
    q, q_dot, q_ddot = triple(t)
    assert abs(wrap_to_pi(q - math.atan2(d[0][1](t), d[0][0](t)))) < 1e-12
    assert -math.pi < q <= math.pi
    fd = central_difference(lambda s: np.array(triple(s)), t, wrap_index=0)
    assert fd[0] == pytest.approx(q_dot, rel=1e-6, abs=1e-6)
    assert fd[1] == pytest.approx(q_ddot, rel=1e-5, abs=1e-5)


def test_path_heading_rejects_zero_velocity():
    with pytest.raises(PathHeadingError):
        path_heading((0.0, 0.0), (1.0, 0.0), (0.0, 0.0))
    assert issubclass(PathHeadingError, ValueError)


# sinusoid -----------------------------------------------------------------------------------


def test_thesis_smc_sinusoid_starts_at_5_0_moving_plus_y():
    ref = SinusoidReference.thesis_smc(shape=(0.5,))
    assert isinstance(ref, Reference) and ref.n_pose == 4
    assert (ref.amplitude_m, ref.angular_rate_radps) == ((5.0, 15.0), (0.3, 0.1))
    c_d, c_dot, c_ddot = ref.evaluate(0.0)
    np.testing.assert_allclose(c_d, [5.0, 0.0, math.pi / 2, 0.5], atol=1e-15)
    # x' = -1.5 sin(0.3 t), y' = 1.5 cos(0.1 t); Q' = (x'y'' - y'x'') / |v|^2 = 0.675 / 2.25
    np.testing.assert_allclose(c_dot, [0.0, 1.5, 0.3, 0.0], atol=1e-15)
    np.testing.assert_allclose(c_ddot, [-0.45, 0.0, 0.0, 0.0], atol=1e-15)
    # erratum 10: the thesis's tan^-1(x'/y') would give 0, not the pi/2 of its Q_c convention
    assert math.atan(c_dot[0] / c_dot[1]) == pytest.approx(0.0)
    for t in (3.0, 17.0, 40.0):
        c_d = ref.evaluate(t)[0]
        assert c_d[0] == pytest.approx(5 * math.cos(0.3 * t))
        assert c_d[1] == pytest.approx(15 * math.sin(0.1 * t))


def test_thesis_mpc_sinusoid():
    ref = SinusoidReference.thesis_mpc(shape=(0.5,))
    c_d, c_dot, _ = ref.evaluate(0.0)
    np.testing.assert_allclose(c_d, [10.0, 0.0, math.pi / 2, 0.5], atol=1e-15)
    np.testing.assert_allclose(c_dot[:2], [0.0, 0.3], atol=1e-15)
    t = 123.0
    np.testing.assert_allclose(
        ref.evaluate(t)[0][:2], [10 * math.cos(0.03 * t), 30 * math.sin(0.01 * t)]
    )
    fixed = SinusoidReference.thesis_mpc(shape=(0.5,), heading_rad=0.25)
    assert fixed.evaluate(t)[0][2] == 0.25 and fixed.evaluate(t)[1][2] == 0.0


@pytest.mark.parametrize("preset", [SinusoidReference.thesis_smc, SinusoidReference.thesis_mpc])
def test_thesis_sinusoids_derivatives_and_heading(preset):
    ref = preset(shape=(0.5,))
    for t in np.linspace(-50.0, 700.0, 151):
        c_d, _, _ = assert_derivatives_match(ref, float(t))
        assert abs(wrap_to_pi(c_d[2] - motion_direction(ref, float(t)))) < 1e-6


amp = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
rate = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False)
angle = st.floats(min_value=-7.0, max_value=7.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(amp, amp, rate, rate, angle, angle, num, num, st.one_of(st.just("path"), angle), time_s)
def test_sinusoid_derivatives_match_finite_differences(ax, ay, wx, wy, px, py, ox, oy, heading, t):
    if heading == "path" and ax * wx == 0 and ay * wy == 0:
        ax, wx = 1.0, 0.5
    ref = SinusoidReference(
        amplitude_m=(ax, ay),
        angular_rate_radps=(wx, wy),
        phase_rad=(px, py),
        offset_m=(ox, oy),
        heading_rad=heading,
        shape=(0.3, 0.4, 0.5),
    )
    if heading == "path":
        # stay clear of near-stops, where the heading turns arbitrarily fast
        vx = -ax * wx * math.sin(wx * t + px)
        vy = ay * wy * math.cos(wy * t + py)
        speed = math.hypot(vx, vy)
        accel = math.hypot(ax * wx * wx, ay * wy * wy)
        if speed < 0.05 or accel / speed > 5.0:
            return
    c_d, c_dot, _ = assert_derivatives_match(ref, t, rtol=1e-5)
    assert ref.n_pose == 6
    np.testing.assert_array_equal(c_d[3:], [0.3, 0.4, 0.5])
    assert c_d[0] == pytest.approx(ox + ax * math.cos(wx * t + px), abs=1e-9)
    assert c_d[1] == pytest.approx(oy + ay * math.sin(wy * t + py), abs=1e-9)
    if heading == "path":
        assert abs(wrap_to_pi(c_d[2] - math.atan2(c_dot[1], c_dot[0]))) < 1e-12
        assert abs(wrap_to_pi(c_d[2] - motion_direction(ref, t))) < 1e-5
    else:
        assert c_d[2] == pytest.approx(wrap_to_pi(heading))


def test_sinusoid_at_rest_raises_or_uses_the_fallback_heading():
    # x still, y oscillating: the centre stops where cos(t) = 0
    kwargs = dict(amplitude_m=(0.0, 1.0), angular_rate_radps=(0.0, 1.0), shape=(0.2,))
    ref = SinusoidReference(**kwargs)
    assert ref.evaluate(0.0)[0][2] == pytest.approx(math.pi / 2)  # moving +y
    assert ref.evaluate(math.pi)[0][2] == pytest.approx(-math.pi / 2)  # moving -y
    with pytest.raises(PathHeadingError, match="t_s"):
        ref.evaluate(math.pi / 2)
    held = SinusoidReference(**kwargs, heading_at_rest_rad=5 * math.pi / 2)
    c_d, c_dot, c_ddot = held.evaluate(math.pi / 2)
    assert c_d[2] == pytest.approx(math.pi / 2) and c_dot[2] == 0.0 and c_ddot[2] == 0.0
    assert held.evaluate(math.pi)[0][2] == pytest.approx(-math.pi / 2)  # only at rest
    # a larger rest speed widens the window in which the fallback applies
    wide = SinusoidReference(**kwargs, heading_at_rest_rad=0.0, rest_speed_mps=0.1)
    assert wide.evaluate(math.pi / 2 + 0.05)[0][2] == 0.0


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(amplitude_m=(1.0,)), "amplitude_m"),
        (dict(amplitude_m=(1.0, float("nan"))), "amplitude_m"),
        (dict(angular_rate_radps="ab"), "angular_rate_radps"),
        (dict(angular_rate_radps=(0.0, 0.0)), "angular_rate_radps"),  # path never moves
        (dict(amplitude_m=(0.0, 0.0)), "amplitude_m"),
        (dict(phase_rad=(0.0, float("inf"))), "phase_rad"),
        (dict(offset_m=3.0), "offset_m"),
        (dict(heading_rad="tangent"), "heading_rad"),
        (dict(heading_rad=True), "heading_rad"),
        (dict(shape=()), "shape"),
        (dict(heading_at_rest_rad="x"), "heading_at_rest_rad"),
        (dict(heading_at_rest_rad=float("nan")), "heading_at_rest_rad"),
        (dict(heading_rad=0.0, heading_at_rest_rad=0.0), "heading_at_rest_rad"),
        (dict(rest_speed_mps=-1.0), "rest_speed_mps"),
        (dict(rest_speed_mps=None), "rest_speed_mps"),
    ],
)
def test_sinusoid_validation_names_the_argument(kwargs, name):
    base = dict(amplitude_m=(5.0, 15.0), angular_rate_radps=(0.3, 0.1), shape=(0.5,))
    base.update(kwargs)
    with pytest.raises(ConfigError, match=name):
        SinusoidReference(**base)


# circle -------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    num,
    num,
    st.floats(0.05, 5.0),
    st.floats(0.05, 2.0),
    st.booleans(),
    angle,
    time_s,
    st.one_of(st.just("path"), angle),
)
def test_circle(cx, cy, radius, w_abs, clockwise, phase, t, heading):
    w = -w_abs if clockwise else w_abs
    ref = CircleReference(
        center_m=(cx, cy),
        radius_m=radius,
        angular_rate_radps=w,
        phase_rad=phase,
        heading_rad=heading,
        shape=(0.25,),
    )
    assert isinstance(ref, Reference) and ref.n_pose == 4
    c_d, c_dot, c_ddot = assert_derivatives_match(ref, t)
    assert math.hypot(c_d[0] - cx, c_d[1] - cy) == pytest.approx(radius)
    assert math.hypot(c_dot[0], c_dot[1]) == pytest.approx(radius * w_abs)
    assert ref.speed_mps == pytest.approx(radius * w_abs)
    assert math.hypot(c_ddot[0], c_ddot[1]) == pytest.approx(radius * w * w)
    if heading == "path":
        theta = w * t + phase
        expected = theta + (math.pi / 2 if w > 0 else -math.pi / 2)
        assert abs(wrap_to_pi(c_d[2] - expected)) < 1e-9
        assert abs(wrap_to_pi(c_d[2] - motion_direction(ref, t))) < 1e-6
        assert c_dot[2] == w and c_ddot[2] == 0.0
        # the same as the general formula
        jerk = (radius * w**3 * math.sin(theta), -radius * w**3 * math.cos(theta))
        q, q_dot, q_ddot = path_heading(c_dot[:2], c_ddot[:2], jerk)
        assert abs(wrap_to_pi(q - c_d[2])) < 1e-9
        assert q_dot == pytest.approx(w) and q_ddot == pytest.approx(0.0, abs=1e-9)


def test_circle_counter_clockwise_from_phase_zero_heads_plus_y():
    ref = CircleReference(center_m=(1, 2), radius_m=0.5, angular_rate_radps=0.2, shape=(0.25,))
    c_d, c_dot, _ = ref.evaluate(0.0)
    np.testing.assert_allclose(c_d, [1.5, 2.0, math.pi / 2, 0.25])
    np.testing.assert_allclose(c_dot, [0.0, 0.1, 0.2, 0.0], atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(center_m=(0.0,)), "center_m"),
        (dict(radius_m=0.0), "radius_m"),
        (dict(radius_m=-1.0), "radius_m"),
        (dict(radius_m="big"), "radius_m"),
        (dict(radius_m=float("inf")), "radius_m"),
        (dict(angular_rate_radps=float("nan")), "angular_rate_radps"),
        (dict(angular_rate_radps=0.0), "angular_rate_radps"),  # path needs motion
        (dict(phase_rad=None), "phase_rad"),
        (dict(heading_rad=[1.0]), "heading_rad"),
        (dict(shape=(float("inf"),)), "shape"),
    ],
)
def test_circle_validation_names_the_argument(kwargs, name):
    base = dict(center_m=(0, 0), radius_m=1.0, angular_rate_radps=0.1, shape=(0.25,))
    base.update(kwargs)
    with pytest.raises(ConfigError, match=name):
        CircleReference(**base)


def test_circle_with_fixed_heading_may_stand_still():
    ref = CircleReference(
        center_m=(0, 0), radius_m=1.0, angular_rate_radps=0.0, heading_rad=1.0, shape=(0.25,)
    )
    c_d, c_dot, c_ddot = ref.evaluate(3.0)
    np.testing.assert_allclose(c_d, [1.0, 0.0, 1.0, 0.25])
    assert not c_dot.any() and not c_ddot.any()


# waypoints ----------------------------------------------------------------------------------

SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


def interior_times(knots, n=60):
    """Sample times strictly inside the segments, away from the knots (jerk jumps there)."""
    out = []
    for a, b in zip(knots, knots[1:]):
        out.extend(np.linspace(a, b, n)[1:-1].tolist())
    return out


@pytest.mark.parametrize("heading", ["path", 0.7])
@pytest.mark.parametrize("closed", [False, True])
def test_waypoints_derivatives_and_heading(heading, closed):
    ref = WaypointsReference(
        waypoints_m=SQUARE, speed_mps=0.1, heading_rad=heading, closed=closed, shape=(0.2,)
    )
    assert isinstance(ref, Reference) and ref.n_pose == 4
    knots = ref.knot_times_s
    h_margin = 3 * H_S
    for t in interior_times(knots):
        if min(abs(t - k) for k in knots) < h_margin:
            continue
        if not closed and min(t - knots[0], knots[-1] - t) < 0.3:
            continue  # next to the rest ends the heading turns fast; checked separately
        c_d, c_dot, _ = assert_derivatives_match(ref, t, rtol=1e-5)
        if heading == "path":
            assert abs(wrap_to_pi(c_d[2] - motion_direction(ref, t))) < 1e-6
        else:
            assert c_d[2] == 0.7 and c_dot[2] == 0.0


@pytest.mark.parametrize("closed", [False, True])
def test_waypoints_pass_through_every_waypoint_at_its_time(closed):
    times = (1.0, 3.0, 4.5, 8.0) + ((10.0,) if closed else ())
    ref = WaypointsReference(waypoints_m=SQUARE, times_s=times, closed=closed, shape=(0.2,))
    assert ref.knot_times_s == times
    points = SQUARE + ([SQUARE[0]] if closed else [])
    for t, point in zip(times, points):
        np.testing.assert_allclose(ref.evaluate(t)[0][:2], point, atol=1e-12)


def test_speed_mps_assigns_times_by_chord_length():
    ref = WaypointsReference(waypoints_m=[(0, 0), (3, 4), (3, 5)], speed_mps=0.5, shape=(0.2,))
    assert ref.knot_times_s == pytest.approx((0.0, 10.0, 12.0))
    closed = WaypointsReference(waypoints_m=SQUARE, speed_mps=0.25, closed=True, shape=(0.2,))
    assert closed.knot_times_s == pytest.approx((0.0, 4.0, 8.0, 12.0, 16.0))
    # the spline does not keep the speed constant, but it averages speed_mps along the chords
    for t, point in zip(closed.knot_times_s, SQUARE + [SQUARE[0]]):
        np.testing.assert_allclose(closed.evaluate(t)[0][:2], point, atol=1e-12)


def test_open_waypoints_rest_at_the_ends_and_hold_them():
    ref = WaypointsReference(waypoints_m=SQUARE, times_s=(0.0, 5.0, 10.0, 15.0), shape=(0.2,))
    # clamped: zero velocity at the ends, so the hold joins with a continuous velocity
    np.testing.assert_allclose(ref.evaluate(1e-9)[1][:2], 0.0, atol=1e-8)
    np.testing.assert_allclose(ref.evaluate(15.0 - 1e-9)[1][:2], 0.0, atol=1e-8)
    for t, point in ((-5.0, SQUARE[0]), (0.0, SQUARE[0]), (15.0, SQUARE[-1]), (1e6, SQUARE[-1])):
        c_d, c_dot, c_ddot = ref.evaluate(t)
        np.testing.assert_allclose(c_d[:2], point)
        assert c_d[3] == 0.2
        np.testing.assert_array_equal(c_dot, np.zeros(4))
        np.testing.assert_array_equal(c_ddot, np.zeros(4))
    # the held heading is the limit of the direction of motion at that end
    start_q, end_q = ref.evaluate(-1.0)[0][2], ref.evaluate(20.0)[0][2]
    for eps in (1e-3, 1e-5):
        assert abs(wrap_to_pi(ref.evaluate(eps)[0][2] - start_q)) < 20 * eps
        assert abs(wrap_to_pi(ref.evaluate(15.0 - eps)[0][2] - end_q)) < 20 * eps
    assert abs(wrap_to_pi(motion_direction(ref, 1e-3) - start_q)) < 1e-2
    # inside the rest windows next to the ends: end heading, zero heading rates
    c_d, c_dot, c_ddot = ref.evaluate(1e-12)
    assert c_d[2] == start_q and c_dot[2] == 0.0 and c_ddot[2] == 0.0


def test_two_waypoints_go_straight_start_and_stop_at_rest():
    ref = WaypointsReference(waypoints_m=[(0, 0), (0, 2)], times_s=(0, 4), shape=(0.2,))
    for t in (-1.0, 0.0, 0.5, 2.0, 3.9, 4.0, 9.0):
        c_d, c_dot, c_ddot = ref.evaluate(t)
        assert c_d[0] == 0.0 and c_d[2] == pytest.approx(math.pi / 2)
        assert c_dot[2] == 0.0
    assert ref.evaluate(2.0)[0][1] == pytest.approx(1.0)
    assert ref.evaluate(2.0)[1][1] == pytest.approx(0.75)  # 1.5 x the average 0.5 m/s


def test_closed_waypoints_repeat_with_their_period():
    ref = WaypointsReference(waypoints_m=SQUARE, speed_mps=0.1, closed=True, shape=(0.2,))
    period = ref.knot_times_s[-1] - ref.knot_times_s[0]
    for t in (-7.3, 1.0, 13.0, 33.3):
        a, b = ref.evaluate(t), ref.evaluate(t + 3 * period)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-9)
    # smooth through the closing point (periodic spline): no velocity jump there
    before, after = ref.evaluate(period - 1e-7), ref.evaluate(period + 1e-7)
    np.testing.assert_allclose(before[1], after[1], atol=1e-6)
    assert_derivatives_match(ref, period - 0.5, rtol=1e-5)


def test_waypoints_with_an_interior_stop_reject_the_path_heading():
    back_and_forth = dict(waypoints_m=[(0, 0), (1, 0), (0, 0)], speed_mps=0.1, shape=(0.2,))
    with pytest.raises(ConfigError, match="heading_rad"):
        WaypointsReference(**back_and_forth)
    fixed = WaypointsReference(**back_and_forth, heading_rad=0.0)
    np.testing.assert_allclose(fixed.evaluate(10.0)[0][:2], [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(waypoints_m=[(0, 0)]), "waypoints_m"),
        (dict(waypoints_m=[(0, 0), (1,)]), "waypoints_m"),
        (dict(waypoints_m=[(0, 0), (1, float("nan"))]), "waypoints_m"),
        (dict(waypoints_m=5), "waypoints_m"),
        (dict(waypoints_m="abc"), "waypoints_m"),
        (dict(waypoints_m=[(0, 0), (1, 0)], closed=True), "waypoints_m"),
        (dict(waypoints_m=[(0, 0), (0, 0), (1, 0)]), "waypoints_m"),  # zero chord
        (dict(waypoints_m=[(0, 0), (0, 0)], speed_mps=None, times_s=(0, 1)), "waypoints_m"),
        (dict(speed_mps=0.0), "speed_mps"),
        (dict(speed_mps="fast"), "speed_mps"),
        (dict(speed_mps=None), "speed_mps"),  # neither speed_mps nor times_s
        (dict(times_s=(0, 1, 2)), "times_s"),  # both
        (dict(speed_mps=None, times_s=(0, 1)), "times_s"),  # wrong length
        (dict(speed_mps=None, times_s=(0, 2, 1)), "times_s"),
        (dict(speed_mps=None, times_s=(0, 1, 1)), "times_s"),
        (dict(speed_mps=None, times_s=(0, 1, float("inf"))), "times_s"),
        (dict(speed_mps=None, times_s=(0, 1, 2), closed=True), "times_s"),  # needs 4
        (dict(closed="yes"), "closed"),
        (dict(heading_rad="north"), "heading_rad"),
        (dict(shape=None), "shape"),
        (dict(rest_speed_mps=float("nan")), "rest_speed_mps"),
    ],
)
def test_waypoints_validation_names_the_argument(kwargs, name):
    base = dict(waypoints_m=[(0, 0), (1, 0), (1, 1)], speed_mps=0.1, shape=(0.2,))
    base.update(kwargs)
    with pytest.raises(ConfigError, match=name):
        WaypointsReference(**base)


# all new kinds: frozen, keyword-only, hashable ---------------------------------------------


@pytest.mark.parametrize(
    "cls, kwargs",
    [
        (SinusoidReference, dict(amplitude_m=(5, 15), angular_rate_radps=(0.3, 0.1), shape=(0.5,))),
        (CircleReference, dict(center_m=(0, 0), radius_m=1, angular_rate_radps=0.1, shape=(0.5,))),
        (WaypointsReference, dict(waypoints_m=SQUARE, speed_mps=0.1, shape=(0.5,))),
    ],
)
def test_new_references_are_frozen_keyword_only_and_hashable(cls, kwargs):
    ref = cls(**kwargs)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.shape = (1.0,)
    with pytest.raises(TypeError):
        cls(*kwargs.values())
    assert ref == cls(**kwargs) and hash(ref) == hash(cls(**kwargs))
    assert isinstance(ref.shape, tuple) and all(type(v) is float for v in ref.shape)


# make_reference -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, expected",
    [
        (
            {"kind": "constant", "pose": [0.5, -0.2, 0.1, 0.3]},
            ConstantReference((0.5, -0.2, 0.1, 0.3)),
        ),
        (
            {
                "kind": "line",
                "origin_m": [0.3, 0.0],
                "velocity_mps": [0.0, 0.1],
                "heading_rad": math.pi / 2,
                "shape": [0.25],
            },
            thesis_line(),
        ),
        (
            {"kind": "line", "origin_m": [0, 0], "velocity_mps": [1, 0], "shape": [0.25]},
            LineReference(origin_m=(0, 0), velocity_mps=(1, 0), shape=(0.25,)),
        ),
        (
            {"kind": "sinusoid", "preset": "thesis_smc", "shape": [0.5]},
            SinusoidReference.thesis_smc(shape=(0.5,)),
        ),
        (
            {"kind": "sinusoid", "preset": "thesis_mpc", "shape": [0.5], "offset_m": [1, 2]},
            SinusoidReference.thesis_mpc(shape=(0.5,), offset_m=(1, 2)),
        ),
        (
            {
                "kind": "sinusoid",
                "amplitude_m": [1, 2],
                "angular_rate_radps": [0.1, 0.2],
                "phase_rad": [0.5, 0],
                "heading_rad": "path",
                "heading_at_rest_rad": 0.0,
                "shape": [0.5],
            },
            SinusoidReference(
                amplitude_m=(1, 2),
                angular_rate_radps=(0.1, 0.2),
                phase_rad=(0.5, 0),
                heading_at_rest_rad=0.0,
                shape=(0.5,),
            ),
        ),
        (
            {
                "kind": "circle",
                "center_m": [0, 0],
                "radius_m": 1,
                "angular_rate_radps": -0.1,
                "shape": [0.25],
            },
            CircleReference(center_m=(0, 0), radius_m=1, angular_rate_radps=-0.1, shape=(0.25,)),
        ),
        (
            {
                "kind": "waypoints",
                "waypoints_m": [[0, 0], [1, 0], [1, 1]],
                "times_s": [0, 5, 9],
                "shape": [0.25],
            },
            WaypointsReference(
                waypoints_m=[(0, 0), (1, 0), (1, 1)], times_s=(0, 5, 9), shape=(0.25,)
            ),
        ),
        (
            {
                "kind": "waypoints",
                "waypoints_m": SQUARE,
                "speed_mps": 0.1,
                "closed": True,
                "heading_rad": 0.0,
                "shape": [0.25],
            },
            WaypointsReference(
                waypoints_m=SQUARE, speed_mps=0.1, closed=True, heading_rad=0.0, shape=(0.25,)
            ),
        ),
    ],
)
def test_make_reference_builds_every_kind(spec, expected):
    ref = make_reference(spec, 4)
    assert ref == expected and type(ref) is type(expected)
    for t in (0.0, 2.5, 30.0):
        for a, b in zip(ref.evaluate(t), expected.evaluate(t)):
            np.testing.assert_array_equal(a, b)


def test_make_reference_three_robot_shape():
    spec = {
        "kind": "circle",
        "center_m": [0, 0],
        "radius_m": 1,
        "angular_rate_radps": 0.1,
        "shape": [1.0, 0.5, 0.6],
    }
    assert make_reference(spec, 6).n_pose == 6
    with pytest.raises(ConfigError, match="shape"):
        make_reference(spec, 4)
    with pytest.raises(ConfigError, match="pose"):
        make_reference({"kind": "constant", "pose": [0, 0, 0, 1]}, 6)


@pytest.mark.parametrize(
    "spec, n_pose, name",
    [
        (
            {
                "kind": "line",
                "origin_m": [0, 0],
                "velocity_mps": [1, 0],
                "shape": [0.2],
                "speed": 1,
            },
            4,
            "speed",
        ),
        (
            {
                "kind": "circle",
                "center_m": [0, 0],
                "radius_m": 1,
                "angular_rate_radps": 0.1,
                "shape": [0.2],
                "preset": "thesis_smc",
            },
            4,
            "preset",
        ),  # presets: sinusoid only
        ({"kind": "sinusoid", "preset": "thesis_smc", "shape": [0.2], "_spline": 1}, 4, "_spline"),
        (
            {
                "kind": "waypoints",
                "waypoints_m": SQUARE,
                "speed_mps": 1,
                "shape": [0.2],
                "_knots": [],
            },
            4,
            "_knots",
        ),
        ({"kind": "spiral", "shape": [0.2]}, 4, "kind"),
        ({"kind": 3}, 4, "kind"),
        ({"shape": [0.2]}, 4, "kind"),
        ({"kind": "sinusoid", "preset": "thesis_lqr", "shape": [0.2]}, 4, "preset"),
        ({"kind": "sinusoid", "shape": [0.2]}, 4, "amplitude_m"),  # missing key
        ({"kind": "line", "origin_m": [0, 0], "velocity_mps": [1, 0]}, 4, "shape"),
        ({"kind": "constant"}, 4, "pose"),
        (
            {
                "kind": "circle",
                "center_m": [0, 0],
                "radius_m": -1,
                "angular_rate_radps": 0.1,
                "shape": [0.2],
            },
            4,
            "radius_m",
        ),
        ({"kind": "line", "origin_m": [0, 0], "velocity_mps": [1, 0], "shape": [0.2]}, 3, "n_pose"),
        (
            {"kind": "line", "origin_m": [0, 0], "velocity_mps": [1, 0], "shape": [0.2]},
            4.0,
            "n_pose",
        ),
        ([("kind", "line")], 4, "mapping"),
    ],
)
def test_make_reference_rejects_bad_specs(spec, n_pose, name):
    with pytest.raises(ConfigError, match=name):
        make_reference(spec, n_pose)
