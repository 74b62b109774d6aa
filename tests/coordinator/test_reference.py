"""References: values, derivatives against finite differences, validation."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.reference import ConstantReference, LineReference, Reference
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
