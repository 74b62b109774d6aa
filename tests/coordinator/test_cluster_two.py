"""Two-robot cluster kinematics (thesis eq. 2.2, d_c = half spacing): property tests."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.cluster import (
    ClusterDefinition,
    SingularConfigurationError,
    TwoRobotCluster,
    make_cluster,
)
from protocol.mathutil import wrap_to_pi
from tests.coordinator.cluster_checks import numeric_jacobian as _numeric_jacobian
from tests.coordinator.cluster_checks import robot_diff

CLUSTER = TwoRobotCluster()

coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
heading = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
rate = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


@st.composite
def robot_vectors(draw, min_spacing=0.05):
    """Random r = [x1, y1, q1, x2, y2, q2] with the robots at least min_spacing apart."""
    x2, y2 = draw(coord), draw(coord)
    s = draw(st.floats(min_value=min_spacing, max_value=5.0))
    ang = draw(st.floats(min_value=-math.pi, max_value=math.pi))
    return np.array(
        [x2 + s * math.cos(ang), y2 + s * math.sin(ang), draw(heading), x2, y2, draw(heading)]
    )


@st.composite
def cluster_vectors(draw):
    return np.array(
        [
            draw(coord),
            draw(coord),
            draw(st.floats(min_value=-math.pi, max_value=math.pi)),
            draw(st.floats(min_value=0.01, max_value=3.0)),
            draw(st.floats(min_value=-math.pi, max_value=math.pi)),
            draw(st.floats(min_value=-math.pi, max_value=math.pi)),
        ]
    )


vectors6 = st.lists(rate, min_size=6, max_size=6).map(np.array)
vectors4 = st.lists(rate, min_size=4, max_size=4).map(np.array)


def numeric_jacobian(r, h=1e-6):
    return _numeric_jacobian(CLUSTER, r, h)


# -- definition ---------------------------------------------------------------------------


def test_attributes():
    assert isinstance(CLUSTER, ClusterDefinition)
    assert CLUSTER.names == ("x_c", "y_c", "Q_c", "d_c", "q1", "q2")
    assert CLUSTER.n_robots == 2
    assert CLUSTER.n_pose == 4
    assert CLUSTER.size == 6
    assert CLUSTER.angle_mask.tolist() == [False, False, True, False, True, True]
    with pytest.raises(ValueError):
        CLUSTER.angle_mask[0] = True  # read-only


def test_definition_values():
    # robot 1 at phi = Q_c - pi/2 from the centre: robots on the x axis, robot 1 at +x
    c = CLUSTER.forward([1.0, 0.0, 0.3, -1.0, 0.0, -0.2])
    np.testing.assert_allclose(c, [0.0, 0.0, math.pi / 2, 1.0, 0.3, -0.2], atol=1e-15)
    # thesis experiment start: robots (0.2, 0, pi/2), (0, 0, pi/2)
    c = CLUSTER.forward([0.2, 0.0, math.pi / 2, 0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(c, [0.1, 0.0, math.pi / 2, 0.1, math.pi / 2, math.pi / 2])
    # the BAFC experiment's reference: x_c = 0.5, d_c = 0.3, Q_c = pi/2 -> x1 = 0.8, x2 = 0.2
    r = CLUSTER.inverse([0.5, 2.0, math.pi / 2, 0.3, math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(r, [0.8, 2.0, math.pi / 2, 0.2, 2.0, math.pi / 2], atol=1e-15)
    # Q_c = atan2(y1 - y2, x1 - x2) + pi/2, wrapped: robot 1 at -x gives Q_c = -pi/2
    c = CLUSTER.forward([-1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    assert c[2] == pytest.approx(-math.pi / 2)
    # robot 1 straight below robot 2: atan2 = -pi/2, Q_c = 0
    assert CLUSTER.forward([0.0, -1.0, 0.0, 0.0, 1.0, 0.0])[2] == pytest.approx(0.0)


def test_headings_are_wrapped():
    c = CLUSTER.forward([0.0, 0.0, 3 * math.pi, 1.0, 0.0, -7.0])
    assert c[4] == pytest.approx(math.pi)
    assert c[5] == pytest.approx(wrap_to_pi(-7.0))
    assert -math.pi < c[2] <= math.pi


# -- properties -----------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(robot_vectors())
def test_jacobian_matches_finite_differences(r):
    np.testing.assert_allclose(CLUSTER.jacobian(r), numeric_jacobian(r), rtol=1e-6, atol=1e-6)


@settings(max_examples=300, deadline=None)
@given(robot_vectors(min_spacing=0.01))
def test_jacobian_times_inverse_is_identity(r):
    jac, jac_inv = CLUSTER.jacobian(r), CLUSTER.jacobian_inverse(r)
    np.testing.assert_allclose(jac @ jac_inv, np.eye(6), atol=1e-9)
    np.testing.assert_allclose(jac_inv @ jac, np.eye(6), atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(robot_vectors(min_spacing=0.01))
def test_inverse_of_forward_is_identity(r):
    np.testing.assert_allclose(robot_diff(CLUSTER.inverse(CLUSTER.forward(r)), r), 0, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(cluster_vectors())
def test_forward_of_inverse_is_identity(c):
    np.testing.assert_allclose(
        CLUSTER.difference(CLUSTER.forward(CLUSTER.inverse(c)), c), 0, atol=1e-9
    )


@settings(max_examples=300, deadline=None)
@given(robot_vectors(), vectors6)
def test_jacobian_dot_matches_finite_differences(r, r_dot):
    h = 1e-6
    numeric = (CLUSTER.jacobian(r + h * r_dot) - CLUSTER.jacobian(r - h * r_dot)) / (2 * h)
    np.testing.assert_allclose(CLUSTER.jacobian_dot(r, r_dot), numeric, rtol=1e-5, atol=1e-5)


@settings(max_examples=300, deadline=None)
@given(robot_vectors(), vectors6)
def test_jacobian_maps_robot_velocity_to_cluster_velocity(r, r_dot):
    # directional derivative of c along r_dot equals J r_dot: the Jacobian is the velocity map
    h = 1e-6
    c_plus, c_minus = CLUSTER.forward(r + h * r_dot), CLUSTER.forward(r - h * r_dot)
    step = CLUSTER.difference(c_plus, c_minus) / (2 * h)
    np.testing.assert_allclose(step, CLUSTER.jacobian(r) @ r_dot, rtol=1e-5, atol=1e-5)


@settings(max_examples=300, deadline=None)
@given(cluster_vectors(), vectors4, rate, rate)
def test_point_velocities_match_inverse_jacobian(c, c_dot_pose, q1_dot, q2_dot):
    r_dot = CLUSTER.jacobian_inverse(CLUSTER.inverse(c)) @ np.r_[c_dot_pose, q1_dot, q2_dot]
    pv = CLUSTER.point_velocities(c, c_dot_pose)
    assert pv.shape == (2, 2)
    np.testing.assert_allclose(pv, r_dot[[0, 1, 3, 4]].reshape(2, 2), atol=1e-12)
    # and the generic (base-class) version agrees with the closed form
    generic = ClusterDefinition.point_velocities(CLUSTER, c, c_dot_pose)
    np.testing.assert_allclose(generic, pv, atol=1e-12)


def test_point_velocities_rotation_erratum_1():
    # Q_c = pi/2 (phi = 0): robot 1 at +x, robot 2 at -x of the centre, d_c = 1.
    # Rotating CCW at 1 rad/s moves robot 1 to +y and robot 2 to -y.  The thesis's eq. 3.6
    # (robot 2: +d_c dQ cos(phi)) would move both to +y, i.e. translate instead of rotate.
    pv = CLUSTER.point_velocities([0, 0, math.pi / 2, 1.0, 0, 0], [0, 0, 1.0, 0])
    np.testing.assert_allclose(pv, [[0.0, 1.0], [0.0, -1.0]], atol=1e-15)
    # d_c_dot = 1: robots move apart along the robot-2 -> robot-1 axis
    pv = CLUSTER.point_velocities([0, 0, math.pi / 2, 1.0, 0, 0], [0, 0, 0, 1.0])
    np.testing.assert_allclose(pv, [[1.0, 0.0], [-1.0, 0.0]], atol=1e-15)
    # translation moves both robots alike
    pv = CLUSTER.point_velocities([0, 0, 0.7, 0.4, 0, 0], [0.3, -0.2, 0, 0])
    np.testing.assert_allclose(pv, [[0.3, -0.2], [0.3, -0.2]], atol=1e-15)


def test_thesis_jacobian_d_row_is_right_for_half_spacing():
    # Thesis: d_c row = [dx, dy, 0, -dx, -dy, 0] / eps2 with eps2 = 2 sqrt(dx^2 + dy^2)
    r = np.array([0.7, -0.4, 0.0, 0.1, 0.4, 0.0])
    dx, dy = r[0] - r[3], r[1] - r[4]
    eps1, eps2 = dx**2 + dy**2, 2 * math.hypot(dx, dy)
    thesis = np.array(
        [
            [0.5, 0, 0, 0.5, 0, 0],
            [0, 0.5, 0, 0, 0.5, 0],
            [-dy / eps1, dx / eps1, 0, dy / eps1, -dx / eps1, 0],
            [dx / eps2, dy / eps2, 0, -dx / eps2, -dy / eps2, 0],
            [0, 0, 1, 0, 0, 0],
            [0, 0, 0, 0, 0, 1],
        ]
    )
    np.testing.assert_allclose(CLUSTER.jacobian(r), thesis, atol=1e-15)
    np.testing.assert_allclose(numeric_jacobian(r), thesis, atol=1e-7)


# -- singularities --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "r",
    [
        [0.3, 0.2, 0.0, 0.3, 0.2, 1.0],  # coincident
        [0.3, 0.2, 0.0, 0.3009, 0.2, 1.0],  # 0.9 mm apart
        [1e-4, 1e-4, 0.0, 0.0, 0.0, 0.0],
    ],
)
def test_singular_configurations_raise(r):
    assert CLUSTER.is_singular(r)
    for method in (CLUSTER.forward, CLUSTER.jacobian, CLUSTER.jacobian_inverse):
        with pytest.raises(SingularConfigurationError, match="min_spacing_m"):
            method(r)
    with pytest.raises(SingularConfigurationError):
        CLUSTER.jacobian_dot(r, np.ones(6))


def test_singular_is_a_value_error_and_threshold_is_configurable():
    assert issubclass(SingularConfigurationError, ValueError)
    r = [0.0, 0.0, 0.0, 0.0011, 0.0, 0.0]  # 1.1 mm apart
    assert not CLUSTER.is_singular(r)
    CLUSTER.forward(r)
    assert CLUSTER.is_singular(r, min_spacing_m=0.01)
    wide = TwoRobotCluster(min_spacing_m=0.01)
    assert wide.is_singular(r)
    with pytest.raises(SingularConfigurationError):
        wide.forward(r)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="min_spacing_m"):
            TwoRobotCluster(min_spacing_m=bad)


@pytest.mark.parametrize("d_c", [0.0, 1e-4, -0.2])
def test_inverse_rejects_degenerate_or_negative_spacing(d_c):
    with pytest.raises(SingularConfigurationError):
        CLUSTER.inverse([0.0, 0.0, 0.0, d_c, 0.0, 0.0])


@pytest.mark.parametrize(
    "bad", [[0.0] * 5, [[0.0] * 6], [0.0, 0.0, 0.0, 1.0, float("nan"), 0.0], "abcdef"]
)
def test_bad_vectors_raise_value_error(bad):
    with pytest.raises(ValueError):
        CLUSTER.forward(bad)


# -- factory --------------------------------------------------------------------------------


def test_make_cluster():
    assert isinstance(make_cluster("two"), TwoRobotCluster)
    assert make_cluster("two", min_spacing_m=0.02).min_spacing_m == 0.02
    assert make_cluster("three").n_robots == 3
    assert make_cluster(("n", 4)).n_robots == 4
    for kind in ("four", "", 2, None, ("m", 3)):
        with pytest.raises(ValueError, match="unknown cluster kind"):
            make_cluster(kind)


def test_float_level_methods_are_the_public_ones():
    rng = np.random.default_rng(4)
    for _ in range(200):
        r = rng.normal(size=6)
        c = CLUSTER.forward_values(r.tolist())
        assert all(type(v) is float for v in c)
        np.testing.assert_array_equal(c, CLUSTER.forward(r))
        c_d = rng.normal(size=4) * 4.0
        np.testing.assert_array_equal(
            CLUSTER.pose_error_values(c_d.tolist(), c), CLUSTER.pose_error(c_d, np.array(c))
        )
        c_dot = rng.normal(size=4)
        values = CLUSTER.point_velocity_values(c, c_dot.tolist())
        np.testing.assert_array_equal(values, CLUSTER.point_velocities(c, c_dot).ravel())
        j_inv = CLUSTER.jacobian_inverse(CLUSTER.inverse(c))
        np.testing.assert_allclose(values, j_inv[[0, 1, 3, 4], :4] @ c_dot, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "r",
    [[0.0] * 5, [0.0, 0, 0, 0, 0, math.nan], [1.0, 1.0, 0.0, 1.0, 1.0, 0.0]],
)
def test_forward_raises_as_before(r):
    with pytest.raises(ValueError) as info:
        CLUSTER.forward(r)
    if len(r) == 5:
        assert str(info.value) == "r must have shape (6,), got (5,)"
    elif math.isnan(r[-1]):
        assert str(info.value).startswith("r must be finite")
    else:
        assert isinstance(info.value, SingularConfigurationError)
        assert "closer than min_spacing_m" in str(info.value)
    with pytest.raises(ValueError, match="c must be finite"):
        CLUSTER.point_velocities([0, 0, 0, math.nan, 0, 0], [0.0] * 4)
    with pytest.raises(ValueError, match=r"c_dot_pose must have shape \(4,\)"):
        CLUSTER.point_velocities([0, 0, 0, 1.0, 0, 0], [0.0] * 3)
