"""Robot-space and cluster-space dynamics (thesis §2.2, errata 2-4 of docs/architecture.md §16).

Every closed form in coordinator/dynamics.py is checked against an independent construction:
M against the kinetic energy of the offset centre of mass, b against the Christoffel symbols
of M (finite differences), B against the virtual power of the wheel forces in the agents'
[left, right] order, the reduced model against the full constrained Lagrangian model
(integrated with solve_ivp), and the cluster-space H, E against the per-robot model.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agents.drive import twist_to_wheels
from coordinator import dynamics as dyn
from coordinator.cluster import ClusterDefinition, TwoRobotCluster, make_cluster
from coordinator.dynamics import RobotParams
from protocol.errors import ConfigError

EV3 = RobotParams()


def random_params(rng, d_max=0.05):
    return RobotParams(
        mass_kg=rng.uniform(0.2, 2.0),
        inertia_kgm2=rng.uniform(5e-4, 2e-2),
        com_offset_m=rng.uniform(-d_max, d_max),
        wheel_radius_m=rng.uniform(0.01, 0.05),
        wheel_separation_m=rng.uniform(0.08, 0.3),
    )


def random_pose(rng):
    return np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-7, 7)])


def random_rate(rng, size):
    return rng.uniform(-2.0, 2.0, size)


# -- parameters ------------------------------------------------------------------------------
def test_defaults_are_the_ev3_numbers():
    assert EV3 == RobotParams(0.5, 0.0025, 0.0, 0.028, 0.118)
    assert EV3.yaw_inertia_axle_kgm2 == 0.0025
    p = RobotParams(com_offset_m=0.02)
    assert p.yaw_inertia_axle_kgm2 == pytest.approx(0.0025 + 0.5 * 0.02**2)
    with pytest.raises(AttributeError):
        p.mass_kg = 1.0  # frozen


@pytest.mark.parametrize(
    "field,value",
    [
        ("mass_kg", 0.0),
        ("mass_kg", -1.0),
        ("mass_kg", float("nan")),
        ("inertia_kgm2", 0.0),
        ("inertia_kgm2", float("inf")),
        ("com_offset_m", float("nan")),
        ("com_offset_m", "far"),
        ("wheel_radius_m", -0.028),
        ("wheel_separation_m", 0.0),
        ("wheel_separation_m", True),
        ("mass_kg", 10**400),  # too large for a float: was an OverflowError
    ],
)
def test_params_validation_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        RobotParams(**{field: value})
    assert issubclass(ConfigError, ValueError)


def test_params_accept_negative_com_offset_and_convert_to_float():
    p = RobotParams(mass_kg=1, com_offset_m=-0.01)
    assert p.com_offset_m == -0.01 and isinstance(p.mass_kg, float)


# -- one robot, robot space ------------------------------------------------------------------
def test_inertia_matrix_is_symmetric_positive_definite():
    rng = np.random.default_rng(1)
    for _ in range(200):
        p = random_params(rng, d_max=0.5)
        m = dyn.inertia_matrix(random_pose(rng), p)
        np.testing.assert_allclose(m, m.T, atol=0.0)
        assert np.all(np.linalg.eigvalsh(m) > 0.0)


def test_inertia_matrix_is_the_kinetic_energy_of_the_offset_com():
    """Erratum 2: T = m |v_C|^2/2 + I_C q_dot^2/2 with C = P + d (cos q, sin q) gives the
    thesis M (with d in the off-diagonals) and M33 = I + m d^2 for I about the COM."""
    rng = np.random.default_rng(2)
    for _ in range(200):
        p = random_params(rng, d_max=0.5)
        r, r_dot = random_pose(rng), random_rate(rng, 3)
        q, qd = r[2], r_dot[2]
        v_com = r_dot[:2] + p.com_offset_m * qd * np.array([-math.sin(q), math.cos(q)])
        energy = 0.5 * p.mass_kg * v_com @ v_com + 0.5 * p.inertia_kgm2 * qd * qd
        m = dyn.inertia_matrix(r, p)
        assert 0.5 * r_dot @ m @ r_dot == pytest.approx(energy, rel=1e-12, abs=1e-15)
    # the appendix paper's off-diagonals (-m sin q, m cos q) are not this energy for d != 1
    p = RobotParams(com_offset_m=0.02)
    m = dyn.inertia_matrix([0.0, 0.0, 0.3], p)
    assert m[0, 2] == pytest.approx(-p.mass_kg * 0.02 * math.sin(0.3))
    assert m[1, 2] == pytest.approx(p.mass_kg * 0.02 * math.cos(0.3))


def _christoffel_b(r, r_dot, p, h=1e-6):
    """b_k = sum_ij Gamma_kij r_dot_i r_dot_j with dM/dr by central differences."""
    dm = np.empty((3, 3, 3))  # dm[l] = dM/dr_l
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        dm[k] = (dyn.inertia_matrix(r + e, p) - dyn.inertia_matrix(r - e, p)) / (2 * h)
    out = np.zeros(3)
    for k in range(3):
        for i in range(3):
            for j in range(3):
                gamma = 0.5 * (dm[j][k, i] + dm[i][k, j] - dm[k][i, j])
                out[k] += gamma * r_dot[i] * r_dot[j]
    return out


def test_coriolis_vector_is_the_christoffel_construction_of_m():
    """Erratum 3: b is a vector, [-m d q_dot^2 cos q, -m d q_dot^2 sin q, 0] (thesis: + sign)."""
    rng = np.random.default_rng(3)
    for _ in range(100):
        p = random_params(rng, d_max=0.5)
        r, r_dot = random_pose(rng), random_rate(rng, 3)
        b = dyn.coriolis_vector(r, r_dot, p)
        assert b.shape == (3,)
        np.testing.assert_allclose(b, _christoffel_b(r, r_dot, p), atol=1e-8)
        k = p.mass_kg * p.com_offset_m * r_dot[2] ** 2
        np.testing.assert_allclose(b, [-k * math.cos(r[2]), -k * math.sin(r[2]), 0.0])


def test_input_matrix_is_the_virtual_power_of_the_wheel_forces_in_left_right_order():
    """Erratum 4: tau = [tau_left, tau_right]; (B tau) . r_dot = tau . omega for the wheel
    speeds the agents compute (right wheel at -b/2); forward force (tau_l + tau_r)/rho,
    yaw moment (b/2)(tau_r - tau_l)/rho, no 1/(2 rho)."""
    rng = np.random.default_rng(4)
    for _ in range(100):
        p = random_params(rng)
        r, V, tau = random_pose(rng), random_rate(rng, 2), random_rate(rng, 2)
        r_dot = dyn.velocity_basis(r) @ V
        omega = twist_to_wheels(V[0], V[1], p.wheel_radius_m, p.wheel_separation_m)
        bm = dyn.input_matrix(r, p)
        assert (bm @ tau) @ r_dot == pytest.approx(tau @ np.array(omega), rel=1e-12, abs=1e-14)
        force, moment = dyn.velocity_basis(r).T @ bm @ tau
        assert force == pytest.approx((tau[0] + tau[1]) / p.wheel_radius_m)
        assert moment == pytest.approx(
            0.5 * p.wheel_separation_m * (tau[1] - tau[0]) / p.wheel_radius_m
        )
        # K^T = (S^T B)^-1 and K is the agents' wheel -> twist map
        k = dyn.wheel_jacobian(p)
        np.testing.assert_allclose(k @ np.array(omega), V, atol=1e-12)
        np.testing.assert_allclose(k.T @ (dyn.velocity_basis(r).T @ bm), np.eye(2), atol=1e-12)
    # only the right wheel pushing turns the robot counter-clockwise (REP-103)
    assert dyn.input_matrix([0, 0, 0], EV3) @ [0.0, 1.0] @ [0, 0, 1] > 0


def test_constraint_basis_and_their_derivatives():
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(50):
        r, r_dot = random_pose(rng), random_rate(rng, 3)
        a, s = dyn.constraint_matrix(r), dyn.velocity_basis(r)
        assert a.shape == (1, 3) and s.shape == (3, 2)
        np.testing.assert_allclose(a @ s, 0.0, atol=1e-15)
        assert np.linalg.matrix_rank(s) == 2
        a_dot = (dyn.constraint_matrix(r + h * r_dot) - dyn.constraint_matrix(r - h * r_dot)) / (
            2 * h
        )
        s_dot = (dyn.velocity_basis(r + h * r_dot) - dyn.velocity_basis(r - h * r_dot)) / (2 * h)
        np.testing.assert_allclose(dyn.constraint_matrix_dot(r, r_dot), a_dot, atol=1e-8)
        np.testing.assert_allclose(dyn.velocity_basis_dot(r, r_dot), s_dot, atol=1e-8)
    assert dyn.M is dyn.inertia_matrix and dyn.b is dyn.coriolis_vector
    assert dyn.B is dyn.input_matrix and dyn.A is dyn.constraint_matrix
    assert dyn.S is dyn.velocity_basis


# -- reduced model ---------------------------------------------------------------------------
def test_reduced_robot_model_is_the_projection_of_the_robot_space_model():
    """H_i = (S^T B)^-1 S^T M S, E_i = (S^T B)^-1 S^T (M S_dot V + b) - and the erratum-3
    equations m v_dot - m d w^2 = F, (I + m d^2) w_dot + m d v w = T."""
    rng = np.random.default_rng(6)
    for _ in range(100):
        p = random_params(rng, d_max=0.5)
        r, V = random_pose(rng), random_rate(rng, 2)
        s = dyn.velocity_basis(r)
        r_dot = s @ V
        m = dyn.inertia_matrix(r, p)
        proj = np.linalg.inv(s.T @ dyn.input_matrix(r, p))
        h_ref = proj @ s.T @ m @ s
        e_ref = (
            proj
            @ s.T
            @ (m @ dyn.velocity_basis_dot(r, r_dot) @ V + dyn.coriolis_vector(r, r_dot, p))
        )
        h, e = dyn.reduced_robot_dynamics(V, p)
        np.testing.assert_allclose(h, h_ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(e, e_ref, rtol=1e-10, atol=1e-14)
        # in force units
        tau = random_rate(rng, 2) * 0.05
        v, w = V
        v_dot, w_dot = dyn.robot_accelerations(v, w, tau[0], tau[1], p)
        force = (tau[0] + tau[1]) / p.wheel_radius_m
        moment = 0.5 * p.wheel_separation_m * (tau[1] - tau[0]) / p.wheel_radius_m
        m_, d, i_ax = p.mass_kg, p.com_offset_m, p.yaw_inertia_axle_kgm2
        assert m_ * v_dot - m_ * d * w * w == pytest.approx(force, rel=1e-12, abs=1e-12)
        assert i_ax * w_dot + m_ * d * v * w == pytest.approx(moment, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(h @ [v_dot, w_dot] + e, tau, atol=1e-12)


def test_reduced_inertia_structure():
    """H is constant and invertible but not symmetric; S^T M S and the wheel-space inertia
    H K are symmetric positive definite."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        p = random_params(rng, d_max=0.5)
        h, _ = dyn.reduced_robot_dynamics(random_rate(rng, 2), p)
        h2, _ = dyn.reduced_robot_dynamics(random_rate(rng, 2), p)
        np.testing.assert_array_equal(h, h2)
        r = random_pose(rng)
        s = dyn.velocity_basis(r)
        reduced = s.T @ dyn.inertia_matrix(r, p) @ s
        np.testing.assert_allclose(
            reduced, np.diag([p.mass_kg, p.yaw_inertia_axle_kgm2]), rtol=1e-12, atol=1e-15
        )
        assert np.all(np.linalg.eigvalsh(reduced) > 0.0)
        wheel_space = h @ dyn.wheel_jacobian(p)
        np.testing.assert_allclose(wheel_space, wheel_space.T, rtol=1e-12, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(wheel_space) > 0.0)
        assert abs(np.linalg.det(h)) > 0.0
    h, _ = dyn.reduced_robot_dynamics([0.1, 0.2], EV3)
    assert not np.allclose(h, h.T)


def test_forward_and_inverse_dynamics_round_trip_with_disturbance():
    rng = np.random.default_rng(8)
    ps = [random_params(rng) for _ in range(4)]
    for _ in range(20):
        V, tau, tau_d = random_rate(rng, 8), 0.05 * random_rate(rng, 8), 0.01 * random_rate(rng, 8)
        V_dot = dyn.forward_dynamics(V, tau, ps, tau_d=tau_d)
        np.testing.assert_allclose(dyn.inverse_dynamics(V, V_dot, ps) + tau_d, tau, atol=1e-12)
        h, e = dyn.reduced_dynamics(V, ps)
        np.testing.assert_allclose(h @ V_dot + e + tau_d, tau, atol=1e-12)
        np.testing.assert_allclose(np.linalg.solve(h, tau - tau_d - e), V_dot, rtol=1e-9)


def test_input_validation():
    with pytest.raises(ValueError, match="V"):
        dyn.forward_dynamics([0.0, 0.0, 0.0], [0.0, 0.0], [EV3])
    with pytest.raises(ValueError, match="tau"):
        dyn.forward_dynamics([0.0, 0.0], [0.0, float("nan")], [EV3])
    with pytest.raises(ValueError, match="params_list"):
        dyn.reduced_dynamics([], [])
    with pytest.raises(TypeError):
        dyn.inertia_matrix([0, 0, 0], {"mass_kg": 1.0})
    with pytest.raises(ValueError, match="r"):
        dyn.stacked_velocity_basis([0.0, 0.0])
    with pytest.raises(ValueError, match="2 robots"):
        dyn.cluster_dynamics(TwoRobotCluster(), np.zeros(9), np.zeros(6), [EV3] * 3)


# -- cluster space ---------------------------------------------------------------------------
class PolarCluster(ClusterDefinition):
    """Test-only n-robot cluster: robot 1's position, then polar coordinates (s_k, phi_k) of
    every other robot relative to robot 1, then the headings.  Nonlinear, bijective for
    distinct robots; J_dot by central differences of the analytic J."""

    def __init__(self, n):
        self.n_robots = n
        self.n_pose = 2 * n
        self.names = tuple("c%d" % i for i in range(3 * n))
        self.angle_mask = np.zeros(3 * n, bool)
        self.min_spacing_m = 1e-3

    def forward(self, r):
        pts = np.asarray(r, float).reshape(-1, 3)
        rel = pts[1:, :2] - pts[0, :2]
        polar = np.column_stack([np.hypot(rel[:, 0], rel[:, 1]), np.arctan2(rel[:, 1], rel[:, 0])])
        return np.concatenate([pts[0, :2], polar.ravel(), pts[:, 2]])

    def inverse(self, c):
        raise NotImplementedError

    def jacobian(self, r):
        n = self.n_robots
        pts = np.asarray(r, float).reshape(-1, 3)
        j = np.zeros((3 * n, 3 * n))
        j[0, 0] = j[1, 1] = 1.0
        for k in range(1, n):
            dx, dy = pts[k, :2] - pts[0, :2]
            s2 = dx * dx + dy * dy
            s = math.sqrt(s2)
            for row, (gx, gy) in ((2 * k, (dx / s, dy / s)), (2 * k + 1, (-dy / s2, dx / s2))):
                j[row, 3 * k], j[row, 3 * k + 1] = gx, gy
                j[row, 0], j[row, 1] = -gx, -gy
        for i in range(n):
            j[2 * n + i, 3 * i + 2] = 1.0
        return j

    def jacobian_inverse(self, r):
        return np.linalg.inv(self.jacobian(r))

    def jacobian_dot(self, r, r_dot, h=1e-6):
        r, r_dot = np.asarray(r, float), np.asarray(r_dot, float)
        return (self.jacobian(r + h * r_dot) - self.jacobian(r - h * r_dot)) / (2 * h)

    def is_singular(self, r, min_spacing_m=None):
        return False


def _clusters():
    out = [pytest.param(TwoRobotCluster(), id="two"), pytest.param(PolarCluster(3), id="polar3")]
    for kind, label in (("three", "three"), (("n", 4), "n4")):
        out.append(pytest.param(make_cluster(kind), id=label))
    return out


def _random_cluster_state(rng, cluster):
    n = cluster.n_robots
    for _ in range(1000):
        r = rng.uniform(-2.0, 2.0, 3 * n)
        r[2::3] = rng.uniform(-7.0, 7.0, n)
        pts = r.reshape(-1, 3)[:, :2]
        gaps = [np.linalg.norm(pts[i] - pts[j]) for i in range(n) for j in range(i)]
        if min(gaps) > 0.2 and not cluster.is_singular(r):
            return r
    raise AssertionError("no non-singular configuration found")


@pytest.mark.parametrize("cluster", _clusters())
def test_cluster_space_h_e_equal_the_block_diagonal_per_robot_model(cluster):
    """The cluster transform drops out of the reduced model (also validates J, J^-1, J_dot)."""
    rng = np.random.default_rng(9)
    n = cluster.n_robots
    for _ in range(30):
        ps = [random_params(rng) for _ in range(n)]
        r = _random_cluster_state(rng, cluster)
        V = random_rate(rng, 2 * n)
        cd = dyn.cluster_dynamics(cluster, r, V, ps)
        h, e = dyn.reduced_dynamics(V, ps)
        scale_h = np.abs(h).max()
        np.testing.assert_allclose(cd.H, h, atol=1e-9 * scale_h)
        np.testing.assert_allclose(cd.E, e, atol=1e-7 * max(np.abs(e).max(), scale_h))
        # Lambda symmetric positive definite; S_c^T alpha^T = 0; c_dot = S_c V = J r_dot
        np.testing.assert_allclose(cd.Lambda, cd.Lambda.T, atol=1e-9 * np.abs(cd.Lambda).max())
        assert np.all(np.linalg.eigvalsh(0.5 * (cd.Lambda + cd.Lambda.T)) > 0.0)
        np.testing.assert_allclose(cd.S_c.T @ cd.alpha_T, 0.0, atol=1e-9)
        np.testing.assert_allclose(cd.S_c @ V, cd.J @ cd.r_dot, atol=1e-12)


@pytest.mark.parametrize("cluster", _clusters())
def test_cluster_space_equation_holds_along_the_constrained_model(cluster):
    """Lambda c_ddot + mu = beta tau - alpha^T lambda (eq. 2.6), with r_ddot, lambda from the
    full robot-space model and c_ddot = J r_ddot + J_dot r_dot; and c_ddot = S_c V_dot +
    S_c_dot V (eq. 2.7)."""
    rng = np.random.default_rng(10)
    n = cluster.n_robots
    for _ in range(20):
        ps = [random_params(rng) for _ in range(n)]
        r = _random_cluster_state(rng, cluster)
        V, tau = random_rate(rng, 2 * n), 0.05 * random_rate(rng, 2 * n)
        cd = dyn.cluster_dynamics(cluster, r, V, ps)
        r_ddot, lam = dyn.constrained_forward_dynamics(r, cd.r_dot, tau, ps)
        c_ddot = cd.J @ r_ddot + cd.J_dot @ cd.r_dot
        lhs = cd.Lambda @ c_ddot + cd.mu
        rhs = cd.beta @ tau - cd.alpha_T @ lam
        np.testing.assert_allclose(lhs, rhs, atol=1e-7 * max(1.0, np.abs(rhs).max()))
        V_dot = dyn.forward_dynamics(V, tau, ps)
        np.testing.assert_allclose(cd.S_c @ V_dot + cd.S_c_dot @ V, c_ddot, atol=1e-7)


# -- simulation: reduced model vs full constrained Lagrangian model ----------------------------
HETERO = [
    RobotParams(com_offset_m=0.02),
    RobotParams(
        mass_kg=0.7,
        inertia_kgm2=0.004,
        com_offset_m=-0.015,
        wheel_radius_m=0.03,
        wheel_separation_m=0.13,
    ),
]
R0 = np.array([1.0, 0.0, 0.3, 0.0, 0.0, -0.4])
V0 = np.array([0.1, 0.5, -0.05, -0.8])
TOL = {"method": "DOP853", "rtol": 1e-11, "atol": 1e-13}


def sinusoidal_torques(t):
    return np.array(
        [
            0.010 * math.sin(2.0 * t),
            0.012 * math.cos(1.3 * t),
            -0.008 * math.sin(0.7 * t + 0.5),
            0.015 * math.sin(1.9 * t),
        ]
    )


def simulate_reduced(params, r0, V0, torques, t_end, t_eval):
    n = len(params)

    def rhs(t, y):
        r, V = y[: 3 * n], y[3 * n :]
        return np.concatenate(
            [dyn.stacked_velocity_basis(r) @ V, dyn.forward_dynamics(V, torques(t), params)]
        )

    return solve_ivp(rhs, (0.0, t_end), np.concatenate([r0, V0]), t_eval=t_eval, **TOL)


def simulate_full(params, r0, V0, torques, t_end, t_eval):
    n = len(params)

    def rhs(t, y):
        r, r_dot = y[: 3 * n], y[3 * n :]
        r_ddot, _ = dyn.constrained_forward_dynamics(r, r_dot, torques(t), params)
        return np.concatenate([r_dot, r_ddot])

    r_dot0 = dyn.stacked_velocity_basis(r0) @ V0
    return solve_ivp(rhs, (0.0, t_end), np.concatenate([r0, r_dot0]), t_eval=t_eval, **TOL)


def full_to_V(y, n):
    """[v_i, w_i] from the full model's r_dot (forward speed of the axle midpoint, yaw rate)."""
    out = np.empty((2 * n, y.shape[1]))
    for i in range(n):
        q, xd, yd, qd = y[3 * i + 2], y[3 * n + 3 * i], y[3 * n + 3 * i + 1], y[3 * n + 3 * i + 2]
        out[2 * i] = np.cos(q) * xd + np.sin(q) * yd
        out[2 * i + 1] = qd
    return out


def lateral_velocity(y, n):
    return np.array(
        [dyn.stacked_constraint_matrix(y[: 3 * n, k]) @ y[3 * n :, k] for k in range(y.shape[1])]
    )


def test_reduced_model_matches_the_full_constrained_model():
    t_eval = np.linspace(0.0, 4.0, 41)
    red = simulate_reduced(HETERO, R0, V0, sinusoidal_torques, 4.0, t_eval)
    full = simulate_full(HETERO, R0, V0, sinusoidal_torques, 4.0, t_eval)
    assert red.success and full.success
    n = len(HETERO)
    np.testing.assert_allclose(full.y[: 3 * n], red.y[: 3 * n], atol=1e-8)
    np.testing.assert_allclose(full_to_V(full.y, n), red.y[3 * n :], atol=1e-8)
    assert np.abs(lateral_velocity(full.y, n)).max() < 1e-9
    # the torques did something: the velocities changed by far more than the tolerance
    assert np.abs(red.y[3 * n :, -1] - V0).max() > 0.05


def test_zero_torque_without_com_offset_keeps_v_and_w_constant():
    params = [RobotParams(), RobotParams(mass_kg=0.9, inertia_kgm2=0.006)]
    np.testing.assert_array_equal(dyn.forward_dynamics(V0, np.zeros(4), params), 0.0)
    t_eval = np.linspace(0.0, 3.0, 7)
    full = simulate_full(params, R0, V0, lambda t: np.zeros(4), 3.0, t_eval)
    np.testing.assert_allclose(full_to_V(full.y, 2), np.tile(V0[:, None], (1, 7)), atol=1e-9)
    red = simulate_reduced(params, R0, V0, lambda t: np.zeros(4), 3.0, t_eval)
    np.testing.assert_allclose(red.y[:6], full.y[:6], atol=1e-9)


def test_zero_torque_with_com_offset_conserves_kinetic_energy():
    t_eval = np.linspace(0.0, 5.0, 26)
    zero = lambda t: np.zeros(4)  # noqa: E731
    red = simulate_reduced(HETERO, R0, V0, zero, 5.0, t_eval)
    full = simulate_full(HETERO, R0, V0, zero, 5.0, t_eval)
    e0 = dyn.kinetic_energy(V0, HETERO)
    e_red = np.array([dyn.kinetic_energy(red.y[6:, k], HETERO) for k in range(26)])
    e_full = np.array(
        [
            0.5 * full.y[6:, k] @ dyn.stacked_inertia_matrix(full.y[:6, k], HETERO) @ full.y[6:, k]
            for k in range(26)
        ]
    )
    np.testing.assert_allclose(e_red, e0, rtol=1e-9)
    np.testing.assert_allclose(e_full, e0, rtol=1e-9)
    # ... while energy moves between translation and rotation (d != 0 couples v and w)
    assert np.abs(red.y[6:, -1] - V0).max() > 1e-3
