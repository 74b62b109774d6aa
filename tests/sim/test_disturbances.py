"""Disturbance windows (sim/disturbances.py) and how the plant (sim/plant.py) applies them.

Pushes on a braked robot settle where the load on each wheel balances the braking motor
(brake damping plus the tanh-smoothed Coulomb friction); a force across the heading is
carried entirely by the non-holonomic constraint; a hold freezes the pose exactly while the
motors stall and the encoders move only through the gear play.  Window edges are evaluated
at the step midpoint, so [start, end) covers exactly the steps starting in it.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from protocol.errors import ConfigError
from sim.disturbances import Disturbance
from sim.plant import PlantParams, RobotPlant

DEG = math.pi / 180.0
DT = 0.001


# -- helpers ---------------------------------------------------------------------------------
def rigid(**overrides):
    return PlantParams(backlash_rad=0.0, **overrides)


def push(start_s, end_s, **kw):
    return Disturbance(robot="r1", start_s=start_s, end_s=end_s, **kw)


def hold(start_s, end_s):
    return Disturbance(robot="r1", start_s=start_s, end_s=end_s, kind="hold")


def braked_balance_speed(p, wheel_load_nm):
    """Wheel speed at which a braking motor (zero duty) carries ``wheel_load_nm``:
    ``load = brake_damping w + (friction + rolling) tanh(w / smoothing)``."""
    friction = p.friction_nm + p.rolling_resistance_nm

    def residual(w):
        return (
            p.brake_damping_nms * w
            + friction * math.tanh(w / p.friction_smoothing_radps)
            - wheel_load_nm
        )

    return brentq(residual, 0.0, 100.0, xtol=1e-14)


def run_to(plant, t_s, sample=None):
    """Advance in 1 ms slices up to ``t_s``, calling ``sample(plant)`` after each."""
    while plant.t_s < t_s - 0.5 * DT:
        plant.advance_to(plant.t_s + DT)
        if sample is not None:
            sample(plant)


# -- pushes on a braked robot -----------------------------------------------------------------
@pytest.mark.parametrize("force_n", [0.3, 3.0])
def test_forward_push_on_a_braked_robot_settles_at_the_brake_balance(force_n):
    """At zero duty the motors brake.  A forward push F loads each wheel with F rho / 2;
    the robot settles where that equals the braking torque (0.3 N: a creep inside the
    smoothed Coulomb band, 3 N: above it), moves along its heading, and stops when the
    window ends."""
    p = rigid()
    q0 = 0.7
    plant = RobotPlant(p, pose=(1.0, 2.0, q0), disturbances=[push(0.2, 1.2, force_n=force_n)])
    plant.set_duty(0.0, 0.0)
    run_to(plant, 0.2)
    assert plant.pose == (1.0, 2.0, q0)  # nothing before the window
    run_to(plant, 1.1)
    w = braked_balance_speed(p, force_n * p.wheel_radius_m / 2.0)
    assert plant.x[3] == pytest.approx(w, rel=1e-6)
    assert plant.x[4] == pytest.approx(w, rel=1e-6)
    v, yaw = plant.twist
    assert v == pytest.approx(p.wheel_radius_m * w, rel=1e-6) and yaw == 0.0
    run_to(plant, 1.4)
    assert abs(plant.x[3]) < 1e-6 * w and abs(plant.x[4]) < 1e-6 * w
    stopped = plant.pose
    run_to(plant, 1.6)
    dx, dy = plant.pose[0] - 1.0, plant.pose[1] - 2.0
    travelled = math.hypot(dx, dy)
    # about one second at the balance speed, along the heading
    assert travelled == pytest.approx(p.wheel_radius_m * w * 1.0, rel=0.02)
    assert math.atan2(dy, dx) == pytest.approx(q0, abs=1e-9)
    assert plant.pose == pytest.approx(stopped, abs=1e-9)


def test_world_force_acts_through_its_component_along_the_heading():
    """A world-frame force across the heading moves nothing (the constraint carries it); one
    along the heading acts like the same body-frame force."""
    q0 = 2.2
    p = rigid()
    across = RobotPlant(
        p,
        pose=(0.0, 0.0, q0),
        disturbances=[push(0.0, 0.5, force_world_n=(-3.0 * math.sin(q0), 3.0 * math.cos(q0)))],
    )
    along = RobotPlant(
        p,
        pose=(0.0, 0.0, q0),
        disturbances=[push(0.0, 0.5, force_world_n=(3.0 * math.cos(q0), 3.0 * math.sin(q0)))],
    )
    body = RobotPlant(p, pose=(0.0, 0.0, q0), disturbances=[push(0.0, 0.5, force_n=3.0)])
    for plant in (across, along, body):
        run_to(plant, 0.4)
    assert across.pose == (0.0, 0.0, q0)
    assert across.x[3:5] == [0.0, 0.0]
    assert np.abs(np.array(body.x[3:5])).min() > 0.01
    np.testing.assert_allclose(along.x, body.x, rtol=1e-9, atol=1e-12)


def test_yaw_torque_on_a_braked_robot_spins_at_the_brake_balance():
    """A yaw torque T loads the wheels with -+ rho T / b: the robot spins in place
    counter-clockwise at w = 2 rho w_wheel / b with w_wheel the brake balance speed."""
    p = rigid()
    torque = 0.2
    plant = RobotPlant(p, disturbances=[push(0.0, 1.0, torque_nm=torque)])
    run_to(plant, 0.5)
    w = braked_balance_speed(p, p.wheel_radius_m * torque / p.wheel_separation_m)
    assert plant.x[4] == pytest.approx(w, rel=1e-6)
    assert plant.x[3] == pytest.approx(-w, rel=1e-6)
    v, yaw = plant.twist
    assert abs(v) < 1e-12
    assert yaw == pytest.approx(2.0 * p.wheel_radius_m * w / p.wheel_separation_m, rel=1e-6)
    assert plant.pose[2] > 0.0 and plant.pose[:2] == pytest.approx((0.0, 0.0), abs=1e-9)


def test_overlapping_pushes_add():
    """Two overlapping 1.5 N windows equal one 3 N window while both are active."""
    p = PlantParams()
    two = RobotPlant(p, disturbances=[push(0.1, 0.6, force_n=1.5), push(0.1, 0.6, force_n=1.5)])
    one = RobotPlant(p, disturbances=[push(0.1, 0.6, force_n=3.0)])
    for plant in (two, one):
        plant.set_duty(20.0, 40.0)
        run_to(plant, 0.8)
    np.testing.assert_allclose(two.x, one.x, rtol=1e-12, atol=1e-12)


# -- holds ------------------------------------------------------------------------------------
def test_hold_freezes_the_pose_while_the_motors_stall():
    """A hold window over a robot driven at 100 %: the pose stays exactly constant for
    every step of [0.5, 1.0), the wheels are blocked, the engaged motors stall (speed
    readings 0), the encoders move at most the play (here: not at all, the gears stay on
    +h); after the window the robot drives on."""
    p = PlantParams()
    plant = RobotPlant(p, disturbances=[hold(0.5, 1.0)])
    plant.set_duty(100.0, 100.0)
    run_to(plant, 0.499)
    before = plant.pose
    run_to(plant, 0.5)
    frozen = plant.pose
    assert frozen != before  # the step ending at 0.5 still moved
    motors0 = plant.motor_angles()
    seen = []

    def sample(pl):
        seen.append(pl.t_s)
        assert pl.pose == frozen
        assert pl.x[3:5] == [0.0, 0.0]
        assert pl.speeds() == (0.0, 0.0)
        for a, a0 in zip(pl.motor_angles(), motors0):
            assert abs(a - a0) <= p.backlash_rad

    run_to(plant, 1.0, sample)
    assert len(seen) == 500
    assert plant.contact == [1, 1]
    assert plant.motor_angles() == motors0
    run_to(plant, 1.001)
    assert plant.pose[0] > frozen[0]  # released at the window's end
    run_to(plant, 1.3)
    assert plant.pose[0] - frozen[0] > 0.05


def test_hold_with_reversed_duty_moves_the_encoders_through_the_play_only():
    """Held, with the duty reversed: the motors let go of the blocked wheels, turn back
    through the whole play (-3 degrees, the encoders see it) and stall on -h; the wheel
    angles and the pose do not change."""
    p = PlantParams()
    plant = RobotPlant(p, disturbances=[hold(0.5, 1.5)])
    plant.set_duty(60.0, 60.0)
    run_to(plant, 0.5)
    frozen, wheels = plant.pose, tuple(plant.x[5:7])
    motors0, enc0 = plant.motor_angles(), plant.encoders()
    plant.set_duty(-60.0, -60.0)
    contacts = []
    run_to(plant, 1.0, lambda pl: contacts.append(tuple(pl.contact)))
    assert (0, 0) in contacts and contacts[-1] == (-1, -1)
    assert plant.pose == frozen and tuple(plant.x[5:7]) == wheels
    for a, a0, e, e0 in zip(plant.motor_angles(), motors0, plant.encoders(), enc0):
        assert a - a0 == pytest.approx(-p.backlash_rad, abs=1e-12)
        assert -4.0 * DEG < e - e0 < -2.0 * DEG  # 3 degrees to one count
    assert plant.speeds() == (0.0, 0.0)  # stalled against the blocked wheels
    run_to(plant, 1.7)
    assert plant.pose[0] < frozen[0] - 0.01  # released: it backs away


def test_hold_wins_over_a_push():
    """An active hold wins over any overlapping force."""
    plant = RobotPlant(PlantParams(), disturbances=[hold(0.0, 0.5), push(0.0, 1.0, force_n=5.0)])
    plant.set_duty(50.0, 50.0)
    run_to(plant, 0.5)
    assert plant.pose == (0.0, 0.0, 0.0)
    run_to(plant, 0.7)
    assert plant.pose[0] > 0.01


@pytest.mark.parametrize("backlash_deg", [0.0, 3.0])
def test_fast_path_and_general_step_agree_across_windows(backlash_deg):
    """advance_to in large jumps (its fast path stops before each window edge) and step()
    one at a time give the same trajectory through pushes and a hold."""
    p = PlantParams(backlash_rad=backlash_deg * DEG, com_offset_m=0.02)
    windows = [
        push(0.1, 0.35, force_n=2.0, torque_nm=0.05),
        push(0.2, 0.3, force_world_n=(0.5, -1.0)),
        hold(0.4, 0.55),
    ]
    jumps, steps = RobotPlant(p, disturbances=windows), RobotPlant(p, disturbances=windows)
    for plant in (jumps, steps):
        plant.set_duty(70.0, 40.0)
    jumps.advance_to(0.8)
    for _ in range(800):
        steps.step()
    assert jumps.steps == steps.steps == 800
    assert jumps.contact == steps.contact
    np.testing.assert_allclose(jumps.x, steps.x, rtol=0.0, atol=1e-12)


# -- validation -------------------------------------------------------------------------------
def test_window_properties():
    """external is the plant_rhs 4-tuple; hold tells the kinds apart; numbers become floats."""
    d = Disturbance.from_mapping(
        {
            "robot": "r1",
            "start_s": 1,
            "end_s": 2,
            "force_n": 0.5,
            "force_world_n": [1, -2],
            "torque_nm": 0.1,
        }
    )
    assert d.external == (0.5, 1.0, -2.0, 0.1)
    assert not d.hold and d.kind == "force"
    assert isinstance(d.start_s, float) and isinstance(d.force_world_n[0], float)
    h = Disturbance.from_mapping({"robot": "r2", "start_s": 0.0, "end_s": 90.0, "kind": "hold"})
    assert h.hold and h.external == (0.0, 0.0, 0.0, 0.0)


def test_from_mapping_rejects_unknown_and_missing_keys():
    """Unknown keys and missing robot/start_s/end_s raise ConfigError naming them."""
    base = {"robot": "r1", "start_s": 0.0, "end_s": 1.0}
    with pytest.raises(ConfigError, match="'force'.*robot r1 push"):
        Disturbance.from_mapping({**base, "force": 1.0}, where="robot r1 push")
    for key in base:
        spec = {k: v for k, v in base.items() if k != key}
        with pytest.raises(ConfigError, match=key):
            Disturbance.from_mapping(spec)
    with pytest.raises(ConfigError):
        Disturbance.from_mapping([("robot", "r1")])


@pytest.mark.parametrize(
    "overrides,match",
    [
        ({"start_s": 1.0, "end_s": 1.0}, "start_s < end_s"),
        ({"start_s": 2.0, "end_s": 1.0}, "start_s < end_s"),
        ({"start_s": -0.5}, r"start_s must be >= 0, got -0.5"),
        ({"kind": "hold", "force_n": 1.0}, "hold"),
        ({"kind": "hold", "torque_nm": 0.1}, "hold"),
        ({"kind": "hold", "force_world_n": [0.0, 1.0]}, "hold"),
        ({"kind": "shove"}, "kind"),
        ({"force_n": True}, "force_n"),
        ({"force_n": "1"}, "force_n"),
        ({"torque_nm": float("nan")}, "torque_nm"),
        ({"end_s": float("inf")}, "end_s"),
        ({"force_world_n": [1.0]}, "force_world_n"),
        ({"force_world_n": 1.0}, "force_world_n"),
        ({"force_world_n": [1.0, None]}, "force_world_n"),
    ],
)
def test_bad_windows_raise_config_error(overrides, match):
    """Bad windows (empty or negative time span, a hold with a force, unknown kind, bool,
    string or non-finite numbers, a malformed world force) raise ConfigError."""
    spec = {"robot": "r1", "start_s": 0.0, "end_s": 1.0, **overrides}
    with pytest.raises(ConfigError, match=match):
        Disturbance.from_mapping(spec)
