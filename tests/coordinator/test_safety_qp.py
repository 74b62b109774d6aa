"""coordinator.safety.solve_qp (DAQP) and its warm start: the exact optimum of the filter's QP
(checked against the KKT conditions, not against another solver), None when the constraints
are infeasible; a warm start, right or wrong, changes the time, never the answer."""

import numpy as np
import pytest

from benchmarks.qp_solvers import crowded_instance, exact_solution
from coordinator import safety
from coordinator.safety import solve_qp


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


def test_lists_and_non_contiguous_arrays_are_converted():
    u_hat, a, b = crowded_instance(5, 0)
    expected = solve_qp(u_hat, a, b)
    wide = np.zeros((a.shape[0], 2 * a.shape[1]))
    wide[:, ::2] = a  # a view with stride 2
    np.testing.assert_array_equal(solve_qp(list(u_hat), wide[:, ::2], list(b)), expected)


@pytest.mark.parametrize("m", [5, 30])
def test_any_warm_start_gives_the_cold_optimum(m):
    rng = np.random.default_rng(m)
    for seed in range(3):
        u_hat, a, b = crowded_instance(m, seed)
        cold, active = safety._daqp(u_hat, a, b)
        assert cold is not None and active is not None and active.any()
        exact = exact_solution(u_hat, a, b, [cold], tol=1e-12)
        assert exact is not None
        guesses = [
            active,  # the optimal set: the best case
            ~active,  # every other row: far too many, most of them wrong
            rng.random(len(b)) < 0.3,  # noise
            np.roll(active, 1),  # a neighbouring tick's, shifted
        ]
        for guess in guesses:
            x = solve_qp(u_hat, a, b, warm=guess)
            assert x is not None
            np.testing.assert_allclose(x, exact, atol=1e-9)


def test_a_warm_start_on_infeasible_rows_still_gives_none():
    a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    b = np.array([-1.0, -1.0, 1.0])
    assert solve_qp(np.zeros(2), a, b, warm=np.array([True, False, True])) is None
