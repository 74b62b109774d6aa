"""The coordinator's degraded modes on simulated EV3 robots (lockstep, dynamics, noise)."""

import numpy as np
import pytest

from sim.runner import run_scenario
from sim.scenario import load_scenario


def partitioned_run(mode):
    overrides = [
        "duration_s=22",
        "disturbances=[]",
        "cluster.degraded_mode=%s" % mode,
        'faults=[{robot="r2", start_s=12.0, end_s=15.0, partition=true, direction="both"}]',
    ]
    return run_scenario(load_scenario("line-pd", overrides=overrides, seed=1))


@pytest.mark.parametrize("mode", ["hold", "stop"])
@pytest.mark.slow
def test_the_present_robot_keeps_its_place_without_turning(mode):
    trace = partitioned_run(mode).trace
    degraded = np.array([m == "degraded" for m in trace.mode])
    assert 2.5 < degraded.sum() * 0.025 < 3.0  # the 3 s partition less its detection
    first, last = np.flatnonzero(degraded)[[0, -1]]
    moved = trace.truth[last, 0] - trace.truth[first, 0]
    assert np.hypot(moved[0], moved[1]) < 0.01  # r1 waits in place (it rolls < 1 cm)
    assert abs(moved[2]) < 0.02  # and does not turn (before the fix: -6.1 rad in hold)
    assert np.all(trace.command[degraded, 0, 1] == 0.0)  # no yaw command at all
    assert np.all(np.abs(trace.command[degraded, 0, 0]) < 0.01)
    # afterwards the formation converges again on the line
    assert trace.mode[-1] == "running"
    assert np.all(np.abs(trace.error[-1]) < 0.01)


def test_torque_actuation_never_degrades():
    """Under torque actuation no command travels to the agents, so their watchdogs stay
    tripped: that must not count as "commands do not reach it" (it made every torque run
    of `make report` degraded, with zero torques)."""
    scenario = load_scenario("thesis/sinusoid-smc-two", overrides=["duration_s=5"])
    trace = run_scenario(scenario).trace
    assert set(trace.mode) == {"running"}


def test_the_first_commands_on_their_way_do_not_degrade_the_start():
    """With 200 ms each way the first states still carry the watchdog flag (no command has
    arrived yet): the cluster runs from the start instead of dropping to degraded."""
    overrides = [
        "duration_s=3",
        "disturbances=[]",
        'faults=[{robot="r1", start_s=0.0, end_s=3.0, delay_s=0.2, direction="both"},'
        ' {robot="r2", start_s=0.0, end_s=3.0, delay_s=0.2, direction="both"}]',
    ]
    trace = run_scenario(load_scenario("line-pd", overrides=overrides, seed=1)).trace
    assert "degraded" not in trace.mode
