"""benchmarks/qp_solvers.py: the instances are the crowded scenes they claim to be, the fastest
point speed is the parallelogram's vertex, and the wrapper it times as the winner is the
filter's own (whose tests are tests/coordinator/test_safety_qp.py)."""

import numpy as np
import pytest

from benchmarks import qp_solvers
from benchmarks.qp_solvers import SAFETY_DISTANCE_M, crowded_instance, fastest_mps, wheel_rows
from coordinator import safety


def test_fastest_point_speed_is_a_parallelogram_vertex():
    rows = wheel_rows(0.7, 0.05, 0.118)
    limits = np.array([0.42, 0.42])
    s = fastest_mps(rows, limits)
    # straight ahead at the rim speed (both wheels at the limit) is one vertex: |u| = 0.42
    assert s >= 0.42 - 1e-12
    rng = np.random.default_rng(0)
    for u in rng.uniform(-1.0, 1.0, size=(2000, 2)):
        if np.all(np.abs(rows @ u) <= limits):
            assert np.hypot(*u) <= s + 1e-12


def test_crowded_scene_starts_safe():
    u_hat, a, b = crowded_instance(30, 1)
    assert np.all(b >= 0.0)  # u = 0 is feasible: every h >= 0
    assert SAFETY_DISTANCE_M == pytest.approx(0.35)


def test_the_timed_winner_is_the_filters_solver():
    assert qp_solvers.solve_qp is safety.solve_qp
