"""``cluster bench``'s safety parts (clusterspace/bench/safety.py): the crowded scene really
crowds (constraints act from the first step), our filter keeps it safe there (checked from
the poses, not from the filter's own bookkeeping), and the parts give the keys BENCHMARKS.md
reads - or an error for the anchor when cvxopt is missing."""

import sys

import numpy as np
import pytest

from agents.drive import saturate_wheels, twist_to_wheels, wheels_to_twist
from clusterspace.bench import safety as bench_safety
from clusterspace.bench import suite
from protocol import ev3

GAIN = bench_safety.settings().gain
LOOK_M = bench_safety.settings().lookahead_m
D_M = bench_safety.safety_distance_m()


def _executed(command):
    """The commands as the agents drive them: both wheels scaled to the limit
    (agents.drive.saturate_wheels, the EV3's geometry)."""
    out = []
    for v, w in command:
        left, right = twist_to_wheels(v, w, ev3.WHEEL_RADIUS_M, ev3.WHEEL_SEPARATION_M)
        left, right, _ = saturate_wheels(left, right, ev3.MAX_WHEEL_SPEED_RADPS)
        out.append(wheels_to_twist(left, right, ev3.WHEEL_RADIUS_M, ev3.WHEEL_SEPARATION_M))
    return np.array(out, dtype=float).reshape(-1, 2)


def _points_and_velocities(poses, command):
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    p = poses[:, :2] + LOOK_M * np.column_stack([c, s])
    v, w = _executed(command).T
    return p, np.column_stack([c * v - LOOK_M * s * w, s * v + LOOK_M * c * w])


def _excess(poses, command):
    """The largest excess over every pair's barrier row ``-2 dp^T (u_i - u_j) <= gain h``
    (a pair already inside its margin, h < 0, at least must not close), m^2/s."""
    n = poses.shape[0]
    p, u = _points_and_velocities(poses, command)
    i, j = np.triu_indices(n, 1)
    dp = p[i] - p[j]
    h = np.sum(dp * dp, axis=1) - D_M**2
    lhs = -2.0 * np.sum(dp * (u[i] - u[j]), axis=1)
    return float(np.max(lhs - np.maximum(GAIN * h, 0.0)))


def _check_safe_run(n, seed, steps):
    run = bench_safety.closed_loop(n, seed, steps)
    assert len(run["times_s"]) == steps
    changed = 0
    for (poses, nominal), out in zip(run["inputs"], run["outputs"]):
        assert _excess(poses, out) <= 1e-9
        i, j = np.triu_indices(n, 1)
        centres = np.hypot(*(poses[i, :2] - poses[j, :2]).T)
        assert np.min(centres) > 2 * bench_safety.BODY_RADIUS_M  # no two bodies touch
        p, _ = _points_and_velocities(poses, out)
        assert np.min(np.hypot(*(p[i] - p[j]).T)) >= D_M - 1e-3  # 25 ms holds: a hair
        changed += not np.array_equal(out, nominal)
    assert changed == steps  # the scene keeps the filter busy at every step
    return run


@pytest.mark.parametrize("n", [2, 10])
def test_crowded_scene_starts_safe_and_its_nominal_is_not(n):
    poses = bench_safety.crowded_scene(n, 3)
    nominal = bench_safety.nominal_command(poses, LOOK_M)
    p, _ = _points_and_velocities(poses, nominal)
    i, j = np.triu_indices(n, 1)
    assert np.min(np.hypot(*(p[i] - p[j]).T)) > D_M  # every h > 0 at the start
    assert _excess(poses, nominal) > 0.0  # the nominal breaks a barrier row


@pytest.mark.parametrize("n", [2, 10])
def test_our_filter_keeps_the_crowd_safe(n):
    _check_safe_run(n, 0, 40)


def test_anchor_part_is_an_error_without_cvxopt(monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxopt", None)  # import cvxopt raises ImportError
    out = suite.safety_anchor_step_us(True)
    assert list(out) == ["error"] and "cvxopt" in out["error"]


@pytest.mark.slow
def test_quick_parts_give_every_key_and_100_robots_stay_safe():
    bench_safety.closed_loops.cache_clear()
    ours = suite.safety_step_us(True)
    anchor = suite.safety_anchor_step_us(True)  # cvxopt is in the dev extra
    for part in (ours, anchor):
        assert set(part) == {"2", "10", "100"}, part
        for row in part.values():
            assert 0 < row["p50"] <= row["p99"], row
            assert row["steps"] >= 3
    assert anchor["100"]["pairs"] == 4950
    _check_safe_run(100, 0, 16)
    table = "\n".join(
        suite._safety_lines(
            {"safety_step_us": ours, "safety_anchor_step_us": anchor}, lambda key: None
        )
    )
    assert "anchor / ours at 100 robots" in table
