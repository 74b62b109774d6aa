"""Cluster MPC (thesis ch. 6): wheel limits, fallback, purity, closed loops, settings."""

import functools
import math

import numpy as np
import pytest

from agents.drive import saturate_wheels, twist_to_wheels, wheels_to_twist
from coordinator.cluster import ThreeRobotCluster, TwoRobotCluster
from coordinator.controllers.kinematic import KinematicController, KinematicGains
from coordinator.controllers.mpc import (
    MODES,
    GainTuningMPC,
    HorizonMPC,
    MPCController,
    MPCGains,
    MPCMemory,
    build,
    make_mpc,
    wheel_speeds_radps,
)
from coordinator.reference import LineReference, make_reference
from protocol.errors import ConfigError
from protocol.mathutil import integrate_arc

RADIUS_M = 0.028
SEPARATION_M = 0.118
PERIOD_S = 0.05  # the thesis MPC experiment's sampling time
LOW_LIMIT_RADPS = 5.0  # 0.14 m/s at the rim: the initial errors saturate every controller
H = math.pi / 2
TWO = TwoRobotCluster()
THREE = ThreeRobotCluster()
THESIS_START = (0.2, 0.0, H, 0.0, 0.0, H)


def thesis_line(speed_mps):
    """x_c = 0.3, y_c = speed t, Q_c = pi/2, d_c = 0.25 (0.01 m/s: the MPC experiment)."""
    return LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, speed_mps), heading_rad=H, shape=(0.25,)
    )


def plant_step(r, command, limit_radps, dt_s=PERIOD_S):
    """Ideal unicycles; wheel speeds scaled together onto the limit as the agents do."""
    out = np.array(r, dtype=float)
    for i, (v, w) in enumerate(np.asarray(command, dtype=float)):
        left, right = twist_to_wheels(v, w, RADIUS_M, SEPARATION_M)
        left, right, _ = saturate_wheels(left, right, limit_radps)
        v, w = wheels_to_twist(left, right, RADIUS_M, SEPARATION_M)
        out[3 * i : 3 * i + 3] = integrate_arc(*out[3 * i : 3 * i + 3], v * dt_s, w * dt_s)
    return out


def peak_wheel_speed(command):
    return max(
        max(abs(s) for s in twist_to_wheels(v, w, RADIUS_M, SEPARATION_M)) for v, w in command
    )


def closed_loop(controller, r0, reference, duration_s, limit_radps, cluster=TWO):
    """Run ``controller`` on the saturated plant; errors (steps, n_pose) and the infos."""
    memory = controller.initial_memory()
    r = np.array(r0, dtype=float)
    errors, infos = [], []
    for k in range(int(round(duration_s / PERIOD_S))):
        command, memory, info = controller.step(
            memory, r, reference.evaluate(k * PERIOD_S), PERIOD_S
        )
        errors.append(info["error"])
        infos.append(info)
        r = plant_step(r, command, limit_radps)
    c_d = reference.evaluate(len(errors) * PERIOD_S)[0]
    errors.append(cluster.pose_error(c_d, cluster.forward(r)))
    return np.array(errors), infos


def settling_time_s(error, band):
    """First time after which ``|error|`` stays inside ``band``."""
    outside = np.nonzero(np.abs(error) > band)[0]
    return 0.0 if outside.size == 0 else (outside[-1] + 1) * PERIOD_S


def mpc(cluster=TWO, **gains):
    gains.setdefault("max_wheel_speed_radps", LOW_LIMIT_RADPS)
    return make_mpc(MPCGains(**gains), cluster)


@functools.cache
def line_run(kind, speed_mps, duration_s=40.0):
    """Thesis line from the thesis start at the low wheel limit (cached across tests)."""
    if kind == "kinematic":
        controller = KinematicController(KinematicGains(), TWO)
    elif kind == "gains":
        controller = mpc(mode="gains", horizon=1)
    else:
        controller = mpc()
    errors, infos = closed_loop(
        controller, THESIS_START, thesis_line(speed_mps), duration_s, LOW_LIMIT_RADPS
    )
    return errors, infos


# -- settings ---------------------------------------------------------------------------
def test_defaults():
    g = MPCGains()
    assert (g.mode, g.horizon, g.dt_s, g.constraint) == ("horizon", 20, 0.1, "diamond")
    assert (g.max_wheel_speed_radps, g.wheel_radius_m, g.wheel_separation_m) == (
        15.0,
        0.028,
        0.118,
    )
    assert g.rim_speed_limit_mps == pytest.approx(0.42)
    assert g.half_separation_m == pytest.approx(0.059)
    assert g.k == (1.0, 20.0, 4.0) and g.time_limit_s is None
    with pytest.raises(AttributeError):
        g.horizon = 3


def test_default_weights_favour_the_formation_shape():
    controller = make_mpc(MPCGains(), TWO)
    # x_c, y_c: 1; Q_c: 4 * 0.25^2 (angle); d_c: 4 - the thesis's priority to the shape
    assert controller._q.tolist() == [1.0, 1.0, 0.25, 4.0]
    three = make_mpc(MPCGains(shape_priority=2.0), THREE)
    assert three._q.tolist() == [1.0, 1.0, 0.125, 0.125, 2.0, 2.0]


@pytest.mark.parametrize(
    "key, value",
    [
        ("mode", "greedy"),
        ("horizon", 0),
        ("horizon", 21),
        ("horizon", 2.5),
        ("horizon", True),
        ("dt_s", 0.0),
        ("dt_s", "fast"),
        ("max_wheel_speed_radps", -1.0),
        ("max_wheel_speed_radps", math.inf),
        ("wheel_radius_m", 0.0),
        ("wheel_separation_m", math.nan),
        ("constraint", "circle"),
        ("weights", [1.0, -1.0, 1.0, 1.0]),
        ("weights", [0.0, 0.0, 0.0, 0.0]),
        ("shape_priority", 0.0),
        ("terminal_weight", -1.0),
        ("heading_weight", -0.1),
        ("rate_weight", [1.0, 2.0, 3.0]),
        ("rate_weight", -1.0),
        ("trust_weight", "big"),
        ("k", [1.0, 2.0]),
        ("k", [1.0, -2.0, 3.0]),
        ("k_min", [20.0, 1.0, 1.0]),  # above k_max = (10, 200, 40)
        ("k_max", [1.0, 2.0, -3.0]),
        ("kinematic_weights", [1.0, 0.0, 1.0, 1.0]),
        ("min_turn_speed_mps", -0.1),
        ("max_iter", 0),
        ("max_iter", 10.5),
        ("tolerance", 0.0),
        ("time_limit_s", -0.001),
    ],
)
def test_bad_values_raise_config_error_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=r"\b%s\b" % key):
        MPCGains(**{key: value})


def test_twist_weights_take_one_number_for_both_or_a_pair():
    g = MPCGains(rate_weight=0.5, input_weight=[0.1], trust_weight=np.array([0.2, 0.02]))
    assert (g.rate_weight, g.input_weight, g.trust_weight) == ((0.5, 0.5), (0.1, 0.1), (0.2, 0.02))
    assert MPCGains().input_weight == (0.0, 0.0)


def test_cross_field_rules_name_both_keys():
    with pytest.raises(ConfigError, match="k_min and k_max .* k_min <= k_max"):
        MPCGains(k_min=[1.0, 1.0, 1.0], k_max=[2.0, 0.5, 2.0])
    with pytest.raises(ConfigError, match="k_min and k_max must have the same length"):
        MPCGains(k_min=[0.1] * 6)


def test_unknown_keys_raise_and_list_the_known_ones():
    with pytest.raises(ConfigError, match="unknown key .horizn. in mpc .known: mode, horizon"):
        MPCGains(horizn=5)
    with pytest.raises(ConfigError, match="unknown"):
        build({"kp": [1.0]}, TWO)


def test_sizes_are_checked_against_the_cluster():
    with pytest.raises(ConfigError, match="weights has 4 values"):
        make_mpc(MPCGains(weights=[1, 1, 1, 1]), THREE)
    with pytest.raises(ConfigError, match="k_min has 6 values"):
        make_mpc(MPCGains(k_min=[0.1] * 6, k_max=[9.0] * 6), THREE)


def test_build_for_the_registry():
    controller = build({"mode": "gains", "horizon": 1, "k": [0.1, 5, 0.1, 0.1, 5, 0.1]}, TWO)
    assert isinstance(controller, GainTuningMPC) and isinstance(controller, MPCController)
    assert controller.output == "twist"
    assert controller.gains.k == (0.1, 5.0, 0.1, 0.1, 5.0, 0.1)
    assert isinstance(controller.initial_memory(), MPCMemory)


def test_each_mode_is_its_own_class_and_make_mpc_picks_it():
    assert set(MODES) == {"gains", "horizon"}
    assert type(make_mpc()) is HorizonMPC
    assert type(make_mpc(MPCGains(mode="gains"), TWO)) is GainTuningMPC
    assert type(build({}, TWO)) is HorizonMPC
    assert type(build({"mode": "gains"}, THREE)) is GainTuningMPC
    # each class alone: its own mode by default, and only its own mode
    assert GainTuningMPC().gains.mode == "gains" and HorizonMPC().gains.mode == "horizon"
    with pytest.raises(ValueError, match="HorizonMPC runs mode 'horizon'.*'gains'"):
        HorizonMPC(MPCGains(mode="gains"), TWO)
    with pytest.raises(ValueError, match="GainTuningMPC runs mode 'gains'.*'horizon'"):
        GainTuningMPC(MPCGains(), TWO)
    with pytest.raises(TypeError, match="make_mpc"):
        MPCController(MPCGains(), TWO)
    with pytest.raises(TypeError, match="MPCGains"):
        make_mpc({"mode": "gains"}, TWO)


# -- the constraint set -----------------------------------------------------------------
def test_scaling_onto_the_diamond_matches_the_agents_wheel_saturation():
    controller = mpc(max_wheel_speed_radps=15.0)
    rng = np.random.default_rng(3)
    twists = rng.normal(size=(200, 2)) * [0.5, 8.0]
    scaled, over = controller._saturate(twists)
    for (v, w), (vs, ws), flag in zip(twists, scaled, over):
        left, right = twist_to_wheels(v, w, RADIUS_M, SEPARATION_M)
        left, right, saturated = saturate_wheels(left, right, 15.0)
        assert flag == saturated
        assert (vs, ws) == pytest.approx(wheels_to_twist(left, right, RADIUS_M, SEPARATION_M))


def test_ellipse_polygon_lies_inside_the_inscribed_ellipse_and_the_diamond():
    g = MPCGains(constraint="ellipse")
    controller = make_mpc(g, TWO)
    alpha, theta = g.rim_speed_limit_mps, g.half_separation_m
    a_v, a_w = alpha / math.sqrt(2), alpha / (math.sqrt(2) * theta)
    # boundary points of the imposed polygon, found by scaling rays onto it
    angles = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    rays = np.column_stack((10 * np.cos(angles), 100 * np.sin(angles)))
    boundary, _ = controller._saturate(rays)
    ellipse = (boundary[:, 0] / a_v) ** 2 + (boundary[:, 1] / a_w) ** 2
    assert np.all(ellipse <= 1.0 + 1e-12)
    assert np.min(ellipse) >= math.cos(math.pi / 16) ** 2 - 1e-12  # within ~2 % of it
    assert np.all(np.abs(boundary[:, 0]) + theta * np.abs(boundary[:, 1]) <= alpha + 1e-12)
    # erratum 5: the ellipse through the diamond's corners (b = alpha) is not admissible
    v, w = alpha / math.sqrt(2), alpha / (math.sqrt(2) * theta)  # on that ellipse
    assert abs(v) + theta * abs(w) > alpha


# -- wheel limits on every returned command ---------------------------------------------
@pytest.mark.parametrize(
    "cluster, gains",
    [
        (TWO, {}),
        (TWO, {"horizon": 5, "dt_s": None, "constraint": "ellipse"}),
        (TWO, {"mode": "gains", "horizon": 1}),
        (TWO, {"mode": "gains", "horizon": 3, "constraint": "ellipse"}),
        (THREE, {"horizon": 10}),
        (THREE, {"mode": "gains", "horizon": 1}),
    ],
    ids=[
        "two-horizon",
        "two-short-ellipse",
        "two-gains",
        "two-gains-ellipse",
        "three-horizon",
        "three-gains",
    ],
)
def test_every_command_respects_the_wheel_speed_limit(cluster, gains):
    """Closed loop with random states: every few steps the robots jump somewhere random."""
    limit = 4.0
    controller = mpc(cluster, max_wheel_speed_radps=limit, **gains)
    rng = np.random.default_rng(7)
    n = cluster.n_robots
    shape = (0.25,) if n == 2 else (math.pi / 3, 0.4, 0.4)
    references = [
        make_reference(
            {"kind": "sinusoid", "preset": "thesis_mpc", "shape": list(shape)}, 3 + len(shape)
        ),
        LineReference(origin_m=(0.0, 0.0), velocity_mps=(0.03, 0.1), shape=shape),
    ]
    memory = controller.initial_memory()
    r = np.zeros(3 * n)  # singular: replaced on the first step
    statuses = set()
    for k in range(300):
        reference = references[(k // 50) % 2]
        sample = reference.evaluate(k * PERIOD_S)
        # every 25 steps (and when the plant reached a singular formation) a random state
        # near - or far from - the reference formation
        while k % 25 == 0 or cluster.is_singular(r):
            r = cluster.inverse(np.r_[sample[0], np.zeros(n)])
            r[0::3] += rng.normal(scale=0.3, size=n)
            r[1::3] += rng.normal(scale=0.3, size=n)
            r[2::3] = rng.uniform(-math.pi, math.pi, n)
            if not cluster.is_singular(r):
                break
        command, memory, info = controller.step(memory, r, sample, PERIOD_S)
        statuses.add(info["solver_status"])
        assert peak_wheel_speed(command) <= limit * (1 + 1e-9), (k, info["solver_status"])
        assert np.abs(info["wheel_speeds_radps"]).max() <= limit * (1 + 1e-9)
        np.testing.assert_array_equal(info["command"], command)
        r = plant_step(r, command, limit)
    assert "solved" in statuses


# -- fallback ---------------------------------------------------------------------------
def _first_step(controller, reference=None, r0=THESIS_START):
    reference = thesis_line(0.1) if reference is None else reference
    return controller.step(
        controller.initial_memory(), np.array(r0), reference.evaluate(0.0), PERIOD_S
    )


def _kinematic_saturated(controller, r0, reference):
    raw, _ = KinematicController(KinematicGains(k=controller.gains.k), TWO).velocity_command(
        np.array(r0), reference.evaluate(0.0)
    )
    return raw, controller._saturate(raw)[0]


#: robots 0.5 m behind their targets, facing them: the kinematic command (k_i1 x_ie = 0.5 m/s)
#: exceeds the 0.14 m/s rim limit
BEHIND = (0.55, -0.5, H, 0.05, -0.5, H)


@pytest.mark.parametrize("mode", ["horizon", "gains"])
def test_iteration_limit_falls_back_to_the_saturated_kinematic_controller(mode):
    controller = mpc(mode=mode, max_iter=1)
    command, memory, info = _first_step(controller, r0=BEHIND)
    assert info["fallback"] is True
    assert info["solver_status"] == "maximum iterations reached"
    raw, saturated = _kinematic_saturated(controller, BEHIND, thesis_line(0.1))
    np.testing.assert_allclose(info["command_unsaturated"], raw)
    np.testing.assert_allclose(command, saturated)
    assert info["saturated"].all() and peak_wheel_speed(raw) > 3 * LOW_LIMIT_RADPS
    assert peak_wheel_speed(command) == pytest.approx(LOW_LIMIT_RADPS)
    np.testing.assert_allclose(command[:, 1] / command[:, 0], raw[:, 1] / raw[:, 0])  # curvature
    np.testing.assert_allclose(memory.command, command)


def test_time_limit_falls_back_and_says_so():
    command, _, info = _first_step(mpc(time_limit_s=1e-9))
    assert info["fallback"] is True
    assert "time limit" in info["solver_status"]
    assert peak_wheel_speed(command) <= LOW_LIMIT_RADPS * (1 + 1e-9)


@pytest.mark.parametrize("mode", ["horizon", "gains"])
def test_a_failing_solver_falls_back(mode, monkeypatch):
    controller = mpc(mode=mode)

    class Failed:
        x = y = None
        info = type("Info", (), {"status": "primal infeasible", "run_time": 1e-4, "iter": 7})()

    monkeypatch.setattr(
        controller, "_solve", lambda solver, x0, y0: (Failed(), "primal infeasible")
    )
    command, memory, info = _first_step(controller)
    assert info["fallback"] is True and info["solver_status"] == "primal infeasible"
    assert info["iterations"] == 7
    _, saturated = _kinematic_saturated(controller, THESIS_START, thesis_line(0.1))
    np.testing.assert_allclose(command, saturated)
    # the next step solves again
    monkeypatch.undo()
    _, _, info = controller.step(
        memory, np.array(THESIS_START), thesis_line(0.1).evaluate(0.05), PERIOD_S
    )
    assert info["fallback"] is False and info["solver_status"] == "solved"


def test_gains_mode_reports_an_infeasible_reference():
    """A reference faster than the rim limit leaves no admissible gains: primal infeasible."""
    fast = thesis_line(1.0)  # 1 m/s, the limit is 0.14 m/s
    c = np.r_[fast.evaluate(0.0)[0], H, H]
    r0 = TWO.inverse(c) - np.array([0.0, 0.05, 0.0, 0.0, 0.05, 0.0])  # 5 cm behind, aligned
    controller = mpc(mode="gains")
    command, _, info = _first_step(controller, fast, r0)
    assert info["fallback"] is True
    assert "infeasible" in info["solver_status"]
    assert peak_wheel_speed(command) == pytest.approx(LOW_LIMIT_RADPS)


# -- purity -----------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["horizon", "gains"])
def test_a_step_is_a_function_of_its_arguments(mode):
    controller = mpc(mode=mode)
    reference = thesis_line(0.1)
    memory = controller.initial_memory()
    r = np.array(THESIS_START)
    for k in range(5):
        _, memory, _ = controller.step(memory, r, reference.evaluate(k * PERIOD_S), PERIOD_S)
    args = (memory, r + 0.01, reference.evaluate(0.3), PERIOD_S)
    first = controller.step(*args)
    # unrelated steps in between (other states, a cold memory) must not change the answer
    controller.step(
        controller.initial_memory(),
        np.array([1.0, 2.0, 0.3, 0.2, 1.7, -2.0]),
        reference.evaluate(7.0),
        PERIOD_S,
    )
    controller.step(first[1], r - 0.02, reference.evaluate(0.35), PERIOD_S)
    second = controller.step(*args)
    np.testing.assert_array_equal(first[0], second[0])
    for key in ("command_unsaturated", "error", "predicted_cost", "iterations"):
        np.testing.assert_array_equal(first[2][key], second[2][key])
    assert first[1].command.flags.writeable is False


def test_memory_is_immutable():
    memory = MPCMemory(command=np.zeros((2, 2)), solution=np.zeros((3, 2, 2)))
    with pytest.raises(ValueError):
        memory.command[0, 0] = 1.0
    with pytest.raises(AttributeError):
        memory.command = None


def test_step_validates_its_arguments():
    controller = mpc()
    memory = controller.initial_memory()
    sample = thesis_line(0.1).evaluate(0.0)
    with pytest.raises(ValueError, match="dt_s"):
        controller.step(memory, np.array(THESIS_START), sample, 0.0)
    with pytest.raises(TypeError, match="MPCMemory"):
        controller.step(None, np.array(THESIS_START), sample, PERIOD_S)
    with pytest.raises(ValueError, match="shape"):
        controller.step(memory, np.zeros(5), sample, PERIOD_S)
    with pytest.raises(ValueError, match="reference"):
        controller.step(memory, np.array(THESIS_START), sample[0], PERIOD_S)


# -- the prediction model ---------------------------------------------------------------
def test_linearised_dynamics_match_the_nonlinear_rollout_to_second_order():
    controller = mpc(horizon=6)
    steps, n, nr, h = 6, 2, 6, 0.1
    rng = np.random.default_rng(11)
    r0 = np.array([0.2, 0.0, 1.0, 0.0, 0.1, 2.0])
    u_bar = rng.normal(size=(steps, n, 2)) * [0.1, 1.0]
    r_bar = controller._rollout(r0, u_bar, h)
    # the closed-form rollout is the midpoint rule step by step
    r = r0.copy()
    for k in range(steps):
        for i in range(n):
            v, w = u_bar[k, i]
            qm = r[3 * i + 2] + 0.5 * h * w
            r[3 * i : 3 * i + 3] += (h * v * math.cos(qm), h * v * math.sin(qm), h * w)
        np.testing.assert_allclose(r_bar[k + 1], r, atol=1e-14)
    a = controller._a_pattern.copy()
    a.data = controller._a_values(r_bar, u_bar, h)
    dyn = a.toarray()[: steps * nr]
    cq, sq, v = controller._coefficients(r_bar, u_bar, h)
    w = u_bar[..., 1]
    rhs = np.stack(
        (
            -(h * cq * v - 0.5 * h * h * v * sq * w),
            -(h * sq * v + 0.5 * h * h * v * cq * w),
            -h * w,
        ),
        axis=-1,
    ).ravel()
    for scale in (1e-2, 1e-3):
        u = u_bar + scale * rng.normal(size=u_bar.shape)
        delta = np.linalg.solve(dyn[:, : steps * nr], rhs - dyn[:, steps * nr :] @ u.ravel())
        exact = controller._rollout(r0, u, h)[1:] - r_bar[1:]
        residual = np.abs(delta.reshape(steps, nr) - exact).max()
        assert residual < 5 * scale**2, (scale, residual)


# -- closed loops -----------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["horizon", "gains"])
@pytest.mark.parametrize("speed_mps", [0.01, 0.1])
@pytest.mark.slow
def test_mpc_converges_on_the_thesis_line_under_saturation(kind, speed_mps):
    errors, infos = line_run(kind, speed_mps)
    assert np.all(np.abs(errors[-1]) < [0.005, 0.01, 0.01, 0.005]), errors[-1]
    assert settling_time_s(errors[:, 0], 0.01) < 10.0
    fallbacks = sum(info["fallback"] for info in infos)
    assert fallbacks <= 0.02 * len(infos)
    # the initial errors saturate the MPC's own commands: it uses the whole wheel range
    peak = max(np.abs(info["wheel_speeds_radps"]).max() for info in infos[:40])
    assert peak == pytest.approx(LOW_LIMIT_RADPS, rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("speed_mps", [0.01, 0.1])
def test_mpc_closes_the_x_error_faster_than_the_kinematic_controller(speed_mps):
    """Thesis §6.5: under saturation the MPC's x error converges ~50 % faster.

    Same plant, same 5 rad/s wheel limit, the same kinematic gains (1, 20, 4) in the kinematic
    controller and in the MPC's seed/fallback.  Measured (time after which |e_x| < 1 cm):
    y_c = 0.01 t: kinematic 37.7 s (37.3 s without saturation: most of it is the law's own
    slow sideways convergence, not saturation), MPC 3.4 s (horizon), 3.2 s (gains);
    y_c = 0.1 t: kinematic 10.4 s (12.0 s unsaturated), MPC 4.5 s, 4.3 s.  Asserted: the
    thesis's 50 % for both MPC modes.
    """
    kin = settling_time_s(line_run("kinematic", speed_mps)[0][:, 0], 0.01)
    horizon = settling_time_s(line_run("horizon", speed_mps)[0][:, 0], 0.01)
    gains = settling_time_s(line_run("gains", speed_mps)[0][:, 0], 0.01)
    assert horizon <= 0.5 * kin, (horizon, kin)
    assert gains <= 0.5 * kin, (gains, kin)


@pytest.mark.parametrize("speed_mps", [0.01, 0.1])
def test_mpc_settles_the_formation_before_a_well_tuned_kinematic_controller(speed_mps):
    """Against aggressive kinematic gains (2, 400, 20) - x settles in 1.5 s / 0.85 s without
    saturation - the 50 % does not hold for x: under saturation both close it in ~3.3-4.5 s.
    The MPC still settles the whole formation (every variable within 1 cm) first: measured
    3.6 s against 5.6 s (0.01 m/s) and 5.9 s against 9.0 s (0.1 m/s)."""
    controller = KinematicController(KinematicGains(k=(2.0, 400.0, 20.0)), TWO)
    kin_errors, _ = closed_loop(
        controller, THESIS_START, thesis_line(speed_mps), 20.0, LOW_LIMIT_RADPS
    )
    kin = settling_time_s(np.abs(kin_errors).max(axis=1), 0.01)
    mpc_errors, _ = line_run("horizon", speed_mps)
    assert settling_time_s(np.abs(mpc_errors).max(axis=1), 0.01) < kin


@pytest.mark.parametrize(
    "r0",
    [
        (0.2, 0.0, -H, 0.0, 0.0, -H),  # facing the wrong way
        (0.0, 0.0, H, 0.2, 0.0, H),  # swapped robots
        (-0.3, 0.4, 0.0, -0.5, 0.2, 1.0),  # offset and skewed
    ],
    ids=["wrong-way", "swapped", "offset"],
)
@pytest.mark.slow
def test_horizon_mpc_converges_from_other_starts(r0):
    errors, infos = closed_loop(mpc(), r0, thesis_line(0.1), 30.0, LOW_LIMIT_RADPS)
    assert np.all(np.abs(errors[-1]) < 0.005), errors[-1]
    assert not any(info["fallback"] for info in infos)


@pytest.mark.slow
def test_mpc_tracks_the_thesis_sinusoid_at_the_agents_wheel_limit():
    """x_cd = 10 cos(0.03 t), y_cd = 30 sin(0.01 t) needs up to ~0.4 m/s of the 0.42 m/s rim
    limit (15 rad/s); the robots start 0.5 m off, across the path.  Measured: the MPC's
    error over the second minute has an rms of ~0.1 mm, the kinematic controller's ~4 mm."""
    reference = make_reference({"kind": "sinusoid", "preset": "thesis_mpc", "shape": [0.5]}, 4)
    r0 = (10.0, 0.0, 0.0, 9.0, 0.0, 0.0)
    errors, infos = closed_loop(mpc(max_wheel_speed_radps=15.0), r0, reference, 120.0, 15.0)
    kin_errors, _ = closed_loop(
        KinematicController(KinematicGains(), TWO), r0, reference, 120.0, 15.0
    )
    late = slice(len(errors) // 2, None)
    assert np.abs(errors[late]).max() < 0.01
    rms = np.sqrt(np.mean(errors[late] ** 2))
    kin_rms = np.sqrt(np.mean(kin_errors[late] ** 2))
    assert rms < kin_rms, (rms, kin_rms)
    assert not any(info["fallback"] for info in infos)


@pytest.mark.slow
def test_horizon_mpc_catches_the_thesis_sinusoid_from_far_behind():
    """Regression: from 9.5 m behind (robots at (1, 0), (0, 0) facing +x, 12 rad/s = 0.336 m/s
    at the rim, N = 10) the horizon mode drove straight on forever - e_x reached -30 m.  Far
    from the reference the Gauss-Newton QP misses the curvature of turning away from a
    distant target (the dynamics' second-order term times the large costate), proposed a
    full turn in place, and the all-or-nothing acceptance test rejected every step, so the
    shifted straight plan never changed.  The path needs up to ~0.42 m/s: nobody catches
    it before its slow part.  Measured: |e_x|, |e_y| < 0.5 m from 113.4 s on (the kinematic
    controller under the same saturation: 110.3 s), ~0 at 120 s."""
    reference = make_reference({"kind": "sinusoid", "preset": "thesis_mpc", "shape": [0.5]}, 4)
    r0 = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    limit = 12.0
    errors, infos = closed_loop(
        mpc(horizon=10, max_wheel_speed_radps=limit), r0, reference, 120.0, limit
    )
    kin_errors, _ = closed_loop(
        KinematicController(KinematicGains(), TWO), r0, reference, 120.0, limit
    )
    assert not any(info["fallback"] for info in infos)
    assert max(peak_wheel_speed(info["command"]) for info in infos) <= limit * (1 + 1e-9)
    distance = np.hypot(errors[:, 0], errors[:, 1])
    kin_distance = np.hypot(kin_errors[:, 0], kin_errors[:, 1])
    assert distance.max() <= 9.5 + 1e-6  # bounded: never farther than at the start
    assert np.all(np.abs(errors[-1, :2]) < 0.05), errors[-1]
    # converging: inside 0.5 m over the last 5 s, and shrinking
    last = int(round(5.0 / PERIOD_S))
    assert distance[-last:].max() < 0.5
    assert distance[-1] < 0.1 * distance[-last]
    # no worse than the kinematic controller by more than a small margin
    kin_settle = settling_time_s(kin_distance, 0.5)
    assert settling_time_s(distance, 0.5) <= kin_settle + 5.0, kin_settle
    assert distance[-1] <= kin_distance[-1] + 0.01
    # the QP's steps (whole or shortened by the line search) are taken, not all rejected (a
    # step that does not improve a plan that is already the optimum is rejected: ~36 % taken)
    assert sum(info["step_accepted"] for info in infos) > 0.25 * len(infos)


@pytest.mark.parametrize("gains", [{}, {"mode": "gains", "horizon": 1}], ids=["horizon", "gains"])
@pytest.mark.slow
def test_three_robots_converge(gains):
    reference = LineReference(
        origin_m=(0.0, 0.0), velocity_mps=(0.0, 0.05), heading_rad=H, shape=(math.pi / 3, 0.4, 0.4)
    )
    r0 = (0.1, 0.1, 1.0, -0.3, -0.1, H, 0.25, -0.2, 2.0)
    errors, infos = closed_loop(mpc(THREE, **gains), r0, reference, 30.0, LOW_LIMIT_RADPS, THREE)
    assert np.all(np.abs(errors[-1]) < 0.01), errors[-1]
    assert sum(info["fallback"] for info in infos) <= 0.02 * len(infos)


# -- info -------------------------------------------------------------------------------
def test_info_of_the_horizon_mode():
    _, infos = line_run("horizon", 0.1)
    info = infos[10]
    for key in (
        "cluster",
        "error",
        "solver_status",
        "solve_time_s",
        "fallback",
        "predicted_cost",
        "command_unsaturated",
        "command",
        "saturated",
        "wheel_speeds_radps",
        "plan",
        "nominal",
        "nominal_cost",
        "step_accepted",
        "step_size",
        "iterations",
    ):
        assert key in info, key
    assert info["mode"] == "horizon" and info["fallback"] is False
    assert info["plan"].shape == (20, 2, 2)
    assert info["nominal"] in ("kinematic", "shifted")
    assert info["predicted_cost"] <= info["nominal_cost"]
    assert info["solve_time_s"] > 0.0
    np.testing.assert_allclose(info["wheel_speeds_radps"], wheel_speeds_radps(info["command"]))
    assert sum(i["step_accepted"] for i in infos) > 0.9 * len(infos)


def test_info_of_the_gains_mode_has_the_chosen_gains_within_bounds():
    _, infos = line_run("gains", 0.01)
    lo, hi = np.array(MPCGains().k_min), np.array(MPCGains().k_max)
    for info in infos:
        assert info["gains"].shape == (2, 3)
        assert np.all(info["gains"] >= lo - 1e-12) and np.all(info["gains"] <= hi + 1e-12)
        assert math.isfinite(info["predicted_cost"]) or info["fallback"]
    # under saturation the gains actually move away from the nominal (1, 20, 4)
    chosen = np.array([info["gains"] for info in infos[:40] if not info["fallback"]])
    assert np.ptp(chosen[:, :, 0]) > 0.5
