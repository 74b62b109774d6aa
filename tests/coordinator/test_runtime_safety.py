"""The coordinator runtime calls the safety filter after every controller: singular
configurations are escaped instead of frozen, a missing robot is an obstacle, and the
filter can be switched off.  Real runtime, in-process bus, states injected as frames."""

import logging
import math

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.config import COORDINATOR_SCHEMA, load_coordinator_config
from coordinator.controllers import make_controller
from coordinator.modes import Mode
from coordinator.reference import ConstantReference
from coordinator.runtime import CoordinatorRuntime
from coordinator.safety import point_twist
from protocol import codec
from protocol.errors import ConfigError
from protocol.inproc import InProcBus
from protocol.messages import State


class Cluster:
    """A coordinator whose robots' states the test writes."""

    def __init__(self, kind, ids, reference_pose, safety=None):
        self.bus = InProcBus()
        self.ids = ids
        config = COORDINATOR_SCHEMA.update(
            COORDINATOR_SCHEMA.defaults(),
            {"robots": ids, "kind": kind, "safety": safety or {}, "state_timeout_s": 0.3},
        )
        cluster = make_cluster_for(kind, len(ids))
        self.runtime = CoordinatorRuntime(
            config,
            cluster,
            make_controller({"kind": "pd"}, cluster),
            ConstantReference(reference_pose),
            self.bus.coordinator_link(),
        )
        self.links = {rid: self.bus.agent_link(rid) for rid in ids}
        self.seq = 0

    def tick(self, now_s, poses, only=None):
        """Send a state per robot (of ``only`` if given) at ``poses``, tick; return the
        commands (n, 2)."""
        self.seq += 1
        for rid in only or self.ids:
            state = State(
                id=rid,
                seq=self.seq,
                t=now_s,
                pose=list(poses[rid]),
                twist=[0.0, 0.0],
                wheel_speeds=[0.0, 0.0],
                cmd_seq=-1,
                flags=[],
            )
            self.links[rid].send("state", codec.encode(state), now_s)
        self.runtime.step(now_s)
        return np.array(self.runtime.last_command, dtype=float)


COLLINEAR = {"a": (-0.5, 0.0, 0.0), "b": (0.0, 0.0, 0.0), "c": (0.5, 0.0, 0.0)}
TRIANGLE_REFERENCE = (0.0, 0.3, 0.0, 0.9, 0.6, 0.6)


def test_a_cluster_that_reaches_a_singular_configuration_is_moved_out_and_resumes(caplog):
    sim = Cluster("three", ["a", "b", "c"], TRIANGLE_REFERENCE)
    with caplog.at_level(logging.WARNING, logger="coordinator.runtime"):
        first = sim.tick(0.0, COLLINEAR)
        second = sim.tick(0.025, COLLINEAR)
    assert sim.runtime.mode is Mode.RUNNING
    assert sim.runtime.singular and sim.runtime.singular_escapes == 1  # one episode
    assert np.abs(first).max() > 0.0 and np.abs(second).max() > 0.0  # not a freeze
    # the middle robot's point leaves the line to one side, the outer ones to the other
    poses = np.array([COLLINEAR[k] for k in "abc"])
    u = point_twist(poses, first, sim.runtime.safety_settings.lookahead_m)
    assert u[1, 1] * u[0, 1] < 0.0 and u[1, 1] * u[2, 1] < 0.0
    assert sum("singular configuration" in r.getMessage() for r in caplog.records) == 1
    # once the robots form a triangle, the controller is back
    regular = {"a": (-0.5, 0.0, 0.0), "b": (0.0, 0.2, 0.0), "c": (0.5, 0.0, 0.0)}
    sim.tick(0.05, regular)
    assert not sim.runtime.singular and sim.runtime.singular_escapes == 1
    assert sim.runtime.counters()["safety"]["singular_escapes"] == 1


def test_coincident_robots_are_moved_apart_not_frozen():
    sim = Cluster("two", ["r1", "r2"], (0.0, 0.0, 0.0, 0.3))
    same = {"r1": (0.0, 0.0, 0.0), "r2": (0.0, 0.0, 0.0)}
    command = sim.tick(0.0, same)
    assert sim.runtime.singular_escapes == 1
    u = point_twist(np.array([same["r1"], same["r2"]]), command, 0.04)
    assert np.dot(u[0], u[1]) < 0.0  # opposite ways


def test_a_missing_robot_is_an_obstacle_the_others_do_not_drive_into():
    # r1 is asked to drive to where r2 stands; r2 then goes silent (stale)
    ids = ["r1", "r2"]
    poses = {"r1": (0.0, 0.0, 0.0), "r2": (0.45, 0.0, math.pi)}
    sim = Cluster("two", ids, (0.5, 0.0, 0.0, 0.05), safety={"margin_m": 0.05})
    sim.tick(0.0, poses)
    command = None
    for k in range(1, 30):  # r2 silent from here: degraded (hold) after state_timeout_s
        command = sim.tick(0.025 * k, poses, only=["r1"])
    assert sim.runtime.mode is Mode.DEGRADED
    assert command is not None and command[1].tolist() == [0.0, 0.0]  # r2 told to stop
    # r1 never closes on r2's last reported place beyond the barrier's rate
    p = np.array([poses["r1"][:2], poses["r2"][:2]]) + 0.04 * np.array([[1.0, 0.0], [-1.0, 0.0]])
    u = point_twist(np.array([poses["r1"], poses["r2"]]), command, 0.04)
    dp = p[0] - p[1]
    d = 2 * (0.10 + 0.04) + 0.05
    h = float(dp @ dp - d * d)
    assert -2.0 * float(dp @ u[0]) <= 4.0 * h + 1e-9


def test_switched_off_the_commands_are_the_controllers_own():
    poses = {"r1": (0.0, 0.0, 0.0), "r2": (0.25, 0.0, 0.0)}
    on = Cluster("two", ["r1", "r2"], (0.0, 0.0, 0.0, 0.02))
    off = Cluster("two", ["r1", "r2"], (0.0, 0.0, 0.0, 0.02), safety={"enabled": False})
    a, b = on.tick(0.0, poses), off.tick(0.0, poses)
    assert on.runtime.counters()["safety"]["enabled"] is True
    assert off.runtime.counters()["safety"]["enabled"] is False
    assert not np.array_equal(a, b)  # squeezing to 4 cm: the filter acts
    assert off.runtime.last_safety is None and on.runtime.last_safety.active.any()
    assert on.runtime.tracks["r1"].safety_active


@pytest.mark.parametrize(
    "overrides,named",
    [
        (["safety.margin_m=-1"], "safety.margin_m"),
        (["safety.gain=0"], "safety.gain"),
        (["safety.speed=1"], "speed"),
        (["safety.enabled=maybe"], "safety.enabled"),
    ],
)
def test_bad_safety_settings_are_one_line_errors_naming_the_key(overrides, named):
    with pytest.raises(ConfigError, match=named) as info:
        load_coordinator_config(overrides=overrides)
    assert "\n" not in str(info.value)


def test_safety_settings_from_set_reach_the_filter():
    config = load_coordinator_config(overrides=["safety.margin_m=0.08", "safety.enabled=true"])
    cluster = make_cluster_for("two", 2)
    runtime = CoordinatorRuntime(
        config,
        cluster,
        make_controller({"kind": "pd"}, cluster),
        ConstantReference((0.0, 0.0, 0.0, 0.3)),
        InProcBus().coordinator_link(),
    )
    assert runtime.safety is not None and runtime.safety.margin_m == 0.08
