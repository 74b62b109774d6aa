"""Formation operations in lockstep runs (docs/formations.md): a scheduled shape change, a
robot lost and taken back in, three robots becoming two; contacts judged on ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.formation import quintic
from sim.runner import run_scenario
from sim.scenario import load_scenario, parse_scenario


def test_a_scheduled_change_follows_the_quintic_and_settles():
    overrides = [
        "duration_s=24",
        "disturbances=[]",
        "faults=[]",
        "schedule=[{at_s=6.0, over_s=5.0, set={d_c=0.40}}]",
    ]
    result = run_scenario(load_scenario("line-pd", overrides=overrides, seed=1))
    trace, metrics = result.trace, result.metrics
    d = result.names.index("d_c")
    # the tracked reference is the quintic from 0.25 to 0.40, to 1e-9
    for ref_t, value in zip(trace.reference_t_s, trace.reference[:, d]):
        tau = min(1.0, max(0.0, (ref_t - 6.0) / 5.0))
        assert abs(value - (0.25 + 0.15 * quintic(tau)[0])) < 1e-9
    (change,) = metrics["transitions"]
    assert change["start_s"] == pytest.approx(6.0, abs=0.03)
    assert change["step"]["d_c"] == pytest.approx(0.15, abs=1e-9)
    assert change["overshoot"]["d_c"] < 0.05  # the target: under 5 % of the step
    assert change["settled_s"]["d_c"] is not None  # within 2 % of the step, and stays
    assert metrics["collisions"] == 0
    assert set(trace.mode) == {"running"}
    assert metrics["reforms"] == 0


def test_a_formation_opens_for_a_gate_and_closes_again():
    overrides = [
        "duration_s=30",
        "disturbances=[]",
        "faults=[]",
        "schedule=[{at_s=4.0, over_s=4.0, set={d_c=0.45}}, {at_s=14.0, over_s=4.0, shape=[0.25]}]",
    ]
    result = run_scenario(load_scenario("line-pd", overrides=overrides, seed=1))
    trace, metrics = result.trace, result.metrics
    d = result.names.index("d_c")
    ref_t = trace.reference_t_s
    for at_s, value in ((3.9, 0.25), (10.0, 0.45), (13.9, 0.45), (20.0, 0.25)):
        j = int(np.searchsorted(ref_t, at_s))
        assert trace.reference[j, d] == pytest.approx(value, abs=1e-9)
    opened, closed = metrics["transitions"]
    assert opened["step"]["d_c"] == pytest.approx(0.20) and closed["step"]["d_c"] == pytest.approx(
        -0.20
    )
    for change in (opened, closed):
        assert change["overshoot"]["d_c"] < 0.05 and change["settled_s"]["d_c"] is not None
    assert metrics["collisions"] == 0


def _ring(n: int, radius_m: float) -> list[str]:
    """[[robots]] overrides: n robots on a circle, facing +y (the reference's heading)."""
    robots = []
    for i in range(n):
        angle = 2.0 * math.pi * i / n
        x, y = radius_m * math.cos(angle), radius_m * math.sin(angle)
        robots.append('{id="r%d", pose=[%.4f, %.4f, 1.5708]}' % (i + 1, x, y))
    return robots


def _n_cluster_scenario(n: int, faults: str, duration_s: float) -> dict:
    radius_m = 0.6
    # an n cluster's shape for robots on that circle (robot 1 on the body +x axis)
    shape = []
    for k in range(2, n + 1):
        angle = 2.0 * math.pi * (k - 1) / n
        u, w = radius_m * math.cos(angle), radius_m * math.sin(angle)
        shape += [u, w] if k < n else [u]
    return {
        "name": "ring",
        "duration_s": duration_s,
        "seed": 4,
        "cluster": {"kind": "n", "degraded_mode": "reform", "reform_after_s": 1.0},
        "robots": [
            {
                "id": "r%d" % (i + 1),
                "pose": [
                    radius_m * math.cos(2 * math.pi * i / n),
                    radius_m * math.sin(2 * math.pi * i / n),
                    1.5708,
                ],
            }
            for i in range(n)
        ],
        "controller": {"kind": "pd"},
        "reference": {
            "kind": "line",
            "origin": [0.0, 0.0],
            "velocity_mps": [0.0, 0.05],
            "heading_rad": 0.0,
            "shape": shape,
        },
        "faults": faults,
    }


@pytest.mark.slow
def test_an_n_cluster_re_forms_without_a_lost_robot_and_takes_it_back():
    # r5 is the rearmost robot: the formation leaves its last pose (an obstacle to the
    # safety filter) behind instead of driving through it
    faults = [
        {"robot": "r5", "start_s": 5.0, "end_s": 20.0, "partition": True, "direction": "both"}
    ]
    scenario = parse_scenario(_n_cluster_scenario(5, faults, 34.0))
    result = run_scenario(scenario)
    trace, metrics = result.trace, result.metrics
    modes = trace.mode
    assert "reformed" in modes
    assert modes[-1] == "running"
    assert metrics["reforms"] == 2  # lost, then taken back in
    lost, back = metrics["reform_events"]
    assert lost["robots"] == 4 and back["robots"] == 5
    assert lost["reform_time_s"] is not None
    assert lost["settled_s"] is not None and back["settled_s"] is not None
    assert metrics["collisions"] == 0
    # the formation settles again with all five (truth, the configured cluster)
    assert trace.formation_settled[-1]


@pytest.mark.slow
def test_three_robots_losing_one_become_a_two_robot_cluster():
    overrides = [
        "duration_s=20",
        "disturbances=[]",
        "cluster.degraded_mode=reform",
        "cluster.reform_after_s=1.0",
        'faults=[{robot="r3", start_s=4.0, end_s=20.0, partition=true, direction="both"}]',
    ]
    scenario = load_scenario("thesis/line-bafc-three", overrides=overrides, seed=2)
    result = run_scenario(scenario)
    trace, metrics = result.trace, result.metrics
    assert metrics["reforms"] == 1
    assert trace.mode[-1] == "reformed"
    current, rows = trace.formation[-1]
    assert current.names[3] == "d_c" and len(rows) == 2
    assert metrics["reform_events"][0]["settled_s"] is not None
    assert metrics["collisions"] == 0
    assert np.isnan(trace.error[-1]).all()  # (no longer the three-robot cluster)


def test_cluster_sim_run_reports_a_re_formed_run_without_a_traceback():
    """The table printed None errors (the configured cluster's variables after the
    re-forming) with %f: a TypeError traceback."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "clusterspace", "--log-level", "WARNING", "sim", "run"]
    argv += ["thesis/line-bafc-three", "--set", "duration_s=12"]
    argv += ["--set", "cluster.degraded_mode=reform", "--set", "cluster.reform_after_s=1.0"]
    argv += ["--set", 'faults=[{robot="r3", start_s=3.0, end_s=12.0, partition=true}]']
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert "formation:" in done.stdout and "re-formed at" in done.stdout
    assert "(lost r3): 2 robots" in done.stdout


def test_a_re_forming_settles_no_earlier_than_its_transition_ends_on_the_reference_clock():
    """With the time scale at 0.5 a 1 s transition ends 2 s after it began: settling was
    judged from 1 s after it (the run's clock), inside the transition."""
    from types import SimpleNamespace

    from sim.metrics import formation_metrics

    t = np.arange(0.0, 6.0, 0.1)
    trace = SimpleNamespace(
        t_s=t,
        reference_t_s=0.5 * t,
        formation_settled=np.ones(len(t), dtype=bool),
        reference=np.zeros((len(t), 4)),
        cluster=np.zeros((len(t), 4)),
        error=np.zeros((len(t), 4)),
    )
    event = {
        "kind": "reform",
        "why": "lost r3",
        "t_s": 1.0,
        "reference_t_s": 0.5,
        "lost_at_s": 0.5,
        "members": ["r1", "r2"],
        "duration_s": 1.0,
        "straight_time_s": 0.4,
    }
    metrics = formation_metrics(trace, ("x_c", "y_c", "Q_c", "d_c"), (0, 0, 1, 0), [event])
    (row,) = metrics["reform_events"]
    assert row["settled_s"] == pytest.approx(3.0, abs=1e-9)
    assert metrics["reform_time_s"] == pytest.approx(2.5, abs=1e-9)
