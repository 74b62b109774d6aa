"""Each robot's own wheel limits in the controllers (``with_robots``): the MPC's constraint
set and the torque controllers' integrator filter, from the robots' infos; gains the user set
win; EV3 robots change nothing, bit for bit."""

import math

import numpy as np
import pytest

from agents.drive import twist_to_wheels
from coordinator.cluster import ThreeRobotCluster, TwoRobotCluster
from coordinator.controllers import make_controller
from coordinator.controllers.base import Measurement
from coordinator.controllers.mpc import MPCGains, make_mpc
from coordinator.reference import LineReference
from coordinator.safety import RobotGeometry

H = math.pi / 2
TWO = TwoRobotCluster()
EV3 = RobotGeometry()
SLOW = RobotGeometry(max_wheel_speed_radps=9.0)
PERIOD_S = 0.05
#: robots 0.5 m behind their targets: every controller asks for more than 9 rad/s
BEHIND = np.array([0.55, -0.5, H, 0.05, -0.5, H])


def line(speed_mps=0.1):
    return LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, speed_mps), heading_rad=H, shape=(0.25,)
    )


def wheel_peaks(command, geometry):
    """Per robot: its fastest wheel (rad/s) for its own wheel radius and separation."""
    return [
        max(abs(s) for s in twist_to_wheels(v, w, g.wheel_radius_m, g.wheel_separation_m))
        for (v, w), g in zip(command, geometry)
    ]


def run(controller, steps=40, r0=BEHIND, reference=None, twists=False):
    """Steps from ``r0`` with the robots held still: (commands, infos)."""
    reference = line() if reference is None else reference
    memory = controller.initial_memory()
    r = np.array(r0, dtype=float)
    commands, infos = [], []
    for k in range(steps):
        measurement = Measurement(r, np.zeros(2 * TWO.n_robots)) if twists else r
        command, memory, info = controller.step(
            memory, measurement, reference.evaluate(k * PERIOD_S), PERIOD_S
        )
        commands.append(np.array(command))
        infos.append(info)
    return commands, infos


# -- MPC ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["horizon", "gains"])
def test_ev3_robots_change_nothing_bit_for_bit(mode):
    plain = make_mpc(MPCGains(mode=mode), TWO)
    with_ev3 = plain.with_robots([EV3, EV3])
    assert type(with_ev3) is type(plain) and with_ev3.gains == plain.gains
    for (a, info_a), (b, info_b) in zip(zip(*run(plain)), zip(*run(with_ev3))):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(info_a["wheel_speeds_radps"], info_b["wheel_speeds_radps"])


@pytest.mark.parametrize("mode", ["horizon", "gains"])
def test_each_robot_keeps_to_its_own_wheel_limit(mode):
    geometry = [EV3, SLOW]
    controller = make_mpc(MPCGains(mode=mode), TWO).with_robots(geometry)
    np.testing.assert_array_equal(controller.max_wheel_speed_radps, [15.0, 9.0])
    commands, infos = run(controller)
    peaks = np.array([wheel_peaks(c, geometry) for c in commands])
    assert (peaks[:, 1] <= 9.0 * (1 + 1e-9)).all()
    assert (peaks[:, 0] <= 15.0 * (1 + 1e-9)).all()
    assert peaks[:, 0].max() > 10.0  # the fast robot is not held to the slow one's limit
    for command, info in zip(commands, infos):
        np.testing.assert_allclose(
            np.abs(info["wheel_speeds_radps"]).max(axis=1), [*wheel_peaks(command, geometry)]
        )


def test_each_robots_wheel_radius_and_separation_shape_its_set():
    """Wheels of 0.6 the radius reach 0.6 the rim speed at the same wheel speed."""
    small = RobotGeometry(wheel_radius_m=0.6 * EV3.wheel_radius_m, wheel_separation_m=0.15)
    geometry = [small, EV3]
    controller = make_mpc(MPCGains(), TWO).with_robots(geometry)
    commands, infos = run(controller)
    peaks = np.array([wheel_peaks(c, geometry) for c in commands])
    assert (peaks <= 15.0 * (1 + 1e-9)).all()
    speeds = np.array([np.abs(c[:, 0]) for c in commands])
    assert speeds[:, 0].max() <= 15.0 * small.wheel_radius_m * (1 + 1e-9)
    assert speeds[:, 1].max() > 15.0 * small.wheel_radius_m  # robot 2 is not held to it
    np.testing.assert_allclose(
        infos[-1]["wheel_speeds_radps"][0],
        twist_to_wheels(*commands[-1][0], small.wheel_radius_m, small.wheel_separation_m),
    )


def test_gains_the_user_set_win_over_the_robots():
    controller = make_mpc(MPCGains(max_wheel_speed_radps=5.0), TWO).with_robots([EV3, SLOW])
    np.testing.assert_array_equal(controller.max_wheel_speed_radps, [5.0, 5.0])
    # the keys not given still come from the robots
    radius = make_mpc(MPCGains(wheel_radius_m=0.03), TWO).with_robots([EV3, SLOW])
    np.testing.assert_array_equal(radius.wheel_radius_m, [0.03, 0.03])
    np.testing.assert_array_equal(radius.max_wheel_speed_radps, [15.0, 9.0])
    # through the registry: a [controller] key is a given gain
    built = make_controller({"kind": "mpc", "max_wheel_speed_radps": 4.0}, TWO)
    np.testing.assert_array_equal(built.with_robots([EV3, SLOW]).max_wheel_speed_radps, [4, 4])
    unset = make_controller({"kind": "mpc"}, TWO).with_robots([EV3, SLOW])
    np.testing.assert_array_equal(unset.max_wheel_speed_radps, [15.0, 9.0])


def test_the_memory_carries_over_to_the_controller_for_new_robots():
    controller = make_mpc(MPCGains(), TWO)
    _, memory = controller.step(
        controller.initial_memory(), BEHIND, line().evaluate(0.0), PERIOD_S
    )[:2]
    slower = controller.with_robots([SLOW, SLOW])
    command, _, info = slower.step(memory, BEHIND, line().evaluate(PERIOD_S), PERIOD_S)
    assert max(wheel_peaks(command, [SLOW, SLOW])) <= 9.0 * (1 + 1e-9)
    assert info["solver_status"] == "solved"


def test_three_robots_with_their_own_limits():
    three = ThreeRobotCluster()
    geometry = [SLOW, EV3, RobotGeometry(max_wheel_speed_radps=6.0)]
    controller = make_mpc(MPCGains(), three).with_robots(geometry)
    reference = LineReference(
        origin_m=(0.0, 0.5), velocity_mps=(0.0, 0.1), heading_rad=H, shape=(math.pi / 3, 0.4, 0.4)
    )
    r0 = three.inverse(np.r_[reference.evaluate(0.0)[0], np.zeros(3)])
    r0[1::3] -= 0.5
    commands, _ = run(controller, r0=r0, reference=reference)
    peaks = np.array([wheel_peaks(c, geometry) for c in commands])
    assert (peaks <= np.array([9.0, 15.0, 6.0]) * (1 + 1e-9)).all()


def test_a_wrong_robot_count_is_refused():
    with pytest.raises(ValueError, match="robots has 3 entries; the cluster has 2"):
        make_mpc(MPCGains(), TWO).with_robots([EV3, EV3, EV3])


# -- the integrator filter ---------------------------------------------------------------
def far_run(controller, steps=200):
    """A reference 7 m away, robots that never move: the command winds up to the limit."""
    reference = LineReference(
        origin_m=(5.0, 5.0), velocity_mps=(0.0, 0.1), heading_rad=H, shape=(0.25,)
    )
    start = np.array([0.2, 0.0, H, 0.0, 0.0, H])
    return run(controller, steps=steps, r0=start, reference=reference, twists=True)[0]


@pytest.mark.parametrize("kind", ["smc", "fasmc"])
def test_the_integrator_filter_limits_each_robot_at_its_own_top_speed(kind):
    plain = make_controller({"kind": kind}, TWO)
    geometry = [EV3, SLOW]
    own = plain.with_robots(geometry)
    assert own.limit_from_robots and own.gain == plain.gain
    peaks = np.array([wheel_peaks(c, geometry) for c in far_run(own)])
    assert (peaks[:, 1] <= 9.0 + 1e-9).all() and peaks[-1, 1] == pytest.approx(9.0)
    assert (peaks[:, 0] <= 15.0 + 1e-9).all() and peaks[-1, 0] == pytest.approx(15.0)
    # EV3 robots: bit for bit the filter without robots
    for a, b in zip(far_run(plain), far_run(plain.with_robots([EV3, EV3]))):
        np.testing.assert_array_equal(a, b)


def test_an_integrator_limit_the_user_set_wins():
    controller = make_controller({"kind": "smc", "wheel_speed_limit_radps": 8.0}, TWO)
    assert not controller.limit_from_robots
    geometry = [EV3, SLOW]
    peaks = np.array([wheel_peaks(c, geometry) for c in far_run(controller.with_robots(geometry))])
    assert peaks[-1] == pytest.approx([8.0, 8.0])
    # each robot's own wheels still convert its twist: wheels of 0.5 the radius
    small = RobotGeometry(wheel_radius_m=0.014)
    peaks = [wheel_peaks(c, [EV3, small]) for c in far_run(controller.with_robots([EV3, small]))]
    assert peaks[-1] == pytest.approx([8.0, 8.0])
