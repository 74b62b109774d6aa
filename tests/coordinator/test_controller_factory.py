"""One factory builds every controller; torque controllers need an integrator or a sink."""

import math

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.config import COORDINATOR_SCHEMA
from coordinator.controllers import (
    ACTUATIONS,
    CONTROLLER_KINDS,
    ClusterPD,
    KinematicController,
    make_controller,
)
from coordinator.modes import Mode
from coordinator.reference import LineReference
from coordinator.runtime import CoordinatorRuntime
from protocol import codec
from protocol.errors import ConfigError
from protocol.inproc import InProcBus
from protocol.messages import State

TWO = make_cluster_for("two", 2)


def test_kinds_and_actuations():
    assert {"pd", "kinematic"} <= set(CONTROLLER_KINDS)
    assert ACTUATIONS == ("velocity", "torque")
    assert isinstance(make_controller({}, TWO), ClusterPD)
    assert isinstance(
        make_controller({"kind": "kinematic", "k": [1, 2, 3]}, TWO), KinematicController
    )


def test_defaults_are_sized_to_the_cluster():
    three = make_cluster_for("three", 3)
    assert len(make_controller({"kind": "pd"}, three).gains.kp) == three.n_pose == 6


@pytest.mark.parametrize(
    "spec,named",
    [
        ({"kind": "pid"}, "pid"),
        ({"kind": "pd", "kq": 1}, "kq"),
        ({"kind": "kinematic", "k": [1, 2]}, "3 values"),
        ({"kind": "kinematic", "weights": [1, 1]}, "weights"),
        ({"kind": "pd", "actuation": "voltage"}, "actuation"),
        ({"kind": "pd", "actuation": "torque"}, "torque controller"),
        ({"kind": "pd", "integrator_gain": 2.0}, "integrator_gain"),
        ({"kind": "pd", "kp": [1.0, 1.0], "kd": [0.0, 0.0]}, "pose variables"),
    ],
)
def test_bad_specs_are_config_errors_naming_the_problem(spec, named):
    with pytest.raises(ConfigError, match=named):
        make_controller(spec, TWO)


class ConstantTorque:
    """A stand-in torque controller (the layer under test is the runtime above it)."""

    output = "torque"

    def initial_memory(self):
        return None

    def step(self, memory, measurement, reference, dt_s):
        n = len(measurement.twist) // 2
        return (
            np.full((n, 2), 0.01),
            memory,
            {"cluster": TWO.forward(measurement.r), "error": np.zeros(4)},
        )


def test_a_torque_controller_needs_a_sink_and_sends_no_commands():
    bus = InProcBus()
    config = COORDINATOR_SCHEMA.defaults()
    reference = LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2, shape=(0.25,)
    )
    with pytest.raises(ConfigError, match="torque"):
        CoordinatorRuntime(config, TWO, ConstantTorque(), reference, bus.coordinator_link())
    sink = lambda cmd, t: None  # noqa: E731
    with pytest.raises(ConfigError, match="torque actuation cannot run with the safety filter"):
        CoordinatorRuntime(
            config, TWO, ConstantTorque(), reference, bus.coordinator_link(), torque_sink=sink
        )
    config = COORDINATOR_SCHEMA.update(config, {"safety": {"enabled": False}})
    received = []
    runtime = CoordinatorRuntime(
        config,
        TWO,
        ConstantTorque(),
        reference,
        bus.coordinator_link(),
        torque_sink=lambda cmd, t: received.append((cmd, t)),
    )
    links = {rid: bus.agent_link(rid) for rid in ("r1", "r2")}
    for seq, (rid, pose) in enumerate((("r1", [0.2, 0, 1.57]), ("r2", [0, 0, 1.57])), 1):
        state = State(
            id=rid,
            seq=seq,
            t=0.0,
            pose=pose,
            twist=[0.0, 0.0],
            wheel_speeds=[0.0, 0.0],
            cmd_seq=-1,
            flags=[],
        )
        links[rid].send("state", codec.encode(state), 0.0)
    assert runtime.step(0.0) == Mode.RUNNING
    assert len(received) == 1 and received[0][0].shape == (2, 2)
    assert all(link.receive(0.0) == [] for link in links.values())  # no cmd frames


@pytest.mark.parametrize("kind", ["smc", "asmc", "fasmc"])
def test_torque_controllers_are_wrapped_for_velocity_agents(kind):
    from coordinator.controllers.smc import IntegratorFilter

    wrapped = make_controller({"kind": kind, "integrator_gain": 0.5}, TWO)
    assert isinstance(wrapped, IntegratorFilter) and wrapped.output == "twist"
    direct = make_controller({"kind": kind, "actuation": "torque"}, TWO)
    assert direct.output == "torque"
    with pytest.raises(ConfigError, match="integrator_gain"):
        make_controller({"kind": kind, "actuation": "torque", "integrator_gain": 0.5}, TWO)
