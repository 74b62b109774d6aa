"""Kinematic controller (thesis eq. 4.2) and its building blocks in controllers/base.py.

The expectations come from a straightforward reference implementation written here from the
thesis's definitions (dense ``J^-1`` matrices from the cluster's public interface, no fast
path): ``Delta c = W (c_d - c)``, robot displacements ``J^-1 Delta c``, robot-frame errors,
the reference points' velocities ``p_dot = J^-1(c_d) c_dot_d`` and eq. 4.2.  The circle and
constant references check the desired velocities against their closed-form values.
"""

import math

import numpy as np
import pytest

from coordinator.cluster import NRobotCluster, ThreeRobotCluster, TwoRobotCluster
from coordinator.controllers.base import (
    Measurement,
    desired_robot_velocities,
    reference_arrays,
    robot_frame_errors,
)
from coordinator.controllers.kinematic import KinematicController, KinematicGains
from coordinator.reference import make_reference
from protocol.errors import ConfigError

DT_S = 0.025
CLUSTERS = {
    "two": TwoRobotCluster(),
    "three": ThreeRobotCluster(),
    "n4": NRobotCluster(4),
}
#: central-difference step of the thesis's p_ddot (documented in base.py), s
H_S = 1e-3


def wrap(angle):
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


# -- reference implementation ------------------------------------------------------------
def ref_position_velocities(cluster, c_pose, c_dot_pose):
    """Robot point velocities ``(n, 2)``: position rows of the dense ``J^-1`` at
    ``inverse(c)`` times the pose/shape rates (headings' rates zero)."""
    n = cluster.n_robots
    c_full = np.concatenate([c_pose, np.zeros(n)])
    j_inv = cluster.jacobian_inverse(cluster.inverse(c_full))
    c_dot = np.concatenate([c_dot_pose, np.zeros(n)])
    r_dot = j_inv @ c_dot
    return np.array([[r_dot[3 * i], r_dot[3 * i + 1]] for i in range(n)])


def ref_frame_errors(cluster, r, c_d, weights):
    """``(x_e, y_e, theta_e)`` lists: thesis §4.1.1 with ``J^-1`` at the measured ``r``."""
    n = cluster.n_robots
    c = cluster.forward(r)
    error = [c_d[k] - c[k] for k in range(cluster.n_pose)]
    for k in range(cluster.n_pose):
        if cluster.angle_mask[k]:
            error[k] = wrap(error[k])
    delta = np.concatenate([np.asarray(weights) * error, np.zeros(n)])
    disp = cluster.jacobian_inverse(r) @ delta
    x_e, y_e, theta_e = [], [], []
    for i in range(n):
        dx, dy, q = disp[3 * i], disp[3 * i + 1], r[3 * i + 2]
        x_e.append(math.cos(q) * dx + math.sin(q) * dy)
        y_e.append(-math.sin(q) * dx + math.cos(q) * dy)
        theta_e.append(0.0 if dx == 0.0 and dy == 0.0 else wrap(math.atan2(dy, dx) - q))
    return x_e, y_e, theta_e


def ref_desired(cluster, c_d, c_dot, c_ddot, min_speed=1e-6):
    """``(v_d, w_d)`` lists: ``v_d = |p_dot|``, ``w_d = p_dot x p_ddot / |p_dot|^2`` with
    ``p_ddot`` the central difference along the reference's Taylor expansion."""
    h = H_S
    p_dot = ref_position_velocities(cluster, c_d, c_dot)
    ahead = ref_position_velocities(
        cluster, c_d + h * c_dot + 0.5 * h * h * c_ddot, c_dot + h * c_ddot
    )
    behind = ref_position_velocities(
        cluster, c_d - h * c_dot + 0.5 * h * h * c_ddot, c_dot - h * c_ddot
    )
    v_d, w_d = [], []
    for i in range(cluster.n_robots):
        (px, py), (ax, ay), (bx, by) = p_dot[i], ahead[i], behind[i]
        ddx, ddy = (ax - bx) / (2 * h), (ay - by) / (2 * h)
        speed = math.hypot(px, py)
        if speed < min_speed:
            v_d.append(0.0)
            w_d.append(0.0)
        else:
            v_d.append(speed)
            w_d.append((px * ddy - py * ddx) / speed**2)
    return v_d, w_d


def ref_command(cluster, r, sample, k, weights, floor):
    """Eq. 4.2 robot by robot; ``k`` ``(n, 3)``."""
    c_d, c_dot, c_ddot = (np.asarray(a, dtype=float) for a in sample)
    x_e, y_e, theta_e = ref_frame_errors(cluster, r, c_d, weights)
    v_d, w_d = ref_desired(cluster, c_d, c_dot, c_ddot)
    out = []
    for i in range(cluster.n_robots):
        k1, k2, k3 = k[i]
        v_turn = max(v_d[i], floor)
        v = v_d[i] * math.cos(theta_e[i]) + k1 * x_e[i]
        w = w_d[i] + k2 * v_turn * y_e[i] + k3 * v_turn * math.sin(theta_e[i])
        out.append([v, w])
    return np.array(out), (x_e, y_e, theta_e, v_d, w_d)


# -- random well-conditioned configurations -----------------------------------------------
def well_conditioned(cluster, r):
    n = cluster.n_robots
    pts = [np.array(r[3 * i : 3 * i + 2]) for i in range(n)]
    spacing = min(np.linalg.norm(a - b) for i, a in enumerate(pts) for b in pts[i + 1 :])
    if spacing < 0.1:
        return False
    if isinstance(cluster, ThreeRobotCluster):
        u, v = pts[1] - pts[0], pts[2] - pts[0]
        if abs(u[0] * v[1] - u[1] * v[0]) / (np.linalg.norm(u) * np.linalg.norm(v)) < 0.3:
            return False
    if isinstance(cluster, NRobotCluster):
        centroid = sum(pts) / n
        if np.linalg.norm(pts[0] - centroid) < 0.1:
            return False
    return True


def random_robots(rng, cluster, scale=1.0):
    while True:
        r = rng.normal(size=cluster.size) * scale
        r[2::3] = rng.uniform(-4.0, 4.0, size=cluster.n_robots)
        if well_conditioned(cluster, r):
            return r


def random_case(rng, cluster):
    """Measured robots, a nearby target formation and random reference rates."""
    r = random_robots(rng, cluster)
    target = r + rng.normal(size=cluster.size) * 0.2
    while not well_conditioned(cluster, target):
        target = r + rng.normal(size=cluster.size) * 0.2
    c_d = cluster.forward(target)[: cluster.n_pose]
    c_dot = rng.normal(size=cluster.n_pose) * 0.2
    c_ddot = rng.normal(size=cluster.n_pose) * 0.1
    return r, (c_d, c_dot, c_ddot)


# -- eq. 4.2 against the reference implementation ------------------------------------------
@pytest.mark.parametrize("name", ["two", "three", "n4"])
@pytest.mark.parametrize("seed", range(4))
def test_command_matches_reference_implementation(name, seed):
    cluster = CLUSTERS[name]
    rng = np.random.default_rng(100 * seed + len(name))
    n = cluster.n_robots
    per_robot = seed % 2 == 1
    k = rng.uniform(0.2, 8.0, size=3 * n if per_robot else 3)
    weights = None if seed == 0 else rng.uniform(0.3, 2.0, size=cluster.n_pose)
    floor = [0.0, 0.05, 0.2, 1.0][seed]
    controller = KinematicController(
        KinematicGains(k=k, weights=weights, min_turn_speed_mps=floor), cluster
    )
    k_rows = np.asarray(k).reshape(n, 3) if per_robot else np.tile(k, (n, 1))
    w = np.ones(cluster.n_pose) if weights is None else weights
    for _ in range(25):
        r, sample = random_case(rng, cluster)
        command, memory, info = controller.step(None, Measurement(r), sample, DT_S)
        expected, (x_e, y_e, theta_e, v_d, w_d) = ref_command(cluster, r, sample, k_rows, w, floor)
        assert memory is None
        assert command.shape == (n, 2)
        np.testing.assert_allclose(command, expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["x_e"], x_e, rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["y_e"], y_e, rtol=0, atol=1e-9)
        d_theta = [wrap(a - b) for a, b in zip(info["theta_e"], theta_e)]
        np.testing.assert_allclose(d_theta, 0.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["v_d"], v_d, rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["w_d"], w_d, rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["cluster"], cluster.forward(r), rtol=0, atol=1e-12)
        # a bare robot vector is accepted as the measurement, with the same result
        bare, _, _ = controller.step(None, r, sample, DT_S)
        np.testing.assert_array_equal(bare, command)


def ref_frame_error_arrays(cluster, r, c_d, weights):
    """Every field of RobotFrameErrors, from the dense ``J^-1`` at ``inverse(forward(r))``
    (as the interface-only computation did) and per-robot scalar math."""
    n = cluster.n_robots
    c = cluster.forward(r)
    error = np.array([c_d[k] - c[k] for k in range(cluster.n_pose)])
    for k in range(cluster.n_pose):
        if cluster.angle_mask[k]:
            error[k] = wrap(error[k])
    disp = ref_position_velocities(cluster, c[: cluster.n_pose], weights * error)
    x_e, y_e, theta_e = [], [], []
    for i in range(n):
        (dx, dy), q = disp[i], r[3 * i + 2]
        x_e.append(math.cos(q) * dx + math.sin(q) * dy)
        y_e.append(-math.sin(q) * dx + math.cos(q) * dy)
        theta_e.append(0.0 if dx == 0.0 and dy == 0.0 else wrap(math.atan2(dy, dx) - q))
    return c, error, disp, np.array(x_e), np.array(y_e), np.array(theta_e)


def ref_headings(cluster, c_d, c_dot, min_speed=1e-6):
    p_dot = ref_position_velocities(cluster, c_d, c_dot)
    return [math.atan2(py, px) if math.hypot(px, py) >= min_speed else math.nan for px, py in p_dot]


@pytest.mark.parametrize("name", ["two", "three", "n4"])
def test_building_blocks_match_the_dense_reference(name):
    """robot_frame_errors / desired_robot_velocities (float-level path on the cluster's
    closed forms) against the dense-matrix reference above, every output field, 1e-12: a
    drift of a cluster closed form from its J^-1 fails this."""
    cluster = CLUSTERS[name]
    rng = np.random.default_rng(7)
    for _ in range(200):
        r, (c_d, c_dot, c_ddot) = random_case(rng, cluster)
        weights = rng.uniform(0.3, 2.0, size=cluster.n_pose)
        got = robot_frame_errors(cluster, r, c_d, weights)
        expected = ref_frame_error_arrays(cluster, r, c_d, weights)
        for field, a, b in zip(got._fields, got, expected):
            assert a.shape == b.shape, field
            assert a.dtype == np.float64, field
            if field == "theta_e":
                a = np.array([wrap(x - y) for x, y in zip(a, b)])
                b = np.zeros_like(a)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=field)
        v_d, w_d, heading = desired_robot_velocities(cluster, c_d, c_dot, c_ddot)
        ref_v, ref_w = ref_desired(cluster, c_d, c_dot, c_ddot)
        np.testing.assert_allclose(v_d, ref_v, rtol=0, atol=1e-12)
        # w_d = p_dot x p_ddot / |p_dot|^2 with p_ddot a central difference over 2 h: a 1e-12
        # agreement of the point velocities allows (1 + 1 / (h |p_dot|)) 1e-12 / |p_dot| here
        # (the two sides' last-bit differences are amplified by the difference quotient);
        # the point velocities themselves are compared at 1e-12 just below
        speed = np.asarray(ref_v)
        w_tol = 1e-12 * (1.0 + 1.0 / (H_S * speed)) / speed
        assert (np.abs(w_d - ref_w) <= w_tol).all(), (w_d, ref_w, w_tol)
        h = H_S
        for c_k, dot_k in (
            (c_d, c_dot),
            (c_d + h * c_dot + 0.5 * h * h * c_ddot, c_dot + h * c_ddot),
            (c_d - h * c_dot + 0.5 * h * h * c_ddot, c_dot - h * c_ddot),
        ):
            np.testing.assert_allclose(
                cluster.point_velocity_values(c_k.tolist(), dot_k.tolist()),
                ref_position_velocities(cluster, c_k, dot_k).ravel(),
                rtol=0,
                atol=1e-12,
            )
        d_heading = [wrap(a - b) for a, b in zip(heading, ref_headings(cluster, c_d, c_dot))]
        np.testing.assert_allclose(d_heading, 0.0, rtol=0, atol=1e-12)
        for out in (v_d, w_d, heading):
            assert out.shape == (cluster.n_robots,)


@pytest.mark.parametrize("name", ["two", "three", "n4"])
def test_building_blocks_raise_the_clusters_errors(name):
    from coordinator.cluster import SingularConfigurationError

    cluster = CLUSTERS[name]
    rng = np.random.default_rng(12)
    r, (c_d, c_dot, c_ddot) = random_case(rng, cluster)
    w = np.ones(cluster.n_pose)
    with pytest.raises(ValueError, match=r"^r must have shape \(%d,\)" % cluster.size):
        robot_frame_errors(cluster, r[:-1], c_d, w)
    with pytest.raises(ValueError, match="^r must be finite"):
        robot_frame_errors(cluster, np.r_[r[:-1], math.nan], c_d, w)
    with pytest.raises(ValueError, match="^c_pose_desired must have shape"):
        robot_frame_errors(cluster, r, c_d[:-1], w)
    with pytest.raises(ValueError, match="^c_pose_desired must be finite"):
        robot_frame_errors(cluster, r, np.r_[c_d[:-1], math.inf], w)
    with pytest.raises(ValueError, match="^c_dot_pose must be finite"):
        robot_frame_errors(cluster, r, c_d, np.r_[w[:-1], math.nan])
    with pytest.raises(ValueError):  # does not broadcast against E_c
        robot_frame_errors(cluster, r, c_d, w[:-1])
    stacked = r.copy()
    if name == "n4":  # robot 1 at the centroid: Q_c undefined
        stacked[0:2] = (stacked[3:5] + stacked[6:8] + stacked[9:11]) / 3.0
    else:  # robots 1 and 2 on top of each other
        stacked[3:5] = stacked[0:2]
    with pytest.raises(SingularConfigurationError):
        robot_frame_errors(cluster, stacked, c_d, w)
    # weights that broadcast (a scalar, a list) are W = weights * I as before
    base_errs = robot_frame_errors(cluster, r, c_d, 2.0 * w)
    for weights in (2.0, (2.0 * w).tolist()):
        for a, b in zip(robot_frame_errors(cluster, r, c_d, weights), base_errs):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="^c_dot_pose must be finite"):
        desired_robot_velocities(cluster, c_d, np.full_like(c_dot, math.nan), c_ddot)
    with pytest.raises(ValueError, match="^c must be finite"):
        desired_robot_velocities(cluster, np.full_like(c_d, math.inf), c_dot, c_ddot)
    with pytest.raises(ValueError, match="^c must have shape"):
        desired_robot_velocities(cluster, c_d[:-1], c_dot[:-1], c_ddot[:-1])
    if name == "three":  # (the two-robot point velocities are defined for any d_c)
        bad = c_d.copy()
        bad[4] = 0.0  # q_c = 0: the reference triangle collapses
        with pytest.raises(SingularConfigurationError, match="q_c = 0 m"):
            desired_robot_velocities(cluster, bad, c_dot, c_ddot)


@pytest.mark.parametrize("name", ["two", "three"])
def test_zero_error_gives_the_feedforward(name):
    cluster = CLUSTERS[name]
    rng = np.random.default_rng(3)
    r = random_robots(rng, cluster)
    c_d = cluster.forward(r)[: cluster.n_pose]
    c_dot = rng.normal(size=cluster.n_pose) * 0.2
    sample = (c_d, c_dot, np.zeros(cluster.n_pose))
    command, info = KinematicController(cluster=cluster).velocity_command(r, sample)
    np.testing.assert_array_equal(info["x_e"], 0.0)
    np.testing.assert_array_equal(info["y_e"], 0.0)
    np.testing.assert_array_equal(info["theta_e"], 0.0)  # atan2(0, 0) is not used
    np.testing.assert_array_equal(command[:, 0], info["v_d"])
    np.testing.assert_array_equal(command[:, 1], info["w_d"])
    assert (info["v_d"] > 0.0).all()


# -- desired velocities on closed-form references ------------------------------------------
CIRCLE = {
    "kind": "circle",
    "center_m": [0, 0],
    "radius_m": 1.0,
    "angular_rate_radps": 0.1,
    "shape": [0.25],
}


@pytest.mark.parametrize("t_s", [0.0, 3.7, 25.0, 61.0])
def test_circle_reference_speeds_and_turn_rates(t_s):
    """Path heading: the robots sit on the radial line, 1 +/- 0.25 m from the centre, and
    move on concentric circles at radius x rate, turning at the circle's rate."""
    cluster = CLUSTERS["two"]
    sample = make_reference(CIRCLE, 4).evaluate(t_s)
    c_d, c_dot, c_ddot = reference_arrays(sample, 4)
    v_d, w_d, heading = desired_robot_velocities(cluster, c_d, c_dot, c_ddot)
    robots = cluster.inverse(np.concatenate([c_d, np.zeros(2)]))
    radii = [math.hypot(robots[0], robots[1]), math.hypot(robots[3], robots[4])]
    assert sorted(radii) == pytest.approx([0.75, 1.25], abs=1e-12)
    np.testing.assert_allclose(v_d, np.array(radii) * 0.1, rtol=1e-12)
    np.testing.assert_allclose(w_d, 0.1, rtol=1e-6)
    # counter-clockwise: each robot heads along the tangent, 90 deg ahead of its radius
    for i in range(2):
        radial = math.atan2(robots[3 * i + 1], robots[3 * i])
        assert wrap(heading[i] - radial - math.pi / 2) == pytest.approx(0.0, abs=1e-12)


def test_constant_reference_is_at_rest():
    for name, pose in (("two", [0.3, 0.1, 1.0, 0.25]), ("three", [0, 0, 0.5, 1.0, 0.4, 0.5])):
        cluster = CLUSTERS[name]
        sample = make_reference({"kind": "constant", "pose": pose}, cluster.n_pose).evaluate(2.0)
        v_d, w_d, heading = desired_robot_velocities(cluster, *reference_arrays(sample, len(pose)))
        np.testing.assert_array_equal(v_d, 0.0)
        np.testing.assert_array_equal(w_d, 0.0)
        assert np.isnan(heading).all()


def test_min_turn_speed_floor_turns_a_robot_at_a_fixed_pose():
    """A robot beside its (resting) target: the literal law (floor 0) does not turn it."""
    cluster = CLUSTERS["two"]
    r = np.array([0.25, 0.0, 0.0, -0.25, 0.0, 0.0])
    c_d = cluster.forward(np.array([0.25, 0.1, 0.0, -0.25, 0.1, 0.0]))[:4]
    sample = (c_d, np.zeros(4), np.zeros(4))
    literal, _ = KinematicController(KinematicGains(min_turn_speed_mps=0.0), cluster).step(
        None, r, sample, DT_S
    )[:2]
    floored = KinematicController(KinematicGains(min_turn_speed_mps=0.05), cluster).step(
        None, r, sample, DT_S
    )[0]
    np.testing.assert_allclose(literal, 0.0, atol=1e-15)
    assert (floored[:, 1] > 0.0).all()  # target to the left: turn counter-clockwise


# -- validation -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gain": 1.0}, "unknown key 'gain' in kinematic"),
        ({"k": [1.0, 2.0]}, "3 values"),
        ({"k": [1.0, 2.0, 3.0, 4.0]}, "3 values"),
        ({"k": [1.0, -2.0, 3.0]}, r"^k\[1\] must be > 0, got -2.0$"),
        ({"k": [1.0, 0.0, 3.0]}, r"^k\[1\] must be > 0"),
        ({"k": "abc"}, "k must be"),
        ({"weights": [1.0, 0.0, 1.0, 1.0]}, r"^weights\[1\] must be > 0"),
        ({"weights": []}, "^weights must have at least 1 value"),
        ({"min_turn_speed_mps": -0.01}, "min_turn_speed_mps"),
        ({"min_turn_speed_mps": math.nan}, "min_turn_speed_mps"),
        ({"min_turn_speed_mps": "fast"}, "min_turn_speed_mps"),
    ],
)
def test_gains_validation(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        KinematicGains(**kwargs)


def test_gain_lengths_must_fit_the_cluster():
    KinematicController(KinematicGains(k=[1.0] * 9), CLUSTERS["three"])
    with pytest.raises(ConfigError, match="needs 3 or 9"):
        KinematicController(KinematicGains(k=[1.0] * 6), CLUSTERS["three"])
    KinematicController(KinematicGains(weights=[1.0] * 4), CLUSTERS["two"])
    with pytest.raises(ConfigError, match="pose variables"):
        KinematicController(KinematicGains(weights=[1.0] * 5), CLUSTERS["two"])
    with pytest.raises(ConfigError, match="pose variables"):
        KinematicController(KinematicGains(weights=[1.0] * 4), CLUSTERS["three"])


@pytest.mark.parametrize("name", ["two", "three"])
def test_step_rejects_bad_dt_and_measurements(name):
    cluster = CLUSTERS[name]
    controller = KinematicController(cluster=cluster)
    rng = np.random.default_rng(11)
    r, sample = random_case(rng, cluster)
    controller.step(None, r, sample, DT_S)
    for dt in (0.0, -0.025, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt_s"):
            controller.step(None, r, sample, dt)
    for bad in (np.r_[r[:-1], math.nan], np.r_[r[:-1], math.inf], r[:-1], np.r_[r, 0.0]):
        with pytest.raises(ValueError, match="measurement r"):
            controller.step(None, bad, sample, DT_S)
        with pytest.raises(ValueError):
            controller.velocity_command(bad, sample)
    c_d, c_dot, c_ddot = sample
    with pytest.raises(ValueError, match="c_dot_d"):
        controller.step(None, r, (c_d, np.full_like(c_dot, math.nan), c_ddot), DT_S)
    with pytest.raises(ValueError, match="c_d "):
        controller.step(None, r, (c_d[:-1], c_dot, c_ddot), DT_S)


@pytest.mark.parametrize("name", ["two", "three"])
def test_singular_configurations_raise(name):
    from coordinator.cluster import SingularConfigurationError

    cluster = CLUSTERS[name]
    controller = KinematicController(cluster=cluster)
    rng = np.random.default_rng(5)
    r, sample = random_case(rng, cluster)
    stacked = r.copy()
    stacked[3:5] = stacked[0:2]  # robots 1 and 2 on top of each other
    with pytest.raises(SingularConfigurationError):
        controller.step(None, stacked, sample, DT_S)
    if name == "three":  # (the two-robot point velocities are defined for any d_c)
        c_d = sample[0].copy()
        c_d[4] = 0.0  # q_c = 0: the reference triangle collapses
        with pytest.raises(SingularConfigurationError):
            controller.step(None, r, (c_d, sample[1], sample[2]), DT_S)
