"""The resilience sweep (sim/sweep.py): grid structure, faults on the links, reproducibility."""

import json
import math

import pytest

from protocol.errors import ConfigError
from sim import sweep as sw
from tests.sim.sweep_checks import TINY


def deterministic(result):
    """The sweep without its wall-clock values (the only ones allowed to differ)."""
    cells = [{k: v for k, v in cell.items() if k != "wall_time_s"} for cell in result["cells"]]
    config = {k: v for k, v in result["config"].items() if k != "workers"}
    return json.dumps({"config": config, "cells": cells}, sort_keys=True)


def cell(result, loss, delay_s, compensation=False):
    (out,) = [
        c
        for c in result["cells"]
        if c["loss"] == loss and c["delay_s"] == delay_s and c["delay_compensation"] == compensation
    ]
    return out


@pytest.mark.slow
def test_structure(tiny):
    assert tiny["config"]["controllers"] == ["pd"]
    assert tiny["config"]["loss"] == [0.0, 0.2]
    assert tiny["config"]["delay_s"] == [0.0, 0.1]
    assert tiny["config"]["compare_delay_compensation"] == [False, True]
    assert [
        (c["controller"], c["delay_compensation"], c["loss"], c["delay_s"]) for c in tiny["cells"]
    ] == [
        ("pd", comp, loss, delay)
        for comp in (False, True)
        for loss in (0.0, 0.2)
        for delay in (0.0, 0.1)
    ]
    for c in tiny["cells"]:
        assert c["completed"] is True and c["error"] is None
        assert c["diverged"] is False
        assert c["jitter_s"] == pytest.approx(0.2 * c["delay_s"])
        for stat in ("rms", "final"):
            assert set(c[stat]) == {"centre", "heading", "shape"}
            assert all(math.isfinite(v) and v >= 0.0 for v in c[stat].values())
        assert set(c["watchdog_trips"]) == {"r1", "r2"}
        assert c["watchdog_trips_total"] == sum(c["watchdog_trips"].values())
        assert 0.0 <= c["degraded_fraction"] <= 1.0
        assert set(c["network"]) == {"sent", "delivered", "dropped", "duplicated", "in_flight"}
    json.dumps(tiny, allow_nan=False)  # strict JSON


@pytest.mark.parametrize("compensation", [False, True])
def test_the_faults_reach_both_directions_of_every_link(tiny, compensation):
    cell_of = lambda loss, delay: cell(tiny, loss, delay, compensation)  # noqa: E731
    clean = cell_of(0.0, 0.0)["network"]
    assert clean["sent"] > 0
    assert clean["dropped"] == 0 and clean["in_flight"] == 0
    assert clean["delivered"] == clean["sent"]
    lossy = cell_of(0.2, 0.0)["network"]
    # states (robot -> coordinator) and commands (coordinator -> robot) are about half the
    # traffic each: 20 % of all frames lost means both directions lose theirs
    assert 0.15 < lossy["dropped"] / lossy["sent"] < 0.25
    assert lossy["in_flight"] == 0
    late = cell_of(0.0, 0.1)["network"]
    assert late["dropped"] == 0
    # frames still held in the delay queues at the end: ~100 ms of traffic of four channels
    assert late["in_flight"] >= 10
    both = cell_of(0.2, 0.1)["network"]
    assert both["dropped"] > 0 and both["in_flight"] > 0


@pytest.mark.slow
def test_the_same_seed_reproduces_the_same_numbers(tiny):
    again = sw.run_sweep(workers=1, **TINY)  # in-process: the pool changes nothing either
    assert deterministic(again) == deterministic(tiny)
    seeds = [c["seed"] for c in tiny["cells"] if c["delay_compensation"] is False]
    assert len(set(seeds)) == len(seeds)
    assert seeds[0] == sw.cell_seed(1, 0.0, 0.0)  # the base scenario's seed is 1
    # compensation on and off meet the same lost frames
    for loss in (0.0, 0.2):
        for delay in (0.0, 0.1):
            off, on = cell(tiny, loss, delay, False), cell(tiny, loss, delay, True)
            assert off["seed"] == on["seed"]
            assert off["network"]["dropped"] == on["network"]["dropped"]


def test_delay_does_not_improve_pd_at_zero_loss_without_compensation(tiny):
    # A steady centre error of about v * delay: the coordinator sees states 100 ms old while
    # the reference moves at 0.1 m/s, so the robots end up ~10 mm off the reference.
    clean, late = cell(tiny, 0.0, 0.0), cell(tiny, 0.0, 0.1)
    for stat in ("rms", "final"):
        assert late[stat]["centre"] > clean[stat]["centre"] + 0.005
    # (the shape error is not asserted: in 8 s runs its change with delay is ~0.1 mm, noise)


def test_delay_compensation_removes_most_of_that_centre_error(tiny):
    # the coordinator predicts each pose forward by its age plus the command round trip
    off, on = cell(tiny, 0.0, 0.1, False), cell(tiny, 0.0, 0.1, True)
    assert on["rms"]["centre"] < 0.5 * off["rms"]["centre"]


def test_formation_errors_definition():
    import numpy as np

    t = np.arange(0.0, 10.0, 0.5)
    error = np.zeros((len(t), 4))
    error[:, 0], error[:, 1] = 3.0, 4.0  # centre error 5 everywhere
    error[:, 2] = -0.1  # heading
    error[t >= 8.0, 3] = 2.0  # shape: 2 in the last 2 s only
    out = sw.formation_errors(
        t, error, ("x_c", "y_c", "Q_c", "d_c"), settle_s=6.0, final_window_s=1.5
    )
    assert out["rms"]["centre"] == pytest.approx(5.0)
    assert out["rms"]["heading"] == pytest.approx(0.1)
    # samples at 6.0 .. 9.5 (8 of them), 4 with shape error 2
    assert out["rms"]["shape"] == pytest.approx(math.sqrt(4 * 4.0 / 8))
    assert out["final"]["shape"] == pytest.approx(2.0)  # samples at 8.5, 9.0, 9.5


@pytest.mark.parametrize(
    "changes",
    [
        dict(controllers=("nope",)),
        dict(controllers=()),
        dict(loss=(1.0,)),
        dict(loss=(-0.1,)),
        dict(delay_s=(-0.05,)),
        dict(settle_s=8.0),
        dict(workers=0),
        dict(overrides=("controller.kind=smc",)),
        dict(overrides=("faults.0.loss=0.5",)),
        dict(overrides=("cluster.nope=1",)),
        dict(overrides=("cluster.delay_compensation=false",)),  # the comparison sets it
    ],
)
def test_bad_arguments_raise_config_error(changes):
    with pytest.raises(ConfigError):
        sw.run_sweep(**{**TINY, "workers": 1, **changes})


def test_overrides_reach_every_cell():
    grid = {
        **TINY,
        "loss": (0.0,),
        "delay_s": (0.0, 0.1),
        "duration_s": 2.0,
        "settle_s": 0.0,
        "workers": 1,
    }
    plain = sw.run_sweep(**grid)
    slow = sw.run_sweep(**{**grid, "overrides": ("cluster.control_period_s=0.05",)})
    assert slow["config"]["overrides"] == ["cluster.control_period_s=0.05"]
    for a, b in zip(plain["cells"], slow["cells"]):
        # commands at 20 Hz instead of 40 Hz: fewer frames on the links of every cell
        assert b["network"]["sent"] < a["network"]["sent"]
