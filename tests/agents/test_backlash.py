"""Backlash compensation: the play operator, and its benefit on a simulated EV3 with play."""

import math

import pytest

from agents.backlash import PlayOperator
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from sim.backend import SimBackend
from sim.plant import PlantParams, RobotPlant

PLAY = math.radians(3.0)


def test_width_zero_is_the_identity():
    op = PlayOperator(0.0)
    for x in (0.0, 0.3, -0.2, 5.0, 4.9):
        assert op.update(x) == x


def test_the_play_is_crossed_before_the_output_moves():
    # width w = 0.2 rad: the output y follows the input x only when x leaves the band
    # [y - w/2, y + w/2] = [y - 0.1, y + 0.1]
    op = PlayOperator(0.2)
    assert op.update(1.0) == 1.0  # first sample: y = x (the gear starts mid-play)
    assert op.update(1.1) == 1.0  # x = 1.1 <= y + 0.1 = 1.1: still inside, y stays 1.0
    assert op.update(1.5) == pytest.approx(1.4)  # pushing forward: y = x - 0.1 = 1.4
    # reversal: x must come down to y - 0.1 = 1.3 before y moves (the whole play, 0.2)
    assert op.update(1.35) == pytest.approx(1.4)  # 1.35 > 1.3: inside
    assert op.update(1.3) == pytest.approx(1.4)  # 1.3 = 1.3: at the edge, still 1.4
    assert op.update(1.0) == pytest.approx(1.1)  # pushing backward: y = x + 0.1 = 1.1
    # second reversal: up to y + 0.1 = 1.2 without moving, then y = x - 0.1
    assert op.update(1.2) == pytest.approx(1.1)
    assert op.update(1.6) == pytest.approx(1.5)  # 1.6 - 0.1 = 1.5
    op.reset()
    assert op.update(7.0) == 7.0  # after reset the next sample starts mid-play again


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf])
def test_bad_widths_are_rejected(bad):
    with pytest.raises(ValueError, match="backlash"):
        PlayOperator(bad)


def odometry_error_after_reversals(backlash_rad, encoder_resolution_rad=0.0):
    """Drive 1 s forward, 1 s back, ... on a plant with 3 degrees of play; return |odom - truth|."""
    config = AGENT_SCHEMA.defaults()._replace(backlash_rad=backlash_rad)
    plant = RobotPlant(
        PlantParams(backlash_rad=PLAY, encoder_resolution_rad=encoder_resolution_rad)
    )
    core = AgentCore(config, SimBackend(plant))
    seq = 0
    for k in range(1000):  # 10 s at 100 Hz
        t = 0.01 * k
        if k % 10 == 0:
            seq += 1
            core.offer_command(seq, (0.05 if int(t) % 2 == 0 else -0.05, 0.0), 0.25, t)
        core.tick(t)
    x_odom = core.pose[0]
    return abs(x_odom - plant.pose[0])


def test_compensation_removes_the_play_from_odometry():
    """Uncompensated, the odometry is off by about half the play at the wheel rim (the
    reversals alternate, so it does not accumulate); compensated, exact encoders make the
    odometry exact, and 1-degree encoders leave less than half the raw error."""
    raw = odometry_error_after_reversals(0.0)
    assert raw > 0.3 * PLAY * 0.028
    assert odometry_error_after_reversals(PLAY) < 1e-9
    one_degree = math.radians(1.0)
    assert odometry_error_after_reversals(PLAY, one_degree) < 0.5 * odometry_error_after_reversals(
        0.0, one_degree
    )
