"""Lockstep: a robot at 60 % of the others' top wheel speed, on a reference the others could
follow.  With time scaling the coordinator slows the reference's clock so that the slow
robot is not driven into saturation and the formation keeps its shape; without, it
saturates (or, for the controllers that know each robot's limits, the formation falls
behind)."""

import copy
import math

import numpy as np
import pytest

from sim.runner import run_scenario
from sim.scenario import parse_scenario

HALF_PI = math.pi / 2
RIM_M = 0.028  # the EV3's wheel radius
HALF_AXLE_M = 0.059

#: two robots in formation (0.4 m apart) on a circle of 1 m at 0.3 rad/s, r1 on the outside:
#: it moves at 0.36 m/s and turns at 0.3 rad/s, its fastest wheel needs 13.5 rad/s (an EV3's
#: 15 can give it) but r1's agent tops out at 9 rad/s, 60 % of the EV3's
SLOW_CIRCLE = {
    "name": "slow-robot-circle",
    "duration_s": 30.0,
    "seed": 3,
    "cluster": {"kind": "two", "control_period_s": 0.025},
    "robots": [
        {"id": "r1", "pose": [0.1, -0.2, 0.0], "agent": {"max_wheel_speed_radps": 9.0}},
        {"id": "r2", "pose": [0.1, 0.2, 0.0]},
    ],
    "controller": {"kind": "kinematic"},
    "reference": {
        "kind": "circle",
        "center_m": [0.1, 1.0],
        "radius_m": 1.0,
        "angular_rate_radps": 0.3,
        "phase_rad": -HALF_PI,
        "shape": [0.2],
    },
}
#: r1's fastest wheel at scale 1, rad/s, and the scale its wheels allow (headroom 0.85)
R1_WHEEL_RADPS = (1.2 * 0.3 + HALF_AXLE_M * 0.3) / RIM_M
R1_SCALE = 0.85 * 9.0 / R1_WHEEL_RADPS


def run(kind, time_scaling):
    data = copy.deepcopy(SLOW_CIRCLE)
    data["controller"] = {"kind": kind}
    data["cluster"]["time_scaling"] = time_scaling
    return run_scenario(parse_scenario(data))


def second_half(result):
    """rms of each tracking error (x_c, y_c, Q_c, d_c) over the run's second half."""
    error = result.trace.error
    return np.sqrt(np.nanmean(error[len(error) // 2 :] ** 2, axis=0))


def check_scaled(result):
    saturated = result.metrics["saturated_fraction"]
    assert saturated["r1"] < 0.05 and saturated["r2"] < 0.05
    # the clock runs at what r1's wheels allow, and never faster than real time
    assert result.trace.time_scale.min() == pytest.approx(R1_SCALE, rel=0.01)
    assert result.trace.time_scale.max() <= 1.0
    error = second_half(result)
    assert error[3] < 0.01 and max(error[:2]) < 0.03  # the shape within 1 cm, centre 3 cm
    assert result.metrics["collisions"] == 0


@pytest.mark.parametrize("kind", ["kinematic", "pd"])
def test_a_slow_robot_is_not_driven_into_saturation(kind):
    check_scaled(run(kind, True))
    unscaled = run(kind, False)
    assert unscaled.metrics["saturated_fraction"]["r1"] > 0.5
    assert (unscaled.trace.time_scale == 1.0).all()
    assert second_half(unscaled)[3] > 0.1  # the shape is lost


@pytest.mark.parametrize("kind", ["mpc", "smc"])
def test_controllers_that_know_each_robots_limit_keep_up_with_the_slowed_clock(kind):
    """The MPC and the integrator filter keep r1 to its own 9 rad/s (with_robots), so even
    without time scaling its agent rarely saturates: the reference then runs away from
    the formation instead, which the time scaling prevents."""
    check_scaled(run(kind, True))
    unscaled = run(kind, False)
    assert (unscaled.trace.time_scale == 1.0).all()
    assert max(second_half(unscaled)[:2]) > 0.5  # the centre falls behind by metres
