"""Which QP solver should the safety filter use?  Times every candidate on the filter's QP.

Run ``python -m benchmarks.qp_solvers`` (``--help`` for options); prints one JSON document.

The filter's per-group problem (issue 17, docs/safety.md) is

    minimise ||u - u_hat||^2   subject to   A u <= b

over the look-ahead point velocities ``u`` (2 m values, m/s, for m robots; Hessian 2 I), with
one row per interacting pair (``-2 dp^T (u_i - u_j) <= gamma h_ij``, ``h_ij = |dp|^2 - D^2``),
four wheel-limit rows per robot (``|v +- w b / 2| <= max(r w_max, the nominal's)``, linear in
``u_i`` through the inverse look-ahead map) and a wall row for each robot near an arena wall.
:func:`crowded_instance` builds it from a crowded scene: m robots on a jittered grid whose
look-ahead points are just farther apart than ``D = 0.35 m``, random headings, every nominal
velocity pointing at the centroid at 0.3 m/s, pairs and walls kept only where the filter's
pruning bound (``2 |dp| (s_i + s_j) > gamma h``, ``s_i`` the fastest the wheels allow) keeps
them, so most pair rows are active at the optimum.

Each candidate in :data:`SOLVERS` is called as the filter would call it: numpy arrays in, a
fresh problem every call (the group, its size and its rows change every tick), conversion to
the solver's own format included in the time.  The accuracy is the largest deviation
(max-abs, m/s) from the exact optimum, which :func:`exact_solution` gets from the active set of
any candidate by solving the KKT equations directly and checking every KKT condition.

:func:`solve_qp` is the winner's wrapper, the one the filter uses
(:func:`coordinator.safety.solve_qp`).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from clusterspace.bench.common import machine as common_machine
from coordinator.safety import solve_qp as product_solve_qp
from protocol import ev3

#: safety distance between look-ahead points, m (2 x (0.10 body + 0.05 look-ahead) + 0.05 margin)
SAFETY_DISTANCE_M = 0.35
#: the part of D that belongs to one robot against a wall: body + look-ahead + margin, m
WALL_DISTANCE_M = 0.20
LOOKAHEAD_M = 0.05
GAIN_PER_S = 4.0
NOMINAL_SPEED_MPS = 0.3
#: EV3 driving base (protocol/ev3.py): wheel radius and separation, m; wheel speed limit, rad/s
WHEEL_RADIUS_M = ev3.WHEEL_RADIUS_M
WHEEL_SEPARATION_M = ev3.WHEEL_SEPARATION_M
MAX_WHEEL_SPEED_RADPS = ev3.MAX_WHEEL_SPEED_RADPS
GRID_SPACING_M = SAFETY_DISTANCE_M + 0.02
GRID_JITTER_M = 0.005
ROBOT_COUNTS = (2, 3, 5, 10, 30, 100)

Solver = Callable[[np.ndarray, np.ndarray, np.ndarray], "np.ndarray | None"]


# -- the instances ----------------------------------------------------------------------
def wheel_rows(theta_rad: float, lookahead_m: float, separation_m: float) -> np.ndarray:
    """The two rows ``a`` with ``a . u_i`` = the left/right wheel rim speeds ``v -+ w b / 2``
    (m/s) of a robot at heading ``theta_rad`` whose look-ahead point moves at ``u_i``; (2, 2)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    k = separation_m / (2.0 * lookahead_m)
    # v = c ux + s uy, w = (-s ux + c uy) / l
    return np.array([[c + k * s, s - k * c], [c - k * s, s + k * c]])


def fastest_mps(rows: np.ndarray, limits_mps: np.ndarray) -> float:
    """The largest ``|u|`` (m/s) with ``|rows[k] . u| <= limits_mps[k]`` for k = 0, 1: the
    parallelogram's farthest vertex."""
    inv = np.linalg.inv(rows)
    return max(
        float(np.hypot(*(inv @ (limits_mps * np.array([1.0, sign]))))) for sign in (1.0, -1.0)
    )


def crowded_instance(m: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u_hat (2m,), A (k, 2m), b (k,))`` of the crowded scene of ``m`` robots (``seed``
    picks the jitter and the headings); see the module docstring."""
    rng = np.random.default_rng(seed)
    cols = math.ceil(math.sqrt(m))
    grid = np.array([(i % cols, i // cols) for i in range(m)], dtype=float) * GRID_SPACING_M
    points = grid + rng.uniform(-GRID_JITTER_M, GRID_JITTER_M, size=(m, 2))
    theta = rng.uniform(-math.pi, math.pi, size=m)
    to_centre = points.mean(axis=0) - points
    norms = np.linalg.norm(to_centre, axis=1)
    u_hat = np.zeros((m, 2))
    moving = norms > 1e-9
    u_hat[moving] = NOMINAL_SPEED_MPS * to_centre[moving] / norms[moving, None]
    u_hat = u_hat.reshape(-1)

    rim_mps = WHEEL_RADIUS_M * MAX_WHEEL_SPEED_RADPS
    rows: list[np.ndarray] = []
    rhs: list[float] = []
    fastest = np.empty(m)
    for i in range(m):
        w = wheel_rows(theta[i], LOOKAHEAD_M, WHEEL_SEPARATION_M)
        limits = np.maximum(rim_mps, np.abs(w @ u_hat[2 * i : 2 * i + 2]))
        fastest[i] = fastest_mps(w, limits)
        for k in range(2):
            for sign in (1.0, -1.0):
                row = np.zeros(2 * m)
                row[2 * i : 2 * i + 2] = sign * w[k]
                rows.append(row)
                rhs.append(float(limits[k]))
    for i in range(m):
        for j in range(i + 1, m):
            dp = points[i] - points[j]
            dist = float(np.hypot(*dp))
            h = dist * dist - SAFETY_DISTANCE_M**2
            if 2.0 * dist * (fastest[i] + fastest[j]) <= GAIN_PER_S * h:
                continue  # pruned: holds for every admissible u
            row = np.zeros(2 * m)
            row[2 * i : 2 * i + 2] = -2.0 * dp
            row[2 * j : 2 * j + 2] = 2.0 * dp
            rows.append(row)
            rhs.append(GAIN_PER_S * h)
    # arena walls a little outside the outermost points; row -n^T u_i <= gamma h
    low = points.min(axis=0) - WALL_DISTANCE_M - 0.03
    high = points.max(axis=0) + WALL_DISTANCE_M + 0.03
    for i in range(m):
        for axis in (0, 1):
            for normal, h in (
                (1.0, points[i, axis] - low[axis] - WALL_DISTANCE_M),
                (-1.0, high[axis] - points[i, axis] - WALL_DISTANCE_M),
            ):
                if fastest[i] <= GAIN_PER_S * h:
                    continue
                row = np.zeros(2 * m)
                row[2 * i + axis] = -normal
                rows.append(row)
                rhs.append(GAIN_PER_S * h)
    return u_hat, np.array(rows), np.array(rhs)


# -- the candidates -----------------------------------------------------------------------
# Each takes (u_hat (n,), A (k, n), b (k,)) and returns u (n,) or None (failed, infeasible).
# The cost ||u - u_hat||^2 has the minimiser of 1/2 u^T u - u_hat^T u (Hessian I, q = -u_hat).


def solve_quadprog(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """quadprog (Goldfarb-Idnani dual active set, dense): ``max 1/2 ... C^T x >= b`` form,
    the identity Hessian passed as its own inverse Cholesky factor (``factorized=True``)."""
    import quadprog

    n = u_hat.shape[0]
    try:
        x = quadprog.solve_qp(np.eye(n), u_hat, -a.T, -b, 0, True)[0]
    except ValueError:  # "constraints are inconsistent, no solution" and bad input
        return None
    return x


def solve_daqp(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """DAQP (dual active set with recursive LDL^T updates, dense); exit flag 1 = optimal."""
    import daqp

    n = u_hat.shape[0]
    x, _, exitflag, _ = daqp.solve(
        np.eye(n),
        -u_hat,
        np.ascontiguousarray(a),
        np.ascontiguousarray(b),
        np.full(b.shape[0], -1e30),
        np.zeros(b.shape[0], dtype=np.int32),
    )
    return np.asarray(x) if exitflag == 1 else None


def _osqp(u_hat, a, b, eps: float) -> np.ndarray | None:
    import osqp
    from scipy import sparse

    n = u_hat.shape[0]
    solver = osqp.OSQP()
    solver.setup(
        sparse.identity(n, format="csc"),
        -u_hat,
        sparse.csc_matrix(a),
        np.full(b.shape[0], -np.inf),
        b,
        verbose=False,
        eps_abs=eps,
        eps_rel=eps,
        polishing=True,
        max_iter=20000,
    )
    result = solver.solve(raise_error=False)
    return np.asarray(result.x) if str(result.info.status) == "solved" else None


def solve_osqp(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """OSQP 1.x (ADMM, sparse) at tight tolerances (1e-9) with polishing."""
    return _osqp(u_hat, a, b, 1e-9)


def solve_osqp_default(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """OSQP 1.x at tolerances 1e-5 with polishing (polishing finds the active set)."""
    return _osqp(u_hat, a, b, 1e-5)


def solve_clarabel(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Clarabel (interior point, sparse): ``A u + s = b, s >= 0``, default tolerances (1e-8)."""
    import clarabel
    from scipy import sparse

    n = u_hat.shape[0]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(
        sparse.identity(n, format="csc"),
        -u_hat,
        sparse.csc_matrix(a),
        b,
        [clarabel.NonnegativeConeT(b.shape[0])],
        settings,
    )
    solution = solver.solve()
    if solution.status != clarabel.SolverStatus.Solved:
        return None
    return np.asarray(solution.x)


def solve_cvxopt(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """CVXOPT's ``solvers.qp`` (interior point, dense matrices), default tolerances."""
    from cvxopt import matrix, solvers

    n = u_hat.shape[0]
    result = solvers.qp(
        matrix(np.eye(n)),
        matrix(-u_hat),
        matrix(a),
        matrix(b),
        options={"show_progress": False},
    )
    if result["status"] != "optimal":
        return None
    return np.array(result["x"]).reshape(-1)


def solve_proxsuite(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """ProxQP (proximal augmented Lagrangian, proxsuite's dense backend) at eps_abs 1e-9."""
    from proxsuite import proxqp

    n = u_hat.shape[0]
    result = proxqp.dense.solve(
        np.eye(n),
        -u_hat,
        None,
        None,
        np.ascontiguousarray(a),
        np.full(b.shape[0], -1e30),
        np.ascontiguousarray(b),
        eps_abs=1e-9,
        eps_rel=0.0,
        verbose=False,
    )
    if result.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
        return None
    return np.asarray(result.x)


SOLVERS: dict[str, Solver] = {
    "quadprog": solve_quadprog,
    "daqp": solve_daqp,
    "osqp": solve_osqp,
    "osqp_eps1e-5": solve_osqp_default,
    "clarabel": solve_clarabel,
    "cvxopt": solve_cvxopt,
    "proxsuite": solve_proxsuite,
}


#: the winner's wrapper, the one the filter uses (DAQP; tests/coordinator/test_safety_qp.py)
solve_qp = product_solve_qp


# -- the exact optimum -----------------------------------------------------------------------
def kkt_error(u_hat, a, b, x, active) -> tuple[float, np.ndarray]:
    """``(error, x_exact)``: the optimum with the rows ``active`` held with equality, solved
    from the KKT equations (least squares: active rows may be dependent), and how far it is
    from satisfying every KKT condition (primal feasibility, lambda >= 0, stationarity)."""
    n = u_hat.shape[0]
    act = a[active]
    k = act.shape[0]
    kkt = np.zeros((n + k, n + k))
    kkt[:n, :n] = np.eye(n)
    kkt[:n, n:] = act.T
    kkt[n:, :n] = act
    rhs = np.concatenate([u_hat, b[active]])
    sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    x_exact, lam = sol[:n], sol[n:]
    error = max(
        float(np.max(a @ x_exact - b, initial=0.0)),
        float(-np.min(lam, initial=0.0)),
        float(np.max(np.abs(x_exact - u_hat + act.T @ lam), initial=0.0)),
        float(np.max(np.abs(act @ x_exact - b[active]), initial=0.0)),
    )
    return error, x_exact


def exact_solution(u_hat, a, b, candidates, tol: float = 1e-10) -> np.ndarray | None:
    """The exact optimum from the active set of one of the ``candidates`` (approximate
    solutions): the first whose KKT solution meets every condition to ``tol``; None if none."""
    best = None
    for x in candidates:
        if x is None:
            continue
        slack = b - a @ x
        for threshold in (1e-9, 1e-7, 1e-5):
            error, x_exact = kkt_error(u_hat, a, b, x, slack <= threshold * (1.0 + np.abs(b)))
            if error <= tol:
                return x_exact
            if best is None or error < best[0]:
                best = (error, x_exact)
    return None


# -- the measurement --------------------------------------------------------------------------
def _daqp_warm_times(u_hat, a, b, exact, repeats: int) -> list[float]:
    """Wall times (s) of DAQP told the optimal active set (``sense`` 1 on those rows)."""
    import daqp

    k = b.shape[0]
    sense = np.where(b - a @ exact <= 1e-9, 1, 0).astype(np.int32)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        x, _, exitflag, _ = daqp.solve(
            np.eye(u_hat.shape[0]), -u_hat, a, b, np.full(k, -1e30), sense.copy()
        )
        times.append(time.perf_counter() - t0)
        if exitflag != 1 or np.max(np.abs(np.asarray(x) - exact)) > 1e-9:
            raise RuntimeError("DAQP warm start changed the answer (exit flag %d)" % exitflag)
    return times


def measure(counts, scenes: int, repeats: int, budget_s: float, names) -> dict:
    """Per robot count: the instance sizes and per solver p50/p99 (us) of one solve, the
    failures and the largest deviation (m/s) from the exact optimum."""
    out: dict = {}
    for m in counts:
        instances = [crowded_instance(m, seed) for seed in range(scenes)]
        row: dict = {
            "variables": 2 * m,
            "rows_median": int(statistics.median(inst[1].shape[0] for inst in instances)),
            "pair_rows_median": int(
                statistics.median(inst[1].shape[0] - 4 * m for inst in instances)
            ),
        }
        answers: dict = {}
        for name in names:
            solver = SOLVERS[name]
            times, xs, failures = [], [], 0
            try:
                solver(*instances[0])  # import, first-call caches
            except ImportError as exc:
                row[name] = {"error": "not installed: %s" % exc}
                continue
            spent = 0.0
            for inst in instances:
                x = None
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    x = solver(*inst)
                    dt = time.perf_counter() - t0
                    times.append(dt)
                    spent += dt
                    if spent > budget_s and len(times) >= 20:
                        break
                xs.append(x)
                failures += x is None
            answers[name] = xs
            arr = np.array(times) * 1e6
            row[name] = {
                "p50": round(float(np.median(arr)), 1),
                "p99": round(float(np.percentile(arr, 99)), 1),
                "solves": len(times),
                "failures": failures,
            }
        worst_violation: dict = {}
        deviation: dict = {}
        warm_times: list = []
        for idx, (u_hat, a, b) in enumerate(instances):
            cands = [answers[name][idx] for name in answers]
            exact = exact_solution(u_hat, a, b, cands)
            for name in answers:
                x = answers[name][idx]
                if x is None:
                    continue
                worst_violation[name] = max(
                    worst_violation.get(name, 0.0), float(np.max(a @ x - b, initial=0.0))
                )
                if exact is None:
                    deviation[name] = math.nan
                else:
                    deviation[name] = max(
                        deviation.get(name, 0.0), float(np.max(np.abs(x - exact)))
                    )
            active = 0 if exact is None else int(np.sum(b - a @ exact <= 1e-9))
            row.setdefault("active_rows", []).append(active)
            if exact is not None and "daqp" in answers:
                warm_times.extend(_daqp_warm_times(u_hat, a, b, exact, repeats))
        row["active_rows_median"] = int(statistics.median(row.pop("active_rows")))
        if warm_times:
            arr = np.array(warm_times) * 1e6
            row["daqp_warm"] = {
                "p50": round(float(np.median(arr)), 1),
                "p99": round(float(np.percentile(arr, 99)), 1),
                "solves": len(warm_times),
                "note": "warm-started with the optimal active set: the bound of a warm start",
            }
        for name in answers:
            row[name]["max_deviation_mps"] = float("%.3g" % deviation.get(name, math.nan))
            row[name]["max_violation_mps"] = float("%.3g" % worst_violation.get(name, 0.0))
        out[str(m)] = row
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--robots",
        type=int,
        nargs="+",
        default=list(ROBOT_COUNTS),
        help="group sizes (default: %s)" % " ".join(map(str, ROBOT_COUNTS)),
    )
    parser.add_argument("--scenes", type=int, default=20, help="scenes per size (default: 20)")
    parser.add_argument("--repeats", type=int, default=20, help="solves per scene (default: 20)")
    parser.add_argument(
        "--budget", type=float, default=10.0, help="seconds per solver and size (default: 10)"
    )
    parser.add_argument(
        "--solvers",
        nargs="+",
        default=list(SOLVERS),
        choices=list(SOLVERS),
        help="candidates (default: all)",
    )
    args = parser.parse_args(argv)
    versions = {}
    for dist in ("quadprog", "daqp", "osqp", "clarabel", "cvxopt", "proxsuite"):
        try:
            from importlib.metadata import version

            versions[dist] = version(dist)
        except Exception:
            versions[dist] = None
    out = {
        "machine": dict(common_machine(), numpy=np.__version__),
        "versions": versions,
        "problem": {
            "safety_distance_m": SAFETY_DISTANCE_M,
            "lookahead_m": LOOKAHEAD_M,
            "gain_per_s": GAIN_PER_S,
            "nominal_speed_mps": NOMINAL_SPEED_MPS,
            "grid_spacing_m": GRID_SPACING_M,
            "grid_jitter_m": GRID_JITTER_M,
        },
        "scenes": args.scenes,
        "repeats": args.repeats,
        "solve_us": measure(args.robots, args.scenes, args.repeats, args.budget, args.solvers),
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
