"""n-robot cluster kinematics (centroid, heading to robot 1, body-frame shape): property tests."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from coordinator.cluster import (
    ClusterDefinition,
    NRobotCluster,
    SingularConfigurationError,
    ThreeRobotCluster,
    TwoRobotCluster,
    make_cluster,
)
from protocol.mathutil import wrap_to_pi
from tests.coordinator.cluster_checks import numeric_jacobian, robot_diff

MAX_N = 50
CLUSTERS = {n: NRobotCluster(n) for n in range(2, MAX_N + 1)}
MARGIN_M = 0.05  # robot 1 at least this far from the centroid in random configurations

PROPERTY = settings(max_examples=120, deadline=None)

sizes = st.integers(min_value=2, max_value=MAX_N)
coord = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
heading = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi)
rate = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


def vectors(size, elements=rate):
    return st.lists(elements, min_size=size, max_size=size).map(np.array)


@st.composite
def robot_vectors(draw, n=None):
    """``(cluster, r)``: a random n-robot configuration, robot 1 clear of the centroid."""
    n = draw(sizes) if n is None else n
    cluster = CLUSTERS[n]
    r = draw(vectors(3 * n, coord))
    r[2::3] = draw(vectors(n, heading))
    assume(not cluster.is_singular(r, min_spacing_m=MARGIN_M))
    return cluster, r


@st.composite
def cluster_vectors(draw):
    """``(cluster, c)`` built from its parts, with the implied u_1 in [MARGIN_M, 3] m."""
    n = draw(sizes)
    cluster = CLUSTERS[n]
    u = draw(vectors(n - 1, st.floats(min_value=-3.0, max_value=3.0)))  # u_2..u_n
    u1 = draw(st.floats(min_value=MARGIN_M, max_value=3.0))
    u[-1] = -u1 - u[:-1].sum()  # so that -(u_2 + ... + u_n) = u_1
    c = np.empty(3 * n)
    c[0], c[1], c[2] = draw(coord), draw(coord), draw(angle)
    c[3 : 2 * n : 2] = u
    c[4 : 2 * n - 1 : 2] = draw(vectors(n - 2, st.floats(min_value=-3.0, max_value=3.0)))
    c[2 * n :] = draw(vectors(n, angle))
    return cluster, c


def rotate(r, alpha, about=(0.0, 0.0)):
    """Rigid rotation of a whole configuration by ``alpha`` about ``about`` (headings too)."""
    out = np.array(r, float)
    x, y = out[0::3] - about[0], out[1::3] - about[1]
    out[0::3] = about[0] + math.cos(alpha) * x - math.sin(alpha) * y
    out[1::3] = about[1] + math.sin(alpha) * x + math.cos(alpha) * y
    out[2::3] += alpha
    return out


# -- definition ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "n,names",
    [
        (2, ("x_c", "y_c", "Q_c", "u2", "q1", "q2")),
        (3, ("x_c", "y_c", "Q_c", "u2", "w2", "u3", "q1", "q2", "q3")),
        (4, ("x_c", "y_c", "Q_c", "u2", "w2", "u3", "w3", "u4", "q1", "q2", "q3", "q4")),
    ],
)
def test_attributes(n, names):
    cluster = NRobotCluster(n)
    assert isinstance(cluster, ClusterDefinition)
    assert cluster.names == names
    assert (cluster.n_robots, cluster.n_pose, cluster.size) == (n, 2 * n, 3 * n)
    assert cluster.angle_mask.tolist() == [False, False, True] + [False] * (2 * n - 3) + [True] * n
    with pytest.raises(ValueError):
        cluster.angle_mask[0] = True  # read-only


def test_names_count_for_large_n():
    cluster = CLUSTERS[MAX_N]
    assert len(cluster.names) == 3 * MAX_N
    assert len(set(cluster.names)) == 3 * MAX_N
    assert cluster.names[3 : 2 * MAX_N][-3:] == ("u49", "w49", "u50")


def test_definition_values_square():
    # unit square around (1, 2), robot 1 straight ahead (+x) of the centroid, CCW order
    pts = [(2.0, 2.0), (1.0, 3.0), (0.0, 2.0), (1.0, 1.0)]
    r = [v for (x, y) in pts for v in (x, y, 0.5)]
    cluster = NRobotCluster(4)
    c = cluster.forward(r)
    # body coordinates equal the world offsets here (Q_c = 0)
    np.testing.assert_allclose(c, [1, 2, 0, 0, 1, -1, 0, 0, 0.5, 0.5, 0.5, 0.5], atol=1e-15)
    np.testing.assert_allclose(
        cluster.body_coordinates(c), [[1, 0], [0, 1], [-1, 0], [0, -1]], atol=1e-15
    )
    # the same square turned by 90 deg: Q_c = pi/2, same shape
    c90 = cluster.forward(rotate(r, math.pi / 2, about=(1.0, 2.0)))
    np.testing.assert_allclose(c90[:8], [1, 2, math.pi / 2, 0, 1, -1, 0, 0], atol=1e-15)


def test_relation_to_the_two_robot_cluster():
    two, n2 = TwoRobotCluster(), NRobotCluster(2)
    for r in ([1.0, 0.0, 0.3, -1.0, 0.0, -0.2], [0.7, -0.4, 0.0, 0.1, 0.4, 1.0]):
        c2, cn = two.forward(r), n2.forward(r)
        np.testing.assert_allclose(cn[:2], c2[:2])
        assert wrap_to_pi(cn[2] - (c2[2] - math.pi / 2)) == pytest.approx(0.0, abs=1e-15)
        assert cn[3] == pytest.approx(-c2[3])  # u_2 = -d_c
        np.testing.assert_allclose(n2.inverse(cn), r, atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(robot_vectors(n=3))
def test_relation_to_the_three_robot_cluster(cluster_r):
    cluster, r = cluster_r
    three = ThreeRobotCluster()
    assume(not three.is_singular(r, min_spacing_m=MARGIN_M, min_sin_beta=0.05))
    c3, cn = three.forward(r), cluster.forward(r)
    np.testing.assert_allclose(cn[:3], c3[:3], atol=1e-12)
    b = cluster.body_coordinates(cn)
    e2, e3 = b[1] - b[0], b[2] - b[0]
    assert math.hypot(*e2) == pytest.approx(c3[4])  # q_c
    assert math.hypot(*e3) == pytest.approx(c3[5])  # p_c
    beta = wrap_to_pi(math.atan2(e3[1], e3[0]) - math.atan2(e2[1], e2[0]))
    assert wrap_to_pi(beta - c3[3]) == pytest.approx(0.0, abs=1e-9)


@PROPERTY
@given(robot_vectors())
@pytest.mark.slow
def test_body_coordinates_obey_the_three_identities(cluster_r):
    cluster, r = cluster_r
    c = cluster.forward(r)
    b = cluster.body_coordinates(c)
    assert b[0, 0] == pytest.approx(math.hypot(r[0] - c[0], r[1] - c[1]))  # u_1 = |r1 - c|
    assert b[0, 1] == 0.0
    np.testing.assert_allclose(b.sum(axis=0), 0.0, atol=1e-9)
    # and reproduce the world offsets after rotation by Q_c
    pos = r.reshape(-1, 3)[:, :2]
    rot = np.array([[math.cos(c[2]), -math.sin(c[2])], [math.sin(c[2]), math.cos(c[2])]])
    np.testing.assert_allclose(b @ rot.T, pos - pos.mean(axis=0), atol=1e-9)


@PROPERTY
@given(robot_vectors(), angle, coord, coord)
def test_rigid_motions_change_only_the_pose(cluster_r, alpha, dx, dy):
    cluster, r = cluster_r
    n = cluster.n_robots
    c = cluster.forward(r)
    moved = rotate(r, alpha, about=(c[0], c[1]))
    moved[0::3] += dx
    moved[1::3] += dy
    expected = c.copy()
    expected[0] += dx
    expected[1] += dy
    expected[2] += alpha
    expected[2 * n :] += alpha
    np.testing.assert_allclose(cluster.difference(cluster.forward(moved), expected), 0, atol=1e-9)


def test_headings_are_wrapped():
    c = NRobotCluster(3).forward([1.0, 0.0, 3 * math.pi, 0.0, 1.0, -7.0, -1.0, -1.0, 4.0])
    np.testing.assert_allclose(c[6:], [math.pi, wrap_to_pi(-7.0), wrap_to_pi(4.0)])
    assert -math.pi < c[2] <= math.pi


# -- properties -----------------------------------------------------------------------------


@PROPERTY
@given(robot_vectors())
@pytest.mark.slow
def test_jacobian_matches_finite_differences(cluster_r):
    cluster, r = cluster_r
    np.testing.assert_allclose(
        cluster.jacobian(r), numeric_jacobian(cluster, r), rtol=1e-6, atol=1e-6
    )


@PROPERTY
@given(robot_vectors())
@pytest.mark.slow
def test_jacobian_times_inverse_is_identity(cluster_r):
    cluster, r = cluster_r
    jac, jac_inv = cluster.jacobian(r), cluster.jacobian_inverse(r)
    eye = np.eye(cluster.size)
    np.testing.assert_allclose(jac @ jac_inv, eye, atol=1e-9)
    np.testing.assert_allclose(jac_inv @ jac, eye, atol=1e-9)


@PROPERTY
@given(robot_vectors())
@pytest.mark.slow
def test_inverse_of_forward_is_identity(cluster_r):
    cluster, r = cluster_r
    np.testing.assert_allclose(robot_diff(cluster.inverse(cluster.forward(r)), r), 0, atol=1e-9)


@PROPERTY
@given(cluster_vectors())
def test_forward_of_inverse_is_identity(cluster_c):
    cluster, c = cluster_c
    np.testing.assert_allclose(
        cluster.difference(cluster.forward(cluster.inverse(c)), c), 0, atol=1e-9
    )


@PROPERTY
@given(robot_vectors(), st.data())
@pytest.mark.slow
def test_jacobian_dot_matches_finite_differences(cluster_r, data):
    cluster, r = cluster_r
    r_dot = data.draw(vectors(cluster.size))
    h = 1e-6
    numeric = (cluster.jacobian(r + h * r_dot) - cluster.jacobian(r - h * r_dot)) / (2 * h)
    np.testing.assert_allclose(cluster.jacobian_dot(r, r_dot), numeric, rtol=1e-5, atol=1e-5)


@PROPERTY
@given(robot_vectors(), st.data())
@pytest.mark.slow
def test_jacobian_maps_robot_velocity_to_cluster_velocity(cluster_r, data):
    cluster, r = cluster_r
    r_dot = data.draw(vectors(cluster.size))
    h = 1e-6
    step = cluster.difference(cluster.forward(r + h * r_dot), cluster.forward(r - h * r_dot))
    np.testing.assert_allclose(
        step / (2 * h), cluster.jacobian_apply(r, r_dot), rtol=1e-5, atol=1e-5
    )


@PROPERTY
@given(robot_vectors(), st.data())
@pytest.mark.slow
def test_apply_methods_agree_with_dense_matrices(cluster_r, data):
    cluster, r = cluster_r
    x, y = data.draw(vectors(cluster.size)), data.draw(vectors(cluster.size))
    np.testing.assert_allclose(cluster.jacobian_apply(r, x), cluster.jacobian(r) @ x, atol=1e-9)
    np.testing.assert_allclose(
        cluster.jacobian_inverse_apply(r, x), cluster.jacobian_inverse(r) @ x, atol=1e-9
    )
    jdot = cluster.jacobian_dot(r, x)
    np.testing.assert_allclose(cluster.jacobian_dot_apply(r, x, y), jdot @ y, atol=1e-9)
    np.testing.assert_allclose(cluster.jacobian_dot_apply(r, x), jdot @ x, atol=1e-9)
    # the apply methods compose to the identity as well
    np.testing.assert_allclose(
        cluster.jacobian_apply(r, cluster.jacobian_inverse_apply(r, x)), x, atol=1e-9
    )


@PROPERTY
@given(cluster_vectors(), st.data())
def test_point_velocities_match_the_generic_version(cluster_c, data):
    cluster, c = cluster_c
    c_dot_pose = data.draw(vectors(cluster.n_pose))
    pv = cluster.point_velocities(c, c_dot_pose)
    assert pv.shape == (cluster.n_robots, 2)
    np.testing.assert_allclose(
        pv, ClusterDefinition.point_velocities(cluster, c, c_dot_pose), atol=1e-9
    )
    r_dot = np.zeros(cluster.size)
    r_dot[0::3], r_dot[1::3] = pv[:, 0], pv[:, 1]
    np.testing.assert_allclose(
        cluster.jacobian_apply(cluster.inverse(c), r_dot)[: cluster.n_pose], c_dot_pose, atol=1e-9
    )


# -- structure: linear cost -----------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 10, 50])
def test_inverse_jacobian_is_sparse_and_apply_is_matrix_free(n, monkeypatch):
    cluster = NRobotCluster(n)
    rng = np.random.default_rng(n)
    r = rng.normal(size=3 * n)
    r[0] += 10.0  # robot 1 well away from the centroid
    inv = cluster.jacobian_inverse(r)
    # translation (2n) + rotation (2n) + shape (<= 4 per variable) + headings (n)
    assert np.count_nonzero(inv) <= 2 * n + 2 * n + 4 * (2 * n - 3) + n
    x = rng.normal(size=3 * n)
    expected = (cluster.jacobian(r) @ x, inv @ x, cluster.jacobian_dot(r, x) @ x)

    def dense(*_args, **_kwargs):
        raise AssertionError("a dense matrix was built")

    for name in ("jacobian", "jacobian_inverse", "jacobian_dot"):
        monkeypatch.setattr(cluster, name, dense)
    np.testing.assert_allclose(cluster.jacobian_apply(r, x), expected[0], atol=1e-12)
    np.testing.assert_allclose(cluster.jacobian_inverse_apply(r, x), expected[1], atol=1e-12)
    np.testing.assert_allclose(cluster.jacobian_dot_apply(r, x), expected[2], atol=1e-12)
    c = cluster.forward(r)
    np.testing.assert_allclose(cluster.inverse(c), r, atol=1e-12)
    cluster.point_velocities(c, x[: cluster.n_pose])


# -- singularities --------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 7])
def test_robot_1_at_the_centroid_is_singular(n):
    cluster = NRobotCluster(n)
    r = np.zeros(3 * n)
    if n == 2:
        r[3] = 0.0015  # 1.5 mm apart: robot 1 0.75 mm from the midpoint
    else:
        ang = 2 * math.pi * np.arange(n - 1) / (n - 1)
        r[3::3], r[4::3] = np.cos(ang), np.sin(ang)  # robots 2..n on a circle around robot 1
    assert cluster.is_singular(r)
    for method in (cluster.forward, cluster.jacobian, cluster.jacobian_inverse):
        with pytest.raises(SingularConfigurationError, match="min_spacing_m"):
            method(r)
    for method in (cluster.jacobian_dot, cluster.jacobian_apply, cluster.jacobian_inverse_apply):
        with pytest.raises(SingularConfigurationError, match="centroid"):
            method(r, np.ones(3 * n))


def test_coincident_and_collinear_robots_are_regular_for_this_map():
    cluster = NRobotCluster(4)
    for r in (
        [2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, -1.0, -1.0, 0.0],  # robots 2, 3 coincide
        [3.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -2.0, 0.0, 0.0],  # all on a line
    ):
        assert not cluster.is_singular(r)
        np.testing.assert_allclose(cluster.inverse(cluster.forward(r)), r, atol=1e-15)
        np.testing.assert_allclose(
            cluster.jacobian(r) @ cluster.jacobian_inverse(r), np.eye(12), atol=1e-12
        )


def test_threshold_is_configurable_and_inverse_checks_u1():
    r = [0.01, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0]  # robot 1 6.7 mm from the centroid
    cluster = NRobotCluster(3)
    assert not cluster.is_singular(r)
    assert cluster.is_singular(r, min_spacing_m=0.01)
    with pytest.raises(SingularConfigurationError):
        NRobotCluster(3, min_spacing_m=0.01).forward(r)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="min_spacing_m"):
            NRobotCluster(3, min_spacing_m=bad)
    # u_1 = -(u_2 + u_3) must be >= min_spacing_m: here it is -0.5 (robot 1 behind)
    c = [0.0, 0.0, 0.0, 0.3, 1.0, 0.2, 0.0, 0.0, 0.0]
    with pytest.raises(SingularConfigurationError, match="u_1"):
        cluster.inverse(c)
    with pytest.raises(SingularConfigurationError, match="u_1"):
        cluster.point_velocities(c, np.zeros(6))


@pytest.mark.parametrize("n", [1, 0, -3, 2.5, True, "3", None])
def test_bad_n_raises_value_error_naming_it(n):
    with pytest.raises(ValueError, match="n \\(number of robots\\)"):
        NRobotCluster(n)
    with pytest.raises(ValueError, match="number of robots.*%s" % repr(n).replace(".", "\\.")):
        make_cluster(("n", n))


@pytest.mark.parametrize("bad", [[0.0] * 8, [[0.0] * 9], [0.0] * 4 + [float("inf")] + [0.0] * 4])
def test_bad_vectors_raise_value_error(bad):
    with pytest.raises(ValueError):
        NRobotCluster(3).forward(bad)


def test_make_cluster_n():
    cluster = make_cluster(("n", 5))
    assert isinstance(cluster, NRobotCluster) and cluster.n_robots == 5
    assert make_cluster(("n", np.int64(4)), min_spacing_m=0.02).min_spacing_m == 0.02
    assert "NRobotCluster(5" in repr(cluster)
    for kind in ("n", ("n",), ("n", 3, 4), ("m", 3), ["n", 3]):
        with pytest.raises(ValueError, match="unknown cluster kind"):
            make_cluster(kind)
