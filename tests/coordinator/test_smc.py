"""Sliding-mode controllers (thesis ch. 4-5: smc, asmc, fasmc) and the integrator filter.

The plant of the closed-loop tests is the nominal reduced dynamics of coordinator/dynamics.py
(``robot_accelerations``, the scalar form of ``forward_dynamics``, checked against it below)
integrated with RK4 at 1 ms, wheel torques held over each 25 ms control period, plus the
kinematics ``x' = v cos q, y' = v sin q, q' = w``.  Expectations come from the control law:
with an exact model the equivalent control gives ``s' = 0``; the reaching law
``s' = -K erf(s / w) + delta`` settles at ``s* = w erfinv(delta / K)`` under a constant
disturbance ``delta = H^-1 tau_d``; the adaptive law only grows and is clipped.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.special import erf, erfinv

from coordinator.cluster import make_cluster_for
from coordinator.controllers.base import Measurement
from coordinator.controllers.fuzzy import fasmc_gain
from coordinator.controllers.kinematic import KinematicController, KinematicGains
from coordinator.controllers.smc import (
    AdaptiveSlidingModeController,
    FuzzyAdaptiveSlidingModeController,
    IntegratorFilter,
    IntegratorMemory,
    SlidingModeController,
    SMCGains,
    SMCMemory,
    build_asmc,
    build_fasmc,
    build_smc,
)
from coordinator.dynamics import (
    RobotParams,
    forward_dynamics,
    inverse_dynamics,
    reduced_robot_dynamics,
    robot_accelerations,
)
from coordinator.reference import LineReference, make_reference
from protocol.errors import ConfigError
from protocol.mathutil import integrate_arc

DT_S = 0.025
PLANT_STEP_S = 0.001
EV3 = RobotParams()
STALL_TORQUE_NM = 0.4
H = math.pi / 2
TWO = make_cluster_for("two", 2)
THREE = make_cluster_for("three", 3)
KINDS = {
    "smc": SlidingModeController,
    "asmc": AdaptiveSlidingModeController,
    "fasmc": FuzzyAdaptiveSlidingModeController,
}
#: eq. 4.2's turn terms scale with v_d (``k2 v_d y_e``): the thesis sinusoid runs at ~1.5 m/s,
#: 15x the line's 0.1 m/s, so it gets softer turn gains than the line's defaults (1, 20, 4).
SINUSOID_K = (2.0, 5.0, 2.0)


# -- references and starts ---------------------------------------------------------------------
def thesis_line():
    """x_c = 0.3, y_c = 0.1 t, Q_c = pi/2, d_c = 0.25 (thesis §4.3.1 / §5.4.1)."""
    return LineReference(origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=H, shape=(0.25,))


def three_robot_line():
    """The same centre motion for a triangle (beta_c = 60 deg, sides 0.3 m)."""
    return LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=H, shape=(math.pi / 3, 0.3, 0.3)
    )


def thesis_sinusoid(shape):
    """x_cd = 5 cos(0.3 t), y_cd = 15 sin(0.1 t), path heading (thesis §4.2 / §5.3)."""
    return make_reference(
        {"kind": "sinusoid", "preset": "thesis_smc", "shape": list(shape)}, 3 + len(shape)
    )


LINE_START_TWO = [0.2, 0.0, H, 0.0, 0.0, H]  # the thesis's experiment start
LINE_START_THREE = [0.2, 0.1, H, 0.0, -0.1, H, 0.4, -0.1, H]
SINUSOID_START_TWO = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # thesis: 4.5 m behind, facing +x
SINUSOID_SHAPE_TWO = (0.5,)
#: the reference triangle at t = 0 shifted 4 m back along x, robots facing +x (path: +y)
SINUSOID_START_THREE = [1.0, 0.577, 0.0, 0.5, -0.289, 0.0, 1.5, -0.289, 0.0]
SINUSOID_SHAPE_THREE = (math.pi / 3, 1.0, 1.0)

SCENARIOS = {
    "line-two": (TWO, thesis_line, LINE_START_TWO, None),
    "line-three": (THREE, three_robot_line, LINE_START_THREE, None),
    "sinusoid-two": (
        TWO,
        lambda: thesis_sinusoid(SINUSOID_SHAPE_TWO),
        SINUSOID_START_TWO,
        SINUSOID_K,
    ),
    "sinusoid-three": (
        THREE,
        lambda: thesis_sinusoid(SINUSOID_SHAPE_THREE),
        SINUSOID_START_THREE,
        SINUSOID_K,
    ),
}


# -- plant ---------------------------------------------------------------------------------------
def advance_robot(state, tau_left, tau_right, p, duration_s, step_s=PLANT_STEP_S):
    """RK4 of one robot ``[x, y, q, v, w]`` under constant wheel torques for ``duration_s``."""

    def f(s):
        _, _, q, v, w = s
        v_dot, w_dot = robot_accelerations(v, w, tau_left, tau_right, p)
        return (v * math.cos(q), v * math.sin(q), w, v_dot, w_dot)

    s = tuple(state)
    for _ in range(int(round(duration_s / step_s))):
        k1 = f(s)
        k2 = f(tuple(a + 0.5 * step_s * b for a, b in zip(s, k1)))
        k3 = f(tuple(a + 0.5 * step_s * b for a, b in zip(s, k2)))
        k4 = f(tuple(a + step_s * b for a, b in zip(s, k3)))
        s = tuple(
            a + step_s / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)
        )
    return s


@dataclasses.dataclass
class Run:
    times: np.ndarray  # (steps,) s
    errors: np.ndarray  # (steps, n_pose) E_c at each control step
    s: np.ndarray  # (steps, 2n)
    gamma: np.ndarray  # (steps, 2n) reaching gain used
    tau: np.ndarray  # (steps, 2n) commanded wheel torques
    v_c_dot: np.ndarray  # (steps, 2n) the controller's v_c_dot estimate
    final_error: np.ndarray  # E_c after the last period

    @property
    def error_norm(self):
        return np.abs(self.errors).max(axis=1)


def simulate(
    controller,
    r0,
    reference,
    duration_s,
    plant_params=None,
    disturbance=None,
    twist0=None,
    dt_s=DT_S,
    plant_step_s=PLANT_STEP_S,
):
    """Closed loop on the reduced dynamics; ``disturbance(t) -> tau_d (2n,)`` or None."""
    substeps = dt_s / plant_step_s
    assert abs(substeps - round(substeps)) < 1e-9, "the period must be a whole number of steps"
    cluster = controller.cluster
    n = cluster.n_robots
    params = plant_params if plant_params is not None else [EV3] * n
    twist = np.zeros(2 * n) if twist0 is None else np.asarray(twist0, dtype=float)
    states = [
        (*np.asarray(r0, dtype=float)[3 * i : 3 * i + 3], twist[2 * i], twist[2 * i + 1])
        for i in range(n)
    ]
    memory = controller.initial_memory()
    steps = int(round(duration_s / dt_s))
    times, errors, ss, gammas, taus, v_c_dots = [], [], [], [], [], []
    for k in range(steps):
        t = k * dt_s
        r = np.array([c for st in states for c in st[:3]])
        V = np.array([c for st in states for c in st[3:]])
        tau, memory, info = controller.step(memory, Measurement(r, V), reference.evaluate(t), dt_s)
        tau = np.asarray(tau).reshape(2 * n)
        applied = tau if disturbance is None else tau - disturbance(t)
        states = [
            advance_robot(
                states[i], applied[2 * i], applied[2 * i + 1], params[i], dt_s, plant_step_s
            )
            for i in range(n)
        ]
        times.append(t)
        errors.append(info["error"])
        ss.append(info["s"])
        gammas.append(info["gamma"])
        taus.append(tau)
        v_c_dots.append(info["v_c_dot"])
    r = np.array([c for st in states for c in st[:3]])
    final = cluster.pose_error(reference.evaluate(steps * dt_s)[0], cluster.forward(r))
    return Run(
        np.array(times),
        np.array(errors),
        np.array(ss),
        np.array(gammas),
        np.array(taus),
        np.array(v_c_dots),
        final,
    )


def h_inverse_disturbance(delta_v, delta_w, p=EV3):
    """Wheel torques ``tau_d`` whose nominal acceleration ``H^-1 tau_d`` is (delta_v, delta_w)."""
    H_i, _ = reduced_robot_dynamics([0.0, 0.0], p)
    return H_i @ np.array([delta_v, delta_w])


def settling_time(run, tolerance, after_s=0.0):
    """Time from ``after_s`` until the error norm stays below ``tolerance`` for good (s)."""
    late = run.times >= after_s
    bad = np.nonzero(late & (run.error_norm > tolerance))[0]
    return 0.0 if bad.size == 0 else float(run.times[bad[-1]] + DT_S - after_s)


def test_plant_matches_forward_dynamics():
    """The plant's scalar model is forward_dynamics (with the disturbance's sign)."""
    p = RobotParams(com_offset_m=0.02)
    V = np.array([0.3, -1.2])
    tau = np.array([0.05, -0.02])
    tau_d = np.array([0.01, 0.03])
    expected = forward_dynamics(V, tau, [p], tau_d)
    got = robot_accelerations(V[0], V[1], *(tau - tau_d), p)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # one short RK4 step against a hand Euler step (tiny interval: first order agrees)
    state = advance_robot((0.0, 0.0, 0.3, V[0], V[1]), *(tau - tau_d), p, 1e-4, 1e-4)
    np.testing.assert_allclose(state[3:], V + 1e-4 * expected, rtol=1e-6)


# -- gains -----------------------------------------------------------------------------------------
def test_gain_defaults():
    g = SMCGains()
    assert g.kinematic_gains == KinematicGains()
    assert g.robot_params == RobotParams()
    assert g.beta > 0
    assert g.k_reach == (10.0, 2.0)  # the thesis's K = [10, 2, 10, 2]
    assert g.erf_width == (1.0,)  # the thesis's erf(s)
    assert g.gamma_initial is None  # asmc starts at K
    assert g.torque_limit_nm is None
    small, medium, big = g.gamma_small, g.gamma_medium, g.gamma_big
    assert all(a <= b <= c for a, b, c in zip(small, medium, big))
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.beta = 1.0


def test_gains_reject_unknown_keywords():
    with pytest.raises(ConfigError, match="phi"):
        SMCGains(phi=3.0)
    with pytest.raises(ConfigError, match="unknown"):
        build_smc({"beta": 2.0, "K": [1, 2]}, TWO)


@pytest.mark.parametrize(
    "name,value",
    [
        ("beta", 0.0),
        ("beta", -1.0),
        ("beta", float("nan")),
        ("beta", True),
        ("beta", "four"),
        ("k_reach", (-1.0, 2.0)),
        ("k_reach", ()),
        ("k_reach", (float("inf"), 1.0)),
        ("erf_width", 0.0),
        ("erf_width", (1.0, -1.0)),
        ("vc_dot_filter_s", -0.01),
        ("torque_limit_nm", 0.0),
        ("torque_limit_nm", -0.4),
        ("adapt_rate", 0.0),
        ("gamma_initial", -1.0),
        ("gamma_max", 0.0),
        ("gamma_small", 0.0),
        ("gamma_medium", -2.0),
        ("gamma_big", float("nan")),
        ("s_scale", 0.0),
        ("s_dot_scale", -1.0),
        ("s_dot_filter_s", -1.0),
        ("mass_kg", 0.0),
        ("inertia_kgm2", -1.0),
        ("wheel_radius_m", 0.0),
        ("wheel_separation_m", float("inf")),
        ("k", (1.0, 0.0, 4.0)),
        ("min_turn_speed_mps", -0.1),
    ],
)
def test_gains_reject_bad_values(name, value):
    with pytest.raises(ConfigError, match=name):
        SMCGains(**{name: value})


def test_zero_reaching_gain_and_scalar_gains_are_allowed():
    g = SMCGains(k_reach=0.0, erf_width=0.5, gamma_initial=0.0)
    assert g.k_reach == (0.0,) and g.erf_width == (0.5,) and g.gamma_initial == (0.0,)


@pytest.mark.parametrize(
    "gains,match",
    [
        ({"k_reach": (1.0, 2.0, 3.0)}, "k_reach"),
        ({"erf_width": (1.0,) * 6}, "erf_width"),
        ({"weights": (1.0, 1.0, 1.0)}, "weights"),
        ({"k": (1.0, 2.0, 3.0) * 3}, "k has"),
    ],
)
def test_per_variable_sizes_are_checked_against_the_cluster(gains, match):
    with pytest.raises(ConfigError, match=match):
        SlidingModeController(SMCGains(**gains), TWO)


def test_per_variable_values_may_be_given_robot_by_robot():
    c = SlidingModeController(SMCGains(k_reach=(10.0, 2.0, 5.0, 1.0)), TWO)
    m = Measurement(np.array(LINE_START_TWO), np.zeros(4))
    _, _, info = c.step(c.initial_memory(), m, thesis_line().evaluate(0.0), DT_S)
    np.testing.assert_array_equal(info["gamma"], [10.0, 2.0, 5.0, 1.0])


def test_adaptive_and_fuzzy_bounds_are_checked():
    with pytest.raises(ConfigError, match="gamma_max"):
        AdaptiveSlidingModeController(SMCGains(gamma_initial=(5.0, 5.0), gamma_max=(4.0, 10.0)))
    with pytest.raises(ConfigError, match="gamma_max"):  # default gamma_initial = K = (10, 2)
        AdaptiveSlidingModeController(SMCGains(gamma_max=(8.0, 10.0)))
    with pytest.raises(ConfigError, match="gamma_small <= gamma_medium <= gamma_big"):
        FuzzyAdaptiveSlidingModeController(SMCGains(gamma_medium=(60.0, 2.0)))


def _spread(n):
    """``n`` robots on a 0.3 m circle, all facing +y (a non-singular formation for any n)."""
    angles = 2.0 * np.pi * np.arange(n) / n + 0.3
    return np.column_stack((0.3 * np.cos(angles), 0.3 * np.sin(angles), np.full(n, H))).reshape(-1)


def test_builders_make_the_three_kinds_sized_to_the_cluster():
    spec = {"beta": 3.0, "k_reach": [8, 1]}
    builders = (
        (build_smc, SlidingModeController),
        (build_asmc, AdaptiveSlidingModeController),
        (build_fasmc, FuzzyAdaptiveSlidingModeController),
    )
    for build, cls in builders:
        for cluster in (TWO, THREE, make_cluster_for("n", 4)):
            c = build(dict(spec), cluster)
            assert type(c) is cls and c.output == "torque"
            assert c.gains.beta == 3.0 and c.cluster is cluster
            n = cluster.n_robots
            r = _spread(n)
            c_d = cluster.forward(r)[: cluster.n_pose]
            c_d[1] += 0.05
            reference = (c_d, np.zeros(cluster.n_pose), np.zeros(cluster.n_pose))
            tau, _, info = c.step(
                c.initial_memory(), Measurement(r, np.zeros(2 * n)), reference, DT_S
            )
            assert tau.shape == (n, 2) and info["gamma"].shape == (2 * n,)
            if cls is not FuzzyAdaptiveSlidingModeController:  # asmc: gamma_initial = K
                np.testing.assert_array_equal(info["gamma"][:2], [8.0, 1.0])
            assert np.isfinite(tau).all() and np.abs(tau).max() > 0.0
    assert spec == {"beta": 3.0, "k_reach": [8, 1]}  # not mutated


# -- one step: the equations ---------------------------------------------------------------------
R_TWO = np.array([0.25, 0.05, 1.4, -0.02, -0.03, 1.7])
V_TWO = np.array([0.05, 0.3, 0.08, -0.2])


def test_first_step_is_eq_4_8_with_the_nominal_model():
    """tau = H [v_c_dot + beta e_c + K erf(s / w)] + E(V) with s = e_c, v_c_dot = 0 at first.

    The oracle is coordinator.dynamics.inverse_dynamics (an independent H, E) with a centre
    of mass ahead of the axle so that E != 0.
    """
    p = RobotParams(mass_kg=0.7, inertia_kgm2=0.004, com_offset_m=0.015)
    g = SMCGains(
        beta=3.0,
        k_reach=(6.0, 1.5),
        erf_width=(0.4, 0.8),
        mass_kg=p.mass_kg,
        inertia_kgm2=p.inertia_kgm2,
        com_offset_m=p.com_offset_m,
    )
    c = SlidingModeController(g, TWO)
    ref = thesis_line().evaluate(2.0)
    tau, memory, info = c.step(c.initial_memory(), Measurement(R_TWO, V_TWO), ref, DT_S)

    v_c, _ = KinematicController(g.kinematic_gains, TWO).velocity_command(R_TWO, ref)
    e_c = v_c.reshape(4) - V_TWO
    width = np.array([0.4, 0.8, 0.4, 0.8])
    K = np.array([6.0, 1.5, 6.0, 1.5])
    accel = 3.0 * e_c + K * erf(e_c / width)
    expected = inverse_dynamics(V_TWO, accel, [p, p])
    np.testing.assert_allclose(tau.reshape(4), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(info["tau"], tau)
    np.testing.assert_allclose(
        info["tau_eq"].reshape(4), inverse_dynamics(V_TWO, 3.0 * e_c, [p, p])
    )
    np.testing.assert_allclose(info["e_c"], e_c)
    np.testing.assert_allclose(info["s"], e_c)
    np.testing.assert_allclose(info["v_c"], v_c)
    np.testing.assert_array_equal(info["v_c_dot"], np.zeros(4))
    np.testing.assert_allclose(memory.integral, e_c * DT_S)
    assert not info["saturated"].any()
    for key in ("cluster", "error", "x_e", "y_e", "theta_e", "v_d", "w_d", "integral"):
        assert key in info


def test_second_step_uses_the_integral_and_the_filtered_v_c_derivative():
    tau_f = 0.1
    g = SMCGains(beta=2.0, k_reach=0.0, vc_dot_filter_s=tau_f)
    c = SlidingModeController(g, TWO)
    kin = KinematicController(g.kinematic_gains, TWO)
    line = thesis_line()
    _, m1, i1 = c.step(c.initial_memory(), Measurement(R_TWO, V_TWO), line.evaluate(0.0), DT_S)
    r2 = R_TWO + np.array([0.002, 0.003, 0.01, 0.001, 0.002, -0.02])
    V2 = V_TWO + 0.01
    dt2 = 0.02  # a different period on purpose
    tau, m2, i2 = c.step(m1, Measurement(r2, V2), line.evaluate(DT_S), dt2)

    v_c1 = kin.velocity_command(R_TWO, line.evaluate(0.0))[0].reshape(4)
    v_c2 = kin.velocity_command(r2, line.evaluate(DT_S))[0].reshape(4)
    e1, e2 = v_c1 - V_TWO, v_c2 - V2
    integral = e1 * DT_S  # left Riemann sum: the integral up to t_1
    np.testing.assert_allclose(i2["integral"], integral)
    np.testing.assert_allclose(i2["s"], e2 + 2.0 * integral)
    raw = (v_c2 - v_c1) / dt2
    v_c_dot = 0.0 + dt2 / (tau_f + dt2) * (raw - 0.0)  # the filter state starts at zero
    np.testing.assert_allclose(i2["v_c_dot"], v_c_dot)
    expected = inverse_dynamics(V2, v_c_dot + 2.0 * e2, [EV3, EV3])  # K = 0: tau = tau_eq
    np.testing.assert_allclose(tau.reshape(4), expected, rtol=1e-12)
    np.testing.assert_allclose(m2.integral, integral + e2 * dt2)


def test_asmc_adaptive_law_grows_by_rho_s_erf_s_and_is_clipped():
    g = SMCGains(adapt_rate=(3.0, 7.0), gamma_initial=(1.0, 0.5), gamma_max=(1.05, 50.0))
    c = AdaptiveSlidingModeController(g, TWO)
    assert c.initial_memory().gamma == (1.0, 0.5, 1.0, 0.5)
    m = Measurement(R_TWO, V_TWO)
    _, m1, i1 = c.step(c.initial_memory(), m, thesis_line().evaluate(0.0), DT_S)
    s = i1["s"]
    np.testing.assert_array_equal(i1["gamma"], [1.0, 0.5, 1.0, 0.5])  # used: gamma_hat(t_0)
    grown = np.array([1.0, 0.5, 1.0, 0.5]) + DT_S * np.array([3.0, 7.0, 3.0, 7.0]) * s * erf(s)
    expected = np.minimum(grown, [1.05, 50.0, 1.05, 50.0])
    np.testing.assert_allclose(m1.gamma, expected)
    np.testing.assert_allclose(i1["gamma_next"], expected)
    assert (np.asarray(m1.gamma) >= i1["gamma"]).all()  # only grows
    _, _, i2 = c.step(m1, m, thesis_line().evaluate(DT_S), DT_S)
    np.testing.assert_allclose(i2["gamma"], expected)  # the next step uses the grown gains


def test_fasmc_gain_is_the_table_5_1_inference_of_s_and_its_rate():
    g = SMCGains(s_dot_filter_s=0.0)
    c = FuzzyAdaptiveSlidingModeController(g, TWO)
    line = thesis_line()
    _, m1, i1 = c.step(c.initial_memory(), Measurement(R_TWO, V_TWO), line.evaluate(0.0), DT_S)
    tile = lambda v: np.tile(v, 2)  # noqa: E731
    args = [
        tile(getattr(g, name))
        for name in ("s_scale", "s_dot_scale", "gamma_small", "gamma_medium", "gamma_big")
    ]
    np.testing.assert_allclose(i1["gamma"], fasmc_gain(i1["s"], np.zeros(4), *args))
    np.testing.assert_array_equal(i1["s_dot"], np.zeros(4))
    V2 = V_TWO - np.array([0.05, 0.4, 0.02, 0.1])
    _, _, i2 = c.step(m1, Measurement(R_TWO, V2), line.evaluate(DT_S), DT_S)
    s_dot = (i2["s"] - i1["s"]) / DT_S
    np.testing.assert_allclose(i2["s_dot"], s_dot)
    np.testing.assert_allclose(i2["gamma"], fasmc_gain(i2["s"], s_dot, *args))
    assert (i2["gamma"] > 0).all()


def test_torque_limit_clips_each_wheel():
    g = SMCGains(k_reach=(1000.0, 1000.0), torque_limit_nm=0.05)
    c = SlidingModeController(g, TWO)
    tau, _, info = c.step(
        c.initial_memory(), Measurement(R_TWO, V_TWO), thesis_line().evaluate(0.0), DT_S
    )
    assert np.abs(tau).max() == pytest.approx(0.05)
    assert info["saturated"].any()
    np.testing.assert_array_equal(info["saturated"], np.abs(tau) >= 0.05)


# -- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", list(KINDS.values()), ids=list(KINDS))
def test_step_validates_its_arguments(cls):
    c = cls(SMCGains(), TWO)
    mem = c.initial_memory()
    ref = thesis_line().evaluate(0.0)
    good = Measurement(R_TWO, V_TWO)
    with pytest.raises(ValueError, match="twist"):
        c.step(mem, R_TWO, ref, DT_S)  # a bare r has no twist
    with pytest.raises(ValueError, match="twist"):
        c.step(mem, Measurement(R_TWO, None), ref, DT_S)
    bad_r = R_TWO.copy()
    bad_r[1] = math.nan
    with pytest.raises(ValueError, match="finite"):
        c.step(mem, Measurement(bad_r, V_TWO), ref, DT_S)
    with pytest.raises(ValueError, match="finite"):
        c.step(mem, Measurement(R_TWO, np.array([0.0, math.nan, 0.0, 0.0])), ref, DT_S)
    with pytest.raises(ValueError, match="shape"):
        c.step(mem, Measurement(R_TWO, V_TWO[:3]), ref, DT_S)
    with pytest.raises(ValueError, match="shape"):
        c.step(mem, Measurement(R_TWO[:5], V_TWO), ref, DT_S)
    bad_ref = (np.array([0.3, math.nan, H, 0.25]), ref[1], ref[2])
    with pytest.raises(ValueError, match="finite"):
        c.step(mem, good, bad_ref, DT_S)
    for dt in (0.0, -0.025, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt_s"):
            c.step(mem, good, ref, dt)
    with pytest.raises(TypeError, match="SMCMemory"):
        c.step(None, good, ref, DT_S)
    with pytest.raises(ValueError, match="integral"):
        c.step(SMCMemory(integral=(0.0,) * 3), good, ref, DT_S)


@pytest.mark.parametrize("cls", list(KINDS.values()), ids=list(KINDS))
def test_step_is_pure(cls):
    c = cls(SMCGains(vc_dot_filter_s=0.05), TWO)
    r, V = R_TWO.copy(), V_TWO.copy()
    ref = thesis_line().evaluate(1.0)
    mem0 = c.initial_memory()
    _, mem1, _ = c.step(mem0, Measurement(r, V), ref, DT_S)
    assert mem0 == c.initial_memory()
    a = c.step(mem1, Measurement(r, V), ref, DT_S)
    b = c.step(mem1, Measurement(r, V), ref, DT_S)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    np.testing.assert_array_equal(r, R_TWO)
    np.testing.assert_array_equal(V, V_TWO)
    with pytest.raises(dataclasses.FrozenInstanceError):
        mem1.integral = None


# -- sliding behaviour on the exact model --------------------------------------------------------
def _offset_twist_start():
    """Robots near their line points but with twists far from v_c: |s(0)| up to ~1.2."""
    return [0.54, 0.01, H, 0.06, -0.01, H], np.array([-0.2, 0.8, 0.3, -0.6])


@pytest.mark.parametrize("com_offset_m", [0.0, 0.02])
def test_equivalent_control_keeps_s_constant_on_the_exact_model(com_offset_m):
    """K = 0 and an exact model: s' = 0 (eq. 4.4), the sliding variable does not drift.

    Discretely, with torques held over a period and the left-sum integral, the exact model
    gives ``s_{k+1} - s_k = (v_c,k+1 - v_c,k) - dt v_c_dot_k``: only the one-step lag of the
    backward difference.  Summed, ``s_k - s_1 = dt (v_c_dot_k - v_c_dot_1)`` - bounded by the
    jumps of ``v_c`` per period, never accumulating.  For ``d = 0`` ``E = 0`` and this is exact;
    for ``d != 0`` ``E(V)`` changes within a period (O(dt^2)).  A plant with 30 % more mass
    and inertia breaks the identity (the negative control).
    """
    p = RobotParams(com_offset_m=com_offset_m)
    g = SMCGains(k_reach=0.0, com_offset_m=com_offset_m)
    r0, V0 = _offset_twist_start()

    def model_drift(plant):
        run = simulate(
            SlidingModeController(g, TWO), r0, thesis_line(), 3.0, [plant] * 2, twist0=V0
        )
        predicted = DT_S * (run.v_c_dot[1:] - run.v_c_dot[1])
        return run, np.abs(run.s[1:] - run.s[1] - predicted).max()

    run, drift = model_drift(p)
    s1 = np.abs(run.s[1]).max()
    assert s1 > 0.5
    assert drift < (1e-9 if com_offset_m == 0.0 else 0.02 * s1)  # measured: 3e-15, 0.0066 s1
    assert np.abs(run.s[1:] - run.s[1]).max() <= 2.0 * DT_S * np.abs(run.v_c_dot).max()
    assert np.abs(run.error_norm[-1]) < np.abs(run.error_norm[0])  # and the robots move on
    heavy = RobotParams(mass_kg=0.65, inertia_kgm2=0.00325, com_offset_m=com_offset_m)
    _, wrong = model_drift(heavy)
    assert wrong > 0.1 * s1  # measured: ~0.25 s1


def test_reaching_law_drives_s_to_zero():
    """K > 0: s' = -K erf(s / w) (+ the v_c_dot lag): |s| decays at least like the chord
    ``K erf(|s0| / w) / |s0|`` of the concave erf; with K = 0 it would stay at s0."""
    K = np.tile((10.0, 2.0), 2)
    g = SMCGains(k_reach=(10.0, 2.0))
    r0, V0 = _offset_twist_start()
    run = simulate(SlidingModeController(g, TWO), r0, thesis_line(), 4.0, twist0=V0)
    s0 = np.abs(run.s[0])
    assert s0.max() > 0.5
    rate = K * erf(s0) / s0  # erf_width = 1
    for t in (0.5, 1.0, 2.0):
        k = int(round(t / DT_S))
        assert (np.abs(run.s[k]) <= s0 * np.exp(-rate * t) + 0.01).all(), t
    assert np.abs(run.s[-1]).max() < 0.01 * s0.max()
    idle = simulate(
        SlidingModeController(SMCGains(k_reach=0.0), TWO), r0, thesis_line(), 4.0, twist0=V0
    )
    assert np.abs(idle.s[-1]).max() > 0.5 * s0.max()


def test_smc_under_a_constant_disturbance_settles_at_erfinv_and_e_c_vanishes():
    """s' = -K erf(s / w) + delta: s -> w erfinv(delta / K) (bounded), and the PI surface
    then drives e_c -> 0 (e_c' = -beta e_c on s = const)."""
    delta = np.array([5.0, 1.2])  # below K = (10, 2)
    tau_d = np.tile(h_inverse_disturbance(*delta), 2)
    g = SMCGains()
    run = simulate(
        SlidingModeController(g, TWO),
        LINE_START_TWO,
        thesis_line(),
        20.0,
        disturbance=lambda t: tau_d,
    )
    s_star = np.tile(erfinv(delta / np.array(g.k_reach)), 2)
    assert np.abs(run.s).max() < 1.5  # bounded throughout
    np.testing.assert_allclose(run.s[-40:].mean(axis=0), s_star, atol=0.03)
    e_c = run.s[-1] - s_star
    assert np.abs(e_c).max() < 0.05
    assert np.abs(run.final_error).max() < 0.01


@pytest.mark.slow
def test_asmc_gain_grows_under_a_disturbance_and_respects_its_bounds():
    delta = np.array([5.0, 1.2])
    tau_d = np.tile(h_inverse_disturbance(*delta), 2)
    gamma_max = (50.0, 20.0)  # gamma_hat^3 grows ~linearly in t here: ~(30, 12) after 20 s
    g = SMCGains(gamma_max=gamma_max)
    run = simulate(
        AdaptiveSlidingModeController(g, TWO),
        LINE_START_TWO,
        thesis_line(),
        20.0,
        disturbance=lambda t: tau_d,
    )
    gamma = run.gamma
    assert (np.diff(gamma, axis=0) >= 0.0).all()  # the thesis's law only grows
    assert (gamma >= 0.0).all() and (gamma <= np.tile(gamma_max, 2)).all()
    assert (gamma[-1] > gamma[0]).all()  # grew on every sliding variable
    assert (gamma[-1] < np.tile(gamma_max, 2)).all()  # ... and stayed below the bound
    # a low bound is reached and held exactly, never exceeded
    low = SMCGains(gamma_max=(10.5, 2.1), adapt_rate=(200.0, 200.0))
    run = simulate(
        AdaptiveSlidingModeController(low, TWO),
        LINE_START_TWO,
        thesis_line(),
        10.0,
        disturbance=lambda t: tau_d,
    )
    assert (run.gamma <= np.tile((10.5, 2.1), 2)).all()
    np.testing.assert_array_equal(run.gamma[-1], np.tile((10.5, 2.1), 2))


# -- closed loop -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.slow
def test_closed_loop_tracks_the_thesis_references(kind, scenario):
    cluster, reference, r0, k = SCENARIOS[scenario]
    gains = SMCGains() if k is None else SMCGains(k=k)
    run = simulate(KINDS[kind](gains, cluster), r0, reference(), 30.0)
    e = np.abs(run.final_error)
    late = run.error_norm[run.times >= 20.0].max()
    if scenario.startswith("line"):
        assert e.max() < 0.01 and late < 0.03
    else:
        # from 4 m behind, at ~1.5 m/s: the 25 ms sampling leaves a few cm of lag (the
        # kinematic law alone on ideal unicycles leaves ~2 cm)
        assert e.max() < 0.06 and late < 0.06


@pytest.mark.slow
def test_line_experiment_torques_are_within_the_ev3_stall_torque():
    for cls in KINDS.values():
        run = simulate(cls(SMCGains(), TWO), LINE_START_TWO, thesis_line(), 30.0)
        assert np.abs(run.tau).max() < STALL_TORQUE_NM


#: (delta_v m/s^2, delta_w rad/s^2) on robot 1 from t = 20 s: above K = (10, 2), below the
#: adaptive bounds gamma_max = gamma_big = (50, 10).
DISTURBANCE = (15.0, 3.5)


def _disturbance_after_20_s(n):
    tau_d = np.zeros(2 * n)
    tau_d[:2] = h_inverse_disturbance(*DISTURBANCE)
    return lambda t: tau_d if t >= 20.0 else 0.0 * tau_d


@pytest.mark.parametrize("scenario", ["sinusoid-two", "sinusoid-three", "line-two"])
@pytest.mark.slow
def test_after_a_disturbance_the_adaptive_controllers_recover_and_smc_does_not(scenario):
    cluster, reference, r0, k = SCENARIOS[scenario]
    gains = SMCGains() if k is None else SMCGains(k=k)
    final = {}
    for kind, cls in KINDS.items():
        run = simulate(
            cls(gains, cluster),
            r0,
            reference(),
            35.0,
            disturbance=_disturbance_after_20_s(cluster.n_robots),
        )
        final[kind] = np.abs(run.error_norm[run.times >= 32.0]).max()
    tolerance = 0.01 if scenario.startswith("line") else 0.06
    assert final["asmc"] < tolerance and final["fasmc"] < tolerance
    assert final["smc"] > 0.2  # delta > K: s ramps and e_c keeps an offset (delta - K) / beta


@pytest.mark.slow
def test_fasmc_rejects_the_disturbance_faster_than_asmc_on_three_robots():
    """Thesis §5.3.2: FASMC at least 30 % faster than ASMC on three robots.

    On the line the start leaves asmc's gamma_hat near its initial K = (10, 2), below the
    disturbance (15, 3.5): it has to adapt once the disturbance arrives, while the fuzzy gain
    goes to KB as soon as s and s_dot grow.  Measured (defaults): peak deviation 0.16 m vs
    1.66 m; back within 1 cm 3.9 s vs 11.8 s after the onset.  (From the sinusoid's 4 m
    start both adapt to their bounds during the approach and the difference vanishes: see
    the report in the module docstring of coordinator/controllers/smc.py.)
    """
    cluster, reference, r0, _ = SCENARIOS["line-three"]
    runs = {
        kind: simulate(
            KINDS[kind](SMCGains(), cluster),
            r0,
            reference(),
            35.0,
            disturbance=_disturbance_after_20_s(3),
        )
        for kind in ("asmc", "fasmc")
    }
    post = runs["asmc"].times >= 20.0
    peak = {kind: run.error_norm[post].max() for kind, run in runs.items()}
    recovery = {kind: settling_time(run, 0.01, after_s=20.0) for kind, run in runs.items()}
    assert recovery["fasmc"] <= 0.7 * recovery["asmc"]
    assert peak["fasmc"] < 0.5 * peak["asmc"]
    assert all(np.abs(run.final_error).max() < 0.01 for run in runs.values())


# -- integrator filter (Fig. 4.8) ----------------------------------------------------------------
def unicycle_step(r, command, dt_s):
    """Exact arc integration of ideal unicycles following ``command`` (n, 2) for ``dt_s``."""
    out = np.array(r, dtype=float)
    for i, (v, w) in enumerate(command):
        out[3 * i : 3 * i + 3] = integrate_arc(*out[3 * i : 3 * i + 3], v * dt_s, w * dt_s)
    return out


def test_integrator_filter_integrates_the_nominal_acceleration():
    p = RobotParams(com_offset_m=0.01)
    inner = SlidingModeController(SMCGains(com_offset_m=0.01), TWO)
    f = IntegratorFilter(inner, gain=0.7)
    assert f.output == "twist" and f.robot_params == p
    mem = f.initial_memory()
    assert isinstance(mem, IntegratorMemory) and mem.inner == inner.initial_memory()
    line = thesis_line()
    cmd, mem1, info = f.step(mem, Measurement(R_TWO, V_TWO), line.evaluate(0.0), DT_S)
    tau = info["tau"].reshape(4)
    expected = V_TWO + 0.7 * DT_S * forward_dynamics(V_TWO, tau, [p, p])
    np.testing.assert_allclose(cmd.reshape(4), expected, rtol=1e-12)
    np.testing.assert_allclose(info["velocity_command"], cmd)
    assert isinstance(mem1.inner, SMCMemory) and mem1.inner.integral is not None
    # the second step integrates from the stored command, not from the measured twist
    other = np.array([1.0, -1.0, 0.5, 0.5])
    cmd2, _, info2 = f.step(mem1, Measurement(R_TWO, other), line.evaluate(DT_S), DT_S)
    tau2 = info2["tau"].reshape(4)
    V1 = cmd.reshape(4)
    np.testing.assert_allclose(
        cmd2.reshape(4), V1 + 0.7 * DT_S * forward_dynamics(V1, tau2, [p, p]), rtol=1e-12
    )
    np.testing.assert_allclose(info2["e_c"], info2["v_c"].reshape(4) - other)  # inner saw it


def test_integrator_filter_validates():
    with pytest.raises(ConfigError, match="torque"):
        IntegratorFilter(KinematicController(KinematicGains(), TWO))
    with pytest.raises(ConfigError, match="gain"):
        IntegratorFilter(SlidingModeController(), gain=0.0)
    with pytest.raises(ConfigError, match="wheel_speed_limit_radps"):
        IntegratorFilter(SlidingModeController(), wheel_speed_limit_radps=-1.0)
    f = IntegratorFilter(SlidingModeController())
    with pytest.raises(ValueError, match="twist"):
        f.step(f.initial_memory(), R_TWO, thesis_line().evaluate(0.0), DT_S)
    with pytest.raises(TypeError, match="IntegratorMemory"):
        f.step(SMCMemory(), Measurement(R_TWO, V_TWO), thesis_line().evaluate(0.0), DT_S)


def test_integrator_filter_wheel_speed_limit_scales_the_command():
    limit = 5.0
    f = IntegratorFilter(
        SlidingModeController(SMCGains(k_reach=(1e4, 1e4))), wheel_speed_limit_radps=limit
    )
    cmd, _, _ = f.step(
        f.initial_memory(), Measurement(R_TWO, V_TWO), thesis_line().evaluate(0.0), DT_S
    )
    v, w = cmd[:, 0], cmd[:, 1]
    half = 0.5 * EV3.wheel_separation_m * w
    wheels = np.concatenate(((v - half) / EV3.wheel_radius_m, (v + half) / EV3.wheel_radius_m))
    assert np.abs(wheels).max() == pytest.approx(limit)


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("scenario", ["line-two", "sinusoid-three"])
def test_integrator_filter_drives_velocity_controlled_unicycles_to_the_reference(kind, scenario):
    cluster, reference, r0, k = SCENARIOS[scenario]
    gains = SMCGains() if k is None else SMCGains(k=k)
    f = IntegratorFilter(KINDS[kind](gains, cluster))
    ref = reference()
    mem = f.initial_memory()
    r = np.array(r0, dtype=float)
    twist = np.zeros(2 * cluster.n_robots)
    steps = int(round(30.0 / DT_S))
    for k_step in range(steps):
        cmd, mem, info = f.step(mem, Measurement(r, twist), ref.evaluate(k_step * DT_S), DT_S)
        assert cmd.shape == (cluster.n_robots, 2)
        r = unicycle_step(r, cmd, DT_S)
        twist = cmd.reshape(-1).copy()  # ideal robots: they follow the command exactly
    error = np.abs(cluster.pose_error(ref.evaluate(steps * DT_S)[0], cluster.forward(r)))
    assert error.max() < (0.01 if scenario.startswith("line") else 0.05)
