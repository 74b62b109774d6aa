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


def compact_rows(a):
    """The dense rows ``a`` (each touching at most two robots' column pairs) as the
    filter's ``_CompactRows``."""
    k, m = a.shape
    blocks = a.reshape(k, m // 2, 2)
    touched = [np.nonzero(np.any(blocks[r] != 0.0, axis=1))[0] for r in range(k)]
    assert all(1 <= len(t) <= 2 for t in touched)
    first = np.array([t[0] for t in touched])
    second = np.array([t[-1] for t in touched])
    paired = np.array([r for r in range(k) if len(touched[r]) == 2], dtype=int)
    second_c = np.zeros((k, 2))
    second_c[paired] = blocks[paired, second[paired]]
    return safety._CompactRows(first, blocks[np.arange(k), first], second, second_c, paired)


@pytest.mark.parametrize("m", [10, 30, 100])
def test_active_set_newton_returns_the_optimum_or_nothing(m):
    rng = np.random.default_rng(7 + m)
    for seed in range(3):
        u_hat, a, b = crowded_instance(m, seed)
        rows = compact_rows(a)
        np.testing.assert_allclose(rows.times(u_hat.reshape(-1, 2)), a @ u_hat, atol=1e-15)
        exact = solve_qp(u_hat, a, b)
        active = b - a @ exact <= 1e-9 * (1.0 + np.abs(b))
        dropped = active & (rng.random(len(b)) < 0.1)  # a few rows left the set, ...
        extra = ~active & (rng.random(len(b)) < 0.02)  # ... a few joined it
        guesses = (active, active & ~dropped, active | extra, (active & ~dropped) | extra)
        for number, guess in enumerate(guesses):
            out = safety._active_set_newton(u_hat, rows, b, guess)
            if out is None:
                assert number > 0  # from the optimal set it gets there in one step
                continue  # the general solver's turn: allowed, never a wrong answer
            u, held = out
            np.testing.assert_allclose(u, exact, atol=1e-9)
            assert np.max(a @ u - b) <= 1e-9
            assert np.all(held <= active | (b - a @ exact <= 1e-7))


def test_active_set_newton_gives_up_on_infeasible_rows():
    # u_0 <= -1 and -u_0 <= -1 (u_0 >= 1): one robot, its two rows
    a = np.array([[1.0, 0.0], [-1.0, 0.0]])
    rows = compact_rows(a)
    b = np.array([-1.0, -1.0])
    for guess in ([True, False], [False, True], [True, True]):
        assert safety._active_set_newton(np.zeros(2), rows, b, np.array(guess)) is None


def test_components_label_each_node_with_its_components_smallest():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 120))
        e = int(rng.integers(0, 3 * safety.FEW_EDGES))  # both ways: union-find and hooking
        i, j = rng.integers(0, n, e), rng.integers(0, n, e)
        # the reference: repeated relaxation over the edges
        expected = list(range(n))
        changed = True
        while changed:
            changed = False
            for x, y in zip(i.tolist(), j.tolist()):
                low = min(expected[x], expected[y])
                if expected[x] != low or expected[y] != low:
                    expected[x] = expected[y] = low
                    changed = True
        np.testing.assert_array_equal(safety._components(n, i, j), expected)


@pytest.mark.parametrize("walled", [False, True])
def test_the_filters_warm_start_changes_no_command(walled):
    from clusterspace.bench import safety as bench_safety
    from coordinator.world import Arena, Circle, World

    n = 30
    run = bench_safety.closed_loop(n, 2, 15)
    geometry = [safety.RobotGeometry(body_radius_m=bench_safety.BODY_RADIUS_M)] * n
    world = None
    if walled:  # an arena just round the crowd and a post in it: obstacle rows act too
        xy = run["inputs"][0][0][:, :2]
        low, high = xy.min(axis=0) - 0.3, xy.max(axis=0) + 0.3
        post = Circle((float(xy[0, 0]) + 0.2, float(xy[0, 1]) + 0.2), 0.02)
        world = World(circles=(post,), arena=Arena(low[0], high[0], low[1], high[1]))
    filt = safety.SafetyFilter(bench_safety.settings(), world)
    memory = filt.initial_memory()
    warmed = 0
    for poses, nominal in run["inputs"]:
        cold_memory = memory._replace(active_rows=())
        warm_out, next_memory, warm_info = filt.step(memory, poses, nominal, geometry)
        cold_out, cold_next, cold_info = filt.step(cold_memory, poses, nominal, geometry)
        np.testing.assert_allclose(warm_out, cold_out, atol=1e-9, rtol=0)
        assert next_memory._replace(active_rows=()) == cold_next._replace(active_rows=())
        np.testing.assert_array_equal(warm_info.active, cold_info.active)
        warmed += bool(memory.active_rows)
        memory = next_memory
    assert warmed >= 10  # the crowd's QP ran warm at most steps


def test_active_set_newton_lets_a_dependent_held_row_go():
    u_hat, a, b = crowded_instance(30, 1)
    exact = solve_qp(u_hat, a, b)
    active = b - a @ exact <= 1e-9 * (1.0 + np.abs(b))
    twin = int(np.nonzero(active)[0][0])
    a2, b2 = np.vstack([a, a[twin]]), np.append(b, b[twin])  # one row twice: dependent
    guess = np.append(active, True)  # both copies held
    out = safety._active_set_newton(u_hat, compact_rows(a2), b2, guess)
    assert out is not None
    np.testing.assert_allclose(out[0], exact, atol=1e-9)
    assert out[1][twin] != out[1][-1]  # one copy let go


def test_a_cold_solve_that_does_not_converge_is_retried_at_daqps_tolerance(monkeypatch):
    safety._Solvers.load()
    real = safety._Solvers.daqp.solve
    calls = []

    def stalling(*args, primal_tol, **kwargs):  # DAQP cycling at the tight tolerance
        calls.append(primal_tol)
        x, fval, exitflag, info = real(*args, primal_tol=primal_tol, **kwargs)
        return (
            (x, fval, -2, info)
            if primal_tol < safety.DAQP_PRIMAL_TOL
            else (x, fval, exitflag, info)
        )

    u_hat, a, b = crowded_instance(10, 0)
    exact = solve_qp(u_hat, a, b)
    monkeypatch.setattr(safety._Solvers.daqp, "solve", stalling)
    x = solve_qp(u_hat, a, b)
    assert calls == [safety.QP_PRIMAL_TOL, safety.DAQP_PRIMAL_TOL]
    np.testing.assert_allclose(x, exact, atol=1e-5)  # a near optimum, not a braked group
    assert np.max(a @ x - b) <= 1e-5
    calls.clear()
    infeasible = np.array([[1.0, 0.0], [-1.0, 0.0]])
    real_calls = []
    monkeypatch.setattr(
        safety._Solvers.daqp, "solve", lambda *s, **k: real_calls.append(1) or real(*s, **k)
    )
    assert solve_qp(np.zeros(2), infeasible, np.array([-1.0, -1.0])) is None
    assert len(real_calls) == 1  # a cold solve's "infeasible" stands: no retry
