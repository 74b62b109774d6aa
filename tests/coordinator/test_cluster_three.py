"""Three-robot cluster kinematics (Mas, Petrovic & Kitts 2008, signed beta_c): property tests."""

import math
import re

import numpy as np
import pytest
from hypothesis import assume, given, reject, settings
from hypothesis import strategies as st

from coordinator.cluster import (
    ClusterDefinition,
    SingularConfigurationError,
    ThreeRobotCluster,
    make_cluster,
)
from protocol.mathutil import wrap_to_pi
from tests.coordinator.cluster_checks import numeric_jacobian as _numeric_jacobian
from tests.coordinator.cluster_checks import robot_diff

CLUSTER = ThreeRobotCluster()
#: margins kept from the singular set in the random configurations (m, dimensionless)
MARGIN_M, MARGIN_SIN = 0.02, 0.05

PROPERTY = settings(max_examples=150, deadline=None)

coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
heading = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi)
side = st.floats(min_value=0.05, max_value=4.0)
rate = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
vectors9 = st.lists(rate, min_size=9, max_size=9).map(np.array)
vectors6 = st.lists(rate, min_size=6, max_size=6).map(np.array)


@st.composite
def signed_betas(draw):
    """beta in +-[0.05, pi - 0.05]: clear of collinear."""
    magnitude = draw(st.floats(min_value=0.05, max_value=math.pi - 0.05))
    return magnitude if draw(st.booleans()) else -magnitude


@st.composite
def robot_vectors(draw):
    """Random non-singular r: robot 1 anywhere, robots 2 and 3 at random sides and angle."""
    x1, y1, theta = draw(coord), draw(coord), draw(angle)
    q, p, beta = draw(side), draw(side), draw(signed_betas())
    r = np.array(
        [
            x1,
            y1,
            draw(heading),
            x1 + q * math.cos(theta),
            y1 + q * math.sin(theta),
            draw(heading),
            x1 + p * math.cos(theta + beta),
            y1 + p * math.sin(theta + beta),
            draw(heading),
        ]
    )
    assume(not CLUSTER.is_singular(r, min_spacing_m=MARGIN_M, min_sin_beta=MARGIN_SIN))
    return r


@st.composite
def cluster_vectors(draw):
    c = np.array(
        [
            draw(coord),
            draw(coord),
            draw(angle),
            draw(signed_betas()),
            draw(side),
            draw(side),
            draw(angle),
            draw(angle),
            draw(angle),
        ]
    )
    try:
        r = CLUSTER.inverse(c)
    except SingularConfigurationError:  # e.g. beta near pi with short sides: robot 1 at m
        reject()
    assume(not CLUSTER.is_singular(r, MARGIN_M, MARGIN_SIN))
    return c


def numeric_jacobian(r, h=1e-6):
    return _numeric_jacobian(CLUSTER, r, h)


def mirror(r):
    """Reflection y -> -y of a robot vector (headings q -> -q)."""
    out = np.array(r, float)
    out[1::3] *= -1.0
    out[2::3] *= -1.0
    return out


# -- definition ---------------------------------------------------------------------------


def test_attributes():
    assert isinstance(CLUSTER, ClusterDefinition)
    assert CLUSTER.names == ("x_c", "y_c", "Q_c", "beta_c", "q_c", "p_c", "q1", "q2", "q3")
    assert (CLUSTER.n_robots, CLUSTER.n_pose, CLUSTER.size) == (3, 6, 9)
    assert CLUSTER.angle_mask.tolist() == [False, False, True, True, False, False, True, True, True]
    with pytest.raises(ValueError):
        CLUSTER.angle_mask[0] = True  # read-only
    assert "min_sin_beta" in repr(CLUSTER)


def test_definition_values_and_mirror_image():
    # right triangle, robot 1 at the right angle, robots 1-2-3 counter-clockwise
    r = [0.0, 0.0, 0.1, 2.0, 0.0, 0.2, 0.0, 1.0, 0.3]
    c = CLUSTER.forward(r)
    x_c, y_c = 2.0 / 3.0, 1.0 / 3.0
    expected = [x_c, y_c, math.atan2(-y_c, -x_c), math.pi / 2, 2.0, 1.0, 0.1, 0.2, 0.3]
    np.testing.assert_allclose(c, expected, atol=1e-15)
    # mirror image: same sides, beta of the opposite sign, heading mirrored
    cm = CLUSTER.forward(mirror(r))
    np.testing.assert_allclose(
        cm, [x_c, -y_c, -expected[2], -math.pi / 2, 2.0, 1.0, -0.1, -0.2, -0.3]
    )
    # and the inverse tells the two apart
    np.testing.assert_allclose(CLUSTER.inverse(c), r, atol=1e-15)
    np.testing.assert_allclose(CLUSTER.inverse(cm), mirror(r), atol=1e-15)


def test_heading_points_from_centroid_to_robot_1():
    # equilateral triangle with robot 1 straight ahead (+x) of the centroid
    k = 2.0 * math.pi / 3.0
    pts = [(math.cos(i * k), math.sin(i * k)) for i in range(3)]
    r = [v for (x, y) in pts for v in (x + 1.0, y - 2.0, 0.0)]
    c = CLUSTER.forward(r)
    np.testing.assert_allclose(
        c[:6], [1.0, -2.0, 0.0, math.pi / 3, math.sqrt(3), math.sqrt(3)], atol=1e-15
    )


@PROPERTY
@given(robot_vectors())
def test_heading_is_kitts_mas_theta_in_rep103(r):
    # Kitts & Mas: theta_c = atan2(2/3 x1 - 1/3 (x2 + x3), 2/3 y1 - 1/3 (y2 + y3)), from +y
    x1, y1, x2, y2, x3, y3 = r[[0, 1, 3, 4, 6, 7]]
    theta_c = math.atan2(2 * x1 / 3 - (x2 + x3) / 3, 2 * y1 / 3 - (y2 + y3) / 3)
    q_c = CLUSTER.forward(r)[2]
    assert wrap_to_pi(q_c - (math.pi / 2 - theta_c)) == pytest.approx(0.0, abs=1e-12)


def test_headings_are_wrapped():
    c = CLUSTER.forward([0.0, 0.0, 3 * math.pi, 1.0, 0.0, -7.0, 0.0, 1.0, 4.0])
    np.testing.assert_allclose(c[6:], [math.pi, wrap_to_pi(-7.0), wrap_to_pi(4.0)])


def bisector_inverse(c):
    """The public three-robot code's inverse, re-derived: it places robots 2 and 3 at +-beta/2
    about the median from robot 1, which is only true for an isosceles triangle (q_c = p_c)."""
    x_c, y_c, heading_c, beta, q, p = c[:6]
    dist1 = math.sqrt(q**2 + p**2 + 2 * q * p * math.cos(beta)) / 3.0
    x1, y1 = x_c + dist1 * math.cos(heading_c), y_c + dist1 * math.sin(heading_c)
    back = heading_c + math.pi  # from robot 1 towards the centroid
    return np.array(
        [
            x1,
            y1,
            c[6],
            x1 + q * math.cos(back - beta / 2),
            y1 + q * math.sin(back - beta / 2),
            c[7],
            x1 + p * math.cos(back + beta / 2),
            y1 + p * math.sin(back + beta / 2),
            c[8],
        ]
    )


def test_non_isosceles_round_trip():
    # the bug of the public three-robot code: its inverse assumes that the median from robot 1
    # bisects beta_c, so it round-trips only isosceles triangles.  Ours round-trips any.
    scalene = np.array([0.3, -0.2, 0.4, 3.3, 0.1, -1.0, 0.8, 1.6, 2.0])
    c = CLUSTER.forward(scalene)
    assert abs(c[4] - c[5]) > 1.0  # q_c = 3.01 m, p_c = 1.86 m
    np.testing.assert_allclose(CLUSTER.inverse(c), scalene, atol=1e-14)
    assert np.max(np.abs(bisector_inverse(c) - scalene)) > 0.3  # robot 2 lands 0.48 m off
    # the mirror image round-trips too, with beta of the opposite sign
    cm = CLUSTER.forward(mirror(scalene))
    assert cm[3] == pytest.approx(-c[3])
    np.testing.assert_allclose(cm[4:6], c[4:6])
    np.testing.assert_allclose(CLUSTER.inverse(cm), mirror(scalene), atol=1e-14)
    # for an isosceles triangle the two inverses agree (which is why the bug goes unnoticed)
    iso = CLUSTER.inverse([1.0, 2.0, 0.7, 1.1, 2.0, 2.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(bisector_inverse(CLUSTER.forward(iso)), iso, atol=1e-14)


@PROPERTY
@given(robot_vectors())
def test_mirror_image_has_opposite_beta(r):
    c, cm = CLUSTER.forward(r), CLUSTER.forward(mirror(r))
    assert cm[3] == pytest.approx(-c[3], abs=1e-12)
    np.testing.assert_allclose(cm[[0, 4, 5]], c[[0, 4, 5]], atol=1e-12)
    assert cm[1] == pytest.approx(-c[1], abs=1e-12)
    assert wrap_to_pi(cm[2] + c[2]) == pytest.approx(0.0, abs=1e-12)


@PROPERTY
@given(robot_vectors())
def test_robot_1_is_far_from_the_centroid_unless_degenerate(r):
    # |r1 - centroid| >= max(q_c, p_c) |sin beta_c| / 3: Q_c is undefined only when collinear
    c = CLUSTER.forward(r)
    dist1 = math.hypot(r[0] - c[0], r[1] - c[1])
    assert dist1 >= max(c[4], c[5]) * abs(math.sin(c[3])) / 3.0 * (1 - 1e-12)


# -- properties -----------------------------------------------------------------------------


@PROPERTY
@given(robot_vectors())
def test_jacobian_matches_finite_differences(r):
    np.testing.assert_allclose(CLUSTER.jacobian(r), numeric_jacobian(r), rtol=1e-6, atol=1e-6)


@PROPERTY
@given(robot_vectors())
def test_jacobian_times_inverse_is_identity(r):
    jac, jac_inv = CLUSTER.jacobian(r), CLUSTER.jacobian_inverse(r)
    np.testing.assert_allclose(jac @ jac_inv, np.eye(9), atol=1e-9)
    np.testing.assert_allclose(jac_inv @ jac, np.eye(9), atol=1e-9)


@PROPERTY
@given(robot_vectors())
def test_inverse_of_forward_is_identity(r):
    np.testing.assert_allclose(robot_diff(CLUSTER.inverse(CLUSTER.forward(r)), r), 0, atol=1e-9)


@PROPERTY
@given(cluster_vectors())
def test_forward_of_inverse_is_identity(c):
    np.testing.assert_allclose(
        CLUSTER.difference(CLUSTER.forward(CLUSTER.inverse(c)), c), 0, atol=1e-9
    )


@PROPERTY
@given(robot_vectors(), vectors9)
def test_jacobian_dot_matches_finite_differences(r, r_dot):
    h = 1e-6
    numeric = (CLUSTER.jacobian(r + h * r_dot) - CLUSTER.jacobian(r - h * r_dot)) / (2 * h)
    np.testing.assert_allclose(CLUSTER.jacobian_dot(r, r_dot), numeric, rtol=1e-5, atol=1e-5)


@PROPERTY
@given(robot_vectors(), vectors9)
def test_jacobian_maps_robot_velocity_to_cluster_velocity(r, r_dot):
    h = 1e-6
    step = CLUSTER.difference(CLUSTER.forward(r + h * r_dot), CLUSTER.forward(r - h * r_dot))
    np.testing.assert_allclose(step / (2 * h), CLUSTER.jacobian(r) @ r_dot, rtol=1e-5, atol=1e-5)


@PROPERTY
@given(robot_vectors(), vectors9, vectors9)
def test_apply_methods_agree_with_dense_matrices(r, x, y):
    np.testing.assert_allclose(CLUSTER.jacobian_apply(r, x), CLUSTER.jacobian(r) @ x, atol=1e-12)
    np.testing.assert_allclose(
        CLUSTER.jacobian_inverse_apply(r, x), CLUSTER.jacobian_inverse(r) @ x, atol=1e-12
    )
    jdot = CLUSTER.jacobian_dot(r, x)
    np.testing.assert_allclose(CLUSTER.jacobian_dot_apply(r, x, y), jdot @ y, atol=1e-12)
    np.testing.assert_allclose(CLUSTER.jacobian_dot_apply(r, x), jdot @ x, atol=1e-12)


@PROPERTY
@given(cluster_vectors(), vectors6)
def test_point_velocities_realise_the_commanded_cluster_rates(c, c_dot_pose):
    # base-class generic version: J^-1 position rows at inverse(c)
    pv = CLUSTER.point_velocities(c, c_dot_pose)
    assert pv.shape == (3, 2)
    r = CLUSTER.inverse(c)
    r_dot = np.zeros(9)
    r_dot[[0, 1, 3, 4, 6, 7]] = pv.ravel()
    np.testing.assert_allclose((CLUSTER.jacobian(r) @ r_dot)[:6], c_dot_pose, atol=1e-9)


def test_point_velocities_rigid_motions_and_shape_rates():
    c = CLUSTER.forward([0.3, -0.2, 0.0, 3.3, 0.1, 0.0, 0.8, 1.6, 0.0])
    r = CLUSTER.inverse(c)
    pos = r.reshape(3, 3)[:, :2]
    offsets = pos - pos.mean(axis=0)
    # translation: every robot moves alike
    pv = CLUSTER.point_velocities(c, [0.3, -0.2, 0, 0, 0, 0])
    np.testing.assert_allclose(pv, [[0.3, -0.2]] * 3, atol=1e-15)
    # rotation about the centroid at 1 rad/s: v_i = J2 (r_i - centroid)
    pv = CLUSTER.point_velocities(c, [0, 0, 1.0, 0, 0, 0])
    np.testing.assert_allclose(pv, np.column_stack([-offsets[:, 1], offsets[:, 0]]), atol=1e-14)
    # shape rates leave the centroid in place and change only their own variable
    for k in (3, 4, 5):
        rate_k = np.zeros(6)
        rate_k[k] = 1.0
        pv = CLUSTER.point_velocities(c, rate_k)
        np.testing.assert_allclose(pv.sum(axis=0), 0.0, atol=1e-14)
        h = 1e-6
        r_dot = np.zeros(9)
        r_dot[[0, 1, 3, 4, 6, 7]] = pv.ravel()
        step = CLUSTER.difference(CLUSTER.forward(r + h * r_dot), CLUSTER.forward(r - h * r_dot))
        np.testing.assert_allclose(step[:6] / (2 * h), rate_k, atol=1e-8)


# -- singularities --------------------------------------------------------------------------

SINGULAR_R = {
    "robots 1 and 2 coincide": [0.3, 0.2, 0.0, 0.3, 0.2, 1.0, 1.0, 1.0, 0.0],
    "robots 1 and 3 0.9 mm apart": [0.3, 0.2, 0.0, 1.3, 0.2, 1.0, 0.3009, 0.2, 0.0],
    "robots 2 and 3 coincide": [0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0],
    "collinear, robot 1 at an end": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0],
    "collinear, robot 1 in the middle": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -2.0, 0.0, 0.0],
    "nearly collinear": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.019, 0.0],  # sin beta 0.0095
    "robot 1 at the centroid": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0],
}


@pytest.mark.parametrize("r", list(SINGULAR_R.values()), ids=list(SINGULAR_R))
def test_singular_configurations_raise(r):
    assert CLUSTER.is_singular(r)
    for method in (CLUSTER.forward, CLUSTER.jacobian, CLUSTER.jacobian_inverse):
        with pytest.raises(SingularConfigurationError, match="min_spacing_m|min_sin_beta"):
            method(r)
    with pytest.raises(SingularConfigurationError):
        CLUSTER.jacobian_dot(r, np.ones(9))
    with pytest.raises(SingularConfigurationError):
        CLUSTER.jacobian_inverse_apply(r, np.ones(9))


def test_centroid_at_robot_1_is_guarded_even_without_the_collinearity_guard():
    loose = ThreeRobotCluster(min_sin_beta=0.0)
    r = SINGULAR_R["robot 1 at the centroid"]
    with pytest.raises(SingularConfigurationError, match="centroid"):
        loose.forward(r)
    # a collinear triangle with robot 1 at an end is regular for the *signed* beta_c (the map
    # is smooth through beta = 0), so with the guard switched off it maps consistently
    r = np.array(SINGULAR_R["collinear, robot 1 at an end"])
    assert not loose.is_singular(r)
    np.testing.assert_allclose(loose.jacobian(r) @ loose.jacobian_inverse(r), np.eye(9), atol=1e-12)
    np.testing.assert_allclose(loose.inverse(loose.forward(r)), r, atol=1e-15)


def test_guards_are_configurable_and_validated():
    assert issubclass(SingularConfigurationError, ValueError)
    r = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.03, 0.0]  # sin beta ~ 0.015
    assert not CLUSTER.is_singular(r)
    assert CLUSTER.is_singular(r, min_sin_beta=0.02)
    assert ThreeRobotCluster(min_sin_beta=0.02).is_singular(r)
    assert CLUSTER.is_singular(r, min_spacing_m=1.5)
    with pytest.raises(SingularConfigurationError, match="min_spacing_m"):
        ThreeRobotCluster(min_spacing_m=1.5).forward(r)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="min_spacing_m"):
            ThreeRobotCluster(min_spacing_m=bad)
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="min_sin_beta"):
            ThreeRobotCluster(min_sin_beta=bad)


@pytest.mark.parametrize(
    "shape,reason",
    [
        ((1.0, 1e-4, 1.0), "min_spacing_m"),  # q_c below min_spacing_m
        ((1.0, 1.0, -2.0), "min_spacing_m"),  # negative p_c
        ((0.0, 1.0, 2.0), "collinear"),  # beta = 0
        ((math.pi, 1.0, 1.0), "collinear"),  # beta = pi, q = p: robot 1 at the centroid too
        ((0.5, 0.0015, 0.0015), "robots 2 and 3"),  # robots 2 and 3 0.74 mm apart
    ],
)
def test_inverse_rejects_singular_shapes(shape, reason):
    beta, q, p = shape
    with pytest.raises(SingularConfigurationError, match=reason):
        CLUSTER.inverse([0.0, 0.0, 0.0, beta, q, p, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "bad", [[0.0] * 8, [[0.0] * 9], [0.0, 0.0, 0.0, 1.0, float("nan"), 0.0, 0, 1, 0], "abcdefghi"]
)
def test_bad_vectors_raise_value_error(bad):
    with pytest.raises(ValueError):
        CLUSTER.forward(bad)


def test_make_cluster_three():
    cluster = make_cluster("three")
    assert isinstance(cluster, ThreeRobotCluster)
    assert make_cluster("three", min_spacing_m=0.02, min_sin_beta=0.1).min_sin_beta == 0.1
    with pytest.raises(TypeError):
        make_cluster("three", bogus=1)


# -- closed-form point velocities (ThreeRobotCluster.point_velocities) ------------------
def _generic_point_rows(cluster, c, c_dot_pose):
    """Position rows of the dense ``jacobian_inverse(inverse(c))`` times the pose rates."""
    j_inv = cluster.jacobian_inverse(cluster.inverse(c))
    return (j_inv[[0, 1, 3, 4, 6, 7], :6] @ np.asarray(c_dot_pose, float)).reshape(3, 2)


@PROPERTY
@given(cluster_vectors(), vectors6)
def test_point_velocities_closed_form_is_the_generic_jacobian_inverse(c, c_dot_pose):
    expected = _generic_point_rows(CLUSTER, c, c_dot_pose)
    np.testing.assert_allclose(CLUSTER.point_velocities(c, c_dot_pose), expected, atol=1e-12)
    np.testing.assert_allclose(
        ClusterDefinition.point_velocities(CLUSTER, c, c_dot_pose), expected, atol=1e-12
    )
    values = CLUSTER.point_velocity_values(c.tolist(), c_dot_pose.tolist())
    assert all(type(v) is float for v in values)
    np.testing.assert_array_equal(values, CLUSTER.point_velocities(c, c_dot_pose).ravel())


def test_point_velocities_closed_form_on_random_triangles():
    """Seeded random robots (any shape, not only the well-conditioned strategies above):
    closed form == generic J^-1 position rows to 1e-12 wherever the triangle is regular."""
    rng = np.random.default_rng(2024)
    checked = 0
    for _ in range(3000):
        r = rng.normal(size=9) * rng.choice([0.1, 1.0, 3.0])
        c_dot_pose = rng.normal(size=6)
        if CLUSTER.is_singular(r):
            continue
        c = CLUSTER.forward(r)
        try:
            expected = _generic_point_rows(CLUSTER, c, c_dot_pose)
        except SingularConfigurationError:
            with pytest.raises(SingularConfigurationError):
                CLUSTER.point_velocities(c, c_dot_pose)
            continue
        scale = max(1.0, float(np.abs(expected).max()))
        np.testing.assert_allclose(
            CLUSTER.point_velocities(c, c_dot_pose), expected, rtol=0, atol=1e-12 * scale
        )
        checked += 1
    assert checked > 2500


def test_float_level_forward_and_pose_error_are_the_public_ones():
    rng = np.random.default_rng(9)
    for _ in range(200):
        r = rng.normal(size=9)
        if CLUSTER.is_singular(r):
            continue
        c = CLUSTER.forward_values(r.tolist())
        assert all(type(v) is float for v in c)
        np.testing.assert_array_equal(c, CLUSTER.forward(r))
        c_d = rng.normal(size=6) * 4.0
        err = CLUSTER.pose_error_values(c_d.tolist(), c)
        np.testing.assert_array_equal(err, CLUSTER.pose_error(c_d, np.array(c)))
        assert abs(err[2]) <= math.pi and abs(err[3]) <= math.pi


@pytest.mark.parametrize(
    "c, c_dot_pose",
    [
        ([0.0] * 8, [0.0] * 6),  # wrong shapes
        ([0.0, 0, 0, 1.0, 0.5, 0.5, 0, 0, 0], [0.0] * 5),
        ([0.0, 0, 0, 1.0, 0.5, 0.5, 0, 0, math.nan], [0.0] * 6),  # non-finite
        ([0.0, 0, 0, 1.0, 0.5, 0.5, 0, 0, 0], [0.0, math.inf, 0, 0, 0, 0]),
        ([0.0, 0, 0, 1.0, 0.0, 0.5, 0, 0, 0], [0.0] * 6),  # q_c = 0
        ([0.0, 0, 0, 1.0, 0.5, -0.5, 0, 0, 0], [0.0] * 6),  # p_c < 0
        ([0.0, 0, 0, 0.001, 0.5, 0.5, 0, 0, 0], [0.0] * 6),  # collinear
        ([0.0, 0, 0, math.pi, 0.5, 0.5, 0, 0, 0], [0.0] * 6),
    ],
)
def test_point_velocities_raise_like_the_generic_version(c, c_dot_pose):
    with pytest.raises(ValueError) as generic:
        ClusterDefinition.point_velocities(CLUSTER, c, c_dot_pose)
    with pytest.raises(type(generic.value), match="^%s$" % re.escape(str(generic.value))):
        CLUSTER.point_velocities(c, c_dot_pose)
