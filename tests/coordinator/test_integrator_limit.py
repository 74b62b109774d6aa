"""make_controller's integrator filter carries the wheel-speed anti-windup by default."""

import math

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.controllers import make_controller
from coordinator.controllers.base import Measurement
from coordinator.reference import LineReference
from protocol.errors import ConfigError


@pytest.mark.parametrize("kind", ["smc", "asmc", "fasmc"])
def test_a_far_reference_cannot_wind_the_velocity_command_up(kind):
    cluster = make_cluster_for("two", 2)
    controller = make_controller({"kind": kind}, cluster)
    assert controller.wheel_speed_limit_radps == 15.0
    reference = LineReference(
        origin_m=(5.0, 5.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2, shape=(0.25,)
    )
    measurement = Measurement(np.array([0.2, 0.0, math.pi / 2, 0.0, 0.0, math.pi / 2]), np.zeros(4))
    memory = controller.initial_memory()
    for k in range(400):  # 10 s of a reference 7 m away, robots that never move
        command, memory, _ = controller.step(
            memory, measurement, reference.evaluate(0.025 * k), 0.025
        )
    r, b = 0.028, 0.118  # the model's wheel radius and separation (EV3 defaults)
    for v, w in command:
        wheels = np.abs([(v - 0.5 * b * w) / r, (v + 0.5 * b * w) / r])
        assert wheels.max() <= 15.0 + 1e-9  # without the limit: hundreds of rad/s


def test_the_limit_is_a_torque_controller_key():
    cluster = make_cluster_for("two", 2)
    assert (
        make_controller(
            {"kind": "smc", "wheel_speed_limit_radps": 8.0}, cluster
        ).wheel_speed_limit_radps
        == 8.0
    )
    with pytest.raises(ConfigError, match="torque controllers only"):
        make_controller({"kind": "pd", "wheel_speed_limit_radps": 8.0}, cluster)
    with pytest.raises(ConfigError, match="velocity' only"):
        make_controller(
            {"kind": "smc", "actuation": "torque", "wheel_speed_limit_radps": 8.0}, cluster
        )
