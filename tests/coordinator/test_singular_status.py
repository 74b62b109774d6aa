"""A coordinator that cannot compute its cluster errors never says it runs: two robots at
one place (a singular two-robot cluster) are reported ``singular`` until they are apart,
and a robot lost meanwhile stops the cluster instead of crashing on the pose to hold
(issue 20: "running", zero errors and "converged: yes" for robots that never moved; a
``SingularConfigurationError`` traceback in ``hold_pose``)."""

import math

from coordinator.modes import Mode
from coordinator.runtime import SINGULAR
from tests.coordinator.test_runtime import Lockstep

SAME_POSE = {"r1": (0.0, 0.0, math.pi / 2), "r2": (0.0, 0.0, math.pi / 2)}


def test_robots_at_one_place_are_reported_singular_not_running():
    sim = Lockstep(poses=SAME_POSE)
    sim.run(0.05)
    assert sim.coordinator.mode == Mode.RUNNING  # every robot ok (the mode machine)...
    assert sim.status().mode == SINGULAR  # ...but no cluster error: not "running"
    assert sim.coordinator.formation_view().mode == SINGULAR
    # the robots are moved apart; once the cluster is regular it runs and says so
    for _ in range(100):
        sim.run(0.1)
        if sim.status().mode == "running":
            break
    status = sim.status()
    assert status.mode == "running" and not sim.coordinator.singular
    assert any(abs(e) > 0.0 for e in status.error)  # errors actually computed


def test_a_robot_lost_while_singular_stops_the_cluster_instead_of_crashing():
    sim = Lockstep(poses=SAME_POSE, degraded_mode="hold")
    sim.run(0.03)
    assert sim.coordinator.singular
    sim.frozen = {"r1", "r2"}  # both silent before they moved apart
    sim.run(1.0)  # degraded; their last poses are one place: no cluster pose to hold
    assert sim.coordinator.mode == Mode.DEGRADED
    assert sim.status().mode == "degraded"
    sim.frozen = {"r2"}  # r1 is back: it is told to stop, not driven
    sim.run(0.5)
    r1 = sim.agents["r1"]
    assert sim.coordinator.mode == Mode.DEGRADED
    assert "watchdog" not in r1.core.flags  # commanded...
    assert r1.core.watchdog.twist == (0.0, 0.0)  # ...to stand still
