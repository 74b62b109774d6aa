"""Torque actuation: the controller's wheel torques drive the body model directly."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from coordinator.dynamics import robot_accelerations
from sim.disturbances import Disturbance
from sim.plant import NX, PlantParams, RobotPlant, torque_rhs


def wheel_jacobian(p):
    rho, b = p.wheel_radius_m, p.wheel_separation_m
    return np.array([[rho / 2, rho / 2], [-rho / b, rho / b]])


@pytest.mark.parametrize("com_offset_m", [0.0, 0.03])
def test_torque_rhs_is_the_reduced_model_of_coordinator_dynamics(com_offset_m):
    """K omega_dot equals robot_accelerations(v, w, tau) of eq. 2.8 (no motors, no friction)."""
    p = PlantParams(com_offset_m=com_offset_m)
    rng = np.random.default_rng(3)
    K = wheel_jacobian(p)
    for _ in range(20):
        x = list(rng.normal(size=NX))
        tau = rng.uniform(-0.4, 0.4, 2)
        d = torque_rhs(0.0, x, tau, p)
        v, w = K @ [x[3], x[4]]
        expected = robot_accelerations(v, w, tau[0], tau[1], p.body)
        np.testing.assert_allclose(K @ d[3:5], expected, rtol=1e-12, atol=1e-12)
        assert d[7:9] == d[3:5] and d[9:] == [0.0, 0.0]


def test_torque_actuation_integrates_like_solve_ivp_and_ignores_duty():
    p = PlantParams()
    plant = RobotPlant(p, pose=(0.1, -0.2, 0.3))
    plant.set_duty(100.0, -100.0)  # before the switch: would spin the robot
    plant.set_wheel_torque(0.02, 0.03)
    plant.set_duty(-100.0, 100.0)  # recorded, moves nothing
    plant.advance_to(1.0)
    x0 = [0.1, -0.2, 0.3] + [0.0] * (NX - 3)
    sol = solve_ivp(
        lambda t, x: torque_rhs(t, x, (0.02, 0.03), p),
        (0.0, 1.0),
        x0,
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
    )
    np.testing.assert_allclose(plant.x, sol.y[:, -1], atol=1e-9)
    v, w = plant.twist
    assert v > 0.0 and w > 0.0  # more torque on the right wheel turns left (REP-103)
    assert plant.actuation == "torque"


def test_torque_actuation_with_a_hold_and_a_push():
    hold = Disturbance(robot="r1", start_s=0.5, end_s=1.0, kind="hold")
    plant = RobotPlant(PlantParams(), disturbances=[hold])
    plant.set_wheel_torque(0.01, 0.01)
    plant.advance_to(0.5)
    pose = plant.pose
    plant.advance_to(1.0)
    assert plant.pose == pose
    plant.advance_to(1.2)
    assert plant.pose[0] > pose[0]
    with pytest.raises(ValueError):
        plant.set_wheel_torque(math.nan, 0.0)
