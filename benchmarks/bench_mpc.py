"""MPC benchmark: time of one controller step against the horizon, robots and mode.

Run ``python -m benchmarks.bench_mpc`` (``--help`` for options).  Prints one JSON document:
for the ``two`` and ``three`` clusters, the horizon mode at ``N = 1, 10, 20`` and the thesis's
gain-tuning mode (``mode="gains", horizon=1``), the median, 99th percentile and maximum wall
time of :meth:`coordinator.controllers.mpc.MPCController.step` (``time.perf_counter`` around
the call), the median OSQP iterations and the number of fallbacks.

Each case is a closed loop, so the solver sees realistic warm starts: ideal unicycles (exact
arcs, wheel speeds scaled together onto the limit as the agents do) start off the thesis's
line reference (two robots: (0.2, 0, pi/2), (0, 0, pi/2); x_c = 0.3, y_c = 0.1 t, Q_c = pi/2,
d_c = 0.25; three robots: a perturbed triangle behind a 0.1 m/s line) at a 5 rad/s wheel
limit and run ``--steps`` periods of 50 ms (the thesis MPC experiment's period), repeated
``--repeats`` times; the first step of every run (a cold start) is included.

``--compare-casadi`` adds the same horizon problem for two robots written as a nonlinear
program in CasADi and solved with IPOPT (exact midpoint unicycle and cluster map, the same
cost and diamond constraints, warm-started from the previous solution); CasADi is not a
dependency of the project (``pip install casadi``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import osqp

from agents.drive import saturate_wheels, twist_to_wheels, wheels_to_twist
from coordinator.cluster import ClusterDefinition, ThreeRobotCluster, TwoRobotCluster
from coordinator.controllers.mpc import MPCGains, make_mpc
from coordinator.reference import LineReference
from protocol import ev3
from protocol.mathutil import integrate_arc

PERIOD_S = 0.05
WHEEL_LIMIT_RADPS = 5.0
WHEEL_RADIUS_M = ev3.WHEEL_RADIUS_M
WHEEL_SEPARATION_M = ev3.WHEEL_SEPARATION_M


def unicycle_step(r: np.ndarray, command: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact arcs of ideal unicycles after scaling both wheels onto the limit."""
    out = np.array(r, dtype=float)
    for i, (v, w) in enumerate(command):
        left, right = twist_to_wheels(v, w, WHEEL_RADIUS_M, WHEEL_SEPARATION_M)
        left, right, _ = saturate_wheels(left, right, WHEEL_LIMIT_RADPS)
        v, w = wheels_to_twist(left, right, WHEEL_RADIUS_M, WHEEL_SEPARATION_M)
        out[3 * i : 3 * i + 3] = integrate_arc(*out[3 * i : 3 * i + 3], v * dt_s, w * dt_s)
    return out


def scenario(kind: str) -> tuple[ClusterDefinition, LineReference, np.ndarray]:
    """Cluster, reference and start of the benchmark loop for ``kind`` ("two"/"three")."""
    half_pi = math.pi / 2
    if kind == "two":
        reference = LineReference(
            origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=half_pi, shape=(0.25,)
        )
        return TwoRobotCluster(), reference, np.array([0.2, 0.0, half_pi, 0.0, 0.0, half_pi])
    reference = LineReference(
        origin_m=(0.0, 0.0),
        velocity_mps=(0.0, 0.1),
        heading_rad=half_pi,
        shape=(math.pi / 3, 0.4, 0.4),
    )
    start = np.array([0.1, 0.1, 1.0, -0.3, -0.1, half_pi, 0.25, -0.2, 2.0])
    return ThreeRobotCluster(), reference, start


def closed_loop(
    step: Callable[[Any, np.ndarray, tuple, float], tuple],
    memory: Any,
    reference: LineReference,
    r0: np.ndarray,
    steps: int,
) -> tuple[list[float], list[int], int]:
    """Per-step wall times (s), iterations and the fallback count of one closed-loop run."""
    r = r0.copy()
    times, iterations, fallbacks = [], [], 0
    for k in range(steps):
        sample = reference.evaluate(k * PERIOD_S)
        start = time.perf_counter()
        command, memory, info = step(memory, r, sample, PERIOD_S)
        times.append(time.perf_counter() - start)
        iterations.append(int(info.get("iterations", 0)))
        fallbacks += bool(info.get("fallback", False))
        r = unicycle_step(r, command, PERIOD_S)
    return times, iterations, fallbacks


def summary(times: list[float], iterations: list[int], fallbacks: int) -> dict[str, Any]:
    ms = np.array(times) * 1e3
    return {
        "steps": len(times),
        "median_ms": round(float(np.median(ms)), 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "max_ms": round(float(np.max(ms)), 4),
        "median_iterations": statistics.median(iterations),
        "fallbacks": fallbacks,
    }


def bench_osqp(kind: str, gains: dict[str, Any], steps: int, repeats: int) -> dict[str, Any]:
    cluster, reference, r0 = scenario(kind)
    controller = make_mpc(MPCGains(max_wheel_speed_radps=WHEEL_LIMIT_RADPS, **gains), cluster)
    times: list[float] = []
    iterations: list[int] = []
    fallbacks = 0
    for _ in range(repeats):
        t, it, fb = closed_loop(controller.step, controller.initial_memory(), reference, r0, steps)
        times += t
        iterations += it
        fallbacks += fb
    return {"cluster": kind, "solver": "osqp", **gains, **summary(times, iterations, fallbacks)}


def casadi_stepper(horizon: int, gains: MPCGains):
    """A two-robot NMPC step with CasADi + IPOPT, or None when casadi is not installed."""
    try:
        import casadi as ca
    except ImportError:
        return None
    h = gains.dt_s
    alpha = gains.rim_speed_limit_mps
    theta = gains.half_separation_m
    q_w = np.array([1.0, 1.0, gains.shape_priority * 0.25**2, gains.shape_priority])
    stage = np.ones(horizon)
    stage[-1] = gains.terminal_weight
    w_rate = np.tile(np.array(gains.rate_weight), 2)
    u = ca.SX.sym("u", 4 * horizon)
    p = ca.SX.sym("p", 6 + 4 * horizon + 4)
    r = [p[i] for i in range(6)]
    cost = 0
    prev = p[6 + 4 * horizon : 6 + 4 * horizon + 4]
    constraints = []
    for k in range(horizon):
        uk = u[4 * k : 4 * k + 4]
        for i in range(2):
            v, w = uk[2 * i], uk[2 * i + 1]
            qm = r[3 * i + 2] + 0.5 * h * w
            r[3 * i] = r[3 * i] + h * v * ca.cos(qm)
            r[3 * i + 1] = r[3 * i + 1] + h * v * ca.sin(qm)
            r[3 * i + 2] = r[3 * i + 2] + h * w
            constraints += [v + theta * w, v - theta * w]
        dx, dy = r[0] - r[3], r[1] - r[4]
        cluster = [
            0.5 * (r[0] + r[3]),
            0.5 * (r[1] + r[4]),
            ca.atan2(dy, dx) + 0.5 * math.pi,
            0.5 * ca.sqrt(dx * dx + dy * dy),
        ]
        c_d = p[6 + 4 * k : 6 + 4 * k + 4]
        err = [c_d[j] - cluster[j] for j in range(4)]
        err[2] = ca.atan2(ca.sin(err[2]), ca.cos(err[2]))
        cost += stage[k] * sum(q_w[j] * err[j] ** 2 for j in range(4))
        cost += sum(w_rate[j] * (uk[j] - prev[j]) ** 2 for j in range(4))
        prev = uk
    solver = ca.nlpsol(
        "mpc",
        "ipopt",
        {"x": u, "p": p, "f": cost, "g": ca.vertcat(*constraints)},
        {
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": 100,
                "tol": 1e-6,
                "warm_start_init_point": "yes",
            },
        },
    )
    n_g = 4 * horizon

    def step(memory, r_now, sample, dt_s):
        c_d, c_dot, c_ddot = sample
        tau = h * np.arange(1, horizon + 1)[:, None]
        ref = (c_d + tau * c_dot + 0.5 * tau * tau * c_ddot).ravel()
        u_prev, x0 = memory
        result = solver(
            x0=x0,
            p=np.concatenate((r_now, ref, u_prev)),
            lbg=-alpha * np.ones(n_g),
            ubg=alpha * np.ones(n_g),
        )
        plan = np.array(result["x"]).ravel()
        ok = solver.stats()["success"]
        command = plan[:4].reshape(2, 2)
        shifted = np.concatenate((plan[4:], plan[-4:]))
        info = {"iterations": solver.stats()["iter_count"], "fallback": not ok}
        return command, (plan[:4], shifted), info

    return step


def bench_casadi(horizon: int, steps: int, repeats: int) -> dict[str, Any] | None:
    gains = MPCGains(max_wheel_speed_radps=WHEEL_LIMIT_RADPS, horizon=horizon)
    step = casadi_stepper(horizon, gains)
    if step is None:
        return None
    _, reference, r0 = scenario("two")
    times: list[float] = []
    iterations: list[int] = []
    fallbacks = 0
    for _ in range(repeats):
        memory = (np.zeros(4), np.zeros(4 * horizon))
        t, it, fb = closed_loop(step, memory, reference, r0, steps)
        times += t
        iterations += it
        fallbacks += fb
    out = {"cluster": "two", "solver": "casadi+ipopt", "horizon": horizon}
    return {**out, **summary(times, iterations, fallbacks)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_mpc", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--steps", type=int, default=400, help="periods per run (default 400)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (default 3)")
    parser.add_argument(
        "--compare-casadi", action="store_true", help="also time CasADi + IPOPT (two robots)"
    )
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    cases = [{"mode": "horizon", "horizon": n} for n in (1, 10, 20)]
    cases.append({"mode": "gains", "horizon": 1})
    results = [
        bench_osqp(kind, gains, args.steps, args.repeats)
        for kind in ("two", "three")
        for gains in cases
    ]
    casadi_version = None
    if args.compare_casadi:
        for n in (1, 10, 20):
            row = bench_casadi(n, args.steps, args.repeats)
            if row is None:
                results.append({"solver": "casadi+ipopt", "skipped": "casadi is not installed"})
                break
            results.append(row)
        try:
            import casadi

            casadi_version = casadi.__version__
        except ImportError:
            pass
    report = {
        "benchmark": "mpc step",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "osqp": osqp.__version__,
        "casadi": casadi_version,
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpus": os.cpu_count(),
        "period_s": PERIOD_S,
        "wheel_limit_radps": WHEEL_LIMIT_RADPS,
        "prediction_step_s": MPCGains().dt_s,
        "results": results,
    }
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
