"""Behaviour-based adaptive fuzzy PD controller, BAFC (thesis §3.1-3.3)."""

import dataclasses
import math

import numpy as np
import pytest

from coordinator.cluster import NRobotCluster, ThreeRobotCluster, TwoRobotCluster
from coordinator.controllers import ClusterPD, Controller, PDGains
from coordinator.controllers.bafc import (
    BAFCController,
    BAFCGains,
    BAFCMemory,
    build,
    default_gains,
    default_priority,
)
from coordinator.reference import LineReference
from protocol.errors import ConfigError
from protocol.mathutil import integrate_arc

DT_S = 0.025
H = math.pi / 2
WHEEL_RADIUS_M = 0.028
WHEEL_SEPARATION_M = 0.118
TWO = TwoRobotCluster()
THREE = ThreeRobotCluster()
THESIS_START_TWO = [0.2, 0.0, H, 0.0, 0.0, H]
THESIS_START_THREE = [0.2, 0.0, H, 0.0, 0.0, H, 0.1, -0.25, H]


def line(x_c=0.3, shape=(0.25,)):
    """x_c fixed, y_c = 0.1 t, Q_c = pi/2 (thesis experiments)."""
    return LineReference(origin_m=(x_c, 0.0), velocity_mps=(0.0, 0.1), heading_rad=H, shape=shape)


def three_line():
    """The three-robot start's orientation, equilateral triangle of side 0.3 m."""
    return line(shape=(math.pi / 3, 0.3, 0.3))


def unicycle_step(r, command, dt_s):
    """Exact arc integration of ideal unicycles x' = v cos q, y' = v sin q, q' = w."""
    out = np.array(r, dtype=float)
    for i, (v, w) in enumerate(command):
        out[3 * i : 3 * i + 3] = integrate_arc(*out[3 * i : 3 * i + 3], v * dt_s, w * dt_s)
    return out


def run(controller, r0, reference, duration_s, held=(), window_s=(0.0, 0.0)):
    """Closed loop on ideal unicycles; robots in ``held`` do not move during ``window_s``.

    Returns the errors ``(steps, n_pose)``, the peak |wheel speed| (rad/s), the peak
    |c_dot_cmd| per variable, and the commands ``(steps, n, 2)``.
    """
    memory = controller.initial_memory()
    r = np.array(r0, dtype=float)
    errors, commands = [], []
    peak_c_dot = np.zeros(controller.cluster.n_pose)
    for k in range(int(round(duration_s / DT_S))):
        t = k * DT_S
        command, memory, info = controller.step(memory, r, reference.evaluate(t), DT_S)
        errors.append(info["error"])
        commands.append(command)
        peak_c_dot = np.maximum(peak_c_dot, np.abs(info["c_dot_cmd"]))
        applied = command.copy()
        if window_s[0] <= t < window_s[1]:
            applied[list(held)] = 0.0
        r = unicycle_step(r, applied, DT_S)
    commands = np.array(commands)
    v, w = commands[..., 0], commands[..., 1]
    half = 0.5 * WHEEL_SEPARATION_M * w
    peak_wheel = float(np.max(np.abs(np.concatenate((v + half, v - half)))) / WHEEL_RADIUS_M)
    return np.array(errors), peak_wheel, peak_c_dot, commands


def iae(errors):
    return np.sum(np.abs(errors), axis=0) * DT_S


# -- gains ----------------------------------------------------------------------------------
def test_default_gains():
    g = BAFCGains()
    assert g.kp_bar == (0.8,) * 4 and g.kd_bar == (0.05,) * 4
    assert g.error_scale == (0.1, 0.1, 0.5, 0.1)
    assert g.error_rate_scale == (0.1, 0.1, 0.5, 0.1)
    assert g.delta_kp_scale == pytest.approx((0.4,) * 4) and g.delta_kd_scale == (0.05,) * 4
    assert g.priority == (2, 3, 1, 0)  # d_c, then Q_c, x_c, y_c
    assert g.priority_breakpoints == (0.0, 1.0)
    assert g.kp_min == 0.05 and g.kd_limits == (0.0, 0.9)
    pd = PDGains()
    assert (g.k_low, g.feedforward, g.derivative_filter_s, g.min_speed_for_heading_mps) == (
        pd.k_low,
        pd.feedforward,
        pd.derivative_filter_s,
        pd.min_speed_for_heading_mps,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.kp_min = 1.0


def test_unknown_gain_keyword_is_rejected():
    with pytest.raises(ConfigError, match="kp_bra"):
        BAFCGains(kp_bra=(1.0,) * 4)
    with pytest.raises(TypeError):
        BAFCGains((0.8,) * 4)  # keyword-only


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"kp_bar": (0.8, 0.8, 0.0, 0.8)}, "kp_bar"),
        ({"kp_bar": "fast"}, "kp_bar"),
        ({"kd_bar": (0.05,) * 3}, "kd_bar"),
        ({"kd_bar": (0.05, 0.05, 0.05, 0.95)}, "kd_bar"),
        ({"error_scale": (0.1, 0.1, 0.0, 0.1)}, "error_scale"),
        ({"error_rate_scale": (0.1, 0.1, math.nan, 0.1)}, "error_rate_scale"),
        ({"delta_kp_scale": (0.4, 0.4, -0.1, 0.4)}, "delta_kp_scale"),
        ({"delta_kd_scale": (0.1,) * 5}, "delta_kd_scale"),
        ({"priority": (0, 1, 2)}, "priority"),
        ({"priority": (0, 1, 2, -1)}, "priority"),
        ({"priority": (0, 1, 2, 1.5)}, "priority"),
        ({"priority": (0, 1, 2, True)}, "priority"),
        ({"priority_breakpoints": (0.5, 0.5)}, "priority_breakpoints"),
        ({"priority_breakpoints": (0.0, 1.5)}, "priority_breakpoints"),
        ({"kp_min": 0.0}, "kp_min"),
        ({"kd_limits": (-1.0, 0.5)}, "kd_limits"),
        ({"kd_limits": (0.0, 1.0)}, "kd_limits"),
        ({"k_low": (1.5, 2.0)}, "k_low"),
        ({"feedforward": "yes"}, "feedforward"),
        ({"derivative_filter_s": -0.1}, "derivative_filter_s"),
    ],
)
def test_bad_gain_values_are_rejected(kwargs, name):
    with pytest.raises(ConfigError, match=name):
        BAFCGains(**kwargs)


def test_priority_has_no_default_beyond_two_robots():
    sized = default_gains(THREE)
    del sized["priority"]
    with pytest.raises(ConfigError, match="priority"):
        BAFCGains(**sized)
    assert BAFCGains(**sized, priority=(1, 1, 1, 1, 0, 0)).priority == (1, 1, 1, 1, 0, 0)


def test_negative_kd_is_allowed_inside_remark_3():
    g = BAFCGains(kd_limits=(-0.5, 0.5), kd_bar=(-0.2,) * 4)
    assert g.kd_limits == (-0.5, 0.5)


def test_gains_must_match_the_cluster():
    with pytest.raises(ValueError, match="pose variables"):
        BAFCController(BAFCGains(), THREE)
    with pytest.raises(TypeError):
        BAFCController(PDGains(), TWO)


@pytest.mark.parametrize(
    "cluster, ranks",
    [
        (TWO, (2, 3, 1, 0)),
        (THREE, (3, 4, 2, 1, 0, 0)),  # q_c, p_c; beta_c; Q_c; x_c; y_c
        (NRobotCluster(4), (2, 3, 1, 0, 0, 0, 0, 0)),
    ],
)
def test_build_sizes_the_defaults_to_the_cluster(cluster, ranks):
    spec = {"kd_bar": (0.1,) * cluster.n_pose}
    controller = build(spec, cluster)
    assert spec == {"kd_bar": (0.1,) * cluster.n_pose}  # not modified
    assert isinstance(controller, Controller) and controller.output == "twist"
    g = controller.gains
    assert g.priority == ranks == default_priority(cluster)
    assert len(g.kp_bar) == cluster.n_pose and g.kd_bar == (0.1,) * cluster.n_pose
    angles = cluster.angle_mask[: cluster.n_pose]
    assert g.error_scale == tuple(0.5 if a else 0.1 for a in angles)
    assert default_gains(cluster)["error_rate_scale"] == tuple(0.5 if a else 0.1 for a in angles)
    with pytest.raises(ConfigError, match="bogus"):
        build({"bogus": 1}, cluster)


# -- the fuzzy tuning -----------------------------------------------------------------------
def test_zero_error_gives_the_base_gains_of_the_tables_centre():
    controller = BAFCController(BAFCGains(kd_bar=(0.2,) * 4, delta_kd_scale=(0.3,) * 4), TWO)
    kp, kd, delta_kp, delta_kd, priority = controller.adapted_gains(np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(priority, 0.0)
    np.testing.assert_allclose(delta_kp, 0.0, atol=1e-12)  # table 3.1 (Z, Z) = Z
    np.testing.assert_allclose(kp, 0.8, atol=1e-12)
    np.testing.assert_allclose(delta_kd, -0.1, atol=1e-12)  # table 3.2 (Z, Z) = NS = -1/3
    np.testing.assert_allclose(kd, 0.1, atol=1e-12)


def test_adapted_gains_stay_positive_and_inside_their_limits():
    gains = BAFCGains(
        kp_bar=(0.3, 0.8, 0.8, 0.8),
        delta_kp_scale=(1.0, 0.4, 0.4, 0.4),  # kp_bar - delta < 0 for x_c
        kd_bar=(0.05,) * 4,
        delta_kd_scale=(0.5,) * 4,
        kd_limits=(-0.3, 0.6),
    )
    controller = BAFCController(gains, TWO)
    rng = np.random.default_rng(11)
    lowest_kp, kd_seen = math.inf, []
    for _ in range(300):
        error = rng.normal(0.0, 0.3, 4)
        rate = rng.normal(0.0, 0.3, 4)
        kp, kd, _, _, _ = controller.adapted_gains(error, rate)
        lowest_kp = min(lowest_kp, kp.min())
        kd_seen.append(kd)
        assert np.all(kp >= gains.kp_min) and np.all(kp <= 0.8 + 1.0 + 1e-12)
        assert np.all(kd >= -0.3) and np.all(kd <= 0.6)
        assert np.all(1.0 + kd > 0.0)  # Remark 3
    assert lowest_kp == pytest.approx(gains.kp_min)  # the clip is reached for x_c
    assert np.min(kd_seen) == pytest.approx(-0.3)


def test_a_large_shape_error_suppresses_the_lower_priority_gains():
    controller = BAFCController(BAFCGains(), TWO)
    rate = np.zeros(4)
    small = np.array([0.02, 0.01, 0.05, 0.0])
    kp0, _, _, _, p0 = controller.adapted_gains(small, rate)
    # P_i = max |E_j| / error_scale_j over higher ranks (d_c > Q_c > x_c > y_c)
    np.testing.assert_allclose(p0, [0.1, 0.2, 0.0, 0.0])
    # the same errors plus a large d_c error (> error_scale): P High for x_c, y_c, Q_c -> NB
    shape = small + [0.0, 0.0, 0.0, 0.2]
    kp1, kd1, delta_kp, delta_kd, p1 = controller.adapted_gains(shape, rate)
    np.testing.assert_allclose(p1, [1.0, 1.0, 1.0, 0.0])
    np.testing.assert_allclose(delta_kp[:3], -0.4, atol=1e-12)  # NB = -delta_kp_scale
    np.testing.assert_allclose(kp1[:3], 0.4, atol=1e-12)
    np.testing.assert_allclose(kd1[:3], 0.0, atol=1e-12)  # 0.05 - 0.05, inside kd_limits
    assert np.all(kp1[:3] < kp0[:3])
    # d_c itself has top rank: tables 3.1/3.2 apply (P = 0)
    assert delta_kp[3] == pytest.approx(-0.4 * 2.0 / 3.0, abs=1e-12)  # (PB, Z) = NM
    # a large Q_c error suppresses x_c, y_c but not d_c
    _, _, _, _, p2 = controller.adapted_gains(np.array([0.0, 0.0, 0.6, 0.0]), rate)
    np.testing.assert_allclose(p2, [1.0, 1.0, 0.0, 0.0])


def test_three_robot_priority_follows_the_thesis_order():
    controller = build({}, THREE)
    rate = np.zeros(6)
    # (x_c, y_c, Q_c, beta_c, q_c, p_c): a large q_c error (side length) suppresses all others
    _, _, _, _, p = controller.adapted_gains(np.array([0, 0, 0, 0, 0.2, 0]), rate)
    np.testing.assert_allclose(p, [1, 1, 1, 1, 0, 0])
    # a large beta_c error suppresses Q_c, x_c, y_c only
    _, _, _, _, p = controller.adapted_gains(np.array([0, 0, 0, 0.6, 0, 0]), rate)
    np.testing.assert_allclose(p, [1, 1, 1, 0, 0, 0])
    # x_c ranks above y_c
    _, _, _, _, p = controller.adapted_gains(np.array([0.05, 0, 0, 0, 0, 0]), rate)
    np.testing.assert_allclose(p, [0, 0.5, 0, 0, 0, 0])


def test_equal_ranks_disable_the_priority():
    controller = BAFCController(BAFCGains(priority=(0, 0, 0, 0)), TWO)
    _, _, _, _, p = controller.adapted_gains(np.array([0.5, 0.5, 2.0, 0.5]), np.zeros(4))
    np.testing.assert_allclose(p, 0.0)


# -- the step -------------------------------------------------------------------------------
def test_without_adaptation_bafc_is_the_cluster_pd():
    gains = BAFCGains(
        kp_bar=(0.8, 0.6, 1.0, 0.7),
        kd_bar=(0.05, 0.1, 0.0, 0.2),
        delta_kp_scale=(0.0,) * 4,
        delta_kd_scale=(0.0,) * 4,
    )
    pd = ClusterPD(PDGains(kp=gains.kp_bar, kd=gains.kd_bar), TWO)
    bafc = BAFCController(gains, TWO)
    ref = line()
    m_pd, m_bafc = pd.initial_memory(), bafc.initial_memory()
    r = np.array([0.5, -0.2, 0.0, 0.1, -0.2, math.pi])
    for k in range(200):
        sample = ref.evaluate(k * DT_S)
        c_pd, m_pd, i_pd = pd.step(m_pd, r, sample, DT_S)
        c_bafc, m_bafc, i_bafc = bafc.step(m_bafc, r, sample, DT_S)
        np.testing.assert_array_equal(c_bafc, c_pd)  # one law (pd.pd_law): exactly equal
        for key in i_pd:
            np.testing.assert_array_equal(i_bafc[key], i_pd[key])
        np.testing.assert_allclose(i_bafc["kp"], gains.kp_bar)
        r = unicycle_step(r, c_pd, DT_S)


def test_info_contents_and_memory():
    controller = BAFCController(BAFCGains(), TWO)
    r = np.array(THESIS_START_TWO)
    memory = controller.initial_memory()
    assert memory == BAFCMemory()
    command, memory, info = controller.step(memory, r, line().evaluate(0.0), DT_S)
    assert command.shape == (2, 2)
    assert set(info) == {
        "cluster",
        "error",
        "error_rate",
        "kp",
        "kd",
        "delta_kp",
        "delta_kd",
        "priority",
        "c_dot_cmd",
        "point_velocity",
        "q_desired",
        "heading_fallback",
        "e3",
        "e4",
    }
    for key in ("error", "error_rate", "kp", "kd", "delta_kp", "delta_kd", "priority"):
        assert info[key].shape == (4,), key
    np.testing.assert_allclose(info["error"], [0.2, 0.0, 0.0, 0.15], atol=1e-12)
    np.testing.assert_allclose(info["error_rate"], 0.0)
    np.testing.assert_allclose(info["priority"], [1.0, 1.0, 1.0, 0.0])  # d_c error 1.5 scales
    expected = info["kp"] * info["error"] + info["kd"] * info["error_rate"] + [0, 0.1, 0, 0]
    np.testing.assert_allclose(info["c_dot_cmd"], expected, atol=1e-12)
    assert info["point_velocity"].shape == (2, 2)
    assert isinstance(memory, BAFCMemory) and memory.error == pytest.approx((0.2, 0, 0, 0.15))
    # pure: the same inputs give the same outputs
    again = controller.step(controller.initial_memory(), r, line().evaluate(0.0), DT_S)
    np.testing.assert_array_equal(again[0], command)


def test_step_rejects_bad_inputs():
    controller = BAFCController(BAFCGains(), TWO)
    sample = line().evaluate(0.0)
    r = np.array(THESIS_START_TWO)
    with pytest.raises(ValueError):
        controller.step(controller.initial_memory(), r, sample, 0.0)
    with pytest.raises(TypeError):
        controller.step(None, r, sample, DT_S)
    with pytest.raises(ValueError):
        controller.step(controller.initial_memory(), r[:5], sample, DT_S)
    with pytest.raises(ValueError):
        controller.step(controller.initial_memory(), r, (sample[0][:3], *sample[1:]), DT_S)


# -- closed loop ----------------------------------------------------------------------------
@pytest.mark.parametrize("x_c, d_c", [(0.3, 0.25), (0.5, 0.3)])
def test_two_robots_converge_on_the_thesis_line(x_c, d_c):
    errors, _, _, _ = run(build({}, TWO), THESIS_START_TWO, line(x_c, (d_c,)), 30.0)
    assert np.all(np.abs(errors[-1]) < [0.005, 0.005, 0.01, 0.005]), errors[-1]


def test_three_robots_converge_on_the_thesis_line():
    assert THREE.forward(THESIS_START_THREE)[3] > 0.0  # same orientation as the reference
    errors, _, _, _ = run(build({}, THREE), THESIS_START_THREE, three_line(), 30.0)
    assert np.all(np.abs(errors[-1]) < 0.005), errors[-1]


def test_n_robots_converge_on_a_line():
    cluster = NRobotCluster(4)
    # robot 1 ahead (+y) of the centroid: Q_c ~ pi/2, along the motion
    r0 = np.array([0.0, 0.3, H, 0.25, 0.0, H, -0.25, 0.0, H, 0.05, -0.3, H])
    shape = (0.04, -0.29, 0.06, 0.31, -0.35)  # (u2, w2, u3, w3, u4): 5 cm off the start's
    ref = LineReference(origin_m=(0.1, 0.0), velocity_mps=(0.0, 0.1), heading_rad=H, shape=shape)
    errors, _, _, _ = run(build({}, cluster), r0, ref, 30.0)
    assert np.max(np.abs(errors[0])) > 0.04
    assert np.all(np.abs(errors[-1]) < 1e-3), errors[-1]


def test_two_robots_with_robot_2_held_bafc_needs_smaller_peak_commands_than_pd():
    # thesis §3.5.1: initial error plus robot 2 disturbed over 1-3 s (held still here)
    ref = line()
    pd = ClusterPD(PDGains(), TWO)
    runs = {
        name: run(controller, THESIS_START_TWO, ref, 20.0, held=(1,), window_s=(1.0, 3.0))
        for name, controller in (("pd", pd), ("bafc", build({}, TWO)))
    }
    (e_pd, wheel_pd, c_dot_pd, _), (e_bafc, wheel_bafc, c_dot_bafc, _) = runs["pd"], runs["bafc"]
    # measured: peak wheel speed 10.7 rad/s (PD) vs 9.0 (BAFC); peak |x_c_dot| 0.16 vs 0.08
    assert wheel_bafc < 0.9 * wheel_pd
    assert c_dot_bafc[0] < 0.6 * c_dot_pd[0]
    # both recover; BAFC's shape errors are *not* better here (d_c IAE 0.27 vs 0.24 m s)
    for errors in (e_pd, e_bafc):
        assert np.all(np.abs(errors[-1]) < 0.005)


def test_three_robots_with_robots_2_3_held_bafc_lowers_peaks_and_shape_errors():
    # thesis §3.5.2: initial error plus robots 2 and 3 disturbed over 4-8 s (held still here)
    ref = three_line()
    pd = ClusterPD(PDGains(kp=(0.8,) * 6, kd=(0.05,) * 6), THREE)
    results = [
        run(controller, THESIS_START_THREE, ref, 25.0, held=(1, 2), window_s=(4.0, 8.0))
        for controller in (pd, build({}, THREE))
    ]
    (e_pd, wheel_pd, _, _), (e_bafc, wheel_bafc, _, _) = results
    # measured: peak wheel speed 16.3 rad/s (PD) vs 12.7 (BAFC) - the thesis reports 266 vs 115
    assert wheel_bafc < 0.85 * wheel_pd
    # the top-priority shape variables q_c, p_c: IAE 1.31, 1.34 (PD) vs 0.91, 0.94 m s (BAFC)
    assert np.all(iae(e_bafc)[4:] < 0.8 * iae(e_pd)[4:])
    for errors in (e_pd, e_bafc):
        assert np.all(np.abs(errors[-1]) < 0.005)
