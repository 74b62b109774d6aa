"""The simulated EV3 robot (sim/plant.py): integrator, body, motor, gear play, sensors.

Every expected value is derived from the model in the module docstring of sim/plant.py,
never read back from a run: the RK4 integration against scipy's DOP853 on the same
right-hand side, the wheel-space equations against an independent numpy construction of
``H_w``, ``E_w`` and ``K`` (and against coordinator.dynamics.robot_accelerations), the
non-holonomic constraint, first-order motor responses (loaded time constants and top
speeds), the free flight through the gear play, braking, quantised sensors, slip and
heterogeneous motors, and the parameter validation.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agents.odometry import arc_step
from coordinator.dynamics import RobotParams, robot_accelerations
from protocol.errors import ConfigError
from protocol.mathutil import integrate_arc
from sim.plant import NX, STATE_NAMES, PlantParams, RobotPlant, plant_rhs

DEG = math.pi / 180.0
DT = 0.001  # default physics step (1000 Hz)


# -- helpers ---------------------------------------------------------------------------------
def rigid(**overrides):
    """Plant parameters without gear play (both gears always in contact (1, 1))."""
    return PlantParams(backlash_rad=0.0, **overrides)


def forward_inertia(p):
    """Body inertia per wheel when both wheels turn alike, ``h11 + h12 = m rho^2 / 2``."""
    return p.mass_kg * p.wheel_radius_m**2 / 2.0


def spin_inertia(p):
    """Body inertia per wheel when the wheels turn opposite, ``h11 - h12 = 2 I' rho^2 / b^2``."""
    i_axle = p.inertia_kgm2 + p.mass_kg * p.com_offset_m**2
    return 2.0 * i_axle * p.wheel_radius_m**2 / p.wheel_separation_m**2


def top_speed(p, duty_pct, scale=1.0):
    """Steady loaded wheel speed: ``scale * stall * duty - friction - rolling = damping * w``."""
    drive = scale * p.stall_torque_nm * duty_pct / 100.0
    return (drive - p.friction_nm - p.rolling_resistance_nm) / p.damping_nms


def drive(plant, duty, duration_s, sample=None):
    """Apply ``duty`` and advance in 1 ms slices for ``duration_s``; ``sample(plant)`` each."""
    plant.set_duty(*duty)
    start = plant.steps
    n = int(round(duration_s / plant.dt_s))
    for k in range(1, n + 1):
        plant.advance_to((start + k) * plant.dt_s)
        if sample is not None:
            sample(plant)


def record(plant, duty, duration_s):
    """Like :func:`drive`, returning (state, contact, encoders) copies after each step."""
    out = []
    drive(
        plant,
        duty,
        duration_s,
        lambda pl: out.append((list(pl.x), tuple(pl.contact), pl.encoders())),
    )
    return out


def ivp_piecewise(params, segments, contact=(1, 1)):
    """Integrate ``plant_rhs`` from rest with DOP853 over ``segments`` of (duty, duration)."""
    x = np.zeros(NX)
    for duty, duration in segments:
        sol = solve_ivp(
            lambda t, y, u=duty: plant_rhs(t, y, u, params, contact),
            (0.0, duration),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=1e-12,
        )
        assert sol.success
        x = sol.y[:, -1]
    return x


def plant_piecewise(params, segments):
    """The same segments on a RobotPlant, advanced with advance_to (fast path when engaged)."""
    plant = RobotPlant(params)
    t = 0.0
    for duty, duration in segments:
        plant.set_duty(*duty)
        t += duration
        plant.advance_to(t)
    return np.array(plant.x)


def crossing_time(times, values, level):
    """First time ``values`` reaches ``level`` (linear interpolation between samples)."""
    for k in range(1, len(values)):
        if values[k] >= level > values[k - 1]:
            frac = (level - values[k - 1]) / (values[k] - values[k - 1])
            return times[k - 1] + frac * (times[k] - times[k - 1])
    raise AssertionError("level %r never reached" % (level,))


def wheel_space_model(p, x, u, contact, external=(0.0, 0.0, 0.0, 0.0)):
    """Independent numpy construction of the wheel accelerations (module docstring model).

    ``(K^T diag(m, I + m d^2) K + J_engaged) omega_dot = tau - E_w + K^T [F, T]`` with
    ``E_w = K^T [-m d w^2, m d v w]``; returns (omega_dot, motor accelerations, tau, K).
    """
    rho = p.wheel_radius_m
    radii = np.array([rho * (1.0 - p.left_slip), rho * (1.0 - p.right_slip)])
    b = p.wheel_separation_m
    m, d = p.mass_kg, p.com_offset_m
    K = np.array([[radii[0] / 2.0, radii[1] / 2.0], [-radii[0] / b, radii[1] / b]])
    H = K.T @ np.diag([m, p.inertia_kgm2 + m * d * d]) @ K
    omega = np.array([x[3], x[4]])
    motor = np.array([x[7], x[8]])
    v, w = K @ omega
    jm = p.time_constant_s * p.stall_torque_nm / p.no_load_speed_radps
    scale = np.array([p.left_torque_scale, p.right_torque_scale])
    s = p.friction_smoothing_radps
    q = x[2]
    force = external[0] + external[1] * math.cos(q) + external[2] * math.sin(q)
    generalised = K.T @ np.array([force, external[3]]) - K.T @ np.array(
        [-m * d * w * w, m * d * v * w]
    )
    generalised -= p.rolling_resistance_nm * np.tanh(omega / s)
    tau = np.zeros(2)
    motor_acc = np.zeros(2)
    inertia = H.copy()
    for i in (0, 1):
        damping = p.damping_nms if u[i] != 0.0 else jm / p.brake_time_constant_s
        drive_i = scale[i] * p.stall_torque_nm * u[i] / 100.0
        if contact[i]:
            tau[i] = drive_i - damping * omega[i] - p.friction_nm * math.tanh(omega[i] / s)
            inertia[i, i] += jm
        else:
            motor_acc[i] = (
                drive_i - damping * motor[i] - p.friction_nm * math.tanh(motor[i] / s)
            ) / jm
    omega_dot = np.linalg.solve(inertia, tau + generalised)
    for i in (0, 1):
        if contact[i]:
            motor_acc[i] = omega_dot[i]
    return omega_dot, motor_acc, tau, K


def random_state(rng):
    x = np.zeros(NX)
    x[0:3] = rng.uniform(-2.0, 2.0, 3)
    x[3:5] = rng.uniform(-16.0, 16.0, 2)
    x[5:7] = rng.uniform(-50.0, 50.0, 2)
    x[7:9] = rng.uniform(-16.0, 16.0, 2)
    x[9:11] = rng.uniform(-0.02, 0.02, 2)
    return x


HETERO = PlantParams(
    com_offset_m=0.03,
    left_slip=0.05,
    right_slip=0.12,
    left_torque_scale=0.9,
    right_torque_scale=1.1,
    friction_smoothing_radps=0.5,
)


# -- 1. the integrator -----------------------------------------------------------------------
SEGMENTS = [((60.0, 80.0), 0.5), ((-30.0, 50.0), 0.5)]  # the left wheel reverses


def test_state_layout():
    """Eleven states: pose, wheel speeds, wheel angles, motor speeds, gaps."""
    assert NX == 11 == len(STATE_NAMES)
    assert STATE_NAMES[:3] == ("x_m", "y_m", "theta_rad")


def test_rk4_matches_dop853_and_converges_at_fourth_order():
    """With the friction band resolved by the step (tanh width 1 rad/s, accelerations of
    ~200 rad/s^2 cross it in ~5 ms) the fixed-step RK4 of advance_to matches DOP853 on the
    same right-hand side to 1e-7 over a run with a wheel reversal, and halving the step
    divides the error by ~16 (classical RK4 is fourth order)."""
    errors = []
    for rate in (1000.0, 2000.0):
        p = rigid(friction_smoothing_radps=1.0, com_offset_m=0.02, physics_rate_hz=rate)
        reference = ivp_piecewise(p, SEGMENTS)
        got = plant_piecewise(p, SEGMENTS)
        errors.append(np.abs(got - reference))
    coarse, fine = errors
    assert coarse.max() < 1e-7
    assert reference[3] < 0.0 < reference[4]  # the left wheel did reverse
    assert coarse[:7].max() / fine[:7].max() > 10.0


def test_rk4_with_default_friction_band_is_accurate_below_sensor_resolution():
    """With the default 0.05 rad/s friction band the 1 ms step does not resolve the tanh at a
    zero crossing (start from rest, reversal), so the fourth-order bound does not apply there;
    the speeds still match DOP853 to 1e-7 rad/s (the error decays with the motor time
    constant) and the angles and pose stay within 1 % of one encoder count (1 degree)."""
    p = rigid()
    reference = ivp_piecewise(p, SEGMENTS)
    got = plant_piecewise(p, SEGMENTS)
    err = np.abs(got - reference)
    count = p.encoder_resolution_rad
    assert err[3:5].max() < 1e-7
    assert err[7:9].max() < 1e-7
    assert err[5:7].max() < 0.01 * count
    assert err[2] < 0.01 * count
    assert err[0:2].max() < 0.01 * count * p.wheel_radius_m * 2.0
    assert np.all(err[9:11] == 0.0)  # rigid: no gap, ever


@pytest.mark.parametrize("backlash_deg", [0.0, 3.0])
def test_fast_path_and_general_step_agree(backlash_deg):
    """advance_to (unrolled fast path while both gears are engaged) and repeated step()
    (general plant_rhs path) give the same trajectory and the same contact history, with
    and without gear play, over forward driving and a reversal."""
    p = PlantParams(backlash_rad=backlash_deg * DEG, com_offset_m=0.02)
    fast, general = RobotPlant(p, pose=(0.3, -0.2, 0.7)), RobotPlant(p, pose=(0.3, -0.2, 0.7))
    for duty, duration in [((60.0, 80.0), 0.4), ((-30.0, 50.0), 0.4), ((0.0, 20.0), 0.2)]:
        fast.set_duty(*duty)
        general.set_duty(*duty)
        for _ in range(int(round(duration / DT))):
            fast.advance_to(fast.t_s + DT)
            general.step()
            assert fast.contact == general.contact
            assert fast.steps == general.steps
        assert np.abs(np.array(fast.x) - np.array(general.x)).max() < 1e-12
    assert fast.t_s == general.t_s


def count_general_steps(plant):
    """Wrap the plant's step() (the general path) to count how often advance_to falls back."""
    calls = [0]
    general = plant.step

    def counting():
        calls[0] += 1
        general()

    plant.step = counting
    return calls


@pytest.mark.parametrize("backlash_deg", [0.0, 3.0])
def test_engaged_gears_take_the_fast_path_in_both_directions(backlash_deg):
    """advance_to's docstring: every step with both gears engaged, the robot free and no
    window edge due takes the unrolled fast path.  Driving backwards (and decelerating) the
    motor transmits a negative torque; with play the gears are then engaged on -h and the
    fast path applies; a rigid plant (backlash 0) never separates (step() does not even
    check), so it must not leave the fast path either.  With play only the steps inside the
    play (a few tens per reversal) may take step()."""
    p = PlantParams(backlash_rad=backlash_deg * DEG)
    plant = RobotPlant(p)
    calls = count_general_steps(plant)
    plant.set_duty(-60.0, -60.0)
    plant.advance_to(0.5)
    plant.set_duty(40.0, 90.0)
    plant.advance_to(1.0)
    assert plant.steps == 1000
    allowed = 0 if backlash_deg == 0.0 else 150
    assert calls[0] <= allowed


def test_advance_to_takes_whole_steps_to_the_nearest_step():
    """advance_to integrates whole 1 ms steps up to the step nearest to the target time and
    never goes backwards."""
    plant = RobotPlant(rigid())
    plant.set_duty(50.0, 50.0)
    assert plant.advance_to(0.0104) == 10
    assert plant.advance_to(0.0106) == 1
    assert plant.t_s == pytest.approx(0.011)
    before = list(plant.x)
    assert plant.advance_to(0.005) == 0
    assert plant.x == before


# -- 2. wheel-space dynamics -----------------------------------------------------------------
CONTACTS = [(1, 1), (-1, 1), (1, -1), (0, 1), (1, 0), (0, 0), (-1, -1)]


@pytest.mark.parametrize("contact", CONTACTS)
def test_rhs_matches_independent_wheel_space_model(contact):
    """plant_rhs against an independent numpy construction of
    (K^T diag(m, I + m d^2) K + J_engaged) omega_dot = tau - E_w + K^T [F, T], with a nonzero
    centre-of-mass offset (Coriolis term), slip, unequal motors, external loads, braking
    (zero duty) and every contact combination (a free motor accelerates on its own)."""
    rng = np.random.default_rng(sum((c + 2) * 3**i for i, c in enumerate(contact)))
    for _ in range(20):
        x = random_state(rng)
        u = (float(rng.choice([0.0, 37.0, -81.0])), float(rng.uniform(-100.0, 100.0)))
        ext = tuple(float(e) for e in rng.uniform(-1.0, 1.0, 4))
        got = plant_rhs(0.0, list(x), u, HETERO, contact, ext)
        omega_dot, motor_acc, _, K = wheel_space_model(HETERO, x, u, contact, ext)
        v, w = K @ x[3:5]
        expected = np.concatenate(
            [
                [v * math.cos(x[2]), v * math.sin(x[2]), w],
                omega_dot,
                x[3:5],
                motor_acc,
                [0.0 if contact[i] else x[7 + i] - x[3 + i] for i in (0, 1)],
            ]
        )
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_rhs_body_accelerations_match_reduced_model():
    """With both gears engaged the body accelerations K omega_dot equal
    coordinator.dynamics.robot_accelerations for the wheel torques the body receives: the
    motor torque minus what accelerates the rotor, ``tau - J_m omega_dot`` (plus the
    generalised external force), including the Coriolis terms of an offset centre of mass."""
    p = PlantParams(com_offset_m=-0.025, friction_smoothing_radps=0.5)
    rng = np.random.default_rng(7)
    for _ in range(50):
        x = random_state(rng)
        u = (float(rng.uniform(-100.0, 100.0)), float(rng.uniform(-100.0, 100.0)))
        ext = (float(rng.uniform(-1.0, 1.0)), 0.0, 0.0, float(rng.uniform(-0.1, 0.1)))
        k = plant_rhs(0.0, list(x), u, p, (1, 1), ext)
        _, _, tau, K = wheel_space_model(p, x, u, (1, 1), ext)
        jm = p.rotor_inertia_kgm2
        roll = p.rolling_resistance_nm * np.tanh(x[3:5] / p.friction_smoothing_radps)
        on_body = tau - jm * np.array(k[3:5]) - roll + K.T @ np.array([ext[0], ext[3]])
        v, w = K @ x[3:5]
        expected = robot_accelerations(v, w, on_body[0], on_body[1], p.body)
        got = K @ np.array(k[3:5])
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_negligible_rotor_inertia_gives_the_reduced_model_directly():
    """With a tiny motor time constant (rotor inertia ~1e-5 of the body's) the body
    accelerations equal robot_accelerations for the bare motor torques."""
    p = PlantParams(
        com_offset_m=0.02,
        time_constant_s=1e-8,
        brake_time_constant_s=1e-9,
        rolling_resistance_nm=0.0,
    )
    assert p.rotor_inertia_kgm2 < 1e-5 * forward_inertia(p)
    x = [0.1, 0.2, 0.3, 5.0, 9.0, 0.0, 0.0, 5.0, 9.0, 0.0, 0.0]
    for u in [(70.0, 20.0), (-40.0, 90.0), (0.0, 30.0)]:
        k = plant_rhs(0.0, x, u, p)
        _, _, tau, K = wheel_space_model(p, np.array(x), u, (1, 1))
        v, w = K @ np.array(x[3:5])
        expected = robot_accelerations(v, w, tau[0], tau[1], p.body)
        np.testing.assert_allclose(K @ np.array(k[3:5]), expected, rtol=1e-4)


def test_body_params_are_the_plant_params():
    """PlantParams.body carries the rigid-body numbers to coordinator.dynamics."""
    p = PlantParams(mass_kg=0.7, inertia_kgm2=0.003, com_offset_m=-0.01)
    assert p.body == RobotParams(0.7, 0.003, -0.01, 0.028, 0.118)


# -- 3. the non-holonomic constraint ---------------------------------------------------------
TURNING = [((90.0, 40.0), 0.4), ((-20.0, 70.0), 0.4), ((60.0, 60.0), 0.2)]


def turning_run(params, pose=(0.4, -0.3, 2.5)):
    plant = RobotPlant(params, pose=pose)
    samples = [list(plant.x)]
    for duty, duration in TURNING:
        drive(plant, duty, duration, lambda pl: samples.append(list(pl.x)))
    return plant, np.array(samples)


@pytest.mark.parametrize("backlash_deg", [0.0, 3.0])
def test_no_lateral_velocity_while_turning(backlash_deg):
    """The axle midpoint moves along its heading: between consecutive 1 ms samples the chord
    (which for a circular arc lies along the mid-step heading) has no lateral component, to
    the accuracy of the constant-curvature approximation over one step (10 um/s, against
    forward speeds up to 0.4 m/s; a lateral slip would show at the m/s scale)."""
    _, s = turning_run(PlantParams(backlash_rad=backlash_deg * DEG, com_offset_m=0.02))
    dx, dy = np.diff(s[:, 0]), np.diff(s[:, 1])
    mid = 0.5 * (s[1:, 2] + s[:-1, 2])
    lateral = (-np.sin(mid) * dx + np.cos(mid) * dy) / DT
    forward = (np.cos(mid) * dx + np.sin(mid) * dy) / DT
    assert np.abs(forward).max() > 0.2  # it did drive (up to ~0.4 m/s)
    assert np.abs(np.diff(s[:, 2])).max() / DT > 1.0  # and turn
    assert np.abs(lateral).max() < 1e-5


def test_pose_is_arc_integration_of_wheel_angles():
    """Without slip the ground-truth pose equals the exact arc integration
    (agents.odometry) of the true wheel angles x[5], x[6] with the wheel radius."""
    p = rigid(com_offset_m=0.02)
    plant, s = turning_run(p)
    x, y, q = s[0, :3]
    for k in range(1, len(s)):
        ds, dq = arc_step(
            s[k, 5] - s[k - 1, 5], s[k, 6] - s[k - 1, 6], p.wheel_radius_m, p.wheel_separation_m
        )
        x, y, q = integrate_arc(x, y, q, ds, dq)
    assert math.hypot(plant.pose[0] - s[0, 0], plant.pose[1] - s[0, 1]) > 0.1
    assert (x, y) == pytest.approx(plant.pose[:2], abs=1e-6)
    assert math.remainder(q - plant.pose[2], 2.0 * math.pi) == pytest.approx(0.0, abs=1e-6)


# -- 4. step response: loaded time constants and top speed ------------------------------------
def test_top_speed_is_the_ev3_loaded_speed():
    """Top speed at 100 %: (stall - friction - rolling) / damping, within the EV3 large
    motor's 15.7-16.5 rad/s; the plant settles there (1.5 s >> the 58 ms time constant)."""
    p = rigid()
    expected = (0.4 - 0.02 - 0.004) / (0.4 / 17.0)
    assert top_speed(p, 100.0) == pytest.approx(expected)
    assert 15.7 <= expected <= 16.5
    plant = RobotPlant(p)
    drive(plant, (100.0, 100.0), 1.5)
    assert plant.x[3] == pytest.approx(expected, abs=1e-6)
    assert plant.x[4] == pytest.approx(expected, abs=1e-6)
    assert plant.twist[0] == pytest.approx(expected * p.wheel_radius_m, abs=1e-7)


@pytest.mark.parametrize(
    "mode,params",
    [
        ("forward", rigid()),
        ("spin", rigid()),
        ("forward", rigid(mass_kg=2.0, com_offset_m=0.03)),
        ("spin", rigid(inertia_kgm2=0.01)),  # d = 0: no Coriolis coupling
        ("free", rigid(mass_kg=1e-7, inertia_kgm2=1e-10)),
    ],
)
def test_step_response_time_constant(mode, params):
    """From rest at +-100 % the wheel speed is first order with the loaded time constant
    (J_m + J_body) / damping, J_body the body inertia per wheel of the mode (forward:
    m rho^2 / 2; spin: 2 (I + m d^2) rho^2 / b^2; a near-massless body: the free-shaft
    time_constant_s), and reaches 63.2 % of the top speed at that time (Coulomb friction
    only shifts the final value)."""
    p = params
    sign = -1.0 if mode == "spin" else 1.0
    j_body = {"forward": forward_inertia(p), "spin": spin_inertia(p), "free": 0.0}[mode]
    tau = (p.rotor_inertia_kgm2 + j_body) / p.damping_nms
    if mode == "free":
        assert tau == pytest.approx(p.time_constant_s, rel=1e-4)
    plant = RobotPlant(p)
    times, speeds = [0.0], [0.0]

    def sample(pl):
        times.append(pl.t_s)
        speeds.append(pl.x[4])
        assert pl.x[3] == pytest.approx(sign * pl.x[4], abs=1e-9)  # stays in the mode

    drive(plant, (sign * 100.0, 100.0), 6.0 * tau, sample)
    final = top_speed(p, 100.0)
    assert crossing_time(times, speeds, (1.0 - math.exp(-1.0)) * final) == pytest.approx(
        tau, rel=0.01
    )
    assert speeds[-1] == pytest.approx(final * (1.0 - math.exp(-6.0)), rel=1e-3)


# -- 5. gear play on a reversal ---------------------------------------------------------------
def free_flight_time(p, speed):
    """Time the motor needs to cross the play after a reversal to -30 %, from independent
    ODEs: motor alone ``J_m w_m' = -0.3 stall - damping w_m - friction tanh(w_m / s)``, the
    coasting wheel ``w' = -rolling / (m rho^2 / 2)`` (both wheels free, symmetric), the gap
    closing from +h to -h at rate ``w_m - w``."""
    jm, s = p.rotor_inertia_kgm2, p.friction_smoothing_radps

    def rhs(t, y):
        wm, ww, _ = y
        dwm = -0.3 * p.stall_torque_nm - p.damping_nms * wm - p.friction_nm * math.tanh(wm / s)
        return [dwm / jm, -p.rolling_resistance_nm / forward_inertia(p), wm - ww]

    def closed(t, y):
        return y[2] + 0.5 * p.backlash_rad

    closed.terminal = True
    sol = solve_ivp(
        rhs, (0.0, 1.0), [speed, speed, 0.5 * p.backlash_rad], events=closed, rtol=1e-10, atol=1e-12
    )
    return sol.t_events[0][0]


def collapse(seq):
    out = []
    for item in seq:
        if not out or out[-1] != item:
            out.append(item)
    return out


def test_reversal_crosses_the_play():
    """Forward at 30 % until steady (gears engaged on +h), then -30 %: each gear separates,
    the motor turns back through the whole play (3 degrees relative to the wheel, seen by
    the encoder) while the wheel only coasts (its deceleration is rolling resistance on the
    body inertia alone), then engages on -h (contact 1 -> 0 -> -1) and the robot settles
    at the reverse top speed."""
    p = PlantParams()
    h = 0.5 * p.backlash_rad
    plant = RobotPlant(p)
    drive(plant, (30.0, 30.0), 0.6)
    speed = top_speed(p, 30.0)
    assert plant.contact == [1, 1]
    assert (plant.x[9], plant.x[10]) == (h, h)
    assert plant.x[3] == pytest.approx(speed, rel=1e-4)
    w0, wheel0, motor0, enc0 = plant.x[3], plant.x[5], plant.motor_angles()[0], plant.encoders()[0]
    contact_before = tuple(plant.contact)

    rec = record(plant, (-30.0, -30.0), 0.6)
    for i in (0, 1):
        assert collapse([contact_before[i]] + [r[1][i] for r in rec]) == [1, 0, -1]
    free = [k for k, r in enumerate(rec) if r[1] == (0, 0)]
    # the gears let go at the start of the first step with the new duty, both at once
    assert free == list(range(len(free))) and len(free) > 3
    impact = len(free)  # the step whose end closes the play
    assert rec[impact][1] == (-1, -1)
    # coasting: per free step the wheel loses rolling / (m rho^2 / 2) * dt
    coast = -p.rolling_resistance_nm / forward_inertia(p) * DT
    speeds = [w0] + [rec[k][0][3] for k in free]
    np.testing.assert_allclose(np.diff(speeds), coast, rtol=1e-9)
    # the flight takes as long as the independent free-flight ODEs say (to the step)
    assert len(free) + 1 == math.ceil(free_flight_time(p, w0) / DT)
    x, _, enc = rec[impact]
    wheel_moved = x[5] - wheel0
    motor_moved = (x[5] + x[9]) - motor0
    assert wheel_moved > 0.05  # still rolling forward while the motor crosses the play
    assert motor_moved - wheel_moved == pytest.approx(-p.backlash_rad, abs=1e-12)
    # the encoder sees the same 3 degrees, to one count
    assert -4.0 * DEG < enc[0] - enc0 - wheel_moved < -2.0 * DEG
    # reverse top speed, still engaged on -h
    assert plant.contact == [-1, -1]
    assert (plant.x[9], plant.x[10]) == (-h, -h)
    assert plant.x[3] == pytest.approx(-speed, rel=1e-3)


def test_reversal_without_play_decelerates_at_once():
    """With backlash_rad = 0 the motor never lets go of the wheel: the encoder is the wheel
    angle at every step, the contact stays (1, 1), and the first step after the reversal
    decelerates the wheel at (0.3 stall + damping w + friction + rolling) / (J_m + m rho^2/2),
    ~8x harder than the coasting of the play case."""
    p = rigid()
    plant = RobotPlant(p)
    drive(plant, (30.0, 30.0), 0.6)
    w0 = plant.x[3]
    rec = record(plant, (-30.0, -30.0), 0.3)
    for x, contact, _ in rec:
        assert contact == (1, 1)
        assert (x[9], x[10]) == (0.0, 0.0)
    load = 0.3 * p.stall_torque_nm + p.damping_nms * w0 + p.friction_nm + p.rolling_resistance_nm
    expected = -load / (p.rotor_inertia_kgm2 + forward_inertia(p)) * DT
    first = rec[0][0][3] - w0
    assert first == pytest.approx(expected, rel=0.02)
    coast = p.rolling_resistance_nm / forward_inertia(p) * DT
    assert -first > 5.0 * coast
    assert plant.motor_angles() == (plant.x[5], plant.x[6])


def test_start_from_rest_crosses_half_the_play():
    """A plant with play starts with the motors in the middle of it (contact 0, gap 0): at
    100 % the encoder runs h ahead of the wheel, which stays exactly still until the motors
    engage on +h with a plastic impact (the wheel then jumps to a shared speed)."""
    p = PlantParams()
    h = 0.5 * p.backlash_rad
    plant = RobotPlant(p)
    assert plant.contact == [0, 0] and plant.x[9:11] == [0.0, 0.0]
    rec = record(plant, (100.0, 100.0), 0.05)
    free = [k for k, r in enumerate(rec) if r[1] == (0, 0)]
    assert free and free == list(range(len(free)))
    for k in free:
        assert rec[k][0][3] == 0.0 and rec[k][0][5] == 0.0  # tanh(0) = 0: no rolling force
    x, contact, _ = rec[len(free)]
    assert contact == (1, 1)
    assert x[9] == h and x[10] == h
    assert 0.0 < x[3] == x[7] and x[3] == pytest.approx(x[4], abs=1e-12)


def test_plastic_impact_conserves_generalised_momentum():
    """White-box check of RobotPlant._impact: when a free motor reaches a contact side, the
    generalised momentum H_w omega + J_m (motor speeds of the engaged gears) is conserved
    and every engaged motor turns with its wheel afterwards."""
    p = PlantParams(com_offset_m=0.02, left_slip=0.05)
    plant = RobotPlant(p)
    jm = p.rotor_inertia_kgm2
    x = np.zeros(NX)
    x[3:5] = (2.0, 5.0)
    x[7:9] = (9.0, 5.0)  # left motor arrives faster; right already engaged
    _, _, _, K = wheel_space_model(p, x, (0.0, 0.0), (1, 1))
    H = K.T @ np.diag([p.mass_kg, p.inertia_kgm2 + p.mass_kg * p.com_offset_m**2]) @ K
    before = H @ x[3:5] + jm * x[7:9]
    plant.x = list(x)
    plant.contact = [1, 1]
    plant._impact(0)
    after_x = np.array(plant.x)
    after = H @ after_x[3:5] + jm * after_x[7:9]
    np.testing.assert_allclose(after, before, rtol=1e-12)
    assert plant.x[7] == plant.x[3] and plant.x[8] == plant.x[4]
    assert 2.0 < plant.x[3] < 9.0


# -- 6. braking at zero duty ------------------------------------------------------------------
def coast_down(params, duration_s):
    plant = RobotPlant(params)
    drive(plant, (100.0, 100.0), 1.0)
    w0 = plant.x[3]
    drive(plant, (0.0, 0.0), duration_s)
    return w0, plant


@pytest.mark.parametrize("backlash_deg", [0.0, 3.0])
def test_zero_duty_brakes(backlash_deg):
    """At zero duty the driver brakes: damping J_m / brake_time_constant_s (10x the back-EMF),
    so from top speed the wheel is below 2 % within 5 brake time constants
    (J_m + m rho^2/2) / brake_damping (10 with play: the motor first brakes alone through the
    play, then the impact hands the wheel to it)."""
    p = PlantParams(backlash_rad=backlash_deg * DEG)
    tb = (p.rotor_inertia_kgm2 + forward_inertia(p)) / p.brake_damping_nms
    assert p.brake_damping_nms == pytest.approx(10.0 * p.damping_nms)
    w0, plant = coast_down(p, (10.0 if backlash_deg else 5.0) * tb)
    assert w0 > 15.7
    assert abs(plant.x[3]) < 0.02 * w0 and abs(plant.x[4]) < 0.02 * w0


def test_without_extra_brake_zero_duty_only_coasts_on_the_back_emf():
    """With brake_time_constant_s == time_constant_s zero duty is plain back-EMF damping:
    after the same 5 brake time constants the wheel follows the first-order coast-down
    (w0 + F/D) exp(-t/tau) - F/D (F = friction + rolling, tau = (J_m + m rho^2/2)/D) and
    still turns at more than half its top speed."""
    p = rigid(brake_time_constant_s=0.05)
    q = rigid()
    t = 5.0 * (q.rotor_inertia_kgm2 + forward_inertia(q)) / q.brake_damping_nms
    w0, plant = coast_down(p, t)
    tau = (p.rotor_inertia_kgm2 + forward_inertia(p)) / p.damping_nms
    shift = (p.friction_nm + p.rolling_resistance_nm) / p.damping_nms
    expected = (w0 + shift) * math.exp(-t / tau) - shift
    assert plant.x[3] == pytest.approx(expected, rel=0.01)
    assert plant.x[3] > 0.5 * w0


def test_one_percent_duty_does_not_brake():
    """The brake engages only at exactly zero duty: 1 % duty coasts on the back-EMF (and so
    is far from stopped after the 5 brake time constants that stop a braked wheel)."""
    p = rigid()
    plant = RobotPlant(p)
    drive(plant, (100.0, 100.0), 1.0)
    w0 = plant.x[3]
    tb = (p.rotor_inertia_kgm2 + forward_inertia(p)) / p.brake_damping_nms
    drive(plant, (1.0, 1.0), 5.0 * tb)
    assert plant.x[3] > 0.4 * w0


# -- 7. sensors and duty rounding -------------------------------------------------------------
def test_encoders_are_floored_whole_degrees():
    """Encoder readings are integer multiples of 1 degree, the floor of the motor-side angle
    (also for negative angles), and follow motor_angles = wheel angle + gap."""
    plant = RobotPlant(PlantParams())
    seen = []

    def sample(pl):
        enc = pl.encoders()
        true = pl.motor_angles()
        assert true == (pl.x[5] + pl.x[9], pl.x[6] + pl.x[10])
        for reading, angle in zip(enc, true):
            counts = reading / DEG
            assert counts == pytest.approx(round(counts), abs=1e-9)
            assert reading <= angle + 1e-9 and angle < reading + DEG
            seen.append(round(counts))

    drive(plant, (40.0, -60.0), 0.3, sample)
    assert min(seen) < -10 and max(seen) > 10  # both signs covered


def test_speed_readings_are_quantised_motor_speeds():
    """Speed readings are multiples of speed_resolution_radps (1 degree/s), within half a
    count of the motor speed (wheel speed when engaged, motor speed inside the play)."""
    p = PlantParams()
    plant = RobotPlant(p)

    def sample(pl):
        for i, reading in enumerate(pl.speeds()):
            counts = reading / p.speed_resolution_radps
            assert counts == pytest.approx(round(counts), abs=1e-9)
            true = pl.x[3 + i] if pl.contact[i] else pl.x[7 + i]
            assert abs(reading - true) <= 0.5 * p.speed_resolution_radps + 1e-12

    drive(plant, (70.0, -30.0), 0.2, sample)
    drive(plant, (-70.0, 30.0), 0.2, sample)


def speed_readings(seed, noise=0.2, n=200):
    plant = RobotPlant(PlantParams(speed_noise_radps=noise), seed=seed)
    plant.set_duty(50.0, 50.0)
    plant.advance_to(0.3)
    return [plant.speeds() for _ in range(n)]


def test_speed_noise_is_seeded():
    """Speed noise is reproducible with a seed and changes with it; without noise repeated
    readings are identical."""
    assert speed_readings("a") == speed_readings("a")
    assert speed_readings(1) != speed_readings(2)
    quiet = speed_readings(1, noise=0.0)
    assert quiet == speed_readings(2, noise=0.0)
    assert len(set(quiet)) == 1


def test_speed_noise_has_the_configured_spread():
    """The reading's deviation from the true speed has zero mean and a standard deviation of
    sqrt(sigma^2 + q^2/12) (Gaussian noise plus uniform quantisation error)."""
    p = PlantParams(speed_noise_radps=0.5)
    plant = RobotPlant(p, seed=3)
    plant.set_duty(50.0, 50.0)
    plant.advance_to(0.3)
    true = plant.x[3]
    dev = np.array([plant.speeds()[0] - true for _ in range(4000)])
    expected = math.sqrt(0.5**2 + p.speed_resolution_radps**2 / 12.0)
    assert abs(dev.mean()) < 4.0 * expected / math.sqrt(len(dev))
    assert dev.std() == pytest.approx(expected, rel=0.05)


def test_duty_is_rounded_clamped_and_checked():
    """Duty is rounded to whole percent (ev3dev), clamped to +-100, never negative zero
    (-0.4 % rounds to a braking 0.0), and a non-finite duty raises ValueError."""
    plant = RobotPlant()
    assert plant.set_duty(0.4, -0.6) == (0.0, -1.0)
    assert plant.duty_pct == (0.0, -1.0)
    assert plant.set_duty(150.0, -1000.0) == (100.0, -100.0)
    left, right = plant.set_duty(-0.4, 33.3)
    assert (left, right) == (0.0, 33.0) and math.copysign(1.0, left) == 1.0
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):
            plant.set_duty(bad, 0.0)
        with pytest.raises(ValueError):
            plant.set_duty(0.0, bad)
    assert plant.duty_pct == (0.0, 33.0)  # a rejected duty changes nothing
    unrounded = RobotPlant(PlantParams(duty_resolution_pct=0.0))
    assert unrounded.set_duty(0.4, -0.6) == (0.4, -0.6)
    coarse = RobotPlant(PlantParams(duty_resolution_pct=5.0))
    assert coarse.set_duty(12.0, -13.0) == (10.0, -15.0)


# -- 8. slip ----------------------------------------------------------------------------------
def encoder_distance(plant):
    left, right = plant.encoders()
    return 0.5 * plant.params.wheel_radius_m * (left + right)


@pytest.mark.parametrize("slip", [0.0, 0.1, 0.3])
def test_slip_shortens_the_true_distance(slip):
    """With equal slip s on both wheels the robot drives straight and travels (1 - s) times
    the distance the encoders report (to one encoder count).  Straight to rounding: the
    closed-form spans sum two modes per wheel, so the heading may carry ~1e-16 rad."""
    p = rigid(left_slip=slip, right_slip=slip)
    plant = RobotPlant(p)
    drive(plant, (100.0, 100.0), 1.0)
    travelled = plant.pose[0]
    reported = encoder_distance(plant)
    assert reported > 0.3
    assert plant.pose[1] == pytest.approx(0.0, abs=1e-12)
    assert plant.pose[2] == pytest.approx(0.0, abs=1e-12)
    count = p.wheel_radius_m * p.encoder_resolution_rad
    assert travelled == pytest.approx((1.0 - slip) * reported, abs=(1.0 - slip) * count)


def test_slip_on_one_wheel_turns_toward_it():
    """Slip on the left wheel only: at equal duty the wheels settle at nearly equal speeds,
    the left one moves the ground less, and the robot turns left (positive yaw, REP-103)."""
    plant = RobotPlant(rigid(left_slip=0.1))
    drive(plant, (80.0, 80.0), 1.0)
    v, w = plant.twist
    assert v > 0.0 and w > 0.0
    assert w == pytest.approx(
        plant.params.wheel_radius_m * (plant.x[4] - 0.9 * plant.x[3]) / 0.118, rel=1e-12
    )


# -- 9. heterogeneous motors ------------------------------------------------------------------
def test_weaker_right_motor_turns_right():
    """right_torque_scale 0.8: at equal 100 % duty each wheel settles at its own top speed
    (scale stall - friction - rolling) / damping and the robot turns right, at
    w = rho (w_right - w_left) / b < 0 (REP-103: counter-clockwise positive)."""
    p = rigid(right_torque_scale=0.8)
    plant = RobotPlant(p)
    drive(plant, (100.0, 100.0), 1.5)
    left, right = top_speed(p, 100.0), top_speed(p, 100.0, 0.8)
    assert plant.x[3] == pytest.approx(left, rel=1e-6)
    assert plant.x[4] == pytest.approx(right, rel=1e-6)
    v, w = plant.twist
    assert w == pytest.approx(p.wheel_radius_m * (right - left) / p.wheel_separation_m, rel=1e-5)
    assert w < -0.5
    assert plant.pose[1] < 0.0 and plant.pose[2] < 0.0


# -- 10. parameter validation -----------------------------------------------------------------
def test_defaults_and_derived_quantities():
    """The EV3 defaults and the derived motor constants of the module docstring."""
    p = PlantParams()
    assert p.damping_nms == pytest.approx(0.4 / 17.0)
    assert p.rotor_inertia_kgm2 == pytest.approx(0.05 * 0.4 / 17.0)
    assert p.brake_damping_nms == pytest.approx(0.05 * 0.4 / 17.0 / 0.005)
    assert p.backlash_rad == pytest.approx(3.0 * DEG)
    assert p.step_s == pytest.approx(0.001)
    assert set(PlantParams.keys()) == {f for f in PlantParams.__dataclass_fields__}
    with pytest.raises(AttributeError):
        p.mass_kg = 1.0  # frozen


def test_from_mapping_builds_and_rejects_unknown_keys():
    """from_mapping takes the known keys and names an unknown key and the location."""
    p = PlantParams.from_mapping({"mass_kg": 0.6, "backlash_rad": 0})
    assert p.mass_kg == 0.6 and p.backlash_rad == 0.0
    assert isinstance(p.backlash_rad, float)
    with pytest.raises(ConfigError, match="'mass'.*robot r2"):
        PlantParams.from_mapping({"mass": 0.6}, where="robot r2")


@pytest.mark.parametrize(
    "field,value",
    [
        ("mass_kg", -0.5),
        ("mass_kg", 0.0),
        ("wheel_radius_m", float("nan")),
        ("inertia_kgm2", float("inf")),
        ("stall_torque_nm", True),
        ("backlash_rad", False),
        ("friction_nm", -0.01),
        ("backlash_rad", 0.6),
        ("left_slip", 0.5),
        ("right_slip", -0.1),
        ("physics_rate_hz", 5.0),
        ("duty_resolution_pct", 101.0),
        ("speed_noise_radps", -1.0),
        ("time_constant_s", None),
        ("friction_smoothing_radps", 0.0),
        ("mass_kg", 10**400),  # too large for a float: OverflowError is mapped
    ],
)
def test_bad_values_raise_config_error_naming_the_field(field, value):
    """Negative, zero (where > 0 is required), out-of-range, non-finite, bool and non-number
    values raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=field):
        PlantParams(**{field: value})
    with pytest.raises(ConfigError, match=field):
        PlantParams.from_mapping({field: value})


def test_boundary_values_are_accepted():
    """Zero is allowed where the bound is >= 0 (friction, play, resolutions, slip, com offset
    of either sign)."""
    p = PlantParams(
        friction_nm=0.0,
        rolling_resistance_nm=0.0,
        backlash_rad=0.0,
        encoder_resolution_rad=0.0,
        speed_resolution_radps=0.0,
        left_slip=0.0,
        right_slip=0.49,
        com_offset_m=-0.05,
        duty_resolution_pct=0.0,
    )
    plant = RobotPlant(p)
    plant.set_duty(30.0, 30.0)
    plant.advance_to(0.1)
    assert plant.encoders() == plant.motor_angles()  # no quantisation at resolution 0


def test_brake_weaker_than_back_emf_is_rejected():
    """brake_time_constant_s > time_constant_s would brake less than the back-EMF."""
    with pytest.raises(ConfigError, match="brake_time_constant_s"):
        PlantParams(brake_time_constant_s=0.06)
    PlantParams(brake_time_constant_s=0.05)  # equal: allowed


def test_plant_rejects_bad_construction():
    """RobotPlant needs PlantParams and a finite three-number pose."""
    with pytest.raises(TypeError):
        RobotPlant(RobotParams())
    for pose in [(0.0, 0.0), (0.0, "a", 0.0), (0.0, float("nan"), 0.0)]:
        with pytest.raises(ConfigError, match="pose"):
            RobotPlant(pose=pose)
    plant = RobotPlant(pose=(1.0, -2.0, 0.5))
    assert plant.pose == (1.0, -2.0, 0.5)
    assert plant.t_s == 0.0 and plant.duty_pct == (0.0, 0.0)
