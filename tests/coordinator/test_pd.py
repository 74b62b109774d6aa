"""Cluster PD controller + thesis low-level controller (thesis §3.1)."""

import dataclasses
import math

import numpy as np
import pytest

from coordinator.cluster import SingularConfigurationError, TwoRobotCluster
from coordinator.controllers import ClusterPD, Controller, PDGains, PDMemory
from coordinator.controllers.pd import pd_law
from coordinator.reference import ConstantReference, LineReference
from protocol.errors import ConfigError

DT_S = 0.025
WHEEL_RADIUS_M = 0.028
WHEEL_SEPARATION_M = 0.118
EV3_WHEEL_MAX_RADPS = 16.0
CLUSTER = TwoRobotCluster()


def thesis_line():
    """x_c = 0.3, y_c = 0.1 t, Q_c = pi/2, d_c = 0.25 (thesis SMC-family experiments)."""
    return LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2, shape=(0.25,)
    )


def unicycle_step(r, command, dt_s):
    """Exact arc integration of ideal unicycles x' = v cos q, y' = v sin q, q' = w."""
    out = np.array(r, dtype=float)
    for i, (v, w) in enumerate(command):
        x, y, q = out[3 * i : 3 * i + 3]
        if abs(w) > 1e-9:
            x += v / w * (math.sin(q + w * dt_s) - math.sin(q))
            y -= v / w * (math.cos(q + w * dt_s) - math.cos(q))
        else:
            x += v * dt_s * math.cos(q + 0.5 * w * dt_s)
            y += v * dt_s * math.sin(q + 0.5 * w * dt_s)
        out[3 * i : 3 * i + 3] = (x, y, q + w * dt_s)
    return out


def wheel_speeds_radps(command):
    v, w = command[:, 0], command[:, 1]
    half = 0.5 * WHEEL_SEPARATION_M * w
    return np.concatenate(((v + half) / WHEEL_RADIUS_M, (v - half) / WHEEL_RADIUS_M))


def closed_loop(r0, reference, gains=None, duration_s=30.0, dt_s=DT_S):
    """Run the controller on ideal unicycles; return final error, peak wheel speed, last info."""
    controller = ClusterPD(gains if gains is not None else PDGains(), CLUSTER)
    memory = controller.initial_memory()
    r = np.array(r0, dtype=float)
    peak = 0.0
    steps = int(round(duration_s / dt_s))
    info = None
    for k in range(steps):
        command, memory, info = controller.step(memory, r, reference.evaluate(k * dt_s), dt_s)
        assert command.shape == (2, 2)
        peak = max(peak, float(np.max(np.abs(wheel_speeds_radps(command)))))
        r = unicycle_step(r, command, dt_s)
    c_d = reference.evaluate(steps * dt_s)[0]
    return CLUSTER.pose_error(c_d, CLUSTER.forward(r)), peak, info


H = math.pi / 2
STARTS = {
    "thesis": [0.2, 0.0, H, 0.0, 0.0, H],
    "facing_the_wrong_way": [0.2, 0.0, -H, 0.0, 0.0, -H],
    "one_robot_reversed": [0.2, 0.0, H, 0.0, 0.0, -H],
    "offset_and_skewed": [-0.3, 0.4, 0.0, -0.5, 0.2, 1.0],
    "sideways_opposite_headings": [0.5, -0.2, 0.0, 0.1, -0.2, math.pi],
    "swapped_robots": [0.0, 0.0, H, 0.2, 0.0, H],
    "ahead_of_the_reference": [0.55, 0.5, H, 0.05, 0.5, H],
}


@pytest.mark.parametrize("name", sorted(STARTS))
def test_closed_loop_converges_on_the_thesis_line(name):
    error, _, _ = closed_loop(STARTS[name], thesis_line())
    e_x, e_y, e_q, e_d = error
    assert abs(e_d) < 0.01, error
    assert abs(e_q) < 0.05, error
    assert abs(e_x) < 0.02, error
    assert abs(e_y) < 0.02, error


@pytest.mark.parametrize("name", ["thesis", "facing_the_wrong_way"])
def test_default_gains_stay_within_ev3_wheel_speed(name):
    # peak demanded wheel speed over the whole run (the agent saturates beyond ~16 rad/s);
    # the thesis start needs ~10 rad/s, the wrong-way start ~15 rad/s with the defaults
    _, peak, _ = closed_loop(STARTS[name], thesis_line())
    assert peak < EV3_WHEEL_MAX_RADPS, peak


def test_without_feedforward_the_thesis_controller_lags_by_cdot_over_kp():
    gains = PDGains(feedforward=False)
    error, _, _ = closed_loop(STARTS["thesis"], thesis_line(), gains=gains)
    assert error[1] == pytest.approx(0.1 / gains.kp[1], rel=0.02)  # steady-state y_c lag
    assert abs(error[0]) < 1e-3 and abs(error[3]) < 1e-3


def test_converges_to_a_constant_reference():
    ref = ConstantReference((-0.5, 0.2, 2.0, 0.15))
    for name in ("thesis", "facing_the_wrong_way", "swapped_robots"):
        error, _, info = closed_loop(STARTS[name], ref)
        assert np.all(np.abs(error) < [0.005, 0.005, 0.01, 0.005]), (name, error)


def _on_reference(reference, t_s, headings):
    c_d = reference.evaluate(t_s)[0]
    r = CLUSTER.inverse(np.r_[c_d, 0.0, 0.0])
    r[[2, 5]] = headings
    return r


@pytest.mark.parametrize(
    "velocity, heading",
    [((0.0, 0.1), math.pi / 2), ((0.07, -0.05), "path"), ((-0.2, 0.0), 0.3)],
)
def test_zero_error_with_feedforward_commands_the_reference_motion(velocity, heading):
    ref = LineReference(
        origin_m=(0.3, -0.1), velocity_mps=velocity, heading_rad=heading, shape=(0.25,)
    )
    motion = math.atan2(velocity[1], velocity[0])
    speed = math.hypot(*velocity)
    controller = ClusterPD(PDGains(), CLUSTER)
    memory = controller.initial_memory()
    for k in range(3):  # first step (E_dot = 0) and later ones (E_dot from differences)
        r = _on_reference(ref, k * DT_S, (motion, motion))
        command, memory, info = controller.step(memory, r, ref.evaluate(k * DT_S), DT_S)
        np.testing.assert_allclose(info["error"], 0.0, atol=1e-12)
        np.testing.assert_allclose(info["c_dot_cmd"], ref.evaluate(k * DT_S)[1], atol=1e-10)
        np.testing.assert_allclose(info["point_velocity"], [velocity, velocity], atol=1e-10)
        np.testing.assert_allclose(command[:, 0], speed, atol=1e-10)
        if heading == "path":  # robots move along the cluster heading: no k1 bias, w = 0
            np.testing.assert_allclose(command[:, 1], 0.0, atol=1e-9)


def test_command_values_follow_eqs_3_7_to_3_9():
    gains = PDGains(kp=(1.0, 1.0, 1.0, 1.0), kd=(0.0,) * 4, k_low=(0.4, 2.0), feedforward=False)
    controller = ClusterPD(gains, CLUSTER)
    # cluster at the origin, Q_c = pi/2, d_c = 0.25; reference 0.1 m ahead in +x
    r = np.array([0.25, 0.0, 0.3, -0.25, 0.0, -0.2])
    ref = ConstantReference((0.1, 0.0, math.pi / 2, 0.25))
    command, _, info = controller.step(controller.initial_memory(), r, ref.evaluate(0.0), DT_S)
    np.testing.assert_allclose(info["point_velocity"], [[0.1, 0.0], [0.1, 0.0]], atol=1e-15)
    np.testing.assert_allclose(info["q_desired"], [0.0, 0.0], atol=1e-15)
    e3 = math.pi / 2 - 0.0  # Q_c - Q_id
    e4 = np.array([0.0 - 0.3, 0.0 + 0.2])  # Q_id - q_i
    np.testing.assert_allclose(info["e3"], [e3, e3])
    np.testing.assert_allclose(info["e4"], e4)
    np.testing.assert_allclose(command[:, 0], 0.1 * np.cos(e4))
    np.testing.assert_allclose(command[:, 1], 0.4 * e3 + 2.0 * e4)
    assert not info["heading_fallback"].any()


def test_k1_bias_pulls_the_heading_toward_the_cluster_heading():
    # Hold the commanded point velocity fixed along +x (Q_id = 0) with Q_c = pi/2 and
    # integrate only the heading: it settles at Q_id + (k1/k2)(Q_c - Q_id).
    k1, k2 = 0.5, 2.0
    controller = ClusterPD(PDGains(kd=(0.0,) * 4, k_low=(k1, k2), feedforward=False), CLUSTER)
    ref = ConstantReference((0.1, 0.0, math.pi / 2, 0.25))
    r = np.array([0.25, 0.0, 0.0, -0.25, 0.0, 0.0])
    memory = controller.initial_memory()
    for _ in range(2000):
        command, memory, _ = controller.step(memory, r, ref.evaluate(0.0), DT_S)
        r[[2, 5]] += command[:, 1] * DT_S
    np.testing.assert_allclose(r[[2, 5]], (k1 / k2) * (math.pi / 2), atol=1e-9)


def test_heading_falls_back_to_cluster_heading_at_low_speed():
    controller = ClusterPD(PDGains(min_speed_for_heading_mps=0.01), CLUSTER)
    r = np.array([0.25, 0.0, 1.0, -0.25, 0.0, 2.0])  # Q_c = pi/2
    ref = ConstantReference((0.001, 0.0, math.pi / 2, 0.25))  # 1 mm error -> ~1 mm/s
    command, _, info = controller.step(controller.initial_memory(), r, ref.evaluate(0), DT_S)
    assert info["heading_fallback"].all()
    np.testing.assert_allclose(info["q_desired"], [math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(info["e3"], 0.0)
    k2 = controller.gains.k_low[1]
    np.testing.assert_allclose(command[:, 1], k2 * (math.pi / 2 - np.array([1.0, 2.0])))
    # v is the point velocity projected on the heading (sign follows the error)
    pv = info["point_velocity"]
    np.testing.assert_allclose(
        command[:, 0], pv[:, 0] * np.cos([1.0, 2.0]) + pv[:, 1] * np.sin([1.0, 2.0])
    )
    assert command[1, 0] < 0 < command[0, 0]


def test_error_derivative_first_step_zero_then_wrapped_difference():
    gains = PDGains(kd=(0.1, 0.2, 0.3, 0.4), derivative_filter_s=0.0, feedforward=False)
    controller = ClusterPD(gains, CLUSTER)
    r = np.array([0.25, 0.0, 0.0, -0.25, 0.0, 0.0])  # c = (0, 0, pi/2, 0.25)
    # Q error just below +pi, then just above -pi: the wrapped change is +0.02 rad
    ref_a = (np.array([0.0, 0.0, -math.pi / 2 - 0.01, 0.25]), np.zeros(4), np.zeros(4))
    ref_b = (np.array([0.01, 0.0, -math.pi / 2 + 0.01, 0.25]), np.zeros(4), np.zeros(4))
    _, memory, info_a = controller.step(controller.initial_memory(), r, ref_a, DT_S)
    np.testing.assert_array_equal(info_a["error_rate"], np.zeros(4))
    assert info_a["error"][2] == pytest.approx(math.pi - 0.01)
    _, _, info_b = controller.step(memory, r, ref_b, DT_S)
    assert info_b["error"][2] == pytest.approx(-math.pi + 0.01)
    np.testing.assert_allclose(info_b["error_rate"], [0.01 / DT_S, 0, 0.02 / DT_S, 0], atol=1e-9)
    np.testing.assert_allclose(
        info_b["c_dot_cmd"],
        np.array(gains.kp) * info_b["error"] + np.array(gains.kd) * info_b["error_rate"],
    )


def test_error_derivative_filter():
    tau = 0.1
    gains = PDGains(derivative_filter_s=tau)
    controller = ClusterPD(gains, CLUSTER)
    r = np.array([0.25, 0.0, 0.0, -0.25, 0.0, 0.0])
    alpha = DT_S / (tau + DT_S)
    memory = controller.initial_memory()
    expected = 0.0
    for k in range(1, 40):  # x_c error ramps at 0.2 m/s: the filtered rate tends to 0.2
        ref = (np.array([0.2 * k * DT_S, 0.0, math.pi / 2, 0.25]), np.zeros(4), np.zeros(4))
        _, memory, info = controller.step(memory, r, ref, DT_S)
        if k > 1:
            expected += alpha * (0.2 - expected)
        assert info["error_rate"][0] == pytest.approx(expected)
    assert info["error_rate"][0] == pytest.approx(0.2, rel=1e-3)


def test_step_is_pure():
    controller = ClusterPD(PDGains(), CLUSTER)
    r = np.array(STARTS["thesis"])
    sample = thesis_line().evaluate(1.0)
    memory = controller.initial_memory()
    cmd1, mem1, _ = controller.step(memory, r, sample, DT_S)
    cmd2, mem2, _ = controller.step(memory, r, sample, DT_S)
    np.testing.assert_array_equal(cmd1, cmd2)
    assert mem1 == mem2 and memory == PDMemory()
    np.testing.assert_array_equal(r, STARTS["thesis"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        mem1.error = None
    hash(mem1)  # immutable value


def test_info_contents():
    controller = ClusterPD()
    assert isinstance(controller, Controller)
    _, _, info = controller.step(
        controller.initial_memory(), STARTS["thesis"], thesis_line().evaluate(0.0), DT_S
    )
    assert {"cluster", "error", "c_dot_cmd", "point_velocity", "q_desired"} <= set(info)
    assert info["cluster"].shape == (6,)
    assert info["error"].shape == (4,)
    assert info["c_dot_cmd"].shape == (4,)
    assert info["point_velocity"].shape == (2, 2)
    assert info["q_desired"].shape == (2,)


def test_pd_law_applies_the_gains_it_is_given_for_each_step():
    """The law BAFC shares: this step's gains come from ``gains_for``, fed E_c and E_dot."""
    gains = PDGains()
    controller = ClusterPD(PDGains(kp=(1.6, 1.6, 1.6, 1.6), kd=(0.1, 0.1, 0.1, 0.1)), CLUSTER)
    seen = []

    def doubled(error, rate):
        seen.append((error.copy(), rate.copy()))
        return 2.0 * np.array(gains.kp), 2.0 * np.array(gains.kd), {"doubled": True}

    angles = np.array(CLUSTER.angle_mask[:4], dtype=bool)
    r = np.array(STARTS["thesis"])
    ref = thesis_line()
    memory, law_memory = controller.initial_memory(), PDMemory()
    for k in range(3):
        sample = ref.evaluate(k * DT_S)
        command, memory, info = controller.step(memory, r, sample, DT_S)
        law_command, law_memory, law_info = pd_law(
            CLUSTER, gains, angles, doubled, PDMemory, law_memory, r, sample, DT_S
        )
        np.testing.assert_array_equal(law_command, command)
        assert law_memory == memory and type(law_memory) is PDMemory
        np.testing.assert_array_equal(seen[-1][0], info["error"])
        np.testing.assert_array_equal(seen[-1][1], info["error_rate"])
        keys = list(law_info)
        assert keys.index("error_rate") < keys.index("doubled") < keys.index("c_dot_cmd")
        r = unicycle_step(r, command, DT_S)
    assert np.any(seen[-1][1] != 0.0)  # the derivative term took part
    with pytest.raises(TypeError, match="memory must be a PDMemory"):
        pd_law(CLUSTER, gains, angles, doubled, PDMemory, None, r, sample, DT_S)


def test_singular_measurement_raises():
    controller = ClusterPD()
    with pytest.raises(SingularConfigurationError):
        controller.step(
            controller.initial_memory(), [0, 0, 0, 0, 0, 0], thesis_line().evaluate(0.0), DT_S
        )


@pytest.mark.parametrize(
    "kwargs, bad",
    [
        (dict(dt_s=0.0), "dt_s"),
        (dict(dt_s=-0.025), "dt_s"),
        (dict(dt_s=float("nan")), "dt_s"),
        (dict(measurement=np.zeros(5)), "measurement"),
        (dict(measurement=[0.2, 0, float("nan"), 0, 0, 0]), "measurement"),
        (dict(reference=(np.zeros(3), np.zeros(4), np.zeros(4))), "c_d"),
        (dict(reference=(np.zeros(4), np.zeros(4))), "reference"),
        (dict(reference=(np.zeros(4), np.full(4, np.inf), np.zeros(4))), "c_dot_d"),
    ],
)
def test_step_rejects_bad_inputs(kwargs, bad):
    controller = ClusterPD()
    args = dict(
        memory=controller.initial_memory(),
        measurement=STARTS["thesis"],
        reference=thesis_line().evaluate(0.0),
        dt_s=DT_S,
    )
    args.update(kwargs)
    with pytest.raises(ValueError, match=bad):
        controller.step(**args)


# -- gains ----------------------------------------------------------------------------------


def test_default_gains():
    gains = PDGains()
    assert gains.feedforward is True
    assert len(gains.kp) == len(gains.kd) == 4
    assert all(k > 0 for k in gains.kp)
    k1, k2 = gains.k_low
    assert 0 < k1 < k2 / 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        gains.kp = (1.0,) * 4
    tuned = dataclasses.replace(gains, kp=[2, 2, 2, 2])
    assert tuned.kp == (2.0, 2.0, 2.0, 2.0) and tuned.kd == gains.kd
    assert PDGains(**{"kp": [1, 1, 1, 1]}) == PDGains(kp=(1.0, 1.0, 1.0, 1.0))


def test_unknown_gain_keyword_is_rejected():
    with pytest.raises(ValueError, match="kp_x"):
        PDGains(kp_x=1.0)
    with pytest.raises(ValueError, match="feed_forward"):
        PDGains(kp=(1,) * 4, feed_forward=False)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(kp=(1, 1, 1, 0)), "kp"),
        (dict(kp=(1, 1, -1, 1)), "kp"),
        (dict(kp=(1, 1, float("nan"), 1)), "kp"),
        (dict(kp=()), "kp"),
        (dict(kp=1.0), "kp"),
        (dict(kd=(0.1, 0.1, 0.1)), "kd"),
        (dict(kd=(0.1, 0.1, 0.1, -0.1)), "kd"),
        (dict(kd=(0.1, 0.1, 0.1, 1.0)), "kd"),
        (dict(k_low=(0.3,)), "k_low"),
        (dict(k_low=(0.3, 0.0)), "k_low"),
        (dict(k_low=(-0.1, 2.0)), "k_low"),
        (dict(k_low=(1.0, 2.0)), "k_low"),
        (dict(feedforward="yes"), "feedforward"),
        (dict(feedforward=1), "feedforward"),
        (dict(derivative_filter_s=-0.01), "derivative_filter_s"),
        (dict(derivative_filter_s=float("inf")), "derivative_filter_s"),
        (dict(min_speed_for_heading_mps=-1e-3), "min_speed_for_heading_mps"),
        (dict(min_speed_for_heading_mps="fast"), "min_speed_for_heading_mps"),
    ],
)
def test_bad_gain_values_are_rejected(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PDGains(**kwargs)


def test_gains_must_match_the_cluster():
    with pytest.raises(ValueError, match="pose variables"):
        ClusterPD(PDGains(kp=(1.0,) * 6, kd=(0.0,) * 6), CLUSTER)


# -- the gains declarations (every controller kind) ----------------------------------------
def _gains_classes():
    from coordinator.controllers import bafc, kinematic, mpc, pd, smc

    return [
        ("pd", pd.PDGains),
        ("bafc", bafc.BAFCGains),
        ("kinematic", kinematic.KinematicGains),
        ("smc", smc.SMCGains),
        ("asmc", smc.SMCGains),
        ("fasmc", smc.SMCGains),
        ("mpc", mpc.MPCGains),
    ]


@pytest.mark.parametrize("kind, gains_class", _gains_classes())
def test_each_kind_declares_its_gains_once(kind, gains_class):
    from coordinator.controllers import CONTROLLER_KINDS, gains_schema

    assert kind in CONTROLLER_KINDS
    schema = gains_schema(kind)
    # the frozen class holds exactly the declared gains, built from the declared defaults
    assert tuple(f.name for f in dataclasses.fields(gains_class)) == schema.keys()
    defaults = gains_class()
    for name, f in schema.fields.items():
        assert f.doc and "\n" not in f.doc, name
        assert isinstance(f.unit, str)
        if f.default is not None:
            assert getattr(defaults, name) == f.default, name
    # unknown keywords are rejected by the declaration, naming the key and the kind
    with pytest.raises(ConfigError, match="unknown key 'bogus' in %s" % schema.name):
        gains_class(bogus=1.0)


def test_gains_schema_rejects_an_unknown_kind():
    from coordinator.controllers import gains_schema

    with pytest.raises(ConfigError, match="kind must be one of pd, .*got 'pid'"):
        gains_schema("pid")


def test_bad_gain_values_name_the_key_and_the_element():
    with pytest.raises(ConfigError, match=r"^kp\[2\] must be > 0, got -1.0$"):
        PDGains(kp=(1.0, 1.0, -1.0, 1.0))
    with pytest.raises(ConfigError, match=r"^kd\[0\] must be < 1, got 1.0$"):
        PDGains(kd=(1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="^k_low: k1 must satisfy 0 <= k1 < k2/2"):
        PDGains(k_low=(1.0, 2.0))
    with pytest.raises(ConfigError, match="^feedforward must be true or false"):
        PDGains(feedforward="yes")  # typed values, as TOML gives them
    # cross-field rules name both keys
    with pytest.raises(ConfigError, match="kd must have as many values as kp"):
        PDGains(kd=(0.1, 0.1, 0.1))


def test_numpy_gains_are_plain_values():
    gains = PDGains(kp=np.full(4, 1.5), feedforward=np.True_, derivative_filter_s=np.float64(0.2))
    assert gains.kp == (1.5,) * 4 and type(gains.kp[0]) is float
    assert gains.feedforward is True and type(gains.derivative_filter_s) is float


def test_the_builder_sizes_the_per_variable_defaults_to_the_cluster():
    from coordinator.cluster import ThreeRobotCluster
    from coordinator.controllers import pd

    three = pd.build({}, ThreeRobotCluster())
    assert three.gains.kp == (0.8,) * 6 and three.gains.kd == (0.05,) * 6
    given = {"kp": [1.0] * 6}
    assert pd.build(given, ThreeRobotCluster()).gains.kp == (1.0,) * 6
    assert given == {"kp": [1.0] * 6}  # not modified


def test_a_kp_of_the_wrong_size_is_reported_against_the_cluster():
    """With kd left to its default, a three-value kp on a two-robot cluster names the
    cluster's pose variables (it used to be reported as a kd/kp mismatch)."""
    from coordinator.controllers import pd

    with pytest.raises(ValueError, match="kp has 3 values but the cluster has 4 pose"):
        pd.build({"kp": [1.0, 1.0, 1.0]}, TwoRobotCluster())
    assert pd.build({"kp": [1.0] * 4}, TwoRobotCluster()).gains.kd == (0.05,) * 4
