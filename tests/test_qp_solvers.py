"""benchmarks/qp_solvers.py: the chosen solver's wrapper ``solve_qp`` gives the exact optimum of
the filter's QP (checked against the KKT conditions, not against another solver), None when
the constraints are infeasible, and the instances are the crowded scenes they claim to be."""

import numpy as np
import pytest

from benchmarks.qp_solvers import (
    SAFETY_DISTANCE_M,
    crowded_instance,
    exact_solution,
    fastest_mps,
    solve_qp,
    wheel_rows,
)


@pytest.mark.parametrize("m", [2, 5, 10, 30])
def test_solve_qp_is_the_exact_optimum_of_a_crowded_scene(m):
    for seed in range(3):
        u_hat, a, b = crowded_instance(m, seed)
        x = solve_qp(u_hat, a, b)
        assert x is not None and x.shape == (2 * m,)
        assert np.max(a @ x - b) <= 1e-12
        assert not np.all(a @ u_hat <= b)  # the nominal is unsafe: constraints are active
        exact = exact_solution(u_hat, a, b, [x], tol=1e-12)
        assert exact is not None  # x's active set meets every KKT condition
        np.testing.assert_allclose(x, exact, atol=1e-9)


def test_solve_qp_projects_onto_one_half_space_in_closed_form():
    u_hat = np.array([1.0, 2.0, -0.5])
    a = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    b = np.array([1.0, 10.0])
    x = solve_qp(u_hat, a, b)
    # only the first row is violated: x = u_hat - (a0 u_hat - b0) a0 / |a0|^2
    expected = u_hat - (3.0 - 1.0) * a[0] / 2.0
    np.testing.assert_allclose(x, expected, atol=1e-12)


def test_feasible_nominal_comes_back_and_no_rows_is_the_nominal():
    u_hat = np.array([0.1, -0.2])
    np.testing.assert_allclose(solve_qp(u_hat, np.array([[1.0, 0.0]]), np.array([1.0])), u_hat)
    out = solve_qp(u_hat, np.zeros((0, 2)), np.zeros(0))
    assert np.array_equal(out, u_hat)


def test_infeasible_constraints_give_none():
    # u_0 <= -1 and -u_0 <= -1 (u_0 >= 1)
    a = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert solve_qp(np.zeros(2), a, np.array([-1.0, -1.0])) is None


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
